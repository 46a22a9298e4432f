"""Small argument checks shared by the scene core; each error names the argument."""
from __future__ import annotations

import math
import operator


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


#: the range of world lengths (spacings, opacity unit distances) and of the camera's zoom: the
#: methods work in float32, where products and ratios of lengths beyond it overflow to inf or NaN
WORLD_LENGTH_RANGE = (1e-12, 1e12)
#: the largest |world coordinate| (a volume's origin, a camera's eye or target): beyond it rays lose
#: their direction in float64
WORLD_COORDINATE_MAX = 1e12


def as_positive_triple(value, name: str) -> tuple[float, float, float]:
    vals = as_triple(value, name)
    if not all(v > 0 for v in vals):
        raise ValueError(f"{name} must be positive, got {vals}")
    return vals


def as_world_lengths(value, name: str) -> tuple[float, float, float]:
    """Three positive lengths within :data:`WORLD_LENGTH_RANGE`, else a ValueError naming ``name``."""
    vals = as_positive_triple(value, name)
    lo, hi = WORLD_LENGTH_RANGE
    if not all(lo <= v <= hi for v in vals):
        raise ValueError(f"{name} must lie in [{lo:g}, {hi:g}] (world units; rescale the units), got {vals}")
    return vals


def as_world_length(value, name: str) -> float:
    """A positive length within :data:`WORLD_LENGTH_RANGE`, else a ValueError naming ``name``."""
    lo, hi = WORLD_LENGTH_RANGE
    return number(value, name, lo=lo, hi=hi)


def as_world_point(value, name: str) -> tuple[float, float, float]:
    """Three finite coordinates of magnitude at most :data:`WORLD_COORDINATE_MAX`."""
    vals = as_triple(value, name)
    if not all(abs(v) <= WORLD_COORDINATE_MAX for v in vals):
        raise ValueError(f"{name} must have coordinates within ±{WORLD_COORDINATE_MAX:g}, got {vals}")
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
    try:
        known = any(value == c and type(value) is type(c) for c in choices)
    except Exception:  # a value that cannot be compared (an array) is not a choice
        known = False
    if not known:
        raise ValueError(f"{name} must be one of {', '.join(str(c) for c in choices)}; got {value!r}")
    return value


def opacity_threshold(value, name: str = "early_termination"):
    """An accumulated-opacity threshold in (0, 1], or None (off)."""
    return number(value, name, lo=0.0, hi=1.0, open_lo=True, allow_none=True)


#: the longest sample distance in voxels: far beyond any volume's diagonal, far below float32's range
MAX_STEP_VOXELS = 1e6


def step_voxels(value, name: str = "step") -> float:
    """A sample distance in units of the smallest voxel spacing: a number in (0, MAX_STEP_VOXELS]."""
    return number(value, name, lo=0.0, hi=MAX_STEP_VOXELS, open_lo=True)


#: the default work budget of a method's ``max_samples`` option: the samples (ray samples, resampled
#: plane pixels, splatted sheet cells) a frame may take; estimated before any work starts
DEFAULT_MAX_SAMPLES = 1 << 32
#: one ray (one plane loop, one voxel's slab pieces) may take at most ``max_samples // RAY_SHARE``:
#: the work along a ray is sequential, so a single endless ray would hang a frame of few pixels
RAY_SHARE = 4096
#: the largest budget an option may set (int64 counters stay exact below it)
MAX_BUDGET = 1 << 62


def integer(value, name: str, *, lo: int = 1, hi: int | None = None, allow_none: bool = False):
    """An integer in ``[lo, hi]`` (an integral float is read as one; bools and strings are not
    numbers here), or None where ``allow_none``; else a ValueError naming ``name``."""
    if value is None and allow_none:
        return None
    what = f"an integer in [{lo}, {hi}]" if hi is not None else f"an integer >= {lo}"
    what += " or None" if allow_none else ""
    if isinstance(value, (bool, str)):
        raise ValueError(f"{name} must be {what}, got {value!r}")
    try:
        iv = operator.index(value)
    except TypeError:
        if not (isinstance(value, float) and math.isfinite(value) and value == int(value)):
            raise ValueError(f"{name} must be {what}, got {value!r}") from None
        iv = int(value)
    if iv < lo or (hi is not None and iv > hi):
        raise ValueError(f"{name} must be {what}, got {iv}")
    return iv


def number(value, name: str, *, lo: float | None = None, hi: float | None = None, open_lo: bool = False,
           allow_none: bool = False):
    """A finite real number in ``[lo, hi]`` (``(lo, hi]`` with ``open_lo``), or None where
    ``allow_none``; bools and strings are refused. Else a ValueError naming ``name``."""
    if value is None and allow_none:
        return None
    rng = f"{'(' if open_lo or lo is None else '['}{'-inf' if lo is None else f'{lo:g}'}, {'inf)' if hi is None else f'{hi:g}]'}"
    what = f"a finite number in {rng}" + (" or None" if allow_none else "")
    if isinstance(value, (bool, str)):
        raise ValueError(f"{name} must be {what}, got {value!r}")
    try:
        v = float(value)
    except (TypeError, ValueError, OverflowError):
        raise ValueError(f"{name} must be {what}, got {value!r}") from None
    if not math.isfinite(v) or (lo is not None and (v <= lo if open_lo else v < lo)) or (hi is not None and v > hi):
        raise ValueError(f"{name} must be {what}, got {value!r}")
    return v


def boolean(value, name: str) -> bool:
    """``value`` if it is True or False (not 0, 1 or a string), else a ValueError naming ``name``."""
    if not isinstance(value, bool):
        raise ValueError(f"{name} must be True or False, got {value!r}")
    return value


def budget(value, name: str = "max_samples") -> int:
    """A work budget: a positive integer up to :data:`MAX_BUDGET`."""
    return integer(value, name, lo=1, hi=MAX_BUDGET)


def within_budget(estimate: float, limit: int, *, what: str, method: str, knobs: str,
                  name: str = "max_samples") -> None:
    """Refuse a frame whose estimated work ``estimate`` exceeds ``limit`` (the method's
    ``max_samples``) before it starts: a ValueError with the estimate, the knobs that lower it and
    the option that raises the limit. NaN and inf estimates are refused too."""
    if not float(estimate) <= float(limit):
        raise ValueError(f"{method}: this frame needs about {float(estimate):.3g} {what}, beyond "
                         f"{name} (here a limit of {int(limit):,}: the work budget); {knobs}, or raise {name}")


#: the default largest image (pixels) a frame may have: 8192², whose colour and alpha alone take 1 GiB
#: in float32; ``render(..., max_pixels=N)`` raises it
MAX_PIXELS = 1 << 26


def check_image_size(camera, max_pixels: int = MAX_PIXELS) -> None:
    """Refuse an image of more than ``max_pixels`` pixels before any work: a ValueError naming the
    camera's width and height, the image buffers' size and the option that raises the limit."""
    max_pixels = budget(max_pixels, "max_pixels")
    pixels = camera.width * camera.height
    if pixels > max_pixels:
        raise ValueError(f"an image of width={camera.width} × height={camera.height} = {pixels:,} pixels "
                         f"(about {pixels * 16 / 2**30:.3g} GiB of colour and alpha alone) is beyond "
                         f"max_pixels={max_pixels:,}; lower width and height, or pass max_pixels=")
