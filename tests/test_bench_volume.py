"""Own data: ``run_bench(volume=FILE)`` benchmarks that volume alone, resampled to the size asked
for (said in the log and the report), at the width asked for; ``compare`` takes a ready Scene."""
import json

import pytest
import torch

import toolkit
from toolkit import bench

TINY = dict(reference_step=0.5, repeats=1, slow_repeats=1, thumbnail=12, effects=False, scaling_widths=(),
            sweeps={"raycast": {"step": (1.0,)}}, combos={}, methods=["raycast"], progress=False)


@pytest.fixture
def blob_file(tmp_path):
    pytest.importorskip("toolkit.io")
    g = torch.linspace(-1, 1, 10)
    z, y, x = torch.meshgrid(g, g, g, indexing="ij")
    vol = toolkit.Volume(100 * torch.exp(-(x * x + y * y + z * z) * 3), spacing=(1.0, 1.0, 2.0))
    return toolkit.io.save(vol, tmp_path / "my-blob.nrrd")


def test_own_volume_alone_resampled_and_said(blob_file, tmp_path, capsys):
    out = tmp_path / "out"
    rows = bench.run_bench(quick=True, out=out, volume=blob_file, size=5, width=14, scaling_sizes=(3, 5, 8), **TINY)
    assert {r["scene"] for r in rows if r.get("scene")} == {"my_blob"}  # not the catalogue
    sweep = [r for r in rows if r["kind"] == "sweep" and r["supported"]]
    assert sweep and all(r["shape"] == [5, 5, 5] and r["width"] == 14 for r in sweep)
    assert all(r["resampled_from"] == [10, 10, 10] for r in sweep)
    err = capsys.readouterr().err
    assert "own volume my_blob: the file's 10×10×10 resampled to 5×5×5 (block means), image 14×14" in err
    report = (out / "report.md").read_text()
    assert "Volume 5×5×5 (resampled from the file's 10×10×10, block means), image 14×14" in report
    # size 3 resamples 10 -> 3; size 8 comes out at 5 again (block means of 2): not run twice
    scaling = [r for r in rows if r["kind"] == "scaling"]
    assert sorted(tuple(r["shape"]) for r in scaling) == [(3, 3, 3)]


def test_own_volume_with_a_transfer_function(blob_file, tmp_path):
    tf = toolkit.TransferFunction1D([(0.0, 1.0, 0.0, 0.0, 0.0), (100.0, 1.0, 0.0, 0.0, 0.5)])
    rows = bench.run_bench(quick=True, out=tmp_path / "o", volume=str(blob_file), size=6, width=10, tf=tf,
                           scaling_sizes=(), **TINY)
    ref = next(r for r in rows if r["kind"] == "reference")
    assert ref["supported"] and ref["transfer"] == "TransferFunction1D"
    assert all(r["ssim"] > 0.5 for r in rows if r["kind"] == "sweep" and r["supported"])


def test_compare_takes_a_ready_scene(tmp_path):
    vol = toolkit.scenes.load("gaussian_blob", size=16).volume
    scene = toolkit.Scene(volume=vol, transfer=toolkit.scenes.load("gaussian_blob", size=8).transfer,
                          camera=toolkit.Camera.orbit(vol, 10, 10, width=12, height=10), name="mine")
    rows = bench.compare(scene, size=8, out=tmp_path, vtk=False, repeats=1, methods=["raycast"], progress=False)
    assert [r["method"] for r in rows] == ["raycast", "reference"] and 0 < rows[0]["ssim"] <= 1
    assert json.loads((tmp_path / "results.json").read_text().replace("Infinity", "1e999"))["scene"] == "mine"
    small = bench.resolve_scene(scene, size=8)
    assert small.volume.shape == (8, 8, 8) and small.camera is scene.camera  # resampled, same view
    assert bench.resolve_scene(scene) is scene
    with pytest.raises(ValueError, match="scene must be a scene name or a toolkit.Scene"):
        bench.compare(42, out=tmp_path)


def test_resampling_keeps_label_volumes_labels():
    from toolkit.bench.sources import downsample

    data = torch.zeros(8, 8, 8)
    data[:, :, 3:] = 3.0  # a border inside a 2-block: a mean would make label 1.5
    lab = toolkit.Volume(data, labels=data.to(torch.int64))
    small = downsample(lab, 4)
    assert set(small.data.unique().tolist()) <= {0.0, 3.0} and small.labels is not None  # no invented label
    smooth = downsample(toolkit.Volume(data), 4)
    assert smooth.labels is None and 1.5 in smooth.data.unique().tolist()
    assert small.shape == smooth.shape == (4, 4, 4)
