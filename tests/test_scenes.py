import pytest
import torch

import toolkit


# scenes built from files (no analytic field): pyvista's frog and nilearn's MNI152 template
REAL = {"frog", "frog_two_level", "frog_styles", "mni_brain", "mni_brain_fuzzy"}


@pytest.mark.parametrize("name", toolkit.scenes.names(hard=False))  # hard cases: test_hard_cases.py
def test_every_scene_loads_and_renders(name):
    try:
        scene = toolkit.scenes.load(name, size=16 if name not in REAL else 32, width=16)
    except ValueError as exc:  # real data whose package is not installed
        pytest.skip(str(exc))
    assert (scene.volume.field is not None) == (name not in REAL)
    res = toolkit.render(scene, "raycast", step=1.0)
    assert torch.isfinite(res.image).all() and res.alpha.max() > 0


def test_field_matches_grid_samples():
    scene = toolkit.scenes.load("marschner_lobb", size=21)
    vol = scene.volume
    assert torch.allclose(vol.field(vol.grid_points()).float(), vol.data, atol=1e-6)
    assert vol.shape == (21, 21, 21)
    assert toolkit.scenes.load("marschner_lobb").volume.shape == (41, 41, 41)


def test_unknown_scene():
    with pytest.raises(ValueError, match="available scenes"):
        toolkit.scenes.load("nope")


def test_frog_has_labels_on_the_grid():
    scene = toolkit.scenes.load("frog", size=64)
    vol = scene.volume
    assert vol.labels is not None and vol.labels.shape == vol.data.shape
    assert max(vol.shape) <= 64 and vol.spacing[2] == 1.5 * vol.spacing[0]  # anisotropic like the file
    assert "labels" in scene.transfer.needs


def test_every_scene_is_real_or_analytic():
    assert REAL <= set(toolkit.scenes.names(hard=False))


def test_the_benchmark_keeps_its_explicit_scene_list():
    """Zoo scenes are for pictures and tests; the suite's scenes stay the ones it names."""
    from toolkit import bench

    assert set(bench.default_scenes()) <= set(bench.BASE_SCENES) | set(bench.REAL_SCENES) | set(
        toolkit.scenes.names(hard=True)) | {"small_blobs"}
    assert not {"torus_curvature", "marschner_lobb_curvature", "frog_two_level", "frog_styles",
                "mni_brain_fuzzy"} & set(bench.default_scenes())


def test_parse_tf_forms(tmp_path):
    vol = toolkit.Volume(torch.linspace(10.0, 20.0, 64).reshape(4, 4, 4))
    ramp = toolkit.scenes.parse_tf("viridis:0.2-0.8", vol)
    assert ramp.domain == pytest.approx((12.0, 18.0))
    a = ramp.classify(torch.tensor([11.0, 12.0, 15.0, 18.0, 19.0], dtype=torch.float64))[:, 3]
    assert a[0] == 0 and a[1] == 0 and 0 < a[2] < a[3] and a[3] == a[4]
    strong = toolkit.scenes.parse_tf("magma:0.3-1.0:0.6", vol)
    assert float(strong.points[-1, 4]) == pytest.approx(0.6)
    assert toolkit.scenes.parse_tf("viridis", vol).domain[1] <= 20.0
    path = tmp_path / "tf.json"
    path.write_text("[[0, 0, 0, 0, 0], [1, 1, 0.5, 0, 0.4]]")
    pts = toolkit.scenes.parse_tf(str(path), vol)
    assert pts.points.tolist() == [[0, 0, 0, 0, 0], [1, 1, 0.5, 0, 0.4]]
    for bad in ("[[0, 1]]", "not json", "[[1, 0, 0, 0, 0], [0, 0, 0, 0, 0]]"):
        path.write_text(bad)
        with pytest.raises(ValueError, match="--tf"):
            toolkit.scenes.parse_tf(str(path), vol)


def test_from_volume_default_tf_shows_the_structure(tmp_path):
    scene = toolkit.scenes.load("gaussian_blob", size=16)
    path = toolkit.io.save(scene.volume, tmp_path / "blob.nrrd")
    own = toolkit.scenes.from_volume(path, width=16)
    assert own.volume.shape == (16, 16, 16) and own.camera.width == own.camera.height == 16
    lo, hi = toolkit.scenes.histogram_ramp(own.volume)
    assert own.volume.value_range[0] < lo < hi <= own.volume.value_range[1]
    res = toolkit.render(own, "raycast", step=1.0)
    assert 0.5 < float(res.alpha.max()) <= 1.0 and float(res.alpha[0, 0]) < 0.05   # blob opaque, corner clear
    mip = toolkit.scenes.from_volume(own.volume, width=16, compositing="mip", transfer=None)
    assert float(toolkit.render(mip, "raycast", step=1.0).image.max()) > 0.5
    with pytest.raises(ValueError, match="volume"):
        toolkit.scenes.from_volume(42)


@pytest.mark.parametrize("op", ["mip", "average", "minip"])
def test_profile_operators_get_a_visible_tf(op):
    base = toolkit.scenes.load("gaussian_blob", size=16, width=16)
    switched = toolkit.scenes.load("gaussian_blob", size=16, width=16, compositing=op)
    assert switched.transfer is not base.transfer
    image = toolkit.render(switched, "raycast", step=1.0).image
    if op == "mip":
        assert float(image.max()) > 0.8   # was 38/255 with the alpha TF
    elif op == "average":
        assert float(image.max()) > 0.3
    # the scene at its own operator keeps its TF (and so its image)
    assert toolkit.scenes.load("gaussian_blob", size=16).transfer.key == base.transfer.key
    explicit = toolkit.scenes.load("gaussian_blob", size=16, compositing=op, transfer=base.transfer)
    assert explicit.transfer is base.transfer


def test_describe_is_one_line_per_scene():
    for name in toolkit.scenes.names():
        text = toolkit.scenes.describe(name)
        assert text and "\n" not in text and len(text) <= 100
