import subprocess
import sys

import pytest


def _dvr(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "toolkit", *args], capture_output=True, text=True, cwd=cwd,
                          timeout=300)


def test_scenes_and_methods_listed():
    out = _dvr("scenes")
    assert out.returncode == 0 and "marschner_lobb" in out.stdout.split()
    out = _dvr("methods")
    assert out.returncode == 0 and "raycast" in out.stdout.split()


def test_render_writes_a_png(tmp_path):
    pytest.importorskip("toolkit.io")
    target = tmp_path / "x.png"
    out = _dvr("render", "--scene", "gaussian_blob", "--size", "16", "--width", "24", "-o", "step=1.0",
               "--out", str(target))
    assert out.returncode == 0, out.stderr
    assert target.stat().st_size > 100


@pytest.mark.parametrize("args, word", [
    (("render", "--scene", "nope"), "unknown scene"),
    (("render", "--scene", "gaussian_blob", "--size", "8", "--method", "magic"), "unknown method"),
    (("render", "--scene", "gaussian_blob", "--size", "8", "-o", "stepp=1"), "unknown option"),
    (("render", "--scene", "gaussian_blob", "--size", "8", "-o", "step=-1"), "step"),
])
def test_errors_are_one_line_with_status_2(args, word):
    out = _dvr(*args)
    assert out.returncode == 2
    assert word in out.stderr
    assert "Traceback" not in out.stderr and len(out.stderr.strip().splitlines()) == 1
