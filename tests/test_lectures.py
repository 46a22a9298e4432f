"""The lecture demos in ``lectures/``: every script runs in quick mode and writes its figures, every
row of the lecture's table is covered by a script listed in ``lectures/README.md``, and the scripts
are jupytext percent notebooks.

The slide rows are embedded here (CI runs from a clean clone where the project's shared notes, which
hold LECTURE.md, may be absent). The quick runs go through ``lectures/run_all.run_all`` two at a time,
one thread each, once for the whole module.
"""
from __future__ import annotations

import importlib.util
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LECTURES = ROOT / "lectures"
README = LECTURES / "README.md"

# the slide column of LECTURE.md's table
SLIDE_ROWS = ["2", "3", "4", "5", "6", "7–11", "12", "13", "14", "15", "16–17", "18–20", "21–22", "23",
              "24–26", "27–28", "29", "31–32", "33–35", "36", "39", "40", "41", "42", "43", "44–45", "46", "47–48"]

SCRIPTS = sorted(p.name for p in LECTURES.glob("[0-9][0-9]_*.py"))


def _run_all_module():
    spec = importlib.util.spec_from_file_location("lectures_run_all", LECTURES / "run_all.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def readme_rows() -> list[tuple[str, list[str], list[str]]]:
    """``(slides, scripts, files)`` for each row of the README's table."""
    rows = []
    for line in README.read_text(encoding="utf-8").splitlines():
        if not line.startswith("|") or line.startswith("|---"):
            continue
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) < 3 or cells[0] == "slides":
            continue
        scripts = re.findall(r"`(\d\d_[A-Za-z0-9_]+\.py)`", cells[1])
        files = re.findall(r"`([\w.-]+\.(?:png|txt))`", cells[2])
        rows.append((cells[0], scripts, files))
    return rows


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    """Every lecture in quick mode: ``(out dir, {script: figures}, {script: (code, log)})``."""
    mod = _run_all_module()
    out = tmp_path_factory.mktemp("lectures")
    try:
        results = mod.run_all(out, quick=True, jobs=2, timeout=240, env={"OMP_NUM_THREADS": "1"}, verbose=False)
        failed = {}
    except mod.LectureFailed as exc:
        results, failed = exc.results, exc.failed
    return out, {name: figures for name, _, figures in results}, failed, results


def test_there_are_about_fifteen_lectures():
    assert 12 <= len(SCRIPTS) <= 20, SCRIPTS


def test_every_slide_row_is_covered_by_a_listed_script():
    rows = readme_rows()
    covered = {}
    for slides, scripts, _ in rows:
        covered.setdefault(slides, []).extend(scripts)
    missing = [r for r in SLIDE_ROWS if not covered.get(r)]
    assert not missing, f"slide rows without a lecture in lectures/README.md: {missing}"
    for slides, scripts, files in rows:
        assert scripts, f"README row {slides!r} names no lecture script"
        for s in scripts:
            assert (LECTURES / s).is_file(), f"README row {slides!r} names {s}, which does not exist"
        assert files, f"README row {slides!r} lists no figures"


def test_every_script_is_in_the_readme():
    listed = {s for _, scripts, _ in readme_rows() for s in scripts}
    assert set(SCRIPTS) <= listed, f"lectures missing from README.md: {sorted(set(SCRIPTS) - listed)}"


@pytest.mark.parametrize("script", SCRIPTS)
def test_script_is_a_percent_notebook(script):
    text = (LECTURES / script).read_text(encoding="utf-8")
    assert "format_name: percent" in text
    assert text.count("\n# %%") >= 3
    assert "# %% [markdown]" in text
    first_md = text.split("# %% [markdown]", 1)[1].split("\n# %%", 1)[0]
    assert re.search(r"slides?\b", first_md, re.I) and re.search(r"\b\d{1,2}\b", first_md), \
        "the first markdown cell must name the slides it covers"
    assert "parse_known_args" in text, "arguments must be parsed so that the script also runs in a notebook"
    assert '"--out"' in text and '"--quick"' in text


@pytest.mark.parametrize("script", SCRIPTS)
def test_script_converts_to_a_notebook(script):
    jupytext = pytest.importorskip("jupytext")
    nb = jupytext.read(LECTURES / script)
    kinds = [c.cell_type for c in nb.cells]
    assert kinds.count("markdown") >= 2 and kinds.count("code") >= 2


@pytest.mark.parametrize("script", SCRIPTS)
def test_lecture_runs_in_quick_mode(quick_run, script):
    out, figures, failed, _ = quick_run
    name = Path(script).stem
    assert name not in failed, f"{script} exited with {failed[name][0]}:\n{failed[name][1][-3000:]}"
    pngs = figures.get(name, [])
    assert pngs, f"{script} wrote no PNG into {out / name}"
    listed = {f for _, scripts, files in readme_rows() if script in scripts for f in files}
    missing = sorted(f for f in listed if not (out / name / f).is_file())
    assert not missing, f"{script} did not write the files README.md lists for it: {missing}"


def test_run_all_reports_script_seconds_and_figures(quick_run):
    _, _, _, results = quick_run
    assert [r[0] for r in results] == [Path(s).stem for s in SCRIPTS]
    for name, seconds, figures in results:
        assert isinstance(name, str) and seconds > 0 and isinstance(figures, list)


def test_quick_figures_are_big_enough_to_project(quick_run):
    """Quick mode is smaller in volume, not in pixels (it once wrote 180x60 px figures)."""
    from PIL import Image

    _, figures, _, _ = quick_run
    small = []
    for paths in figures.values():
        for path in paths:
            w, h = Image.open(path).size
            if max(w, h) < 400 or min(w, h) < 150:
                small.append((Path(path).name, (w, h)))
    assert not small, f"figures too small to read: {small}"


def test_every_saved_figure_displays_in_a_notebook(monkeypatch, tmp_path):
    """In a notebook each figure the script saves is shown, PIL-drawn sheets included."""
    import sys
    import types

    import torch

    sys.path.insert(0, str(LECTURES))
    try:
        import _lecture  # (imports matplotlib before the stand-in IPython below exists)
    finally:
        sys.path.remove(str(LECTURES))
    shown = []
    display = types.ModuleType("IPython.display")
    display.Image = lambda filename: ("image", filename)
    display.display = lambda obj: shown.append(obj)
    ipython = types.ModuleType("IPython")
    ipython.display = display
    ipython.get_ipython = lambda: None  # what matplotlib asks a present IPython
    ipython.version_info = (8, 0, 0)
    monkeypatch.setitem(sys.modules, "IPython", ipython)
    monkeypatch.setitem(sys.modules, "IPython.display", display)
    monkeypatch.setattr(_lecture, "IN_NOTEBOOK", True)
    monkeypatch.setattr(_lecture.plt, "show", lambda: shown.append("plt"))
    L = _lecture.Lecture("t", out=str(tmp_path), quick=True)
    fig, _ = _lecture.image_row([torch.rand(8, 8, 3)], ["x"])
    L.savefig(fig, "fig")
    L.save_image(torch.rand(8, 8, 3), "image")
    L.save_grid([torch.rand(8, 8, 3)] * 2, "grid", titles=["a", "b"])
    assert len(shown) == 3 == len(L.figures)
    from PIL import Image

    assert min(Image.open(L.figures[2]).size) >= _lecture.MIN_CELL_PX  # quick thumbnails enlarged
