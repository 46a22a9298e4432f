"""``dvr compare``: one scene rendered by every method with its default options (and VTK's
fixed-point caster), timed and scored against the reference; ``compare.png``, ``results.json`` and
``summary.md``."""
from __future__ import annotations

import json
import time
from pathlib import Path

from .. import metrics
from ..render import render
from .figures import method_panel, reference_panel, refusal_panel, save_panel_sheet
from .progress import Progress
from .sources import downsample
from .store import Staging, prepare_out
from .sweeps import VTK_DEFAULT_SAMPLE_DISTANCE, VTK_METHOD, peer_available
from .timing import machine_info, timed


def _row(name, res, timing, ref) -> dict:
    return {"method": name, "supported": True, **timing, "samples": res.stats.samples,
            "ssim": metrics.ssim(res.image, ref.image), "psnr": metrics.psnr(res.image, ref.image),
            "threads": res.stats.threads, "stages": list(res.stats.stages),
            "counters": dict(res.stats.counters), "options": res.stats.options}


def resolve_scene(scene, *, size: int | None = None, width: int = 256):
    """A scene name (built by the catalogue at ``size`` and ``width``) or a ``toolkit.Scene`` (its
    volume resampled to ``size`` on the largest axis when given; its camera kept)."""
    from .. import scenes as catalogue
    from ..scene import Scene

    if isinstance(scene, str):
        return catalogue.load(scene, size=size, width=width)
    if isinstance(scene, Scene):
        return scene if size is None else scene.replace(volume=downsample(scene.volume, size))
    raise ValueError(f"scene must be a scene name or a toolkit.Scene, got {type(scene).__name__}")


def _render_methods(scene, names, ref, repeats, bar: Progress) -> tuple[list[dict], dict]:
    """Rows (in ``names`` order; a refusal is a row with its reason) and the images rendered."""
    from .. import methods as registry

    rows, images = [], {}
    for name in names:
        with bar.step(name):
            if name == VTK_METHOD:
                row, image = _render_vtk(scene, ref, repeats)
            else:
                spec = registry.get(name)
                try:
                    spec.supports(scene, spec.options())
                except ValueError as exc:
                    row, image = {"method": name, "supported": False, "reason": str(exc)}, None
                else:
                    row, image = _render_method(scene, name, ref, repeats)
        rows.append(row)
        if image is not None:
            images[name] = image
    return rows, images


def _render_method(scene, name, ref, repeats):
    try:
        res, timing = timed(lambda: render(scene, name), repeats)
    except ValueError as exc:  # a limit the method checks only when it runs (e.g. its work budget)
        return {"method": name, "supported": False, "reason": str(exc)}, None
    except Exception as exc:  # a bug in one method must not cost the others' pictures
        return {"method": name, "supported": False, "failed": True,
                "reason": f"failed with {type(exc).__name__}: {exc}"}, None
    return _row(name, res, timing, ref), res.image


def _render_vtk(scene, ref, repeats):
    if not peer_available():
        return {"method": VTK_METHOD, "supported": False, "reason": "pyvista (VTK) is not installed"}, None
    from ..peers import render_vtk

    try:
        res, timing = timed(lambda: render_vtk(scene, mapper="fixed_point",
                                               sample_distance=VTK_DEFAULT_SAMPLE_DISTANCE), repeats)
    except (RuntimeError, ValueError) as exc:
        return {"method": VTK_METHOD, "supported": False, "reason": str(exc)}, None
    return _row(VTK_METHOD, res, timing, ref), res.image


def compare(scene, *, size: int | None = None, width: int = 256, out: str = "out/compare", vtk: bool = True,
            repeats: int = 3, methods: list[str] | None = None, progress: bool = True) -> list[dict]:
    """Render ``scene`` (a catalogue name or a ``toolkit.Scene``, see :func:`resolve_scene`) with
    every registered method (default options; ``methods`` to choose) and VTK's fixed-point caster;
    write ``compare.png`` (the reference, then each method's image with its time and SSIM above its
    error map, refusals in place with their reason), ``results.json`` and ``summary.md`` to ``out``
    (replaced together once everything has rendered); return the rows, the reference's last.

    ``progress``: one step per render on stderr (the reference first: it is the slow one).
    """
    from .. import methods as registry

    scene = resolve_scene(scene, size=size, width=width)
    names = [m for m in (methods or registry.names()) if m != "reference"]  # the reference is always there
    for m in names:
        if m != VTK_METHOD:
            registry.get(m)  # an unknown name fails before any work
    if vtk and VTK_METHOD not in names:
        names.append(VTK_METHOD)
    prepare_out(out)
    with Progress(1 + len(names), desc=f"compare {scene.name}", enabled=progress, unit="render") as bar:
        with bar.step("reference (float64 oracle)"):
            t0 = time.perf_counter()
            ref = render(scene, "reference")
            ref_seconds = time.perf_counter() - t0
        rows, images = _render_methods(scene, names, ref, repeats, bar)
    rows.append({"method": "reference", "supported": True, "seconds": ref_seconds, "ssim": 1.0,
                 "psnr": float("inf"), "samples": ref.stats.samples})
    staging = Staging(out)
    _write_compare(staging.dir, scene, rows, images, ref)
    staging.commit()
    print(f"-> {staging.out / 'compare.png'}, {staging.out / 'summary.md'}")
    return rows


def compare_panels(rows: list[dict], images: dict, ref) -> list:
    """The sheet's panels: the reference, then every method of ``rows`` in order, a refusal as its
    reason (see :class:`toolkit.bench.figures.Panel`)."""
    by_name = {r["method"]: r for r in rows}
    r = by_name.get("reference", {})
    panels = [reference_panel(ref.image, ref.alpha, f"{r['seconds']:.3f} s" if "seconds" in r else "")]
    for row in rows:
        name = row["method"]
        if name == "reference":
            continue
        if not row.get("supported", True) or name not in images:
            panels.append(refusal_panel(name, row.get("reason", "")))
        else:
            panels.append(method_panel(name, images[name], ref.image,
                                       f"{row['seconds']:.3f} s, SSIM {row['ssim']:.3f}"))
    return panels


def _write_compare(out_dir: Path, scene, rows, images, ref) -> None:
    title = (f"{scene.name}: {tuple(scene.volume.shape)} -> {scene.camera.width}x{scene.camera.height}, "
             f"{scene.compositing.name}{', shaded' if scene.shading else ''}")
    save_panel_sheet(compare_panels(rows, images, ref), out_dir / "compare.png", title=title, dpi=90)
    info = machine_info()
    (out_dir / "results.json").write_text(json.dumps({"scene": scene.name, "machine": info, "rows": rows},
                                                     indent=1, default=str))
    lines = [f"# {scene.name}: every method side by side", "",
             f"Machine: {info['cpu']}, {info['threads']} threads, torch {info['torch']}.", "",
             "| method | frame (s, median) | precompute (s) | samples | SSIM vs reference | PSNR (dB) |",
             "|---|---|---|---|---|---|"]
    for r in rows:
        if not r.get("supported", True):
            said = r["reason"] if r.get("failed") else f"not supported: {r['reason']}"
            lines.append(f"| {r['method']} | {said} | | | | |")
            continue
        lines.append(f"| {r['method']} | {r['seconds']:.3f} | {r.get('precompute_seconds', 0):.3f} | "
                     f"{r.get('samples', 0)} | {r['ssim']:.4f} | {r['psnr']:.1f} |")
    lines += ["", "![compare](compare.png)", ""]
    (out_dir / "summary.md").write_text("\n".join(lines))
    print("\n".join(lines[4:-3]))
