"""Two-level volume rendering: an operator per labelled region, regions composited along the ray."""
import pytest
import torch

import toolkit
from toolkit.metrics import max_abs_diff


def _labelled_blob():
    scene = toolkit.scenes.load("gaussian_blob", size=32, width=40)
    vol = scene.volume
    r = torch.linalg.vector_norm(vol.grid_points(), dim=-1)
    labels = (r < 0.5).long() + (r < 0.25).long()  # 0 outside, 1 shell, 2 core
    lv = toolkit.Volume(vol.data, spacing=vol.spacing, origin=vol.origin, labels=labels, field=vol.field)
    return scene.replace(volume=lv), labels


def test_all_regions_alpha_is_plain_alpha():
    scene, _ = _labelled_blob()
    plain = toolkit.render(scene, "raycast")
    two = toolkit.render(scene.replace(compositing=toolkit.TwoLevel({1: "alpha", 2: "alpha"})), "raycast")
    assert max_abs_diff(plain.image, two.image) < 1e-5


def test_mip_in_one_region_is_mip_of_the_masked_volume():
    scene, labels = _labelled_blob()
    vol = scene.volume
    masked = toolkit.Volume(vol.data * (labels == 2), spacing=vol.spacing, origin=vol.origin)
    plain = toolkit.render(scene.replace(volume=masked, compositing="mip"), "raycast")
    two = toolkit.render(scene.replace(compositing=toolkit.TwoLevel({2: "mip"}, default=None)), "raycast")
    o, d = scene.camera.rays(torch.float64)
    closest = torch.linalg.vector_norm(torch.linalg.cross(o, d, dim=-1), dim=-1)
    inner = closest < 0.18  # rays through the core's middle (its boundary mixes masked zeros in)
    assert inner.sum() > 4
    assert float((plain.image - two.image).abs()[inner].max()) < 1e-5
    assert float(two.alpha[closest > 0.3].max()) == 0.0  # the other regions are left out


def test_mixed_operators_render_and_bad_input_is_refused():
    scene, _ = _labelled_blob()
    op = toolkit.TwoLevel({1: "average", 2: "mip"}, default="alpha")
    res = toolkit.render(scene.replace(compositing=op), "raycast")
    assert torch.isfinite(res.image).all() and res.alpha.max() > 0
    with pytest.raises(ValueError, match="operators"):
        toolkit.TwoLevel({1: "first_hit"})
    with pytest.raises(ValueError, match="labelled volume"):
        toolkit.scenes.load("gaussian_blob", size=8, width=8, compositing=op)
