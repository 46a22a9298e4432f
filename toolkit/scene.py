"""What to show (Scene) and what came out (RenderResult, RenderStats)."""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import torch

from ._validate import as_triple
from .camera import Camera
from .compositing import Compositing, as_compositing
from .shading import BlinnPhong, as_shading
from .transfer import TransferFunction
from .volume import Volume


@dataclass(frozen=True, eq=False)
class Scene:
    """One volume, its transfer function, a camera, a compositing operator and optional shading.

    ``compositing`` takes an operator object or its name ("alpha", "mip", "minip", "average",
    "xray", "first_hit"); ``shading`` None, True or a :class:`BlinnPhong`; ``background`` RGB in
    [0, 1]. ``scene.replace(**changes)`` gives a modified copy (caches on the volume survive).
    """
    volume: Volume
    transfer: TransferFunction
    camera: Camera
    compositing: Compositing | str = "alpha"
    shading: BlinnPhong | None = None
    background: tuple[float, float, float] = (0.0, 0.0, 0.0)
    name: str = "scene"

    def __post_init__(self):
        if not isinstance(self.volume, Volume):
            raise ValueError(f"volume must be a toolkit.Volume, got {type(self.volume).__name__}")
        if not isinstance(self.transfer, TransferFunction):
            raise ValueError(f"transfer must be a transfer function, got {type(self.transfer).__name__}")
        if not isinstance(self.camera, Camera):
            raise ValueError(f"camera must be a toolkit.Camera, got {type(self.camera).__name__}")
        object.__setattr__(self, "compositing", as_compositing(self.compositing))
        object.__setattr__(self, "shading", as_shading(self.shading))
        bg = as_triple(self.background, "background")
        if not all(0 <= c <= 1 for c in bg):
            raise ValueError(f"background must be RGB in [0, 1], got {bg}")
        object.__setattr__(self, "background", bg)
        if "labels" in self.transfer.needs and self.volume.labels is None:
            raise ValueError("transfer needs labels but the volume has none (Volume(labels=...))")
        if self.compositing.name == "two_level" and self.volume.labels is None:
            raise ValueError("TwoLevel compositing needs a labelled volume (Volume(labels=...))")

    def replace(self, **changes) -> "Scene":
        return dataclasses.replace(self, **changes)


@dataclass
class RenderStats:
    """Timings and work counters of one render.

    ``seconds``: the frame (excluding view-independent precomputation, reported in
    ``precompute_seconds``); ``samples``: reconstructed samples; ``stages``: names of the optional
    stages that ran ("gradient", "hessian", "shading", "footprint", "skipping"); ``counters``: method
    specific work counts (rays terminated early, blocks skipped, voxels splatted, ...).
    """
    method: str = ""
    options: dict = field(default_factory=dict)
    seconds: float = 0.0
    precompute_seconds: float = 0.0
    samples: int = 0
    stages: list = field(default_factory=list)
    counters: dict = field(default_factory=dict)
    threads: int = 0
    # by-products a method leaves for ``RenderResult.extras`` (``render`` moves them there)
    extras: dict = field(default_factory=dict, repr=False)

    def ran(self, stage: str) -> None:
        if stage not in self.stages:
            self.stages.append(stage)

    def cached(self, volume, key, build):
        """``volume.cached(key, build)``, adding a first-time build to ``precompute_seconds`` (the
        frame time then excludes view-independent work)."""
        return self.timed_build(volume, key, lambda: volume.cached(key, build))

    def timed_build(self, volume, key, build):
        """``build()``, its time added to ``precompute_seconds`` when ``key`` is not yet cached on
        ``volume``: for builders that cache their view-independent part under ``key`` themselves
        (skippers, occupancy)."""
        return self.timed(not volume.is_cached(key), build)

    def timed(self, fresh: bool, build):
        """``build()``, its time added to ``precompute_seconds`` when ``fresh`` (a first build of a
        view-independent part the caller caches itself)."""
        import time
        t0 = time.perf_counter()
        value = build()
        if fresh:
            self.precompute_seconds += time.perf_counter() - t0
        return value


@dataclass
class RenderResult:
    """``image (H, W, 3)`` float32 in [0, 1] composited over the background, ``alpha (H, W)``,
    ``stats``; ``depth (H, W)`` where a method knows it (first hit), else None."""
    image: torch.Tensor
    alpha: torch.Tensor
    stats: RenderStats
    depth: torch.Tensor | None = None
    extras: dict = field(default_factory=dict)
