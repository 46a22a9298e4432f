"""Bad input through the command line and the file readers: one line naming the argument, exit 2.

The CLI runs in-process (``toolkit.cli.main``) with file-descriptor capture, so VTK's or MetaIO's
C++ console output would show up in ``err`` too.
"""
from __future__ import annotations

import gzip
import re

import pytest
import torch

import toolkit
from toolkit import cli
from toolkit import io as tio

pytest.importorskip("pyvista")


def dvr(capfd, *args):
    """``(exit status, stdout, stderr)`` of ``dvr args``."""
    try:
        rc = cli.main([str(a) for a in args])
    except SystemExit as exc:  # argparse's own exits (--help, --version, usage errors)
        rc = exc.code
    out, err = capfd.readouterr()
    return rc, out, err


def one_line_error(capfd, *args, word: str):
    rc, out, err = dvr(capfd, *args)
    lines = err.strip().splitlines()
    assert rc == 2, (rc, err)
    assert len(lines) == 1, err
    assert "Traceback" not in err
    assert word in lines[0], lines[0]
    return lines[0]


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """A good volume in every format, plus empty, truncated and lying copies."""
    d = tmp_path_factory.mktemp("vols")
    vol = toolkit.Volume(torch.rand(6, 7, 8, generator=torch.Generator().manual_seed(0)))
    for ending in (".vti", ".vtk", ".mha", ".mhd", ".nrrd", ".nii", ".nii.gz"):
        tio.save(vol, d / f"v{ending}")
    for ending in (".vti", ".mha", ".vtk", ".nii", ".nrrd"):
        (d / f"empty{ending}").write_bytes(b"")
    for name in ("v.vti", "v.vtk", "v.mha", "v.nrrd", "v.nii"):
        raw = (d / name).read_bytes()
        (d / f"trunc_{name}").write_bytes(raw[: len(raw) // 2])
    (d / "short.raw").write_bytes((d / "v.raw").read_bytes()[:50])
    (d / "trunc_v.mhd").write_text((d / "v.mhd").read_text().replace("v.raw", "short.raw"))
    huge = {"v.mha": (b"DimSize = 8 7 6", b"DimSize = 1000000 1000000 1000000"),
            "v.mhd": (b"DimSize = 8 7 6", b"DimSize = 1000000 1000000 1000000"),
            "v.vti": (b'WholeExtent="0 7 0 6 0 5"', b'WholeExtent="0 999999 0 999999 0 999999"'),
            "v.vtk": (b"DIMENSIONS 8 7 6", b"DIMENSIONS 1000000 1000000 1000000"),
            "v.nrrd": (b"sizes: 8 7 6", b"sizes: 1000000 1000000 1000000")}
    for name, (old, new) in huge.items():
        raw = (d / name).read_bytes()
        assert old in raw, name
        (d / f"huge_{name}").write_bytes(raw.replace(old, new))
    # within the voxel cap but far beyond what the compressed payload can expand to
    raw = (d / "v.mha").read_bytes()
    (d / "lying.mha").write_bytes(raw.replace(b"DimSize = 8 7 6", b"DimSize = 1000 1000 1000"))
    # compressed MetaImage whose stream does not inflate to what the header declares
    assert b"CompressedData = True" in raw and b"ElementType = MET_FLOAT" in raw
    (d / "double_dims.mha").write_bytes(raw.replace(b"DimSize = 8 7 6", b"DimSize = 8 7 12"))
    (d / "double_type.mha").write_bytes(raw.replace(b"ElementType = MET_FLOAT", b"ElementType = MET_DOUBLE"))
    (d / "short_stream.mha").write_bytes(re.sub(rb"CompressedDataSize = \d+", b"CompressedDataSize = 10", raw))
    vti = (d / "v.vti").read_bytes()
    spacing = re.search(rb'Spacing="[^"]*"', vti).group(0)
    (d / "nan_spacing.vti").write_bytes(vti.replace(spacing, b'Spacing="nan 1 1"'))
    (d / "zero_spacing.vti").write_bytes(vti.replace(spacing, b'Spacing="1 0 1"'))
    (d / "nan_spacing.mha").write_bytes(re.sub(rb"ElementSpacing = [^\n]*", b"ElementSpacing = 1 nan 1", raw))
    raw = (d / "v.nrrd").read_bytes()
    (d / "bad_origin.nrrd").write_bytes(raw.replace(b"space origin: (0.0,0.0,0.0)", b"space origin: (a,0.0,0.0)"))
    (d / "bad_dim.nrrd").write_bytes(raw.replace(b"dimension: 3", b"dimension: three"))
    (d / "bad_spacings.nrrd").write_bytes(
        b"NRRD0004\ntype: float\ndimension: 3\nsizes: 2 2 2\nspacings: 1 x 1\nencoding: raw\n\n" + bytes(32))
    (d / "folder.nii").mkdir()
    (d / "garbage.nii.gz").write_bytes(gzip.compress(b"not a nifti header at all" * 20))
    (d / "plain.txt").write_text("hello")
    return d


# -- files ------------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["empty.vti", "empty.mha", "empty.vtk", "empty.nii", "empty.nrrd"])
def test_empty_files_one_line(capfd, files, name):
    line = one_line_error(capfd, "render", "--volume", files / name, "--out", files / "x.png", word=name)
    assert "empty" in line or "not a" in line


@pytest.mark.parametrize("name", ["trunc_v.vti", "trunc_v.vtk", "trunc_v.mha", "trunc_v.mhd", "trunc_v.nrrd",
                                  "trunc_v.nii"])
def test_truncated_files_are_refused_by_name(files, name):
    with pytest.raises(ValueError, match=rf"{name}.*truncated"):
        tio.load(files / name)


@pytest.mark.parametrize("name", ["huge_v.mha", "huge_v.mhd", "huge_v.vti", "huge_v.vtk", "huge_v.nrrd"])
def test_huge_headers_are_refused_before_allocation(files, name):
    with pytest.raises(ValueError, match=rf"{name}.*max_voxels"):
        tio.load(files / name)


def test_compressed_payload_that_cannot_hold_the_header_is_refused(files):
    with pytest.raises(ValueError, match="lying.mha.*compressed bytes"):
        tio.load(files / "lying.mha")


@pytest.mark.parametrize("name", ["double_dims.mha", "double_type.mha", "short_stream.mha"])
def test_compressed_stream_must_inflate_to_the_header_size(files, name):
    # VTK's reader would fill the missing half with zeros (or leftover memory) and load it
    with pytest.raises(ValueError, match=rf"{name}.*inflates to \d+ bytes, the header declares"):
        tio.load(files / name)


@pytest.mark.parametrize("name, field", [("nan_spacing.vti", "Spacing"), ("zero_spacing.vti", "Spacing"),
                                         ("nan_spacing.mha", "ElementSpacing")])
def test_unreadable_spacing_is_refused_not_defaulted(files, name, field):
    # VTK's readers replace a spacing they cannot parse with 1 1 1
    with pytest.raises(ValueError, match=rf"{name}.*{field} must hold finite nonzero numbers"):
        tio.load(files / name)


def test_the_voxel_cap_can_be_lowered(files):
    with pytest.raises(ValueError, match="max_voxels"):
        tio.load(files / "v.vti", max_voxels=100)
    assert tio.load(files / "v.vti", max_voxels=336).shape == (6, 7, 8)


@pytest.mark.parametrize("name, field", [("bad_origin.nrrd", "space origin"), ("bad_dim.nrrd", "dimension"),
                                         ("bad_spacings.nrrd", "spacings")])
def test_nrrd_non_numeric_fields_name_file_and_field(files, name, field):
    with pytest.raises(ValueError, match=rf"{name}.*{field}"):
        tio.load(files / name)


def test_folder_given_as_volume(capfd, files):
    one_line_error(capfd, "render", "--volume", files / "folder.nii", word="is a folder")


def test_nifti_read_error_is_one_line(capfd, files):
    one_line_error(capfd, "render", "--volume", files / "garbage.nii.gz", word="garbage.nii.gz")


def test_nifti_unknown_datatype_is_one_line(capfd, files, tmp_path):
    # nibabel logs its header check's finding beside the error it raises
    raw = bytearray((files / "v.nii").read_bytes())
    raw[70:72] = (9999).to_bytes(2, "little")  # the header's datatype code
    (tmp_path / "dtype.nii").write_bytes(bytes(raw))
    one_line_error(capfd, "render", "--volume", tmp_path / "dtype.nii", word="dtype.nii")


def test_good_files_still_load_quietly(capfd, files):
    for ending in (".vti", ".vtk", ".mha", ".mhd", ".nrrd", ".nii", ".nii.gz"):
        assert tio.load(files / f"v{ending}").shape == (6, 7, 8)
    out, err = capfd.readouterr()
    assert err == ""


def test_nan_in_a_file_names_the_file(tmp_path):
    data = torch.rand(3, 3, 3).numpy()
    data[1, 1, 1] = float("nan")
    import pyvista

    image = pyvista.ImageData(dimensions=(3, 3, 3))
    image.point_data["v"] = data.ravel()
    image.save(str(tmp_path / "nan.vti"))
    with pytest.raises(ValueError, match="nan.vti.*NaN"):
        tio.load(tmp_path / "nan.vti")


# -- command line -----------------------------------------------------------------------------------
def test_subcommand_typo_names_the_subcommand(capfd):
    line = one_line_error(capfd, "render", "--sceen", "x", word="dvr render: error: unrecognized arguments: --sceen")
    assert "--scene" in line


def test_version(capfd):
    rc, out, err = dvr(capfd, "--version")
    assert rc == 0 and toolkit.__version__ in out + err


def test_scenes_and_methods_have_one_line_descriptions(capfd):
    rc, out, _ = dvr(capfd, "scenes")
    lines = out.strip().splitlines()
    assert rc == 0 and len(lines) == len(toolkit.scenes.names())
    for name, line in zip(toolkit.scenes.names(), lines):
        assert line.split()[0] == name and len(line.split()) > 2
    rc, out, _ = dvr(capfd, "methods")
    lines = out.strip().splitlines()
    assert rc == 0 and [line.split()[0] for line in lines] == toolkit.methods()
    assert all(toolkit.methods.get(m).summary in line for m, line in zip(toolkit.methods(), lines))


@pytest.mark.parametrize("method", ["raycast", "splat"])
def test_method_options_are_listed_with_defaults(capfd, method):
    import dataclasses

    rc, out, _ = dvr(capfd, "methods", method)
    assert rc == 0
    rc, help_text, _ = dvr(capfd, "render", "--method", method, "--help")
    assert rc == 0
    for f in dataclasses.fields(toolkit.methods.get(method).options):
        assert f"{f.name} ({f.type}, default {f.default!r})" in out
        assert f"{f.name} ({f.type}, default {f.default!r})" in help_text
    assert "reconstruction" in out  # a description from the options docstring


@pytest.mark.parametrize("option, word", [("step=abc", "'step'"), ("block='0.5'", "'block'"),
                                          ("workers=nan", "'workers'"), ("step=None", "'step'"),
                                          ("chunk_rays=1e400", "'chunk_rays'")])
def test_unparseable_option_values_name_the_option(capfd, option, word):
    one_line_error(capfd, "render", "--scene", "gaussian_blob", "--size", 8, "--width", 8, "-o", option, word=word)


def test_make_options_coerces_by_field_type():
    from toolkit.render import make_options

    spec = toolkit.methods.get("raycast")
    opts = make_options(spec, {"step": "0.25", "block": 4.0, "workers": None})
    assert opts.step == 0.25 and opts.block == 4 and isinstance(opts.block, int)
    with pytest.raises(ValueError, match="'block'.*integer"):
        make_options(spec, {"block": 2.5})
    with pytest.raises(ValueError, match="'filter'.*string"):
        make_options(spec, {"filter": 3})


@pytest.mark.parametrize("args, word", [
    (("--fov", 0), "fov"), (("--fov", "nan"), "fov"), (("--fov", 1e-300), "fov"), (("--fov", 180), "fov"),
    (("--elevation", "inf"), "elevation"), (("--azimuth", "nan"), "azimuth"),
])
def test_camera_arguments_name_themselves(capfd, tmp_path, args, word):
    one_line_error(capfd, "render", "--scene", "gaussian_blob", "--size", 8, "--width", 8,
                   "--out", tmp_path / "x.png", *args, word=word)


@pytest.fixture
def no_render(monkeypatch):
    """Fail the test if anything renders: output checks must come first."""
    def boom(*a, **k):
        raise AssertionError("rendered before checking --out")
    monkeypatch.setattr(toolkit, "render", boom)


@pytest.mark.parametrize("target, word", [("afile/x.png", "is a file"), ("x.txt", ".png"),
                                          ("afile", ".png")])
def test_render_out_checked_before_rendering(capfd, tmp_path, no_render, target, word):
    (tmp_path / "afile").write_text("")
    one_line_error(capfd, "render", "--scene", "gaussian_blob", "--size", 8, "--out", tmp_path / target, word=word)


@pytest.mark.parametrize("command", ["compare", "bench", "lectures"])
def test_folder_outputs_checked_before_work(capfd, tmp_path, no_render, command):
    (tmp_path / "afile").write_text("")
    one_line_error(capfd, command, "--out", tmp_path / "afile" / "sub", word="is a file")
    one_line_error(capfd, command, "--out", tmp_path / "afile", word="is a file")


def test_render_into_an_existing_folder_writes_render_png(capfd, tmp_path):
    rc, out, err = dvr(capfd, "render", "--scene", "gaussian_blob", "--size", 8, "--width", 8, "-o", "step=1.0",
                       "--out", tmp_path)
    assert rc == 0, err
    assert (tmp_path / "render.png").stat().st_size > 50


def test_render_own_volume_and_tf(capfd, files, tmp_path):
    target = tmp_path / "own.png"
    rc, out, err = dvr(capfd, "render", "--volume", files / "v.nrrd", "--tf", "magma:0.2-0.9:0.5",
                       "--width", 12, "-o", "step=1.0", "--out", target)
    assert rc == 0, err
    assert target.stat().st_size > 50 and "v / raycast" in out


@pytest.mark.parametrize("spec", ["nope", "viridis:0.9-0.1", "viridis:x", "viridis:0.1-0.5:7", "missing.json"])
def test_bad_tf_specs_name_tf(capfd, files, spec):
    one_line_error(capfd, "render", "--volume", files / "v.nrrd", "--tf", spec, "--width", 8, word="--tf")


def test_scene_and_volume_together_are_refused(capfd, files):
    one_line_error(capfd, "render", "--scene", "sphere", "--volume", files / "v.nrrd", word="--volume")


def test_keyboard_interrupt_is_one_line(capfd, monkeypatch):
    def interrupted(args):
        raise KeyboardInterrupt
    monkeypatch.setattr(cli, "_run", interrupted)
    rc, out, err = dvr(capfd, "scenes")
    assert rc == 130 and err.strip() == "dvr: interrupted"


def test_explore_without_its_extra(capfd, monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "toolkit.explore", None)  # import fails with ImportError
    monkeypatch.delattr(toolkit, "explore", raising=False)
    line = one_line_error(capfd, "explore", "--no-browser", word="explore")
    assert 'pip install -e ".[explore]"' in line


def test_explore_arguments_reach_serve(capfd, monkeypatch):
    import sys
    import types

    seen = {}
    fake = types.ModuleType("toolkit.explore")
    fake.serve = lambda **kw: seen.update(kw)
    monkeypatch.setitem(sys.modules, "toolkit.explore", fake)
    monkeypatch.setattr(toolkit, "explore", fake, raising=False)  # an earlier import bound the real one
    rc, _, err = dvr(capfd, "explore", "--scene", "sphere", "--tf", "viridis", "--port", 9000, "--no-browser")
    assert rc == 0, err
    assert seen == {"scene": "sphere", "volume": None, "tf": "viridis", "port": 9000, "open_browser": False}


def test_bench_and_compare_receive_the_users_volume(capfd, monkeypatch, files, tmp_path):
    import toolkit.bench as bench

    calls = {}
    monkeypatch.setattr(bench, "run_bench", lambda **kw: calls.setdefault("bench", kw))
    monkeypatch.setattr(bench, "compare", lambda scene, **kw: calls.setdefault("compare", (scene, kw)))
    rc, _, err = dvr(capfd, "bench", "--quick", "--volume", files / "v.nii", "--size", 24, "--width", 32,
                     "--tf", "bone:0.1-0.9", "--out", tmp_path / "b")
    assert rc == 0, err
    assert calls["bench"] == {"quick": True, "out": str(tmp_path / "b"), "volume": str(files / "v.nii"),
                              "size": 24, "width": 32, "tf": "bone:0.1-0.9"}
    rc, _, err = dvr(capfd, "compare", "--volume", files / "v.nii", "--width", 16, "--out", tmp_path / "c")
    assert rc == 0, err
    scene, kw = calls["compare"]
    assert isinstance(scene, toolkit.Scene) and scene.volume.shape == (6, 7, 8) and scene.camera.width == 16
    assert kw["out"] == str(tmp_path / "c") and kw["width"] == 16
    one_line_error(capfd, "bench", "--volume", files / "nope.nii", "--out", tmp_path / "b", word="--volume")
    one_line_error(capfd, "bench", "--tf", "viridis", "--out", tmp_path / "b", word="--tf")


def test_nifti_header_claiming_huge_dims_is_refused(tmp_path):
    nib = pytest.importorskip("nibabel")
    import struct

    import numpy as np

    nib.save(nib.Nifti1Image(np.zeros((2, 2, 2), np.float32), np.eye(4)), str(tmp_path / "big.nii"))
    raw = bytearray((tmp_path / "big.nii").read_bytes())
    struct.pack_into("<8h", raw, 40, 3, 30000, 30000, 30000, 1, 1, 1, 1)  # dim[0..7]
    (tmp_path / "big.nii").write_bytes(bytes(raw))
    with pytest.raises(ValueError, match="big.nii.*max_voxels"):
        tio.load(tmp_path / "big.nii")
