"""Side-by-side comparison (``dvr compare``) and the benchmark suite (``dvr bench``).

Timing protocol everywhere (:mod:`.timing`): one warm-up render (builds view-independent caches,
reported apart as precomputation), then ``repeats`` timed renders; the median and the spread (min,
max) are recorded with the thread count. Quality is scored against ``method="reference"`` on the
same scene.

The suite (:func:`run_bench`, configured by :class:`BenchConfig`) renders every scene of the
catalogue (or one volume file of yours) with every registered method across the accuracy knobs
each method declares (:mod:`.sweeps`: one knob at a time from the method's defaults, plus a few
combinations), VTK's fixed-point caster beside them, the cost of each effect (shading,
gradient-modulated opacity, pre- vs post-classification) and the scaling with volume and image
size. It writes, to ``out``, replacing an earlier run's files only once it has completed
(:mod:`.store`):

- ``results.jsonl``: one row per run (see :func:`run_bench` for the fields); rows of kind ``"fit"``
  hold the scaling exponents fitted to the scaling runs they name (:mod:`.derive`), so that every
  number in the report comes from a row;
- ``summary.csv``: the runs, one line each, the columns a spreadsheet needs;
- ``report.md`` with its PNG plots and image grids beside it (:mod:`.report`, :mod:`.figures`),
  written from the rows alone (regenerate it with ``write_report(load_rows(out / "results.jsonl"), out)``).

Modules: timing, progress, sweeps (what is measured), sources (where scenes come from), jobs (the
work list), runner (``run_bench``), compare (``compare``), derive, termination (the early-termination
study), store, fmt, report, figures.
"""
from .compare import compare, compare_panels, resolve_scene
from .derive import derive
from .figures import ERROR_SCALE, Panel, panel_figure
from .progress import Progress
from .report import write_report
from .runner import run_bench
from .store import PARTIAL_DIR, PARTIAL_ROWS, SUMMARY_COLUMNS, load_rows, write_rows, write_summary_csv
from .sweeps import (BASE_SCENES, PREFERRED_HARD, REAL_SCENES, SSIM_TARGETS, VTK_DEFAULT_SAMPLE_DISTANCE,
                     VTK_METHOD, BenchConfig, declared_combos, declared_sweeps, default_scenes)
from .timing import machine_info, timed

__all__ = ["compare", "compare_panels", "resolve_scene", "run_bench", "BenchConfig", "default_scenes",
           "declared_sweeps", "declared_combos", "derive", "write_report", "write_rows", "load_rows",
           "write_summary_csv", "machine_info", "timed", "Progress", "Panel", "panel_figure", "ERROR_SCALE",
           "SSIM_TARGETS", "VTK_METHOD", "VTK_DEFAULT_SAMPLE_DISTANCE", "BASE_SCENES", "REAL_SCENES",
           "PREFERRED_HARD", "SUMMARY_COLUMNS", "PARTIAL_DIR", "PARTIAL_ROWS"]
