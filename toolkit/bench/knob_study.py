"""What one knob saves and costs: a method's defaults beside its one-knob sweep rows of that knob,
each as frame time and samples over a baseline run, and the SSIM change against it.

The rows are the sweeps' own (``knob="default"`` and ``knob=<the option>`` rows, declared on the
method's :class:`toolkit.methods.MethodSpec`), so the study costs no extra renders. The baseline is
the row with the knob off (:attr:`KnobStudy.is_off`), else the defaults'. The early-termination and
the empty-space-skipping studies (:mod:`.termination`, :mod:`.skipping`) are two instances.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable


@dataclass(frozen=True)
class KnobStudy:
    """knob: the option studied. prefix: the derived fields' prefix (``<prefix>_baseline``,
    ``_time``, ``_samples``, ``_ssim_change``). is_off: whether a row ran with the knob off.
    order: the sort key of a study's rows (the off row first)."""
    knob: str
    prefix: str
    is_off: Callable[[dict], bool]
    order: Callable[[dict], object]

    @property
    def fields(self) -> tuple[str, ...]:
        return tuple(f"{self.prefix}_{k}" for k in ("baseline", "time", "samples", "ssim_change"))

    def value(self, row):
        """The knob's value a row ran with (its ``resolved_options``)."""
        return (row.get("resolved_options") or {}).get(self.knob)

    def rows(self, rows, scene: str, method: str) -> list[dict]:
        """A method's study on a scene: its defaults' row and its sweep rows of the knob that ran,
        in :attr:`order`."""
        from .derive import ok

        mine = [r for r in rows if r.get("scene") == scene and r["kind"] == "sweep" and r["method"] == method
                and r.get("knob") in ("default", self.knob) and ok(r)]
        return sorted(mine, key=self.order)

    def methods(self, rows, scene: str) -> list[str]:
        """The methods with sweep rows of the knob on ``scene`` that ran."""
        from .derive import ok

        return list(dict.fromkeys(r["method"] for r in rows if r.get("scene") == scene and r["kind"] == "sweep"
                                  and r.get("knob") == self.knob and ok(r)))

    def section(self, rows, methods: list[str], title: str, absent: str, intro: str,
                header: list[str], cells) -> list[str]:
        """One scene's study as report lines: ``### title``, then ``intro`` and a table of
        ``cells(method, row)`` per study row of each method in ``methods`` (``absent`` where no
        method has the knob's sweep on this scene)."""
        from .fmt import table

        scene = next((r["scene"] for r in rows if r.get("scene")), None)
        names = [m for m in methods if m in self.methods(rows, scene)]
        L = [f"### {title}", ""]
        if not names:
            return L + [absent, ""]
        lines = [cells(m, r) for m in names for r in self.rows(rows, scene, m)]
        return L + [intro, ""] + table(header, lines) + [""]

    def derive(self, rows, scenes) -> None:
        """On each study's rows: the baseline's id, frame time and samples over the baseline's, and
        SSIM minus the baseline's (fields named by :attr:`fields`). The time ratio is the median of
        the rounds' ratios where the row was timed interleaved with that baseline (:func:`paired`),
        else the ratio of the two rows' medians."""
        base_k, time_k, samples_k, ssim_k = self.fields
        for s in scenes:
            for m in self.methods(rows, s):
                study = self.rows(rows, s, m)
                base = next((r for r in study if self.is_off(r)),
                            next((r for r in study if r.get("knob") == "default"), None))
                if base is None:
                    continue
                for r in study:
                    r[base_k] = base["id"]
                    if paired(r, base):
                        r[time_k] = r["paired_ratio"]
                    elif base["seconds"] > 0:
                        r[time_k] = r["seconds"] / base["seconds"]
                    if r.get("samples") and base.get("samples"):
                        r[samples_k] = r["samples"] / base["samples"]
                    if r.get("ssim") is not None and base.get("ssim") is not None:
                        r[ssim_k] = r["ssim"] - base["ssim"]


def paired(row, base) -> bool:
    """Whether ``row`` was timed interleaved with ``base``'s configuration (the runner's
    ``paired_*`` fields, :func:`toolkit.bench.timing.paired_runs`)."""
    return row.get("paired_ratio") is not None and row.get("paired_baseline") == base.get("id")
