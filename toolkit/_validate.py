"""Small argument checks shared by the scene core; each error names the argument."""
from __future__ import annotations

import math


def as_triple(value, name: str) -> tuple[float, float, float]:
    """A finite 3-vector as a tuple of floats, or a ValueError naming ``name``."""
    try:
        vals = tuple(float(v) for v in (value.tolist() if hasattr(value, "tolist") else value))
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be three numbers, got {value!r}") from None
    if len(vals) != 3:
        raise ValueError(f"{name} must have 3 components, got {len(vals)}")
    if not all(math.isfinite(v) for v in vals):
        raise ValueError(f"{name} must be finite, got {vals}")
    return vals


def as_positive_triple(value, name: str) -> tuple[float, float, float]:
    vals = as_triple(value, name)
    if not all(v > 0 for v in vals):
        raise ValueError(f"{name} must be positive, got {vals}")
    return vals


def as_positive_int(value, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, (int,)) and not (
            hasattr(value, "__index__")):
        raise ValueError(f"{name} must be a positive integer, got {value!r}")
    value = int(value)
    if value <= 0:
        raise ValueError(f"{name} must be a positive integer, got {value}")
    return value


def as_positive_float(value, name: str, *, allow_zero: bool = False) -> float:
    try:
        value = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(value) or value < 0 or (value == 0 and not allow_zero):
        raise ValueError(f"{name} must be a finite {'non-negative' if allow_zero else 'positive'} "
                         f"number, got {value}")
    return value


def as_unit_float(value, name: str) -> float:
    try:
        value = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number in [0, 1], got {value!r}") from None
    if not (0.0 <= value <= 1.0):
        raise ValueError(f"{name} must lie in [0, 1], got {value}")
    return value


def one_of(value, choices, name: str):
    """``value`` if it is one of ``choices``, else a ValueError naming ``name`` and the choices."""
    if value not in choices:
        raise ValueError(f"{name} must be one of {', '.join(str(c) for c in choices)}; got {value!r}")
    return value


def opacity_threshold(value, name: str = "early_termination"):
    """An accumulated-opacity threshold in (0, 1], or None (off)."""
    if value is not None and not (0 < float(value) <= 1):
        raise ValueError(f"{name} must lie in (0, 1] or be None, got {value}")
    return value


def step_voxels(value, name: str = "step") -> float:
    """A sample distance in units of the smallest voxel spacing: a positive finite number."""
    try:
        step = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a positive number of voxels, got {value!r}") from None
    if not (step > 0 and math.isfinite(step)):
        raise ValueError(f"{name} must be a positive number of voxels, got {value}")
    return step
