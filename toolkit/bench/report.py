"""``report.md``, written from the rows alone (regenerate it with
``write_report(load_rows(out / "results.jsonl"), out)``): the headline, then per scene time against
quality, every method's defaults, the sweeps, what early termination and empty-space skipping save
and cost, what each effect costs and the scaling."""
from __future__ import annotations

from pathlib import Path

from .derive import ok
from .figures import pareto_plot, scaling_plot
from .fmt import f1, f2, f4, safe, sig, table
from . import skipping, termination
from .sweeps import SSIM_TARGETS, VTK_METHOD

EFFECT_NAMES = {"shading": ("Blinn-Phong shading", "no shading", "Blinn-Phong"),
                "gradient_opacity": ("gradient-modulated opacity", "1D TF (value)",
                                     "2D TF (value, gradient magnitude)"),
                "classification": ("pre-classification", "post", "pre")}


def method_order(rows) -> list[str]:
    """Methods in the rows, in registry order, VTK last."""
    names = set(r["method"] for r in rows if r.get("method") and r["method"] != "reference")
    try:
        from .. import methods as registry
        order = [m for m in registry.names() if m in names]
    except Exception:  # the report is also written where the package's methods differ
        order = []
    order += sorted(names - set(order) - {VTK_METHOD})
    return order + ([VTK_METHOD] if VTK_METHOD in names else [])


def _vs_vtk(r) -> str:
    return sig(r.get("vs_vtk")) + ("×" if r.get("vs_vtk") else "")


def _headline_targets(rows, scenes) -> list[list]:
    """Per scene and SSIM target: the fastest configuration reaching it (or the closest)."""
    lines = []
    for s in scenes:
        mine = [r for r in rows if r.get("scene") == s]
        ref = next((r for r in mine if r["kind"] == "reference" and ok(r)), None)
        if ref is None:
            continue
        cands = [r for r in mine if r["kind"] == "sweep" and ok(r) and r.get("ssim") is not None
                 and r["method"] != VTK_METHOD]
        shape = "×".join(map(str, ref["shape"])) + f" → {ref['width']}×{ref['height']}"
        for t in SSIM_TARGETS:
            reached = [r for r in cands if r["ssim"] >= t]
            if reached:
                b = min(reached, key=lambda r: (r["seconds"], -r["ssim"]))
                lines.append([s, shape, f"SSIM ≥ {t}", b["method"], b["config"], sig(b["seconds"]), f4(b["ssim"]),
                              _vs_vtk(b), b["id"]])
            elif cands:
                b = max(cands, key=lambda r: r["ssim"])
                lines.append([s, shape, f"SSIM ≥ {t}", "not reached; closest:", f"{b['method']}, {b['config']}",
                              sig(b["seconds"]), f4(b["ssim"]), _vs_vtk(b), b["id"]])
    return lines


def _default(rows, s, m):
    return next((r for r in rows if r.get("scene") == s and r["kind"] == "sweep" and r["method"] == m
                 and r.get("knob") == "default" and ok(r)), None)


def headline(rows: list[dict], scenes: list[str], methods: list[str]) -> list[str]:
    lines = []
    targets = _headline_targets(rows, scenes)
    if targets:
        lines += ["Fastest configuration of any method reaching each SSIM target against the reference "
                  "(× VTK: its frame time over VTK's fixed-point caster with its default sample distance, "
                  "same scene, same run):", ""]
        lines += table(["scene", "volume → image", "target", "fastest method", "configuration", "frame (s)",
                        "SSIM", "× VTK", "row"], targets)
    own = [m for m in methods if m != VTK_METHOD]
    rel = []
    for s in scenes:
        v = _default(rows, s, VTK_METHOD)
        if v is None:
            continue
        cells = [s, f"{sig(v['seconds'])} ({v['id']})", f4(v.get("ssim"))]
        for m in own:
            d = _default(rows, s, m)
            cells.append(f"{sig(d.get('vs_vtk'))}× ({d['id']})" if d and d.get("vs_vtk") else "–")
        rel.append(cells)
    if rel:
        lines += ["", "Each method's frame time with its default options relative to VTK's fixed-point caster "
                      "(default sample distance) in the same run:", ""]
        lines += table(["scene", "VTK frame (s)", "VTK SSIM"] + [f"{m} × VTK" for m in own], rel)
    return lines


def _run_cells(r, vs_key: str) -> list:
    samples = "–" if r.get("method") == VTK_METHOD else str(r.get("samples", "–"))  # VTK does not count
    return [sig(r["seconds"]), f"{sig(r['min'])}–{sig(r['max'])}", sig(r.get("precompute_seconds")),
            samples, f4(r.get("ssim")), f1(r.get("psnr")),
            (sig(r.get(vs_key)) + "×") if r.get(vs_key) is not None else "–"]


def write_report(rows: list[dict], out) -> list[str]:
    """Write ``report.md`` (and its plots) to ``out`` from ``rows`` alone (as :func:`derive` left
    them); the PNG grids written during the run are linked when present. Returns the headline lines."""
    out_dir = Path(out)
    out_dir.mkdir(parents=True, exist_ok=True)
    runs = [r for r in rows if r.get("kind") not in ("total",)]
    total = [r for r in rows if r.get("kind") == "total"]
    scenes = list(dict.fromkeys(r["scene"] for r in runs if r.get("scene") and r["kind"] != "skipped"))
    methods = method_order(runs)
    m0 = (total or runs or [{}])[0]
    lines = ["# Volume rendering benchmark: every method, its accuracy knobs, and what they cost", ""]
    if m0:
        run_desc = f"`dvr bench{' --quick' if m0.get('run') == 'quick' else ''}`"
        lines += [f"Measured on **{m0.get('cpu')}** ({m0.get('cores')} cores; {m0.get('threads')} torch threads), "
                  f"torch {m0.get('torch')}, Python {m0.get('python')}, {m0.get('platform')}, "
                  f"allocator {m0.get('allocator', 'default')} (`toolkit.tune_allocator`); "
                  f"{run_desc}" + (f", {sig(total[0]['seconds'])} s in all ({total[0]['id']})." if total else "."),
                  ""]
    lines += ["Protocol: per configuration, one warm-up render (view-independent precomputation such as "
              "gradients, classified volumes or footprint tables is built there and reported apart), then "
              "the median frame time of the timed runs (spread: fastest–slowest). Quality: SSIM and PSNR "
              "against the float64 reference renderer (tiny steps, the analytic field where the scene "
              "has one). Every number below is a field of the row of `results.jsonl` named beside it.", ""]
    lines += ["## Headline", ""]
    head = headline(runs, scenes, methods)
    lines += head or ["(no scene could be scored)"]
    skipped = [r for r in runs if r["kind"] == "skipped"]
    if skipped:
        lines += [""] + [f"- Not benchmarked: **{r['scene']}**: {r.get('reason')}" for r in skipped]
    lines += [""] + termination.defaults_section(runs, methods)
    lines += skipping.summary_section(runs, scenes, methods)
    lines += ["## Contents", ""] + [f"- [{s}](#{s.lower()})" for s in scenes] + [""]
    for s in scenes:
        lines += scene_section(out_dir, s, [r for r in runs if r.get("scene") == s], methods)
    (out_dir / "report.md").write_text("\n".join(lines) + "\n")
    return head


def scene_section(out_dir: Path, s: str, rows: list[dict], methods: list[str]) -> list[str]:
    """One scene's part of the report (plots written to ``out_dir``)."""
    return ([f"## {s}", ""] + _intro(rows) + _quality(out_dir, s, rows, methods) + _defaults(out_dir, s, rows, methods)
            + _sweeps(out_dir, s, rows, methods) + termination.scene_section(rows, methods)
            + skipping.scene_section(rows, methods) + _effects(rows) + _scaling(out_dir, s, rows, methods))


def _intro(rows) -> list[str]:
    r = next((r for r in rows if r["kind"] == "reference"), None)
    if r is None:
        return []
    shape = "×".join(map(str, r["shape"]))
    if r.get("resampled_from"):
        shape += f" (resampled from the file's {'×'.join(map(str, r['resampled_from']))}, block means)"
    desc = (f"Volume {shape}, image {r['width']}×{r['height']}, "
            f"{r['compositing']} compositing{', Blinn-Phong shading' if r.get('shading') else ''}, "
            f"{r['transfer']}. ")
    if ok(r):
        desc += f"Reference: {r['config']}, {sig(r['seconds'])} s, {r['samples']} samples ({r['id']})."
        estimate = (r.get("counters") or {}).get("error_estimate")
        if estimate is not None:  # how far the oracle itself is from the converged integral
            desc += f" The reference's own error estimate (against the converged integral): {sig(estimate)}."
    else:
        desc += f"No reference ({r.get('reason')}): quality is not scored."
    return [desc, ""]


def _quality(out_dir, s, rows, methods) -> list[str]:
    L = ["### Time against quality", ""]
    plot = pareto_plot(out_dir, s, rows, methods, SSIM_TARGETS)
    if not plot:
        return L + ["(no configuration could be scored)", ""]
    L += [f"![{s}: frame time against SSIM, every configuration, Pareto front]({plot})", ""]
    front = sorted((r for r in rows if r["kind"] == "sweep" and r.get("pareto")), key=lambda r: r["seconds"])
    L += ["Pareto front (no other configuration is both faster and closer to the reference):", ""]
    L += table(["method", "configuration", "frame (s)", "SSIM", "PSNR (dB)", "row"],
               [[r["method"], r["config"], sig(r["seconds"]), f4(r["ssim"]), f1(r.get("psnr")), r["id"]]
                for r in front])
    return L + [""]


def _defaults(out_dir, s, rows, methods) -> list[str]:
    L = ["### Every method with its default options", ""]
    grid = f"{safe(s)}_grid.png"
    if (out_dir / grid).exists():
        L += [f"![{s}: each method with its defaults, the reference, and error maps]({grid})", "",
              "Top: images; bottom: per-pixel largest channel error against the reference (magma: black is "
              "none, yellow a tenth of the range or more; the same scale in the sweeps' sheets); under the "
              "reference its opacity; a method that cannot render the scene says why in its place.", ""]
    dft = [r for r in rows if r["kind"] == "sweep" and r.get("knob") == "default"]
    lines = [[r["method"], r["config"]] + (_run_cells(r, "vs_vtk") + [", ".join(r.get("stages") or []) or "–"]
                                           if ok(r) else ["not supported: " + str(r.get("reason"))] + [""] * 7)
             + [r["id"]] for r in sorted(dft, key=lambda r: methods.index(r["method"]))]
    return L + table(["method", "configuration", "frame (s)", "spread (s)", "precompute (s)", "samples", "SSIM",
                      "PSNR (dB)", "× VTK", "stages", "row"], lines) + [""]


def _sweeps(out_dir, s, rows, methods) -> list[str]:
    L = ["### Sweeps, one knob at a time", ""]
    sweep = [r for r in rows if r["kind"] == "sweep"]
    for m in methods:
        mine = [r for r in sweep if r["method"] == m]
        if not mine:
            continue
        L += [f"#### {m}", ""]
        sheet = f"{safe(s)}_{safe(m)}_sweep.png"
        if (out_dir / sheet).exists():
            L += [f"![{s} / {m}: every configuration and its error map, titled by row]({sheet})", ""]
        good = [r for r in mine if ok(r)]
        if good:
            L += table(["knob", "configuration", "frame (s)", "spread (s)", "precompute (s)", "samples", "SSIM",
                        "PSNR (dB)", "× defaults", "row"],
                       [[r["knob"], r["config"]] + _run_cells(r, "vs_default") + [r["id"]] for r in good])
        bad = [r for r in mine if not ok(r)]
        if bad:
            L += ["", "Not supported here:", ""] + [f"- `{r['config']}` ({r['id']}): {r.get('reason')}" for r in bad]
        L += [""]
    return L


def _classification_name(x) -> str:
    c = (x.get("resolved_options") or {}).get("classification")
    return x["config"] if x["knob"] == "classification" else f"{x['config']} ({c})"


def _effect_lines(rows) -> list[list]:
    eff = []
    by_id = {r["id"]: r for r in rows}
    for r in rows:
        if r["kind"] == "effect" and ok(r) and r.get("pair") in by_id:
            p = by_id[r["pair"]]
            title, off, on = EFFECT_NAMES.get(r["effect"], (r["effect"], "without", "with"))
            with_, without = (r, p) if r["variant"] == "with" else (p, r)
            eff.append([title, r["method"], off, sig(without["seconds"]), on, sig(with_["seconds"]),
                        sig(r.get("cost")) + "×", ", ".join(with_.get("stages") or []) or "–",
                        f"{without['id']}, {with_['id']}"])
    for r in rows:
        if (r["kind"] == "sweep" and r.get("knob") == "classification" and ok(r) and r.get("pair") in by_id
                and r.get("cost") is not None):
            d = by_id[r["pair"]]
            post_is_row = (r.get("resolved_options") or {}).get("classification") == "post"
            with_, without = (d, r) if post_is_row else (r, d)
            eff.append([EFFECT_NAMES["classification"][0], r["method"], _classification_name(without),
                        sig(without["seconds"]), _classification_name(with_), sig(with_["seconds"]),
                        sig(r["cost"]) + "×", ", ".join(with_.get("stages") or []) or "–",
                        f"{without['id']}, {with_['id']}"])
    return eff


def _effects(rows) -> list[str]:
    L = ["### What each effect costs", ""]
    eff = _effect_lines(rows)
    if eff:
        L += ["Default options; the scene with and without the effect (pre-classification: the same scene "
              "with the method's classification knob). Effect scenes differ from the reference's, so only "
              "their time is reported.", ""]
        L += table(["effect", "method", "without", "frame (s)", "with", "frame (s)", "with / without",
                    "stages with", "rows"], eff)
    else:
        L += ["(no effect measured for this scene)"]
    bad = [r for r in rows if r["kind"] == "effect" and not ok(r)]
    if bad:
        L += ["", "Not supported:", ""] + [
            f"- {EFFECT_NAMES.get(r.get('effect'), (r.get('effect'),))[0]}, {r['method']} ({r['id']}): "
            f"{r.get('reason')}" for r in bad]
    return L + [""]


def _scaling(out_dir, s, rows, methods) -> list[str]:
    L = ["### Scaling with volume and image size", ""]
    fits = [r for r in rows if r["kind"] == "fit"]
    plot = scaling_plot(out_dir, s, fits, methods)
    if plot:
        L += [f"![{s}: frame time against volume and image size, log-log fits]({plot})", "",
              "Default options; exponent p of the least-squares fit of log time on log size "
              "(time ∝ n^p for an n³ volume at the sweep's image size, ∝ w^p for a w² image at the sweep's "
              "volume size).", ""]
        L += table(["method", "axis", "sizes", "frame (s)", "exponent", "rows"],
                   [[f["method"], f["axis"], ", ".join(sig(p[0]) for p in f["points"]),
                     ", ".join(sig(p[1]) for p in f["points"]), f2(f["exponent"]), ", ".join(f["rows"])]
                    for f in sorted(fits, key=lambda f: (f["axis"], methods.index(f["method"])
                                                         if f["method"] in methods else 99))])
    else:
        L += ["(no scaling series measured for this scene)"]
    bad = [r for r in rows if r["kind"] == "scaling" and not ok(r)]
    if bad:
        L += ["", "Not run:", ""] + [f"- {r['method']} at size {r.get('size')}, width {r.get('width')} "
                                     f"({r['id']}): {r.get('reason')}" for r in bad]
    return L + [""]
