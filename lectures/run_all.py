"""Run every lecture demo and collect its figures: ``run_all(out, quick)``.

``dvr lectures --out DIR [--quick]`` calls :func:`run_all` (from a checkout: the lectures are not
part of the installed package); it can also be run directly::

    python lectures/run_all.py --out out/lectures [--quick] [--jobs 2] [--only 03 14]

Each ``lectures/NN_topic.py`` runs in its own subprocess as
``python lectures/NN_topic.py --out DIR/NN_topic [--quick]``; its time is printed as it finishes.
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

LECTURES = Path(__file__).resolve().parent


class LectureFailed(ValueError):
    """One or more lectures exited with an error (a ValueError, so ``dvr`` reports it in one line).

    ``results``: the ``(script, seconds, figures)`` of every lecture that ran; ``failed``:
    ``{script: (exit code, output)}`` of those that failed."""

    def __init__(self, message: str, results=(), failed=None):
        super().__init__(message)
        self.results = list(results)
        self.failed = dict(failed or {})


def scripts(only=None) -> list[Path]:
    """The lecture scripts ``NN_*.py`` in order; ``only``: names or number prefixes to keep."""
    found = sorted(p for p in LECTURES.glob("[0-9][0-9]_*.py"))
    if only:
        keep = [str(o) for o in only]
        found = [p for p in found if any(p.stem == k or p.stem.startswith(k) or p.name == k for k in keep)]
    return found


def _run_one(script: Path, out: Path, quick: bool, timeout: float | None, extra_env: dict | None):
    target = out / script.stem
    target.mkdir(parents=True, exist_ok=True)
    cmd = [sys.executable, str(script), "--out", str(target)] + (["--quick"] if quick else [])
    env = {**os.environ, "MPLBACKEND": "Agg", **(extra_env or {})}
    t0 = time.perf_counter()
    try:
        proc = subprocess.run(cmd, cwd=str(LECTURES), env=env, capture_output=True, text=True, timeout=timeout)
        code, log = proc.returncode, proc.stdout + proc.stderr
    except subprocess.TimeoutExpired as exc:
        code = -1
        log = f"timed out after {timeout} s\n{exc.stdout or ''}{exc.stderr or ''}"
    seconds = time.perf_counter() - t0
    (target / "log.txt").write_text(log if isinstance(log, str) else log.decode(errors="replace"), encoding="utf-8")
    figures = sorted(str(p) for p in target.glob("*.png"))
    return script.stem, seconds, figures, code, log


def run_all(out, quick: bool = False, *, jobs: int = 1, only=None, timeout: float | None = None,
            env: dict | None = None, verbose: bool = True) -> list[tuple[str, float, list[str]]]:
    """Run the lectures into ``out/NN_topic``; returns ``[(script, seconds, figures), ...]``.

    ``quick``: tiny volumes and images (each script takes seconds); ``jobs``: scripts run at once
    (each in its own process); ``only``: a subset (names or number prefixes, e.g. ``["03", "14"]``);
    ``timeout``: seconds per script; ``env``: extra environment variables for the scripts (e.g.
    ``{"OMP_NUM_THREADS": "1"}`` when running several at once). Each script's output goes to
    ``out/NN_topic/log.txt``. Raises
    :class:`LectureFailed` (a ValueError) naming the scripts that failed, after running all.
    """
    out = Path(os.fspath(out)).expanduser().resolve()
    out.mkdir(parents=True, exist_ok=True)
    todo = scripts(only)
    if not todo:
        raise ValueError(f"no lecture scripts matched {only!r} in {LECTURES}")
    t0 = time.perf_counter()
    results, failed = [], []
    if verbose:  # progress goes to stderr, a line per lecture, terminal or not
        print(f"running {len(todo)} lectures{' (quick)' if quick else ''} -> {out}", file=sys.stderr, flush=True)

    def report(item):
        name, seconds, figures, code, log = item
        if verbose:
            status = "ok" if code == 0 else f"FAILED (exit {code}; see {out / name / 'log.txt'})"
            print(f"[{len(results) + 1}/{len(todo)}] {name:40s} {seconds:7.1f} s  {len(figures):3d} figures  {status}",
                  file=sys.stderr, flush=True)
        if code != 0:
            failed.append((name, code, log))
        return name, seconds, figures

    if jobs <= 1:
        for s in todo:
            results.append(report(_run_one(s, out, quick, timeout, env)))
    else:
        with ThreadPoolExecutor(max_workers=int(jobs)) as pool:
            futures = [pool.submit(_run_one, s, out, quick, timeout, env) for s in todo]
            for f in futures:
                results.append(report(f.result()))
    if verbose:
        total = sum(s for _, s, _ in results)
        print(f"{len(results)} lectures, {sum(len(f) for _, _, f in results)} figures, {total:.1f} s of script time "
              f"({time.perf_counter() - t0:.1f} s wall) -> {out}", flush=True)
    if failed:
        tail = "\n".join(f"--- {n} (exit {c}) ---\n{log[-2000:]}" for n, c, log in failed)
        raise LectureFailed(f"{len(failed)} lecture(s) failed: {', '.join(n for n, _, _ in failed)}\n{tail}",
                            results, {n: (c, log) for n, c, log in failed})
    return results


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description="Run every lecture demo and write its figures")
    p.add_argument("--out", default="out/lectures")
    p.add_argument("--quick", action="store_true", help="tiny volumes and images")
    p.add_argument("--jobs", type=int, default=1, help="lectures run at once")
    p.add_argument("--only", nargs="*", default=None, help="names or number prefixes of the lectures to run")
    args = p.parse_args(argv)
    try:
        run_all(args.out, quick=args.quick, jobs=args.jobs, only=args.only)
    except LectureFailed as exc:
        print(str(exc), file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("run_all: interrupted", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
