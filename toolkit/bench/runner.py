"""``dvr bench``: plan every scene's jobs, run them with progress, append each row as it finishes,
then derive, write the report and replace the earlier results in one step (see :mod:`.store`)."""
from __future__ import annotations

import dataclasses
import os
import sys
import time

import torch

from .. import metrics
from ..render import render
from .derive import derive
from .figures import method_panel, reference_panel, refusal_panel, save_panel_sheet, sweep_sheet
from .fmt import f4, safe, sig
from .jobs import Job, plan_scene
from .progress import Progress
from .report import write_report
from .sources import resampled_from, scene_sources, with_width
from .store import PARTIAL_ROWS, RowLog, Staging, jsonable, prepare_out, write_rows, write_summary_csv
from .sweeps import VTK_DEFAULT_SAMPLE_DISTANCE, VTK_METHOD, BenchConfig, benchmarked_methods, label
from .termination import VTK_EARLY_TERMINATION
from .timing import clear_caches, machine_info, one_thread, paired_runs, timed_runs

_MACHINE_KEYS = ("cpu", "cores", "torch", "python", "platform", "allocator")


def _scene_fields(scene, size, source=None) -> dict:
    cam = scene.camera
    fields = {"shape": list(scene.volume.shape), "size": size, "width": cam.width, "height": cam.height,
              "compositing": scene.compositing.name, "shading": scene.shading is not None,
              "transfer": type(scene.transfer).__name__}
    original = resampled_from(source, scene) if source is not None else None
    if original is not None:
        fields["resampled_from"] = list(original)
    return fields


def _render_fn(method: str, scene, options: dict):
    if method == VTK_METHOD:
        from ..peers import render_vtk

        sd = float(options.get("sample_distance", VTK_DEFAULT_SAMPLE_DISTANCE))
        return lambda: render_vtk(scene, mapper="fixed_point", sample_distance=sd)
    return lambda: render(scene, method, **options)


class Runner:
    """Runs jobs and turns results into rows, appending each to the run's partial rows file as it
    finishes (``<staging>/results.jsonl.partial``)."""

    def __init__(self, config: BenchConfig, out_dir, machine: dict, log):
        self.config = config
        self.out = out_dir
        self.machine = machine
        self.rows: list[dict] = []
        self.log = log
        self._file = RowLog(out_dir / PARTIAL_ROWS)

    def add(self, row: dict) -> dict:
        row = jsonable({"id": f"r{len(self.rows) + 1}", **row, **{k: self.machine[k] for k in _MACHINE_KEYS},
                        "run": self.config.label})
        row.setdefault("threads", self.machine["threads"])
        self.rows.append(row)
        self._file.append(row)
        return row

    def close(self):
        self._file.close()

    def reference(self, name, scene, job: Job, fields: dict) -> tuple[dict, object]:
        clear_caches(scene)
        t0 = time.perf_counter()
        ref = render(scene, "reference", **job.options)
        seconds = time.perf_counter() - t0
        row = self.add({"kind": "reference", "scene": name, "method": "reference", "knob": "default",
                        "config": label(job.options), "options": job.options, **fields, "supported": True,
                        "seconds": seconds, "min": seconds, "max": seconds, "runs": 1,
                        "precompute_seconds": ref.stats.precompute_seconds, "samples": ref.stats.samples,
                        "stages": list(ref.stats.stages), "threads": ref.stats.threads,
                        "counters": dict(ref.stats.counters), "resolved_options": dict(ref.stats.options)})
        return row, ref

    def measure(self, name, scene, fields: dict, job: Job, ref, pairs, against=None) -> tuple[dict, torch.Tensor | None]:
        """Time ``job`` (interleaved with ``against = (baseline row, its options)`` when given: see
        :func:`.timing.paired_runs`), score it against ``ref`` and add its row."""
        cfg = self.config
        repeats = cfg.scaling_repeats if job.kind == "scaling" else cfg.repeats
        base = {"kind": job.kind, "scene": name, "method": job.method, "knob": job.knob,
                "config": label(job.options), "options": job.options, **fields}
        if job.axis:
            base["axis"] = job.axis
        if job.effect:
            base.update(effect=job.effect, variant=job.variant, note=job.note, pair=pairs.get(job.method))
        clear_caches(scene)
        fn = _render_fn(job.method, scene, job.options)
        try:
            if against is None:
                res, timing = timed_runs(fn, repeats, cfg.slow_seconds, cfg.slow_repeats)
            else:
                res, timing = paired_runs(fn, _render_fn(job.method, scene, against[1]), repeats,
                                          cfg.slow_seconds, cfg.slow_repeats)
                timing["paired_baseline"] = against[0]["id"]
        except (ValueError, RuntimeError) as exc:  # unsupported here, or VTK could not render
            self.log(f"{name} / {job.method} ({label(job.options)}): not run: {exc}")
            return self.add({**base, "supported": False, "reason": str(exc)}), None
        except Exception as exc:  # a bug in one method must not lose an hour of measurements
            reason = f"failed with {type(exc).__name__}: {exc}"
            self.log(f"{name} / {job.method} ({label(job.options)}): {reason}")
            return self.add({**base, "supported": False, "failed": True, "reason": reason}), None
        row = {**base, "supported": True, **timing, "samples": res.stats.samples,
               "threads": res.stats.threads, "stages": list(res.stats.stages),
               "counters": dict(res.stats.counters), "resolved_options": dict(res.stats.options)}
        if job.method == VTK_METHOD:  # what VTK's caster does without an option for it
            row["resolved_options"].setdefault("early_termination", VTK_EARLY_TERMINATION)
        if ref is not None:
            with one_thread():
                err = metrics.error_map(res.image, ref.image)
                row.update(ssim=metrics.ssim(res.image, ref.image), psnr=metrics.psnr(res.image, ref.image),
                           error_mean=float(err.mean()), error_max=float(err.max()))
        return self.add(row), res.image


class _ScalingScenes:
    """The scenes of one source's scaling series, one loaded at a time (they can be large)."""

    def __init__(self, src, scene, config: BenchConfig):
        self.src, self.scene, self.config = src, scene, config
        self.key, self.loaded = None, None
        self.main = (tuple(scene.volume.shape), config.width)
        self.measured: set[tuple] = set()

    def get(self, job: Job):
        """The scene for ``job`` (a ValueError when it cannot load), or None when the volume came
        out at a size already measured (an own volume smaller than the sizes asked for)."""
        key = (job.size, job.width)
        if key != self.key:
            self.key = key
            try:
                if job.size == self.config.size:  # same volume, another image size: a new camera only
                    self.loaded = with_width(self.scene, job.width)
                else:
                    self.loaded = self.src.load(job.size, job.width)
            except ValueError as exc:
                self.loaded = exc
        if isinstance(self.loaded, ValueError):
            return self.loaded
        point = (tuple(self.loaded.volume.shape), job.width, job.method)
        if point[:2] == self.main or point in self.measured:
            return None
        self.measured.add(point)
        return self.loaded


def _step_label(scene: str, job: Job) -> str:
    """What a progress step says: ``"frog raycast step=0.25"``, with the effect or the size."""
    text = f"{scene} {job.method} {label(job.options)}"
    if job.kind == "effect":
        text += f", {job.note}"
    elif job.kind == "scaling":
        text += f", size {job.size}, width {job.width}"
    return text


def _run_scene(runner: Runner, src, scene, jobs: list[Job], unsupported, bar: Progress, config) -> None:
    name = src.name
    fields = _scene_fields(scene, config.size, src)
    for u in unsupported:
        runner.add({"scene": name, **fields, "config": label(u.get("options", {})), "supported": False, **u})
    ref, images, pairs = None, {}, {}
    studied: dict[str, list] = {}   # method -> (row, options) of its sweep rows so far
    scaling = _ScalingScenes(src, scene, config)
    for job in jobs:
        if job.kind == "scaling":
            job_scene = scaling.get(job)
            if job_scene is None:
                bar.skip()
                continue
        with bar.step(_step_label(name, job)):
            if job.kind == "reference":
                try:
                    row, ref = runner.reference(name, scene, job, fields)
                except ValueError as exc:
                    runner.log(f"{name}: no reference ({exc}); quality is not scored")
                    runner.add({"kind": "reference", "scene": name, "method": "reference", **fields,
                                "supported": False, "reason": str(exc)})
                else:
                    images[row["id"]] = (row, ref.image)
                continue
            if job.kind == "scaling":
                if isinstance(job_scene, ValueError):
                    runner.add({"kind": "scaling", "scene": name, "method": job.method, "axis": job.axis,
                                "size": job.size, "width": job.width, "supported": False, "reason": str(job_scene)})
                    continue
                row, image = runner.measure(name, job_scene, _scene_fields(job_scene, job.size, src), job, None, pairs)
                continue
            against = _study_baseline(job, studied.get(job.method, [])) if job.kind == "sweep" else None
            row, image = runner.measure(name, job.scene, fields if job.kind == "sweep" else
                                        _scene_fields(job.scene, config.size, src), job,
                                        ref if job.kind == "sweep" else None, pairs, against)
            if job.kind == "sweep" and row.get("supported"):
                studied.setdefault(job.method, []).append((row, job.options))
                if job.knob == "default":
                    pairs[job.method] = row["id"]
                images[row["id"]] = (row, image)
    if ref is not None:
        refusals = [u for u in unsupported if u["kind"] == "sweep" and u["knob"] == "default"]
        _write_scene_images(runner.out, name, images, ref, refusals, config.thumbnail)


def _study_baseline(job: Job, done: list):
    """``(row, options)`` of the run a knob study compares ``job`` with (the study's baseline: the
    method's run with the knob off, else its defaults; :mod:`.knob_study`), from the method's sweep
    rows ``done`` so far; None when ``job`` is not a study's row or is that baseline itself. Its
    frames are then timed interleaved with the baseline's, so drift does not decide the ratio."""
    from . import skipping, termination

    study = next((s for s in (skipping.STUDY, termination.STUDY) if s.knob == job.knob), None)
    if study is None:
        return None
    off = [(r, o) for r, o in done if r.get("knob") in ("default", study.knob) and study.is_off(r)]
    base = off[0] if off else next(((r, o) for r, o in done if r.get("knob") == "default"), None)
    return base


def _write_scene_images(out_dir, scene: str, images: dict, ref, refusals: list[dict], thumb: int) -> None:
    """``<scene>_grid.png`` (the reference, then each method's defaults, or its refusal, with error
    maps below) and ``<scene>_<method>_sweep.png`` (every configuration: image, then error map,
    titled by row id)."""
    from .report import method_order

    entries = list(images.values())
    ref_row = next(r for r, _ in entries if r["kind"] == "reference")
    defaults = {r["method"]: (r, im) for r, im in entries if r["kind"] == "sweep" and r["knob"] == "default"}
    reasons = {u["method"]: u["reason"] for u in refusals}
    panels = [reference_panel(ref.image, ref.alpha, f"{ref_row['config']}\n{sig(ref_row['seconds'])} s ({ref_row['id']})")]
    for m in method_order([r for r, _ in entries] + [{"method": m} for m in reasons]):
        if m in defaults:
            r, im = defaults[m]
            panels.append(method_panel(m, im, ref.image, f"{r['config']}"[:40] +
                                       f"\n{sig(r['seconds'])} s, SSIM {f4(r.get('ssim'))} ({r['id']})"))
        elif m in reasons:
            panels.append(refusal_panel(m, reasons[m]))
    save_panel_sheet(panels, out_dir / f"{safe(scene)}_grid.png",
                     title=f"{scene}: each method with its default options", dpi=80)
    by_method: dict[str, list] = {}
    for r, img in entries:
        if r["kind"] == "sweep":
            by_method.setdefault(r["method"], []).append((r, img))
    for method, mine in by_method.items():
        sweep_sheet(mine, ref.image, out_dir / f"{safe(scene)}_{safe(method)}_sweep.png", thumb_side=thumb)


def _config(quick, volume, size, width, tf, config, changes) -> BenchConfig:
    from .._validate import as_positive_int

    if size is not None:
        changes["size"] = as_positive_int(size, "size")
    if width is not None:
        changes["width"] = as_positive_int(width, "width")
    if tf is not None:
        if volume is None:
            raise ValueError("tf needs volume: the catalogue's scenes keep their own transfer functions")
        changes["transfer"] = tf
    if volume is not None:
        changes["volume"] = str(volume)
    if config is None:
        return (BenchConfig.quick if quick else BenchConfig.full)(**changes)
    return dataclasses.replace(config, **changes) if changes else config


def _plan(sources, methods, config, runner: Runner) -> list[tuple]:
    planned = []
    for src in sources:
        try:
            scene = src.load(config.size, config.width)
            jobs, unsupported = plan_scene(scene, methods, config)
        except ValueError as exc:
            runner.log(f"skipping {src.name}: {exc}")
            runner.add({"kind": "skipped", "scene": src.name, "supported": False, "reason": str(exc)})
            continue
        if hasattr(src, "describe"):
            runner.log(f"own volume {src.describe(scene)}, image {config.width}×{config.width}")
        planned.append((src, scene, jobs, unsupported))
    return planned


def run_bench(quick: bool = False, out: str | os.PathLike = "out/bench", volume: str | os.PathLike | None = None, *,
              size: int | None = None, width: int | None = None, tf=None, config: BenchConfig | None = None,
              progress: bool = True, **changes) -> list[dict]:
    """Run the benchmark suite and write ``results.jsonl``, ``summary.csv`` and ``report.md`` (with
    its PNGs) to ``out``; return the rows.

    Args:
        quick: start from :meth:`BenchConfig.quick` (a few minutes) instead of
            :meth:`BenchConfig.full` (under an hour); ignored when ``config`` is given.
        out: output folder (created). Rows go to ``out/.partial/results.jsonl.partial`` as they
            finish; the earlier results in ``out`` are replaced only when the run completes, so an
            interrupt (KeyboardInterrupt, re-raised with a one-line message) or a crash leaves them
            intact.
        volume: benchmark this volume file alone (unless ``scenes`` are given too), resampled to
            ``size`` samples on its largest axis (block means; said in the log and the report), with
            ``tf`` or a default transfer function from its histogram.
        size, width: the sweeps' volume size and image side (None: the preset's).
        tf: a transfer function for ``volume``.
        config: a :class:`BenchConfig`; ``changes`` override its fields, e.g.
            ``run_bench(quick=True, out=tmp, scenes=["gaussian_blob"], methods=["raycast"], size=12)``.
        progress: one progress step per job on stderr (a bar on a terminal, a line each otherwise).

    Rows (one per run, JSON lines) hold ``id`` (``"r12"``), ``kind`` ("reference", "sweep",
    "effect", "scaling"; "skipped" for a scene that could not load; "fit" for derived scaling
    exponents), ``scene``, ``method`` (a registered name or ``"vtk_fixed_point"``), ``knob`` (what
    the sweep varied, "default" or "combination"), ``config`` (label), ``options`` (given to the
    method), ``shape`` / ``size`` / ``width`` / ``height`` (and ``resampled_from``, the file's
    shape, for a resampled own volume), ``supported`` (False with a ``reason``), ``seconds``
    (median frame), ``min`` / ``max`` / ``runs``, ``precompute_seconds`` (from the warm-up),
    ``samples``, ``ssim`` / ``psnr`` / ``error_mean`` / ``error_max`` against the reference (sweep
    rows only: effect and scaling runs render other scenes), ``stages``, ``counters``, ``threads``,
    the machine (``cpu``, ``cores``, ``torch``, ``python``, ``platform``), and derived fields:
    ``vs_default`` / ``vs_vtk`` (time relative to the method's defaults / to VTK's default in the
    same run), ``pareto`` (on the scene's time-vs-SSIM front), ``cost`` (effect rows: time with the
    effect over time without).
    """
    config = _config(quick, volume, size, width, tf, config, changes)
    prepare_out(out)
    methods = benchmarked_methods(config)
    sources = scene_sources(config)
    staging = Staging(out)  # validated and loaded everything above: now the run may write
    machine = machine_info()
    runner = Runner(config, staging.dir, machine, lambda msg: print(msg, file=sys.stderr, flush=True))
    t_start = time.perf_counter()
    planned = _plan(sources, methods, config, runner)
    bar = Progress(sum(len(p[2]) for p in planned), desc="bench", enabled=progress, unit="run")
    runner.log = bar.log
    try:
        for src, scene, jobs, unsupported in planned:
            _run_scene(runner, src, scene, jobs, unsupported, bar, config)
    except KeyboardInterrupt:
        bar.close()
        runner.close()
        raise KeyboardInterrupt(f"interrupted: {staging.out} is unchanged; the {len(runner.rows)} finished rows "
                                f"are in {staging.dir / PARTIAL_ROWS}") from None
    finally:
        bar.close()
        runner.close()
    rows = derive(runner.rows)
    rows.append(jsonable({"id": f"r{len(rows) + 1}", "kind": "total", "seconds": time.perf_counter() - t_start,
                          "run": config.label, **machine}))
    write_rows(rows, staging.dir / "results.jsonl")
    write_summary_csv(rows, staging.dir / "summary.csv")
    head = write_report(rows, staging.dir)
    staging.commit(last=("summary.csv", "report.md", "results.jsonl"))
    print("\n".join(head))
    out_dir = staging.out
    print(f"-> {out_dir / 'report.md'}, {out_dir / 'results.jsonl'}, {out_dir / 'summary.csv'}")
    return rows
