"""Reconstruction of a continuous field from grid samples: filters, gradients, Hessian, curvature.

Filters (:data:`FILTERS`): ``"nearest"``, ``"trilinear"``, ``"catmull_rom"``, ``"cubic_bspline"``
(the B-spline straight over the samples: smooth, approximating, blurs), and the prefiltered cubic
B-splines ``"cubic_bspline_interp"`` (interpolating: exact recursive prefilter) and
``"cubic_bspline_quasi"`` (quasi-interpolating, approximation order 4: 3-tap prefilter
``[-1/6, 4/3, -1/6]``), and the interpolating quintic B-spline ``"quintic_bspline_interp"`` (two-pole
recursive prefilter, 6 taps per axis); see :mod:`.prefilters` for them and their references.

Modules:
- :mod:`.kernels`: names, 1-D tap weights (and derivatives), boundary rules.
- :mod:`.prefilters`: :func:`prefilter`, :func:`prefilter_slabs` (the same in another dtype, built in
  slabs), :func:`bspline_coefficients` (cached on the volume), :func:`source_for`.
- :mod:`.sampling`: :func:`sample_index` (the exact gather; ``dtype=float64`` over float32 data),
  :func:`tap_sums` (its tensor-product sum over any field given at grid points), :class:`GridSampler`,
  :class:`SlabSampler`, :func:`make_sampler`.
- :mod:`.fast`: :class:`FetchSampler` (and :class:`BSplineSampler`, its B-spline-only form), the
  cubic filters as trilinear fetches (8 per cubic B-spline value, 27 per quintic or Catmull-Rom
  value; gradients, Hessians), the fast twin of :func:`sample_index`.
- :mod:`.slice_fetch`: :class:`SliceFetchSampler`, the same plans as 2-D bilinear fetches of the
  slices laid out as one mosaic, each fetch reading a sample's z taps as channels (4 per cubic value,
  Catmull-Rom's included: its outer taps paired in extra mosaics), what :func:`make_sampler` returns.
- :mod:`.slice_plans`: its closed-form plans (the cubic filters' value, the cubic B-splines'
  gradient), with the pair weights and positions written out per axis.
- :mod:`.derivatives`: grid gradients / Hessians, the same differenced at the gathered taps
  (:func:`central_gradient_at`, :func:`central_hessian_at`: no gradient volume), and :func:`sample`,
  :func:`gradient`, :func:`hessian`, :func:`principal_curvatures` at world points (``dtype=float64``
  over a float32 volume: the reference's exact evaluation, with no float64 copy of the grid).

Index coordinates are ``(..., 3)`` in (x, y, z) = (k, j, i) order; coordinates outside the grid are
clamped to it, so a ray that enters exactly on a face sees the face.

Where the samples come from (the prefiltered filters sample coefficients, never the raw data):

- Volume-level calls (:func:`sample`, :func:`gradient`, :func:`hessian`, :func:`principal_curvatures`)
  fetch the right source themselves.
- Stack-level calls (:func:`sample_index`, :func:`make_sampler`, :class:`GridSampler`,
  :class:`BSplineSampler`) sample the tensor they are given. A method stacks
  ``source_for(volume, filter)`` — ``volume.data`` for the filters over samples, the cached
  coefficients ``bspline_coefficients(volume, kind)`` for the prefiltered ones — and passes
  ``coefficients=is_prefiltered(filter)``. A prefiltered name without ``coefficients=True`` raises
  ``ValueError``, so raw data cannot be sampled under it by mistake. Other fields stacked beside it
  (central-difference gradients) need the same prefilter: :func:`central_gradient_source`.
- Filter-derivative gradients and Hessians over the same stack: ``BSplineSampler.gradient`` /
  ``.value_and_gradient`` / ``.hessian`` (index units: divide by the spacing), or
  ``sample_index(..., derivative=...)`` exactly. ``SliceFetchSampler.sample_planes(planes, taps=True)``
  and ``.gradient_planes(planes, taps)`` share a cubic B-spline value's fetches with its gradient.

Example::

    src = rec.source_for(vol, "cubic_bspline_interp")            # (D, H, W) coefficients, cached
    sampler = rec.make_sampler(src, "cubic_bspline_interp", coefficients=True)
    values, grad = sampler.value_and_gradient(index * sampler.scale - sampler.shift)
"""
from __future__ import annotations

from .derivatives import (central_differences, central_gradient_at, central_gradient_source, central_hessian_at,
                          curvatures_from_derivatives, gradient, grid_gradient, grid_hessian, hessian,
                          principal_curvatures, sample)
from .fast import FETCH_FILTERS, BSplineSampler, FetchSampler
from .slice_fetch import SliceFetchSampler
from .kernels import (BSPLINE_DEGREE, BSPLINE_FAMILY, CUBIC, FILTERS, GRADIENTS, PREFILTERED, boundary_of,
                      check_filter, halo_of, is_prefiltered, taps_of)
from .prefilters import bspline_coefficients, coefficient_volume, prefilter, prefilter_slabs, source_for
from .sampling import GridSampler, SlabSampler, make_sampler, sample_index, tap_sums

__all__ = ["FILTERS", "GRADIENTS", "PREFILTERED", "BSPLINE_FAMILY", "BSPLINE_DEGREE", "CUBIC", "FETCH_FILTERS",
           "check_filter", "is_prefiltered", "boundary_of", "halo_of", "taps_of", "prefilter", "prefilter_slabs",
           "bspline_coefficients", "source_for", "coefficient_volume", "sample_index", "tap_sums", "GridSampler",
           "SlabSampler", "FetchSampler",
           "SliceFetchSampler",
           "BSplineSampler", "make_sampler", "central_differences", "grid_gradient", "grid_hessian",
           "central_gradient_source", "central_gradient_at", "central_hessian_at", "sample", "gradient", "hessian",
           "curvatures_from_derivatives",
           "principal_curvatures"]
