"""Prefilters that turn samples into cubic B-spline coefficients, and their cache on the volume.

The cubic B-spline ``β3`` sampled at the integers is ``[1/6, 2/3, 1/6]``: reconstructing
``Σ_k c_k β3(x - k)`` straight from the samples (``c = f``, the plain ``"cubic_bspline"`` filter)
blurs. Two prefilters fix that:

- ``"interp"`` (the ``"cubic_bspline_interp"`` filter): the exact inverse of ``[1/6, 2/3, 1/6]``,
  so the spline interpolates the samples. Along each axis it is the recursive causal / anti-causal
  pair with the pole ``z1 = sqrt(3) - 2`` and gain 6 (Unser, Aldroubi & Eden, "B-spline signal
  processing: part II", IEEE TSP 41(2), 1993; Thévenaz, Blu & Unser, "Interpolation revisited",
  IEEE TMI 19(7), 2000), with mirror boundaries (whole-sample symmetry, as
  ``scipy.ndimage.spline_filter(order=3, mode="mirror")``). The causal filter's initial value is
  the mirror-extended geometric sum ``Σ_k z1^k f_k``: exact (one period of the mirror extension,
  divided by ``1 - z1^(2n-2)``) when the axis is shorter than the horizon ``K`` at which
  ``|z1|^K`` falls below the dtype's machine epsilon, otherwise truncated after ``K`` terms
  (``K = 28`` in float64, ``13`` in float32; the dropped tail is below ``eps · max|f|``).
- ``"quasi"`` (the ``"cubic_bspline_quasi"`` filter): the 3-tap FIR ``[-1/6, 4/3, -1/6]`` per axis,
  which inverts ``[1/6, 2/3, 1/6]`` up to ``O(ω⁴)``. The spline then has approximation order 4
  (it reproduces cubic polynomials exactly), without interpolating: the quasi-interpolation of
  Condat, Blu & Unser, "Beyond interpolation: optimal reconstruction by quasi-interpolation",
  ICIP 2005, and the "prefiltered B-spline" evaluated by Csébfalvi, "An evaluation of prefiltered
  reconstruction schemes for volume rendering", IEEE TVCG 14(2), 2008. Mirror boundaries: the
  cubic reproduction holds where neither the prefilter nor the spline's taps cross a face, i.e.
  at least 2 samples inside.

- ``"quintic_interp"`` (the ``"quintic_bspline_interp"`` filter): the interpolating quintic
  B-spline, the same recursion with the two poles ``z1 ≈ -0.4306``, ``z2 ≈ -0.0431`` and gain 120
  (as ``scipy.ndimage.spline_filter(order=5, mode="mirror")``); 6 taps per axis, approximation
  order 6, a flatter pass band and less post-aliasing than the cubic.

All act on ``(D, H, W)`` or ``(C, D, H, W)`` tensors in their dtype and device.
"""
from __future__ import annotations

import math

import torch

from .kernels import PREFILTERED

POLE = math.sqrt(3.0) - 2.0
# the quintic B-spline's two poles (Unser, Aldroubi & Eden 1993; Thévenaz, Blu & Unser 2000)
QUINTIC_POLES = (math.sqrt(135.0 / 2.0 - math.sqrt(17745.0 / 4.0)) + math.sqrt(105.0 / 4.0) - 13.0 / 2.0,
                 math.sqrt(135.0 / 2.0 + math.sqrt(17745.0 / 4.0)) - math.sqrt(105.0 / 4.0) - 13.0 / 2.0)
KINDS = ("interp", "quasi", "quintic_interp")
_POLES = {"interp": (POLE,), "quintic_interp": QUINTIC_POLES}


def _causal_init_weights(n: int, z: float, dtype, device) -> torch.Tensor:
    """Weights ``(K,)`` with ``c+[0] = Σ_k w_k f_k`` over the first ``K <= n`` samples (see the module
    docstring: exact for short axes, truncated at the dtype's epsilon for long ones)."""
    eps = torch.finfo(dtype).eps
    horizon = int(math.ceil(math.log(eps) / math.log(abs(z))))
    k = torch.arange(n, dtype=torch.float64)
    if horizon < n:
        return (z ** k[:horizon]).to(dtype=dtype, device=device)
    w = z ** k + z ** (2 * n - 2 - k)
    w[0] = 1.0
    w[-1] = z ** (n - 1)
    return (w / (1 - z ** (2 * n - 2))).to(dtype=dtype, device=device)


def _interp_along(x: torch.Tensor, axis: int, poles=(POLE,)) -> torch.Tensor:
    """The interpolating B-spline prefilter with ``poles`` along ``axis`` of ``x`` (a new tensor):
    per pole a causal and an anti-causal first-order recursion; the gain ``Π (1-z)(1-1/z)`` (6 for
    the cubic, 120 for the quintic) makes the filter's DC response 1."""
    if x.shape[axis] == 1:
        return x.clone()  # a constant along the axis: its own coefficients
    # filter in place along the leading axis of a contiguous copy (never the caller's tensor:
    # ``contiguous()`` would return it as is): each step is one whole-plane op
    c = x.movedim(axis, 0).clone(memory_format=torch.contiguous_format)
    _interp_inplace(c, poles)
    return c.movedim(0, axis)


def _interp_inplace(c: torch.Tensor, poles=(POLE,)) -> None:
    """:func:`_interp_along` along the leading axis of ``c`` ``(n, ...)``, in place. Each plane
    ``c[k]`` should be contiguous (a slab of a larger tensor along its leading axis qualifies):
    every step is then one vectorized whole-plane op, the same arithmetic as on a contiguous copy."""
    n = c.shape[0]
    if n == 1:
        return
    gain = 1.0
    for z in poles:
        gain *= (1 - z) * (1 - 1 / z)
    c.mul_(gain)
    for z in poles:
        w = _causal_init_weights(n, z, c.dtype, c.device)
        c[0] = torch.tensordot(w, c[:w.shape[0]], dims=1)
        for k in range(1, n):       # causal: c+[k] = f[k] + z c+[k-1]
            c[k].add_(c[k - 1], alpha=z)
        # anti-causal start for mirror boundaries, then c-[k] = z (c-[k+1] - c+[k])
        c[n - 1] = (z / (z * z - 1)) * (c[n - 1] + z * c[n - 2])
        for k in range(n - 2, -1, -1):
            torch.sub(c[k + 1], c[k], out=c[k]).mul_(z)


def _quasi_along(x: torch.Tensor, axis: int) -> torch.Tensor:
    """The 3-tap quasi-interpolation prefilter ``[-1/6, 4/3, -1/6]`` along ``axis`` (mirror ends)."""
    n = x.shape[axis]
    if n == 1:
        return x.clone()
    xs = x.movedim(axis, 0)
    nb = torch.empty_like(xs)                      # the two neighbours' sum, mirrored at the ends
    torch.add(xs[:-2], xs[2:], out=nb[1:-1])
    torch.mul(xs[1], 2.0, out=nb[0])
    torch.mul(xs[-2], 2.0, out=nb[-1])
    return torch.add(xs * (4.0 / 3.0), nb, alpha=-1.0 / 6.0).movedim(0, axis)


def prefilter(data: torch.Tensor, kind: str = "interp") -> torch.Tensor:
    """Cubic B-spline coefficients of ``data``.

    Args:
        data: ``(D, H, W)`` or ``(C, D, H, W)`` floating-point tensor (channels filtered apart).
        kind: ``"interp"`` (interpolating cubic, recursive), ``"quasi"`` (cubic, 3-tap, approximation
            order 4) or ``"quintic_interp"`` (interpolating quintic, recursive with two poles).
    Returns:
        the coefficients, same shape, dtype and device as ``data``.
    """
    if kind not in KINDS:
        raise ValueError(f"kind must be one of {', '.join(KINDS)}; got {kind!r}")
    if data.dim() not in (3, 4) or not data.is_floating_point():
        raise ValueError(f"data must be a floating-point (D, H, W) or (C, D, H, W) tensor, got "
                         f"{tuple(data.shape)} {data.dtype}")
    c = data
    for axis in (-1, -2, -3):
        c = _quasi_along(c, axis) if kind == "quasi" else _interp_along(c, axis, _POLES[kind])
    return c.contiguous()


def _kind(kind_or_filter: str) -> str:
    kind = PREFILTERED.get(kind_or_filter, kind_or_filter)
    if kind not in KINDS:
        raise ValueError(f"kind must be one of {', '.join(KINDS)} (or a prefiltered filter name "
                         f"{', '.join(PREFILTERED)}); got {kind_or_filter!r}")
    return kind


def prefilter_slabs(data: torch.Tensor, kind: str = "interp", *, dtype: torch.dtype,
                    block_bytes: int = 1 << 22) -> torch.Tensor:
    """:func:`prefilter` of ``data`` cast to ``dtype`` (the same values), without a ``dtype`` copy of
    the whole ``data`` beside the result: x and y are filtered per slab of slices (about ``block_bytes``
    in ``dtype``) and written into the output, then z in place there (the recursive prefilters: per
    block of rows straight in the output, x and y in two scratch blocks allocated once; the quasi
    FIR per block of rows, copied back). What
    the reference uses for its float64 coefficients of a float32 volume: the result plus a few
    blocks, not the result plus two volume-sized temporaries.

    ``data`` ``(D, H, W)`` or ``(C, D, H, W)`` -> the coefficients, same shape, in ``dtype``."""
    if kind not in KINDS:
        raise ValueError(f"kind must be one of {', '.join(KINDS)}; got {kind!r}")
    if data.dim() not in (3, 4) or not data.is_floating_point():
        raise ValueError(f"data must be a floating-point (D, H, W) or (C, D, H, W) tensor, got "
                         f"{tuple(data.shape)} {data.dtype}")
    out = torch.empty(data.shape, dtype=dtype, device=data.device)
    # channel by channel straight into the one output: no channel's result beside it
    for ch, dst in zip(data if data.dim() == 4 else data[None], out if out.dim() == 4 else out[None]):
        _slabs_into(ch, kind, dst, block_bytes)
    return out


def _slabs_into(data: torch.Tensor, kind: str, out: torch.Tensor, block_bytes: int) -> None:
    """:func:`prefilter_slabs` of a ``(D, H, W)`` ``data`` written into the contiguous ``out``."""
    d, h, w = data.shape
    dtype = out.dtype
    item = out.element_size()
    nz = max(1, block_bytes // max(1, h * w * item))
    ny = max(1, block_bytes // max(1, d * w * item))
    if kind == "quasi":
        for z0 in range(0, d, nz):
            slab = data[z0:z0 + nz].to(dtype)
            for axis in (-1, -2):
                slab = _quasi_along(slab, axis)
            out[z0:z0 + nz] = slab
        for y0 in range(0, h, ny):
            out[:, y0:y0 + ny] = _quasi_along(out[:, y0:y0 + ny], -3)
        return
    # the recursive prefilters work in place: x and y in two scratch blocks laid out with the
    # filtered axis first (allocated once, so no block is freed and allocated again per slab: the
    # allocator keeps what it is given back), z straight in ``out`` (its slices are contiguous)
    poles = _POLES[kind]
    scratch = torch.empty(2 * min(nz, d) * h * w, dtype=dtype, device=data.device)
    for z0 in range(0, d, nz):
        m = min(nz, d - z0)
        along_x = scratch[:m * h * w].view(w, m, h)
        along_x.copy_(data[z0:z0 + m].movedim(-1, 0))      # the cast is exact
        _interp_inplace(along_x, poles)
        along_y = scratch[m * h * w:2 * m * h * w].view(h, m, w)
        along_y.copy_(along_x.movedim(0, -1).movedim(-2, 0))
        _interp_inplace(along_y, poles)
        out[z0:z0 + m] = along_y.movedim(0, -2)
    del scratch
    for y0 in range(0, h, ny):
        _interp_inplace(out[:, y0:y0 + ny], poles)


def bspline_coefficients(volume, kind: str = "interp", *, dtype: torch.dtype | None = None) -> torch.Tensor:
    """The volume's cached B-spline coefficients ``(D, H, W)`` (its dtype and device).

    ``kind``: ``"interp"`` / ``"quasi"`` / ``"quintic_interp"`` or the filter names of
    :data:`~.kernels.PREFILTERED`. Built once under the cache key ``("bspline_coefficients", kind)``
    (its build time lands in ``volume.build_seconds`` there) and rebuilt after in-place edits.
    ``dtype``: coefficients in another dtype (float64 of a float32 volume, for the reference),
    computed in that dtype by :func:`prefilter_slabs` and cached under
    ``("bspline_coefficients", kind, dtype)``.
    """
    kind = _kind(kind)
    if dtype is None or dtype == volume.data.dtype:
        return volume.cached(("bspline_coefficients", kind), lambda: prefilter(volume.data, kind))
    return volume.cached(("bspline_coefficients", kind, dtype),
                         lambda: prefilter_slabs(volume.data, kind, dtype=dtype))


def coefficient_volume(volume, filter: str):
    """The volume whose samples bound what ``filter`` reconstructs, for min/max structures (the
    skipping pyramid, PARC's blocks): ``volume`` itself for the filters over samples; for the
    prefiltered B-splines a :class:`~toolkit.volume.Volume` of the cached coefficients (same
    geometry, cached on ``volume``), since their reconstruction is a convex combination of the
    coefficients within :func:`~.kernels.halo_of` cells, not of the samples (it overshoots them)."""
    from .kernels import check_filter
    check_filter(filter)
    if filter not in PREFILTERED:
        return volume
    from ..volume import Volume
    kind = PREFILTERED[filter]
    return volume.cached(("bspline_coefficients", kind, "volume"), lambda: Volume(
        bspline_coefficients(volume, kind), spacing=volume.spacing, origin=volume.origin))


def source_for(volume, filter: str, *, dtype: torch.dtype | None = None) -> torch.Tensor:
    """The ``(D, H, W)`` tensor a method stacks (and samples with ``filter``): the raw data for the
    filters over samples, the cached coefficients for the prefiltered B-splines (sample it with
    ``coefficients=True``). ``dtype``: the prefiltered coefficients computed in that dtype
    (:func:`bspline_coefficients`); the raw data is returned as it is (gather it with
    ``sample_index(..., dtype=...)``)."""
    from .kernels import check_filter
    check_filter(filter)
    if filter in PREFILTERED:
        return bspline_coefficients(volume, filter, dtype=dtype)
    return volume.data
