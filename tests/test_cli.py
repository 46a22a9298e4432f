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


def test_real_process_messages_are_one_line(tmp_path):
    """In a real process (VTK writes to the file descriptors, not to sys.stderr)."""
    (tmp_path / "empty.vti").write_bytes(b"")
    (tmp_path / "empty.mha").write_bytes(b"")
    for args, word in [(("render", "--volume", str(tmp_path / "empty.vti")), "empty.vti"),
                       (("render", "--volume", str(tmp_path / "empty.mha")), "empty.mha"),
                       (("render", "--sceen", "x"), "dvr render: error")]:
        out = _dvr(*args)
        assert out.returncode == 2, out.stderr
        lines = out.stderr.strip().splitlines()
        assert len(lines) == 1 and word in lines[0], out.stderr


def test_version_and_mip_switch_is_visible(tmp_path):
    import numpy as np
    from PIL import Image

    import toolkit

    out = _dvr("--version")
    assert out.returncode == 0 and toolkit.__version__ in out.stdout
    target = tmp_path / "mip.png"
    out = _dvr("render", "--scene", "gaussian_blob", "--size", "16", "--width", "24", "--compositing", "mip",
               "-o", "step=1.0", "--out", str(target))
    assert out.returncode == 0, out.stderr
    assert np.asarray(Image.open(target)).max() > 200  # 38/255 with the alpha-compositing TF


def test_the_console_script_starts_from_the_launcher():
    from importlib.metadata import entry_points

    (dvr,) = [e for e in entry_points(group="console_scripts") if e.name == "dvr"]
    assert dvr.value == "dvr_launcher:main"


def test_ctrl_c_while_torch_imports_prints_one_line():
    # a KeyboardInterrupt raised where the package imports torch, as a Ctrl-C in those seconds would
    code = ("import builtins, sys\n"
            "real = builtins.__import__\n"
            "def interrupted(name, *args, **kwargs):\n"
            "    if name == 'torch' or name.startswith('torch.'):\n"
            "        raise KeyboardInterrupt\n"
            "    return real(name, *args, **kwargs)\n"
            "builtins.__import__ = interrupted\n"
            "import dvr_launcher\n"
            "sys.exit(dvr_launcher.main(['scenes']))\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 130
    assert r.stderr == "dvr: interrupted\n"


def test_the_launcher_runs_the_cli(capsys):
    import dvr_launcher

    assert dvr_launcher.main(["methods"]) == 0
    assert "raycast" in capsys.readouterr().out
