"""Side-by-side comparison (``dvr compare``) and the benchmark sweep (``dvr bench``).

Timing protocol everywhere: one warm-up render (builds view-independent caches, reported apart as
precomputation), then ``repeats`` timed renders; the median and the spread (min, max) are recorded
with the thread count. Quality is scored against ``method="reference"`` on the same scene.
"""
from __future__ import annotations

import json
import os
import platform
import statistics
import time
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
    fig, axes = plt.subplots(2, n, figsize=(2.6 * n, 5.6), squeeze=False)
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
    fig.tight_layout()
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
