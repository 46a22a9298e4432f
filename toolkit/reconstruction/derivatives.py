"""Gradients, Hessians and curvature: on the grid (central differences) and of the filters.

The volume-level functions (:func:`sample`, :func:`gradient`, :func:`hessian`,
:func:`principal_curvatures`) take world points and fetch what each filter samples themselves (the
raw data, or the cached B-spline coefficients of the prefiltered filters), and evaluate exactly
with :func:`~.sampling.sample_index`.
"""
from __future__ import annotations

import torch

from .kernels import CUBIC, GRADIENTS, PREFILTERED, check_filter
from .prefilters import prefilter, prefilter_slabs, source_for
from .sampling import sample_index, tap_sums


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


def _differenced(gather, axis: int, shape, spacing, dtype):
    """``gather(iz, iy, ix)`` -> the same for its central difference along ``axis`` (0, 1, 2 = x, y,
    z) in world units, with :func:`central_differences`' rule: ``(f[i+1] - f[i-1]) / 2s`` inside,
    one-sided at the two end samples, zero on a 1-sample axis."""
    n = (shape[2], shape[1], shape[0])[axis]
    s = float(spacing[axis])

    def diff(iz, iy, ix):
        idx = [ix, iy, iz]
        if n == 1:
            return torch.zeros_like(gather(iz, iy, ix), dtype=dtype)
        lo, hi = (idx[axis] - 1).clamp_min(0), (idx[axis] + 1).clamp_max(n - 1)
        up, down = list(idx), list(idx)
        up[axis], down[axis] = hi, lo
        f_hi = gather(up[2], up[1], up[0]).to(dtype)
        f_lo = gather(down[2], down[1], down[0]).to(dtype)
        return (f_hi - f_lo) / ((hi - lo).to(dtype) * s)
    return diff


def _raw_gather(data: torch.Tensor):
    """``gather(iz, iy, ix)`` over a ``(D, H, W)`` tensor: ``(1, *broadcast shape)``."""
    _, h, w = data.shape
    flat_data = data.reshape(-1)

    def gather(iz, iy, ix):
        flat = (iz * h + iy) * w + ix
        return flat_data[flat.reshape(-1)].reshape(1, *flat.shape)
    return gather


def central_gradient_at(data: torch.Tensor, index: torch.Tensor, spacing, *, filter: str = "trilinear",
                        dtype: torch.dtype | None = None, chunk: int = 1 << 18) -> torch.Tensor:
    """``sample_index(central_differences(data, spacing), index, filter=filter)`` without the
    gradient volume: the differences are taken at each gathered tap, in ``dtype`` (default
    ``data``'s; float64 over float32 data is exact to float64 with no float64 copy).

    ``data`` ``(D, H, W)`` raw samples (a filter over samples, not a prefiltered one: their
    coefficients of the gradient are a global filter of it), ``index`` ``(..., 3)`` ->
    ``(3, ...)`` (d/dx, d/dy, d/dz in world units)."""
    check_filter(filter)
    if filter in PREFILTERED:
        raise ValueError(f"central_gradient_at reconstructs the gradient over samples; {filter!r} samples "
                         f"the gradient's B-spline coefficients (central_gradient_source)")
    dtype = data.dtype if dtype is None else dtype
    base = _raw_gather(data)
    parts = [_differenced(base, a, data.shape, spacing, dtype) for a in range(3)]

    def gather(iz, iy, ix):
        return torch.cat([g(iz, iy, ix) for g in parts], 0)
    return tap_sums(gather, index, data.shape, filter=filter, channels=3, dtype=dtype, device=data.device,
                    chunk=max(1, chunk // 6))


def central_hessian_at(data: torch.Tensor, index: torch.Tensor, spacing, *, filter: str = "trilinear",
                       dtype: torch.dtype | None = None, chunk: int = 1 << 18) -> torch.Tensor:
    """The grid Hessian of :func:`grid_hessian` (central differences of the central differences,
    symmetrized) reconstructed with ``filter`` at ``index`` ``(..., 3)`` -> ``(3, 3, ...)``, its
    differences taken at the gathered taps in ``dtype`` (no Hessian or gradient volume)."""
    check_filter(filter)
    if filter in PREFILTERED:
        raise ValueError(f"central_hessian_at reconstructs over samples; got {filter!r}")
    dtype = data.dtype if dtype is None else dtype
    base = _raw_gather(data)
    first = [_differenced(base, a, data.shape, spacing, dtype) for a in range(3)]
    # rows[a][b] = d/db of the a-th gradient component, as grid_hessian differences them
    rows = [[_differenced(first[a], b, data.shape, spacing, dtype) for b in range(3)] for a in range(3)]
    pairs = [(a, b) for a in range(3) for b in range(a, 3)]

    def entry(a, b, iz, iy, ix):
        # the diagonal is its own mirror: one second difference, not the mean of two equal ones
        if a == b:
            return rows[a][a](iz, iy, ix)
        return (rows[a][b](iz, iy, ix) + rows[b][a](iz, iy, ix)) / 2

    def gather(iz, iy, ix):
        return torch.cat([entry(a, b, iz, iy, ix) for a, b in pairs], 0)
    upper = tap_sums(gather, index, data.shape, filter=filter, channels=len(pairs), dtype=dtype,
                     device=data.device, chunk=max(1, chunk // 24))
    out = torch.empty(3, 3, *upper.shape[1:], dtype=dtype, device=data.device)
    for c, (a, b) in enumerate(pairs):
        out[a, b] = upper[c]
        out[b, a] = upper[c]
    return out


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


def _points_in(points: torch.Tensor, dtype: torch.dtype | None) -> torch.Tensor:
    """World points ``(..., 3)`` in ``dtype`` before they become voxel coordinates (float32 points
    asked for in float64 would otherwise be mapped in float32 and rounded); as given where None."""
    points = torch.as_tensor(points)
    return points if dtype is None or points.dtype == dtype else points.to(dtype)


def sample(volume, points: torch.Tensor, *, filter: str = "trilinear", dtype: torch.dtype | None = None,
           chunk: int = 1 << 18) -> torch.Tensor:
    """Reconstructed values at world points ``(..., 3)`` -> ``(...)`` (the volume's dtype).

    ``dtype``: coordinates, weights and sums in that dtype (float64 over a float32 volume: exact to
    float64 with no float64 copy of the data; the prefiltered filters' coefficients are built in it,
    :func:`~.prefilters.source_for`), the result in it too. ``chunk``: points per gather
    (:func:`~.sampling.sample_index`)."""
    check_filter(filter)
    idx = volume.world_to_index(_points_in(points, dtype)).to(volume.data.dtype if dtype is None else dtype)
    return sample_index(source_for(volume, filter, dtype=dtype), idx, filter=filter,
                        coefficients=filter in PREFILTERED, dtype=dtype, chunk=chunk)


def central_gradient_source(volume, filter: str, *, dtype: torch.dtype | None = None) -> torch.Tensor:
    """The ``(3, D, H, W)`` stack that ``gradient(..., estimator="central")`` samples with ``filter``:
    the cached central-difference gradient, or for the prefiltered filters its cached coefficients
    (the same prefilter applied to each component), key ``("bspline_coefficients", kind,
    "central_gradient")``.

    ``dtype`` (other than the volume's): the same computed in that dtype from the data cast to it
    (the prefiltered filters' coefficients built by :func:`~.prefilters.prefilter_slabs`), cached
    under the key with ``dtype`` added."""
    check_filter(filter)
    if dtype is not None and dtype != volume.data.dtype:
        if filter not in PREFILTERED:
            return volume.cached(("gradient", "central", dtype),
                                 lambda: central_differences(volume.data.to(dtype), volume.spacing))
        kind = PREFILTERED[filter]

        def build():
            return prefilter_slabs(central_differences(volume.data.to(dtype), volume.spacing), kind, dtype=dtype)
        return volume.cached(("bspline_coefficients", kind, "central_gradient", dtype), build)
    if filter not in PREFILTERED:
        return grid_gradient(volume)
    kind = PREFILTERED[filter]
    return volume.cached(("bspline_coefficients", kind, "central_gradient"),
                         lambda: prefilter(grid_gradient(volume), kind))


def gradient(volume, points: torch.Tensor, *, filter: str = "trilinear",
             estimator: str = "central", dtype: torch.dtype | None = None, chunk: int = 1 << 18) -> torch.Tensor:
    """Gradient at world points ``(..., 3)`` -> ``(..., 3)`` in world units.

    ``estimator="central"`` reconstructs the grid's central differences with ``filter``;
    ``"filter"`` differentiates the reconstruction filter itself (exact derivative of the field the
    filter reconstructs; nearest gives zero); for the prefiltered B-splines: the B-spline's
    derivative weights over the same coefficients.

    ``dtype``: computed in that dtype, the float64 reference's way: the taps gathered from the
    volume's data and summed in ``dtype``, the central differences of the filters over samples taken
    at the gathered taps (:func:`central_gradient_at`: no gradient volume), the prefiltered filters'
    coefficients built in ``dtype`` (:func:`central_gradient_source`). Equal to the default path
    (in that dtype) to rounding. ``chunk``: points per gather.
    """
    check_filter(filter)
    if estimator not in GRADIENTS:
        raise ValueError(f"gradient must be one of {', '.join(GRADIENTS)}; got {estimator!r}")
    work = volume.data.dtype if dtype is None else dtype
    idx = volume.world_to_index(_points_in(points, dtype)).to(work)
    coeffs = filter in PREFILTERED
    if estimator == "central":
        if dtype is not None and not coeffs:
            g = central_gradient_at(volume.data, idx, volume.spacing, filter=filter, dtype=dtype, chunk=chunk)
        else:
            g = sample_index(central_gradient_source(volume, filter, dtype=dtype), idx, filter=filter,
                             coefficients=coeffs, chunk=chunk)
        return g.movedim(0, -1)
    s = _spacing(volume, work, volume.data.device)
    src = source_for(volume, filter, dtype=dtype)
    parts = [sample_index(src, idx, filter=filter, derivative=tuple(int(a == b) for b in range(3)),
                          coefficients=coeffs, dtype=dtype, chunk=chunk) for a in range(3)]
    return torch.stack(parts, -1) / s


def hessian(volume, points: torch.Tensor, *, filter: str = "cubic_bspline", dtype: torch.dtype | None = None,
            chunk: int = 1 << 18) -> torch.Tensor:
    """Hessian at world points ``(..., 3)`` -> ``(..., 3, 3)`` in world units.

    Cubic filters (the prefiltered B-splines over their coefficients) differentiate the kernel twice
    (smooth, exact for the reconstructed field); trilinear and nearest interpolate the grid's
    central-difference Hessian instead (their own second derivative is zero almost everywhere).
    ``dtype``, ``chunk``: as in :func:`gradient` (trilinear and nearest then difference at the
    gathered taps, :func:`central_hessian_at`: no Hessian volume).
    """
    check_filter(filter)
    work = volume.data.dtype if dtype is None else dtype
    idx = volume.world_to_index(_points_in(points, dtype)).to(work)
    if filter in ("trilinear", "nearest"):
        if dtype is not None:
            h = central_hessian_at(volume.data, idx, volume.spacing, filter=filter, dtype=dtype, chunk=chunk)
            return h.movedim(0, -1).movedim(0, -1)
        h = grid_hessian(volume)
        vals = sample_index(h.reshape(9, *h.shape[2:]), idx, filter=filter)
        return vals.movedim(0, -1).reshape(*idx.shape[:-1], 3, 3)
    s = _spacing(volume, work, volume.data.device)
    src = source_for(volume, filter, dtype=dtype)
    out = torch.empty(*idx.shape[:-1], 3, 3, dtype=work, device=volume.data.device)
    for a in range(3):
        for b in range(a, 3):
            order = [0, 0, 0]
            order[a] += 1
            order[b] += 1
            v = sample_index(src, idx, filter=filter, derivative=tuple(order),
                             coefficients=filter in PREFILTERED, dtype=dtype, chunk=chunk) / (s[a] * s[b])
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
    est = "filter" if filter in CUBIC else "central"
    g = gradient(volume, points, filter=filter, estimator=est)
    h = hessian(volume, points, filter=filter)
    return curvatures_from_derivatives(g, h)
