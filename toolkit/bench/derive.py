"""Derived fields: a pure function of the measured rows (times relative to the defaults and to VTK,
the Pareto front, what each effect costs, what each early-termination threshold saves and costs,
the scaling exponents), so the report can be rebuilt from
``results.jsonl`` alone."""
from __future__ import annotations

import math

from .store import jsonable
from .sweeps import VTK_METHOD


def ok(row) -> bool:
    """A run that rendered and was timed."""
    return bool(row.get("supported")) and row.get("seconds") is not None


def fit_power(xs, ys) -> tuple[float, float]:
    """Least squares on ``log y = p log x + c``: ``(p, c)``."""
    lx = [math.log(x) for x in xs]
    ly = [math.log(y) for y in ys]
    mx, my = sum(lx) / len(lx), sum(ly) / len(ly)
    sxx = sum((a - mx) ** 2 for a in lx)
    p = sum((a - mx) * (b - my) for a, b in zip(lx, ly)) / sxx
    return p, my - p * mx


def _edge(row) -> float:
    """The volume's equivalent edge ``(D·H·W)^(1/3)`` (its size for cubes)."""
    d, h, w = row["shape"]
    return float(d * h * w) ** (1.0 / 3.0)


def _ratios(rows, defaults) -> None:
    """``vs_default`` and ``vs_vtk`` on the sweep rows."""
    for r in rows:
        if r["kind"] != "sweep" or not ok(r):
            continue
        d = defaults.get((r["scene"], r["method"]))
        if d is not None and d["seconds"] > 0:
            r["vs_default"] = r["seconds"] / d["seconds"]
        v = defaults.get((r["scene"], VTK_METHOD))
        if v is not None and v["seconds"] > 0:
            r["vs_vtk"] = r["seconds"] / v["seconds"]


def _pareto(rows, scenes) -> None:
    """``pareto``: no other configuration of the scene is both faster and closer to the reference."""
    for s in scenes:
        pts = sorted((r for r in rows if r["scene"] == s and r["kind"] == "sweep" and ok(r)
                      and r.get("ssim") is not None), key=lambda r: (r["seconds"], -r["ssim"]))
        best = -math.inf
        for r in pts:
            if r["ssim"] > best:
                r["pareto"] = True
                best = r["ssim"]


def _costs(rows, defaults) -> None:
    """``cost`` (time with the effect over time without) on effect rows and on the classification
    sweep rows that pair pre- with post-classification (``pair``: the defaults' row)."""
    by_id = {r["id"]: r for r in rows}
    for r in rows:
        if r["kind"] == "effect" and ok(r) and r.get("pair") in by_id:
            p = by_id[r["pair"]]
            with_, without = (r, p) if r.get("variant") == "with" else (p, r)
            if without["seconds"] > 0:
                r["cost"] = with_["seconds"] / without["seconds"]
    for r in rows:
        d = defaults.get((r.get("scene"), r.get("method")))
        if r["kind"] != "sweep" or r.get("knob") != "classification" or not ok(r) or d is None:
            continue
        mine = (r.get("resolved_options") or {}).get("classification")
        theirs = (d.get("resolved_options") or {}).get("classification")
        if mine == theirs or "post" not in (mine, theirs):
            continue
        with_, without = (d, r) if mine == "post" else (r, d)
        r["pair"] = d["id"]
        if without["seconds"] > 0:
            r["cost"] = with_["seconds"] / without["seconds"]


def _fits(rows, scenes, defaults, next_id: int) -> list[dict]:
    """One ``kind="fit"`` row per scene, method and scaling axis with two or more sizes."""
    fits = []
    for s in scenes:
        for m in dict.fromkeys(r["method"] for r in rows if r["scene"] == s and r["kind"] == "scaling"):
            d = defaults.get((s, m))
            for axis in ("volume", "image"):
                series = [r for r in rows if r["scene"] == s and r["method"] == m and r["kind"] == "scaling"
                          and r.get("axis") == axis and ok(r)] + ([d] if d is not None else [])
                points: dict[float, dict] = {}
                for r in series:
                    x = _edge(r) if axis == "volume" else float(r["width"])
                    points.setdefault(round(x, 6), r)
                pts = sorted(points.items())
                if len(pts) < 2 or any(r["seconds"] <= 0 for _, r in pts):
                    continue
                p, c = fit_power([x for x, _ in pts], [r["seconds"] for _, r in pts])
                fits.append({"id": f"r{next_id + len(fits)}", "kind": "fit", "scene": s, "method": m,
                             "axis": axis, "exponent": p, "log_intercept": c,
                             "points": [[x, r["seconds"]] for x, r in pts], "rows": [r["id"] for _, r in pts],
                             "model": ("seconds = exp(log_intercept) * n**exponent, n = (D*H*W)**(1/3)"
                                       if axis == "volume" else "seconds = exp(log_intercept) * width**exponent"),
                             "supported": True})
    return [jsonable(f) for f in fits]


def derive(rows: list[dict]) -> list[dict]:
    """Add the derived fields (``vs_default``, ``vs_vtk``, ``pareto``, ``cost``, the early-termination
    study's ``termination_*``, the skipping study's ``skipping_*``) to the measured rows
    and append one ``kind="fit"`` row per scene, method and scaling axis (old derived rows are
    replaced, so this is idempotent; a ``kind="total"`` row stays last). Returns the new list."""
    from . import skipping, termination  # (they read ok() from here)

    totals = [dict(r) for r in rows if r.get("kind") == "total"]
    rows = [dict(r) for r in rows if r.get("kind") not in ("fit", "total")]
    for r in rows:
        for k in ("vs_default", "vs_vtk", "pareto", "cost") + termination.FIELDS + skipping.FIELDS:
            r.pop(k, None)
        if r.get("kind") == "sweep":
            r.pop("pair", None)
    defaults = {(r["scene"], r["method"]): r for r in rows
                if r["kind"] == "sweep" and r.get("knob") == "default" and ok(r)}
    next_id = 1 + max((int(r["id"][1:]) for r in rows), default=0)
    scenes = list(dict.fromkeys(r["scene"] for r in rows if r.get("scene")))
    _ratios(rows, defaults)
    _pareto(rows, scenes)
    _costs(rows, defaults)
    termination.derive(rows, scenes)
    skipping.derive(rows, scenes)
    return rows + _fits(rows, scenes, defaults, next_id) + totals
