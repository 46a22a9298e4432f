"""View-independent slice stacks, cached on the volume: the fields (or LUT coordinates, or pre-
classified RGBA) as slices along the principal axis, the in-between planes, the face atlas and the
lookup tables."""
from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from ... import reconstruction as rec
from ...reconstruction.fast import pad_stack
from ...classify import classify_grid
from ...transfer import corrected_opacity_from_log, log_transmittance

# cache the oversampled sample planes up to this many elements (512 MiB of float32: a 256³ frame's
# shaded planes; a 512³ volume's are interpolated per chunk, so its frame holds the volume and the
# slice stack only)
_PLANES_MAX = 1 << 27
# keep a slice stack with its gradient channels up to this many elements (a 256³ shaded stack);
# beyond, the gradient is differenced from the data per chunk (a shaded 512³ stack would be 4x
# the volume)
_STACK_MAX = 1 << 27


def _slice_view(fields: torch.Tensor, c: int, a: int, b: int) -> torch.Tensor:
    """``(C, D, H, W)`` fields viewed as a slice stack ``(n_c, C, n_b, n_a)`` (index axis i is data
    dim 2 - i; a permuted view, no copy)."""
    return fields.permute(3 - c, 0, 3 - b, 3 - a)


def _to_slices(fields: torch.Tensor, c: int, a: int, b: int) -> torch.Tensor:
    """``(C, D, H, W)`` fields -> slice stack ``(n_c, C, n_b, n_a)``, contiguous."""
    return _slice_view(fields, c, a, b).contiguous()


def _lut_bins(scene, opts) -> int:
    """Bins of the lookup table: ``opts.lut_bins``, or 4096 across the TF's domain."""
    if opts.lut_bins is not None:
        return opts.lut_bins
    lo, hi = scene.volume.value_range
    domain = getattr(scene.transfer, "domain", (lo, hi))
    width = domain[1] - domain[0]
    if not (hi > lo and width > 0):
        return 4096
    return int(min(max(math.ceil(4096 * (hi - lo) / width), 4096), 65536))


def _lut_map(vol, bins: int) -> tuple[float, float]:
    """``(lo, scale)``: value v -> LUT coordinate ``(v - lo)·scale + 1.5``; truncation gives the
    nearest of ``bins`` bins over the data range, offset by 1 (index 0 is the transparent sentinel)."""
    lo, hi = vol.value_range
    return lo, ((bins - 1) / (hi - lo) if hi > lo else 0.0)


@dataclass
class _Source:
    """What the planes are resampled from. ``kind``: "lut" (LUT coordinates, see :func:`_lut_map`),
    "value" (raw values), "rgba" (pre-classified) or "fields" (raw value, then the gradient and
    Hessian channels the TF or shading needs); ``ch``: channel of "gradient" (3) and "hessian" (6:
    xx, xy, xz, yy, yz, zz) where present. ``stack (n_c, C, n_b, n_a)``; ``planes (n_pos, C, n_b,
    n_a)`` (the stack, the stack with in-between planes, or None: interpolated per chunk);
    ``faces``: the stack on the box's six faces, as an atlas (see :func:`_face_atlas`);
    ``labels (n_c, 1, n_b, n_a)`` and their ``label_faces`` atlas when the TF reads labels.

    ``gradient_from``: None, or (where a stack with its gradient channels would exceed
    ``_STACK_MAX`` elements, e.g. a shaded 512³ frame) the ``(data (D, H, W), spacing)`` the
    gradient channels are computed from per chunk (:func:`_gradient_slices`): the stack then holds
    the first ``ch["gradient"]`` channels only, the faces and the resampled planes all ``channels``."""
    kind: str
    channels: int
    ch: dict
    stack: torch.Tensor
    planes: torch.Tensor | None
    faces: tuple
    labels: torch.Tensor | None
    label_faces: tuple | None
    tf_needs: frozenset
    gradient_from: tuple | None = None
    sampler: object = None
    lut: tuple | None = None
    filtered: tuple | None = None

    def reconstruct(self, index: torch.Tensor) -> torch.Tensor:
        """Smooth filters: the fields at index coordinates ``index (N, 3)`` (x, y, z) through the
        filter's sampler -> ``(C, N)``, the value as a LUT coordinate for kind "lut" (clamped to
        the table's rows: the filters overshoot the data's range)."""
        return self.to_lut(self.sampler.derivatives_index(index, [(0, 0, 0)])[0])

    def to_lut(self, out: torch.Tensor) -> torch.Tensor:
        """Smooth filters' fields ``(C, ...)`` with the value made a LUT coordinate for kind "lut"
        (in place; see :meth:`reconstruct`)."""
        if self.lut is not None:
            lo, sc, bins = self.lut
            out[0].sub_(lo).mul_(sc).add_(1.5).clamp_(1.0, bins + 1.0)
        return out


def _faces(stack: torch.Tensor) -> list:
    """The box's six faces of a slice stack ``(n_c, C, n_b, n_a)``, each ``(C, rows, columns)``, in
    :func:`_face_atlas` order."""
    return [stack[:, :, :, 0].permute(1, 0, 2), stack[:, :, :, -1].permute(1, 0, 2),
            stack[:, :, 0, :].permute(1, 0, 2), stack[:, :, -1, :].permute(1, 0, 2), stack[0], stack[-1]]


def _face_atlas(stack: torch.Tensor, faces: list | None = None):
    """The box's six faces of a slice stack ``(n_c, C, n_b, n_a)`` (or the six ``faces`` given, see
    :func:`_faces`) side by side in one 2-D image, so
    that one ``grid_sample`` reconstructs points on any face: ``(atlas (1, C, H, W), ox (6,), W, H)``.
    Face ``f`` starts at column ``ox[f]`` (a 1-pixel gap between faces keeps bilinear taps apart):
    0, 1 the faces a = 0, n_a - 1 (rows: slice, columns: b), 2, 3 the faces b = 0, n_b - 1 (slice,
    a), 4, 5 the end slices (b, a)."""
    if faces is None:
        faces = _faces(stack)
    h = max(f.shape[1] for f in faces)
    widths = [f.shape[2] for f in faces]
    ox = torch.tensor([sum(widths[:i]) + i for i in range(6)], dtype=torch.float64)
    atlas = torch.zeros(1, faces[0].shape[0], h, sum(widths) + 5, dtype=stack.dtype, device=stack.device)
    for f, x0 in zip(faces, ox.tolist()):
        atlas[0, :, :f.shape[1], int(x0):int(x0) + f.shape[2]] = f
    return atlas, ox, atlas.shape[-1], h


def _source(scene, opts, pl, fac, kind: str, stats, dtype) -> _Source:
    vol, tf = scene.volume, scene.transfer
    shaded = pl.shading and kind in ("lut", "rgba")
    with_grad = shaded or (kind == "fields" and pl.gradient)
    with_hess = kind == "fields" and pl.hessian
    ch = {}
    n = 4 if kind == "rgba" else 1
    if with_grad:
        ch["gradient"] = n
        n += 3
    if with_hess:
        ch["hessian"] = n
        n += 6
    if opts.filter != "trilinear":
        return _filtered_source(scene, opts, fac, kind, n, ch, with_grad, stats, dtype)
    # a stack too large to keep with its gradient channels (a shaded 512³ frame: 4 channels, 4x
    # the volume) keeps the values only; the gradient is differenced per chunk from the data
    derive = with_grad and not with_hess and n * vol.data.numel() > _STACK_MAX
    gradient_from = (vol.data, vol.spacing) if derive else None
    n_stack = ch["gradient"] if derive else n
    key = ("shearwarp", kind, fac.slice_axis, with_grad, with_hess, dtype,
           _lut_bins(scene, opts) if kind == "lut" else None, tf.key if kind == "rgba" else None, derive)

    def build():
        # each part is written straight into its channels of the slice stack: no volume-sized
        # temporaries beside the volume and the stack (the memory a 512³ frame may hold)
        c, a, b = fac.slice_axis, fac.column_axis, fac.row_axis
        dims = vol.data.shape
        stack = torch.empty(dims[2 - c], n_stack, dims[2 - b], dims[2 - a], dtype=dtype, device=vol.data.device)

        def put(ch0: int, fields: torch.Tensor):
            stack[:, ch0:ch0 + fields.shape[0]].copy_(_slice_view(fields, c, a, b))

        if kind == "lut":
            lo, sc = _lut_map(vol, _lut_bins(scene, opts))
            put(0, vol.data[None])
            stack[:, :1].sub_(lo).mul_(sc).add_(1.5)
        elif kind in ("value", "fields"):
            put(0, vol.data[None])
        else:
            put(0, _classify_grid(vol, tf, dtype))
        if derive:
            faces = _faces(stack)
            for f, g in enumerate(_gradient_faces(vol.data, vol.spacing, c, a, b)):
                faces[f] = torch.cat([faces[f], g.to(dtype)], 0)
            return stack, _face_atlas(stack, faces)
        if with_grad:
            put(ch["gradient"], stats.cached(vol, ("gradient", "central", vol.data.dtype),
                                             lambda: rec.grid_gradient(vol)))
        if with_hess:
            hs = stats.cached(vol, ("hessian", "central", vol.data.dtype), lambda: rec.grid_hessian(vol))
            for i, (r, q) in enumerate(((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))):
                put(ch["hessian"] + i, hs[r, q][None])
        return stack, _face_atlas(stack)

    stack, faces = stats.cached(vol, key, build)
    planes = None if derive else _planes(stack, fac, stats, vol, key)
    labels = label_faces = None
    if "labels" in tf.needs and kind == "fields":
        def build_labels():
            lab = _to_slices(vol.labels.to(dtype)[None], fac.slice_axis, fac.column_axis, fac.row_axis)
            return lab, _face_atlas(lab)
        labels, label_faces = stats.cached(vol, ("shearwarp", "labels", fac.slice_axis, dtype), build_labels)
    return _Source(kind, n, ch, stack, planes, faces, labels, label_faces, tf.needs, gradient_from)


def _filtered_source(scene, opts, fac, kind, n, ch, with_grad, stats, dtype) -> _Source:
    """The source of the smooth filters: one sampler over the value (data, or the prefiltered
    filters' coefficients) and the central-difference gradient through the same filter (its
    coefficients for the prefiltered ones), cached per filter, for single rays and end samples;
    and for the tiles the same stack as padded slices (``filtered``: ``(slices (n_c + 2p, C,
    n_b + 2p, n_a + 2p), filter, p)``, the filter's boundary rule applied to the ``p`` samples
    its taps reach beyond the grid, see :func:`.resample._separable`), cached per slice axis."""
    vol, tf = scene.volume, scene.transfer
    filt = opts.filter
    pre = rec.is_prefiltered(filt)

    def value():
        if not pre:
            return vol.data
        return stats.timed_build(vol, ("bspline_coefficients", rec.PREFILTERED[filt]),
                                 lambda: rec.source_for(vol, filt))

    def gradient():
        if not pre:
            return stats.cached(vol, ("gradient", "central", vol.data.dtype), lambda: rec.grid_gradient(vol))
        return stats.timed_build(vol, ("bspline_coefficients", rec.PREFILTERED[filt], "central_gradient"),
                                 lambda: rec.central_gradient_source(vol, filt))

    names = ("value", "gx", "gy", "gz") if with_grad else ("value",)
    key = ("sampler", names, filt, "post", None, dtype)      # the ray caster's key for the same sampler
    sampler = stats.cached(vol, key, lambda: rec.make_sampler(
        torch.cat([value().to(dtype)[None]] + ([gradient().to(dtype)] if with_grad else []), 0), filt,
        coefficients=pre))
    lut = None
    if kind == "lut":
        bins = _lut_bins(scene, opts)
        lo, sc = _lut_map(vol, bins)
        lut = (lo, sc, bins)
    pad = rec.halo_of(filt)

    def padded_slices():
        # in slice layout: the fetch sampler's own padded stack where it keeps one, else
        # the whole stack padded once here (a transient copy)
        kept = getattr(sampler, "padded", None)
        padded = kept[0] if kept is not None and kept.shape[-1] == sampler.stack.shape[-1] + 2 * pad else \
            pad_stack(sampler.stack, rec.boundary_of(filt), pad)
        return _to_slices(padded, fac.slice_axis, fac.column_axis, fac.row_axis)

    slices = stats.cached(vol, ("shearwarp", "filtered_slices", key, fac.slice_axis), padded_slices)
    return _Source(kind, n, ch, None, None, None, None, None, tf.needs, None, sampler, lut, (slices, filt, pad))


def _gradient_slices(data: torch.Tensor, spacing, c: int, a: int, b: int, k0: int, k1: int, rect) -> torch.Tensor:
    """The central-difference gradient (``rec.central_differences`` of the whole volume, element for
    element: the block read reaches one sample beyond on every side, so its one-sided borders are
    the volume's) of slices ``k0 .. k1`` within ``rect = (r0, r1, c0, c1)`` (inclusive slice rows
    and columns), in slice layout ``(k1 - k0 + 1, 3, r1 - r0 + 1, c1 - c0 + 1)``.

    Shape:
        data: ``(D, H, W)``; index axis i is data dim ``2 - i``.
    """
    r0, r1, c0, c1 = rect
    want = {c: (k0, k1), a: (c0, c1), b: (r0, r1)}
    read, crop = [None] * 3, [None] * 3
    for axis, (lo, hi) in want.items():
        n = data.shape[2 - axis]
        lo_r, hi_r = max(lo - 1, 0), min(hi + 1, n - 1)
        read[2 - axis] = slice(lo_r, hi_r + 1)
        crop[2 - axis] = slice(lo - lo_r, hi - lo_r + 1)
    g = rec.central_differences(data[tuple(read)], spacing)[(slice(None), *crop)]
    return _slice_view(g, c, a, b)


def _gradient_faces(data: torch.Tensor, spacing, c: int, a: int, b: int) -> list:
    """The gradient on the box's six faces (:func:`_faces` order), each ``(3, rows, columns)``."""
    n_c, n_a, n_b = (data.shape[2 - i] for i in (c, a, b))
    full = (0, n_b - 1, 0, n_a - 1)
    # a face at a time: its gradient is differenced from the face and its neighbour layer
    return [_gradient_slices(data, spacing, c, a, b, 0, n_c - 1, (0, n_b - 1, 0, 0))[:, :, :, 0].permute(1, 0, 2),
            _gradient_slices(data, spacing, c, a, b, 0, n_c - 1, (0, n_b - 1, n_a - 1, n_a - 1))[:, :, :, 0].permute(1, 0, 2),
            _gradient_slices(data, spacing, c, a, b, 0, n_c - 1, (0, 0, 0, n_a - 1))[:, :, 0, :].permute(1, 0, 2),
            _gradient_slices(data, spacing, c, a, b, 0, n_c - 1, (n_b - 1, n_b - 1, 0, n_a - 1))[:, :, 0, :].permute(1, 0, 2),
            _gradient_slices(data, spacing, c, a, b, 0, 0, full)[0],
            _gradient_slices(data, spacing, c, a, b, n_c - 1, n_c - 1, full)[0]]


def _planes(stack, fac, stats, vol, key):
    """The sample planes ``(n_pos, C, n_b, n_a)``: the stack (one plane per slice), the cached stack
    with ``m - 1`` interpolated planes between slices, or None (interpolated per chunk: planes
    between slices, or more than ``_PLANES_MAX`` elements)."""
    m = fac.planes_per_slice
    if m == 1:
        return stack
    if m is None or stack.numel() * m > _PLANES_MAX:
        return None

    def planes():
        out = torch.empty((fac.planes,) + tuple(stack.shape[1:]), dtype=stack.dtype, device=stack.device)
        out[::m] = stack
        for r in range(1, m):
            torch.lerp(stack[:-1], stack[1:], r / m, out=out[r::m])
        return out

    return stats.cached(vol, key + ("planes", m), planes)


def _classify_grid(vol, tf, dtype) -> torch.Tensor:
    """Pre-classification: RGBA at every grid point, ``(4, D, H, W)`` (:func:`toolkit.classify.classify_grid`)."""
    return classify_grid(vol, tf).movedim(-1, 0).to(dtype).contiguous()


def _lut_table(scene, opts, dtype) -> torch.Tensor:
    """``(bins + 2, 4)`` float64: r, g, b, ln(1 - α) per opacity unit distance at the bin centres;
    row 0 is the transparent sentinel, the last row repeats the top bin (rounding guard)."""
    vol, tf = scene.volume, scene.transfer

    def build():
        lo, sc = _lut_map(vol, bins)
        j = torch.arange(bins, dtype=torch.float64)
        values = lo + j / sc if sc > 0 else torch.full_like(j, lo)
        rgba = tf.classify(values)
        rows = torch.cat([rgba[:, :3], log_transmittance(rgba[:, 3:])], 1)
        return torch.cat([torch.zeros(1, 4, dtype=torch.float64), rows, rows[-1:]], 0)

    bins = _lut_bins(scene, opts)
    return vol.cached(("shearwarp", "lut_table", tf.key, bins), build)


def _frame_table(base: torch.Tensor, ratio: float, dtype) -> torch.Tensor:
    """Per-frame table ``(L, 4)``: opacity-weighted colour α'·(r, g, b) and transmittance 1 - α' for
    a step of ``ratio`` opacity unit distances (the sentinel row: 0, 0, 0, 1)."""
    trans = torch.exp(base[:, 3] * ratio)
    alpha = corrected_opacity_from_log(base[:, 3], ratio)
    return torch.cat([base[:, :3] * alpha[:, None], trans[:, None]], 1).to(dtype).contiguous()
