"""Frame times of the issue targets, each next to VTK's fixed-point ray caster in the same run.

    python benchmarks/frame_speed.py foundation   # 128³ -> 256², unshaded alpha, step 0.5, trilinear
    python benchmarks/frame_speed.py hybrid       # 256³ -> 512², unshaded and shaded: raycast, skipping,
                                                  # parc, shear-warp, VTK
    python benchmarks/frame_speed.py small        # the bench's scenes at 64³ -> 128²: every method's
                                                  # defaults against VTK's frame
    python benchmarks/frame_speed.py all --runs 7

Every configuration is rendered once as a warm-up (view-independent precomputation is cached
then, and reported apart), then ``--runs`` rounds in which every configuration of a table renders
one frame in turn, VTK's included, so a machine whose speed drifts during the run moves every
column alike; the table gives the median frame time, the spread, samples per second and the ratio
to VTK's median. Run it on a quiet machine: the numbers are wall-clock times.
"""
from __future__ import annotations

import argparse
import functools
import os
import statistics

os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")

import torch  # noqa: E402

import toolkit  # noqa: E402
from toolkit.bench import machine_info, timed as bench_timed  # noqa: E402
from toolkit.peers import check_supported, render_vtk  # noqa: E402
from toolkit.scenes import cube_volume, gaussian_blob_field  # noqa: E402


def blob_scene(size: int, width: int, shaded: bool) -> toolkit.Scene:
    """A Gaussian blob of ``size³`` voxels seen at 30°/20° on ``width²`` pixels."""
    vol = cube_volume(gaussian_blob_field, size, f"blob{size}")
    tf = toolkit.TransferFunction1D.from_colormap("inferno", [(0.0, 0.0), (0.1, 0.0), (1.0, 0.15)], range=(0, 1))
    cam = toolkit.Camera.orbit(vol, 30, 20, width=width, height=width)
    return toolkit.Scene(vol, tf, cam, shading=toolkit.BlinnPhong() if shaded else None)


def timed(render, runs: int) -> dict:
    """:func:`toolkit.bench.timed` (a warm-up, then ``runs`` frames) as one dict with the result."""
    res, t = bench_timed(render, runs)
    return {"median": t["seconds"], "min": t["min"], "max": t["max"], "result": res,
            "precompute": t["precompute_seconds"]}


def interleaved(renders: dict, runs: int) -> dict:
    """name -> render function: each warmed up once, then ``runs`` rounds of one frame of each in
    turn; name -> :func:`timed`'s dict (median, min, max of ``stats.seconds``; the last result)."""
    results = {name: fn() for name, fn in renders.items()}
    seconds = {name: [] for name in renders}
    pre = {name: r.stats.precompute_seconds for name, r in results.items()}
    for _ in range(runs):
        for name, fn in renders.items():
            results[name] = fn()
            seconds[name].append(results[name].stats.seconds)
    return {name: {"median": statistics.median(t), "min": min(t), "max": max(t), "result": results[name],
                   "precompute": pre[name]} for name, t in seconds.items()}


def table(title: str, rows: list[tuple[str, dict]], vtk: dict) -> str:
    lines = [f"### {title}", "", "| configuration | median s | min–max s | M samples/s | × VTK | SSIM vs VTK |",
             "|---|---:|---:|---:|---:|---:|"]
    for name, t in rows + [("vtk_fixed_point", vtk)]:
        res = t["result"]
        rate = f"{res.stats.samples / t['median'] / 1e6:.1f}" if res.stats.samples else "–"
        ssim = toolkit.metrics.ssim(res.image, vtk["result"].image)
        lines.append(f"| {name} | {t['median']:.3f} | {t['min']:.3f}–{t['max']:.3f} | {rate} | "
                     f"{t['median'] / vtk['median']:.2f} | {ssim:.4f} |")
    return "\n".join(lines)


def foundation(runs: int) -> str:
    scene = blob_scene(128, 256, shaded=False)
    rows = [("raycast (step 0.5)", timed(lambda: toolkit.render(scene, "raycast", step=0.5), runs))]
    vtk = timed(lambda: render_vtk(scene, sample_distance=0.5), runs)
    return table("128³ → 256², unshaded alpha, step 0.5, trilinear, no early termination", rows, vtk)


HYBRID = [("raycast", "raycast", {}), ("raycast + octree", "raycast", {"skipping": "octree"}),
          ("raycast + distance", "raycast", {"skipping": "distance"}), ("parc", "parc", {}),
          ("shearwarp", "shearwarp", {})]


def hybrid(runs: int) -> str:
    out = []
    for shaded in (False, True):
        scene = blob_scene(256, 512, shaded)
        renders = {}
        for name, method, kw in HYBRID:
            kw = kw if method == "shearwarp" else {"step": 0.5, **kw}
            renders[name] = functools.partial(toolkit.render, scene, method, **kw)
        renders["vtk_fixed_point"] = functools.partial(render_vtk, scene, sample_distance=0.5)
        times = interleaved(renders, runs)
        vtk = times.pop("vtk_fixed_point")
        rows = list(times.items())
        out.append(table(f"256³ → 512², {'shaded' if shaded else 'unshaded'} alpha, step 0.5", rows, vtk))
    return "\n\n".join(out)


SMALL_METHODS = ("raycast", "parc", "shearwarp", "splat")


def small(runs: int, size: int = 64, width: int = 128) -> str:
    """The benchmark's scenes at ``size³ -> width²`` (``dvr bench``'s sweep size): each method's
    defaults and VTK's fixed-point caster, interleaved per scene; frame times and ratios to VTK."""
    from toolkit import scenes as catalogue
    from toolkit.bench.sweeps import base_options, default_scenes, BenchConfig

    config = BenchConfig.full()
    lines = [f"### The benchmark's scenes, {size}³ → {width}², each method's defaults (ms, × VTK in the same rounds)",
             "", "| scene | VTK ms | " + " | ".join(f"{m} ms | × VTK" for m in SMALL_METHODS) + " |",
             "|---|---:|" + "---:|---:|" * len(SMALL_METHODS)]
    for name in default_scenes():
        try:
            scene = catalogue.load(name, size=size, width=width)
        except (ValueError, FileNotFoundError, ImportError) as exc:  # real data not installed
            lines.append(f"| {name} | not available: {exc} |")
            continue
        renders = {}
        try:
            check_supported(scene, "fixed_point")
            renders["vtk_fixed_point"] = functools.partial(render_vtk, scene, sample_distance=0.5)
        except ValueError:  # e.g. the frog's label TF: ours only
            pass
        for m in SMALL_METHODS:
            opts, _ = base_options(m, scene, config)
            if opts is not None:
                renders[m] = functools.partial(toolkit.render, scene, m, **opts)
        times = interleaved(renders, runs)
        vtk = times["vtk_fixed_point"]["median"] if "vtk_fixed_point" in times else None
        cells = [name, f"{vtk * 1e3:.1f}" if vtk else "unsupported"]
        for m in SMALL_METHODS:
            t = times.get(m)
            cells += ([f"{t['median'] * 1e3:.1f}", f"{t['median'] / vtk:.2f}" if vtk else "–"] if t
                      else ["–", "–"])
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("which", choices=["foundation", "hybrid", "small", "all"])
    parser.add_argument("--runs", type=int, default=5, help="timed frames after the warm-up (default 5)")
    parser.add_argument("--threads", type=int, default=2, help="torch threads (default 2)")
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    toolkit.tune_allocator()  # as `dvr` does: large frame buffers stay in the process
    info = machine_info()
    print(f"machine: {info}\n")
    if args.which in ("foundation", "all"):
        print(foundation(args.runs), "\n")
    if args.which in ("hybrid", "all"):
        print(hybrid(args.runs), "\n")
    if args.which in ("small", "all"):
        print(small(args.runs), "\n")


if __name__ == "__main__":
    main()
