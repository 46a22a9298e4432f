"""Rendering methods, one module (or package) each, registered by name.

``toolkit.methods()`` lists the registered names (this package module is callable for that); each
method module defines an options dataclass (its accuracy/speed knobs), a ``supports(scene, options)``
check raising ``ValueError``, and a render function, and registers them with :func:`register`.
The registry finds the method modules itself: every module or sub-package of ``toolkit.methods``
whose name does not start with ``_`` is imported once, so adding a method means adding a file.
"""
from __future__ import annotations

import importlib
import pkgutil
import sys
import types
from dataclasses import dataclass, field
from typing import Callable, Mapping


@dataclass(frozen=True)
class MethodSpec:
    """A registered method: its knobs, its render and support check, and its benchmark sweeps.

    The sweeps are what ``dvr bench`` tries for this method: ``sweeps`` maps a knob of ``options``
    to the values tried one at a time besides the default, ``combos`` lists knob combinations a
    one-knob sweep misses (those tend to lie on the speed/quality Pareto front); ``quick_sweeps`` /
    ``quick_combos`` are the smaller sets of ``dvr bench --quick``. Empty: the method is rendered
    with its defaults only.
    """

    name: str
    options: type                      # dataclass of keyword-only knobs
    render: Callable                   # (scene, options, stats) -> (image, alpha, depth | None)
    supports: Callable                 # (scene, options) -> None, raises ValueError
    family: str                        # "image-order", "object-order", "hybrid", "oracle"
    summary: str = ""
    sweeps: Mapping[str, tuple] = field(default_factory=dict)
    combos: tuple[dict, ...] = ()
    quick_sweeps: Mapping[str, tuple] = field(default_factory=dict)
    quick_combos: tuple[dict, ...] = ()


_REGISTRY: dict[str, MethodSpec] = {}


def register(spec: MethodSpec) -> MethodSpec:
    _REGISTRY[spec.name] = spec
    return spec


def get(name: str) -> MethodSpec:
    _load_all()
    if name not in _REGISTRY:
        raise ValueError(f"unknown method {name!r}; registered methods: {', '.join(names())}")
    return _REGISTRY[name]


#: the order in which :func:`names` lists the families (then by name): the same order in every
#: program, whatever imported which method first
FAMILIES = ("image-order", "object-order", "hybrid", "oracle")


def names() -> list[str]:
    """Registered method names: image order, object order, hybrid, then the oracle; by name within."""
    _load_all()
    rank = {f: i for i, f in enumerate(FAMILIES)}
    return sorted(_REGISTRY, key=lambda n: (rank.get(_REGISTRY[n].family, len(rank)), n))


_ALL_LOADED = False


def _load_all() -> None:
    """Import every public module / sub-package of this package; each registers its method.

    Modules starting with ``_`` are helpers shared by the methods, not methods. The package
    directory is scanned once per process (``get`` runs before every frame).
    """
    global _ALL_LOADED
    if _ALL_LOADED:
        return
    for info in pkgutil.iter_modules(__path__):
        if not info.name.startswith("_"):
            importlib.import_module(f"{__name__}.{info.name}")
    _ALL_LOADED = True


class _CallableModule(types.ModuleType):
    """Lets ``toolkit.methods()`` return the registered names, as the public contract says."""

    def __call__(self) -> list[str]:
        return names()


sys.modules[__name__].__class__ = _CallableModule
