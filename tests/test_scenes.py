import pytest
import torch

import toolkit


@pytest.mark.parametrize("name", toolkit.scenes.names())
def test_every_scene_loads_and_renders(name):
    scene = toolkit.scenes.load(name, size=16, width=16)
    assert scene.volume.field is not None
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
