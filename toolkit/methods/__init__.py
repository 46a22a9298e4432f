"""Rendering methods, one module each, registered by name.

``toolkit.methods()`` lists the registered names (this package module is callable for that); each
method module defines an options dataclass (its accuracy/speed knobs), a ``supports(scene, options)``
check raising ``ValueError``, and a render function, and registers them with :func:`register`.
"""
from __future__ import annotations

import sys
import types
from dataclasses import dataclass
from typing import Callable


@dataclass(frozen=True)
class MethodSpec:
    name: str
    options: type                      # dataclass of keyword-only knobs
    render: Callable                   # (scene, options, stats) -> (image, alpha, depth | None)
    supports: Callable                 # (scene, options) -> None, raises ValueError
    family: str                        # "image-order", "object-order", "hybrid", "oracle"
    summary: str = ""


_REGISTRY: dict[str, MethodSpec] = {}


def register(spec: MethodSpec) -> MethodSpec:
    _REGISTRY[spec.name] = spec
    return spec


def get(name: str) -> MethodSpec:
    _load_all()
    if name not in _REGISTRY:
        raise ValueError(f"unknown method {name!r}; registered methods: {', '.join(names())}")
    return _REGISTRY[name]


def names() -> list[str]:
    _load_all()
    return list(_REGISTRY)


def _load_all() -> None:
    import importlib
    for mod in ("raycast", "reference", "splat", "shearwarp", "parc"):
        try:
            importlib.import_module(f"{__name__}.{mod}")
        except ModuleNotFoundError as exc:  # a method module not written yet
            if exc.name != f"{__name__}.{mod}":
                raise


class _CallableModule(types.ModuleType):
    """Lets ``toolkit.methods()`` return the registered names, as the public contract says."""

    def __call__(self) -> list[str]:
        return names()


sys.modules[__name__].__class__ = _CallableModule
