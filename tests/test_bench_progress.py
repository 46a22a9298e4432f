"""Progress on long work: one plain line per step when stderr is not a terminal, a tqdm bar when
it is, nothing with ``progress=False``."""
import io

from toolkit import bench
from toolkit.bench.progress import Progress


def test_lines_when_not_a_terminal():
    buf = io.StringIO()
    with Progress(3, desc="bench", file=buf) as p:
        for name in ("a", "b", "c"):
            with p.step(name):
                pass
        p.log("a message")
    lines = buf.getvalue().splitlines()
    assert lines[:3] == ["[1/3] bench: a", "[2/3] bench: b", "[3/3] bench: c"]
    assert lines[3] == "a message" and lines[4].startswith("bench: 3 of 3 steps in ")
    assert "\r" not in buf.getvalue()


def test_a_bar_on_a_terminal_and_silence_when_disabled():
    class Tty(io.StringIO):
        def isatty(self):
            return True

    tty = Tty()
    with Progress(2, desc="compare", file=tty) as p:
        for name in ("x", "y"):
            with p.step(name):
                pass
    assert "2/2" in tty.getvalue() and "[1/2]" not in tty.getvalue()
    quiet = io.StringIO()
    with Progress(2, file=quiet, enabled=False) as p:
        with p.step("x"):
            pass
        p.log("still said")
    assert quiet.getvalue() == "still said\n"


def test_bench_and_compare_report_one_line_per_step(tmp_path, capsys):
    rows = bench.run_bench(quick=True, out=tmp_path / "b", scenes=["gaussian_blob"], methods=["raycast"], size=8,
                           width=12, reference_step=0.5, repeats=1, effects=False, scaling_sizes=(),
                           scaling_widths=(), sweeps={"raycast": {"step": (1.0,)}}, combos={}, thumbnail=12)
    err = capsys.readouterr().err.splitlines()
    steps = [line for line in err if line.startswith("[")]
    assert steps == ["[1/3] bench: gaussian_blob reference step=0.5",
                     "[2/3] bench: gaussian_blob raycast defaults", "[3/3] bench: gaussian_blob raycast step=1.0"]
    assert len([r for r in rows if r["kind"] in ("reference", "sweep")]) == 3
    bench.compare("gaussian_blob", size=8, width=12, out=tmp_path / "c", vtk=False, repeats=1,
                  methods=["raycast", "splat"])
    err = capsys.readouterr().err.splitlines()
    assert [line.split(":")[1].strip() for line in err if line.startswith("[")] == [
        "reference (float64 oracle)", "raycast", "splat"]
