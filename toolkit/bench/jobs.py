"""The work list of one scene: the reference, every method's sweep, the effects and the scaling
series, planned before anything renders so that progress knows the total and what cannot run is a
row with its reason."""
from __future__ import annotations

from dataclasses import dataclass, field

from .sweeps import BenchConfig, base_options, check, resolved, variants


@dataclass(frozen=True)
class Job:
    kind: str                    # "reference", "sweep", "effect", "scaling"
    method: str
    options: dict = field(default_factory=dict)
    knob: str = "default"
    scene: object = None         # the Scene to render (None: scaling jobs load theirs)
    size: int | None = None
    width: int | None = None
    axis: str | None = None      # scaling: "volume" or "image"
    effect: str | None = None    # effect jobs: the effect's name
    variant: str | None = None   # "with" / "without"
    note: str = ""               # what the effect variant is (e.g. "Blinn-Phong")


def tf2d_for(scene):
    """A gradient-modulated (Levoy) 2-D TF with the scene's 1-D TF's opacity peaks as iso-values,
    contours two voxels thick; None when the scene's TF is not 1-D."""
    from ..transfer import TransferFunction1D, TransferFunction2D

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


def _unsupported(kind: str, method: str, knob: str, options: dict, reason: str, **extra) -> dict:
    return {"kind": kind, "method": method, "knob": knob, "options": options, **extra, "reason": reason}


def _sweep_jobs(scene, method: str, base: dict, config: BenchConfig) -> tuple[list[Job], list[dict]]:
    """The method's defaults and each distinct sweep configuration it supports here."""
    jobs, unsupported = [Job("sweep", method, base, scene=scene)], []
    seen = {resolved(method, base)}
    for knob, opts in variants(method, config):
        merged = {**base, **opts}
        try:
            key = resolved(method, merged)
        except ValueError as exc:
            unsupported.append(_unsupported("sweep", method, knob, merged, str(exc)))
            continue
        if key in seen:
            continue
        seen.add(key)
        try:
            check(method, scene, merged)
        except ValueError as exc:
            unsupported.append(_unsupported("sweep", method, knob, merged, str(exc)))
            continue
        jobs.append(Job("sweep", method, merged, knob=knob, scene=scene))
    return jobs, unsupported


def _effect_scenes(scene) -> list[tuple[str, str, str, object]]:
    """``(effect, variant, note, scene)``: the scene with shading toggled and with a 2-D TF."""
    from ..shading import BlinnPhong

    if scene.compositing.name != "alpha":
        return []
    if scene.shading is None:
        effects = [("shading", "with", "Blinn-Phong", scene.replace(shading=BlinnPhong()))]
    else:
        effects = [("shading", "without", "no shading", scene.replace(shading=None))]
    tf2 = tf2d_for(scene)
    if tf2 is not None:
        effects.append(("gradient_opacity", "with", "2-D TF (value, gradient magnitude)", scene.replace(transfer=tf2)))
    return effects


def _effect_jobs(scene, bases: dict[str, dict]) -> tuple[list[Job], list[dict]]:
    jobs, unsupported = [], []
    for name, variant, note, variant_scene in _effect_scenes(scene):
        for m, base in bases.items():
            try:
                check(m, variant_scene, base)
            except ValueError as exc:
                unsupported.append(_unsupported("effect", m, "default", base, str(exc), effect=name,
                                                variant=variant, note=note))
                continue
            jobs.append(Job("effect", m, base, scene=variant_scene, effect=name, variant=variant, note=note))
    return jobs, unsupported


def _scaling_jobs(bases: dict[str, dict], config: BenchConfig) -> list[Job]:
    jobs = []
    for axis, values in (("volume", config.scaling_sizes), ("image", config.scaling_widths)):
        for v in values:
            size, width = (v, config.width) if axis == "volume" else (config.size, v)
            if (size, width) == (config.size, config.width):
                continue  # the sweep's default row is this point
            jobs += [Job("scaling", m, base, size=size, width=width, axis=axis) for m, base in bases.items()]
    return jobs


def plan_scene(scene, methods: list[str], config: BenchConfig) -> tuple[list[Job], list[dict]]:
    """The jobs for one scene and the rows of what cannot run (unsupported methods / options)."""
    ref = {} if config.reference_step is None else {"step": config.reference_step}   # None: adaptive
    jobs = [Job("reference", "reference", ref, scene=scene)]
    unsupported, bases = [], {}
    for m in methods:
        base, reason = base_options(m, scene, config)
        if base is None:
            unsupported.append(_unsupported("sweep", m, "default", {}, reason))
            continue
        bases[m] = base
        more, bad = _sweep_jobs(scene, m, base, config)
        jobs += more
        unsupported += bad
    if config.effects:
        more, bad = _effect_jobs(scene, bases)
        jobs += more
        unsupported += bad
    jobs += _scaling_jobs(bases, config)
    return jobs, unsupported
