"""Sampling a stack at continuous index coordinates: the exact gather and the fast samplers.

- :func:`sample_index` is the exact, dtype-generic tensor-product gather (any filter, any derivative
  order, 64 taps for the cubics); the reference method and the tests use it.
- :class:`GridSampler` is the fast path for ray casting: 3-D ``grid_sample`` split into a batch of 2
  (``grid_sample`` threads over the batch only), with nearest and trilinear; the cubic B-splines
  run as 8 trilinear fetches, Catmull-Rom as 27 (:class:`~.fast.FetchSampler`).
- :class:`SlabSampler`: trilinear on the 2-D ``grid_sample`` kernel.
Index coordinates are ``(..., 3)`` in (x, y, z) = (k, j, i) order. Coordinates outside the grid are
clamped to it (a sample beyond a face takes the value on the face), so a ray that enters exactly on
a face sees the face.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F

from .fast import FETCH_FILTERS, FetchSampler
from .slice_fetch import SliceFetchSampler
from .kernels import PREFILTERED, check_source, mirror_index
from .kernels import taps_of
from .kernels import weights as kernel_weights


def sample_index(data: torch.Tensor, index: torch.Tensor, *, filter: str = "trilinear",
                 derivative=(0, 0, 0), coefficients: bool = False, chunk: int = 1 << 18,
                 dtype: torch.dtype | None = None) -> torch.Tensor:
    """Exact separable reconstruction at continuous index coordinates.

    Args:
        data: ``(D, H, W)`` or ``(C, D, H, W)``: the samples, or for the prefiltered filters the
            B-spline coefficients (:func:`~.prefilters.source_for`).
        index: ``(..., 3)`` index coordinates in (x, y, z) order (clamped to the grid).
        filter: one of :data:`FILTERS`.
        derivative: derivative order along (x, y, z) in index units (nearest: all zero).
        coefficients: ``data`` holds prefiltered coefficients; required for the prefiltered
            filters (a ``ValueError`` otherwise: raw data under their name would be the blurring
            plain B-spline). Their taps beyond a face are mirrored, the other filters' clamped.
        chunk: points per gather (bounded further so a gather holds at most 2^24 taps).
        dtype: the dtype of the coordinates, weights and sums (default ``data``'s): float64 over
            float32 data is exact to float64 (the gathered taps are cast, which loses nothing),
            without a float64 copy of the data.
    Returns:
        ``(...)`` for 3-D data or ``(C, ...)`` for 4-D data, in ``dtype``.
    """
    check_source(filter, coefficients)
    squeeze = data.dim() == 3
    stack = data[None] if squeeze else data
    c, d, h, w = stack.shape
    flat_data = stack.reshape(c, -1)

    def gather(iz, iy, ix):
        flat = (iz * h + iy) * w + ix
        return flat_data[:, flat.reshape(-1)].reshape(c, *flat.shape)

    out = tap_sums(gather, index, (d, h, w), filter=filter, derivative=derivative, channels=c,
                   dtype=data.dtype if dtype is None else dtype, device=data.device, chunk=chunk)
    return out[0] if squeeze else out


def tap_sums(gather, index: torch.Tensor, shape, *, filter: str, derivative=(0, 0, 0), channels: int = 1,
             dtype: torch.dtype, device=None, chunk: int = 1 << 18) -> torch.Tensor:
    """The tensor-product sum of :func:`sample_index` over any field given at the grid points.

    ``gather(iz, iy, ix)`` takes integer tap indices (each ``(n, taps, taps, taps)``, broadcast
    shapes allowed; in range) and returns the field there, ``(channels, n, taps, taps, taps)`` (any
    dtype: cast to ``dtype``). ``index`` ``(..., 3)`` (x, y, z), clamped to the grid of ``shape``
    ``(D, H, W)``; taps beyond a face mirrored for the prefiltered filters, else clamped.
    Returns ``(channels, ...)`` in ``dtype``."""
    d, h, w = shape
    mirror = filter in PREFILTERED
    idx = index.reshape(-1, 3).to(dtype)
    out = torch.empty(channels, idx.shape[0], dtype=dtype, device=device)
    sizes = (w, h, d)
    hi = torch.tensor([float(n - 1) for n in sizes], dtype=idx.dtype, device=idx.device)
    chunk = max(1, min(chunk, (1 << 24) // taps_of(filter)[1] ** 3))  # bounds the (chunk, taps³) gather
    for start in range(0, idx.shape[0], chunk):
        p = torch.minimum(idx[start:start + chunk].clamp_min(0), hi)
        if filter == "nearest":
            if any(derivative):
                out[:, start:start + chunk] = 0
                continue
            q = [p[:, a].round().clamp(0, sizes[a] - 1).long() for a in range(3)]
            out[:, start:start + chunk] = gather(q[2], q[1], q[0]).to(dtype)
            continue
        taps_idx, weights = [], []
        for a in range(3):
            base = p[:, a].floor()
            # keep the last sample exact: at x = n-1 use the cell [n-2, n-1] with t = 1
            base = base.clamp(0, max(sizes[a] - 2, 0))
            t = p[:, a] - base
            wa = kernel_weights(t, filter, derivative[a])
            first = taps_of(filter)[0]
            offs = torch.arange(first, first + wa.shape[1], device=p.device)
            ia = base.long()[:, None] + offs
            ia = mirror_index(ia, sizes[a]) if mirror else ia.clamp(0, sizes[a] - 1)
            taps_idx.append(ia)
            weights.append(wa)
        ix, iy, iz = taps_idx
        wx, wy, wz = weights
        wgt = wz[:, :, None, None] * wy[:, None, :, None] * wx[:, None, None, :]
        n = wgt.shape[0]
        vals = gather(iz[:, :, None, None], iy[:, None, :, None], ix[:, None, None, :]).to(dtype)
        out[:, start:start + chunk] = (vals.reshape(channels, n, -1) * wgt.reshape(1, n, -1)).sum(-1)
    return out.reshape(channels, *index.shape[:-1])


# -- the fast path --------------------------------------------------------------------------------
class GridSampler:
    """Samples a ``(C, D, H, W)`` stack at index coordinates with 3-D ``grid_sample``.

    The stack is viewed as a batch of two (``grid_sample`` parallelizes over the batch only), so
    one call keeps two cores busy; build it once per volume (it is cached by the callers).
    """

    def __init__(self, stack: torch.Tensor, *, filter: str = "trilinear", coefficients: bool = False):
        check_source(filter, coefficients)
        if stack.dim() == 3:
            stack = stack[None]
        self.channels, d, h, w = stack.shape
        self.filter = filter
        self.coefficients = coefficients
        self.stack = stack
        # the cubics: trilinear fetches (same coordinates as this sampler's)
        self.fetch = FetchSampler(stack, filter=filter, coefficients=coefficients) \
            if filter in FETCH_FILTERS else None
        self.batched = stack[None].expand(2, *stack.shape)  # a view: grid_sample reads strides
        # index -> normalized [-1, 1] (align_corners=True); a 1-sample axis maps everything to 0
        self.scale = torch.tensor([2.0 / (n - 1) if n > 1 else 0.0 for n in (w, h, d)],
                                  dtype=stack.dtype, device=stack.device)
        self.shift = (self.scale > 0).to(stack.dtype)

    def to_index(self, grid: torch.Tensor) -> torch.Tensor:
        """This sampler's coordinates ``(..., 3)`` back to index coordinates."""
        safe = torch.where(self.scale > 0, self.scale, torch.ones_like(self.scale))
        return (grid + self.shift) / safe

    def __call__(self, grid: torch.Tensor) -> torch.Tensor:
        """Normalized coordinates ``(R, S, 3)`` -> samples ``(C, R, S)``.

        The cubic filters take trilinear fetches (:class:`~.fast.FetchSampler`)."""
        r, s, _ = grid.shape
        if self.fetch is not None:
            return self.fetch(grid)
        mode = "nearest" if self.filter == "nearest" else "bilinear"
        if r % 2 == 0 and r > 1:
            g = grid.reshape(2, r // 2, s, 1, 3)
            out = F.grid_sample(self.batched, g, mode=mode, padding_mode="border", align_corners=True)
            # (2, C, r/2, s, 1) -> (C, r, s)
            return out[..., 0].permute(1, 0, 2, 3).reshape(self.channels, r, s)
        g = grid.reshape(1, r, s, 1, 3)
        out = F.grid_sample(self.stack[None], g, mode=mode, padding_mode="border", align_corners=True)
        return out[0, :, :, :, 0]

    def sample_planes(self, planes: torch.Tensor) -> torch.Tensor:
        """Coordinates as planes ``(3, R, S)`` -> ``(C, R, S)`` (the layout the ray caster uses)."""
        return self(planes.movedim(0, -1))


class SlabSampler:
    """Trilinear sampling as one bilinear 2-D ``grid_sample`` over slice pairs (the fast path).

    Slices ``z`` and ``z + 1`` are stacked as channels of one tall 2-D image ``(2C, D·H, W)``;
    a sample at index ``(x, y, z)`` reads both slices bilinearly at row ``y + floor(z)·H`` and lerps
    by ``frac(z)`` — exactly trilinear interpolation, but on 2-D ``grid_sample``'s vectorized,
    threaded kernel (about twice the rate of the 3-D kernel here). Coordinates arrive as
    ``(x_normalized, y_index, z_index)`` (see :attr:`scale` / :attr:`shift`). The tall image's
    row coordinate is float32: about 1e-7·D·H rows of jitter (0.004 voxel at 256³).
    """

    def __init__(self, stack: torch.Tensor):
        if stack.dim() == 3:
            stack = stack[None]
        self.channels, d, h, w = stack.shape
        self.filter = "trilinear"
        self.d, self.h, self.w = d, h, w
        self.image = self._pair_image(stack)
        self.row_scale = 2.0 / (d * h - 1) if d * h > 1 else 0.0
        # coordinates: x normalized, y pre-scaled to the tall image's normalized rows of slice 0,
        # z in index units (its integer part selects the slice pair)
        self.scale = torch.tensor([2.0 / (w - 1) if w > 1 else 0.0, self.row_scale, 1.0], dtype=stack.dtype,
                                  device=stack.device)
        self.shift = torch.tensor([1.0 if w > 1 else 0.0, 1.0 if self.row_scale else 0.0, 0.0],
                                  dtype=stack.dtype, device=stack.device)
        self._slice_rows = torch.tensor(float(h) * self.row_scale, dtype=stack.dtype, device=stack.device)

    def _pair_image(self, stack: torch.Tensor) -> torch.Tensor:
        """The slice-pair image ``(2, 2C, D·H, W)`` (batch of two by stride 0) of ``stack``; sets
        :attr:`stack` to a view of its first ``C`` channels, so the sampler keeps one copy.

        One channel: a single copy of the slices with a spare copy of the last one at its end, and
        the second channel a view of the same memory one slice further on (``grid_sample`` reads
        the strides; the spare slice pairs slice ``D-1`` with itself), about one stack in memory.
        Several channels cannot share memory that way (channel and pair offsets would need two
        strides along one axis): the pair image is written in place, twice the stack."""
        c, d, h, w = stack.shape
        if c == 1:
            buf = torch.empty((d + 1) * h * w, dtype=stack.dtype, device=stack.device)
            body = buf[:d * h * w].view(1, d, h, w)
            body.copy_(stack)
            buf[d * h * w:].view(h, w).copy_(stack[0, -1])
            self.stack = body
            return buf.as_strided((2, 2, d * h, w), (0, h * w, w, 1))
        pair = torch.empty(2 * c, d, h, w, dtype=stack.dtype, device=stack.device)
        pair[:c].copy_(stack)
        pair[c:, :-1].copy_(stack[:, 1:])
        pair[c:, -1].copy_(stack[:, -1])
        self.stack = pair[:c]
        return pair.view(1, 2 * c, d * h, w).expand(2, -1, -1, -1)  # grid_sample reads the batch's stride 0

    to_index = GridSampler.to_index

    def __call__(self, grid: torch.Tensor) -> torch.Tensor:
        """``(R, S, 3)`` coordinates in this sampler's convention -> ``(C, R, S)``. ``grid`` is used
        as scratch space (its y and z channels are overwritten)."""
        return self.sample_planes(grid.movedim(-1, 0))

    def sample_planes(self, planes: torch.Tensor) -> torch.Tensor:
        """Coordinates as planes ``(3, R, S)`` (x, y, z; the layout the ray caster builds them in,
        with contiguous rows) -> ``(C, R, S)``. ``planes`` is scratch space (y and z are overwritten)."""
        _, r, s = planes.shape
        x, y, z = planes[0], planes[1], planes[2]
        # floor, with rounding noise below 0 mapped to slice 0 (what truncation gives for z > -1, but
        # floor is vectorised here and trunc is not: 0.4 against 1.55 ns a sample); the last pair
        # (slice D-1 with itself) serves z at or a rounding error past the far face: no upper clamp
        i0 = z.floor().clamp_min_(0)
        fz = z.sub_(i0)
        y.addcmul_(i0, self._slice_rows)  # row of slice i0 in the tall image
        # a batch of two only helps when intra-op threads split it; with one thread it is a copy
        batch = 2 if (r % 2 == 0 and r > 1 and torch.get_num_threads() > 1) else 1
        grid = planes[:2].movedim(0, -1)  # a strided view: grid_sample reads it as fast as a copy
        out = F.grid_sample(self.image[:batch], grid.reshape(batch, r // batch, s, 2), mode="bilinear",
                            padding_mode="border", align_corners=True)
        c = self.channels
        out = torch.lerp(out[:, :c], out[:, c:], fz.reshape(batch, 1, r // batch, s))  # (batch, C, r/b, s)
        return out[0] if batch == 1 else out.transpose(0, 1).reshape(c, r, s)


def make_sampler(stack: torch.Tensor, filter: str, *, coefficients: bool = False):
    """The fastest sampler for ``filter``: :class:`SlabSampler` for trilinear,
    :class:`~.slice_fetch.SliceFetchSampler` for the cubics (the trilinear-fetch plans of
    :class:`~.fast.FetchSampler` as 2-D bilinear fetches of the slices), :class:`~.fast.FetchSampler`
    for the quintic (27 trilinear fetches per value), else :class:`GridSampler` (nearest).

    ``stack`` ``(C, D, H, W)`` or ``(D, H, W)``; for the prefiltered filters it must hold their
    coefficients (:func:`~.prefilters.source_for`) and ``coefficients=True``."""
    check_source(filter, coefficients)
    if filter == "trilinear":
        return SlabSampler(stack)
    if filter == "quintic_bspline_interp":
        # its coefficients grow large (the two-pole prefilter): the mosaic's float32 coordinate
        # rounding would cost it the 1e-5 agreement with the gather that the trilinear form keeps
        return FetchSampler(stack, filter=filter, coefficients=coefficients)
    if filter in FETCH_FILTERS:
        return SliceFetchSampler(stack, filter=filter, coefficients=coefficients)
    return GridSampler(stack, filter=filter)


