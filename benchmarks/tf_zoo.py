"""The transfer-function zoo, kind by kind and method by method: what each TF input costs.

Each TF kind of the lecture (slides 12–13, 17, 27–32) is rendered on its scene by every registered
method; a method that does not support the combination raises ``ValueError`` and is recorded as
"refused". For every kind and method the script prints (as a markdown table)

- the median frame time (``stats.seconds``: view-independent precomputation excluded) of ``--runs``
  renders after a warm-up render,
- that time relative to the plain 1-D TF on the same volume with the same method (the kind's
  "baseline": the same scene with only the TF, or for two-level the operator, made plain),
- SSIM against ``method="reference"`` (two-level: against raycast at step 0.1, the reference has no
  two-level operator; ``--quick``: the reference at step 0.5),

and writes ``<kind>.png`` into ``--out``: a row of the methods' images (one method: the bare image).

    python benchmarks/tf_zoo.py --quick                       # tiny volumes and images: a smoke run
    python benchmarks/tf_zoo.py                               # the full table (quiet machine!)
    python benchmarks/tf_zoo.py --methods raycast --width 192 --no-reference --runs 0 --out docs/tf  # docs
"""
from __future__ import annotations

import argparse
import dataclasses
import math
import statistics
import sys
from pathlib import Path
from typing import Callable

import torch

import toolkit
from toolkit.io import save_image_grid, save_png
from toolkit.methods import get as method_spec
from toolkit.metrics import ssim

METHOD_ORDER = ("raycast", "parc", "splat", "shearwarp", "reference")


@dataclasses.dataclass
class Case:
    """One TF kind on its scene: ``scene`` and the ``options`` that make the kind (e.g. the
    classification), and the plain 1-D ``baseline`` scene (and options) on the same volume."""
    kind: str
    scene: toolkit.Scene
    baseline: toolkit.Scene
    options: dict = dataclasses.field(default_factory=dict)
    baseline_options: dict = dataclasses.field(default_factory=dict)
    truth: tuple = ("reference", {})         # (method, options) of the image SSIM is scored against
    note: str = ""


KINDS: dict[str, tuple[str, Callable]] = {}


def kind(name: str, what: str):
    def deco(fn):
        KINDS[name] = (what, fn)
        return fn
    return deco


# -- the kinds -----------------------------------------------------------------------------------------
@kind("1d", "plain 1-D TF (value → RGBA), Marschner–Lobb, shaded")
def _plain(q, width):
    s = toolkit.scenes.load("marschner_lobb", size=24 if q else None, width=width)
    return Case("1d", s, s)


@kind("levoy_2d", "Levoy 2-D TF (value × |∇f|, slides 16–17), Marschner–Lobb, shaded")
def _levoy(q, width):
    s = toolkit.scenes.load("marschner_lobb", size=24 if q else None, width=width)
    tf = toolkit.TransferFunction2D([(0.5, 0.9, 0.8, 0.5, 0.6)], width=2.0 * s.volume.min_spacing)
    return Case("levoy_2d", s.replace(transfer=tf), s)


def _label_numbers_tf() -> toolkit.TransferFunction1D:
    """A plain 1-D TF over the frog's label numbers (the file's values): the labels' baseline."""
    return toolkit.TransferFunction1D.from_colormap("tab20", [(0.0, 0.0), (0.5, 0.0), (1.0, 0.3), (17.0, 0.3)],
                                                    range=(0.0, 17.0))


@kind("label", "label TF (segmentation, slide 27), frog")
def _label(q, width):
    s = toolkit.scenes.load("frog", size=32 if q else None, width=width)
    return Case("label", s, s.replace(transfer=_label_numbers_tf()))


@kind("curvature", "curvature TF (κ1, κ2 → shape index, slides 31–32), torus")
def _curvature(q, width):
    s = toolkit.scenes.load("torus_curvature", size=24 if q else None, width=width)
    return Case("curvature", s, s.replace(transfer=s.transfer.base))


@kind("curvature_ml", "curvature TF, Marschner–Lobb")
def _curvature_ml(q, width):
    s = toolkit.scenes.load("marschner_lobb_curvature", size=24 if q else None, width=width)
    return Case("curvature_ml", s, s.replace(transfer=s.transfer.base))


@kind("fuzzy", "fuzzy material-mixture TF (slide 29), MNI152 CSF / grey / white matter")
def _fuzzy(q, width):
    s = toolkit.scenes.load("mni_brain_fuzzy", size=32 if q else None, width=width)
    # the same materials as a plain 1-D table: what the exact mixture costs over a lookup
    xs = torch.linspace(0.0, 255.0, 129, dtype=torch.float64)
    plain = toolkit.TransferFunction1D(torch.cat([xs[:, None], s.transfer.classify(xs)], 1).tolist())
    return Case("fuzzy", s, s.replace(transfer=plain))


@kind("roi", "region of interest (position, slide 27), MNI152: a sphere in focus, the rest faded")
def _roi(q, width):
    s = toolkit.scenes.load("mni_brain", size=32 if q else None, width=width)
    lo, hi = s.volume.bounds
    # a sphere under the upper right of the cortex (as the default camera sees it), the rest at 5 %
    centre = (lo + 0.5 * (hi - lo) + torch.tensor([0.25, 0.1, 0.3], dtype=lo.dtype) * (hi - lo)).tolist()
    radius = 0.3 * float((hi - lo).min())
    roi = toolkit.RegionOfInterest(s.transfer, sphere=(centre, radius), outside=0.05, falloff=0.15 * radius)
    return Case("roi", s.replace(transfer=roi), s)


@kind("style", "style TF (lit-sphere per label, slide 13), frog")
def _style(q, width):
    s = toolkit.scenes.load("frog_styles", size=32 if q else None, width=width)
    return Case("style", s, s.replace(transfer=s.transfer.opacity))


@kind("two_level", "two-level rendering (an operator per tissue, slide 12), frog")
def _two_level(q, width):
    s = toolkit.scenes.load("frog_two_level", size=32 if q else None, width=width)
    return Case("two_level", s, s.replace(compositing="alpha"), truth=("raycast", {"step": 0.1}),
                note="SSIM vs raycast at step 0.1 (the reference has no two-level operator)")


@kind("preintegrated", "pre-integrated classification at step 2 (Engel et al. 2001), Marschner–Lobb, unshaded")
def _preintegrated(q, width):
    s = toolkit.scenes.load("marschner_lobb", size=24 if q else None, width=width, shading=None)
    return Case("preintegrated", s, s, options={"classification": "preintegrated", "step": 2.0},
                baseline_options={"step": 2.0}, note="baseline: post-classification at the same step 2")


# -- running -------------------------------------------------------------------------------------------
def _options_for(method: str, options: dict) -> dict | str:
    """The options a method knows; a string (why) when it lacks a defining one (classification)."""
    known = {f.name for f in dataclasses.fields(method_spec(method).options)}
    if "classification" in options and "classification" not in known:
        return f"{method} has no classification option"
    return {k: v for k, v in options.items() if k in known}


def _timed(scene, method: str, options: dict, runs: int):
    """Warm-up render, then ``runs`` timed renders: ``(last result, median seconds)``; raises
    ValueError where the method refuses the scene."""
    res = toolkit.render(scene, method, **options)
    times = []
    for _ in range(runs):
        res = toolkit.render(scene, method, **options)
        times.append(res.stats.seconds)
    return res, statistics.median(times) if times else res.stats.seconds


def _attempt(scene, method, options, runs):
    """``(result or None, seconds or None, status)``: status "ok", "refused: ..." or "failed: ..."."""
    opts = _options_for(method, options)
    if isinstance(opts, str):
        return None, None, f"refused: {opts}"
    try:
        res, sec = _timed(scene, method, opts, runs)
        return res, sec, "ok"
    except ValueError as exc:
        return None, None, f"refused: {exc}"
    except Exception as exc:  # a method's bug: record it and go on with the others
        return None, None, f"failed: {type(exc).__name__}: {exc}"


def _placeholder(h: int, w: int) -> torch.Tensor:
    """A light-grey tile with a dark cross for a method that refused."""
    img = torch.full((h, w, 3), 0.85)
    i = torch.arange(min(h, w))
    img[(i * h) // min(h, w), (i * w) // min(h, w)] = 0.4
    img[(i * h) // min(h, w), w - 1 - (i * w) // min(h, w)] = 0.4
    return img


def run_case(case: Case, methods: list[str], *, runs: int, reference: bool,
             reference_step: float | None = None) -> tuple[list[dict], list]:
    """Render ``case`` with ``methods``: rows (one per method) and ``(method, image)`` tiles.

    The reference gets its kind's scene with its own defaults (it is the exact integral, so
    kind-specific knobs such as the classification do not apply) and is timed by one render
    without warm-up (it is slow on purpose), as is its baseline. ``reference_step`` overrides its
    step (None: its default, 0.1)."""
    ref_opts = {} if reference_step is None else {"step": reference_step}
    truth = None
    if reference:
        tm, to = case.truth
        truth = toolkit.render(case.scene, tm, **(ref_opts if tm == "reference" else to))
    rows, tiles = [], []
    for m in methods:
        oracle = m == "reference"
        opts, base_opts = (ref_opts, ref_opts) if oracle else (case.options, case.baseline_options)
        n = 0 if oracle else runs
        if oracle and truth is not None and case.truth[0] == "reference":
            res, sec, status = truth, truth.stats.seconds, "ok"   # the SSIM basis is its one render
        else:
            res, sec, status = _attempt(case.scene, m, opts, n)
        base_sec = None
        if sec is not None:
            same = case.baseline is case.scene and base_opts == opts
            base_sec = sec if same else _attempt(case.baseline, m, base_opts, n)[1]
        score = ssim(res.image, truth.image) if res is not None and truth is not None else None
        rows.append({"kind": case.kind, "scene": case.scene.name, "method": m, "seconds": sec,
                     "relative": sec / base_sec if sec is not None and base_sec else None,
                     "ssim": score, "status": status, "stages": None if res is None else list(res.stats.stages),
                     "runs": n})
        cam = case.scene.camera
        tiles.append((m, res.image if res is not None else _placeholder(cam.height, cam.width)))
    if case.kind == "preintegrated" and truth is not None:  # what the table buys at this step
        base, _, _ = _attempt(case.baseline, "raycast", case.baseline_options, 0)
        if base is not None:
            case.note += f"; raycast post-classified at step 2: SSIM {ssim(base.image, truth.image):.3f}"
    return rows, tiles


def _fmt(x, spec):
    return "–" if x is None or (isinstance(x, float) and not math.isfinite(x)) else format(x, spec)


def markdown(rows: list[dict], notes: dict[str, str]) -> str:
    lines = ["| TF kind | scene | method | median frame (s) | × plain 1-D | SSIM vs ref | stages / status |",
             "|---|---|---|---:|---:|---:|---|"]
    for r in rows:
        status = r["status"]
        if status == "ok":
            status = ", ".join(r["stages"] or []) or "–"
            if r["runs"] == 0:
                status += " (1 run, no warm-up)"
        else:
            status = status.replace("|", "/").splitlines()[0][:160]
        lines.append(f"| {r['kind']} | {r['scene']} | {r['method']} | {_fmt(r['seconds'], '.3f')} | "
                     f"{_fmt(r['relative'], '.2f')} | {_fmt(r['ssim'], '.3f')} | {status} |")
    text = "\n".join(lines)
    extra = [f"- {k}: {v.lstrip('; ')}" for k, v in notes.items() if v]
    return text + ("\n\n" + "\n".join(extra) if extra else "")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="tiny volumes and images, one timed run: a smoke run")
    ap.add_argument("--out", default="docs/tf", help="folder for the <kind>.png images (default docs/tf)")
    ap.add_argument("--methods", default=None,
                    help=f"comma-separated methods (default: all registered, in the order {', '.join(METHOD_ORDER)})")
    ap.add_argument("--kinds", default=None, help=f"comma-separated TF kinds (default: all: {', '.join(KINDS)})")
    ap.add_argument("--width", type=int, default=None, help="image width and height (default 128; --quick 32)")
    ap.add_argument("--runs", type=int, default=None, help="timed runs after the warm-up (default 3; --quick 1)")
    ap.add_argument("--threads", type=int, default=2, help="torch threads (default 2)")
    ap.add_argument("--no-reference", action="store_true", help="skip the reference renders (no SSIM)")
    args = ap.parse_args(argv)

    torch.set_num_threads(args.threads)
    registered = toolkit.methods()
    methods = [m for m in METHOD_ORDER if m in registered] + [m for m in registered if m not in METHOD_ORDER]
    if args.methods:
        methods = [m.strip() for m in args.methods.split(",") if m.strip()]
        unknown = [m for m in methods if m not in registered]
        if unknown:
            ap.error(f"unknown method(s) {', '.join(unknown)}; registered: {', '.join(registered)}")
    kinds = list(KINDS) if not args.kinds else [k.strip() for k in args.kinds.split(",") if k.strip()]
    bad = [k for k in kinds if k not in KINDS]
    if bad:
        ap.error(f"unknown kind(s) {', '.join(bad)}; known: {', '.join(KINDS)}")
    width = args.width or (32 if args.quick else 128)
    runs = args.runs if args.runs is not None else (1 if args.quick else 3)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)

    from toolkit.bench import machine_info

    info = machine_info()
    print(f"# TF zoo: {'quick, ' if args.quick else ''}{width}x{width} px, {runs} timed run(s) after a warm-up, "
          f"{torch.get_num_threads()} threads; {info.get('cpu', '')}, torch {torch.__version__}\n")
    rows, notes = [], {}
    for k in kinds:
        what, build = KINDS[k]
        try:
            case = build(args.quick, width)
        except ValueError as exc:  # the scene's data is not installed (e.g. nilearn for the MNI152 template)
            print(f"skipped {k}: {exc}", file=sys.stderr)
            notes[k] = f"skipped: {exc}"
            continue
        print(f"{k}: {what} ...", file=sys.stderr, flush=True)
        # --quick: the oracle at step 0.5 (its default 0.1 with the analytic field's Hessian takes a minute)
        case_rows, tiles = run_case(case, methods, runs=runs, reference=not args.no_reference,
                                    reference_step=0.5 if args.quick else None)
        rows += case_rows
        notes[k] = case.note
        if len(tiles) == 1:
            save_png(tiles[0][1], out / f"{k}.png")
        else:
            titles = [f"{m} {_fmt(r['seconds'], '.2f')}s" if r["seconds"] is not None else f"{m} refused"
                      for (m, _), r in zip(tiles, case_rows)]
            save_image_grid([t for _, t in tiles], out / f"{k}.png", columns=len(tiles), titles=titles)
    print(markdown(rows, notes))
    print(f"\nimages: {out}/<kind>.png", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
