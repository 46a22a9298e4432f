"""The catalogue of named scenes: :func:`register` a builder, :func:`names`, :func:`describe` and
:func:`load` by name. A builder takes ``size`` (samples per axis, or None for its default) and
returns ``(volume, transfer, extra)``, ``extra`` holding Scene fields (and ``_camera`` for a fixed
camera)."""
from __future__ import annotations

import re
from typing import Callable

from .._validate import integer
from ..camera import Camera
from ..compositing import as_compositing
from ..scene import Scene
from ..transfer import TransferFunction1D
from .own_volume import _is_profile, profile_tf

_CATALOGUE: dict[str, Callable] = {}


def register(name: str):
    def deco(fn):
        _CATALOGUE[name] = fn
        return fn
    return deco


def names(*, hard: bool | None = None) -> list[str]:
    """Names of the registered scenes (``hard=True``: only the ``hard_`` cases, False: none of them)."""
    return [n for n in _CATALOGUE if hard is None or n.startswith("hard_") == hard]


def describe(name: str) -> str:
    """One line about the scene ``name``: the first sentence of its builder's docstring."""
    if name not in _CATALOGUE:
        raise ValueError(f"unknown scene {name!r}; available scenes: {', '.join(names())}")
    doc = " ".join((_CATALOGUE[name].__doc__ or "").split())
    doc = re.sub(r":\w+:`([^`]*)`", r"\1", doc).replace("``", "")
    first = re.split(r"(?<!\bal)\.\s+(?=[A-Z(])", doc, maxsplit=1)[0] if doc else ""
    first = first.rstrip(".")
    if len(first) > 100:  # keep the catalogue listing to one line a scene: the first clause
        first = re.split(r":\s|;\s", first, maxsplit=1)[0]
    if len(first) > 100:
        first = first[:99].rsplit(" ", 1)[0] + "…"
    return (first[:1].upper() + first[1:]) or name


#: the largest ``size`` (samples per axis) a catalogue scene is built at: 1024³ float32 voxels are
#: 4 GiB, and ``toolkit.io.MAX_VOXELS`` (2³⁰) caps a volume file the same way
MAX_SCENE_SIZE = 1024


def load(name: str, *, size: int | None = None, width: int = 128, height: int | None = None,
         azimuth: float = 30.0, elevation: float = 20.0, fov: float | None = None, **changes) -> Scene:
    """Build the scene ``name``; ``size`` is the volume's samples per axis (scene default if None)."""
    if name not in _CATALOGUE:
        raise ValueError(f"unknown scene {name!r}; available scenes: {', '.join(names())}")
    size = integer(size, "size", lo=1, hi=MAX_SCENE_SIZE, allow_none=True)
    height = width if height is None else height
    volume, transfer, extra = _CATALOGUE[name](size)
    extra = dict(extra)
    camera = extra.pop("_camera", None) or Camera.orbit(volume, azimuth, elevation, width=width, height=height,
                                                         fov=fov)
    scene = Scene(volume=volume, transfer=transfer, camera=camera, name=name, **extra)
    if not changes:
        return scene
    if "compositing" in changes and "transfer" not in changes:
        op = as_compositing(changes["compositing"])
        if op.name != scene.compositing.name and _is_profile(op) and isinstance(transfer, TransferFunction1D):
            # the scene's TF holds opacities per unit distance for alpha compositing (often a few
            # percent): as the final opacity of a ray's maximum it would leave the image nearly black
            changes = dict(changes, transfer=profile_tf(transfer, volume, op))
    return scene.replace(**changes)
