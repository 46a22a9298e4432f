"""The intermediate image's rays: their segments in the box, the sample planes each ray takes, and
their end samples on the box's faces."""
from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F

from .factorization import _Factor, _ray_steps

# a ray parallel to a slice axis lies inside the slab when within this of its faces (index units)
_TOL = 1e-6
# end samples reconstructed per piece of rays (bounds their working set)
_END_RAYS = 1 << 16


def _axis_range(fac: _Factor, axis: str, pix: torch.Tensor):
    """Where rays at intermediate coordinate ``pix`` (columns for ``axis`` "a", rows for "b"; any
    shape) lie inside the slices along that axis, all shaped like ``pix``: the plane-unit range
    ``(lo, hi)`` (float64), the first and last plane ``(first, last)`` (int64) whose interval
    ``[j - 1/2, j + 1/2] ∩ [0, L]`` lies within it, and the ray's slice coordinate at plane 0
    and per plane (``pos(j) = p0 + slope·j``)."""
    if axis == "a":
        sc, sh, n = fac.column_scale, fac.column_offset, fac.slice_columns
    else:
        sc, sh, n = fac.row_scale, fac.row_offset, fac.slice_rows
    last = fac.last_plane
    p0 = sc[0] * pix + sh[0]
    slope = (sc[last] * pix + sh[last] - p0) / last
    flat = slope.abs() < 1e-12
    safe = torch.where(flat, torch.ones_like(slope), slope)
    t1, t2 = (0 - p0) / safe, (n - 1 - p0) / safe
    inside = (p0 >= -_TOL) & (p0 <= n - 1 + _TOL)
    big = torch.full_like(p0, float(last + 2))
    lo = torch.where(flat, torch.where(inside, -big, big), torch.minimum(t1, t2)).clamp_(-1.0, last + 1.0)
    hi = torch.where(flat, torch.where(inside, big, -big), torch.maximum(t1, t2)).clamp_(-1.0, last + 1.0)
    # the end planes' intervals are halves ([0, 1/2] and [L - 1/2, L])
    first = torch.where(lo <= 0, 0.0, torch.ceil(lo + 0.5)).to(torch.int64)
    final = torch.where(hi >= last, float(last), torch.floor(hi - 0.5)).to(torch.int64)
    return lo, hi, first, final, p0, slope


def _segment(fac: _Factor, iu: torch.Tensor, iv: torch.Tensor):
    """The segment ``[s_in, s_out]`` (plane units, float64) of the rays at intermediate coordinates
    ``iu``, ``iv`` (broadcasting to ``S``) inside the box (a ray meets it where ``s_out > s_in``),
    and both axes' :func:`_axis_range` (``iu``'s along "a", ``iv``'s along "b")."""
    along_a, along_b = _axis_range(fac, "a", iu), _axis_range(fac, "b", iv)
    s_in = torch.maximum(along_a[0], along_b[0]).clamp_(min=0.0)
    s_out = torch.minimum(along_a[1], along_b[1]).clamp_(max=float(fac.last_plane))
    return s_in, s_out, along_a, along_b


@dataclass
class _End:
    """The first (or last) samples of a batch's rays, for the rays that have one: ``ray (N,)`` flat
    index into the batch layout ``(B, h, w)``, weight ``w (N,)`` in plane steps, the fields
    ``vals (C, N)``, nearest ``labels (N,)`` and index coordinates ``index (N, 3)`` (x, y, z) (None
    unless the TF reads them) at the point where the ray enters (leaves) the box, on a face."""
    ray: torch.Tensor
    w: torch.Tensor
    vals: torch.Tensor
    labels: torch.Tensor | None
    index: torch.Tensor | None


@dataclass
class _Rays:
    """A batch of rays, shape ``S = (B, h, w)``: intermediate coordinates ``iu``, ``iv`` (broadcasting
    to ``S``: ``(T, 1, t)`` / ``(T, t, 1)`` for T tiles, ``(R, 1, 1)`` for R single rays), the planes
    each samples along the slice axes ``first_a``, ``last_a`` (shaped like ``iu``) and ``first_b``,
    ``last_b`` (like ``iv``), and (perspective) ``step_world (S)`` and ``to_eye (3, *S)``; for the
    whole batch also its segment ``[s_in, s_out]`` in plane units, the planes it samples ``first``
    .. ``last`` (``(S)`` each) and its two :class:`_End` samples at ``s_in`` and ``s_out`` (None in
    the parts that :meth:`take` returns)."""
    iu: torch.Tensor
    iv: torch.Tensor
    first_a: torch.Tensor
    last_a: torch.Tensor
    first_b: torch.Tensor
    last_b: torch.Tensor
    step_world: torch.Tensor | None
    to_eye: torch.Tensor | None
    s_in: torch.Tensor | None = None
    s_out: torch.Tensor | None = None
    first: torch.Tensor | None = None
    last: torch.Tensor | None = None
    ends: tuple | None = None

    def take(self, idx) -> "_Rays":
        """The geometry of batch entries ``idx (N,)`` (tiles, or single rays)."""
        return _Rays(self.iu[idx], self.iv[idx], self.first_a[idx], self.last_a[idx], self.first_b[idx],
                     self.last_b[idx], None if self.step_world is None else self.step_world[idx],
                     None if self.to_eye is None else self.to_eye[:, idx])


def _plane_weight(j: int, last: int) -> float:
    """The weight (plane steps) of plane ``j`` where it is sampled: its interval ``[j - 1/2,
    j + 1/2] ∩ [0, L]``, 1/2 for the end planes (the trapezoid rule), else 1."""
    return 0.5 if j in (0, last) else 1.0


def _picker(flat: torch.Tensor, shape):
    """A function taking the entries ``flat (N,)`` (flat indices into ``shape = (B, h, w)``) of a
    tensor broadcastable to ``shape`` (per ray, per column ``(B, 1, w)`` or per row ``(B, h, 1)``),
    without expanding it: one 1-D gather each."""
    B, h, w = shape
    b, y, x = flat // (h * w), (flat // w) % h, flat % w
    index = {(B, h, w): flat, (B, 1, w): b * w + x, (B, h, 1): b * h + y}

    def pick(t: torch.Tensor) -> torch.Tensor:
        return t.reshape(-1)[index[tuple(t.shape)]]
    return pick


def _make_rays(fac: _Factor, src, iu: torch.Tensor, iv: torch.Tensor, dtype, device, transparent=None) -> _Rays:
    """Rays at intermediate coordinates ``iu``, ``iv`` (float64, broadcasting to ``S``) with their
    segments and end samples.

    A ray samples the planes whose interval lies inside its segment ``[s_in, s_out]`` (the same
    planes for the rays of a column along ``a`` and of a row along ``b``: a separable test). The
    rest of the segment, a piece shorter than a plane step at each end, is one sample with that
    piece's length as weight, taken where the ray enters (leaves) the box: a point on a face,
    reconstructed bilinearly on the face's own grid. A ray that samples no plane (it clips an
    edge or corner between two planes) has its length split between those two samples. The
    weights add up to ``s_out - s_in`` exactly. ``transparent (6,)`` bool (or None): faces whose end
    samples add nothing (see :func:`.skipping._transparent_faces`); those samples are left out."""
    s_in, s_out, along_a, along_b = _segment(fac, iu, iv)
    lo_a, hi_a, first_a, last_a, pa0, sa = along_a
    lo_b, hi_b, first_b, last_b, pb0, sb = along_b
    last = fac.last_plane
    shape = s_in.shape
    length = (s_out - s_in).clamp_(min=0.0)
    j0 = torch.maximum(first_a, first_b)
    j1 = torch.minimum(last_a, last_b)
    some = j0 <= j1
    w_in = torch.where(some, (j0 - 0.5).clamp(min=0.0) - s_in, 0.5 * length).clamp_(min=0.0)
    w_out = torch.where(some, s_out - (j1 + 0.5).clamp(max=float(last)), 0.5 * length).clamp_(min=0.0)
    ends = []
    for entering, s, w_ in ((True, s_in, w_in), (False, s_out, w_out)):
        if transparent is not None and bool(transparent.all()):     # no end sample adds anything
            none = torch.zeros(0, dtype=torch.int64, device=device)
            ends.append(_End(none, none.to(dtype), src.faces[0].new_zeros(src.channels, 0), None, None))
            continue
        rays = (w_ > 0).reshape(-1).nonzero()[:, 0]
        bounds = (lo_a, lo_b) if entering else (hi_a, hi_b)
        # in pieces: each ray's end sample takes ~20 temporary words (a 4096² frame has ~10^7 rays)
        parts = [_end_samples(fac, src, rays[i:i + _END_RAYS], shape, entering, s, w_, bounds, (pa0, sa),
                              (pb0, sb), transparent, dtype, device)
                 for i in range(0, max(len(rays), 1), _END_RAYS)]
        ends.append(parts[0] if len(parts) == 1 else _End(
            torch.cat([e.ray for e in parts]), torch.cat([e.w for e in parts]), torch.cat([e.vals for e in parts], 1),
            None if parts[0].labels is None else torch.cat([e.labels for e in parts]),
            None if parts[0].index is None else torch.cat([e.index for e in parts])))
    steps = _ray_steps(fac, iu, iv)
    step_world, to_eye = (None, None) if steps is None else (steps[0].expand(shape).to(dtype),
                                                              steps[1].expand(3, *shape).to(dtype))
    return _Rays(iu, iv, first_a, last_a, first_b, last_b, step_world, to_eye, s_in, s_out, j0, j1, tuple(ends))


def _end_samples(fac: _Factor, src, idx: torch.Tensor, shape, entering: bool, s, w_, bounds, along_a, along_b,
                 transparent, dtype, device) -> _End:
    """The end samples (see :func:`_make_rays`) of the rays ``idx (N,)`` (flat indices into the batch
    ``shape``) at segment ends ``s`` with weights ``w_`` (broadcasting to ``shape``); ``bounds``: the
    segment's bounds along the two slice axes at that end; ``along_a``, ``along_b``: each axis's
    ``(position at plane 0, slope)``."""
    pick = _picker(idx, shape)
    last = fac.last_plane
    z, slope_a, slope_b = pick(s), pick(along_a[1]), pick(along_b[1])
    pa = (pick(along_a[0]) + slope_a * z).clamp_(0, fac.slice_columns - 1)
    pb = (pick(along_b[0]) + slope_b * z).clamp_(0, fac.slice_rows - 1)
    # the face the point lies on: the bound of the segment (an end slice, or a side face)
    la, lb = pick(bounds[0]), pick(bounds[1])
    on_c = (z <= 0) if entering else (z >= last)
    on_a = ~on_c & ((la >= lb) if entering else (la <= lb))
    on_b = ~on_c & ~on_a
    pa = torch.where(on_a, torch.where((slope_a > 0) == entering, 0.0, fac.slice_columns - 1.0), pa)
    pb = torch.where(on_b, torch.where((slope_b > 0) == entering, 0.0, fac.slice_rows - 1.0), pb)
    zs = (z * fac.plane_spacing).clamp_(0, fac.slices - 1)                      # slice coordinate
    # the point on its face's own grid, placed in the atlas of faces (see _face_atlas)
    face = torch.where(on_c, 4 + int(not entering), torch.where(on_a, (pa > 0).long(), 2 + (pb > 0).long()))
    if transparent is not None:
        keep = ~transparent[face]
        if not bool(keep.all()):
            idx, face, pa, pb, zs, on_a, on_c = (x[keep] for x in (idx, face, pa, pb, zs, on_a, on_c))
            pick = _picker(idx, shape)
    if src.sampler is not None:      # smooth filters: the point through the filter's sampler
        index = torch.empty(len(idx), 3, dtype=dtype, device=device)
        index[:, fac.column_axis], index[:, fac.row_axis], index[:, fac.slice_axis] = pa, pb, zs
        vals = src.reconstruct(index) if len(idx) else index.new_zeros(src.channels, 0)
        return _End(idx, pick(w_).to(dtype), vals, None, index if "position" in src.tf_needs else None)
    x = torch.where(on_a, pb, pa)
    y = torch.where(on_c, pb, zs)
    atlas, ox, aw, ah = src.faces
    g = torch.stack([(x + ox.to(device)[face]) * (2.0 / (aw - 1)) - 1, y * (2.0 / (ah - 1)) - 1], -1)
    g = g.to(dtype).reshape(1, 1, -1, 2)
    vals = F.grid_sample(atlas, g, mode="bilinear", padding_mode="border", align_corners=True)[0, :, 0]
    labels = None
    if src.labels is not None:
        labels = F.grid_sample(src.label_faces[0], g, mode="nearest", padding_mode="border",
                               align_corners=True)[0, 0, 0]
    index = None
    if "position" in src.tf_needs:
        index = torch.zeros(len(idx), 3, dtype=dtype, device=device)
        index[:, fac.column_axis], index[:, fac.row_axis] = pa.to(dtype), pb.to(dtype)
        index[:, fac.slice_axis] = zs.to(dtype)
    return _End(idx, pick(w_).to(dtype), vals, labels, index)
