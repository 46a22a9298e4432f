"""Frame times of the issue targets, each next to VTK's fixed-point ray caster in the same run.

    python benchmarks/frame_speed.py foundation   # 128³ -> 256², unshaded alpha, step 0.5, trilinear
    python benchmarks/frame_speed.py hybrid       # 256³ -> 512², unshaded and shaded: raycast, skipping,
                                                  # parc, shear-warp, VTK
    python benchmarks/frame_speed.py all --runs 7

Every configuration is rendered once as a warm-up (view-independent precomputation is cached
then, and reported apart), then ``--runs`` times; the table gives the median frame time, the
spread, samples per second and the ratio to VTK's median. Run it on a quiet machine: the numbers
are wall-clock times.
"""
from __future__ import annotations

import argparse
import os

os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")

import torch  # noqa: E402

import toolkit  # noqa: E402
from toolkit.bench import machine_info, timed as bench_timed  # noqa: E402
from toolkit.peers import render_vtk  # noqa: E402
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
        rows = []
        for name, method, kw in HYBRID:
            if method != "shearwarp":
                kw = {"step": 0.5, **kw}
            rows.append((name, timed(lambda: toolkit.render(scene, method, **kw), runs)))
        vtk = timed(lambda: render_vtk(scene, sample_distance=0.5), runs)
        out.append(table(f"256³ → 512², {'shaded' if shaded else 'unshaded'} alpha, step 0.5", rows, vtk))
    return "\n\n".join(out)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("which", choices=["foundation", "hybrid", "all"])
    parser.add_argument("--runs", type=int, default=5, help="timed frames after the warm-up (default 5)")
    parser.add_argument("--threads", type=int, default=2, help="torch threads (default 2)")
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    info = machine_info()
    print(f"machine: {info}\n")
    if args.which in ("foundation", "all"):
        print(foundation(args.runs), "\n")
    if args.which in ("hybrid", "all"):
        print(hybrid(args.runs), "\n")


if __name__ == "__main__":
    main()
