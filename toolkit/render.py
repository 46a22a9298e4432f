"""``render(scene, method, **options)``: look up the method, build its options, check support, time."""
from __future__ import annotations

import dataclasses
import math
import re
import time

import torch

from . import methods as _methods
from ._validate import MAX_PIXELS, check_image_size
from .scene import RenderResult, RenderStats, Scene


def _type_names(annotation) -> set[str]:
    """``"float | None"`` -> ``{"float", "None"}`` (dataclass field types are strings here)."""
    text = annotation if isinstance(annotation, str) else getattr(annotation, "__name__", str(annotation))
    text = re.sub(r"^Optional\[(.*)\]$", r"\1 | None", text.strip())
    return {t.strip() for t in text.split("|")}


def _coerce(method: str, name: str, value, annotation):
    """``value`` converted to the option's declared type where that is unambiguous (a number written
    as a string, an integral float for an int), or a ValueError naming the option. Range checks stay
    with the method's options class."""
    kinds = _type_names(annotation)
    what = f"option {name!r} of method {method!r}"
    if value is None:
        if "None" in kinds:
            return None
        raise ValueError(f"{what} must be {' or '.join(sorted(kinds))}, not None")
    if "bool" in kinds and not kinds & {"int", "float"}:
        # only a real bool: the CLI reads True/False as Python literals, and "yes" or 1 may be a typo
        if not isinstance(value, bool):
            raise ValueError(f"{what} must be True or False, got {value!r}")
        return value
    numeric = kinds & {"int", "float"}
    if numeric and not (isinstance(value, str) and "str" in kinds):
        if isinstance(value, bool):
            raise ValueError(f"{what} must be a number, got {value!r}")
        if isinstance(value, str):
            try:
                value = float(value.strip())
            except ValueError:
                raise ValueError(f"{what} must be a number, got {value!r}") from None
        if not isinstance(value, (int, float)):
            raise ValueError(f"{what} must be a number, got {type(value).__name__} {value!r}")
        if "float" in numeric:
            return float(value)
        if isinstance(value, float):
            if not math.isfinite(value) or value != int(value):
                raise ValueError(f"{what} must be an integer, got {value!r}")
            value = int(value)
        return value
    if "str" in kinds and not isinstance(value, str):
        raise ValueError(f"{what} must be a string, got {type(value).__name__} {value!r}")
    return value


def make_options(spec, options: dict):
    """The method's options dataclass from keyword arguments; unknown names raise ValueError.

    Values are first coerced to the field's declared type (``"0.5"`` -> 0.5 for a float, ``2.0`` -> 2
    for an int), so a value that cannot be read as that type fails with a message naming the option
    instead of a conversion error; the options class then checks ranges and choices.
    """
    fields = {f.name: f for f in dataclasses.fields(spec.options)}
    unknown = sorted(set(options) - set(fields))
    if unknown:
        raise ValueError(f"unknown option {', '.join(map(repr, unknown))} for method {spec.name!r}; "
                         f"supported options: {', '.join(fields)}")
    coerced = {k: _coerce(spec.name, k, v, fields[k].type) for k, v in options.items()}
    try:
        return spec.options(**coerced)
    except (TypeError, OverflowError) as exc:  # a check that met a type it did not expect
        raise ValueError(f"bad option for method {spec.name!r} ({', '.join(f'{k}={v!r}' for k, v in coerced.items())}): "
                         f"{exc}") from None


def _docstring_entries(doc: str, names: list[str]) -> dict[str, str]:
    """The ``name: description`` entries of an options docstring: an entry starts a line (or follows
    a sentence's full stop) with one or more field names, ``a, b: ...``."""
    lines = "\n".join(line.strip() for line in (doc or "").splitlines())
    alt = "|".join(re.escape(n) for n in sorted(names, key=len, reverse=True))
    heads = list(re.finditer(rf"(?:^|(?<=\n)|(?<=\. ))((?:{alt})(?:, (?:{alt}))*): ", lines))
    out: dict[str, str] = {}
    for i, m in enumerate(heads):
        end = heads[i + 1].start() if i + 1 < len(heads) else len(lines)
        for n in m.group(1).split(", "):
            out.setdefault(n, " ".join(lines[m.end():end].split()))
    return out


def describe_options(spec) -> list[tuple[str, str, object, str]]:
    """``[(name, type, default, description), ...]`` for a method's options, read from its options
    dataclass: the fields' types and defaults, and the ``name: description`` entries of the class
    docstring (or of a base class's, for options it inherits)."""
    fields = dataclasses.fields(spec.options)
    names = [f.name for f in fields]
    docs: dict[str, str] = {}
    for cls in spec.options.__mro__:
        if "__doc__" in vars(cls) and cls is not object:
            for k, v in _docstring_entries(vars(cls)["__doc__"], names).items():
                docs.setdefault(k, v)
    out = []
    for f in fields:
        default = f.default if f.default is not dataclasses.MISSING else (
            f.default_factory() if f.default_factory is not dataclasses.MISSING else None)
        out.append((f.name, f.type if isinstance(f.type, str) else getattr(f.type, "__name__", str(f.type)),
                    default, docs.get(f.name, "")))
    return out


def _unit_float32(x: torch.Tensor) -> torch.Tensor:
    """``x`` as a contiguous float32 tensor clamped to [0, 1], copied only where that changes it
    (a 4096² RGBA frame is 256 MiB: a method's own float32 output in range is returned as is)."""
    x = x.to(torch.float32).contiguous()
    if x.numel():
        lo, hi = torch.aminmax(x)
        if not (lo >= 0 and hi <= 1):  # NaN fails both and is kept as NaN
            x = x.clamp(0, 1)
    return x


def render(scene: Scene, method: str = "raycast", *, max_pixels: int = MAX_PIXELS, **options) -> RenderResult:
    """Render ``scene`` with the registered ``method``; ``options`` are the method's knobs.

    ``max_pixels`` bounds the image (default :data:`MAX_PIXELS`, 8192²): a larger camera image is
    refused with a ValueError before any work starts.

    Returns a :class:`RenderResult` whose ``stats.seconds`` is the frame time without
    view-independent precomputation (``stats.precompute_seconds``, e.g. gradients or footprint
    tables built on first use and cached on the volume).

    Before the method runs: option values are coerced to their declared types (:func:`make_options`)
    and ``scene.volume.check_data()`` drops caches the data has outgrown and refuses data that turned
    NaN or inf after construction (a ValueError naming the volume data; checked once per data
    version, outside the frame time).
    """
    if not isinstance(scene, Scene):
        raise ValueError(f"scene must be a toolkit.Scene, got {type(scene).__name__}")
    spec = _methods.get(method)
    opts = make_options(spec, options)
    check_image_size(scene.camera, max_pixels)
    scene.volume.check_data()  # stale caches after NumPy writes; NaN written after construction
    spec.supports(scene, opts)
    stats = RenderStats(method=method, options=dataclasses.asdict(opts), threads=torch.get_num_threads())
    t0 = time.perf_counter()
    image, alpha, depth = spec.render(scene, opts, stats)
    total = time.perf_counter() - t0
    stats.seconds = max(total - stats.precompute_seconds, 0.0)
    image, alpha = _unit_float32(image), _unit_float32(alpha)
    extras, stats.extras = stats.extras, {}
    return RenderResult(image=image, alpha=alpha, stats=stats,
                        depth=None if depth is None else depth.to(torch.float32), extras=extras)
