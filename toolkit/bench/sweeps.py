"""What a benchmark run measures: :class:`BenchConfig`, the scenes it covers, and each method's
sweep of accuracy knobs.

A registered method declares its sweeps on its :class:`toolkit.methods.MethodSpec` (``sweeps`` and
``combos`` for the full run, ``quick_sweeps`` and ``quick_combos`` for ``--quick``): knob -> the
values tried besides the default, one knob at a time from the method's defaults, plus a few
combinations a one-knob sweep misses. VTK's fixed-point caster is not a registered method; its
sweep lives here. Knobs a method's options dataclass does not have are left out, so a method whose
knobs change keeps working; a value its options reject is recorded as unsupported.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

#: SSIM levels the headline reports the fastest configuration for
SSIM_TARGETS = (0.95, 0.98, 0.99)
#: the method name of VTK's fixed-point CPU ray caster in the rows
VTK_METHOD = "vtk_fixed_point"
#: VTK's "default options": its sample distance (in units of the smallest spacing, like ``step``)
VTK_DEFAULT_SAMPLE_DISTANCE = 0.5
#: the VTK peer's sweeps (full, quick): it is not a registered method, so it declares nothing
VTK_SWEEPS = {"sample_distance": (1.0, 0.25, 0.125)}
VTK_QUICK_SWEEPS = {"sample_distance": (1.0, 0.25)}
#: the analytic and real-data scenes every run covers (the hard case is added by :func:`default_scenes`)
BASE_SCENES = ("marschner_lobb", "gaussian_blob", "nested_shells", "sphere")
REAL_SCENES = ("frog", "mni_brain")
#: hard cases worth timing (they scale with ``size`` and use the catalogue's orbit camera), in order
#: of preference; otherwise the first registered ``hard_*`` scene
PREFERRED_HARD = ("hard_anisotropic", "hard_saturated")


def _benchmarked_specs():
    from .. import methods as registry

    return [registry.get(m) for m in registry.names() if m != "reference"]


def declared_sweeps(*, quick: bool = False) -> dict[str, dict[str, tuple]]:
    """Every registered method's declared one-knob sweeps (``quick_sweeps`` with ``quick``), and
    the VTK peer's: method -> knob -> values."""
    attr = "quick_sweeps" if quick else "sweeps"
    out = {spec.name: {k: tuple(v) for k, v in dict(getattr(spec, attr) or {}).items()}
           for spec in _benchmarked_specs()}
    out[VTK_METHOD] = dict(VTK_QUICK_SWEEPS if quick else VTK_SWEEPS)
    return out


def declared_combos(*, quick: bool = False) -> dict[str, tuple[dict, ...]]:
    """Every registered method's declared combinations (``quick_combos`` with ``quick``)."""
    attr = "quick_combos" if quick else "combos"
    out = {}
    for spec in _benchmarked_specs():
        combos = tuple(dict(c) for c in (getattr(spec, attr) or ()))
        if combos:
            out[spec.name] = combos
    return out


@dataclass
class BenchConfig:
    """What one benchmark run measures. ``BenchConfig.quick()`` / ``BenchConfig.full()`` are the two
    presets behind ``dvr bench --quick`` / ``dvr bench``; ``dataclasses.replace`` or
    ``run_bench(**changes)`` adjusts them.

    scenes: scene names (None: :func:`default_scenes`, or none when ``volume`` is given).
    volume: a volume file benchmarked as its own scene; ``transfer``: its TF (None: a default from
        the volume's histogram).
    methods: registered method names, plus ``"vtk_fixed_point"`` for the VTK peer (None: every
        registered method but the reference, and VTK when ``vtk`` and pyvista are available).
    size, width: volume samples per axis (real data and own volumes: of the largest axis) and image
        side of the sweeps. reference_step: the reference's step (smallest-spacing units); None: its
        adaptive default (halved until two images agree; its error estimate goes into the report).
    repeats: timed runs after the warm-up; a configuration whose warm-up frame takes longer than
        ``slow_seconds`` gets ``slow_repeats`` instead (the spread is then from fewer runs; with 0,
        the warm-up's frame time, without its precomputation, is the measurement and the row says
        ``warmup_only``).
    sweeps, combos: per method, knob -> values tried one at a time, and extra combinations (default:
        what each method declares, :func:`declared_sweeps`); a method missing here sweeps nothing.
    effects: measure shading on/off and the 2-D TF against the 1-D one.
    scaling_sizes, scaling_widths: volume sizes (at ``width``) and image sizes (at ``size``) timed
        with each method's default options; scaling_repeats: their timed runs.
    thumbnail: largest side of the images in the per-method contact sheets (pixels).
    """
    scenes: tuple | None = None
    methods: tuple | None = None
    volume: str | None = None
    transfer: object = None
    size: int = 64
    width: int = 128
    reference_step: float | None = None
    repeats: int = 3
    slow_seconds: float = 3.0
    slow_repeats: int = 1
    sweeps: dict = field(default_factory=declared_sweeps)
    combos: dict = field(default_factory=declared_combos)
    vtk: bool = True
    effects: bool = True
    scaling_sizes: tuple = (32, 64, 128)
    scaling_widths: tuple = (64, 128, 256)
    scaling_repeats: int = 2
    thumbnail: int = 64
    label: str = "full"

    @classmethod
    def full(cls, **changes) -> "BenchConfig":
        """Volumes 64³ and images 128² for the sweeps; scaling up to 128³ and 256²; under an hour."""
        return cls(**changes)

    @classmethod
    def quick(cls, **changes) -> "BenchConfig":
        """Volumes 32³ and images 48² (scaling 16³–32³, 24²–48²), fewer knob values: a few minutes."""
        base = dict(size=32, width=48, reference_step=None, repeats=2, slow_seconds=1.0, slow_repeats=0,
                    scaling_sizes=(16, 24, 32), scaling_widths=(24, 36, 48), scaling_repeats=1, thumbnail=48,
                    label="quick")
        base.update(changes)
        if "sweeps" not in base:
            base["sweeps"] = declared_sweeps(quick=True)
        if "combos" not in base:
            base["combos"] = declared_combos(quick=True)
        return cls(**base)


def default_scenes() -> list[str]:
    """The suite's scenes: the analytic ones, one hard case (the first of :data:`PREFERRED_HARD`
    registered, else the first registered ``hard_*`` scene, else ``small_blobs``) and the real data
    (skipped at run time when unavailable)."""
    from .. import scenes as catalogue

    names = catalogue.names()
    hard = [n for n in PREFERRED_HARD if n in names] + [n for n in names if n.startswith("hard_")]
    hard = hard[:1] or (["small_blobs"] if "small_blobs" in names else [])
    return [n for n in BASE_SCENES if n in names] + hard + [n for n in REAL_SCENES if n in names]


def label(options: dict) -> str:
    """``{"step": 0.25, "filter": "nearest"}`` -> ``"step=0.25, filter=nearest"`` (``"defaults"``)."""
    return ", ".join(f"{k}={v}" for k, v in options.items()) if options else "defaults"


def peer_available() -> bool:
    try:
        from .. import peers
        return peers.available()
    except ImportError:
        return False


def benchmarked_methods(config: BenchConfig) -> list[str]:
    """The methods a run covers (see :class:`BenchConfig`); ValueError for an unknown name."""
    from .. import methods as registry

    registered = [m for m in registry.names() if m != "reference"]
    if config.methods is None:
        return registered + ([VTK_METHOD] if config.vtk and peer_available() else [])
    names = []
    for m in config.methods:
        if m == VTK_METHOD:
            if peer_available():
                names.append(m)
        elif m in registered:
            names.append(m)
        else:
            raise ValueError(f"unknown method {m!r}; registered methods: {', '.join(registered)}, "
                             f"or {VTK_METHOD!r} for the VTK peer")
    return names


def check(method: str, scene, options: dict) -> None:
    """Raise ValueError when ``method`` cannot render ``scene`` with ``options``."""
    if method == VTK_METHOD:
        from ..peers import check_supported
        check_supported(scene, "fixed_point")
        unknown = set(options) - {"sample_distance"}
        if unknown:
            raise ValueError(f"unknown VTK option(s) {sorted(unknown)}; supported: sample_distance")
        return
    from .. import methods as registry
    from ..render import make_options

    spec = registry.get(method)
    spec.supports(scene, make_options(spec, options))


def resolved(method: str, options: dict):
    """A hashable identity of the options a method would actually run with."""
    if method == VTK_METHOD:
        return ("sample_distance", float(options.get("sample_distance", VTK_DEFAULT_SAMPLE_DISTANCE)))
    from .. import methods as registry
    from ..render import make_options

    return tuple(sorted(dataclasses.asdict(make_options(registry.get(method), options)).items(), key=str))


def knobs(method: str) -> set[str]:
    """The option names ``method`` has."""
    if method == VTK_METHOD:
        return {"sample_distance"}
    from .. import methods as registry

    return {f.name for f in dataclasses.fields(registry.get(method).options)}


def variants(method: str, config: BenchConfig) -> list[tuple[str, dict]]:
    """``(knob, options)`` pairs of the sweep (without the defaults), in a stable order; knobs the
    method does not have are left out."""
    fields = knobs(method)
    out = []
    for knob, values in (config.sweeps.get(method) or {}).items():
        if knob in fields:
            out += [(knob, {knob: v}) for v in values]
    for combo in (config.combos.get(method) or ()):
        if set(combo) <= fields:
            out.append(("combination", dict(combo)))
    return out


def base_options(method: str, scene, config: BenchConfig) -> tuple[dict | None, str]:
    """The options a method runs this scene with by default: its defaults when supported, else the
    first sweep value that makes it supported (e.g. splat's ``classification="pre"`` for labels);
    ``(None, reason)`` when nothing works."""
    base = {"sample_distance": VTK_DEFAULT_SAMPLE_DISTANCE} if method == VTK_METHOD else {}
    try:
        check(method, scene, base)
        return base, ""
    except ValueError as exc:
        reason = str(exc)
    for knob, opts in variants(method, config):
        if knob == "combination":
            continue
        try:
            check(method, scene, {**base, **opts})
            return {**base, **opts}, ""
        except ValueError:
            pass
    return None, reason
