"""The voxels that splat, cached on the volume: pre- or post-classified, with ghost layers mirrored
at the faces, and the footprint table."""
from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F

from ...classify import classify_grid
from ...footprint import footprint_table, FootprintTable, prefilter, table_is_cached
from ...transfer import log_transmittance, TransferFunction1D
from .options import SplatOptions
from .axes import _slices_per_sheet, major_axis


def _table(opts: SplatOptions, stats) -> FootprintTable:
    args = (opts.kernel, opts.support, opts.sigma, int(opts.table_resolution))
    return stats.timed(not table_is_cached(*args), lambda: footprint_table(*args)[0])


@dataclass
class _Voxels:
    """The voxels a frame may splat, ``N`` of them: grid voxels and mirrored ghosts beyond the faces.

    ``ijk (N, 3)`` lattice indices ``(i, j, k)`` = ``(z, y, x)``, outside ``[0, n)`` for ghosts (int16
    where the padded lattice fits, else int32); ``src (N,)`` flat index (into ``data.reshape(-1)``) of
    the grid voxel whose value a voxel carries: itself, or a ghost's mirror image (int32 below 2^31
    samples, else int64); ``sign (N, 3)`` int8 ±1 per world axis (x, y, z): how the mirror flips a
    derivative; ``inside (N,)`` bool: the kernel lies wholly inside the box; ``value (N,)``;
    pre-classified: ``rgb (N, 3)`` and ``log_t (N,)`` = ``ln(1 - α)`` per opacity unit distance;
    ``gradient (N, 3)`` where the plan needs it; ``curvature (N, 2)`` (κ1, κ2 at the voxels) for
    post-classified curvature TFs. World positions are not stored (24 bytes a voxel, and the set is
    cached): :meth:`world_at` computes them from ``ijk``, ``origin`` and ``spacing``.
    """
    ijk: torch.Tensor
    src: torch.Tensor
    sign: torch.Tensor
    inside: torch.Tensor
    value: torch.Tensor
    origin: tuple = (0.0, 0.0, 0.0)
    spacing: tuple = (1.0, 1.0, 1.0)
    rgb: torch.Tensor | None = None
    log_t: torch.Tensor | None = None
    gradient: torch.Tensor | None = None
    curvature: torch.Tensor | None = None
    lattice_shape: tuple = (0, 0, 0)      # the volume's (D, H, W): ghosts lie outside it
    _ghosts: int | None = None

    def __len__(self) -> int:
        return self.src.numel()

    def ghost_count(self) -> int:
        """How many of the voxels are ghosts (outside the lattice), counted once per voxel set."""
        if self._ghosts is None:
            shape = torch.tensor(self.lattice_shape, device=self.ijk.device)
            self._ghosts = sum(int(((part < 0) | (part >= shape)).any(1).sum())
                               for part in self.ijk.split(1 << 20))   # per batch: bounded temporaries
        return self._ghosts

    def world_at(self, idx: torch.Tensor | None = None) -> torch.Tensor:
        """World positions ``(n, 3)`` float64 (x, y, z) of voxels ``idx (n,)`` (all with None)."""
        ijk = self.ijk if idx is None else self.ijk.index_select(0, idx)
        dev = ijk.device
        sp = torch.tensor(self.spacing, dtype=torch.float64, device=dev)
        org = torch.tensor(self.origin, dtype=torch.float64, device=dev)
        return org + ijk.flip(1).to(torch.float64) * sp


def mirror_index(n: int, pad: int, device=None) -> tuple[torch.Tensor, torch.Tensor]:
    """The whole-sample mirrored extension of an axis of ``n`` samples by ``pad`` samples each side
    (``… x2 x1 | x0 x1 … x(n-1) | x(n-2) …``, the boundary condition the prefilter assumes): the
    source index ``(n + 2·pad,)`` of every extended position and the sign ±1 a derivative takes."""
    src = torch.arange(-pad, n + pad, device=device)
    sign = torch.ones_like(src)
    if n == 1:
        return torch.zeros_like(src), sign
    while True:   # reflect across the faces until inside (more than once only for tiny volumes)
        low, high = src < 0, src > n - 1
        if not bool((low | high).any()):
            return src, sign
        src = torch.where(low, -src, torch.where(high, 2 * (n - 1) - src, src))
        sign = torch.where(low | high, -sign, sign)


def _make_voxels(volume, keep: torch.Tensor, dtype, radius: float, pads=(0, 0, 0),
                 values: torch.Tensor | None = None) -> _Voxels:
    """The voxels ``keep (D, H, W)`` selects, with ``pads = (z, y, x)`` layers of ghosts beyond each
    face; a ghost is kept where its mirror image is and carries its value (``values`` or the data).
    Built a slab of padded slices at a time into compact index types (the set is cached, and at 512³
    it holds millions of voxels), so no lattice-sized index temporaries are made."""
    dev = keep.device
    d, h, w = volume.shape
    (sz, gz), (sy, gy), (sx, gx) = (mirror_index(n, p, dev) for n, p in zip(volume.shape, pads))
    hp, wp = sy.numel(), sx.numel()
    dp = sz.numel()
    src_dtype = torch.int32 if d * h * w < 2 ** 31 else torch.int64
    ijk_dtype = torch.int16 if max(dp, hp, wp) + max(pads) < 2 ** 15 else torch.int32
    lim = torch.tensor(volume.shape, dtype=torch.float64, device=dev) - 1 - radius
    data = (volume.data if values is None else values).reshape(-1)
    per = max(1, _VOXEL_SLAB_SAMPLES // max(hp * wp, 1))
    starts = range(0, dp, per)

    def slab_keep(z0):   # the padded mask's slices z0 .. z0 + per - 1
        return keep.index_select(0, sz[z0:z0 + per]).index_select(1, sy).index_select(2, sx)

    total = sum(int(slab_keep(z0).sum()) for z0 in starts)   # counted first: filled in place below
    ijk_all = torch.empty(total, 3, dtype=ijk_dtype, device=dev)
    src_all = torch.empty(total, dtype=src_dtype, device=dev)
    sign_all = torch.empty(total, 3, dtype=torch.int8, device=dev)
    inside_all = torch.empty(total, dtype=torch.bool, device=dev)
    value_all = torch.empty(total, dtype=dtype, device=dev)
    at = 0
    for z0 in starts:
        flat = slab_keep(z0).reshape(-1).nonzero()[:, 0]
        ip, jp, kp = flat // (hp * wp) + z0, (flat // wp) % hp, flat % wp
        src = sz[ip] * (h * w) + sy[jp] * w + sx[kp]
        ijk = torch.stack([ip - pads[0], jp - pads[1], kp - pads[2]], 1)
        n = flat.numel()
        ijk_all[at:at + n] = ijk
        src_all[at:at + n] = src
        sign_all[at:at + n] = torch.stack([gx[kp], gy[jp], gz[ip]], 1)
        inside_all[at:at + n] = ((ijk >= radius) & (ijk <= lim)).all(1)
        value_all[at:at + n] = data[src]
        at += n
    return _Voxels(ijk_all, src_all, sign_all, inside_all, value_all,
                   origin=tuple(float(o) for o in volume.origin), spacing=tuple(float(v) for v in volume.spacing),
                   lattice_shape=tuple(int(n) for n in volume.shape))


def _pre_voxels(volume, tf, dtype, radius: float, pads, camera=None) -> _Voxels:
    """Pre-classified voxels with non-zero opacity, and their ghosts (which take their mirror
    image's classification); ``camera`` for view-dependent TFs."""
    rgba = classify_grid(volume, tf, camera=camera)                                    # (D, H, W, 4)
    vox = _make_voxels(volume, rgba[..., 3] > 0, dtype, radius, pads)
    flat_rgba = rgba.reshape(-1, 4)[vox.src]
    vox.rgb = flat_rgba[:, :3].to(dtype).contiguous()
    vox.log_t = log_transmittance(flat_rgba[:, 3]).to(dtype)
    return vox


def _neighbourhood_range(data: torch.Tensor, reach: int):
    """Min and max of ``data (D, H, W)`` over the ``(2·reach + 1)³`` box around every voxel."""
    hi, lo = data, data
    for dim in range(3):   # separable: a running window along each axis (the box clipped at the faces)
        hi = _window_reduce(hi, dim, reach, torch.amax, -math.inf)
        lo = _window_reduce(lo, dim, reach, torch.amin, math.inf)
    return lo, hi


def _window_reduce(x: torch.Tensor, dim: int, reach: int, reduce, fill: float) -> torch.Tensor:
    """``reduce`` over the ``2·reach + 1`` samples around every sample of ``x`` along ``dim``,
    the window clipped to the array (padded with ``fill``, which the reduction ignores)."""
    if reach == 0:
        return x
    pad = [0, 0] * (x.dim() - 1 - dim) + [reach, reach]
    padded = F.pad(x, pad, value=fill)
    return reduce(padded.unfold(dim, 2 * reach + 1, 1), -1)


def _post_voxels(volume, tf, radius: float, dtype, coeffs: torch.Tensor, pads) -> _Voxels:
    """Voxels that can change a visible reconstructed value: their coefficient is non-zero and the
    coefficients within twice the kernel radius (everything reconstructed wherever their kernel
    reaches) span a range — widened to 0, which is what dropping voxels pulls towards — where the
    transfer function has non-zero opacity. What is culled only ever lands on points that classify
    to zero opacity (up to the kernel's partition-of-unity ripple). A ghost's neighbourhood mirrors
    its image's, so ghosts follow their images."""
    reach = int(math.ceil(2 * radius))
    zero = torch.zeros((), dtype=coeffs.dtype, device=coeffs.device)
    zero_visible = bool(_visible_in_range(tf, zero, zero))
    keep = torch.empty(coeffs.shape, dtype=torch.bool, device=coeffs.device)
    depth = coeffs.shape[0]
    per = max(1, _SLAB_SAMPLES // max(coeffs[0].numel(), 1))
    for z0 in range(0, depth, per):   # slabs of slices with a halo of ``reach``: bounded temporaries
        z1 = min(z0 + per, depth)
        h0, h1 = max(z0 - reach, 0), min(z1 + reach, depth)
        lo, hi = _neighbourhood_range(coeffs[h0:h1], reach)
        lo, hi = lo[z0 - h0:z1 - h0].clamp_max(0), hi[z0 - h0:z1 - h0].clamp_min(0)
        keep[z0:z1] = _visible_in_range(tf, lo, hi) & ((coeffs[z0:z1] != 0) | zero_visible)
    return _make_voxels(volume, keep, dtype, radius, pads, coeffs)


#: samples per slab of :func:`_post_voxels`' neighbourhood test (its temporaries are a few times this)
_SLAB_SAMPLES = 1 << 22

#: padded samples per slab of :func:`_make_voxels`: its int64 index temporaries are ~130 bytes per
#: kept voxel of the slab, and a slab through a dense core keeps most of its samples
_VOXEL_SLAB_SAMPLES = 1 << 20


def _visible_in_range(tf, lo: torch.Tensor, hi: torch.Tensor) -> torch.Tensor:
    """Whether the transfer function has non-zero opacity somewhere in ``[lo, hi]`` (same shape).

    A piecewise-linear 1-D TF is positive exactly on the segments next to its positive nodes (and
    beyond its ends if those are positive), so the test is a few interval overlaps; other TFs answer
    through their ``max_opacity_in_range``."""
    if not isinstance(tf, TransferFunction1D):
        out = tf.max_opacity_in_range(lo.reshape(-1).to(torch.float64), hi.reshape(-1).to(torch.float64))
        return out.reshape(lo.shape) > 0
    pts = tf.points.tolist()
    xs, alphas = [p[0] for p in pts], [p[4] for p in pts]
    segments = []
    if alphas[0] > 0:
        segments.append((-math.inf, xs[0]))
    if alphas[-1] > 0:
        segments.append((xs[-1], math.inf))
    for i in range(len(xs) - 1):            # the TF's nodes, not voxels
        if alphas[i] > 0 or alphas[i + 1] > 0:
            segments.append((xs[i], xs[i + 1]))
    for i, a in enumerate(alphas):
        if a > 0:
            segments.append((xs[i], xs[i]))
    out = torch.zeros(lo.shape, dtype=torch.bool, device=lo.device)
    for s_lo, s_hi in _union(segments):
        out |= (lo <= s_hi) & (hi >= s_lo)
    return out


def _union(segments: list[tuple[float, float]]) -> list[tuple[float, float]]:
    """Closed intervals merged where they overlap or touch (a range meets the union exactly where
    it meets one of them): a colormap TF's hundreds of node segments become one or two tests."""
    merged: list[list[float]] = []
    for a, b in sorted(segments):
        if merged and a <= merged[-1][1]:
            merged[-1][1] = max(merged[-1][1], b)
        else:
            merged.append([a, b])
    return [(a, b) for a, b in merged]


def _profile_voxels(volume, cull: float, dtype, coeffs: torch.Tensor, radius: float, pads) -> _Voxels:
    """Voxels whose coefficient is not negligible (``|c| > cull·max|c|``), and their ghosts."""
    mag = coeffs.abs()
    top = float(mag.max())
    keep = mag > cull * top if top > 0 else torch.zeros_like(mag, dtype=torch.bool)
    return _make_voxels(volume, keep, dtype, radius, pads, coeffs)



#: prefiltered coefficient volumes up to this many samples are cached on the volume; larger ones are
#: rebuilt when a voxel set needs them (a new transfer function) and dropped once it is built: a
#: cached copy would be a second volume held beside the data (512 MiB at 512³), which the voxel
#: sets, themselves cached, do not need
COEFFICIENT_CACHE_SAMPLES = 1 << 26


def _coefficients(volume, opts: SplatOptions, table: FootprintTable, dims, stats) -> torch.Tensor:
    """The values splatted: the data, or its prefiltered coefficients over ``dims`` (cached up to
    :data:`COEFFICIENT_CACHE_SAMPLES`)."""
    if not opts.prefilter:
        return volume.data
    build = lambda: prefilter(volume.data, table, tuple(dims))   # noqa: E731
    if volume.data.numel() > COEFFICIENT_CACHE_SAMPLES:
        return stats.timed(True, build)
    key = ("splat_prefilter", table.kernel, table.radius, table.sigma, tuple(dims), volume.data.dtype)
    return stats.cached(volume, key, build)


def _component_gradients(volume, vox: _Voxels, table: FootprintTable, dims, dtype) -> torch.Tensor:
    """The voxels' central-difference gradients ``(N, 3)`` (d/dx, d/dy, d/dz; a ghost's mirrored
    components negated), one component of the grid at a time: what the volume's cached
    ``(3, D, H, W)`` gradient (``reconstruction.grid_gradient``) gives, value for value, without
    holding three volumes. ``dims``: each component prefiltered over those dims (in place), or None.
    For volumes too large to cache a gradient beside the data (see :data:`COEFFICIENT_CACHE_SAMPLES`).

    Without a prefilter, or with one within slices (two ``dims``: it works slice by slice across the
    third axis), a component is built in slabs across that axis of about :data:`_GRADIENT_SLAB_SAMPLES`
    samples (one slice of halo where the derivative runs across the slabs), so not even one whole
    component is held; a 3-D prefilter needs the whole component."""
    data = volume.data
    out = torch.empty(len(vox), 3, dtype=dtype, device=data.device)
    slab_axis = None if dims is not None and len(dims) == 3 else \
        (0 if dims is None else ({0, 1, 2} - set(dims)).pop())
    for c, (axis, s) in enumerate(zip((2, 1, 0), volume.spacing)):
        if data.shape[axis] == 1:      # a 1-sample axis has zero derivative
            out[:, c] = 0
            continue
        if slab_axis is None:
            _gather_component(out[:, c], vox, c, _component_slab(data, axis, s, table, dims, 0, data.shape[0], 0),
                              data.shape, 0, 0)
            continue
        n = data.shape[slab_axis]
        per = max(1, _GRADIENT_SLAB_SAMPLES * n // max(data.numel(), 1))
        for i0 in range(0, n, per):
            i1 = min(i0 + per, n)
            g = _component_slab(data, axis, s, table, dims, i0, i1, slab_axis)
            _gather_component(out[:, c], vox, c, g, data.shape, slab_axis, i0)
            del g
    return out


#: samples per slab of :func:`_component_gradients` (its slab and the gradient's temporaries)
_GRADIENT_SLAB_SAMPLES = 1 << 23


def _component_slab(data, axis: int, spacing: float, table, dims, i0: int, i1: int, slab_axis: int) -> torch.Tensor:
    """The central-difference derivative along ``axis`` of ``data``'s slices ``[i0, i1)`` across
    ``slab_axis`` (one-sided at the volume's faces only), prefiltered over ``dims`` (or not: None)."""
    halo = 1 if axis == slab_axis else 0
    n = data.shape[slab_axis]
    h0, h1 = max(i0 - halo, 0), min(i1 + halo, n)
    part = data.narrow(slab_axis, h0, h1 - h0)
    g = torch.empty_like(part)
    across = 0 if axis != 0 else 1            # pieces across another axis: whole lines along ``axis``
    per = max(1, _SLAB_SAMPLES * part.shape[across] // max(part.numel(), 1))
    for j in range(0, part.shape[across], per):
        m = min(per, part.shape[across] - j)
        g.narrow(across, j, m).copy_(torch.gradient(part.narrow(across, j, m), spacing=float(spacing), dim=axis,
                                                    edge_order=1)[0])
    g = g.narrow(slab_axis, i0 - h0, i1 - i0)
    if halo:
        g = g.contiguous()
    if dims is not None:
        g = prefilter(g, table, tuple(dims), overwrite=True)
    return g


def _gather_component(out_c: torch.Tensor, vox: _Voxels, c: int, g: torch.Tensor, shape, slab_axis: int,
                      i0: int) -> None:
    """``out_c[k] = grid[vox.src[k]] * sign`` for the voxels whose source lies in the slab ``g`` of the
    grid of ``shape`` (its slices ``[i0, i0 + g.shape[slab_axis])`` across ``slab_axis``)."""
    flat = g.reshape(-1)
    whole = tuple(g.shape) == tuple(shape)
    i1 = i0 + g.shape[slab_axis]
    stride = (shape[1] * shape[2], shape[2], 1)
    for s0 in range(0, len(vox), _SLAB_SAMPLES):   # gathered in batches: no voxel-set-sized temporaries
        s1 = min(s0 + _SLAB_SAMPLES, len(vox))
        if whole:
            out_c[s0:s1] = flat[vox.src[s0:s1]] * vox.sign[s0:s1, c]
            continue
        src = vox.src[s0:s1].long()
        along = (src // stride[slab_axis]) % shape[slab_axis]
        keep = ((along >= i0) & (along < i1)).nonzero().squeeze(1)
        if keep.numel() == 0:
            continue
        src = src.index_select(0, keep)
        coords = [src // stride[0], (src // stride[1]) % shape[1], src % shape[2]]
        coords[slab_axis] = coords[slab_axis] - i0
        local = (coords[0] * g.shape[1] + coords[1]) * g.shape[2] + coords[2]
        out_c.index_copy_(0, keep + s0, flat[local] * vox.sign[s0:s1, c].index_select(0, keep))


def ghost_layers(scene, opts: SplatOptions, accumulate: bool) -> tuple[int, int, int]:
    """Ghost layers ``(z, y, x)`` mirrored beyond each face of the box.

    Accumulating operators cut kernels to the box, so only ghosts whose kernels reach into it count:
    ``⌈R⌉ - 1`` layers. Sheets of values are read where rays cross them, which can lie outside the
    box by up to the lateral shift of a ray between two sheets (at most one sheet thickness per
    in-plane index axis, the sheet axis being the major one) — the ghosts cover that plus the kernel
    radius; axis-aligned sheets need them in the slice plane only.
    """
    radius = opts.support
    if accumulate:
        g = max(int(math.ceil(radius)) - 1, 0)
        return (g, g, g)
    vol = scene.volume
    if opts.sheet_mode == "axis_aligned":
        axis, _ = major_axis(scene.camera, vol)
        per = _slices_per_sheet(opts, vol, axis)
        g = int(math.ceil(radius + per))
        return tuple(0 if d == 2 - axis else g for d in range(3))
    thickness = 0.5 if opts.sheet_thickness is None else float(opts.sheet_thickness)
    g = int(math.ceil(radius + thickness))
    return (g, g, g)
