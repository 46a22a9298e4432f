"""Rows on disk: JSON lines, the spreadsheet summary, and the write-aside folder that keeps an
earlier run's results intact until a new run has completed.

A run writes into ``<out>/.partial/``: finished rows are appended (and flushed) to
``results.jsonl.partial`` one by one, plots and the report are written beside them, and only when
everything is there do the files move into ``<out>`` (:meth:`Staging.commit`, one ``os.replace``
each, results last). An interrupted run leaves ``<out>`` as it was and its finished rows in
``<out>/.partial/results.jsonl.partial``.
"""
from __future__ import annotations

import csv
import json
import math
import os
import shutil
from pathlib import Path

import torch

#: the folder inside ``out`` where a run writes until it completes
PARTIAL_DIR = ".partial"
#: the rows of a run in progress, one JSON object per line, appended as each run finishes
PARTIAL_ROWS = "results.jsonl.partial"


def jsonable(value):
    """Rows hold plain JSON: non-finite floats become None, tensors numbers or lists."""
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    if isinstance(value, torch.Tensor):
        return jsonable(value.item() if value.numel() == 1 else value.tolist())
    if isinstance(value, bool) or value is None or isinstance(value, (int, str)):
        return value
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    try:
        f = float(value)
        return f if math.isfinite(f) else None
    except (TypeError, ValueError):
        return str(value)


def write_rows(rows: list[dict], path) -> Path:
    """``results.jsonl``: one JSON object per line."""
    p = Path(path)
    with open(p, "w") as fh:
        for r in rows:
            fh.write(json.dumps(jsonable(r), allow_nan=False) + "\n")
    return p


def load_rows(path) -> list[dict]:
    """Rows of a ``results.jsonl`` (or of a run's ``results.jsonl.partial``)."""
    with open(path) as fh:
        return [json.loads(line) for line in fh if line.strip()]


SUMMARY_COLUMNS = ("id", "kind", "scene", "method", "knob", "config", "axis", "effect", "variant", "shape",
                   "width", "height", "supported", "seconds", "min", "max", "runs", "precompute_seconds",
                   "samples", "ssim", "psnr", "error_mean", "vs_default", "vs_vtk", "pareto", "cost",
                   "exponent", "threads", "reason")


def write_summary_csv(rows: list[dict], path) -> Path:
    """``summary.csv``: the columns of :data:`SUMMARY_COLUMNS`, one line per row."""
    p = Path(path)
    with open(p, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=SUMMARY_COLUMNS, extrasaction="ignore", restval="")
        w.writeheader()
        for r in rows:
            if r.get("kind") == "total":
                continue
            line = dict(r)
            if isinstance(line.get("shape"), list):
                line["shape"] = "x".join(map(str, line["shape"]))
            w.writerow(line)
    return p


class RowLog:
    """Appends rows to a JSON-lines file as they finish, flushed each time, so a run that is
    interrupted keeps every row it completed."""

    def __init__(self, path: Path):
        self.path = Path(path)
        self._fh = open(self.path, "w")

    def append(self, row: dict) -> None:
        self._fh.write(json.dumps(row, allow_nan=False) + "\n")
        self._fh.flush()

    def close(self) -> None:
        self._fh.close()


def prepare_out(out) -> Path:
    """Create the folder ``out`` (ValueError naming it when it is a file, inside one, or not
    writable), before any work, so that a long run cannot fail at its end for its folder."""
    path = Path(out)
    try:
        path.mkdir(parents=True, exist_ok=True)
    except (FileExistsError, NotADirectoryError) as exc:
        raise ValueError(f"out must be a folder, but {path} is a file (or inside one)") from exc
    except PermissionError as exc:
        raise ValueError(f"out must be a writable folder: cannot create {path}") from exc
    if not os.access(path, os.W_OK):
        raise ValueError(f"out must be a writable folder: cannot write to {path}")
    return path


class Staging:
    """The write-aside folder of one run: ``<out>/.partial/`` (emptied when a run starts).

    Everything the run writes goes to :attr:`dir`; :meth:`commit` moves the files into ``out``,
    replacing earlier ones of the same name (``last`` names go last, so the rows file changes only
    after every file it describes), and removes the folder. Until then ``out`` is untouched.
    """

    def __init__(self, out):
        self.out = prepare_out(out)
        self.dir = self.out / PARTIAL_DIR
        if self.dir.exists():
            shutil.rmtree(self.dir)  # an earlier interrupted run's leftovers
        self.dir.mkdir()

    def commit(self, *, last: tuple[str, ...] = ()) -> list[Path]:
        """Move every file of the staging folder into ``out`` (``last`` ones at the end, in that
        order); the partial rows file is dropped. Returns the paths written."""
        names = sorted(p.name for p in self.dir.iterdir() if p.is_file() and p.name != PARTIAL_ROWS)
        order = [n for n in names if n not in last] + [n for n in last if n in names]
        moved = []
        for name in order:
            os.replace(self.dir / name, self.out / name)
            moved.append(self.out / name)
        shutil.rmtree(self.dir)
        return moved
