"""Side-by-side comparison (``dvr compare``) and the benchmark suite (``dvr bench``).

Timing protocol everywhere: one warm-up render (builds view-independent caches, reported apart as
precomputation), then ``repeats`` timed renders; the median and the spread (min, max) are recorded
with the thread count. Quality is scored against ``method="reference"`` on the same scene.

The suite (:func:`run_bench`, configured by :class:`BenchConfig`) renders every scene of the
catalogue with every registered method across its accuracy knobs (one knob at a time from the
method's defaults, plus a few combinations), VTK's fixed-point caster beside them, the cost of each
effect (shading, gradient-modulated opacity, pre- vs post-classification) and the scaling with
volume and image size. It writes, to ``out``:

- ``results.jsonl``: one row per run (see :func:`run_bench` for the fields); rows of kind ``"fit"``
  hold the scaling exponents fitted to the scaling runs they name, so that every number in the
  report comes from a row;
- ``summary.csv``: the runs, one line each, the columns a spreadsheet needs;
- ``report.md`` with its PNG plots and image grids beside it, written from the rows alone by
  :func:`write_report` (regenerate it with ``write_report(load_rows(out / "results.jsonl"), out)``).
"""
from __future__ import annotations

import csv
import dataclasses
import json
import math
import os
import platform
import re
import statistics
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import torch

from . import metrics
from .render import render


def machine_info() -> dict:
    """What the numbers were measured on."""
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return {"cpu": cpu, "cores": os.cpu_count(), "threads": torch.get_num_threads(),
            "torch": torch.__version__, "python": platform.python_version(),
            "platform": platform.platform()}


def timed(fn, repeats: int = 3) -> tuple[object, dict]:
    """Run ``fn()`` once to warm up, then ``repeats`` times; ``(last result, timing dict)``.

    ``fn`` returns a RenderResult; its ``stats.seconds`` (frame time without precomputation) is used.
    """
    first = fn()
    pre = first.stats.precompute_seconds
    times = []
    res = first
    for _ in range(repeats):
        res = fn()
        times.append(res.stats.seconds)
    return res, {"seconds": statistics.median(times), "min": min(times), "max": max(times),
                 "runs": repeats, "precompute_seconds": pre}


def _vtk_available() -> bool:
    try:
        from . import peers  # noqa: F401
        return True
    except ImportError:
        return False


def compare(scene_name: str, *, size: int | None = None, width: int = 256, out: str = "out/compare",
            vtk: bool = True, repeats: int = 3, methods: list[str] | None = None) -> list[dict]:
    """Render ``scene_name`` with every registered method (default options) and VTK's fixed-point
    caster; write ``compare.png`` (images with time and SSIM under each, and error maps),
    ``results.json`` and ``summary.md`` to ``out``; return the rows."""
    import toolkit

    from .io import save_png  # noqa: F401  (fails early if io is missing)

    out_dir = Path(out)
    out_dir.mkdir(parents=True, exist_ok=True)
    scene = toolkit.scenes.load(scene_name, size=size, width=width)
    t0 = time.perf_counter()
    ref = render(scene, "reference")
    ref_seconds = time.perf_counter() - t0
    names = methods or [m for m in toolkit.methods() if m != "reference"]
    rows, images = [], []
    for name in names:
        spec = toolkit.methods.get(name)
        try:
            spec.supports(scene, spec.options())
        except ValueError as exc:
            rows.append({"method": name, "supported": False, "reason": str(exc)})
            continue
        res, timing = timed(lambda: render(scene, name), repeats)
        rows.append(_row(name, res, timing, ref))
        images.append((name, res.image))
    if vtk and _vtk_available():
        from .peers import render_vtk
        try:
            res, timing = timed(lambda: render_vtk(scene, mapper="fixed_point", sample_distance=0.5), repeats)
            rows.append(_row("vtk_fixed_point", res, timing, ref))
            images.append(("vtk_fixed_point", res.image))
        except (RuntimeError, ValueError) as exc:
            rows.append({"method": "vtk_fixed_point", "supported": False, "reason": str(exc)})
    rows.append({"method": "reference", "supported": True, "seconds": ref_seconds, "ssim": 1.0,
                 "psnr": float("inf"), "samples": ref.stats.samples})
    images.append(("reference", ref.image))
    _write_compare(out_dir, scene, rows, images, ref)
    return rows


def _row(name, res, timing, ref) -> dict:
    return {"method": name, "supported": True, **timing, "samples": res.stats.samples,
            "ssim": metrics.ssim(res.image, ref.image), "psnr": metrics.psnr(res.image, ref.image),
            "threads": res.stats.threads, "stages": list(res.stats.stages),
            "counters": dict(res.stats.counters), "options": res.stats.options}


def _write_compare(out_dir: Path, scene, rows, images, ref) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    by_name = {r["method"]: r for r in rows}
    n = len(images)
    fig, axes = plt.subplots(2, n, figsize=(2.6 * n, 5.9), squeeze=False)
    for i, (name, img) in enumerate(images):
        r = by_name[name]
        axes[0, i].imshow(img.clamp(0, 1).numpy())
        cap = (f"{name}\n{r['seconds']:.3f} s" + (f", SSIM {r['ssim']:.3f}" if name != "reference" else ""))
        axes[0, i].set_title(cap, fontsize=9)
        err = metrics.error_map(img, ref.image)
        axes[1, i].imshow(err.numpy(), cmap="magma", vmin=0, vmax=0.25)
        axes[1, i].set_title("|error| (0..0.25)" if name != "reference" else "", fontsize=8)
        for ax in axes[:, i]:
            ax.axis("off")
    fig.suptitle(f"{scene.name}: {tuple(scene.volume.shape)} -> {scene.camera.width}x{scene.camera.height}, "
                 f"{scene.compositing.name}{', shaded' if scene.shading else ''}", fontsize=10)
    fig.tight_layout(h_pad=1.5)  # room for the error maps' titles
    fig.savefig(out_dir / "compare.png", dpi=90)
    plt.close(fig)
    info = machine_info()
    (out_dir / "results.json").write_text(json.dumps({"scene": scene.name, "machine": info, "rows": rows},
                                                     indent=1, default=str))
    lines = [f"# {scene.name}: every method side by side", "",
             f"Machine: {info['cpu']}, {info['threads']} threads, torch {info['torch']}.", "",
             "| method | frame (s, median) | precompute (s) | samples | SSIM vs reference | PSNR (dB) |",
             "|---|---|---|---|---|---|"]
    for r in rows:
        if not r.get("supported", True):
            lines.append(f"| {r['method']} | not supported: {r['reason']} | | | | |")
            continue
        lines.append(f"| {r['method']} | {r['seconds']:.3f} | {r.get('precompute_seconds', 0):.3f} | "
                     f"{r.get('samples', 0)} | {r['ssim']:.4f} | {r['psnr']:.1f} |")
    lines += ["", "![compare](compare.png)", ""]
    (out_dir / "summary.md").write_text("\n".join(lines))
    print("\n".join(lines[4:-3]))
    print(f"-> {out_dir / 'compare.png'}, {out_dir / 'summary.md'}")


# =====================================================================================================
# The benchmark suite: `dvr bench`
# =====================================================================================================
#: SSIM levels the headline reports the fastest configuration for
SSIM_TARGETS = (0.95, 0.99)
#: the method name of VTK's fixed-point CPU ray caster in the rows
VTK_METHOD = "vtk_fixed_point"
#: VTK's "default options": its sample distance (in units of the smallest spacing, like ``step``)
VTK_DEFAULT_SAMPLE_DISTANCE = 0.5
#: the analytic and real-data scenes every run covers (the hard case is added by :func:`default_scenes`)
BASE_SCENES = ("marschner_lobb", "gaussian_blob", "nested_shells", "sphere")
REAL_SCENES = ("frog", "mni_brain")
#: hard cases worth timing (they scale with ``size`` and use the catalogue's orbit camera), in order
#: of preference; otherwise the first registered ``hard_*`` scene
PREFERRED_HARD = ("hard_anisotropic", "hard_saturated")

# One knob at a time, starting from the method's defaults: knob -> the values tried besides the
# default. Knobs a method's options dataclass does not have are left out, so a method whose knobs
# change keeps working; a value its options reject is recorded as unsupported.
FULL_SWEEPS: dict[str, dict[str, tuple]] = {
    "raycast": {"step": (1.0, 0.25, 0.125), "filter": ("nearest", "cubic_bspline", "catmull_rom"),
                "gradient": ("filter",), "classification": ("post", "pre", "pre_weighted"),
                "order": ("back_to_front",), "early_termination": (0.9, 0.99, 0.999),
                "skipping": ("octree", "distance"), "block": (4, 8)},
    "parc": {"step": (1.0, 0.25, 0.125), "filter": ("nearest", "cubic_bspline"),
             "classification": ("post", "pre", "pre_weighted"), "early_termination": (0.99,),
             "skipping": ("octree", "distance"), "block": (2, 8)},
    "splat": {"kernel": ("bspline", "tent"), "radius": (1.0, 1.5, 3.0), "table_resolution": (8, 16, 256),
              "classification": ("post", "pre"), "sheet_mode": ("image_aligned",), "sheet_thickness": (0.5, 2.0),
              "antialiasing": (False,)},
    "shearwarp": {"intermediate_scale": (0.5, 1.5, 2.0), "classification": ("post", "pre"),
                  "early_termination": (None, 0.95, 0.999), "skip_empty": (False, True), "slice_oversampling": (2, 4),
                  "lut_bins": (256, 4096)},
    VTK_METHOD: {"sample_distance": (1.0, 0.25, 0.125)},
}
# Combinations that a one-knob sweep misses and that tend to lie on the Pareto front.
FULL_COMBOS: dict[str, tuple[dict, ...]] = {
    "raycast": ({"step": 1.0, "early_termination": 0.99, "skipping": "octree"},
                {"step": 0.25, "early_termination": 0.99, "skipping": "octree"},
                {"step": 0.25, "filter": "cubic_bspline"}),
    "parc": ({"step": 0.25, "early_termination": 0.99, "skipping": "distance"},),
    "splat": ({"kernel": "bspline", "radius": 3.0},),
    "shearwarp": ({"intermediate_scale": 2.0, "slice_oversampling": 2},),
}
QUICK_SWEEPS: dict[str, dict[str, tuple]] = {
    "raycast": {"step": (1.0, 0.25), "filter": ("nearest", "cubic_bspline"), "classification": ("post", "pre"),
                "early_termination": (0.99,), "skipping": ("octree",)},
    "parc": {"step": (1.0, 0.25), "skipping": ("distance",)},
    "splat": {"kernel": ("tent",), "radius": (1.5,), "table_resolution": (16,), "classification": ("post", "pre"),
              "sheet_mode": ("image_aligned",)},
    "shearwarp": {"intermediate_scale": (0.5, 2.0), "classification": ("post", "pre"), "early_termination": (None,),
                  "slice_oversampling": (2,)},
    VTK_METHOD: {"sample_distance": (1.0, 0.25)},
}
QUICK_COMBOS: dict[str, tuple[dict, ...]] = {
    "raycast": ({"step": 1.0, "early_termination": 0.99, "skipping": "octree"},),
}


@dataclass
class BenchConfig:
    """What one benchmark run measures. ``BenchConfig.quick()`` / ``BenchConfig.full()`` are the two
    presets behind ``dvr bench --quick`` / ``dvr bench``; ``dataclasses.replace`` or
    ``run_bench(**changes)`` adjusts them.

    scenes: scene names (None: :func:`default_scenes`); ``volume``: also a user volume file.
    methods: registered method names, plus ``"vtk_fixed_point"`` for the VTK peer (None: every
        registered method but the reference, and VTK when ``vtk`` and pyvista are available).
    size, width: volume samples per axis (real data: of the largest axis) and image side of the
        sweeps. reference_step: the reference's step (smallest-spacing units).
    repeats: timed runs after the warm-up; a configuration whose warm-up frame takes longer than
        ``slow_seconds`` gets ``slow_repeats`` instead (the spread is then from fewer runs; with 0,
        the warm-up's frame time, without its precomputation, is the measurement and the row says
        ``warmup_only``).
    sweeps, combos: per method, knob -> values tried one at a time, and extra combinations.
    effects: measure shading on/off and the 2-D TF against the 1-D one.
    scaling_sizes, scaling_widths: volume sizes (at ``width``) and image sizes (at ``size``) timed
        with each method's default options; scaling_repeats: their timed runs.
    thumbnail: largest side of the images in the per-method contact sheets (pixels).
    """
    scenes: tuple | None = None
    methods: tuple | None = None
    volume: str | None = None
    size: int = 64
    width: int = 128
    reference_step: float = 0.1
    repeats: int = 3
    slow_seconds: float = 3.0
    slow_repeats: int = 1
    sweeps: dict = field(default_factory=lambda: dict(FULL_SWEEPS))
    combos: dict = field(default_factory=lambda: dict(FULL_COMBOS))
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
        base = dict(size=32, width=48, reference_step=0.2, repeats=2, slow_seconds=1.0, slow_repeats=0,
                    sweeps=dict(QUICK_SWEEPS), combos=dict(QUICK_COMBOS), scaling_sizes=(16, 24, 32),
                    scaling_widths=(24, 36, 48), scaling_repeats=1, thumbnail=48, label="quick")
        base.update(changes)
        return cls(**base)


def default_scenes() -> list[str]:
    """The suite's scenes: the analytic ones, one hard case (the first of :data:`PREFERRED_HARD`
    registered, else the first registered ``hard_*`` scene, else ``small_blobs``) and the real data
    (skipped at run time when unavailable)."""
    from . import scenes as catalogue

    names = catalogue.names()
    hard = [n for n in PREFERRED_HARD if n in names] + [n for n in names if n.startswith("hard_")]
    hard = hard[:1] or (["small_blobs"] if "small_blobs" in names else [])
    return [n for n in BASE_SCENES if n in names] + hard + [n for n in REAL_SCENES if n in names]


# -- where scenes come from ----------------------------------------------------------------------------
def _downsample(volume, size: int | None):
    """Block means so the largest axis has at most ``size`` samples; the world box stays put."""
    from .volume import Volume

    if size is None or max(volume.shape) <= size:
        return volume
    f = -(-max(volume.shape) // int(size))
    small = torch.nn.functional.avg_pool3d(volume.data[None, None], f, f, ceil_mode=True)[0, 0]
    return Volume(small.contiguous(), spacing=tuple(s * f for s in volume.spacing), origin=volume.origin,
                  name=volume.name)


class _UserVolume:
    """A volume file benchmarked like a catalogue scene: a default TF from its value range."""

    def __init__(self, path: str):
        from .io import load as load_volume

        p = Path(path)
        self.name = re.sub(r"[^A-Za-z0-9_]+", "_", p.name.split(".")[0]) or "volume"
        self.volume = load_volume(p, name=self.name)

    def load(self, size: int | None, width: int):
        from .camera import Camera
        from .scene import Scene
        from .transfer import TransferFunction1D

        vol = _downsample(self.volume, size)
        lo, hi = vol.value_range
        span = (hi - lo) or 1.0
        tf = TransferFunction1D.from_colormap("viridis", [(lo, 0.0), (lo + 0.2 * span, 0.0), (lo + span, 0.3)],
                                              range=(lo, lo + span))
        cam = Camera.orbit(vol, 30.0, 20.0, width=width, height=width)
        return Scene(volume=vol, transfer=tf, camera=cam, name=self.name)


class _CatalogueScene:
    def __init__(self, name: str):
        self.name = name

    def load(self, size: int | None, width: int):
        from . import scenes as catalogue

        return catalogue.load(self.name, size=size, width=width)


# -- the work list ---------------------------------------------------------------------------------------
@dataclass
class _Job:
    kind: str                    # "reference", "sweep", "effect", "scaling"
    method: str
    options: dict
    knob: str = "default"
    scene: object = None         # the Scene to render (None: scaling jobs load theirs)
    size: int | None = None
    width: int | None = None
    axis: str | None = None      # scaling: "volume" or "image"
    effect: str | None = None    # effect jobs: the effect's name
    variant: str | None = None   # "with" / "without"
    note: str = ""               # what the effect variant is (e.g. "Blinn-Phong")


def _label(options: dict) -> str:
    """``{"step": 0.25, "filter": "nearest"}`` -> ``"step=0.25, filter=nearest"`` (``"defaults"``)."""
    return ", ".join(f"{k}={v}" for k, v in options.items()) if options else "defaults"


def _registered(config: BenchConfig) -> list[str]:
    import toolkit

    registered = [m for m in toolkit.methods() if m != "reference"]
    if config.methods is None:
        names = registered + ([VTK_METHOD] if config.vtk and _peer_available() else [])
        return names
    names = []
    for m in config.methods:
        if m == VTK_METHOD:
            if _peer_available():
                names.append(m)
        elif m in registered:
            names.append(m)
        else:
            raise ValueError(f"unknown method {m!r}; registered methods: {', '.join(registered)}, "
                             f"or {VTK_METHOD!r} for the VTK peer")
    return names


def _peer_available() -> bool:
    try:
        from . import peers
        return peers.available()
    except ImportError:
        return False


def _check(method: str, scene, options: dict) -> None:
    """Raise ValueError when ``method`` cannot render ``scene`` with ``options``."""
    if method == VTK_METHOD:
        from .peers import check_supported
        check_supported(scene, "fixed_point")
        unknown = set(options) - {"sample_distance"}
        if unknown:
            raise ValueError(f"unknown VTK option(s) {sorted(unknown)}; supported: sample_distance")
        return
    from . import methods as registry
    from .render import make_options

    spec = registry.get(method)
    spec.supports(scene, make_options(spec, options))


def _resolved(method: str, options: dict):
    """A hashable identity of the options a method would actually run with."""
    if method == VTK_METHOD:
        return ("sample_distance", float(options.get("sample_distance", VTK_DEFAULT_SAMPLE_DISTANCE)))
    from . import methods as registry
    from .render import make_options

    return tuple(sorted(dataclasses.asdict(make_options(registry.get(method), options)).items(), key=str))


def _knobs(method: str) -> set[str] | None:
    if method == VTK_METHOD:
        return {"sample_distance"}
    from . import methods as registry

    return {f.name for f in dataclasses.fields(registry.get(method).options)}


def _variants(method: str, config: BenchConfig) -> list[tuple[str, dict]]:
    """``(knob, options)`` pairs of the sweep (without the defaults), in a stable order."""
    fields = _knobs(method)
    out = []
    for knob, values in (config.sweeps.get(method) or {}).items():
        if knob in fields:
            out += [(knob, {knob: v}) for v in values]
    for combo in (config.combos.get(method) or ()):
        if set(combo) <= fields:
            out.append(("combination", dict(combo)))
    return out


def _base_options(method: str, scene, config: BenchConfig) -> tuple[dict | None, str]:
    """The options a method runs this scene with by default: its defaults when supported, else the
    first sweep value that makes it supported (e.g. splat's ``classification="pre"`` for labels);
    ``(None, reason)`` when nothing works."""
    base = {"sample_distance": VTK_DEFAULT_SAMPLE_DISTANCE} if method == VTK_METHOD else {}
    try:
        _check(method, scene, base)
        return base, ""
    except ValueError as exc:
        reason = str(exc)
    for knob, opts in _variants(method, config):
        if knob == "combination":
            continue
        try:
            _check(method, scene, {**base, **opts})
            return {**base, **opts}, ""
        except ValueError:
            pass
    return None, reason


def _tf2d_for(scene):
    """A gradient-modulated (Levoy) 2-D TF with the scene's 1-D TF's opacity peaks as iso-values,
    contours two voxels thick; None when the scene's TF is not 1-D."""
    from .transfer import TransferFunction1D, TransferFunction2D

    tf = scene.transfer
    if not isinstance(tf, TransferFunction1D):
        return None
    pts = tf.points.tolist()
    a = [p[4] for p in pts]
    peaks = [p for i, p in enumerate(pts) if p[4] > 0 and p[4] >= (a[i - 1] if i else 0)
             and p[4] >= (a[i + 1] if i + 1 < len(a) else 0)]
    peaks = sorted(sorted(peaks, key=lambda p: -p[4])[:4], key=lambda p: p[0]) or [max(pts, key=lambda p: p[4])]
    return TransferFunction2D(peaks, width=2.0 * scene.volume.min_spacing,
                              opacity_unit_distance=tf.opacity_unit_distance)


def _plan_scene(scene, methods: list[str], config: BenchConfig) -> tuple[list[_Job], list[dict]]:
    """The jobs for one scene and the rows of what cannot run (unsupported methods / options)."""
    jobs = [_Job("reference", "reference", {"step": config.reference_step}, scene=scene)]
    unsupported = []
    bases = {}
    for m in methods:
        base, reason = _base_options(m, scene, config)
        if base is None:
            unsupported.append({"kind": "sweep", "method": m, "knob": "default", "options": {},
                                "reason": reason})
            continue
        bases[m] = base
        jobs.append(_Job("sweep", m, base, scene=scene))
        seen = {_resolved(m, base)}
        for knob, opts in _variants(m, config):
            merged = {**base, **opts}
            try:
                key = _resolved(m, merged)
            except ValueError as exc:
                unsupported.append({"kind": "sweep", "method": m, "knob": knob, "options": merged,
                                    "reason": str(exc)})
                continue
            if key in seen:
                continue
            seen.add(key)
            try:
                _check(m, scene, merged)
            except ValueError as exc:
                unsupported.append({"kind": "sweep", "method": m, "knob": knob, "options": merged,
                                    "reason": str(exc)})
                continue
            jobs.append(_Job("sweep", m, merged, knob=knob, scene=scene))
    if config.effects:
        from .shading import BlinnPhong

        effects = []
        if scene.compositing.name == "alpha":
            if scene.shading is None:
                effects.append(("shading", "with", "Blinn-Phong", scene.replace(shading=BlinnPhong())))
            else:
                effects.append(("shading", "without", "no shading", scene.replace(shading=None)))
        tf2 = _tf2d_for(scene) if scene.compositing.name == "alpha" else None
        if tf2 is not None:
            effects.append(("gradient_opacity", "with", "2-D TF (value, gradient magnitude)",
                            scene.replace(transfer=tf2)))
        for name, variant, note, variant_scene in effects:
            for m, base in bases.items():
                try:
                    _check(m, variant_scene, base)
                except ValueError as exc:
                    unsupported.append({"kind": "effect", "method": m, "knob": "default", "options": base,
                                        "effect": name, "variant": variant, "note": note,
                                        "reason": str(exc)})
                    continue
                jobs.append(_Job("effect", m, base, scene=variant_scene, effect=name, variant=variant,
                                 note=note))
    for axis, values in (("volume", config.scaling_sizes), ("image", config.scaling_widths)):
        for v in values:
            size, width = (v, config.width) if axis == "volume" else (config.size, v)
            if (size, width) == (config.size, config.width):
                continue  # the sweep's default row is this point
            for m, base in bases.items():
                jobs.append(_Job("scaling", m, base, size=size, width=width, axis=axis))
    return jobs, unsupported


# -- running the jobs ------------------------------------------------------------------------------------
def _jsonable(value):
    """Rows hold plain JSON: non-finite floats become None, tensors numbers or lists."""
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, torch.Tensor):
        return _jsonable(value.item() if value.numel() == 1 else value.tolist())
    if isinstance(value, bool) or value is None or isinstance(value, (int, str)):
        return value
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    try:
        f = float(value)
        return f if math.isfinite(f) else None
    except (TypeError, ValueError):
        return str(value)


def _clear_caches(scene) -> None:
    """Forget view-independent caches so each configuration's warm-up pays (and reports) its own
    precomputation."""
    scene.volume.clear_cache()
    try:
        from . import footprint
        footprint.clear_cache()
    except ImportError:
        pass


def _timed_runs(fn, repeats: int, slow_seconds: float, slow_repeats: int):
    """Warm-up, then ``repeats`` timed runs (``slow_repeats`` when the warm-up frame was slow)."""
    t0 = time.perf_counter()
    first = fn()
    warm = time.perf_counter() - t0
    n = repeats if first.stats.seconds <= slow_seconds else min(repeats, slow_repeats)
    res, times = first, []
    for _ in range(n):
        res = fn()
        times.append(res.stats.seconds)
    extra = {}
    if not times:  # a slow configuration with slow_repeats=0: the warm-up's frame is the measurement
        times, extra = [first.stats.seconds], {"warmup_only": True}
    return res, {"seconds": statistics.median(times), "min": min(times), "max": max(times),
                 "runs": len(times), "precompute_seconds": first.stats.precompute_seconds,
                 "warmup_seconds": warm, **extra}


class _one_thread:
    """Score quality on one thread: the metrics' small convolutions gain nothing from threads and,
    on a loaded machine, lose a lot to thread wake-ups (they are not part of any timing)."""

    def __enter__(self):
        self.n = torch.get_num_threads()
        torch.set_num_threads(1)

    def __exit__(self, *exc):
        torch.set_num_threads(self.n)


def _scene_fields(scene, size) -> dict:
    cam = scene.camera
    return {"shape": list(scene.volume.shape), "size": size, "width": cam.width, "height": cam.height,
            "compositing": scene.compositing.name, "shading": scene.shading is not None,
            "transfer": type(scene.transfer).__name__}


def _render_fn(method: str, scene, options: dict):
    if method == VTK_METHOD:
        from .peers import render_vtk

        sd = float(options.get("sample_distance", VTK_DEFAULT_SAMPLE_DISTANCE))
        return lambda: render_vtk(scene, mapper="fixed_point", sample_distance=sd)
    return lambda: render(scene, method, **options)


#: the error maps' colour scale: magma from 0 (black) to this absolute channel error (yellow) and above
ERROR_SCALE = 0.1


def _colour_error(err: torch.Tensor) -> torch.Tensor:
    """An ``(H, W)`` error map as an ``(H, W, 3)`` magma image over [0, ERROR_SCALE]."""
    import matplotlib

    rgb = matplotlib.colormaps["magma"]((err / ERROR_SCALE).clamp(0, 1).numpy())[..., :3]
    return torch.from_numpy(rgb).to(torch.float32)


def _thumb(img: torch.Tensor, side: int) -> torch.Tensor:
    """Area-downscale to ``side`` pixels on the longer axis; small images are enlarged by a whole
    factor (nearest), so the titles above them stay legible."""
    h, w = img.shape[:2]
    if max(h, w) <= side:
        f = max(1, side // max(h, w))
        return img.repeat_interleave(f, 0).repeat_interleave(f, 1) if f > 1 else img
    s = side / max(h, w)
    x = torch.nn.functional.interpolate(img.permute(2, 0, 1)[None], size=(max(1, round(h * s)), max(1, round(w * s))),
                                        mode="area")
    return x[0].permute(1, 2, 0).contiguous()


class _Runner:
    """Runs jobs, turns results into rows, appends them to ``results.jsonl`` as they come."""

    def __init__(self, config: BenchConfig, out_dir: Path, machine: dict, log):
        self.config = config
        self.out = out_dir
        self.machine = machine
        self.rows: list[dict] = []
        self.log = log
        self._fh = open(out_dir / "results.jsonl", "w")

    def add(self, row: dict) -> dict:
        row = _jsonable({"id": f"r{len(self.rows) + 1}", **row, "cpu": self.machine["cpu"],
                         "cores": self.machine["cores"], "torch": self.machine["torch"],
                         "python": self.machine["python"], "platform": self.machine["platform"],
                         "run": self.config.label})
        row.setdefault("threads", self.machine["threads"])
        self.rows.append(row)
        self._fh.write(json.dumps(row, allow_nan=False) + "\n")
        self._fh.flush()
        return row

    def close(self):
        self._fh.close()

    def reference(self, name, scene, job) -> tuple[dict, object]:
        _clear_caches(scene)
        t0 = time.perf_counter()
        ref = render(scene, "reference", **job.options)
        seconds = time.perf_counter() - t0
        row = self.add({"kind": "reference", "scene": name, "method": "reference", "knob": "default",
                        "config": _label(job.options), "options": job.options,
                        **_scene_fields(scene, self.config.size), "supported": True, "seconds": seconds,
                        "min": seconds, "max": seconds, "runs": 1,
                        "precompute_seconds": ref.stats.precompute_seconds, "samples": ref.stats.samples,
                        "stages": list(ref.stats.stages), "threads": ref.stats.threads})
        return row, ref

    def measure(self, name, scene, size, job, ref, pairs) -> tuple[dict, torch.Tensor | None]:
        cfg = self.config
        repeats = cfg.scaling_repeats if job.kind == "scaling" else cfg.repeats
        base = {"kind": job.kind, "scene": name, "method": job.method, "knob": job.knob,
                "config": _label(job.options), "options": job.options, **_scene_fields(scene, size)}
        if job.axis:
            base["axis"] = job.axis
        if job.effect:
            base.update(effect=job.effect, variant=job.variant, note=job.note, pair=pairs.get(job.method))
        _clear_caches(scene)
        try:
            res, timing = _timed_runs(_render_fn(job.method, scene, job.options), repeats,
                                      cfg.slow_seconds, cfg.slow_repeats)
        except (ValueError, RuntimeError) as exc:  # unsupported here, or VTK could not render
            self.log(f"{name} / {job.method} ({_label(job.options)}): not run: {exc}")
            return self.add({**base, "supported": False, "reason": str(exc)}), None
        except Exception as exc:  # a bug in one method must not lose an hour of measurements
            reason = f"failed with {type(exc).__name__}: {exc}"
            self.log(f"{name} / {job.method} ({_label(job.options)}): {reason}")
            return self.add({**base, "supported": False, "failed": True, "reason": reason}), None
        row = {**base, "supported": True, **timing, "samples": res.stats.samples,
               "threads": res.stats.threads, "stages": list(res.stats.stages),
               "counters": dict(res.stats.counters), "resolved_options": dict(res.stats.options)}
        if ref is not None:
            with _one_thread():
                err = metrics.error_map(res.image, ref.image)
                row.update(ssim=metrics.ssim(res.image, ref.image), psnr=metrics.psnr(res.image, ref.image),
                           error_mean=float(err.mean()), error_max=float(err.max()))
        return self.add(row), res.image


def _scene_sources(config: BenchConfig) -> list:
    from . import scenes as catalogue

    names = list(config.scenes) if config.scenes is not None else default_scenes()
    unknown = [n for n in names if n not in catalogue.names()]
    if unknown:
        raise ValueError(f"unknown scene(s) {', '.join(map(repr, unknown))}; available scenes: "
                         f"{', '.join(catalogue.names())}")
    sources = [_CatalogueScene(n) for n in names]
    if config.volume:
        sources.append(_UserVolume(config.volume))
    return sources


def run_bench(quick: bool = False, out: str | os.PathLike = "out/bench", volume: str | None = None, *,
              config: BenchConfig | None = None, progress: bool | None = None, **changes) -> list[dict]:
    """Run the benchmark suite and write ``results.jsonl``, ``summary.csv`` and ``report.md`` (with
    its PNGs) to ``out``; return the rows.

    Args:
        quick: start from :meth:`BenchConfig.quick` (a few minutes) instead of
            :meth:`BenchConfig.full` (under an hour); ignored when ``config`` is given.
        out: output folder (created). volume: also benchmark this volume file (a TF from its range).
        config: a :class:`BenchConfig`; ``changes`` override its fields, e.g.
            ``run_bench(quick=True, out=tmp, scenes=["gaussian_blob"], methods=["raycast"], size=12)``.
        progress: show the tqdm bar (None: when stderr is a terminal).

    Rows (one per run, JSON lines) hold ``id`` (``"r12"``), ``kind`` ("reference", "sweep",
    "effect", "scaling"; "skipped" for a scene that could not load; "fit" for derived scaling
    exponents), ``scene``, ``method`` (a registered name or ``"vtk_fixed_point"``), ``knob`` (what
    the sweep varied, "default" or "combination"), ``config`` (label), ``options`` (given to the
    method), ``shape`` / ``size`` / ``width`` / ``height``, ``supported`` (False with a ``reason``),
    ``seconds`` (median frame), ``min`` / ``max`` / ``runs``, ``precompute_seconds`` (from the
    warm-up), ``samples``, ``ssim`` / ``psnr`` / ``error_mean`` / ``error_max`` against the reference
    (sweep rows only: effect and scaling runs render other scenes), ``stages``, ``counters``,
    ``threads``, the machine (``cpu``, ``cores``, ``torch``, ``python``, ``platform``), and derived
    fields: ``vs_default`` / ``vs_vtk`` (time relative to the method's defaults / to VTK's default
    in the same run), ``pareto`` (on the scene's time-vs-SSIM front), ``cost`` (effect rows: time
    with the effect over time without).
    """
    if config is None:
        config = (BenchConfig.quick if quick else BenchConfig.full)(**changes)
    elif changes:
        config = dataclasses.replace(config, **changes)
    if volume is not None:
        config = dataclasses.replace(config, volume=volume)
    from tqdm.auto import tqdm

    out_dir = Path(out)
    out_dir.mkdir(parents=True, exist_ok=True)
    methods = _registered(config)
    sources = _scene_sources(config)
    machine = machine_info()
    show = sys.stderr.isatty() if progress is None else progress
    bar = None

    def log(msg):
        if bar is not None and show:
            bar.write(msg, file=sys.stderr)
        else:
            print(msg, file=sys.stderr)

    runner = _Runner(config, out_dir, machine, log)
    t_start = time.perf_counter()
    planned = []
    for src in sources:
        try:
            scene = src.load(config.size, config.width)
            jobs, unsupported = _plan_scene(scene, methods, config)
        except ValueError as exc:
            log(f"skipping {src.name}: {exc}")
            runner.add({"kind": "skipped", "scene": src.name, "supported": False, "reason": str(exc)})
            continue
        planned.append((src, scene, jobs, unsupported))
    bar = tqdm(total=sum(len(p[2]) for p in planned), disable=not show, unit="run", file=sys.stderr,
               dynamic_ncols=True)
    try:
        for src, scene, jobs, unsupported in planned:
            _run_scene(runner, src, scene, jobs, unsupported, bar, config)
    finally:
        bar.close()
        runner.close()
    rows = derive(runner.rows)
    rows.append(_jsonable({"id": f"r{len(rows) + 1}", "kind": "total", "seconds": time.perf_counter() - t_start,
                           "run": config.label, **machine}))
    write_rows(rows, out_dir / "results.jsonl")
    write_summary_csv(rows, out_dir / "summary.csv")
    headline = write_report(rows, out_dir)
    print("\n".join(headline))
    print(f"-> {out_dir / 'report.md'}, {out_dir / 'results.jsonl'}, {out_dir / 'summary.csv'}")
    return rows


def _with_width(scene, width: int):
    """``scene`` seen by the catalogue's orbit camera (azimuth 30, elevation 20) at ``width`` pixels."""
    from .camera import Camera

    cam = scene.camera
    return scene.replace(camera=Camera.orbit(scene.volume, 30.0, 20.0, width=width, height=width, fov=cam.fov))


def _run_scene(runner: _Runner, src, scene, jobs, unsupported, bar, config: BenchConfig) -> None:
    name = src.name
    for u in unsupported:
        runner.add({"scene": name, **_scene_fields(scene, config.size), "config": _label(u.get("options", {})),
                    "supported": False, **u})
    ref = None
    images: dict[str, tuple[dict, torch.Tensor]] = {}
    pairs: dict[str, str] = {}
    loaded: dict[tuple, object] = {}
    for job in jobs:
        bar.set_description(f"{name} {job.method} {_label(job.options)}"[:60])
        if job.kind == "reference":
            try:
                row, ref = runner.reference(name, scene, job)
            except ValueError as exc:
                runner.log(f"{name}: no reference ({exc}); quality is not scored")
                runner.add({"kind": "reference", "scene": name, "method": "reference",
                            **_scene_fields(scene, config.size), "supported": False, "reason": str(exc)})
            else:
                images[row["id"]] = (row, ref.image)
            bar.update()
            continue
        job_scene, size = job.scene, config.size
        if job.kind == "scaling":
            size = job.size
            key = (job.size, job.width)
            if key not in loaded:
                loaded.clear()
                try:
                    if job.size == config.size:  # same volume, another image size: a new camera only
                        loaded[key] = _with_width(scene, job.width)
                    else:
                        loaded[key] = src.load(job.size, job.width)
                except ValueError as exc:
                    loaded[key] = exc
            job_scene = loaded[key]
            if isinstance(job_scene, ValueError):
                runner.add({"kind": "scaling", "scene": name, "method": job.method, "axis": job.axis,
                            "size": job.size, "width": job.width, "supported": False, "reason": str(job_scene)})
                bar.update()
                continue
        row, image = runner.measure(name, job_scene, size, job, ref if job.kind == "sweep" else None, pairs)
        if job.kind == "sweep" and job.knob == "default" and row.get("supported"):
            pairs[job.method] = row["id"]
        if job.kind == "sweep" and image is not None:
            images[row["id"]] = (row, image)
        bar.update()
    if ref is not None:
        _write_scene_images(runner.out, name, images, ref.image, config.thumbnail)


def _safe(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", name)


def _write_scene_images(out_dir: Path, scene: str, images: dict, ref_image: torch.Tensor, thumb: int) -> None:
    """``<scene>_grid.png`` (each method's defaults and the reference, error maps below) and
    ``<scene>_<method>_sweep.png`` (every configuration of the sweep: image, then error map,
    titled by row id)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .io import save_image_grid

    defaults = [(r, im) for r, im in images.values() if r["kind"] == "sweep" and r["knob"] == "default"]
    refs = [(r, im) for r, im in images.values() if r["kind"] == "reference"]
    cells = defaults + refs
    n = len(cells)
    fig, axes = plt.subplots(2, n, figsize=(1.9 * n, 4.3), squeeze=False)
    for i, (r, img) in enumerate(cells):
        axes[0, i].imshow(img.clamp(0, 1).numpy(), interpolation="nearest")
        cap = f"{r['method']}\n{r['config']}"[:60]
        if r["kind"] != "reference":
            cap += f"\n{_sig(r['seconds'])} s, SSIM {_f4(r.get('ssim'))}"
        else:
            cap += f"\n{_sig(r['seconds'])} s"
        axes[0, i].set_title(cap, fontsize=7)
        if r["kind"] != "reference":
            axes[1, i].imshow(_colour_error(metrics.error_map(img, ref_image)).numpy(), interpolation="nearest")
            axes[1, i].set_title(f"|error| ({r['id']})", fontsize=7)
        for ax in axes[:, i]:
            ax.axis("off")
    fig.suptitle(f"{scene}: default options; below, |error| against the reference (magma, 0 to {ERROR_SCALE})",
                 fontsize=8)
    fig.subplots_adjust(left=0.01, right=0.99, bottom=0.01, top=0.80, wspace=0.05, hspace=0.35)
    fig.savefig(out_dir / f"{_safe(scene)}_grid.png", dpi=80)
    plt.close(fig)
    by_method: dict[str, list] = {}
    for r, img in images.values():
        if r["kind"] == "sweep":
            by_method.setdefault(r["method"], []).append((r, img))
    for method, entries in by_method.items():
        tiles, titles = [], []
        for r, img in entries:
            tiles += [_thumb(img, thumb), _thumb(_colour_error(metrics.error_map(img, ref_image)), thumb)]
            titles += [r["id"], f"{r['id']} err"]
        save_image_grid(tiles, out_dir / f"{_safe(scene)}_{_safe(method)}_sweep.png",
                        columns=min(len(tiles), 8), titles=titles)


# -- derived fields (a pure function of the measured rows) ------------------------------------------------
def _fit_power(xs, ys) -> tuple[float, float]:
    """Least squares on ``log y = p log x + c``: ``(p, c)``."""
    lx = [math.log(x) for x in xs]
    ly = [math.log(y) for y in ys]
    mx, my = sum(lx) / len(lx), sum(ly) / len(ly)
    sxx = sum((a - mx) ** 2 for a in lx)
    p = sum((a - mx) * (b - my) for a, b in zip(lx, ly)) / sxx
    return p, my - p * mx


def _edge(row) -> float:
    """The volume's equivalent edge ``(D·H·W)^(1/3)`` (its size for cubes)."""
    d, h, w = row["shape"]
    return float(d * h * w) ** (1.0 / 3.0)


def _ok(row) -> bool:
    return bool(row.get("supported")) and row.get("seconds") is not None


def derive(rows: list[dict]) -> list[dict]:
    """Add the derived fields (``vs_default``, ``vs_vtk``, ``pareto``, ``cost``) to the measured rows
    and append one ``kind="fit"`` row per scene, method and scaling axis (old derived rows are
    replaced, so this is idempotent; a ``kind="total"`` row stays last). Returns the new list."""
    totals = [dict(r) for r in rows if r.get("kind") == "total"]
    rows = [dict(r) for r in rows if r.get("kind") not in ("fit", "total")]
    for r in rows:
        for k in ("vs_default", "vs_vtk", "pareto", "cost"):
            r.pop(k, None)
        if r.get("kind") == "sweep":
            r.pop("pair", None)
    by_id = {r["id"]: r for r in rows}
    defaults = {(r["scene"], r["method"]): r for r in rows
                if r["kind"] == "sweep" and r.get("knob") == "default" and _ok(r)}
    next_id = 1 + max((int(r["id"][1:]) for r in rows), default=0)
    for r in rows:
        if r["kind"] != "sweep" or not _ok(r):
            continue
        d = defaults.get((r["scene"], r["method"]))
        if d is not None and d["seconds"] > 0:
            r["vs_default"] = r["seconds"] / d["seconds"]
        v = defaults.get((r["scene"], VTK_METHOD))
        if v is not None and v["seconds"] > 0:
            r["vs_vtk"] = r["seconds"] / v["seconds"]
    scenes = list(dict.fromkeys(r["scene"] for r in rows if r.get("scene")))
    for s in scenes:
        pts = sorted((r for r in rows if r["scene"] == s and r["kind"] == "sweep" and _ok(r)
                      and r.get("ssim") is not None), key=lambda r: (r["seconds"], -r["ssim"]))
        best = -math.inf
        for r in pts:
            if r["ssim"] > best:
                r["pareto"] = True
                best = r["ssim"]
    for r in rows:
        if r["kind"] == "effect" and _ok(r) and r.get("pair") in by_id:
            p = by_id[r["pair"]]
            with_, without = (r, p) if r.get("variant") == "with" else (p, r)
            if without["seconds"] > 0:
                r["cost"] = with_["seconds"] / without["seconds"]
    for r in rows:  # pre- vs post-classification: a classification sweep row against the defaults
        d = defaults.get((r.get("scene"), r.get("method")))
        if r["kind"] != "sweep" or r.get("knob") != "classification" or not _ok(r) or d is None:
            continue
        mine = (r.get("resolved_options") or {}).get("classification")
        theirs = (d.get("resolved_options") or {}).get("classification")
        if mine == theirs or "post" not in (mine, theirs):
            continue
        with_, without = (d, r) if mine == "post" else (r, d)
        r["pair"] = d["id"]
        if without["seconds"] > 0:
            r["cost"] = with_["seconds"] / without["seconds"]
    fits = []
    for s in scenes:
        for m in dict.fromkeys(r["method"] for r in rows if r["scene"] == s and r["kind"] == "scaling"):
            d = defaults.get((s, m))
            for axis in ("volume", "image"):
                series = [r for r in rows if r["scene"] == s and r["method"] == m and r["kind"] == "scaling"
                          and r.get("axis") == axis and _ok(r)] + ([d] if d is not None else [])
                points: dict[float, dict] = {}
                for r in series:
                    x = _edge(r) if axis == "volume" else float(r["width"])
                    points.setdefault(round(x, 6), r)
                pts = sorted(points.items())
                if len(pts) < 2 or any(r["seconds"] <= 0 for _, r in pts):
                    continue
                p, c = _fit_power([x for x, _ in pts], [r["seconds"] for _, r in pts])
                fits.append({"id": f"r{next_id}", "kind": "fit", "scene": s, "method": m, "axis": axis,
                             "exponent": p, "log_intercept": c,
                             "points": [[x, r["seconds"]] for x, r in pts], "rows": [r["id"] for _, r in pts],
                             "model": ("seconds = exp(log_intercept) * n**exponent, n = (D*H*W)**(1/3)"
                                       if axis == "volume" else "seconds = exp(log_intercept) * width**exponent"),
                             "supported": True})
                next_id += 1
    return rows + [_jsonable(f) for f in fits] + totals


def write_rows(rows: list[dict], path) -> Path:
    """``results.jsonl``: one JSON object per line."""
    p = Path(path)
    with open(p, "w") as fh:
        for r in rows:
            fh.write(json.dumps(_jsonable(r), allow_nan=False) + "\n")
    return p


def load_rows(path) -> list[dict]:
    """Rows of a ``results.jsonl``."""
    with open(path) as fh:
        return [json.loads(line) for line in fh if line.strip()]


SUMMARY_COLUMNS = ("id", "kind", "scene", "method", "knob", "config", "axis", "effect", "variant", "shape",
                   "width", "height", "supported", "seconds", "min", "max", "runs", "precompute_seconds",
                   "samples", "ssim", "psnr", "error_mean", "vs_default", "vs_vtk", "pareto", "cost",
                   "exponent", "threads", "reason")


def write_summary_csv(rows: list[dict], path) -> Path:
    """``summary.csv``: the columns of :data:`SUMMARY_COLUMNS`, one line per row."""
    p = Path(path)
    with open(p, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=SUMMARY_COLUMNS, extrasaction="ignore", restval="")
        w.writeheader()
        for r in rows:
            if r.get("kind") == "total":
                continue
            line = dict(r)
            if isinstance(line.get("shape"), list):
                line["shape"] = "x".join(map(str, line["shape"]))
            w.writerow(line)
    return p


# -- the report (written from the rows alone) -------------------------------------------------------------
# Every number in report.md is one of these formattings of a value in a row (see tests/test_bench.py).
def _sig(x) -> str:
    """Times, ratios, sizes: three significant digits (whole numbers from 100 up)."""
    if x is None:
        return "–"
    x = float(x)
    if x == 0:
        return "0"
    return f"{x:.0f}" if abs(x) >= 100 else f"{x:.3g}"


def _f4(x) -> str:
    return "–" if x is None else f"{float(x):.4f}"


def _f1(x) -> str:
    return "–" if x is None else f"{float(x):.1f}"


def _f2(x) -> str:
    return "–" if x is None else f"{float(x):.2f}"


def _cell(text) -> str:
    """Markdown table cells cannot hold a bare pipe."""
    return str(text).replace("|", "/").replace("\n", " ")


def _table(header: list[str], lines: list[list]) -> list[str]:
    out = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    out += ["| " + " | ".join(_cell(c) for c in line) + " |" for line in lines]
    return out


EFFECT_NAMES = {"shading": ("Blinn-Phong shading", "no shading", "Blinn-Phong"),
                "gradient_opacity": ("gradient-modulated opacity", "1D TF (value)",
                                     "2D TF (value, gradient magnitude)"),
                "classification": ("pre-classification", "post", "pre")}


def _method_order(rows) -> list[str]:
    """Methods in the rows, in registry order, VTK last."""
    names = set(r["method"] for r in rows if r.get("method") and r["method"] != "reference")
    try:
        import toolkit
        order = [m for m in toolkit.methods() if m in names]
    except Exception:  # the report is also written where the package's methods differ
        order = []
    order += sorted(names - set(order) - {VTK_METHOD})
    return order + ([VTK_METHOD] if VTK_METHOD in names else [])


def _pareto_plot(out_dir: Path, scene: str, rows: list[dict], methods: list[str]) -> str | None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    pts = [r for r in rows if r["kind"] == "sweep" and _ok(r) and r.get("ssim") is not None]
    if not pts:
        return None
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    markers = "osD^vP*Xh<>"
    for i, m in enumerate(methods):
        mine = [r for r in pts if r["method"] == m]
        if not mine:
            continue
        colour = f"C{i % 10}"
        ax.scatter([r["seconds"] for r in mine], [r["ssim"] for r in mine], s=22, color=colour,
                   marker=markers[i % len(markers)], label=m, alpha=0.85)
        dft = [r for r in mine if r["knob"] == "default"]
        ax.scatter([r["seconds"] for r in dft], [r["ssim"] for r in dft], s=70, facecolors="none",
                   edgecolors=colour, linewidths=1.5)
    front = sorted((r for r in pts if r.get("pareto")), key=lambda r: r["seconds"])
    if front:
        ax.step([r["seconds"] for r in front], [r["ssim"] for r in front], where="post", color="k", lw=1,
                label="Pareto front", zorder=0)
    for t in SSIM_TARGETS:
        ax.axhline(t, color="0.6", lw=0.7, ls=":")
    ax.set_xscale("log")
    lo = min(r["ssim"] for r in pts)
    ax.set_ylim(max(0.0, min(lo, min(SSIM_TARGETS)) - 0.02), 1.002)
    ax.set_xlabel("frame time (s, median; log scale)")
    ax.set_ylabel("SSIM against the reference")
    ax.set_title(f"{scene}: every configuration (circled: defaults)", fontsize=9)
    ax.legend(fontsize=7, loc="lower right")
    ax.grid(alpha=0.3, which="both")
    fig.subplots_adjust(left=0.11, right=0.98, bottom=0.12, top=0.92)
    name = f"{_safe(scene)}_pareto.png"
    fig.savefig(out_dir / name, dpi=90)
    plt.close(fig)
    return name


def _scaling_plot(out_dir: Path, scene: str, fits: list[dict], methods: list[str]) -> str | None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if not fits:
        return None
    fig, axes = plt.subplots(1, 2, figsize=(8.4, 3.6))
    for ax, axis, xlabel in ((axes[0], "volume", "volume edge n (n³ samples)"),
                             (axes[1], "image", "image width w (w² pixels)")):
        for i, m in enumerate(methods):
            f = [f for f in fits if f["method"] == m and f["axis"] == axis]
            if not f:
                continue
            f = f[0]
            xs = [p[0] for p in f["points"]]
            ys = [p[1] for p in f["points"]]
            colour = f"C{i % 10}"
            ax.plot(xs, ys, "o", color=colour, ms=4)
            fx = [min(xs), max(xs)]
            ax.plot(fx, [math.exp(f["log_intercept"]) * x ** f["exponent"] for x in fx], "-", color=colour,
                    lw=1, label=f"{m}: exponent {_f2(f['exponent'])}")
        ax.set_xscale("log")
        ax.set_yscale("log")
        xs_all = sorted({p[0] for f in fits if f["axis"] == axis for p in f["points"]})
        if xs_all:
            from matplotlib.ticker import NullFormatter

            ax.set_xticks(xs_all)
            ax.set_xticklabels([_sig(x) for x in xs_all])
            ax.xaxis.set_minor_formatter(NullFormatter())
        ax.set_xlabel(xlabel)
        ax.set_ylabel("frame time (s)")
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=7)
    fig.suptitle(f"{scene}: time against size, default options (log-log least-squares fits)", fontsize=9)
    fig.subplots_adjust(left=0.08, right=0.98, bottom=0.14, top=0.88, wspace=0.25)
    name = f"{_safe(scene)}_scaling.png"
    fig.savefig(out_dir / name, dpi=90)
    plt.close(fig)
    return name


def _headline(rows: list[dict], scenes: list[str], methods: list[str]) -> list[str]:
    lines = []
    table = []
    for s in scenes:
        mine = [r for r in rows if r.get("scene") == s]
        ref = [r for r in mine if r["kind"] == "reference" and _ok(r)]
        if not ref:
            continue
        ref = ref[0]
        cands = [r for r in mine if r["kind"] == "sweep" and _ok(r) and r.get("ssim") is not None
                 and r["method"] != VTK_METHOD]
        shape = "×".join(map(str, ref["shape"])) + f" → {ref['width']}×{ref['height']}"
        for t in SSIM_TARGETS:
            reached = [r for r in cands if r["ssim"] >= t]
            if reached:
                b = min(reached, key=lambda r: (r["seconds"], -r["ssim"]))
                table.append([s, shape, f"SSIM ≥ {t}", b["method"], b["config"], _sig(b["seconds"]),
                              _f4(b["ssim"]), _sig(b.get("vs_vtk")) + ("×" if b.get("vs_vtk") else ""),
                              b["id"]])
            elif cands:
                b = max(cands, key=lambda r: r["ssim"])
                table.append([s, shape, f"SSIM ≥ {t}", "not reached; closest:", f"{b['method']}, {b['config']}",
                              _sig(b["seconds"]), _f4(b["ssim"]),
                              _sig(b.get("vs_vtk")) + ("×" if b.get("vs_vtk") else ""), b["id"]])
    if table:
        lines += ["Fastest configuration of any method reaching each SSIM target against the reference "
                  "(× VTK: its frame time over VTK's fixed-point caster with its default sample distance, "
                  "same scene, same run):", ""]
        lines += _table(["scene", "volume → image", "target", "fastest method", "configuration", "frame (s)",
                         "SSIM", "× VTK", "row"], table)
    own = [m for m in methods if m != VTK_METHOD]
    rel = []
    for s in scenes:
        vtk = [r for r in rows if r.get("scene") == s and r["kind"] == "sweep" and r["method"] == VTK_METHOD
               and r.get("knob") == "default" and _ok(r)]
        if not vtk:
            continue
        v = vtk[0]
        cells = [s, f"{_sig(v['seconds'])} ({v['id']})", _f4(v.get("ssim"))]
        for m in own:
            d = [r for r in rows if r.get("scene") == s and r["kind"] == "sweep" and r["method"] == m
                 and r.get("knob") == "default" and _ok(r)]
            cells.append(f"{_sig(d[0].get('vs_vtk'))}× ({d[0]['id']})" if d and d[0].get("vs_vtk") else "–")
        rel.append(cells)
    if rel:
        lines += ["", "Each method's frame time with its default options relative to VTK's fixed-point caster "
                      "(default sample distance) in the same run:", ""]
        lines += _table(["scene", "VTK frame (s)", "VTK SSIM"] + [f"{m} × VTK" for m in own], rel)
    return lines


def _run_cells(r, vs_key: str) -> list:
    samples = "–" if r.get("method") == VTK_METHOD else str(r.get("samples", "–"))  # VTK does not count
    return [_sig(r["seconds"]), f"{_sig(r['min'])}–{_sig(r['max'])}", _sig(r.get("precompute_seconds")),
            samples, _f4(r.get("ssim")), _f1(r.get("psnr")),
            (_sig(r.get(vs_key)) + "×") if r.get(vs_key) is not None else "–"]


def write_report(rows: list[dict], out) -> list[str]:
    """Write ``report.md`` (and its plots) to ``out`` from ``rows`` alone (as :func:`derive` left
    them); the PNG grids written during the run are linked when present. Returns the headline lines."""
    out_dir = Path(out)
    out_dir.mkdir(parents=True, exist_ok=True)
    runs = [r for r in rows if r.get("kind") not in ("total",)]
    total = [r for r in rows if r.get("kind") == "total"]
    scenes = list(dict.fromkeys(r["scene"] for r in runs if r.get("scene") and r["kind"] != "skipped"))
    methods = _method_order(runs)
    m0 = (total or runs or [{}])[0]
    lines = ["# Volume rendering benchmark: every method, its accuracy knobs, and what they cost", ""]
    if m0:
        run_desc = f"`dvr bench{' --quick' if m0.get('run') == 'quick' else ''}`"
        lines += [f"Measured on **{m0.get('cpu')}** ({m0.get('cores')} cores; {m0.get('threads')} torch threads), "
                  f"torch {m0.get('torch')}, Python {m0.get('python')}, {m0.get('platform')}; "
                  f"{run_desc}" + (f", {_sig(total[0]['seconds'])} s in all ({total[0]['id']})." if total else "."),
                  ""]
    lines += ["Protocol: per configuration, one warm-up render (view-independent precomputation such as "
              "gradients, classified volumes or footprint tables is built there and reported apart), then "
              "the median frame time of the timed runs (spread: fastest–slowest). Quality: SSIM and PSNR "
              "against the float64 reference renderer (tiny steps, the analytic field where the scene "
              "has one). Every number below is a field of the row of `results.jsonl` named beside it.", ""]
    lines += ["## Headline", ""]
    headline = _headline(runs, scenes, methods)
    lines += headline or ["(no scene could be scored)"]
    skipped = [r for r in runs if r["kind"] == "skipped"]
    if skipped:
        lines += [""] + [f"- Not benchmarked: **{r['scene']}**: {r.get('reason')}" for r in skipped]
    lines += ["", "## Contents", ""] + [f"- [{s}](#{s.lower()})" for s in scenes] + [""]
    for s in scenes:
        lines += _scene_section(out_dir, s, [r for r in runs if r.get("scene") == s], methods)
    (out_dir / "report.md").write_text("\n".join(lines) + "\n")
    return headline


def _scene_section(out_dir: Path, s: str, rows: list[dict], methods: list[str]) -> list[str]:
    L = [f"## {s}", ""]
    ref = [r for r in rows if r["kind"] == "reference"]
    if ref:
        r = ref[0]
        desc = (f"Volume {'×'.join(map(str, r['shape']))}, image {r['width']}×{r['height']}, "
                f"{r['compositing']} compositing{', Blinn-Phong shading' if r.get('shading') else ''}, "
                f"{r['transfer']}. ")
        if _ok(r):
            desc += (f"Reference: {r['config']}, {_sig(r['seconds'])} s, {r['samples']} samples ({r['id']}).")
        else:
            desc += f"No reference ({r.get('reason')}): quality is not scored."
        L += [desc, ""]
    sweep = [r for r in rows if r["kind"] == "sweep"]
    # time against quality
    L += ["### Time against quality", ""]
    plot = _pareto_plot(out_dir, s, rows, methods)
    if plot:
        L += [f"![{s}: frame time against SSIM, every configuration, Pareto front]({plot})", ""]
        front = sorted((r for r in sweep if r.get("pareto")), key=lambda r: r["seconds"])
        L += ["Pareto front (no other configuration is both faster and closer to the reference):", ""]
        L += _table(["method", "configuration", "frame (s)", "SSIM", "PSNR (dB)", "row"],
                    [[r["method"], r["config"], _sig(r["seconds"]), _f4(r["ssim"]), _f1(r.get("psnr")), r["id"]]
                     for r in front])
        L += [""]
    else:
        L += ["(no configuration could be scored)", ""]
    # every method, defaults
    L += ["### Every method with its default options", ""]
    grid = f"{_safe(s)}_grid.png"
    if (out_dir / grid).exists():
        L += [f"![{s}: each method with its defaults, the reference, and error maps]({grid})", "",
              "Top: images; bottom: per-pixel largest channel error against the reference (magma: black is "
              "none, yellow a tenth of the range or more; the same scale in the sweeps' sheets).", ""]
    dft = [r for r in sweep if r.get("knob") == "default"]
    lines = [[r["method"], r["config"]] + (_run_cells(r, "vs_vtk") + [", ".join(r.get("stages") or []) or "–"]
                                            if _ok(r) else ["not supported: " + str(r.get("reason"))] + [""] * 7)
             + [r["id"]] for r in sorted(dft, key=lambda r: methods.index(r["method"]))]
    L += _table(["method", "configuration", "frame (s)", "spread (s)", "precompute (s)", "samples", "SSIM",
                 "PSNR (dB)", "× VTK", "stages", "row"], lines) + [""]
    # sweeps
    L += ["### Sweeps, one knob at a time", ""]
    for m in methods:
        mine = [r for r in sweep if r["method"] == m]
        if not mine:
            continue
        L += [f"#### {m}", ""]
        sheet = f"{_safe(s)}_{_safe(m)}_sweep.png"
        if (out_dir / sheet).exists():
            L += [f"![{s} / {m}: every configuration and its error map, titled by row]({sheet})", ""]
        ok = [r for r in mine if _ok(r)]
        if ok:
            L += _table(["knob", "configuration", "frame (s)", "spread (s)", "precompute (s)", "samples", "SSIM",
                         "PSNR (dB)", "× defaults", "row"],
                        [[r["knob"], r["config"]] + _run_cells(r, "vs_default") + [r["id"]] for r in ok])
        bad = [r for r in mine if not _ok(r)]
        if bad:
            L += ["", "Not supported here:", ""] + [f"- `{r['config']}` ({r['id']}): {r.get('reason')}" for r in bad]
        L += [""]
    # effects
    L += ["### What each effect costs", ""]
    eff = []
    by_id = {r["id"]: r for r in rows}
    for r in rows:
        if r["kind"] == "effect" and _ok(r) and r.get("pair") in by_id:
            p = by_id[r["pair"]]
            title, off, on = EFFECT_NAMES.get(r["effect"], (r["effect"], "without", "with"))
            with_, without = (r, p) if r["variant"] == "with" else (p, r)
            eff.append([title, r["method"], off, _sig(without["seconds"]), on, _sig(with_["seconds"]),
                        _sig(r.get("cost")) + "×", ", ".join(with_.get("stages") or []) or "–",
                        f"{without['id']}, {with_['id']}"])
    for r in sweep:
        if r.get("knob") == "classification" and _ok(r) and r.get("pair") in by_id and r.get("cost") is not None:
            d = by_id[r["pair"]]
            post_is_row = (r.get("resolved_options") or {}).get("classification") == "post"
            with_, without = (d, r) if post_is_row else (r, d)

            def name(x):
                c = (x.get("resolved_options") or {}).get("classification")
                return x["config"] if x["knob"] == "classification" else f"{x['config']} ({c})"
            eff.append([EFFECT_NAMES["classification"][0], r["method"], name(without), _sig(without["seconds"]),
                        name(with_), _sig(with_["seconds"]), _sig(r["cost"]) + "×",
                        ", ".join(with_.get("stages") or []) or "–", f"{without['id']}, {with_['id']}"])
    if eff:
        L += ["Default options; the scene with and without the effect (pre-classification: the same scene "
              "with the method's classification knob). Effect scenes differ from the reference's, so only "
              "their time is reported.", ""]
        L += _table(["effect", "method", "without", "frame (s)", "with", "frame (s)", "with / without",
                     "stages with", "rows"], eff)
    else:
        L += ["(no effect measured for this scene)"]
    bad = [r for r in rows if r["kind"] == "effect" and not _ok(r)]
    if bad:
        L += ["", "Not supported:", ""] + [
            f"- {EFFECT_NAMES.get(r.get('effect'), (r.get('effect'),))[0]}, {r['method']} ({r['id']}): "
            f"{r.get('reason')}" for r in bad]
    L += [""]
    # scaling
    L += ["### Scaling with volume and image size", ""]
    fits = [r for r in rows if r["kind"] == "fit"]
    plot = _scaling_plot(out_dir, s, fits, methods)
    if plot:
        L += [f"![{s}: frame time against volume and image size, log-log fits]({plot})", "",
              "Default options; exponent p of the least-squares fit of log time on log size "
              "(time ∝ n^p for an n³ volume at the sweep's image size, ∝ w^p for a w² image at the sweep's "
              "volume size).", ""]
        L += _table(["method", "axis", "sizes", "frame (s)", "exponent", "rows"],
                    [[f["method"], f["axis"], ", ".join(_sig(p[0]) for p in f["points"]),
                      ", ".join(_sig(p[1]) for p in f["points"]), _f2(f["exponent"]), ", ".join(f["rows"])]
                     for f in sorted(fits, key=lambda f: (f["axis"], methods.index(f["method"])
                                                          if f["method"] in methods else 99))])
    else:
        L += ["(no scaling series measured for this scene)"]
    bad = [r for r in rows if r["kind"] == "scaling" and not _ok(r)]
    if bad:
        L += ["", "Not run:", ""] + [f"- {r['method']} at size {r.get('size')}, width {r.get('width')} "
                                      f"({r['id']}): {r.get('reason')}" for r in bad]
    L += [""]
    return L
