"""The filters' names and their 1-D kernel weights (value, first and second derivative).

Boundaries: taps outside the grid read the edge sample (``clamp``) for the filters over raw data,
and the mirrored sample (``mirror``: ``c[-1] = c[1]``, ``c[n] = c[n-2]``) for the prefiltered
B-splines, whose coefficients were computed for a mirror-extended signal.
"""
from __future__ import annotations

import torch

FILTERS = ("nearest", "trilinear", "cubic_bspline", "catmull_rom", "cubic_bspline_interp", "cubic_bspline_quasi",
           "quintic_bspline_interp")
# the prefiltered filters: name -> coefficient kind (see :mod:`.prefilters`); they evaluate a
# B-spline over coefficients, never over the raw samples
PREFILTERED = {"cubic_bspline_interp": "interp", "cubic_bspline_quasi": "quasi",
               "quintic_bspline_interp": "quintic_interp"}
# the filters whose value is a B-spline of a stack (raw data or coefficients), and its degree
BSPLINE_DEGREE = {"cubic_bspline": 3, "cubic_bspline_interp": 3, "cubic_bspline_quasi": 3,
                  "quintic_bspline_interp": 5}
BSPLINE_FAMILY = tuple(BSPLINE_DEGREE)
# the smooth filters: derivatives of the kernel itself (gradient="filter", Hessians)
CUBIC = ("catmull_rom",) + BSPLINE_FAMILY
GRADIENTS = ("central", "filter")


def check_filter(name: str) -> str:
    if name not in FILTERS:
        raise ValueError(f"filter must be one of {', '.join(FILTERS)}; got {name!r}")
    return name


def is_prefiltered(name: str) -> bool:
    """Whether ``filter`` samples prefiltered B-spline coefficients (not the raw data)."""
    return check_filter(name) in PREFILTERED


def boundary_of(name: str) -> str:
    """How taps beyond the grid are read for ``filter``: ``"mirror"`` or ``"clamp"``."""
    return "mirror" if check_filter(name) in PREFILTERED else "clamp"


def check_source(name: str, coefficients: bool) -> str:
    """Refuse raw data with a prefiltered filter (the usual mistake: it would render the blurred,
    non-interpolating B-spline under the interpolating filter's name)."""
    check_filter(name)
    if name in PREFILTERED and not coefficients:
        raise ValueError(f"filter {name!r} samples B-spline coefficients, not the raw data: stack "
                         f"toolkit.reconstruction.source_for(volume, {name!r}) and pass coefficients=True")
    return name


def bspline_weights(t: torch.Tensor, order: int) -> torch.Tensor:
    """Cubic B-spline tap weights at fractional offsets ``t (N,)`` -> ``(N, 4)`` for the taps at
    ``floor - 1 .. floor + 2``; ``order`` 0, 1 or 2 is the derivative."""
    return torch.stack(bspline_columns(t, order), dim=-1)


def bspline_columns(t: torch.Tensor, order: int) -> tuple:
    """:func:`bspline_weights` as a tuple of 4 tensors shaped like ``t``, one per tap."""
    t2 = t * t
    if order == 0:
        s = 1 - t
        return (s * s * s / 6, (3 * t2 * t - 6 * t2 + 4) / 6, (-3 * t2 * t + 3 * t2 + 3 * t + 1) / 6, t2 * t / 6)
    if order == 1:
        s = 1 - t
        return (-s * s / 2, 1.5 * t2 - 2 * t, -1.5 * t2 + t + 0.5, t2 / 2)
    if order == 2:
        return (1 - t, 3 * t - 2, 1 - 3 * t, t)
    raise ValueError(f"derivative order must be 0, 1 or 2; got {order}")


def quintic_weights(t: torch.Tensor, order: int) -> torch.Tensor:
    """Quintic B-spline tap weights at ``t (N,)`` -> ``(N, 6)`` for the taps ``floor - 2 .. floor + 3``.

    ``β5^(d)(x) = (-sign x)^d / (5-d)! · Σ_k (-1)^k C(6, k) (3 - |x| - k)_+^(5-d)``: in the
    variable ``3 - |x|`` the terms stay small near the support's ends (float32-safe)."""
    return torch.stack(quintic_columns(t, order), dim=-1)


def quintic_columns(t: torch.Tensor, order: int) -> tuple:
    """:func:`quintic_weights` as a tuple of 6 tensors shaped like ``t``, one per tap."""
    if order not in (0, 1, 2):
        raise ValueError(f"derivative order must be 0, 1 or 2; got {order}")
    binom = (1.0, -6.0, 15.0, -20.0)
    fact = (120.0, 24.0, 6.0)[order]
    cols = []
    for j in range(-2, 4):
        x = t - j
        u = 3 - x.abs()
        acc = torch.zeros_like(t)
        for k, b in enumerate(binom):
            acc = acc + b * (u - k).clamp_min(0) ** (5 - order)
        if order == 1:
            acc = -torch.sign(x) * acc
        cols.append(acc / fact)
    return tuple(cols)


def taps_of(kind: str) -> tuple[int, int]:
    """``(first tap offset from floor, number of taps)`` of a filter."""
    if kind == "trilinear":
        return 0, 2
    if BSPLINE_DEGREE.get(kind) == 5:
        return -2, 6
    return -1, 4


def halo_of(kind: str) -> int:
    """Cells a filter's taps reach beyond the sample's own cell: 0 (nearest, trilinear), 1 (the
    cubics), 2 (the quintic). Min/max structures widen each block by it."""
    check_filter(kind)
    return 0 if kind in ("nearest", "trilinear") else -taps_of(kind)[0]


def weights(t: torch.Tensor, kind: str, order: int) -> torch.Tensor:
    """Weights of the taps for fractional offsets ``t (N,)`` -> ``(N, taps)``, the ``order``-th
    derivative of the kernel (0, 1 or 2). Cubic taps sit at floor-1 .. floor+2, quintic at
    floor-2 .. floor+3, linear at floor, floor+1 (:func:`taps_of`)."""
    if kind in BSPLINE_DEGREE:
        return quintic_weights(t, order) if BSPLINE_DEGREE[kind] == 5 else bspline_weights(t, order)
    return torch.stack(weight_columns(t, kind, order), dim=-1)


def weight_columns(t: torch.Tensor, kind: str, order: int) -> tuple:
    """:func:`weights` as a tuple of tensors shaped like ``t`` (any shape), one per tap (no stacking:
    the fast samplers combine taps column by column)."""
    if BSPLINE_DEGREE.get(kind) == 3:
        return bspline_columns(t, order)
    if kind in BSPLINE_DEGREE:
        return quintic_columns(t, order)
    if order not in (0, 1, 2):
        raise ValueError(f"derivative order must be 0, 1 or 2; got {order}")
    if kind == "trilinear":
        one = torch.ones_like(t)
        return [(1 - t, t), (-one, one), (0 * one, 0 * one)][order]
    if kind != "catmull_rom":
        raise ValueError(kind)
    t2 = t * t
    if order == 0:
        t3 = t2 * t
        return (-t3 + 2 * t2 - t) / 2, (3 * t3 - 5 * t2 + 2) / 2, (-3 * t3 + 4 * t2 + t) / 2, (t3 - t2) / 2
    if order == 1:
        return (-3 * t2 + 4 * t - 1) / 2, (9 * t2 - 10 * t) / 2, (-9 * t2 + 8 * t + 1) / 2, (3 * t2 - 2 * t) / 2
    return 2 - 3 * t, 9 * t - 5, 4 - 9 * t, 3 * t - 1


def mirror_index(i: torch.Tensor, n: int) -> torch.Tensor:
    """Integer indices ``i`` folded into ``0 .. n-1`` by mirroring about the end samples (whole-sample
    symmetry, period ``2n - 2``: ``-1 -> 1``, ``n -> n - 2``), as ``scipy.ndimage``'s ``"mirror"``."""
    if n == 1:
        return torch.zeros_like(i)
    period = 2 * n - 2
    m = torch.remainder(i, period)
    return torch.where(m >= n, period - m, m)
