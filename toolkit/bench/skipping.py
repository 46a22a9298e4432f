"""The empty-space-skipping study: per scene and method, each ``skipping`` structure's frame time
and samples against the brute-force run (skipping off), and the SSIM change.

The rows are the sweeps' own: a method's defaults and its ``knob="skipping"`` sweep rows (see
:mod:`.knob_study`). A structure that does not pay on a scene shows a time ratio above 1 — the
lecture's claim (slides 36–43) is that skipping cuts time, not only samples, so the table puts the
two ratios side by side. Where a method decided by itself to march without its structure (the
ray caster where half the cells or more are visible under the TF), its ``skipping_fallback``
counter says so and the study prints it.
"""
from __future__ import annotations

from .fmt import f4, f4_change, sig, table
from .knob_study import KnobStudy, paired

#: the structures in the order the study lists them (others after, by name)
ORDER = ("octree", "distance", "auto")


def structure(row):
    """The skipping structure a row asked for; None when off."""
    v = (row.get("resolved_options") or {}).get("skipping")
    return None if v in (None, "none") else str(v)


def _order(row):
    s = structure(row)
    return (0, "") if s is None else (1, ORDER.index(s) if s in ORDER else len(ORDER), s)


#: the study: off first, then :data:`ORDER`
STUDY = KnobStudy("skipping", "skipping", lambda r: structure(r) is None, _order)
#: the fields :func:`derive` adds to the study's rows
FIELDS = STUDY.fields


def derive(rows, scenes) -> None:
    """On each study's rows: ``skipping_baseline`` (the id of the run without skipping, else the
    defaults'), ``skipping_time`` and ``skipping_samples`` (frame time and samples over the
    baseline's) and ``skipping_ssim_change`` (SSIM minus the baseline's)."""
    STUDY.derive(rows, scenes)


def _used(row) -> str:
    c = row.get("counters") or {}
    if structure(row) is None:
        return "–"
    if c.get("skipping_fallback"):
        return "fell back to brute force"
    return "yes" if c.get("samples_skipped") else "no samples skipped"


def scene_section(rows, methods: list[str]) -> list[str]:
    """One scene's study: per method and structure, time and samples against brute force."""
    def cells(m, r):
        s = structure(r)
        return [m, ("off" if s is None else s) + (" (default)" if r.get("knob") == "default" else ""),
                sig(r["seconds"]), sig(r.get("skipping_time")) + "×", str(r.get("samples", "–")),
                sig(r.get("skipping_samples")) + "×" if r.get("skipping_samples") is not None else "–",
                _used(r), f4(r.get("ssim")), f4_change(r.get("skipping_ssim_change")), r["id"]]

    return STUDY.section(
        rows, methods, "Empty-space skipping: what it saves and costs", "(no skipping sweep on this scene)",
        "Each method's defaults with `skipping` changed; × off: frame time (the median of rounds timed "
        "interleaved with the run without skipping) or samples over the run without skipping; skipped: what the method did (fell back to brute force by itself, or whether samples were "
        "skipped); SSIM change: SSIM against the reference minus that run's.",
        ["method", "skipping", "frame (s)", "time × off", "samples", "samples × off", "skipped", "SSIM",
         "SSIM change", "row"], cells)


def summary_section(rows, scenes: list[str], methods: list[str]) -> list[str]:
    """``## Empty-space skipping``: per method and structure, the range over scenes of the time and
    samples ratios against brute force, and the scenes where it was slower."""
    lines = []
    ids = {r.get("id"): r for r in rows}
    for m in methods:
        by = {}
        for s in scenes:
            for r in STUDY.rows(rows, s, m):
                if structure(r) is not None and r.get("skipping_time") is not None:
                    by.setdefault(structure(r), []).append((s, r))
        for name in sorted(by, key=lambda n: (ORDER.index(n) if n in ORDER else len(ORDER), n)):
            got = by[name]
            t = [r["skipping_time"] for _, r in got]
            n = [r["skipping_samples"] for _, r in got if r.get("skipping_samples") is not None]
            slower = [f"{s} ({sig(r['skipping_time'])}×)" for s, r in got if clearly_slower(r, ids)]
            noise = [f"{s} ({sig(r['skipping_time'])}×)" for s, r in got if r["skipping_time"] > 1
                     and ids.get(r.get("skipping_baseline")) is not None and not clearly_slower(r, ids)]
            fell = [s for s, r in got if (r.get("counters") or {}).get("skipping_fallback")]
            lines.append([m, name, f"{sig(min(t))}–{sig(max(t))}×",
                          f"{sig(min(n))}–{sig(max(n))}×" if n else "–", ", ".join(slower) or "none",
                          ", ".join(noise) or "none", ", ".join(fell) or "none"])
    if not lines:
        return []
    out = ["## Empty-space skipping", "",
           "Per method and structure, over the scenes: frame time and samples against the same method without "
           "skipping (time × off below 1 means skipping paid). Each skipping configuration's frames are timed "
           "interleaved with frames without skipping, round by round, and time × off is the median of the rounds' "
           "ratios, so a machine that drifts over minutes slows both alike. Slower on: scenes where skipping was "
           "slower in every round; within the spread: a median above 1 with some round at or below 1 (this "
           "machine's noise, not a cost shown). Fell back: scenes where the method marched without the structure "
           "by itself (the same samples as off). Per scene in each scene's section.", ""]
    return out + table(["method", "skipping", "time × off", "samples × off", "slower on", "within the spread",
                        "fell back on"], lines) + [""]


def clearly_slower(row, ids: dict) -> bool:
    """Whether a skipping row was slower than its baseline in every round where the two were timed
    interleaved (:func:`.knob_study.paired`), else whether its fastest run was slower than its
    baseline's slowest (the runs' spreads do not overlap); ``ids``: rows by id. Falls back to the
    medians where a row has no spread."""
    base = ids.get(row.get("skipping_baseline")) if row.get("skipping_baseline") else None
    if base is None or row.get("skipping_time") is None:
        return False
    if paired(row, base):
        return row["paired_ratio_min"] > 1
    lo, hi = row.get("min", row.get("seconds")), base.get("max", base.get("seconds"))
    return lo is not None and hi is not None and lo > hi
