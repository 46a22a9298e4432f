"""Reconstruction of a continuous field from grid samples: filters, gradients, Hessian, curvature.

Two implementations of the same filters sit side by side:
- :func:`sample_index` is the exact, dtype-generic tensor-product gather (any filter, any derivative
  order); the reference method and the tests use it.
- :class:`GridSampler` is the fast path for ray casting: 3-D ``grid_sample`` split into a batch of 2
  (``grid_sample`` threads over the batch only), with nearest and trilinear; cubic filters fall
  back to the gather.
Index coordinates are ``(..., 3)`` in (x, y, z) = (k, j, i) order; samples outside the grid take the
value of the nearest edge sample (clamp), so a ray that enters exactly on a face sees the face.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F

FILTERS = ("nearest", "trilinear", "cubic_bspline", "catmull_rom")
GRADIENTS = ("central", "filter")


def check_filter(name: str) -> str:
    if name not in FILTERS:
        raise ValueError(f"filter must be one of {', '.join(FILTERS)}; got {name!r}")
    return name


# -- 1-D kernel weights -------------------------------------------------------------------------
def _weights(t: torch.Tensor, kind: str, order: int) -> torch.Tensor:
    """Weights of the taps for fractional offsets ``t (N,)`` -> ``(N, taps)``, the ``order``-th
    derivative of the kernel (0, 1 or 2). Cubic taps sit at floor-1 .. floor+2, linear at floor,
    floor+1."""
    t2, t3 = t * t, t * t * t
    one = torch.ones_like(t)
    zero = torch.zeros_like(t)
    if kind == "trilinear":
        w = [(1 - t, t), (-one, one), (zero, zero)][order]
    elif kind == "cubic_bspline":
        w = [((1 - t) ** 3 / 6, (3 * t3 - 6 * t2 + 4) / 6, (-3 * t3 + 3 * t2 + 3 * t + 1) / 6, t3 / 6),
             (-(1 - t) ** 2 / 2, 1.5 * t2 - 2 * t, -1.5 * t2 + t + 0.5, t2 / 2),
             (1 - t, 3 * t - 2, 1 - 3 * t, t)][order]
    elif kind == "catmull_rom":
        w = [((-t3 + 2 * t2 - t) / 2, (3 * t3 - 5 * t2 + 2) / 2, (-3 * t3 + 4 * t2 + t) / 2, (t3 - t2) / 2),
             ((-3 * t2 + 4 * t - 1) / 2, (9 * t2 - 10 * t) / 2, (-9 * t2 + 8 * t + 1) / 2, (3 * t2 - 2 * t) / 2),
             (2 - 3 * t, 9 * t - 5, 4 - 9 * t, 3 * t - 1)][order]
    else:
        raise ValueError(kind)
    return torch.stack(w, dim=-1)


def sample_index(data: torch.Tensor, index: torch.Tensor, *, filter: str = "trilinear",
                 derivative=(0, 0, 0), chunk: int = 1 << 18) -> torch.Tensor:
    """Exact separable reconstruction at continuous index coordinates.

    Args:
        data: ``(D, H, W)`` or ``(C, D, H, W)``.
        index: ``(..., 3)`` index coordinates in (x, y, z) order.
        filter: one of :data:`FILTERS`.
        derivative: derivative order along (x, y, z) in index units (nearest: all zero).
    Returns:
        ``(...)`` for 3-D data or ``(C, ...)`` for 4-D data, in ``data``'s dtype.
    """
    check_filter(filter)
    squeeze = data.dim() == 3
    stack = data[None] if squeeze else data
    c, d, h, w = stack.shape
    flat_data = stack.reshape(c, -1)
    idx = index.reshape(-1, 3).to(data.dtype)
    out = torch.empty(c, idx.shape[0], dtype=data.dtype, device=data.device)
    sizes = (w, h, d)
    for start in range(0, idx.shape[0], chunk):
        p = idx[start:start + chunk]
        if filter == "nearest":
            if any(derivative):
                out[:, start:start + chunk] = 0
                continue
            q = [p[:, a].round().clamp(0, sizes[a] - 1).long() for a in range(3)]
            out[:, start:start + chunk] = flat_data[:, (q[2] * h + q[1]) * w + q[0]]
            continue
        taps_idx, weights = [], []
        for a in range(3):
            base = p[:, a].floor()
            # keep the last sample exact: at x = n-1 use the cell [n-2, n-1] with t = 1
            base = base.clamp(0, max(sizes[a] - 2, 0))
            t = p[:, a] - base
            wa = _weights(t, filter, derivative[a])
            first = 0 if filter == "trilinear" else -1
            offs = torch.arange(first, first + wa.shape[1], device=data.device)
            ia = (base.long()[:, None] + offs).clamp(0, sizes[a] - 1)
            taps_idx.append(ia)
            weights.append(wa)
        ix, iy, iz = taps_idx
        wx, wy, wz = weights
        flat = (iz[:, :, None, None] * h + iy[:, None, :, None]) * w + ix[:, None, None, :]
        wgt = wz[:, :, None, None] * wy[:, None, :, None] * wx[:, None, None, :]
        n = flat.shape[0]
        vals = flat_data[:, flat.reshape(-1)].reshape(c, n, -1)
        out[:, start:start + chunk] = (vals * wgt.reshape(1, n, -1)).sum(-1)
    out = out.reshape(c, *index.shape[:-1])
    return out[0] if squeeze else out


# -- the fast path --------------------------------------------------------------------------------
class GridSampler:
    """Samples a ``(C, D, H, W)`` stack at index coordinates with 3-D ``grid_sample``.

    The stack is viewed as a batch of two (``grid_sample`` parallelizes over the batch only), so
    one call keeps two cores busy; build it once per volume (it is cached by the callers).
    """

    def __init__(self, stack: torch.Tensor, *, filter: str = "trilinear"):
        check_filter(filter)
        if stack.dim() == 3:
            stack = stack[None]
        self.channels, d, h, w = stack.shape
        self.filter = filter
        self.stack = stack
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

        Cubic filters go through :func:`sample_index` (a gather: exact, slower)."""
        r, s, _ = grid.shape
        if self.filter in ("cubic_bspline", "catmull_rom"):
            return sample_index(self.stack, self.to_index(grid), filter=self.filter)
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
        self.stack = stack
        self.d, self.h, self.w = d, h, w
        nxt = torch.cat([stack[:, 1:], stack[:, -1:]], 1) if d > 1 else stack
        pair = torch.cat([stack, nxt], 0).reshape(1, 2 * self.channels, d * h, w)
        self.image = pair.expand(2, -1, -1, -1)  # a view: grid_sample reads the batch's stride 0
        self.row_scale = 2.0 / (d * h - 1) if d * h > 1 else 0.0
        # coordinates: x normalized, y pre-scaled to the tall image's normalized rows of slice 0,
        # z in index units (its integer part selects the slice pair)
        self.scale = torch.tensor([2.0 / (w - 1) if w > 1 else 0.0, self.row_scale, 1.0], dtype=stack.dtype,
                                  device=stack.device)
        self.shift = torch.tensor([1.0 if w > 1 else 0.0, 1.0 if self.row_scale else 0.0, 0.0],
                                  dtype=stack.dtype, device=stack.device)
        self._slice_rows = torch.tensor(float(h) * self.row_scale, dtype=stack.dtype, device=stack.device)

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
        # truncation is floor for z >= 0 and maps rounding noise below 0 to slice 0; the last pair
        # (slice D-1 with itself) serves z at or a rounding error past the far face: no clamp needed
        i0 = z.trunc()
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


def make_sampler(stack: torch.Tensor, filter: str):
    """The fastest sampler for ``filter``: :class:`SlabSampler` for trilinear, else :class:`GridSampler`."""
    check_filter(filter)
    if filter == "trilinear":
        return SlabSampler(stack)
    return GridSampler(stack, filter=filter)


# -- gradients and Hessian on the grid --------------------------------------------------------------
def central_differences(data: torch.Tensor, spacing) -> torch.Tensor:
    """Central-difference gradient at every sample: ``(D, H, W)`` -> ``(3, D, H, W)`` (d/dx, d/dy,
    d/dz in world units); one-sided at the borders; a 1-sample axis has zero derivative."""
    grads = []
    for axis, s in zip((2, 1, 0), spacing):
        n = data.shape[axis]
        if n == 1:
            grads.append(torch.zeros_like(data))
            continue
        g = torch.gradient(data, spacing=float(s), dim=axis, edge_order=1)[0]
        grads.append(g)
    return torch.stack(grads, 0)


def grid_gradient(volume) -> torch.Tensor:
    """The volume's cached central-difference gradient ``(3, D, H, W)``."""
    return volume.cached(("gradient", "central", volume.data.dtype),
                         lambda: central_differences(volume.data, volume.spacing))


def grid_hessian(volume) -> torch.Tensor:
    """Cached Hessian ``(3, 3, D, H, W)``: central differences of the central-difference gradient,
    symmetrized."""
    def build():
        g = grid_gradient(volume)
        rows = torch.stack([central_differences(g[a], volume.spacing) for a in range(3)], 0)
        return (rows + rows.transpose(0, 1)) / 2
    return volume.cached(("hessian", "central", volume.data.dtype), build)


def _spacing(volume, dtype, device) -> torch.Tensor:
    return torch.tensor(volume.spacing, dtype=dtype, device=device)


def sample(volume, points: torch.Tensor, *, filter: str = "trilinear") -> torch.Tensor:
    """Reconstructed values at world points ``(..., 3)`` -> ``(...)``."""
    return sample_index(volume.data, volume.world_to_index(points).to(volume.data.dtype), filter=filter)


def gradient(volume, points: torch.Tensor, *, filter: str = "trilinear",
             estimator: str = "central") -> torch.Tensor:
    """Gradient at world points ``(..., 3)`` -> ``(..., 3)`` in world units.

    ``estimator="central"`` interpolates the grid's central differences with ``filter``;
    ``"filter"`` differentiates the reconstruction filter itself (exact derivative of the field the
    filter reconstructs; nearest gives zero).
    """
    if estimator not in GRADIENTS:
        raise ValueError(f"gradient must be one of {', '.join(GRADIENTS)}; got {estimator!r}")
    idx = volume.world_to_index(points).to(volume.data.dtype)
    if estimator == "central":
        g = sample_index(grid_gradient(volume), idx, filter=filter)
        return g.movedim(0, -1)
    s = _spacing(volume, volume.data.dtype, volume.data.device)
    parts = [sample_index(volume.data, idx, filter=filter, derivative=tuple(int(a == b) for b in range(3)))
             for a in range(3)]
    return torch.stack(parts, -1) / s


def hessian(volume, points: torch.Tensor, *, filter: str = "cubic_bspline") -> torch.Tensor:
    """Hessian at world points ``(..., 3)`` -> ``(..., 3, 3)`` in world units.

    Cubic filters differentiate the kernel twice (smooth, exact for the reconstructed field);
    trilinear and nearest interpolate the grid's central-difference Hessian instead (their own second
    derivative is zero almost everywhere).
    """
    check_filter(filter)
    idx = volume.world_to_index(points).to(volume.data.dtype)
    if filter in ("trilinear", "nearest"):
        h = grid_hessian(volume)
        vals = sample_index(h.reshape(9, *h.shape[2:]), idx, filter=filter)
        return vals.movedim(0, -1).reshape(*idx.shape[:-1], 3, 3)
    s = _spacing(volume, volume.data.dtype, volume.data.device)
    out = torch.empty(*idx.shape[:-1], 3, 3, dtype=volume.data.dtype, device=volume.data.device)
    for a in range(3):
        for b in range(a, 3):
            order = [0, 0, 0]
            order[a] += 1
            order[b] += 1
            v = sample_index(volume.data, idx, filter=filter, derivative=tuple(order)) / (s[a] * s[b])
            out[..., a, b] = v
            out[..., b, a] = v
    return out


def curvatures_from_derivatives(grad: torch.Tensor, hess: torch.Tensor,
                                eps: float = 1e-12) -> tuple[torch.Tensor, torch.Tensor]:
    """Principal curvatures from gradient ``(..., 3)`` and Hessian ``(..., 3, 3)`` (Kindlmann 2003).

    ``n = -∇f/|∇f|``, ``P = I - n nᵀ``, ``G = -P H P / |∇f|``; the two tangent eigenvalues follow
    from ``T = trace(G)`` and ``F = |G|_F``: ``κ = (T ± sqrt(2F² - T²)) / 2``. Where the value
    decreases outward a sphere of radius r gets κ1 = κ2 = +1/r. Zero gradient gives zero curvature.
    """
    gm = torch.linalg.vector_norm(grad, dim=-1)
    safe = torch.where(gm > eps, gm, torch.ones_like(gm))
    n = -grad / safe[..., None]
    eye = torch.eye(3, dtype=grad.dtype, device=grad.device)
    p = eye - n[..., :, None] * n[..., None, :]
    g = -(p @ hess @ p) / safe[..., None, None]
    t = g.diagonal(dim1=-2, dim2=-1).sum(-1)
    f2 = (g * g).sum((-2, -1))
    root = (2 * f2 - t * t).clamp_min(0).sqrt()
    k1, k2 = (t + root) / 2, (t - root) / 2
    zero = gm <= eps
    return torch.where(zero, torch.zeros_like(k1), k1), torch.where(zero, torch.zeros_like(k2), k2)


def principal_curvatures(volume, points: torch.Tensor, filter: str = "cubic_bspline",
                         ) -> tuple[torch.Tensor, torch.Tensor]:
    """Principal curvatures ``(k1, k2)``, each ``(...)``, of the iso-surface through world points
    ``(..., 3)``; κ1 ≥ κ2. Mean curvature is ``(k1 + k2) / 2``, Gaussian ``k1 * k2``."""
    points = torch.as_tensor(points, dtype=volume.data.dtype)
    est = "filter" if filter in ("cubic_bspline", "catmull_rom") else "central"
    g = gradient(volume, points, filter=filter, estimator=est)
    h = hessian(volume, points, filter=filter)
    return curvatures_from_derivatives(g, h)
