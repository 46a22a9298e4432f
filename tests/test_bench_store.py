"""Results are never lost: a run writes aside and replaces the earlier results only when it has
completed; an interrupt leaves them byte for byte and keeps the rows it finished."""
import importlib

import pytest
import torch

from toolkit import bench
from toolkit.bench import runner as bench_runner
from toolkit.bench.store import Staging

SMALL = dict(scenes=["gaussian_blob"], methods=["raycast"], size=8, width=12, reference_step=0.5, repeats=1,
             slow_repeats=1, effects=False, scaling_sizes=(), scaling_widths=(), thumbnail=12,
             sweeps={"raycast": {"step": (1.0, 0.25)}}, combos={}, progress=False)


def _snapshot(folder):
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def test_an_interrupted_run_leaves_the_earlier_report_intact(tmp_path, monkeypatch):
    torch.set_num_threads(1)
    out = tmp_path / "bench"
    first = bench.run_bench(quick=True, out=out, **SMALL)
    before = _snapshot(out)
    assert {"results.jsonl", "summary.csv", "report.md", "gaussian_blob_grid.png"} <= set(before)
    assert not (out / bench.PARTIAL_DIR).exists()

    calls = []
    measure = bench_runner.Runner.measure

    def interrupted(self, *args, **kw):
        if len(calls) == 2:
            raise KeyboardInterrupt
        calls.append(1)
        return measure(self, *args, **kw)

    monkeypatch.setattr(bench_runner.Runner, "measure", interrupted)
    with pytest.raises(KeyboardInterrupt, match="unchanged") as info:
        bench.run_bench(quick=True, out=out, **{**SMALL, "sweeps": {"raycast": {"step": (1.0, 0.25, 0.125)}}})
    assert "\n" not in str(info.value)  # one line for the CLI to print
    partial = out / bench.PARTIAL_DIR / bench.PARTIAL_ROWS
    after = _snapshot(out)
    assert {k: v for k, v in after.items() if not k.startswith(bench.PARTIAL_DIR)} == before
    kept = bench.load_rows(partial)
    assert [r["kind"] for r in kept] == ["reference", "sweep", "sweep"]  # the finished rows, complete lines
    assert str(partial) in str(info.value)

    monkeypatch.undo()
    second = bench.run_bench(quick=True, out=out, **{**SMALL, "sweeps": {"raycast": {"step": (1.0, 0.25, 0.125)}}})
    assert not (out / bench.PARTIAL_DIR).exists()
    assert len(bench.load_rows(out / "results.jsonl")) == len(second) == len(first) + 1


def test_a_crash_mid_run_also_leaves_the_earlier_report(tmp_path, monkeypatch):
    out = tmp_path / "bench"
    bench.run_bench(quick=True, out=out, **SMALL)
    before = _snapshot(out)

    def broken(*args, **kw):
        raise OSError("disk trouble")

    monkeypatch.setattr(bench_runner, "write_report", broken)
    with pytest.raises(OSError, match="disk trouble"):
        bench.run_bench(quick=True, out=out, **SMALL)
    after = _snapshot(out)
    assert {k: v for k, v in after.items() if not k.startswith(bench.PARTIAL_DIR)} == before


def test_staging_commits_files_and_refuses_a_file_as_folder(tmp_path):
    (tmp_path / "report.md").write_text("old")
    (tmp_path / "keep.txt").write_text("mine")
    st = Staging(tmp_path)
    (st.dir / "report.md").write_text("new")
    (st.dir / "results.jsonl").write_text("{}\n")
    (st.dir / bench.PARTIAL_ROWS).write_text("{}\n")
    moved = st.commit(last=("results.jsonl",))
    assert [p.name for p in moved] == ["report.md", "results.jsonl"]
    assert (tmp_path / "report.md").read_text() == "new" and (tmp_path / "keep.txt").read_text() == "mine"
    assert not st.dir.exists() and not (tmp_path / bench.PARTIAL_ROWS).exists()
    with pytest.raises(ValueError, match="out must be a folder"):
        Staging(tmp_path / "keep.txt")
    with pytest.raises(ValueError, match="out must be a folder"):
        Staging(tmp_path / "keep.txt" / "sub")


def test_a_bad_out_folder_fails_before_any_work(tmp_path, monkeypatch):
    blocker = tmp_path / "a_file"
    blocker.write_text("x")

    def never(*args, **kw):
        raise AssertionError("rendered before checking out")

    monkeypatch.setattr(bench_runner, "plan_scene", never)
    with pytest.raises(ValueError, match="out must be a folder"):
        bench.run_bench(quick=True, out=blocker, **SMALL)
    bench_compare = importlib.import_module("toolkit.bench.compare")  # the module, not the function
    monkeypatch.setattr(bench_compare, "render", never)
    with pytest.raises(ValueError, match="out must be a folder"):
        bench.compare("gaussian_blob", size=8, width=8, out=blocker / "sub", vtk=False, progress=False)
