"""Splatting speed and quality against the ray caster, at equal SSIM (issue 3).

    python benchmarks/splat_speed.py                 # 128³ -> 256², nested_shells and marschner_lobb
    python benchmarks/splat_speed.py --runs 7 --scenes gaussian_blob
    python benchmarks/splat_speed.py --quick         # 32³ -> 64², one run: a smoke test of the script

Three tables per scene:

1. Frames: splat in several configurations (kernels, radii, table resolutions, both sheet modes,
   pre/post classification) and raycast at several steps, each with its frame time (median of
   ``--runs`` after a warm-up; view-independent precomputation — footprint tables, prefiltered
   coefficients, voxel sets, gradients — is cached by the warm-up and reported apart) and its
   SSIM / PSNR against the float64 reference (the scene's analytic field, step ``--ref-step``).
2. Equal quality: for each splat configuration the cheapest raycast step with at least its SSIM,
   and the time ratio — "splat vs raycast at equal SSIM".
3. Footprint tables: the build time of ``toolkit.footprint.build_table`` by itself (median of
   fresh builds, outside any frame) for every kernel, radius and resolution used, and how the
   frame time grows with the kernel radius and the table resolution.

Wall-clock times: run it on a quiet machine. ``torch.set_num_threads(--threads)`` (default 2) and
the machine are printed first.
"""
from __future__ import annotations

import argparse
import statistics
import time

import torch

import toolkit
from toolkit import footprint as fp
from toolkit.bench import machine_info, timed
from toolkit.metrics import psnr, ssim

# (label, options): the splat configurations of table 1. The radius and resolution sweeps are
# the ones table 3 reads the growth from; the default is the first row.
SPLATS = [
    ("gaussian r2 res64 axis (default)", {}),
    ("gaussian r2 res64 image-aligned", {"sheet_mode": "image_aligned"}),
    ("gaussian r2 res64 axis, pre", {"classification": "pre"}),
    ("bspline r2 res64 axis", {"kernel": "bspline"}),
    ("tent r1.5 res64 axis", {"kernel": "tent"}),
    ("gaussian r1.5 res64 axis", {"radius": 1.5, "sigma": 0.5}),
    ("gaussian r3 res64 axis", {"radius": 3.0}),
    ("gaussian r2 res16 axis", {"table_resolution": 16}),
    ("gaussian r2 res256 axis", {"table_resolution": 256}),
    ("gaussian r2 res1024 axis", {"table_resolution": 1024}),
]
QUICK_SPLATS = [SPLATS[0], SPLATS[1], SPLATS[6], SPLATS[8]]
STEPS = [0.25, 0.5, 1.0, 2.0]
QUICK_STEPS = [0.5, 2.0]


def frame_rows(scene, ref, runs: int, splats, steps) -> list[dict]:
    """Table 1: one row per configuration."""
    rows = []
    for label, opts in splats:
        res, t = timed(lambda: toolkit.render(scene, "splat", **opts), runs)
        rows.append({"method": "splat", "config": label, "opts": opts, "t": t, "res": res,
                     "ssim": ssim(res.image, ref), "psnr": psnr(res.image, ref),
                     "work": f"{res.stats.counters['voxels_splatted']} voxels"})
    for step in steps:
        res, t = timed(lambda: toolkit.render(scene, "raycast", step=step), runs)
        rows.append({"method": "raycast", "config": f"step {step}", "opts": {"step": step}, "t": t, "res": res,
                     "ssim": ssim(res.image, ref), "psnr": psnr(res.image, ref),
                     "work": f"{res.stats.samples} samples"})
    return rows


def frames_table(rows) -> str:
    lines = ["| method | configuration | frame ms (median) | min–max ms | precompute s | SSIM | PSNR dB | work |",
             "|---|---|---:|---:|---:|---:|---:|---|"]
    for r in rows:
        t = r["t"]
        lines.append(f"| {r['method']} | {r['config']} | {1e3 * t['seconds']:.1f} | {1e3 * t['min']:.1f}–"
                     f"{1e3 * t['max']:.1f} | {t['precompute_seconds']:.3f} | {r['ssim']:.4f} | {r['psnr']:.2f} | "
                     f"{r['work']} |")
    return "\n".join(lines)


def equal_quality_table(rows) -> str:
    """Table 2: each splat against the cheapest ray-cast step that reaches its SSIM."""
    casts = sorted((r for r in rows if r["method"] == "raycast"), key=lambda r: r["t"]["seconds"])
    lines = ["| splat configuration | SSIM | splat ms | cheapest raycast with ≥ SSIM | its SSIM | raycast ms | "
             "splat / raycast |", "|---|---:|---:|---|---:|---:|---:|"]
    for r in (r for r in rows if r["method"] == "splat"):
        match = next((c for c in casts if c["ssim"] >= r["ssim"]), None)
        if match is None:
            lines.append(f"| {r['config']} | {r['ssim']:.4f} | {1e3 * r['t']['seconds']:.1f} | none of the steps | "
                         f"– | – | – |")
            continue
        lines.append(f"| {r['config']} | {r['ssim']:.4f} | {1e3 * r['t']['seconds']:.1f} | {match['config']} | "
                     f"{match['ssim']:.4f} | {1e3 * match['t']['seconds']:.1f} | "
                     f"{r['t']['seconds'] / match['t']['seconds']:.2f} |")
    return "\n".join(lines)


def table_build_seconds(kernel: str, radius: float, sigma: float, resolution: int, builds: int) -> float:
    """Median time of building the footprint table afresh (no cache), outside any frame."""
    times = []
    for _ in range(builds + 1):
        t0 = time.perf_counter()
        fp.build_table(kernel, radius, sigma if kernel == "gaussian" else None, resolution)
        times.append(time.perf_counter() - t0)
    return statistics.median(times[1:])


def growth_table(rows, builds: int) -> str:
    """Table 3: table build time apart, and frame time against radius and resolution."""
    default = next(r for r in rows if r["method"] == "splat" and not r["opts"])
    lines = ["| splat configuration | kernel | radius | resolution | table build ms | frame ms | frame / default | "
             "footprint entries |", "|---|---|---:|---:|---:|---:|---:|---:|"]
    for r in (r for r in rows if r["method"] == "splat"):
        opts = toolkit.methods.splat.SplatOptions(**r["opts"])
        build = table_build_seconds(opts.kernel, opts.support, opts.sigma, opts.table_resolution, builds)
        lines.append(f"| {r['config']} | {opts.kernel} | {opts.support:g} | {opts.table_resolution} | "
                     f"{1e3 * build:.2f} | {1e3 * r['t']['seconds']:.1f} | "
                     f"{r['t']['seconds'] / default['t']['seconds']:.2f} | "
                     f"{r['res'].stats.counters['footprint_entries']} |")
    return "\n".join(lines)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scenes", default="nested_shells,marschner_lobb",
                        help="comma-separated scene names (default nested_shells,marschner_lobb)")
    parser.add_argument("--size", type=int, default=128, help="volume samples per axis (default 128)")
    parser.add_argument("--width", type=int, default=256, help="image width and height (default 256)")
    parser.add_argument("--runs", type=int, default=5, help="timed frames after the warm-up (default 5)")
    parser.add_argument("--threads", type=int, default=2, help="torch threads (default 2)")
    parser.add_argument("--ref-step", type=float, default=0.25, help="reference step in voxels (default 0.25)")
    parser.add_argument("--quick", action="store_true",
                        help="a tiny run: 32³ -> 64², one timed frame, a few configurations")
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    splats, steps, builds = SPLATS, STEPS, 5
    if args.quick:
        args.size, args.width, args.runs, args.ref_step = 32, 64, 1, 0.5
        splats, steps, builds = QUICK_SPLATS, QUICK_STEPS, 1
    print(f"machine: {machine_info()}")
    print(f"torch threads: {torch.get_num_threads()}; frames: median of {args.runs} after a warm-up\n")
    for name in args.scenes.split(","):
        scene = toolkit.scenes.load(name, size=args.size, width=args.width)
        t0 = time.perf_counter()
        ref = toolkit.render(scene, "reference", step=args.ref_step).image
        print(f"## {name}: {args.size}³ -> {args.width}², {scene.compositing.name} compositing, "
              f"shading {'on' if scene.shading is not None else 'off'}; reference (step {args.ref_step}) "
              f"{time.perf_counter() - t0:.1f} s\n")
        rows = frame_rows(scene, ref, args.runs, splats, steps)
        print("### Frames\n\n" + frames_table(rows) + "\n")
        print("### Splat vs raycast at equal SSIM\n\n" + equal_quality_table(rows) + "\n")
        print("### Footprint tables and growth with radius and resolution\n\n" + growth_table(rows, builds) + "\n")


if __name__ == "__main__":
    main()
