"""``render(scene, method, **options)``: look up the method, build its options, check support, time."""
from __future__ import annotations

import dataclasses
import time

import torch

from . import methods as _methods
from .scene import RenderResult, RenderStats, Scene


def make_options(spec, options: dict):
    """The method's options dataclass from keyword arguments; unknown names raise ValueError."""
    known = [f.name for f in dataclasses.fields(spec.options)]
    unknown = sorted(set(options) - set(known))
    if unknown:
        raise ValueError(f"unknown option {', '.join(map(repr, unknown))} for method {spec.name!r}; "
                         f"supported options: {', '.join(known)}")
    return spec.options(**options)


def render(scene: Scene, method: str = "raycast", **options) -> RenderResult:
    """Render ``scene`` with the registered ``method``; ``options`` are the method's knobs.

    Returns a :class:`RenderResult` whose ``stats.seconds`` is the frame time without
    view-independent precomputation (``stats.precompute_seconds``, e.g. gradients or footprint
    tables built on first use and cached on the volume).
    """
    if not isinstance(scene, Scene):
        raise ValueError(f"scene must be a toolkit.Scene, got {type(scene).__name__}")
    spec = _methods.get(method)
    opts = make_options(spec, options)
    spec.supports(scene, opts)
    stats = RenderStats(method=method, options=dataclasses.asdict(opts), threads=torch.get_num_threads())
    t0 = time.perf_counter()
    image, alpha, depth = spec.render(scene, opts, stats)
    total = time.perf_counter() - t0
    stats.seconds = max(total - stats.precompute_seconds, 0.0)
    image = image.to(torch.float32).clamp(0, 1).contiguous()
    alpha = alpha.to(torch.float32).clamp(0, 1).contiguous()
    extras, stats.extras = stats.extras, {}
    return RenderResult(image=image, alpha=alpha, stats=stats,
                        depth=None if depth is None else depth.to(torch.float32), extras=extras)
