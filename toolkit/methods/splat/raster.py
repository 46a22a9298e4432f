"""Rasterizing footprints into sheet buffers: stamps from the footprint table, pairs, or one shared-
footprint convolution."""
from __future__ import annotations

import math

import torch
import torch.nn.functional as F

from .options import SUPERSAMPLE
from .frame import _Frame


def _splat(frame: _Frame, idx, local, n: int, vals, ordered: bool, clip: bool = False):
    """Splat voxels ``idx (N,)`` into ``n`` sheet buffers by their local sheet index ``local (N,)``:
    channel values ``vals (N, C)`` × the kernel's line integral along each pixel's ray. ``clip``:
    cut the kernels that reach out of the box or before the rays' start to the rays' segments
    (accumulating operators). Returns the buffers ``(C, n, h, w)`` over ``frame.window``.

    Voxels take the cheapest exact route: a shared footprint through the convolution where the
    camera allows and nothing is cut, per-voxel EWA stamps, exact footprints near a perspective eye.
    """
    r0, r1, c0, c1 = frame.window
    if len(idx) == 0 or frame.hw == 0:
        return torch.zeros(vals.shape[1], n, r1 - r0, c1 - c0, dtype=frame.dtype, device=frame.device)
    near = frame.near[idx]
    cut = ~near & ~frame.whole[idx] if clip else torch.zeros_like(near)
    plain = ~near & ~cut
    convolve = frame.use_convolution(ordered)
    parts = []
    if bool(plain.all()):    # the common case: every voxel takes one route, no selection needed
        sel = None
    elif bool(plain.any()):
        sel = plain.nonzero()[:, 0]
    if bool(plain.any()):
        i, l, v = (idx, local, vals) if sel is None else (idx[sel], local[sel], vals[sel])
        if convolve:
            parts.append(_splat_convolve(frame, i, l, n, v))
        else:
            parts.append(_splat_pairs(frame, frame.ewa_pairs(i), l, n, v, False))
    if bool(cut.any()):
        sel = cut.nonzero()[:, 0]
        pairs = frame.ewa_pairs(idx[sel], geometry=True, like_canvas=convolve)
        parts.append(_splat_pairs(frame, pairs, local[sel], n, vals[sel], True))
    if bool(near.any()):
        sel = near.nonzero()[:, 0]
        parts.append(_splat_pairs(frame, frame.exact_pairs(idx[sel], geometry=clip), local[sel], n, vals[sel], clip))
    buf = parts[0]
    for part in parts[1:]:
        buf = buf + part
    return buf


def _splat_pairs(frame: _Frame, pairs, local, n, vals, clip: bool):
    """Accumulate voxel-pixel ``pairs`` (see :meth:`_Frame.ewa_pairs`) into ``n`` sheet buffers
    ``(C, n, h, w)``, weights cut to the box with ``clip``."""
    r0, r1, c0, c1 = frame.window
    hw = frame.hw
    chans = vals.shape[1]
    buf = torch.zeros(chans, n * hw, dtype=frame.dtype, device=frame.device)
    scaled = vals.T.contiguous()
    for vi, pix, weight, *geo in pairs:
        if clip:
            weight = weight * frame.clip_fraction(pix, *geo)
        flat = pix + local.index_select(0, vi) * hw
        for ch in range(chans):
            buf[ch].index_add_(0, flat, weight * scaled[ch].index_select(0, vi))
    return buf.reshape(chans, n, r1 - r0, c1 - c0)


def _canvas(frame: _Frame):
    """The shared footprint's conic (of :meth:`_Frame.conic_for`), its half-widths ``(kx, ky)`` in
    canvas cells and the canvas ``(hc, wc)`` of the window: its half-pixel cells and the stamp's
    margins."""
    if frame.canvas_conic is None:   # one shared footprint: the same for every region and sheet
        conic, half, _ = frame.conic_for(torch.zeros(1, dtype=torch.int64, device=frame.device), True)
        frame.canvas_conic = conic, half
    conic, (px, py) = frame.canvas_conic
    r0, r1, c0, c1 = frame.window
    sub = SUPERSAMPLE
    kx, ky = sub * px, sub * py
    return conic, (kx, ky), (sub * (r1 - r0 - 1) + 1 + 2 * ky, sub * (c1 - c0 - 1) + 1 + 2 * kx)


def canvas_cells(frame: _Frame) -> tuple[int, bool]:
    """Cells of one canvas of :func:`_splat_convolve` over the frame's window (margins included)
    and whether it goes through the FFT (orthographic cameras: one shared footprint)."""
    _, (kx, ky), (hc, wc) = _canvas(frame)
    taps = (2 * kx + 1) * (2 * ky + 1)
    return hc * wc, taps > FFT_TAPS.get(frame.dtype, FFT_TAPS[torch.float32])


def _quadratic_bspline(d: torch.Tensor):
    """Weights of the quadratic B-spline at offsets ``-1, 0, 1`` from the nearest cell, for
    positions ``d (N,)`` in ``[-1/2, 1/2]`` relative to it: three ``(N,)`` tensors summing to 1."""
    return (0.5 * (0.5 - d) ** 2, 0.75 - d * d, 0.5 * (0.5 + d) ** 2)


def _splat_convolve(frame: _Frame, idx, local, n, vals):
    """Shared footprint: splat the voxel centres into sheet canvases at half-pixel resolution with
    quadratic B-spline weights, then one depthwise ``conv2d`` (stride 2: evaluated at the pixel
    centres only) of every canvas with the footprint sampled at half-pixel offsets.

    Splatting bilinearly at the pixel resolution itself makes each footprint the linear
    interpolant of a pixel-sampled kernel, whose lattice sums ripple by ~4 % where voxels project
    about a pixel apart (homogeneous regions show moiré); half-pixel cells and the smoother
    B-spline bring that to ~0.2 %, adding ``(1/4)·(1/2)²`` px² of blur to every footprint
    (:meth:`_Frame.low_pass`: the low-pass needs that much less, stamps sharing a sheet that much
    more)."""
    dt = frame.dtype
    r0, r1, c0, c1 = frame.window
    chans = vals.shape[1]
    if r1 <= r0 or c1 <= c0 or len(idx) == 0:
        return torch.zeros(chans, n, r1 - r0, c1 - c0, dtype=dt, device=frame.device)
    frame.entries += 9 * len(idx)
    frame.convolutions += n
    if chans == 1 or not (frame.banded and canvas_cells(frame)[1]):
        return _convolved_canvases(frame, idx, local, n, vals)
    # a region's large footprint: its canvases (~1 M cells each) and their float64 FFT one channel
    # at a time, not the value's and the gradient's four at once (same sums, same order)
    out = torch.empty(chans, n, r1 - r0, c1 - c0, dtype=dt, device=frame.device)
    for k in range(chans):
        out[k] = _convolved_canvases(frame, idx, local, n, vals[:, k:k + 1])[0]
    return out


def _convolved_canvases(frame: _Frame, idx, local, n, vals):
    """:func:`_splat_convolve`'s canvases of ``vals (N, C)`` for all ``C`` channels at once,
    convolved: ``(C, n, h, w)``.

    Where the stamp goes through the direct convolution, the sheets go in groups of a few
    (:data:`CONV_GROUP` canvases), each group's canvases cut to the cells its voxels' B-spline taps
    reach and the outputs those cells reach (a sheet of a slice covers about a third of the
    window's canvas): the same cells hold the same sums, the rest of the canvas is zeros whose
    convolution is zero. The FFT and sparse routes take the whole window's canvases."""
    dt = frame.dtype
    r0, r1, c0, c1 = frame.window
    chans = vals.shape[1]
    sub = SUPERSAMPLE
    conic, (kx, ky), (hc, wc) = _canvas(frame)
    kernel = frame.canvas_stamps.get((kx, ky, dt))
    if kernel is None:   # built once per frame (a large frame's regions and sheets share it)
        a, b, c = (float(t[0]) / sub ** 2 for t in conic)
        kernel = frame.table.stamp((a, b, c), (kx, ky), normalize=True).to(dtype=dt, device=frame.device) * sub ** 2
        frame.canvas_stamps[(kx, ky, dt)] = kernel
    mass = float(frame.geom.mass[0])
    # voxels in batches of about chunk_entries taps: the per-tap index and weight temporaries are
    # bounded whatever the voxel count (a 512³ volume splats millions of voxels into one chunk of
    # sheets where the footprints cover few pixels)
    step = max(1, frame.chunk_entries // (9 * chans))
    # canvas positions are rounded to the frame's dtype relative to the whole frame's window, so a
    # region's canvas holds the same weights as the whole frame's (shifted by whole cells)
    g_r0, g_c0 = frame.canvas_origin if frame.canvas_origin is not None else (r0, c0)
    shift = (sub * (r0 - g_r0), sub * (c0 - g_c0))

    def positions(rows):   # canvas cells (y, x) int64 and their B-spline weights of voxels ``rows``
        qs = frame.geom.q.index_select(0, rows)                                  # (n, 2) float64
        x = ((qs[:, 0] - g_c0) * sub + kx).to(dt)
        y = ((qs[:, 1] - g_r0) * sub + ky).to(dt)
        xi, yi = torch.round(x), torch.round(y)
        wx, wy = _quadratic_bspline(x - xi), _quadratic_bspline(y - yi)
        return yi.to(torch.int64) - shift[0], xi.to(torch.int64) - shift[1], wy, wx

    if kernel.numel() > FFT_TAPS.get(dt, FFT_TAPS[torch.float32]):   # the FFT or sparse route
        size = hc * wc
        buf = torch.zeros(chans * n * size + 1, dtype=dt, device=frame.device)
        for s in range(0, len(idx), step):
            _add_taps(buf, positions(idx[s:s + step]), local[s:s + step] * size, vals[s:s + step] * mass,
                      n * size, (0, 0, hc, wc), wc)
        canvas = buf[:-1].view(chans * n, hc, wc)
        out = convolve_canvases(canvas, kernel, sub, cache=frame.fft_cache if frame.banded else None)
        return out.reshape(chans, n, r1 - r0, c1 - c0)

    kh, kw = kernel.shape
    rows, cols = r1 - r0, c1 - c0              # outputs: (hc - kh) // sub + 1 = the window's rows
    out = torch.zeros(chans, n, rows, cols, dtype=dt, device=frame.device)
    # sheets per group: all of them where the window's canvases are small (a group's set-up costs
    # more than it saves there), else groups of CONV_GROUP canvases
    per = n if chans * n * hc * wc <= SMALL_CANVAS_CELLS else max(1, CONV_GROUP // chans)
    order = None
    if per < n and len(local) > 1 and not bool((local[1:] >= local[:-1]).all()):
        # sheet by sheet, in their order within each sheet (a stable sort: every cell adds its
        # voxels in the same order), so that each tap's additions run along one canvas at a time
        # (scattered over the group's canvases they miss the cache: about 4 times slower)
        sorted_local, order = torch.sort(local.to(torch.int32), stable=True)
    else:
        sorted_local = local
    count = -(-n // per)
    ends = torch.searchsorted(sorted_local, torch.arange(0, count * per + 1, per, device=local.device,
                                                         dtype=sorted_local.dtype)).tolist()
    for gi in range(count):
        a, b = ends[gi], ends[gi + 1]
        if b <= a:
            continue
        s0, s1 = gi * per, min(n, (gi + 1) * per)
        sel = slice(a, b) if order is None else order[a:b]
        g_idx, g_local, g_vals = idx[sel], local[sel], vals[sel]
        batches = range(0, b - a, step)
        first = positions(g_idx[:step])
        ya, yb, xa, xb = (int(first[0].min()) - 1, int(first[0].max()) + 1, int(first[1].min()) - 1,
                          int(first[1].max()) + 1)
        for s in batches[1:]:                   # a large group: its cells' range first
            yy, xx, _, _ = positions(g_idx[s:s + step])
            ya, yb = min(ya, int(yy.min()) - 1), max(yb, int(yy.max()) + 1)
            xa, xb = min(xa, int(xx.min()) - 1), max(xb, int(xx.max()) + 1)
        # the outputs whose stamp covers those cells, and the canvas cells they read
        o0, o1 = max(0, -(-(ya - kh + 1) // sub)), min(rows, yb // sub + 1)
        p0, p1 = max(0, -(-(xa - kw + 1) // sub)), min(cols, xb // sub + 1)
        if o1 <= o0 or p1 <= p0:
            continue
        crop = (sub * o0, sub * p0, min(hc, sub * (o1 - 1) + kh), min(wc, sub * (p1 - 1) + kw))
        ch, cw = crop[2] - crop[0], crop[3] - crop[1]
        size, m = ch * cw, s1 - s0
        buf = torch.zeros(chans * m * size + 1, dtype=dt, device=frame.device)
        for s in batches:
            pos = first if s == 0 else positions(g_idx[s:s + step])
            _add_taps(buf, pos, (g_local[s:s + step] - s0) * size, g_vals[s:s + step] * mass, m * size, crop, cw)
        canvas = buf[:-1].view(chans * m, ch, cw)
        out[:, s0:s1, o0:o1, p0:p1] = convolve_canvases(canvas, kernel, sub, fft=False).view(chans, m, o1 - o0,
                                                                                            p1 - p0)
    return out


#: canvas cells (all channels and sheets of a chunk, margins included) up to which
#: :func:`_convolved_canvases` splats every sheet in one group, in the voxels' order
SMALL_CANVAS_CELLS = 1 << 21

#: canvases per depthwise ``conv2d`` call: oneDNN blocks the channels by 8 or 16 and reorders its
#: whole input first; groups of this many keep that in cache (2-3 times faster on 256 canvases)
CONV_GROUP = 16


def _add_taps(buf: torch.Tensor, pos, base: torch.Tensor, scaled: torch.Tensor, planes: int, crop, wc: int) -> None:
    """Add voxels' values ``scaled (n, C)`` into the flat canvases ``buf`` (channel ``k``'s at
    ``k·planes``, the last cell taking what falls outside) at their 3 × 3 quadratic B-spline taps:
    ``pos = (y, x, wy, wx)`` their canvas cells (int64) and tap weights (three each), ``base (n,)``
    the flat offset of each voxel's canvas, ``crop = (y0, x0, y1, x1)`` the canvas's cells, ``wc``
    its width (``x1 - x0``). One ``index_add_`` per tap, voxels in their order."""
    yi, xi, wy, wx = pos
    yi, xi = yi - crop[0], xi - crop[1]
    hc = crop[2] - crop[0]
    chans = scaled.shape[1]
    channel = (torch.arange(chans, device=buf.device) * planes)[:, None]       # (C, 1)
    scaled = scaled.T.contiguous()                                             # (C, n)
    # every tap's cells inside the canvas (the common case): one flat cell per voxel and a fixed
    # offset per tap; else each tap's outside cells go to the last one
    inside = bool(((xi >= 1) & (xi < wc - 1) & (yi >= 1) & (yi < hc - 1)).all())
    cell = (base + yi * wc + xi)[None] + channel if inside else None           # (C, n)
    for ddy in (-1, 0, 1):
        yy = yi + ddy
        for ddx in (-1, 0, 1):
            wb = wx[ddx + 1] * wy[ddy + 1]
            if inside:
                flat = cell + (ddy * wc + ddx)
            else:
                xx = xi + ddx
                ok = (xx >= 0) & (xx < wc) & (yy >= 0) & (yy < hc)
                flat = torch.where(ok[None], (base + yy * wc + xx)[None] + channel, chans * planes)
            buf.index_add_(0, flat.reshape(-1), (scaled * wb[None]).reshape(-1))


#: footprint taps above which :func:`convolve_canvases` goes through the FFT, per canvas dtype: the
#: direct convolution costs the taps per output, the (float64) FFT a few times the log of the canvas
#: size per canvas cell (four cells per output); float32 has a vectorized direct kernel, float64
#: only a scalar one, so the FFT pays from much smaller footprints there
FFT_TAPS = {torch.float32: 2048, torch.float64: 32}


def convolve_canvases(canvas: torch.Tensor, kernel: torch.Tensor, stride: int, *, fft: bool | None = None,
                      sparse: bool | None = None, cache: dict | None = None):
    """Cross-correlate every canvas with one footprint stamp, evaluated every ``stride`` cells
    ("valid" positions only, as ``conv2d`` without padding).

    ``fft``: None chooses by the stamp's size (:data:`FFT_TAPS`); True takes the FFT route, False
    the direct depthwise ``conv2d``: the exact twin the tests compare it with. The FFT computes the
    circular correlation on a canvas padded to a 2·3·5-smooth size (which wraps nothing into the
    valid positions), folds the spectrum onto the stride's coarser grid (so the inverse transform
    has ``1/stride²`` of the cells) and runs in float64 whatever the canvas dtype: a large stamp of
    small weights over a sparse canvas would lose three digits in float32. Outputs below the FFT's
    rounding (a bound from the canvas's and stamp's L2 norms) are set to 0, so cells no footprint
    reaches stay exactly 0. ``sparse``: a canvas of few non-zero cells under a large stamp (a
    magnified view: voxels many pixels apart) adds the stamp, shifted, once per non-zero cell
    (:func:`_sparse_correlate`, float64 sums); None takes it where :func:`_sparse_is_cheaper` says
    so instead of the FFT route chosen by ``fft=None``, True always, False never. Many canvases go through in groups, large ones in bands of output rows (each band's canvas
    rows and the stamp's overlap, about :data:`FFT_BAND_CELLS` cells), which bounds the float64
    copies and spectra. ``cache``: a dict that keeps the stamp's spectrum per padded size (a frame
    rendered region by region convolves many canvases of one size with one stamp).

    Shape:
        canvas ``(P, Hc, Wc)``, kernel ``(kh, kw)`` -> ``(P, (Hc - kh) // stride + 1, (Wc - kw) // stride + 1)``.
    """
    p, hc, wc = canvas.shape
    kh, kw = kernel.shape
    if sparse or (sparse is None and fft is None and kh * kw > FFT_TAPS.get(canvas.dtype, FFT_TAPS[torch.float32])
                  and _sparse_is_cheaper(canvas, kernel, stride)):
        return _sparse_correlate(canvas, kernel, stride, cache)
    if fft is None:
        fft = kh * kw > FFT_TAPS.get(canvas.dtype, FFT_TAPS[torch.float32])
    if not fft:
        if p <= CONV_GROUP:
            weight = kernel[None, None].expand(p, 1, kh, kw).contiguous()
            return F.conv2d(canvas[None], weight, stride=stride, groups=p)[0]
        weight = kernel[None, None].expand(CONV_GROUP, 1, kh, kw).contiguous()
        out = torch.empty(p, (hc - kh) // stride + 1, (wc - kw) // stride + 1, dtype=canvas.dtype,
                          device=canvas.device)
        for g0 in range(0, p, CONV_GROUP):   # groups of CONV_GROUP canvases: the same sums, faster
            g = min(CONV_GROUP, p - g0)
            out[g0:g0 + g] = F.conv2d(canvas[None, g0:g0 + g], weight[:g], stride=stride, groups=g)[0]
        return out
    per = hc * wc
    if p > 1 and p * per > FFT_BAND_CELLS:
        # the canvases are independent: groups of them, each group's float64 copies and spectra
        # near FFT_BAND_CELLS cells (a shaded frame's 4 channels would otherwise take 4 times that)
        group = max(1, FFT_BAND_CELLS // per)
        out = torch.empty(p, (hc - kh) // stride + 1, (wc - kw) // stride + 1, dtype=canvas.dtype,
                          device=canvas.device)
        for g0 in range(0, p, group):
            out[g0:g0 + group] = convolve_canvases(canvas[g0:g0 + group], kernel, stride, fft=True, cache=cache)
        return out
    rows = (hc - kh) // stride + 1                        # output rows
    # bands of output rows, each from its own rows of the canvases plus the stamp's overlap: the
    # float64 canvases and spectra of one band stay near FFT_BAND_CELLS (a 4096² frame's canvas
    # is ~70 M cells a channel)
    band = max((FFT_BAND_CELLS // max(p * wc, 1) - kh) // stride + 1, -(-kh // stride))   # overlap ≤ 1/2
    if band >= rows:
        return _fft_correlate(canvas, kernel, stride, cache)
    out = torch.empty(p, rows, (wc - kw) // stride + 1, dtype=canvas.dtype, device=canvas.device)
    for o0 in range(0, rows, band):
        o1 = min(o0 + band, rows)
        out[:, o0:o1] = _fft_correlate(canvas[:, o0 * stride:(o1 - 1) * stride + kh], kernel, stride, cache)
    return out


#: the sparse route's cost of one non-zero canvas cell (its Python-level step) and of one output
#: it adds to, against the FFT route's per (padded) canvas cell, in nanoseconds (measured on a CPU,
#: one thread: 15-25 µs, 0.6-0.7 ns and 25-65 ns; the step taken on the safe side)
SPARSE_CELL_COST, SPARSE_OUTPUT_COST, FFT_CELL_COST = 20000.0, 0.7, 30.0


def _sparse_is_cheaper(canvas: torch.Tensor, kernel: torch.Tensor, stride: int) -> bool:
    """Whether :func:`_sparse_correlate` costs less than the FFT route for these canvases: the
    non-zero cells times (a step each + the outputs a shifted stamp covers) against the padded
    FFT cells of every canvas."""
    p, hc, wc = canvas.shape
    kh, kw = kernel.shape
    rows, cols = (hc - kh) // stride + 1, (wc - kw) // stride + 1
    fft_cost = FFT_CELL_COST * p * _smooth(hc, stride) * _smooth(wc, stride)
    reach = min(rows, -(-kh // stride)) * min(cols, -(-kw // stride))     # outputs one cell adds to
    return (SPARSE_CELL_COST + SPARSE_OUTPUT_COST * reach) * int(torch.count_nonzero(canvas)) < fft_cost


def _sparse_correlate(canvas: torch.Tensor, kernel: torch.Tensor, stride: int, cache: dict | None = None):
    """The correlation of :func:`convolve_canvases` as a sum over the canvases' non-zero cells: a
    cell of value ``v`` at ``(y, x)`` adds ``v·kernel[y - s·oy, x - s·ox]`` to every output
    ``(oy, ox)`` its stamp covers — one strided view of the flipped stamp, added in float64
    (outputs no cell reaches stay exactly 0). ``cache``: keeps the flipped float64 stamp.

    Shape:
        canvas ``(P, Hc, Wc)``, kernel ``(kh, kw)`` -> ``(P, (Hc - kh) // s + 1, (Wc - kw) // s + 1)``."""
    p, hc, wc = canvas.shape
    kh, kw = kernel.shape
    s = stride
    rows, cols = (hc - kh) // s + 1, (wc - kw) // s + 1
    key = ("flipped", tuple(kernel.shape), kernel.dtype, str(kernel.device))
    flipped = cache.get(key) if cache is not None else None
    if flipped is None or not torch.equal(flipped[0], kernel):
        flipped = (kernel.clone(), kernel.to(torch.float64).flip(0, 1))
        if cache is not None:
            cache[key] = flipped
    kf = flipped[1]
    rows, cols = max(rows, 0), max(cols, 0)
    out = torch.zeros(p, rows, cols, dtype=canvas.dtype, device=canvas.device)
    acc = torch.zeros(rows, cols, dtype=torch.float64, device=canvas.device)   # one canvas's sums
    nz = canvas.nonzero()                                # canvas by canvas (lexicographic order)
    values = canvas[nz[:, 0], nz[:, 1], nz[:, 2]].tolist()
    current = None
    for (q, y, x), v in zip(nz.tolist(), values):
        if q != current:
            if current is not None:
                out[current] = acc
                acc.zero_()
            current = q
        oy0, oy1 = max(0, -(-(y - kh + 1) // s)), min(rows, y // s + 1)      # outputs the stamp covers
        ox0, ox1 = max(0, -(-(x - kw + 1) // s)), min(cols, x // s + 1)
        if oy1 <= oy0 or ox1 <= ox0:
            continue
        i0, j0 = kh - 1 - y + s * oy0, kw - 1 - x + s * ox0                 # their taps in the flipped stamp
        acc[oy0:oy1, ox0:ox1].add_(kf[i0:i0 + s * (oy1 - oy0 - 1) + 1:s, j0:j0 + s * (ox1 - ox0 - 1) + 1:s],
                                   alpha=v)
    if current is not None:
        out[current] = acc
    return out


#: canvas cells (all canvases together) per group or band of :func:`convolve_canvases`' FFT route:
#: about 45 bytes a cell of float64 copies, spectra and the FFT's own buffers at once (~45 MiB)
FFT_BAND_CELLS = 1 << 20


def _fft_correlate(canvas: torch.Tensor, kernel: torch.Tensor, stride: int, cache: dict | None = None) -> torch.Tensor:
    """The FFT route of :func:`convolve_canvases` on one band of canvases ``(P, Hc, Wc)`` (the
    float64 copy is dropped once transformed and the product taken in place: about 16 bytes a
    cell at once beside the stamp's spectrum)."""
    p, hc, wc = canvas.shape
    kh, kw = kernel.shape
    c64, k64 = canvas.to(torch.float64), kernel.to(torch.float64)
    size = (_smooth(hc, stride), _smooth(wc, stride))
    bound = torch.linalg.vector_norm(c64.flatten(1), dim=1) * torch.linalg.vector_norm(k64)
    spectrum = torch.fft.rfft2(c64, s=size)
    del c64
    key = (size, tuple(kernel.shape), kernel.dtype, str(kernel.device))
    kspec = cache.get(key) if cache is not None else None
    if kspec is None or not torch.equal(kspec[0], kernel):
        kspec = (kernel.clone(), torch.fft.rfft2(k64, s=size).conj())
        if cache is not None:      # one spectrum (stamp and size) at a time; the sparse route's stamp stays
            for k in [k for k in cache if k[0] != "flipped"]:
                del cache[k]
            cache[key] = kspec
    spectrum.mul_(kspec[1])
    if stride > 1:   # evaluated every stride-th cell: the spectrum folded onto the coarser grid
        spectrum = _fold(spectrum, size, stride)
    out = torch.fft.irfft2(spectrum, s=(size[0] // stride, size[1] // stride))
    del spectrum
    out = out[:, :(hc - kh) // stride + 1, :(wc - kw) // stride + 1]
    tol = (16 * math.log2(size[0] * size[1]) * torch.finfo(torch.float64).eps) * bound
    return out.masked_fill(out.abs() <= tol[:, None, None], 0.0).to(canvas.dtype).contiguous()


def _fold(spectrum: torch.Tensor, size: tuple[int, int], stride: int) -> torch.Tensor:
    """The ``rfft2`` spectrum ``(P, N1, N2 // 2 + 1)`` of canvases of ``size = (N1, N2)`` (both
    multiples of ``stride``) -> the spectrum ``(P, N1/s, N2/(2s) + 1)`` of the canvases' every
    ``s``-th cell: subsampling sums the spectrum's aliases, ``Y[k] = (1/s²) Σ X[k + j·N/s]`` (the
    aliases beyond the stored half read through the Hermitian symmetry
    ``X[k1, k2] = conj(X[-k1, -k2])``)."""
    n1, n2 = size
    m1, m2 = n1 // stride, n2 // stride
    half, last = m2 // 2 + 1, n2 // 2          # columns wanted per alias, the last column stored
    x = None
    for j in range(stride):
        c0, c1 = j * m2, j * m2 + half         # the alias's columns in the full spectrum
        parts = []
        if c0 <= last:
            parts.append(spectrum[..., c0:min(c1, last + 1)])
        lo = max(c0, last + 1)
        if c1 > lo:                            # beyond the stored half: conj(X[-k1, n2 - k2])
            mirror = spectrum[..., n2 - c1 + 1:n2 - lo + 1].flip(-1)
            parts.append(torch.roll(mirror.flip(1), 1, dims=1).conj())
        alias = parts[0] if len(parts) == 1 else torch.cat(parts, -1)
        x = alias if x is None else x + alias
    return x.reshape(x.shape[0], stride, m1, half).sum(1) / (stride * stride)


def _smooth(n: int, multiple: int = 1) -> int:
    """The least ``m >= n``, a multiple of ``multiple``, with no prime factor above 5 (a fast FFT length)."""
    m = -(-n // multiple) * multiple
    while True:
        k = m
        for f in (2, 3, 5):
            while k % f == 0:
                k //= f
        if k == 1:
            return m
        m += multiple
