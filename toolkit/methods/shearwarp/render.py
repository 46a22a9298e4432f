"""A shear-warp frame: factorize, composite the planes in the intermediate image, warp; silhouette
rays."""
from __future__ import annotations

import math

import torch
import torch.nn.functional as F

from ...compositing import Alpha, MinIP, MIP, on_background
from ...plan import plan as make_plan
from .._workers import map_on_workers
from .options import _AXES, _principal, ShearWarpOptions
from .factorization import _Factor, factorize
from .rays import _make_rays, _segment
from .slices import _source
from .skipping import _Tiles, _transparent_faces
from .composite import (_alpha_setup, _profile_setup, _render_alpha, _render_alpha_rays, _render_profile,
                        _render_profile_rays)


# final pixels per piece of final rows in the warp and the silhouette test (their per-pixel maps
# are float64)
_BAND_PIXELS = 1 << 18
# padded intermediate images up to this many pixels are composited in one piece; larger ones in
# bands of whole tile rows of about _INTER_BAND_PIXELS pixels each, each band warped to the final
# pixels that read it before the next is composited (the rays' segments and end samples take
# ~64 bytes per intermediate pixel: a 4096² frame's would be ~0.7 GB at once)
_ONE_BAND_PIXELS = 1 << 20
_INTER_BAND_PIXELS = 1 << 16
# intermediate rows a band keeps of the band before it: the bicubic stencil of a final pixel at
# row v reads rows floor(v) - 1 .. floor(v) + 2, so a band owns the final pixels whose
# floor(v) lies in [R0 - 2, R1 - 2) of its rows [R0, R1)
_HALO = 3
# final pixels (rows, columns) per block of the index that finds a band's final pixels
_BLOCK = (32, 64)


def render(scene, opts: ShearWarpOptions, stats):
    """One frame: ``image (H, W, 3)``, ``alpha (H, W)``, no depth.

    ``stats.samples``: resampled plane samples (grid_sample outputs, tile padding included) and
    face samples. ``stats.counters``: ``principal_axis`` ("x", "y", "z"), ``slices`` (along it),
    ``sample_planes``, ``plane_spacing`` (slices between planes), ``sample_distance`` (along the
    central ray, smallest-spacing units), ``intermediate_height`` / ``_width``, ``tiles``,
    ``intermediate_bands`` (bands of tile rows composited one after the other: 1 unless the
    padded intermediate image exceeds ``_ONE_BAND_PIXELS``), ``edge_rays`` (silhouette pixels
    cast as exact rays), ``face_samples`` (end samples between planes), and per (chunk of planes,
    tile) pair: ``tile_chunks_sampled``, ``tile_chunks_empty`` (nothing non-transparent, or
    outside the chunk's footprint: not resampled) and ``tile_chunks_terminated`` (all pixels
    opaque: early ray termination).

    ``stats.extras`` (the method interface returns only images; ``render`` moves it into
    ``RenderResult.extras``): ``intermediate_image (hi, wi, 3)`` premultiplied colour and
    ``intermediate_alpha (hi, wi)`` (None where the image was composited in bands: it never exists
    whole), and the factorization: ``principal_axis``, ``front_slice``,
    ``sample_planes``, ``plane_spacing``, ``shear`` (slice-coordinate shift per slice along the
    intermediate image's columns and rows; orthographic) or ``slice_scale (n_pos,)`` (perspective),
    ``slice_maps (n_pos, 4)`` (au, ab, bv, bb: plane j samples column ``au·iu + ab``, row
    ``bv·iv + bb``), ``base_plane`` (a0, du, b0, dv: pixel (iv, iu) is the ray through slice
    coordinates (a0 + iu·du, b0 + iv·dv) on the front slice) and ``warp_matrix (3, 3)`` (final
    pixel (col, row, 1) -> intermediate pixel (iu, iv, 1), up to scale).
    """
    vol, op = scene.volume, scene.compositing
    dtype = vol.data.dtype
    device = vol.data.device
    pl = make_plan(scene)
    prin = _principal(scene.camera, vol)
    if prin is None:        # the volume lies behind the camera
        h, w = scene.camera.height, scene.camera.width
        alpha = torch.zeros(h, w, dtype=dtype, device=device)
        stats.counters.update({"slices": 0, "sample_planes": 0})
        image = on_background(torch.zeros(h, w, 3, dtype=dtype, device=device), alpha, scene.background)
        return image, alpha, None
    fac = factorize(scene, opts, principal=prin).to(device)
    for stage, on in (("gradient", pl.gradient), ("hessian", pl.hessian), ("shading", pl.shading)):
        if on:
            stats.ran(stage)
    alpha_op = isinstance(op, Alpha)
    if alpha_op:
        kind = "rgba" if opts.classification == "pre" else ("lut" if scene.transfer.is_1d else "fields")
    else:
        kind = "lut" if isinstance(op, (MIP, MinIP)) else "value"
    src = _source(scene, opts, pl, fac, kind, stats, dtype)
    tiles = _Tiles(fac, opts.tile, device)
    # alpha compositing: end samples on transparent faces add nothing (profiles fold every sample)
    clear = _transparent_faces(scene, opts, fac, src, stats) if alpha_op else None
    K = opts.chunk_slices
    chunks = [(j0, min(j0 + K, fac.planes) - 1) for j0 in range(0, fac.planes, K)]
    if alpha_op:
        cls, todo, sat = _alpha_setup(scene, opts, pl, fac, src, tiles, chunks, stats, dtype, device)
    else:
        cls, todo, sat = None, _profile_setup(fac, tiles, chunks, device), None
    frame = _Frame(scene, opts, fac, src, tiles, chunks, cls, todo, sat, clear, dtype, device, prin[1])
    bands = _inter_bands(fac, tiles)
    frame.counters["intermediate_bands"] = len(bands)
    h, w = fac.camera.height, fac.camera.width
    # pixels whose rays miss the base plane stay empty: the background; the rest are written by
    # the band that owns them
    alpha = torch.zeros(h, w, dtype=dtype, device=device)
    image = on_background(torch.zeros(1, 1, 3, dtype=dtype, device=device), alpha[:1, :1],
                          scene.background).expand(h, w, 3).contiguous()
    blocks = None if len(bands) == 1 else _final_blocks(fac)
    iu_t, iv_t = tiles.coords()
    carry, inter, cov_carry = None, None, None
    t, ntx, wp = tiles.t, tiles.ntx, fac.padded_width
    for k, (ty0, ty1) in enumerate(bands):
        ids = torch.arange(ty0 * ntx, ty1 * ntx, device=device)
        # a banded frame (a large image, bounded memory) composites each band in one run of tiles
        colour, a_band, meets = frame.composite_tiles(iu_t[ids], iv_t[ids], todo[:, ids], split=len(bands) == 1)
        c = 0 if carry is None else carry.shape[1]
        inter = colour.new_empty(4, c + (ty1 - ty0) * t, wp)
        if carry is not None:
            inter[:, :c] = carry
        tiles.to_image(colour, inter[:3, c:], ty1 - ty0)
        tiles.to_image(a_band[None], inter[3:, c:], ty1 - ty0)
        del colour, a_band
        lo = -math.inf if k == 0 else float(ty0 * t - (_HALO - 1))
        hi = math.inf if k == len(bands) - 1 else float(ty1 * t - (_HALO - 1))
        # the coverage this band's rays gave (s_out > s_in), after the previous band's last rows:
        # rows .. ty1·t - 1
        known = tiles.to_image(meets[None].to(dtype), rows=ty1 - ty0)[0]
        if cov_carry is not None:
            known = torch.cat([cov_carry, known])
        del meets
        frame.finish_band(inter, ty0 * t - c, lo, hi, blocks, image, alpha, (ty1 * t - known.shape[0], known))
        if k < len(bands) - 1:
            carry = inter[:, -_HALO:].clone()
            # the carried rows and the one before them (the bicubic stencil's)
            cov_carry = known[-(_HALO + 1):].clone()
    stats.samples = int(frame.samples)
    stats.counters.update(frame.counters)
    stats.extras = _extras(fac, inter if len(bands) == 1 else None)
    return image, alpha, None


def _counters(scene, fac, tiles, d_centre) -> dict:
    """The frame's work counters (see :func:`render`), those summed over its bands at 0;
    ``d_centre (3,)``: the central ray's direction in index space (:func:`.options._principal`)."""
    return {"principal_axis": _AXES[fac.slice_axis], "slices": fac.slices, "sample_planes": fac.planes,
            "plane_spacing": fac.plane_spacing,
            "sample_distance": float(torch.linalg.vector_norm(d_centre * fac.spacing)
                                     / abs(float(d_centre[fac.slice_axis]))) * fac.plane_spacing
            / scene.volume.min_spacing,
            "intermediate_height": fac.intermediate_height, "intermediate_width": fac.intermediate_width,
            "tiles": tiles.n, "edge_rays": 0, "face_samples": 0,
            "tile_chunks_sampled": 0, "tile_chunks_empty": 0, "tile_chunks_terminated": 0}


def _inter_bands(fac: _Factor, tiles: _Tiles) -> list[tuple[int, int]]:
    """Bands of tile rows ``(ty0, ty1)`` (half-open) composited one after the other: one band up
    to ``_ONE_BAND_PIXELS`` padded intermediate pixels, else about ``_INTER_BAND_PIXELS`` each (at
    least ``_HALO`` pixel rows)."""
    if fac.padded_height * fac.padded_width <= _ONE_BAND_PIXELS:
        return [(0, tiles.nty)]
    rows = max(_INTER_BAND_PIXELS // (tiles.t * fac.padded_width), -(-_HALO // tiles.t), 1)
    return [(y0, min(y0 + rows, tiles.nty)) for y0 in range(0, tiles.nty, rows)]


# (chunk, tile) pairs to resample per worker below which a frame's tiles stay in one run (a
# thread pool costs more than such work saves)
_PART_WORK = 8


def _tile_parts(todo: torch.Tensor, workers: int) -> list[tuple[int, int]]:
    """Up to ``workers`` runs of tiles ``(b0, b1)`` (half-open) of about equal work (chunks to
    resample, ``todo (n_chunks, B)``); one run where the work is below ``_PART_WORK`` per worker."""
    B = todo.shape[1]
    work = todo.sum(0).cumsum(0)
    total = int(work[-1]) if B else 0
    if workers <= 1 or total < _PART_WORK * workers:
        return [(0, B)]
    cuts = [0] + [int(torch.searchsorted(work, total * k / workers)) for k in range(1, workers)] + [B]
    return [(a, b) for a, b in zip(cuts[:-1], cuts[1:]) if b > a]


def _pieces(fac: _Factor):
    """Pieces of whole final image rows ``(y0, y1, 0, W)`` of about ``_BAND_PIXELS`` pixels: the
    per-pixel maps of one piece at a time."""
    h, w = fac.camera.height, fac.camera.width
    step = max(1, _BAND_PIXELS // max(w, 1))
    return [(y0, min(y0 + step, h), 0, w) for y0 in range(0, h, step)]


def _final_blocks(fac: _Factor):
    """Per block of ``_BLOCK`` final pixels (rows, columns), the smallest and largest intermediate
    row coordinate ``iv`` of its pixels whose rays meet the base plane: ``(lo, hi)``, each
    ``(n_block_rows, n_block_columns)`` float64 (+inf, -inf for blocks with none)."""
    h, w = fac.camera.height, fac.camera.width
    by, bx = _BLOCK
    nbx = -(-w // bx)
    lo = torch.empty(-(-h // by), nbx, dtype=torch.float64, device=fac.device)
    hi = torch.empty_like(lo)
    rows = max(by, (_BAND_PIXELS // max(w, 1)) // by * by)
    for y0 in range(0, h, rows):
        y1 = min(y0 + rows, h)
        _, iv, ok = fac.final_coords(y0, y1)
        pad = (0, nbx * bx - w, 0, -(-(y1 - y0) // by) * by - (y1 - y0))
        for out, fill, op in ((lo, math.inf, torch.amin), (hi, -math.inf, torch.amax)):
            x = F.pad(torch.where(ok, iv, fill), pad, value=fill)
            out[y0 // by:y0 // by + x.shape[0] // by] = op(x.reshape(-1, by, nbx, bx), (1, 3))
    return lo, hi


def _band_rects(fac: _Factor, blocks, lo: float, hi: float):
    """The final pixels a band with ``iv`` in ``[lo, hi)`` may own, as rectangles ``(y0, y1, x0,
    x1)`` (half-open): per row of :func:`_final_blocks`' blocks, the columns from its first to its
    last block whose ``iv`` range meets the band."""
    h, w = fac.camera.height, fac.camera.width
    by, bx = _BLOCK
    touched = (blocks[1] >= lo) & (blocks[0] < hi)
    rects = []
    for r in touched.any(1).nonzero()[:, 0].tolist():
        cols = touched[r].nonzero()[:, 0]
        rects.append((r * by, min((r + 1) * by, h), int(cols[0]) * bx, min((int(cols[-1]) + 1) * bx, w)))
    return rects


class _Frame:
    """One frame's compositing and warp, band by band of the intermediate image: the parts every
    band shares and the counters and samples summed over them."""

    def __init__(self, scene, opts, fac, src, tiles, chunks, cls, todo, sat, clear, dtype, device, d_centre):
        self.scene, self.opts, self.fac, self.src, self.tiles, self.chunks = scene, opts, fac, src, tiles, chunks
        self.cls, self.todo, self.sat, self.clear, self.dtype, self.device = cls, todo, sat, clear, dtype, device
        self.alpha_op = cls is not None
        self.cubic = opts.warp == "bicubic"
        self.counters = _counters(scene, fac, tiles, d_centre)
        self.samples = 0

    def _make(self, iu, iv, counters=None):
        rays = _make_rays(self.fac, self.src, iu, iv, self.dtype, self.device, self.clear)
        (self.counters if counters is None else counters)["face_samples"] += sum(len(e.ray) for e in rays.ends)
        return rays

    def composite_tiles(self, iu, iv, todo, split: bool = True):
        """The tiles at ``iu (B, 1, t)``, ``iv (B, t, 1)`` composited: colour ``(3, B, t, t)``,
        opacity ``(B, t, t)`` and whether each pixel's ray meets the box ``(B, t, t)`` bool;
        ``todo (n_chunks, B)``: see :func:`.composite._alpha_setup`. The tiles are independent: with
        several torch threads, runs of tiles of about equal work go to worker threads of one
        intra-op thread each (:func:`_tile_parts`), where the planes are cached whole (planes
        interpolated per chunk, over the rectangle a group of tiles reads, give grid coordinates
        normalized over that rectangle: their float32 rounding would follow the runs), and where
        ``split``: runs in parallel hold a working set each, which banded frames leave out."""
        whole = self.src.planes is not None and self.src.sampler is None
        parts = _tile_parts(todo, torch.get_num_threads() if whole and split else 1)
        if len(parts) == 1:
            colour, alpha, meets, samples = self._composite_part(iu, iv, todo, self.counters)
            self.samples += samples
            return colour, alpha, meets
        counts = [dict.fromkeys(("face_samples", "tile_chunks_sampled", "tile_chunks_empty",
                                 "tile_chunks_terminated"), 0) for _ in parts]
        out = map_on_workers(lambda k: self._composite_part(iu[parts[k][0]:parts[k][1]], iv[parts[k][0]:parts[k][1]],
                                                            todo[:, parts[k][0]:parts[k][1]], counts[k]),
                             list(range(len(parts))), len(parts))
        for c in counts:
            for key, v in c.items():
                self.counters[key] += v
        self.samples += sum(o[3] for o in out)
        return (torch.cat([o[0] for o in out], 1), torch.cat([o[1] for o in out]),
                torch.cat([o[2] for o in out]))

    def _composite_part(self, iu, iv, todo, counters):
        rays = self._make(iu, iv, counters)
        args = (self.opts, self.fac, self.src, rays, self.tiles.t)
        if self.alpha_op:
            colour, alpha, samples = _render_alpha(self.cls, todo, *args, self.chunks, counters, self.dtype,
                                                   self.device)
        else:
            colour, alpha, samples = _render_profile(self.scene, *args, todo, self.chunks, counters,
                                                     self.dtype, self.device)
        return colour, alpha, rays.s_out > rays.s_in, samples

    def composite_rays(self, iu, iv):
        """Exact single rays at intermediate coordinates ``iu``, ``iv`` ``(R,)``: colour ``(3, R)``,
        opacity ``(R,)``."""
        edges = self._make(iu.reshape(-1, 1, 1), iv.reshape(-1, 1, 1))
        self.counters["edge_rays"] += len(iu)
        if self.alpha_op:
            c, a, samples = _render_alpha_rays(self.cls, self.sat, self.opts, self.fac, self.src, edges,
                                               self.chunks, self.dtype, self.device)
        else:
            c, a, samples = _render_profile_rays(self.scene, self.opts, self.fac, self.src, edges, self.chunks,
                                                 self.dtype, self.device)
        self.samples += samples
        return c, a

    def finish_band(self, inter, row0: int, lo: float, hi: float, blocks, image, alpha, known=None):
        """Write the final pixels that intermediate rows ``row0 ..`` of ``inter (4, R, wp)`` own
        (their ``iv`` in ``[lo, hi)``; ``blocks``: :func:`_final_blocks`, or None: every pixel)
        into ``image (H, W, 3)`` and ``alpha (H, W)``: the silhouette test, its exact rays and the
        warp of the rest (see :func:`_silhouette`, :func:`_warp`). ``known``: the coverage of the
        rows the caller's rays gave, see :func:`_covered`."""
        fac = self.fac
        rects = _pieces(fac) if blocks is None else _band_rects(fac, blocks, lo, hi)
        if not rects:
            return
        cov, both_in = _covered(fac, row0, inter.shape[1], self.cubic, self.dtype, self.device, known)
        box = _nonzero_box(inter)
        reach = 2 if self.cubic else 1
        w = fac.camera.width
        for y0, y1, x0, x1 in rects:
            iu, iv, ok = fac.final_coords(y0, y1, x0, x1)
            own = ok
            if lo > -math.inf:
                own = own & (iv >= lo)
            if hi < math.inf:
                own = own & (iv < hi)
            whole = bool(own.all())         # (one band, orthographic: every pixel, no gather)
            flat = None if whole else own.reshape(-1).nonzero()[:, 0]
            if flat is not None and len(flat) == 0:
                continue
            u, v = (iu.reshape(-1), iv.reshape(-1)) if whole else (iu.reshape(-1)[flat], iv.reshape(-1)[flat])
            del iu, iv, ok, own
            hit, edge = _silhouette(fac, cov, both_in, u, v, row0, self.cubic, self.dtype, self.device)
            c_img, a_img = _warp(self.opts, inter, u, v - row0, box, reach)
            if bool(edge.any()):        # silhouette pixels: their exact rays
                e_colour, e_alpha = self.composite_rays(u[edge], v[edge])
                c_img[:, edge] = e_colour
                a_img[edge] = e_alpha
            a_img = torch.where(hit, a_img, torch.zeros_like(a_img))
            c_img = torch.where(hit, c_img, torch.zeros_like(c_img))
            if whole:
                image[y0:y1, x0:x1] = on_background(c_img.T, a_img, self.scene.background).reshape(y1 - y0, x1 - x0, 3)
                alpha[y0:y1, x0:x1] = a_img.reshape(y1 - y0, x1 - x0)
                continue
            at = (flat // (x1 - x0) + y0) * w + flat % (x1 - x0) + x0
            image.view(-1, 3)[at] = on_background(c_img.T, a_img, self.scene.background)
            alpha.view(-1)[at] = a_img


def _covered(fac, row0: int, rows: int, cubic: bool, dtype, device, known=None):
    """Which intermediate rays of rows ``row0 .. row0 + rows - 1`` (every column of the padded
    image) meet the box: ``cov (rows, wp)`` (1 or 0, in ``dtype``), and the silhouette's stencil
    test images ``(1, 2, rows, wp)``: every / some tap covered (the 3x3 neighbourhood's min / max
    for the bicubic warp, else ``cov`` itself). ``known = (first row, coverage (n, wp))``: rows
    whose coverage the caller has from its rays' ``s_out > s_in`` (the same test); the rows the
    stencil reads beyond them (the bicubic warp's row after a band) are computed here.
    """
    hp, wp = fac.padded_height, fac.padded_width
    r_lo, r_hi = (max(row0 - 1, 0), min(row0 + rows + 1, hp)) if cubic else (row0, row0 + rows)

    def computed(a: int, b: int) -> torch.Tensor:
        iu = torch.arange(wp, dtype=torch.float64, device=device)[None, :]
        iv = torch.arange(a, b, dtype=torch.float64, device=device)[:, None]
        s_in, s_out = _segment(fac, iu, iv)[:2]
        return (s_out > s_in).to(dtype)
    if known is None:
        full = computed(r_lo, r_hi)
    else:
        k0, rows_k = known
        a, b = max(r_lo, k0), min(r_hi, k0 + rows_k.shape[0])
        parts = ([computed(r_lo, a)] if a > r_lo else []) + [rows_k[a - k0:b - k0]] + \
            ([computed(b, r_hi)] if r_hi > b else [])
        full = parts[0] if len(parts) == 1 else torch.cat(parts)
    every = some = full
    if cubic:   # one more tap on each side
        every = _shifted(_shifted(full, torch.minimum, 0), torch.minimum, 1)
        some = _shifted(_shifted(full, torch.maximum, 0), torch.maximum, 1)
    crop = slice(row0 - r_lo, row0 - r_lo + rows)
    return full[crop], torch.stack([every[crop], some[crop]])[None]


def _grid(inter_shape, u, v, dtype):
    """``grid_sample``'s grid ``(1, 1, N, 2)`` (align_corners=True) of points ``u``, ``v`` ``(N,)``
    (pixel coordinates) over an image ``(..., R, wp)``."""
    rows, wp = inter_shape[-2], inter_shape[-1]
    g = torch.stack([u * (2.0 / (wp - 1)) - 1.0, v * (2.0 / max(rows - 1, 1)) - 1.0], -1)
    return g.to(dtype)[None, None]


def _warp(opts, inter, u, v, box, reach: int):
    """The warp at final pixels whose intermediate coordinates are ``u``, ``v`` ``(N,)`` (``v``
    relative to the first row of ``inter (4, R, wp)``, premultiplied colour and opacity): colour
    ``(3, N)`` (clamped at 0) and opacity ``(N,)`` (clamped to [0, 1]). Only the pixels whose
    stencil (``reach`` taps each side: 1 bilinear, 2 bicubic) can read a pixel of ``inter``'s
    non-zero ``box`` (:func:`_nonzero_box`) are resampled (the rest read zeros: 0 exactly)."""
    final = inter.new_zeros(4, len(u))
    if box is not None:
        r0, r1, c0, c1 = box
        m = reach + 0.01             # and a margin for the grid's float32 rounding
        near = ((u >= c0 - m) & (u <= c1 + m) & (v >= r0 - m) & (v <= r1 + m)).nonzero()[:, 0]
        if len(near):
            g = _grid(inter.shape, u[near], v[near], inter.dtype)
            final[:, near] = F.grid_sample(inter[None], g, mode=opts.warp, padding_mode="zeros",
                                           align_corners=True)[0, :, 0]
    return final[:3].clamp_(min=0), final[3].clamp_(0, 1)


def _nonzero_box(inter: torch.Tensor):
    """``(r0, r1, c0, c1)`` (inclusive): the rows and columns of ``inter (4, hp, wp)`` holding a
    non-zero pixel; None if none."""
    rows = inter.ne(0).any(0)                                   # (hp, wp)
    r_any, c_any = rows.any(1).nonzero()[:, 0], rows.any(0).nonzero()[:, 0]
    if len(r_any) == 0:
        return None
    return int(r_any[0]), int(r_any[-1]), int(c_any[0]), int(c_any[-1])


def _shifted(x: torch.Tensor, op, axis: int) -> torch.Tensor:
    """``op`` (min or max) of ``x (H, W)`` and its neighbours along ``axis``, outside counting 0."""
    pad = [0, 0, 0, 0]
    pad[2 * (1 - axis)] = pad[2 * (1 - axis) + 1] = 1
    p = F.pad(x, pad)
    n = x.shape[axis]
    return op(op(p.narrow(axis, 0, n), p.narrow(axis, 1, n)), p.narrow(axis, 2, n))


def _silhouette(fac, cov, both_in, u, v, row0: int, cubic: bool, dtype, device):
    """For final pixels at intermediate coordinates ``u``, ``v`` ``(N,)`` (rays meeting the base
    plane): whether their rays meet the box (``hit (N,)``) and which of them the warp would blend
    with uncovered intermediate pixels (``edge (N,)``: a tap of its stencil with a non-zero weight,
    2x2 bilinear or 4x4 bicubic, is a ray that misses the box). ``cov``, ``both_in``: see
    :func:`_covered`, for intermediate rows from ``row0``.

    The rays that meet a convex box form a convex set, so a pixel inside a covered stencil hits;
    only pixels in the band where covered and uncovered stencils meet are tested exactly."""
    both = F.grid_sample(both_in, _grid(both_in.shape, u, v - row0, dtype), mode="bilinear",
                         padding_mode="zeros", align_corners=True)[0, :, 0]
    hit = both[0] >= 1 - 1e-6
    edge = torch.zeros_like(hit)
    cand = (~hit & (both[1] > 0)).nonzero()[:, 0]
    if len(cand):
        meets, blended = _edge_test(fac, cov, u[cand], v[cand], row0, cubic, device)
        hit[cand] = meets
        edge[cand] = meets & blended
    return hit, edge


def _edge_test(fac, cov, u, v, row0: int, cubic: bool, device):
    """For candidate final pixels at intermediate coordinates ``u``, ``v`` ``(N,)``: whether their
    rays meet the box and whether the warp's stencil there has a tap with non-zero weight on an
    intermediate ray that misses it (``cov (rows, wp)`` 0: intermediate rows from ``row0``, the
    stencil's rows among them or outside the image), each ``(N,)`` bool."""
    s_in, s_out = _segment(fac, u, v)[:2]
    meets = s_out > s_in
    # the stencil's taps with non-zero weight: 1 along an axis where the coordinate is whole,
    # else 2 (bilinear) or 4 (bicubic); any uncovered one makes the pixel an edge pixel
    offsets = torch.arange(-1, 3, device=device) if cubic else torch.arange(0, 2, device=device)
    rows, wp = cov.shape
    whole_u, whole_v = (u - u.round()).abs() < 1e-6, (v - v.round()).abs() < 1e-6
    u0, v0 = torch.where(whole_u, u.round(), u.floor()), torch.where(whole_v, v.round(), v.floor())
    # every tap of every candidate at once: (N, taps_v, taps_u)
    du, dv = offsets[None, None, :], offsets[None, :, None]
    used = (~whole_u[:, None, None] | (du == 0)) & (~whole_v[:, None, None] | (dv == 0))
    uu, vv = u0.long()[:, None, None] + du, v0.long()[:, None, None] + dv - row0
    ok = (uu >= 0) & (uu < wp) & (vv >= 0) & (vv < rows)
    tap = cov[vv.clamp(0, rows - 1), uu.clamp(0, wp - 1)] > 0
    return meets, (used & ~(ok & tap)).flatten(1).any(1)


def _extras(fac: _Factor, inter: torch.Tensor | None) -> dict:
    """The intermediate image (None: composited in bands) and the factorization (see :func:`render`)."""
    ortho = fac.eye_index is None
    last = fac.last_plane
    shear = None
    if ortho:   # slice-coordinate shift per slice (the maps are translations)
        shear = (float(fac.column_offset[last] - fac.column_offset[0]) / (fac.slices - 1),
                 float(fac.row_offset[last] - fac.row_offset[0]) / (fac.slices - 1))
    hi, wi = fac.intermediate_height, fac.intermediate_width
    # views of the image the warp read (a copy would be one more intermediate image)
    return {"intermediate_image": None if inter is None else inter[:3, :hi, :wi].permute(1, 2, 0),
            "intermediate_alpha": None if inter is None else inter[3, :hi, :wi],
            "principal_axis": _AXES[fac.slice_axis], "front_slice": fac.front_slice, "sample_planes": fac.planes,
            "plane_spacing": fac.plane_spacing, "shear": shear,
            "slice_scale": None if ortho else (fac.column_scale / fac.column_step).cpu(),
            "slice_maps": torch.stack([fac.column_scale, fac.column_offset, fac.row_scale, fac.row_offset], -1).cpu(),
            "base_plane": {"a0": fac.base_column0, "du": fac.column_step, "b0": fac.base_row0, "dv": fac.row_step},
            "warp_matrix": fac.warp_matrix.clone()}
