"""Tricubic B-spline evaluation as 8 trilinear fetches (Sigg & Hadwiger, GPU Gems 2, ch. 20),
and the quintic likewise.

Along one axis at fractional offset ``t`` the cubic B-spline weights ``w0..w3`` of the taps
``b-1 .. b+2`` are all positive, so each pair collapses into one linear interpolation:
``w0 c[b-1] + w1 c[b] = g0 · lerp(c, b - 1 + w1/g0)`` with ``g0 = w0 + w1`` (and ``g1 = w2 + w3``
at ``b + 1 + w3/g1``). The tensor product of the two per-axis fetches gives 8 trilinear fetches
instead of 64 taps, which ``F.grid_sample`` does in one call. The first-derivative weights keep a
sign per pair (``w0', w1' <= 0 <= w2', w3'``, ``g0' = -g1'``), so the same pairing holds. The
second-derivative weights ``(1-t, 3t-2, 1-3t, t)`` change sign inside a pair; they are the tent
over second differences, ``w'' · c = lerp(c, b-1+t) - 2 lerp(c, b+t) + lerp(c, b+1+t)``: three
fetches along that axis (12 for a pure second derivative, 8 for a mixed one).

The quintic B-spline (6 taps per axis) groups the same way where signs allow: its value weights
are all positive (3 fetches per axis, 27 in all instead of 216 taps); its first and second
derivative weights change sign between (resp. inside) the two middle taps, which are fetched
alone (4 per axis).

The stack is padded once by the taps' reach beyond the cell (1 sample per side for the cubic, 2 for
the quintic; mirrored for the prefiltered filters, repeated for the plain B-spline over raw data:
the boundaries of :func:`~.sampling.sample_index`), and coordinates are clamped to the grid, so the
fetches never leave the padded volume and the result equals the 64-tap (216-tap) gather, its exact
twin, up to float rounding.

Catmull-Rom (:class:`FetchSampler`) has negative outer weights (``w0, w3 <= 0 <= w1, w2`` for the
value), so only its middle pair collapses: 3 fetches per axis, 27 per value instead of 64 taps; its
derivative weights change sign inside every pair and are fetched tap by tap (4 per axis). Its
boundary is the clamped one of the gather (the edge sample repeated).

:class:`~.slice_fetch.SliceFetchSampler` evaluates the same fetch plans by 2-D bilinear fetches (see
that module); :class:`FetchSampler` stays as the trilinear form, its twin, and the quintic's sampler.
"""
from __future__ import annotations


import torch
import torch.nn.functional as F

from .kernels import BSPLINE_DEGREE, BSPLINE_FAMILY, boundary_of, bspline_weights, check_source, mirror_index, \
    quintic_weights
from .kernels import weights as kernel_weights

# the filters evaluated by trilinear fetches, and their per-axis kernel: the B-spline degree, or
# "cr" for Catmull-Rom (4 taps like the cubic, other sign pattern)
FETCH_FILTERS = BSPLINE_FAMILY + ("catmull_rom",)

# Per-axis fetch groups by (degree, derivative order): adjacent taps whose weights share a sign
# collapse into one linear fetch, a lone tap is a fetch at its integer position. The cubic second
# derivative is the exception: the tent over second differences (see the module docstring).
_GROUPS = {
    (3, 0): ((0, 1), (2, 3)),
    (3, 1): ((0, 1), (2, 3)),
    (5, 0): ((0, 1), (2, 3), (4, 5)),
    (5, 1): ((0, 1), (2,), (3,), (4, 5)),   # β5' changes sign between taps 2 and 3
    (5, 2): ((0, 1), (2,), (3,), (4, 5)),   # β5'' changes sign inside taps 2 and 3
    ("cr", 0): ((0,), (1, 2), (3,)),         # w0, w3 <= 0 <= w1, w2 on [0, 1]
    ("cr", 1): ((0,), (1,), (2,), (3,)),     # w0' and w3' change sign inside [0, 1]
    ("cr", 2): ((0,), (1,), (2,), (3,)),
}


def pad_stack(stack: torch.Tensor, boundary: str, pad: int = 1) -> torch.Tensor:
    """``(C, D, H, W)`` -> ``(C, D+2p, H+2p, W+2p)``: ``pad`` samples more per side, mirrored
    (``c[-1] = c[1]``) or repeated (``c[-1] = c[0]``)."""
    out = stack
    for axis in (1, 2, 3):
        n = stack.shape[axis]
        i = torch.arange(-pad, n + pad, device=stack.device)
        i = mirror_index(i, n) if boundary == "mirror" else i.clamp(0, n - 1)
        out = out.index_select(axis, i)
    return out.contiguous()


def _axis_plan(x: torch.Tensor, n: int, order: int, degree=3):
    """Fetch positions and weights ``(k, N)`` along one axis for index coordinates ``x (N,)``.

    ``degree``: 3 or 5 (the B-splines) or ``"cr"`` (Catmull-Rom). Positions are in the padded
    volume's index units: original index + pad, the taps' reach beyond the cell (1 for the cubics,
    2 for the quintic)."""
    x = x.clamp(0, n - 1)
    base = x.floor().clamp(0, max(n - 2, 0))
    t = x - base
    first = -2 if degree == 5 else -1    # the first tap's offset from floor
    pad = -first
    if degree == "cr":
        w = kernel_weights(t, "catmull_rom", order)
    elif degree == 3 and order == 2:
        # w'' c = lerp(c, b-1+t) - 2 lerp(c, b+t) + lerp(c, b+1+t)
        pos = torch.stack([base + t + (first + pad + o) for o in range(3)], 0)
        wgt = torch.stack([torch.full_like(t, v) for v in (1.0, -2.0, 1.0)], 0)
        return pos, wgt
    else:
        w = bspline_weights(t, order) if degree == 3 else quintic_weights(t, order)
    pos, wgt = [], []
    for g in _GROUPS[(degree, order)]:
        at = base + (first + pad + g[0])
        if len(g) == 1:
            pos.append(at)
            wgt.append(w[:, g[0]])
            continue
        total = w[:, g[0]] + w[:, g[1]]
        # same-sign pairs vanish only where both weights do: any position serves there
        safe = torch.where(total != 0, total, torch.ones_like(total))
        pos.append(at + w[:, g[1]] / safe)
        wgt.append(total)
    return torch.stack(pos, 0), torch.stack(wgt, 0)


class FetchSampler:
    """A separable filter of a ``(C, D, H, W)`` stack by trilinear fetches: 8 per value for the
    cubic B-splines, 27 for the quintic and for Catmull-Rom (:data:`FETCH_FILTERS`).

    Same coordinate conventions as :class:`~.sampling.GridSampler` (``grid_sample``'s normalized
    coordinates for ``align_corners=True`` over the unpadded stack: :attr:`scale`, :attr:`shift`,
    :meth:`to_index`), so a caller swaps one for the other.

    Args:
        stack: ``(C, D, H, W)`` or ``(D, H, W)``: raw data for ``"cubic_bspline"`` and
            ``"catmull_rom"``, the coefficients of :func:`~.prefilters.source_for` for the
            prefiltered filters.
        filter: one of :data:`FETCH_FILTERS` (``"cubic_bspline"``, ``"cubic_bspline_interp"``,
            ``"cubic_bspline_quasi"``, ``"quintic_bspline_interp"``, ``"catmull_rom"``).
        coefficients: the stack holds prefiltered coefficients (required for the prefiltered names).
    """
    accepts = FETCH_FILTERS

    def __init__(self, stack: torch.Tensor, *, filter: str = "cubic_bspline", coefficients: bool = False):
        stack = self._take_source(stack, filter, coefficients)
        pad = 2 if self.degree == 5 else 1
        self.padded = pad_stack(stack, boundary_of(filter), pad)[None]  # (1, C, D+2p, H+2p, W+2p)
        self.scale = torch.tensor([2.0 / (n - 1) if n > 1 else 0.0 for n in self.sizes],
                                  dtype=stack.dtype, device=stack.device)
        self.shift = (self.scale > 0).to(stack.dtype)
        # padded index -> normalized coordinates of the padded volume (align_corners=True)
        self._pad_scale = torch.tensor([2.0 / (n + 2 * pad - 1) for n in self.sizes], dtype=stack.dtype,
                                       device=stack.device)

    def _take_source(self, stack: torch.Tensor, filter: str, coefficients: bool) -> torch.Tensor:
        """Check ``filter`` against the source kind and this class, set the sampler's attributes
        and return the stack as ``(C, D, H, W)``."""
        check_source(filter, coefficients)
        if filter not in self.accepts:
            raise ValueError(f"{type(self).__name__} filter must be one of {', '.join(self.accepts)}; "
                             f"got {filter!r}")
        if stack.dim() == 3:
            stack = stack[None]
        self.channels, d, h, w = stack.shape
        self.filter = filter
        self.degree = BSPLINE_DEGREE.get(filter, "cr")
        self.sizes = (w, h, d)
        self.stack = stack
        return stack

    def to_index(self, grid: torch.Tensor) -> torch.Tensor:
        """This sampler's coordinates ``(..., 3)`` back to index coordinates."""
        safe = torch.where(self.scale > 0, self.scale, torch.ones_like(self.scale))
        return (grid + self.shift) / safe

    # -- the core: any set of derivatives in one grid_sample call --------------------------------
    def derivatives_index(self, index: torch.Tensor, orders) -> torch.Tensor:
        """Derivatives at index coordinates ``index (..., 3)`` (x, y, z) -> ``(len(orders), C, ...)``.

        ``orders``: a sequence of ``(ox, oy, oz)`` derivative orders (each 0..2, in index units);
        ``(0, 0, 0)`` is the value. All fetches go through one ``grid_sample`` call."""
        shape = index.shape[:-1]
        p = index.reshape(-1, 3).to(self.stack.dtype)
        n_pts = p.shape[0]
        plans = {}
        blocks = []
        for o in orders:
            if len(o) != 3 or any(int(v) not in (0, 1, 2) for v in o):
                raise ValueError(f"derivative orders must be triples of 0, 1 or 2; got {o!r}")
            axes = []
            for a in range(3):
                key = (a, int(o[a]))
                if key not in plans:
                    pos, wgt = _axis_plan(p[:, a], self.sizes[a], int(o[a]), self.degree)
                    plans[key] = (pos.mul_(self._pad_scale[a]).sub_(1), wgt)  # normalized, padded
                axes.append(plans[key])
            blocks.append(axes)
        total = sum(ax[0][0].shape[0] * ax[1][0].shape[0] * ax[2][0].shape[0] for ax in blocks)
        # fetch-major layout (k, N, 3): consecutive points stay neighbours in memory
        grid = torch.empty(total, n_pts, 3, dtype=p.dtype, device=p.device)
        start = 0
        for (px, _), (py, _), (pz, _) in blocks:
            kx, ky, kz = px.shape[0], py.shape[0], pz.shape[0]
            g = grid[start:start + kx * ky * kz].view(kz, ky, kx, n_pts, 3)
            g[..., 0].copy_(px[None, None])
            g[..., 1].copy_(py[None, :, None])
            g[..., 2].copy_(pz[:, None, None])
            start += kx * ky * kz
        vals = self._fetch(grid.view(-1, 3)).view(self.channels, total, n_pts)
        out = torch.empty(len(orders), self.channels, n_pts, dtype=p.dtype, device=p.device)
        start = 0
        for b, ((px, wx), (py, wy), (pz, wz)) in enumerate(blocks):
            wyx = (wy[:, None] * wx[None]).reshape(-1, n_pts)
            acc = out[b]
            first = True
            for iz in range(pz.shape[0]):
                for iyx in range(wyx.shape[0]):
                    w = wyx[iyx] * wz[iz]
                    if first:
                        torch.mul(vals[:, start], w, out=acc)
                        first = False
                    else:
                        acc.addcmul_(vals[:, start], w)
                    start += 1
        return out.reshape(len(orders), self.channels, *shape)

    def _fetch(self, grid: torch.Tensor) -> torch.Tensor:
        """Trilinear fetches of the padded stack at normalized points ``(M, 3)`` -> ``(C, M)``.

        A batch of two keeps both cores busy (``grid_sample`` threads over the batch only)."""
        m = grid.shape[0]
        batch = 2 if (m % 2 == 0 and m > 1 and torch.get_num_threads() > 1) else 1
        src = self.padded.expand(batch, *self.padded.shape[1:])
        out = F.grid_sample(src, grid.view(batch, m // batch, 1, 1, 3), mode="bilinear",
                            padding_mode="border", align_corners=True)      # (batch, C, m/b, 1, 1)
        out = out.view(batch, self.channels, m // batch)
        return out[0] if batch == 1 else out.transpose(0, 1).reshape(self.channels, m)

    # -- the sampler interface -------------------------------------------------------------------
    def __call__(self, grid: torch.Tensor) -> torch.Tensor:
        """Normalized coordinates ``(R, S, 3)`` -> values ``(C, R, S)``."""
        return self.derivatives_index(self.to_index(grid), [(0, 0, 0)])[0]

    def sample_planes(self, planes: torch.Tensor) -> torch.Tensor:
        """Coordinates as planes ``(3, R, S)`` -> ``(C, R, S)``."""
        return self(planes.movedim(0, -1))

    def value_and_gradient(self, grid: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Normalized coordinates ``(..., 3)`` -> values ``(C, ...)`` and the gradient ``(3, C, ...)``
        (d/dx, d/dy, d/dz in index units: divide by the spacing for world units); 32 fetches (cubic
        B-spline), 135 (Catmull-Rom)."""
        out = self.derivatives_index(self.to_index(grid), [(0, 0, 0), (1, 0, 0), (0, 1, 0), (0, 0, 1)])
        return out[0], out[1:]

    def gradient(self, grid: torch.Tensor) -> torch.Tensor:
        """Normalized coordinates ``(..., 3)`` -> gradient ``(3, C, ...)`` in index units; 24 fetches (cubic)."""
        return self.derivatives_index(self.to_index(grid), [(1, 0, 0), (0, 1, 0), (0, 0, 1)])

    def hessian(self, grid: torch.Tensor) -> torch.Tensor:
        """Normalized coordinates ``(..., 3)`` -> the six Hessian entries ``(6, C, ...)`` in index
        units, ordered xx, xy, xz, yy, yz, zz; 60 fetches (cubic)."""
        orders = [(2, 0, 0), (1, 1, 0), (1, 0, 1), (0, 2, 0), (0, 1, 1), (0, 0, 2)]
        return self.derivatives_index(self.to_index(grid), orders)


class BSplineSampler(FetchSampler):
    """:class:`FetchSampler` for the B-splines only (:data:`~.kernels.BSPLINE_FAMILY`)."""
    accepts = BSPLINE_FAMILY


def _check_orders(orders) -> list:
    for o in orders:
        if len(o) != 3 or any(int(v) not in (0, 1, 2) for v in o):
            raise ValueError(f"derivative orders must be triples of 0, 1 or 2; got {o!r}")
    return [tuple(int(v) for v in o) for o in orders]
