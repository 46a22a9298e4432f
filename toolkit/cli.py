"""``dvr`` / ``python -m toolkit``: render, list, compare.

Errors in what the user asked for (unknown scene, method or option, bad values) print one line to
stderr and exit with status 2, without a traceback.
"""
from __future__ import annotations

import argparse
import ast
import sys


def _parse_options(pairs: list[str]) -> dict:
    """``["step=0.25", "filter=nearest"]`` -> ``{"step": 0.25, "filter": "nearest"}``."""
    out = {}
    for pair in pairs or []:
        if "=" not in pair:
            raise ValueError(f"--option must look like NAME=VALUE, got {pair!r}")
        k, v = pair.split("=", 1)
        try:
            out[k] = ast.literal_eval(v)
        except (ValueError, SyntaxError):
            out[k] = v
    return out


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="dvr", description="Direct volume rendering toolkit")
    sub = p.add_subparsers(dest="command", required=True)

    r = sub.add_parser("render", help="render one scene with one method to a PNG")
    r.add_argument("--scene", default="marschner_lobb")
    r.add_argument("--method", default="raycast")
    r.add_argument("--size", type=int, default=None, help="volume samples per axis")
    r.add_argument("--width", type=int, default=256, help="image width (and height)")
    r.add_argument("--compositing", default=None)
    r.add_argument("--azimuth", type=float, default=30.0)
    r.add_argument("--elevation", type=float, default=20.0)
    r.add_argument("--fov", type=float, default=None, help="perspective field of view (default orthographic)")
    r.add_argument("--option", "-o", action="append", help="method option NAME=VALUE (repeatable)")
    r.add_argument("--out", default="render.png")

    sub.add_parser("scenes", help="list the scene catalogue")
    sub.add_parser("methods", help="list the registered methods")

    c = sub.add_parser("compare", help="every method on one scene, side by side, with time and SSIM")
    c.add_argument("--scene", default="marschner_lobb")
    c.add_argument("--size", type=int, default=None)
    c.add_argument("--width", type=int, default=256)
    c.add_argument("--out", default="out/compare")
    c.add_argument("--no-vtk", action="store_true", help="leave out the VTK peer")

    lec = sub.add_parser("lectures", help="run every lecture demo (from a checkout) and write its figures")
    lec.add_argument("--out", default="out/lectures")
    lec.add_argument("--quick", action="store_true", help="tiny volumes and images")

    b = sub.add_parser("bench", help="the benchmark sweep and its report")
    b.add_argument("--quick", action="store_true", help="tiny settings: under 5 minutes")
    b.add_argument("--out", default="out/bench")
    b.add_argument("--volume", default=None, help="also benchmark this volume file (.vti .nrrd .nii .mha)")
    return p


def main(argv=None) -> int:
    args = _parser().parse_args(argv)
    try:
        return _run(args)
    except ValueError as exc:
        print(f"dvr: error: {exc}", file=sys.stderr)
        return 2


def _run(args) -> int:
    import toolkit

    if args.command == "scenes":
        for name in toolkit.scenes.names():
            print(name)
        return 0
    if args.command == "methods":
        for name in toolkit.methods():
            print(name)
        return 0
    if args.command == "render":
        changes = {"compositing": args.compositing} if args.compositing else {}
        scene = toolkit.scenes.load(args.scene, size=args.size, width=args.width, azimuth=args.azimuth,
                                    elevation=args.elevation, fov=args.fov, **changes)
        res = toolkit.render(scene, args.method, **_parse_options(args.option))
        from .io import save_png
        save_png(res.image, args.out)
        print(f"{args.scene} / {args.method}: {res.stats.seconds:.3f} s, {res.stats.samples} samples, "
              f"stages {res.stats.stages or '-'} -> {args.out}")
        return 0
    if args.command == "compare":
        from .bench import compare
        compare(args.scene, size=args.size, width=args.width, out=args.out, vtk=not args.no_vtk)
        return 0
    if args.command == "lectures":
        import importlib.util
        from pathlib import Path
        script = Path(__file__).resolve().parent.parent / "lectures" / "run_all.py"
        if not script.exists():
            raise ValueError("the lectures live in the repository checkout (lectures/), not in the installed package")
        spec = importlib.util.spec_from_file_location("lectures_run_all", script)
        mod = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(mod)
        mod.run_all(args.out, quick=args.quick)
        return 0
    if args.command == "bench":
        from .bench import run_bench
        run_bench(quick=args.quick, out=args.out, volume=args.volume)
        return 0
    raise ValueError(f"unknown command {args.command!r}")


if __name__ == "__main__":
    sys.exit(main())
