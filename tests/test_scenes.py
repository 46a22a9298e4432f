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
