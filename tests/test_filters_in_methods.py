"""The reconstruction filters inside the methods: each method samples through them (or refuses).

Oracle: ``method="reference"`` with ``use_field=False`` samples the same grid with the same filter
exactly in float64 (the prefiltered filters over their coefficients), on the same sample lattice, so
a method's image with a filter must match the reference's image with that filter. Against the
analytic reference (``use_field=True``, the default) the interpolating filters must beat the
blurring plain ``cubic_bspline``.
"""
from __future__ import annotations

import pytest
import torch

import toolkit
from toolkit import reconstruction as rec

SMOOTH = ("catmull_rom", "cubic_bspline", "cubic_bspline_interp", "cubic_bspline_quasi", "quintic_bspline_interp")
STEP = 0.5


@pytest.fixture(scope="module")
def ml_scene():
    """Marschner-Lobb 20³ -> 20², shaded (the catalogue's TF and lighting)."""
    return toolkit.scenes.load("marschner_lobb", size=20, width=20)


_REFS: dict = {}


def _grid_reference(scene, filt, gradient):
    key = (id(scene), filt, gradient)
    if key not in _REFS:
        _REFS[key] = toolkit.render(scene, method="reference", filter=filt, use_field=False, step=STEP,
                                    gradient=gradient)
    return _REFS[key]


def _check_image(res):
    img = res.image
    assert bool(torch.isfinite(img).all()) and float(img.min()) >= 0 and float(img.max()) <= 1
    assert bool(torch.isfinite(res.alpha).all())


@pytest.mark.parametrize("method,filt,gradient", [("raycast", f, "filter") for f in SMOOTH]
                         + [("raycast", f, "central") for f in rec.PREFILTERED]
                         + [("parc", "cubic_bspline_interp", "filter")])
def test_method_matches_the_grid_reference_with_the_same_filter(ml_scene, method, filt, gradient):
    ref = _grid_reference(ml_scene, filt, gradient)
    res = toolkit.render(ml_scene, method=method, filter=filt, step=STEP, gradient=gradient)
    _check_image(res)
    err = float((res.image - ref.image).abs().max())
    # float32 samplers against float64 gathers (measured <= 6e-5 at step 0.25)
    assert err < 1e-3, err
    # and the filter matters: another filter's reference is farther than this tolerance
    other = _grid_reference(ml_scene, "trilinear", gradient)
    assert float((res.image - other.image).abs().max()) > 10 * max(err, 1e-4)


def test_interpolating_filters_beat_the_plain_cubic_bspline_against_the_analytic_field():
    scene = toolkit.scenes.load("marschner_lobb", size=32, width=32)
    truth = toolkit.render(scene, method="reference", step=STEP)   # the analytic field
    score = {f: toolkit.metrics.ssim(toolkit.render(scene, method="raycast", filter=f, step=STEP,
                                                    gradient="filter").image, truth.image)
             for f in ("cubic_bspline", "cubic_bspline_quasi", "cubic_bspline_interp", "quintic_bspline_interp")}
    # measured at 32³ -> 48², step 0.25: 0.733, 0.793, 0.850, 0.853
    assert score["cubic_bspline_quasi"] > score["cubic_bspline"] + 0.03, score
    assert score["cubic_bspline_interp"] > score["cubic_bspline"] + 0.08, score
    assert score["quintic_bspline_interp"] > score["cubic_bspline"] + 0.08, score


def test_reference_samples_the_coefficients_exactly_in_float64():
    # the reference's prefiltered filter interpolates the samples: at grid points it returns them
    scene = toolkit.scenes.load("marschner_lobb", size=12, width=8)
    vol = scene.volume
    pts = vol.index_to_world(torch.tensor([[3.0, 4.0, 5.0], [0.0, 11.0, 7.0]], dtype=torch.float64))
    v64 = vol.to(torch.float64)
    for filt in ("cubic_bspline_interp", "quintic_bspline_interp"):   # (the quasi-interpolant does not)
        got = rec.sample(v64, pts, filter=filt)
        assert got.dtype == torch.float64
        want = vol.data.to(torch.float64)[[5, 7], [4, 11], [3, 0]]
        assert float((got - want).abs().max()) < 1e-12


def test_coefficients_are_built_once_and_reused_across_frames():
    scene = toolkit.scenes.load("marschner_lobb", size=16, width=16)
    vol = scene.volume
    first = toolkit.render(scene, method="raycast", filter="cubic_bspline_interp", gradient="central")
    key = ("bspline_coefficients", "interp")
    assert vol.is_cached(key) and key in vol.build_seconds
    assert vol.is_cached(("bspline_coefficients", "interp", "central_gradient"))
    coeffs = rec.bspline_coefficients(vol, "interp")
    assert first.stats.precompute_seconds > 0
    second = toolkit.render(scene.replace(camera=toolkit.Camera.orbit(vol, azimuth=70, elevation=10, width=16,
                                                                      height=16)),
                            method="raycast", filter="cubic_bspline_interp", gradient="central")
    assert rec.bspline_coefficients(vol, "interp") is coeffs          # reused, not rebuilt
    assert second.stats.precompute_seconds == 0
    _check_image(second)


@pytest.mark.parametrize("filt", ["cubic_bspline_interp", "quintic_bspline_interp"])
@pytest.mark.parametrize("skipping", ["octree", "distance"])
def test_skipping_with_a_prefiltered_filter_keeps_the_image(filt, skipping):
    # the skipping structures bound the coefficients (which the spline combines convexly), not the
    # samples (which it overshoots)
    scene = toolkit.scenes.load("small_blobs", size=20, width=20)
    plain = toolkit.render(scene, method="raycast", filter=filt, step=STEP)
    skipped = toolkit.render(scene, method="raycast", filter=filt, step=STEP, skipping=skipping)
    assert "skipping" in skipped.stats.stages and skipped.stats.counters["samples_skipped"] > 0
    # (float32 compositing in other run lengths)
    assert float((plain.image - skipped.image).abs().max()) < 2e-4
    parc = toolkit.render(scene, method="parc", filter=filt, step=STEP)
    assert parc.stats.counters["rays_bounded_out"] > 0
    assert float((plain.image - parc.image).abs().max()) < 2e-4


def test_first_hit_with_a_prefiltered_filter_matches_the_grid_reference():
    scene = toolkit.scenes.load("marschner_lobb", size=20, width=20).replace(compositing=toolkit.FirstHit(0.5))
    ref = toolkit.render(scene, method="reference", filter="cubic_bspline_interp", use_field=False, step=STEP)
    res = toolkit.render(scene, method="raycast", filter="cubic_bspline_interp", step=STEP)
    _check_image(res)
    assert toolkit.metrics.ssim(res.image, ref.image) > 0.99


def test_curvature_tf_uses_the_prefiltered_kernel_hessian():
    scene = toolkit.scenes.load("torus_curvature", size=16, width=16)
    for filt in ("cubic_bspline_interp",):   # (the quintic's Hessian: its fetch twin in test_prefilter)
        ref = toolkit.render(scene, method="reference", filter=filt, use_field=False, step=STEP, gradient="filter")
        res = toolkit.render(scene, method="raycast", filter=filt, step=STEP, gradient="filter")
        assert "hessian" in res.stats.stages
        _check_image(res)
        assert float((res.image - ref.image).abs().max()) < 2e-3, filt


@pytest.mark.parametrize("filt", ["cubic_bspline_interp", "catmull_rom"])
@pytest.mark.parametrize("classification", ["pre", "pre_weighted"])
def test_pre_classification_with_an_overshooting_filter_equals_post_for_a_linear_tf(ml_scene, filt, classification):
    # the classified grid goes through the same prefilter (linear, constants kept), so with a TF
    # linear over every reconstructed value pre = post (and pre_weighted too for a constant colour:
    # its weighted colour is linear then); out-of-range coefficients are clamped
    tf = toolkit.TransferFunction1D([(-1.0, 0.1, 0.3, 0.9, 0.02), (2.0, 0.9, 0.6, 0.1, 0.32)])
    if classification == "pre_weighted":
        tf = toolkit.TransferFunction1D([(-1.0, 0.9, 0.6, 0.1, 0.02), (2.0, 0.9, 0.6, 0.1, 0.32)])
    scene = ml_scene.replace(transfer=tf, shading=None)
    post = toolkit.render(scene, method="raycast", filter=filt, step=STEP)
    pre = toolkit.render(scene, method="raycast", filter=filt, step=STEP, classification=classification)
    _check_image(pre)
    # measured 2e-6 (post reads a value table, pre interpolates colours)
    assert float((pre.image - post.image).abs().max()) < 1e-4
    # the peaked catalogue TF overshoots [0, 1] when pre-classified: clamped, still an image
    _check_image(toolkit.render(ml_scene, method="raycast", filter=filt, step=STEP, classification=classification))


def test_skipping_refuses_prefiltered_pre_classification(ml_scene):
    # the prefiltered RGBA rings into empty blocks: skipping them would change the image
    with pytest.raises(ValueError, match="classification='post'"):
        toolkit.render(ml_scene, method="raycast", filter="cubic_bspline_interp", classification="pre_weighted",
                       skipping="octree")
    with pytest.raises(ValueError, match="classification='post'"):
        toolkit.render(ml_scene, method="parc", filter="quintic_bspline_interp", classification="pre")


def test_shearwarp_refuses_the_nearest_filter(ml_scene):
    with pytest.raises(ValueError, match="nearest"):
        toolkit.render(ml_scene, method="shearwarp", filter="nearest")


@pytest.mark.parametrize("filt", SMOOTH)
def test_shearwarp_resamples_its_slices_with_the_filter(ml_scene, filt):
    # shear-warp's own approximations (sheared slices, the 2-D warp) keep it ~0.3 (max) from the
    # reference at 20³ -> 20², but on average it is nearer the grid reference of the filter it was
    # given than the trilinear one (measured mean errors: 0.011-0.017 against 0.016-0.023)
    res = toolkit.render(ml_scene, method="shearwarp", filter=filt)
    _check_image(res)
    same = float((res.image - _grid_reference(ml_scene, filt, "central").image).abs().mean())
    tri = float((res.image - _grid_reference(ml_scene, "trilinear", "central").image).abs().mean())
    assert same < tri, (same, tri)


def test_splat_refuses_a_filter_option_naming_its_kernels(ml_scene):
    with pytest.raises(ValueError, match="kernel"):
        toolkit.render(ml_scene, method="splat", filter="cubic_bspline_interp")
