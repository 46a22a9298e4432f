"""Reconstruction filters at the accuracy frontier: Marschner–Lobb quality against frame time.

    python benchmarks/filters.py                      # 41³ and 64³ -> 128², shaded, 3 runs
    python benchmarks/filters.py --runs 5 --sizes 64
    python benchmarks/filters.py --quick              # 16³ -> 32², 1 run: does it run?

For every filter (trilinear, Catmull-Rom, the plain cubic B-spline, the interpolating and the
quasi-interpolating cubic B-spline, the interpolating quintic B-spline) the ray caster renders the
shaded Marschner–Lobb scene at several steps with the filter's own gradient; PARC (which takes the
same filters) adds rows, shear-warp a row per filter (its slices resampled through it, central-difference
gradients), splatting two (its radial B-spline over prefiltered coefficients, and the tensor-product
cubic B-spline over the interpolating coefficients: interpolating splats); VTK's fixed-point caster renders the
same scene in the same run. SSIM is against the float64 reference over the analytic field. Every
configuration is rendered once as a warm-up (view-independent precomputation, e.g. the B-spline
coefficients, is cached then and reported apart), then ``--runs`` times: the median frame time.
A second table gives the unshaded frame of each filter at step 0.5 against trilinear's.

The machine may be shared: the load average (``os.getloadavg``) before and after is written beside
the figures, and ratios (× trilinear, × VTK) come from the same run.
"""
from __future__ import annotations

import argparse
import datetime
import os
import time

os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")

import toolkit  # noqa: E402
from toolkit.bench import machine_info, timed  # noqa: E402
from toolkit.bench.timing import clear_caches  # noqa: E402

FILTERS = ("trilinear", "catmull_rom", "cubic_bspline", "cubic_bspline_interp", "cubic_bspline_quasi",
           "quintic_bspline_interp")


def _load() -> str:
    one, five, fifteen = os.getloadavg()
    return f"{one:.2f} / {five:.2f} / {fifteen:.2f}"


def configurations(quick: bool):
    """(method, options) pairs, in table order."""
    steps = (0.5, 0.25) if quick else (0.5, 0.25, 0.125)
    out = [("raycast", {"filter": "trilinear", "step": s}) for s in steps[:2]]
    for f in FILTERS[1:]:
        out += [("raycast", {"filter": f, "step": s, "gradient": "filter"}) for s in steps]
    for f in ("cubic_bspline_interp", "quintic_bspline_interp"):
        out.append(("parc", {"filter": f, "step": 0.25, "gradient": "filter", "early_termination": 0.99}))
    # the cheapest SSIM >= 0.98 candidates at 64³ (steps between 0.25 and 0.5, where the interpolating
    # spline crosses 0.98 on this scene; early termination and skipping trim the samples)
    interp = {"filter": "cubic_bspline_interp", "gradient": "filter"}
    out += [("raycast", {**interp, "step": 0.375, "early_termination": 0.99, "skipping": "distance"}),
            ("raycast", {**interp, "step": 0.33, "early_termination": 0.95, "skipping": "distance"}),
            ("parc", {**interp, "step": 0.33, "early_termination": 0.99})]
    out.append(("shearwarp", {}))
    out += [("shearwarp", {"filter": f}) for f in FILTERS[1:]]   # its slices resampled through the filter
    out.append(("splat", {"kernel": "bspline"}))
    out.append(("splat", {"kernel": "tensor_bspline"}))  # interpolating splats: the interp B-spline's field
    out.append(("splat", {"kernel": "tensor_bspline", "subsamples": 4}))  # finer sampling along the rays
    return out


def _fmt_opts(opts: dict) -> str:
    return ", ".join(f"{k}={v}" for k, v in opts.items() if k != "filter") or "defaults"


def run_volume(size: int, width: int, runs: int, quick: bool) -> tuple[list[str], list[str]]:
    scene = toolkit.scenes.load("marschner_lobb", size=size, width=width)
    t0 = time.perf_counter()
    truth = toolkit.render(scene, method="reference")
    ref_s = time.perf_counter() - t0
    est = truth.stats.counters.get("error_estimate")
    vtk, vt = timed(lambda: toolkit.peers.render_vtk(scene, mapper="fixed_point", sample_distance=0.5), runs)
    rows = []
    tri = {}
    for method, opts in configurations(quick):
        clear_caches(scene)   # each configuration's warm-up pays (and reports) its precomputation
        res, t = timed(lambda: toolkit.render(scene, method=method, **opts), runs)
        ssim = toolkit.metrics.ssim(res.image, truth.image)
        filt = opts.get("filter", "trilinear" if method == "shearwarp" else "–")
        if method == "raycast" and filt == "trilinear":
            tri[opts["step"]] = t["seconds"]
        rows.append((method, filt, opts, ssim, t))
    lines = [f"### Marschner–Lobb {size}³ → {width}², shaded",
             "",
             f"Reference: float64 over the analytic field ({ref_s:.1f} s"
             + (f", error estimate {est:.1e}" if est is not None else "") + "). "
             f"VTK fixed-point (sample distance 0.5): {vt['seconds']:.3f} s, SSIM "
             f"{toolkit.metrics.ssim(vtk.image, truth.image):.4f}.",
             "",
             "| method | filter | options | SSIM | median s | min–max s | precompute s | × trilinear (raycast, "
             "same step) | × VTK |",
             "|---|---|---|---:|---:|---:|---:|---:|---:|"]
    for method, filt, opts, ssim, t in rows:
        base = tri.get(opts.get("step")) if method == "raycast" else None
        ratio = f"{t['seconds'] / base:.1f}" if base else "–"
        lines.append(f"| {method} | {filt} | {_fmt_opts(opts)} | {ssim:.4f} | {t['seconds']:.3f} | "
                     f"{t['min']:.3f}–{t['max']:.3f} | {t['precompute_seconds']:.3f} | {ratio} | "
                     f"{t['seconds'] / vt['seconds']:.1f} |")
    # the fastest configuration reaching each SSIM target, in × VTK
    best = ["", "| SSIM ≥ | fastest configuration | median s | × VTK |", "|---:|---|---:|---:|"]
    for target in (0.95, 0.98, 0.99):
        ok = [r for r in rows if r[3] >= target]
        if ok:
            m, f, o, s, t = min(ok, key=lambda r: r[4]["seconds"])
            best.append(f"| {target} | {m} {f} {_fmt_opts(o)} (SSIM {s:.4f}) | {t['seconds']:.3f} | "
                        f"{t['seconds'] / vt['seconds']:.1f} |")
        else:
            top = max(rows, key=lambda r: r[3])
            best.append(f"| {target} | none (best: {top[0]} {top[1]} {_fmt_opts(top[2])}, SSIM {top[3]:.4f}) "
                        f"| – | – |")
    # the unshaded frame per filter at step 0.5 (the speed target: a cubic at most 5x trilinear)
    flat = scene.replace(shading=None)
    speed = ["", f"Unshaded {size}³ → {width}², step 0.5, central-difference gradients not needed:", "",
             "| filter | median s | × trilinear |", "|---|---:|---:|"]
    base = None
    for f in FILTERS:
        _, t = timed(lambda: toolkit.render(flat, method="raycast", filter=f, step=0.5), runs)
        base = base or t["seconds"]
        speed.append(f"| {f} | {t['seconds']:.3f} | {t['seconds'] / base:.1f} |")
    return lines + best, speed


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[41, 64])
    ap.add_argument("--width", type=int, default=128)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--quick", action="store_true", help="16³ -> 32², one run (a smoke test)")
    ap.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "results", "filters.md"))
    args = ap.parse_args(argv)
    if args.quick:
        args.sizes, args.width, args.runs = [16], 32, 1
    info = machine_info()
    started, load0, t0 = datetime.datetime.now(datetime.timezone.utc), _load(), time.perf_counter()
    parts = []
    for size in args.sizes:
        table, speed = run_volume(size, args.width, args.runs, args.quick)
        parts += table + speed + [""]
        print("\n".join(table + speed), flush=True)
    head = ["# Reconstruction filters: Marschner–Lobb quality and frame time", "",
            f"`python benchmarks/filters.py --runs {args.runs} --sizes {' '.join(map(str, args.sizes))} "
            f"--width {args.width}`, {started:%Y-%m-%d %H:%M} UTC, {time.perf_counter() - t0:.0f} s. "
            f"{info['cpu']}, {info['cores']} cores, {info['threads']} torch threads, torch {info['torch']}, "
            f"Python {info['python']}.",
            "",
            f"Load average (1 / 5 / 15 min) before: {load0}; after: {_load()}. The machine was shared with "
            "other jobs when the load exceeds the core count: absolute times are then inflated, the ratios "
            "(same run) less so.",
            "",
            "Median of the runs after a warm-up; precompute (B-spline coefficients, gradients, tables) is "
            "reported apart and excluded from the frame. SSIM against the float64 reference over the "
            "analytic field. Ray caster and PARC with a cubic filter use the filter's own gradient "
            "(`gradient=\"filter\"`); shear-warp resamples its slices through the filter (central-difference "
            "gradients) and splatting reconstructs with its own kernels: the radial cubic B-spline over prefiltered "
            "coefficients, and `kernel=tensor_bspline`, the tensor-product cubic B-spline over the interpolating "
            "coefficients (interpolating splats).", ""]
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    with open(args.out, "w") as fh:
        fh.write("\n".join(head + parts))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
