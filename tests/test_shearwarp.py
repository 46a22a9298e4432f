"""Shear-warp (Lacroute & Levoy 1994): agrees with the ray caster, picks the principal axis right,
handles anisotropic spacing and perspective, and refuses what it does not support.

The oracle is the ray caster at step 0.25 (``toolkit.render(scene, "raycast", step=0.25)``).
"""
from __future__ import annotations

import math

import pytest
import torch

import toolkit
from toolkit.metrics import ssim
from toolkit.methods.shearwarp import ShearWarpOptions

SSIM_MIN = 0.97


def _raycast(scene, **opts):
    return toolkit.render(scene, "raycast", step=0.25, **opts)


def _blob(azimuth=30.0, elevation=20.0, **changes):
    return toolkit.scenes.load("gaussian_blob", size=32, width=64, azimuth=azimuth,
                               elevation=elevation, **changes)


def test_registered_as_hybrid():
    assert "shearwarp" in toolkit.methods()
    spec = toolkit.methods.get("shearwarp")
    assert spec.family == "hybrid"
    assert spec.options is ShearWarpOptions


# -- agreement with the ray caster -----------------------------------------------------------------
# both sides of 45 degrees, where the principal axis switches from z to x
BLOB_VIEWS = [(30, 20, "z"), (40, 10, "z"), (50, 10, "x"), (44, 0, "z"), (46, 0, "x"), (0, 0, "z"),
              (135, -30, "x"), (200, 60, "y")]


@pytest.mark.parametrize("azimuth, elevation, axis", BLOB_VIEWS)
def test_gaussian_blob_matches_raycast(azimuth, elevation, axis):
    scene = _blob(azimuth, elevation)
    res = toolkit.render(scene, "shearwarp")
    assert res.stats.counters["principal_axis"] == axis
    assert ssim(res.image, _raycast(scene).image) >= SSIM_MIN
    assert res.image.shape == (64, 64, 3) and res.alpha.shape == (64, 64)


# nested shells at 48^3 are thin (sigma ~ 0.6 voxel): one sample per slice under-samples them
# along the ray, so these use two samples per slice spacing (trilinear in-between slices)
SHELL_VIEWS = [(30, 20), (40, 10), (50, 10), (44, 0), (46, 0), (0, 0)]


@pytest.fixture(scope="module")
def shells():
    out = {}
    for az, el in SHELL_VIEWS:
        scene = toolkit.scenes.load("nested_shells", size=48, width=128, azimuth=az, elevation=el)
        out[az, el] = (scene, _raycast(scene).image)
    return out


@pytest.mark.parametrize("azimuth, elevation", SHELL_VIEWS)
def test_nested_shells_match_raycast(shells, azimuth, elevation):
    scene, ref = shells[azimuth, elevation]
    res = toolkit.render(scene, "shearwarp", slice_oversampling=2)
    assert res.stats.counters["sample_planes"] == 2 * 48 - 1
    assert ssim(res.image, ref) >= SSIM_MIN


def test_slice_oversampling_improves_thin_shells(shells):
    scene, ref = shells[44, 0]
    one = ssim(toolkit.render(scene, "shearwarp").image, ref)
    two = ssim(toolkit.render(scene, "shearwarp", slice_oversampling=2).image, ref)
    assert two > one


def test_oversampled_planes_cached_or_per_chunk_agree(shells, monkeypatch):
    """The in-between planes come from the cache or are interpolated per chunk: same image."""
    import toolkit.methods.shearwarp as sw
    scene, _ = shells[30, 20]
    cached = toolkit.render(scene.replace(shading=True), "shearwarp", slice_oversampling=3)
    monkeypatch.setattr(sw, "_PLANES_MAX", 0)
    fresh = toolkit.scenes.load("nested_shells", size=48, width=128, azimuth=30, elevation=20, shading=True)
    per_chunk = toolkit.render(fresh, "shearwarp", slice_oversampling=3)
    assert float((cached.image - per_chunk.image).abs().max()) < 1e-3


def test_principal_axis_switch_is_continuous():
    """44 and 46 degrees factor along different axes but show (mirror-)similar images."""
    a = toolkit.render(_blob(44, 0), "shearwarp")
    b = toolkit.render(_blob(46, 0), "shearwarp")
    assert (a.stats.counters["principal_axis"], b.stats.counters["principal_axis"]) == ("z", "x")
    # the blob is symmetric: the two views differ by a tiny rotation only
    assert ssim(a.image, b.image) >= 0.99


def test_axis_parallel_view():
    vol = _blob().volume
    tf = _blob().transfer
    cam = toolkit.Camera.look_at((0.0, 0.0, 3.0), (0.0, 0.0, 0.0), width=64, height=64, view_height=2.5)
    scene = toolkit.Scene(volume=vol, transfer=tf, camera=cam)
    res = toolkit.render(scene, "shearwarp")
    assert res.stats.counters["principal_axis"] == "z"
    assert ssim(res.image, _raycast(scene).image) >= 0.99
    # no shear: the intermediate image resolves the image's pixels 1:1
    assert res.stats.counters["slices"] == 32


def test_anisotropic_spacing_picks_axis_in_index_space():
    """World-dominant z is not the principal axis when z is sampled 3x coarser: the index-space
    direction forward / spacing decides."""
    d, h, w = 12, 32, 32
    spacing = (1.0, 1.0, 3.0)
    ext = [(w - 1) * spacing[0], (h - 1) * spacing[1], (d - 1) * spacing[2]]
    origin = [-e / 2 for e in ext]
    probe = toolkit.Volume(torch.zeros(d, h, w), spacing=spacing, origin=origin)
    pts = probe.grid_points() / (max(ext) / 2)
    vol = toolkit.Volume(toolkit.scenes.gaussian_blob_field(pts).float(), spacing=spacing, origin=origin)
    tf = _blob().transfer
    fwd = torch.tensor([1.0, 0.0, 1.5]) / math.sqrt(1 + 1.5 ** 2)   # world: z dominant
    eye = vol.center - 3 * vol.radius * fwd.double()
    cam = toolkit.Camera.look_at(eye.tolist(), vol.center.tolist(), width=64, height=56,
                                 view_height=2.2 * vol.radius)
    scene = toolkit.Scene(volume=vol, transfer=tf, camera=cam)
    res = toolkit.render(scene, "shearwarp")
    assert res.stats.counters["principal_axis"] == "x"         # index space: (1, 0, 0.5)
    assert res.stats.counters["slices"] == w
    assert ssim(res.image, _raycast(scene).image) >= SSIM_MIN
    for az, el in ((30, 20), (80, 5), (10, 70)):
        s2 = scene.replace(camera=toolkit.Camera.orbit(vol, az, el, width=64, height=56))
        assert ssim(toolkit.render(s2, "shearwarp").image, _raycast(s2).image) >= SSIM_MIN


def test_shaded_matches_raycast_and_reports_stages():
    scene = toolkit.scenes.load("sphere", size=32, width=64, shading=True)
    res = toolkit.render(scene, "shearwarp")
    assert {"gradient", "shading"} <= set(res.stats.stages)
    assert ssim(res.image, _raycast(scene).image) >= SSIM_MIN
    plain = toolkit.render(scene.replace(shading=None), "shearwarp")
    assert "gradient" not in plain.stats.stages and "shading" not in plain.stats.stages
    assert not torch.allclose(plain.image, res.image)


def test_pre_classification_matches_raycast_pre():
    scene = _blob(shading=True)
    res = toolkit.render(scene, "shearwarp", classification="pre")
    assert ssim(res.image, _raycast(scene, classification="pre").image) >= SSIM_MIN


@pytest.mark.parametrize("op", ["mip", "minip", "average", "xray"])
def test_profile_operators_match_raycast(op):
    scene = _blob(compositing=op)
    res = toolkit.render(scene, "shearwarp")
    assert ssim(res.image, _raycast(scene).image) >= SSIM_MIN


def test_perspective_matches_raycast():
    scene = _blob(fov=40)
    res = toolkit.render(scene, "shearwarp")
    assert ssim(res.image, _raycast(scene).image) >= SSIM_MIN
    shaded = toolkit.scenes.load("sphere", size=32, width=64, fov=40, shading=True)
    assert ssim(toolkit.render(shaded, "shearwarp").image, _raycast(shaded).image) >= SSIM_MIN


def test_zoomed_view_uses_only_the_visible_part():
    scene = _blob()
    cam = toolkit.Camera.look_at((2.0, 1.0, 3.0), (0.1, 0.0, 0.0), width=80, height=56, view_height=0.8)
    zoomed = scene.replace(camera=cam)
    res = toolkit.render(zoomed, "shearwarp")
    assert ssim(res.image, _raycast(zoomed).image) >= SSIM_MIN


# -- closed forms ------------------------------------------------------------------------------------
def test_homogeneous_slab_beer_lambert():
    """A constant medium: the trapezoid weights make the opacity exact, 1 - (1 - a)^(L / unit)."""
    n = 21
    vol = toolkit.Volume(torch.full((n, n, n), 0.5), spacing=(0.1, 0.1, 0.1), origin=(-1, -1, -1))
    a = 0.05
    tf = toolkit.TransferFunction1D([(0.0, 1.0, 1.0, 1.0, a), (1.0, 1.0, 1.0, 1.0, a)])
    for azimuth in (0.0, 20.0):
        cam = toolkit.Camera.orbit(vol, azimuth, 0.0, width=33, height=33)
        scene = toolkit.Scene(volume=vol, transfer=tf, camera=cam)
        res = toolkit.render(scene, "shearwarp", early_termination=None)
        length = 2.0 / math.cos(math.radians(azimuth))        # the centre ray, face to face
        expected = 1 - (1 - a) ** (length / 0.1)
        assert abs(float(res.alpha[16, 16]) - expected) < 2e-3


def test_xray_line_integral_of_gaussian():
    """Through the blob's centre: grey = 1 - exp(-sigma sqrt(2 pi))."""
    scene = toolkit.scenes.load("gaussian_blob", size=48, width=65, azimuth=0, elevation=0,
                                compositing="xray")
    res = toolkit.render(scene, "shearwarp")
    expected = 1 - math.exp(-0.25 * math.sqrt(2 * math.pi))
    assert abs(float(res.image[32, 32, 0]) - expected) < 5e-3


# -- knobs and counters ----------------------------------------------------------------------------
@pytest.mark.parametrize("name, fraction", [("small_blobs", 0.4), ("sphere", 0.6)])
def test_skipping_and_termination_do_not_change_the_image(name, fraction):
    """small_blobs: mostly empty space; sphere: its TF is non-zero for every value above the data
    minimum, so only cells whose corners all sit at the minimum are empty."""
    scene = toolkit.scenes.load(name, size=40, width=96)
    exact = toolkit.render(scene, "shearwarp", skip_empty=False, early_termination=None)
    fast = toolkit.render(scene, "shearwarp")
    assert "skipping" in fast.stats.stages and "skipping" not in exact.stats.stages
    assert fast.stats.samples < fraction * exact.stats.samples
    assert fast.stats.counters["tile_chunks_empty"] > 0
    assert float((fast.image - exact.image).abs().max()) < 2e-3


def test_early_termination_counts_and_bounds_the_error():
    scene = toolkit.scenes.load("sphere", size=40, width=96).replace(
        transfer=toolkit.TransferFunction1D([(0.0, 1.0, 1.0, 1.0, 0.0), (1.0, 0.9, 0.8, 0.7, 0.6)]))
    full = toolkit.render(scene, "shearwarp", early_termination=None, tile=8)
    early = toolkit.render(scene, "shearwarp", early_termination=0.95, chunk_slices=4, tile=8)
    assert early.stats.counters["tile_chunks_terminated"] > 0
    assert early.stats.samples < full.stats.samples
    assert float((early.image - full.image).abs().max()) < 0.06


def test_working_set_knobs_do_not_change_the_image():
    scene = _blob(shading=True)
    ref = toolkit.render(scene, "shearwarp", early_termination=None)
    for opts in ({"chunk_slices": 3}, {"tile": 8}, {"chunk_slices": 64, "tile": 32}):
        res = toolkit.render(scene, "shearwarp", early_termination=None, **opts)
        assert float((res.image - ref.image).abs().max()) < 1e-5


def test_counters_and_frame_coherence():
    scene = _blob(shading=True)
    first = toolkit.render(scene, "shearwarp")
    again = toolkit.render(scene, "shearwarp")
    c = again.stats.counters
    assert c["slices"] == 32 and c["sample_planes"] == 32
    assert again.stats.samples > 0 and c["tile_chunks_sampled"] > 0
    assert first.stats.precompute_seconds > 0 and again.stats.precompute_seconds == 0
    assert torch.equal(first.image, again.image)
    finer = toolkit.render(scene, "shearwarp", intermediate_scale=2.0)
    assert finer.stats.counters["intermediate_width"] > 1.8 * c["intermediate_width"]


# -- what it refuses -----------------------------------------------------------------------------
def test_unsupported_operator_names_the_supported_ones():
    with pytest.raises(ValueError, match="alpha, mip, minip, average, xray"):
        toolkit.render(_blob(compositing="first_hit"), "shearwarp")


def test_post_classification_needs_a_1d_tf():
    tf2 = toolkit.TransferFunction2D([(0.5, 1.0, 1.0, 1.0, 0.5)], width=0.2)
    scene = _blob(transfer=tf2)
    with pytest.raises(ValueError, match="classification='pre'"):
        toolkit.render(scene, "shearwarp")
    res = toolkit.render(scene, "shearwarp", classification="pre")
    assert ssim(res.image, _raycast(scene, classification="pre").image) >= SSIM_MIN


def test_pre_classification_is_for_alpha_only():
    with pytest.raises(ValueError, match="alpha"):
        toolkit.render(_blob(compositing="mip"), "shearwarp", classification="pre")


@pytest.mark.parametrize("opts", [{"intermediate_scale": 0}, {"classification": "pre_weighted"},
                                  {"chunk_slices": 0}, {"tile": 1}, {"slice_oversampling": 0},
                                  {"early_termination": 1.5}, {"bogus": 1}])
def test_bad_options(opts):
    with pytest.raises(ValueError):
        toolkit.render(_blob(), "shearwarp", **opts)


def test_camera_inside_the_volume_is_refused():
    scene = _blob()
    inside = toolkit.Camera.look_at((0.0, 0.0, 0.5), (0.0, 0.0, -1.0), width=32, height=32, fov=60)
    with pytest.raises(ValueError, match="in front of the camera"):
        toolkit.render(scene.replace(camera=inside), "shearwarp")
    cut = toolkit.Camera.look_at((0.0, 0.0, 0.5), (0.0, 0.0, -1.0), width=32, height=32, view_height=2.0)
    with pytest.raises(ValueError, match="in front of the camera"):
        toolkit.render(scene.replace(camera=cut), "shearwarp")


def test_volume_behind_the_camera_draws_nothing():
    scene = _blob()
    away = toolkit.Camera.look_at((0.0, 0.0, 3.0), (0.0, 0.0, 6.0), width=32, height=32, view_height=2.0)
    res = toolkit.render(scene.replace(camera=away, background=(0.2, 0.3, 0.4)), "shearwarp")
    assert float(res.alpha.max()) == 0 and res.stats.samples == 0
    assert torch.allclose(res.image, torch.tensor([0.2, 0.3, 0.4]).expand(32, 32, 3))


def test_flat_volume_is_refused():
    scene = _blob()
    flat = toolkit.Volume(torch.rand(1, 8, 8))
    with pytest.raises(ValueError, match="at least 2 samples"):
        cam = toolkit.Camera.orbit(flat, 10, 10, width=16, height=16)
        toolkit.render(scene.replace(volume=flat, camera=cam), "shearwarp")
