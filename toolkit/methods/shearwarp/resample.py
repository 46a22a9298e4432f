"""Resampling one chunk of sample planes along the rays: one batched bilinear 2-D ``grid_sample``."""
from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F

from ...reconstruction.kernels import weight_columns
from .options import _FAR
from .factorization import _Factor
from .rays import _Rays
from .slices import _gradient_slices, _Source


def _slab(stack, fac, j0: int, j1: int, rect, gradient_from=None):
    """Sample planes ``j0 .. j1`` ``(K, C, rows, cols)`` interpolated linearly between their
    neighbouring slices, restricted to ``rect = (r0, r1, c0, c1)`` (when they are not cached).
    ``gradient_from``: see :class:`.slices._Source`; the gradient channels are then differenced
    from the data for the slices these planes read and appended."""
    r0, r1, c0, c1 = rect
    j = torch.arange(j0, j1 + 1, dtype=torch.float64)
    z = fac.plane_slice(j)
    k = z.floor().clamp(max=fac.slices - 2)
    f = (z - k).to(stack.dtype).to(stack.device)
    ks = k.long().tolist()
    sub = stack[:, :, r0:r1 + 1, c0:c1 + 1]
    n = stack.shape[1]
    out = stack.new_empty(len(ks), n + (0 if gradient_from is None else 3), r1 - r0 + 1, c1 - c0 + 1)
    # plane by plane into the output's channels: no temporaries of the chunk's size
    for p, kp in enumerate(ks):
        torch.lerp(sub[kp], sub[kp + 1], f[p], out=out[p, :n])
    if gradient_from is not None:
        k0, k1 = min(ks), max(ks) + 1
        g = _gradient_slices(*gradient_from, fac.slice_axis, fac.column_axis, fac.row_axis, k0, k1, rect)
        g = g.to(stack.dtype)
        for p, kp in enumerate(ks):
            torch.lerp(g[kp - k0], g[kp + 1 - k0], f[p], out=out[p, n:])
    return out


@dataclass
class _Samples:
    """One chunk's samples: ``out (K, C, *S)``, nearest ``labels (K, *S)`` and index coordinates
    ``index (K, *S, 3)`` (None unless the TF needs them), and for per-sample classification the
    samples that lie on the rays' segments ``valid (K, *S)`` (elsewhere the LUT and pre-classified
    paths read their transparent sentinel; a general TF may map value 0 to colour)."""
    out: torch.Tensor
    labels: torch.Tensor | None
    index: torch.Tensor | None
    valid: torch.Tensor | None = None


def _resample(src: _Source, fac: _Factor, rays: _Rays, j0: int, j1: int, dtype) -> _Samples:
    """Resample planes ``j0 .. j1`` along ``rays``. A plane is sampled where its interval lies
    inside the ray's range in the slice along both slice axes (tested per column and per row, so
    the test costs nothing per sample), at the ray's position (clamped into the slice against
    rounding); elsewhere the far sentinel reads 0."""
    K = j1 - j0 + 1
    dev = rays.iu.device
    js = torch.arange(j0, j1 + 1, device=dev)
    jf = js.to(torch.float64).reshape(K, 1, 1, 1)
    ji = js.reshape(K, 1, 1, 1)
    view = (K, 1, 1, 1)
    pa = fac.column_scale[js].reshape(view) * rays.iu[None] + fac.column_offset[js].reshape(view)     # (K, B, 1|h, w)
    pb = fac.row_scale[js].reshape(view) * rays.iv[None] + fac.row_offset[js].reshape(view)
    va = (ji >= rays.first_a[None]) & (ji <= rays.last_a[None])
    vb = (ji >= rays.first_b[None]) & (ji <= rays.last_b[None])
    pa = pa.clamp_(0, fac.slice_columns - 1)
    pb = pb.clamp_(0, fac.slice_rows - 1)
    if src.sampler is not None:
        return _resample_filtered(src, fac, js, pa, pb, va, vb, dtype)
    if src.planes is not None:
        rect = (0, fac.slice_rows - 1, 0, fac.slice_columns - 1)
    else:  # interpolate only the part of the slices that these rays read
        sa, sb = pa[va], pb[vb]
        c0 = min(int(math.floor(float(sa.min()))), fac.slice_columns - 2) if sa.numel() else 0
        c1 = max(int(math.ceil(float(sa.max()))), c0 + 1) if sa.numel() else 1
        r0 = min(int(math.floor(float(sb.min()))), fac.slice_rows - 2) if sb.numel() else 0
        r1 = max(int(math.ceil(float(sb.max()))), r0 + 1) if sb.numel() else 1
        rect = (r0, r1, c0, c1)
    r0, r1, c0, c1 = rect
    # normalized for grid_sample over the rect; the far sentinel off the rays' segments
    ga = pa.sub_(c0).mul_(2.0 / (c1 - c0)).sub_(1.0).to(dtype).masked_fill_(~va, _FAR)
    gb = pb.sub_(r0).mul_(2.0 / (r1 - r0)).sub_(1.0).to(dtype).masked_fill_(~vb, _FAR)
    B, h, w = ga.shape[1], max(ga.shape[2], gb.shape[2]), max(ga.shape[3], gb.shape[3])
    shape = (K, B, h, w)
    if ga.shape[2] == 1 < h:   # tiles: one row of columns copied down the tile (contiguous runs)
        row = torch.empty(K, B, 1, w, 2, dtype=dtype, device=dev)
        row[..., 0] = ga
        row[..., 1] = 0.0
        grid = row.expand(*shape, 2).contiguous()
    else:
        grid = torch.empty(*shape, 2, dtype=dtype, device=dev)
        grid[..., 0].copy_(ga.expand(shape))
    grid[..., 1].copy_(gb.expand(shape))
    # single rays go in one row: grid_sample vectorizes along the output's rows
    g2 = grid.reshape(K, 1, B, 2) if h == w == 1 else grid.reshape(K, B * h, w, 2)
    slab = src.planes[j0:j1 + 1] if src.planes is not None else _slab(src.stack, fac, j0, j1, rect,
                                                                                  src.gradient_from)
    out = F.grid_sample(slab, g2, mode="bilinear", padding_mode="zeros", align_corners=True)
    out = out.reshape(K, src.channels, B, h, w)
    labels = index = None
    if src.labels is not None:
        z = (js.to(torch.float64) * fac.plane_spacing).clamp(max=fac.slices - 1)
        ks = torch.round(z).long()                 # nearest slice (as the reference's nearest filter)
        lab = src.labels.index_select(0, ks)[:, :, r0:r1 + 1, c0:c1 + 1]
        labels = F.grid_sample(lab, g2, mode="nearest", padding_mode="border",
                               align_corners=True).reshape(K, B, h, w)
    if "position" in src.tf_needs:   # back from the normalized coordinates
        index = torch.zeros(*shape, 3, dtype=dtype, device=dev)
        index[..., fac.column_axis] = ((ga + 1) * ((c1 - c0) / 2) + c0).expand(shape)
        index[..., fac.row_axis] = ((gb + 1) * ((r1 - r0) / 2) + r0).expand(shape)
        index[..., fac.slice_axis] = (jf * fac.plane_spacing).clamp(max=fac.slices - 1).to(dtype).expand(shape)
    valid = (va & vb).expand(shape) if src.kind == "fields" else None
    return _Samples(out, labels, index, valid)


def _resample_filtered(src: _Source, fac: _Factor, js, pa, pb, va, vb, dtype) -> _Samples:
    """The smooth filters: planes ``js (K,)`` at the rays' slice positions ``pa``, ``pb``
    (``(K, B, 1|h, w)``, ``(K, B, h|1, 1|w)``, float64, clamped into the slice) reconstructed through
    the filter's sampler; off the rays' segments (``~(va & vb)``) the value reads 0 (kind "lut"
    and "value": the transparent sentinel, no sample) or is marked invalid ("fields")."""
    K = js.shape[0]
    shape = (K, max(pa.shape[1], pb.shape[1]), max(pa.shape[2], pb.shape[2]), max(pa.shape[3], pb.shape[3]))
    z = fac.plane_slice(js.to(torch.float64)).reshape(K, 1, 1, 1)
    tiles = _SEPARABLE and pa.shape[2] == 1 and pb.shape[3] == 1 and shape[2] * shape[3] > 1
    index = None
    if "position" in src.tf_needs or not tiles:
        index = torch.empty(*shape, 3, dtype=dtype, device=pa.device)
        index[..., fac.column_axis] = pa.expand(shape)
        index[..., fac.row_axis] = pb.expand(shape)
        index[..., fac.slice_axis] = z.expand(shape)
    if tiles:
        out = _separable(src, fac, z.reshape(K), pa[:, :, 0, :], pb[:, :, :, 0], dtype)   # (K, C, B, h, w)
        src.to_lut(out.movedim(1, 0))
    else:   # single rays: each sample through the sampler
        out = src.reconstruct(index.reshape(-1, 3)).reshape(src.channels, *shape).movedim(0, 1)
    valid = (va & vb).expand(shape)
    if src.kind != "fields":
        out[:, 0].masked_fill_(~valid, 0.0)
    return _Samples(out, None, index if "position" in src.tf_needs else None,
                    valid if src.kind == "fields" else None)


# tiles through the smooth filters by the separable per-plane form (False: every sample through
# the sampler, the twin the tests compare with)
_SEPARABLE = True


def _axis_taps(x: torch.Tensor, n: int, filt: str, taps: int, dtype):
    """Along one slice axis, the positions ``x (K, B, m)`` (index units, clamped into the slice) of
    ``m`` columns (or rows) of each of ``B`` tiles on ``K`` planes -> the first padded tap of each
    (plane, tile) ``first (K, B)``, each position's first tap relative to it ``local (K, B, m)``
    (int64), the window's length ``L`` (taps of the widest (plane, tile)) and the ``taps`` kernel
    weights, each ``(K, B, m)`` in ``dtype``."""
    base = x.floor().clamp_(0, max(n - 2, 0))
    w = [c.to(dtype) for c in weight_columns(x - base, filt, 0)]
    base = base.long()
    first = base.amin(-1)
    local = base - first[..., None]
    return first, local, int(local.max()) + taps, w


def _separable(src, fac, z: torch.Tensor, pa: torch.Tensor, pb: torch.Tensor, dtype) -> torch.Tensor:
    """Tiles through a smooth filter: the fields ``(K, C, B, h, w)`` at the samples of ``K`` planes
    (slice coordinates ``z (K,)``) on ``B`` tiles, whose columns sit at ``pa (K, B, w)`` and rows at
    ``pb (K, B, h)`` in the slice (float64, clamped into it).

    The filter's tensor-product kernel at a point of plane ``p`` is a sum over its z taps (the
    same slices for every sample of the plane) of a 2-D kernel on each slice; and the 2-D kernel is
    separable over a tile, whose columns share their column position and rows their row position.
    So per chunk the plane's z taps are combined once over the rectangle of slice the chunk's
    tiles read (taps·rectangle), each tile's window of that is gathered, filtered along its
    columns and then along its rows (taps per sample each): the 64 (216 quintic) taps of a sample
    at about 3 times the taps of one axis. The result equals the sampler's up to float rounding."""
    slices, filt, pad = src.filtered
    taps = 2 * pad + 2
    K, B, w = pa.shape
    h = pb.shape[2]
    zc = z.clamp(0, fac.slices - 1)
    bz = zc.floor().clamp_(0, max(fac.slices - 2, 0))
    wz = [c.to(dtype).reshape(K, 1, 1, 1) for c in weight_columns(zc - bz, filt, 0)]
    bz = bz.long()
    fa, la, La, wa = _axis_taps(pa, fac.slice_columns, filt, taps, dtype)
    fb, lb, Lb, wb = _axis_taps(pb, fac.slice_rows, filt, taps, dtype)
    # the rectangle (padded rows r0 .. r1 - 1, columns c0 .. c1 - 1) every window lies in
    n_rows, n_cols = slices.shape[2], slices.shape[3]
    r0, c0 = int(fb.min()), int(fa.min())
    r1, c1 = min(int(fb.max()) + Lb, n_rows), min(int(fa.max()) + La, n_cols)
    sub = slices[:, :, r0:r1, c0:c1]
    zsum = sub.index_select(0, bz).mul_(wz[0])                              # (K, C, R, Cc)
    for k in range(1, taps):
        zsum.addcmul_(sub.index_select(0, bz + k), wz[k])
    C, R, Cc = zsum.shape[1:]
    # each (plane, tile)'s window; rows (columns) past the rectangle are read by no tap of it
    dev = pa.device
    rows = ((fb - r0)[..., None] + torch.arange(Lb, device=dev)).clamp_(max=R - 1)      # (K, B, Lb)
    cols = ((fa - c0)[..., None] + torch.arange(La, device=dev)).clamp_(max=Cc - 1)     # (K, B, La)
    idx = (rows[..., None] * Cc + cols[..., None, :]).reshape(K, 1, -1).expand(K, C, -1)
    win = torch.gather(zsum.reshape(K, C, R * Cc), 2, idx).reshape(K, C, B, Lb, La)
    del zsum
    # along the columns, then the rows
    xs = _taps_along(win, la, wa, w, 4)                                    # (K, C, B, Lb, w)
    return _taps_along(xs, lb, wb, h, 3)                                   # (K, C, B, h, w)


def _taps_along(x: torch.Tensor, local: torch.Tensor, w: list, m: int, dim: int) -> torch.Tensor:
    """The kernel along ``dim`` (3: rows, 4: columns) of windows ``x (K, C, B, Lb, La)``: output
    ``i`` of each (plane, tile) sums taps ``local[..., i] + k`` weighted by ``w[k]`` (``(K, B, m)``
    each) -> ``m`` entries along ``dim``."""
    K, B = local.shape[:2]
    view = (K, 1, B, 1, m) if dim == 4 else (K, 1, B, m, 1)
    shape = list(x.shape)
    shape[dim] = m
    out = None
    for k, wk in enumerate(w):
        part = torch.gather(x, dim, (local + k).reshape(view).expand(shape))
        out = part.mul_(wk.reshape(view)) if out is None else out.addcmul_(part, wk.reshape(view))
    return out
