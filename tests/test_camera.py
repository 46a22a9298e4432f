import math

import pytest
import torch

import toolkit
from toolkit.camera import ray_box


def test_axes_and_pixel_mapping_orthographic():
    cam = toolkit.Camera.look_at((0, 0, 5), (0, 0, 0), (0, 1, 0), width=4, height=2, view_height=2.0)
    assert cam.forward == pytest.approx((0, 0, -1))
    assert cam.right == pytest.approx((1, 0, 0))   # forward x up
    assert cam.up == pytest.approx((0, 1, 0))
    o, d = cam.rays(torch.float64)
    # pixel (row 0, col 0): x = (0.5/4 - 0.5)*2*4/2 = -1.5, y = (0.5 - 0.5/2)*2 = 0.5
    assert o[0, 0].tolist() == pytest.approx([-1.5, 0.5, 5.0])
    assert d[0, 0].tolist() == pytest.approx([0, 0, -1])


def test_project_inverts_rays():
    for fov in (None, 40.0):
        cam = toolkit.Camera.look_at((1, 2, 6), (0, 0, 0), (0, 1, 0), width=7, height=5, fov=fov)
        o, d = cam.rays(torch.float64)
        pts = o + 3.0 * d
        pix = cam.project(pts)
        rows, cols = torch.meshgrid(torch.arange(5.0), torch.arange(7.0), indexing="ij")
        assert torch.allclose(pix[..., 0], cols.double(), atol=1e-9)
        assert torch.allclose(pix[..., 1], rows.double(), atol=1e-9)


def test_orbit_frames_the_bounding_sphere_from_every_side():
    vol = toolkit.Volume(torch.zeros(5, 9, 17), spacing=(1, 1, 1))
    for az in (0, 45, 130):
        cam = toolkit.Camera.orbit(vol, az, 20, width=64, height=64)
        assert cam.view_height == pytest.approx(2 * vol.radius)
        cam_p = toolkit.Camera.orbit(vol, az, 20, width=64, height=64, fov=30)
        dist = math.dist(cam_p.eye, vol.center.tolist())
        assert dist * math.sin(math.radians(15)) == pytest.approx(vol.radius)


@pytest.mark.parametrize("kwargs, match", [
    (dict(eye=(0, 0, 0), target=(0, 0, 0)), "eye and target"),
    (dict(eye=(0, 0, 1), target=(0, 0, 0), up=(0, 0, 1)), "up"),
    (dict(eye=(0, 0, 1), target=(0, 0, 0), width=0), "width"),
    (dict(eye=(0, 0, 1), target=(0, 0, 0), height=-2), "height"),
    (dict(eye=(0, 0, 1), target=(0, 0, 0), fov=180), "fov"),
])
def test_degenerate_camera(kwargs, match):
    with pytest.raises(ValueError, match=match):
        toolkit.Camera.look_at(**kwargs)


def test_ray_box_axis_parallel_edges_and_corners():
    lo, hi = torch.zeros(3, dtype=torch.float64), torch.ones(3, dtype=torch.float64)
    o = torch.tensor([[0.5, 0.5, -1], [0.0, 0.0, -1], [1.0, 1.0, -1], [0.0, 0.5, -1], [1.5, 0.5, -1],
                      [0.0, 0.0, -1]], dtype=torch.float64)
    d = torch.tensor([[0, 0, 1], [0, 0, 1], [0, 0, 1], [0, 0, 1], [0, 0, 1], [1, 1, 1]], dtype=torch.float64)
    t0, t1 = ray_box(o, d, lo, hi)
    assert not torch.isnan(t0).any() and not torch.isnan(t1).any()
    assert (t0[:4] == 1).all() and (t1[:4] == 2).all()     # through the middle, edges and corners
    assert t0[4] > t1[4]                                    # outside the slab: a miss
    assert t0[5] == pytest.approx(1.0) and t1[5] == pytest.approx(1.0)  # touches only the corner


@pytest.mark.parametrize("kw, word", [
    (dict(fov=0), "fov"), (dict(fov=180), "fov"), (dict(fov=float("nan")), "fov"), (dict(fov=1e-300), "fov"),
    (dict(fov="wide"), "fov"), (dict(elevation=float("inf")), "elevation"), (dict(azimuth=float("nan")), "azimuth"),
])
def test_orbit_bad_angles_name_the_argument(kw, word):
    vol = toolkit.Volume(torch.zeros(4, 4, 4))
    with pytest.raises(ValueError, match=word):
        toolkit.Camera.orbit(vol, **kw)


def test_look_at_far_eye_names_eye_not_up():
    with pytest.raises(ValueError, match="eye must lie within"):
        toolkit.Camera.look_at((1e300, 1e300, 1e300), (0, 0, 0))
    with pytest.raises(ValueError, match="fov"):
        toolkit.Camera.look_at((0, 0, 5), (0, 0, 0), fov=0)
    cam = toolkit.Camera.orbit(toolkit.Volume(torch.zeros(4, 4, 4)), fov=1e-3)  # narrow but fine
    assert all(math.isfinite(v) for v in cam.eye)


def test_ray_box_without_zero_components_matches_the_masked_path():
    """Rays with no zero direction component take the unmasked quotients: the same results, bit
    for bit, as when another ray's zero component sends the whole batch down the masked path."""
    g = torch.Generator().manual_seed(3)
    o = torch.rand(64, 3, generator=g, dtype=torch.float64) * 4 - 2
    d = torch.rand(64, 3, generator=g, dtype=torch.float64) - 0.5
    d[d == 0] = 0.25
    lo, hi = torch.zeros(3, dtype=torch.float64), torch.ones(3, dtype=torch.float64)
    fast = ray_box(o, d, lo, hi)
    o2, d2 = torch.cat([o, o[:1]]), torch.cat([d, torch.tensor([[0.0, 1.0, 1.0]], dtype=torch.float64)])
    masked = ray_box(o2, d2, lo, hi)
    assert torch.equal(fast[0], masked[0][:64]) and torch.equal(fast[1], masked[1][:64])
