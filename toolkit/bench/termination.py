"""The early-termination study: each method's default threshold beside VTK's, and what each
threshold saves (frame time, samples) and costs (SSIM against the reference) on every scene.

The rows are the sweeps' own: a method's defaults and its ``knob="early_termination"`` sweep rows
(declared on its :class:`toolkit.methods.MethodSpec`, the defaults but for the threshold).
:func:`derive` adds the ratios to them, so the report's numbers are fields of rows.

VTK's fixed-point caster (:data:`VTK_EARLY_TERMINATION`) always terminates: its composite loops end
a ray once the remaining transparency, kept in 15-bit fixed point (``VTKKW_FP_SHIFT`` 15, 1.0 =
``0x7fff``, ``vtkFixedPointVolumeRayCastMapper.h``), falls below ``0xff``
(``VTKKWRCHelper_CompositeColorAndCheckEarlyTermination`` in ``vtkFixedPointVolumeRayCastHelper.h``):
an opacity threshold of ``1 - 255/32767`` ≈ 0.9922, with no option to change it.
"""
from __future__ import annotations

from .fmt import f4, f4_change, sig, table
from .knob_study import KnobStudy
from .sweeps import VTK_METHOD

#: VTK's fixed-point caster's opacity threshold (see the module docstring)
VTK_EARLY_TERMINATION = 1 - 255 / 32767


def threshold(row):
    """The early-termination threshold a row ran with (``resolved_options``); None when off, also
    for thresholds of 1 or more, which no ray reaches."""
    v = (row.get("resolved_options") or {}).get("early_termination")
    return None if v is None or float(v) >= 1 else float(v)


#: the study (see :mod:`.knob_study`): off first, then by falling threshold
STUDY = KnobStudy("early_termination", "termination", lambda r: threshold(r) is None,
                  lambda r: -(threshold(r) or 2.0))
#: the fields :func:`derive` adds to the study's rows
FIELDS = STUDY.fields


def _label(row) -> str:
    v = (row.get("resolved_options") or {}).get("early_termination")
    return "off" if v is None else str(v) if len(str(v)) <= 6 else f4(v)


def study_rows(rows, scene: str, method: str) -> list[dict]:
    """A method's study on a scene: its defaults' row and its early-termination sweep rows that
    ran, by threshold (off first, then falling)."""
    return STUDY.rows(rows, scene, method)


def studied(rows, scene: str) -> list[str]:
    """The methods with early-termination sweep rows on ``scene`` that ran."""
    return STUDY.methods(rows, scene)


def derive(rows, scenes) -> None:
    """On each study's rows: ``termination_baseline`` (the id of the run without termination, else
    the defaults'), ``termination_time`` and ``termination_samples`` (frame time and samples over
    the baseline's) and ``termination_ssim_change`` (SSIM minus the baseline's)."""
    STUDY.derive(rows, scenes)


def defaults_section(rows, methods: list[str]) -> list[str]:
    """``## Early ray termination``: every method's default threshold, VTK's beside them."""
    from .derive import ok

    lines = []
    for m in methods:
        d = next((r for r in rows if r["kind"] == "sweep" and r["method"] == m and r.get("knob") == "default"
                  and ok(r)), None)
        if d is None:
            continue
        opts = d.get("resolved_options") or {}
        if "early_termination" not in opts:
            what = "no early termination (the method has no such option)"
        elif threshold(d) is None:
            what = "off: rays composite to the end of the volume"
        else:
            what = f"stops once the opacity reaches {_label(d)}"
        if m == VTK_METHOD:
            what += "; always on in the fixed-point caster (no option)"
        lines.append([m, _label(d) if "early_termination" in opts else "–", what, d["id"]])
    if not lines:
        return []
    out = ["## Early ray termination", "",
           "Each method's default early-termination threshold (the opacity at which a ray, or for "
           "shear-warp a tile of the intermediate image, stops) beside VTK's fixed-point caster, which "
           "always stops a ray once its remaining transparency falls below its fixed-point "
           "threshold (see `toolkit.bench.termination`). What each threshold saves and costs is in "
           "each scene's section.", ""]
    return out + table(["method", "default threshold", "what it does", "row"], lines) + [""]


def scene_section(rows, methods: list[str]) -> list[str]:
    """One scene's study: per method and threshold, time and samples against the run without
    termination, and the SSIM it costs."""
    def cells(m, r):
        stopped = (r.get("counters") or {}).get("rays_terminated_early")
        return [m, _label(r) + (" (default)" if r.get("knob") == "default" else ""),
                sig(r["seconds"]), sig(r.get("termination_time")) + "×",
                str(r.get("samples", "–")), sig(r.get("termination_samples")) + "×"
                if r.get("termination_samples") is not None else "–",
                "–" if stopped is None else str(stopped), f4(r.get("ssim")),
                f4_change(r.get("termination_ssim_change")), r["id"]]

    return STUDY.section(
        rows, methods, "Early ray termination: what each threshold saves and costs",
        "(no early-termination sweep on this scene)",
        "Each method's defaults with the early-termination threshold changed; × off: frame time (the "
        "median of rounds timed interleaved with that run) or samples over the run without termination "
        "(or the defaults' where that was not run); SSIM "
        "change: SSIM against the reference minus that run's.",
        ["method", "threshold", "frame (s)", "time × off", "samples", "samples × off",
         "rays stopped early", "SSIM", "SSIM change", "row"], cells)
