"""Shear-warp (Lacroute & Levoy 1994) against the oracle, the float64 reference ray caster
(``toolkit.render(scene, "reference", step=0.25, use_field=False)``: the grid's own trilinear field),
for views on both sides of 45° where the principal axis switches, every transfer-function kind and
the box's faces, edges and corners; plus closed forms, knobs, counters and refusals.

SSIM measured with the defaults (this suite's sizes), the thresholds below keep a margin:

=====================  ======  ======  ======  =======  ======  ======
scene (size -> image)  30/20   44/0    46/0    135/-30  60/35   10/5
=====================  ======  ======  ======  =======  ======  ======
gaussian_blob 32->64   0.9999  1.0000  1.0000  1.0000   0.9999  1.0000
nested_shells 48->96   0.9780  0.9922  0.9922  0.9814   0.9813  0.9922
marschner_lobb 41->96  0.9755  0.9923  0.9835  0.9872   0.9865  0.9799   (unshaded)
=====================  ======  ======  ======  =======  ======  ======

(Before this version, with one sample per slice and no partial end samples: nested shells
0.929-0.966, Marschner–Lobb 0.896-0.972.) Marschner–Lobb with its Blinn-Phong shading (specular
highlights on sub-pixel rings) loses most to the warp's interpolation: 0.9893 (44/0) and 0.9802
(46/0) here, but 0.9685 at 30/20 and 0.9519 at 10/5; ``intermediate_scale=1.5`` gives 0.9893 and
0.9640 there.
"""
from __future__ import annotations

import math

import pytest
import torch

import toolkit
from toolkit.camera import ray_box
from toolkit.metrics import max_abs_diff, ssim
from toolkit.methods.shearwarp import ShearWarpOptions

REF_STEP = 0.25
SSIM_MIN = 0.97


def _reference(scene):
    return toolkit.render(scene, "reference", step=REF_STEP, use_field=False)


def _blob(azimuth=30.0, elevation=20.0, **changes):
    return toolkit.scenes.load("gaussian_blob", size=32, width=64, azimuth=azimuth,
                               elevation=elevation, **changes)


def test_registered_as_hybrid():
    assert "shearwarp" in toolkit.methods()
    spec = toolkit.methods.get("shearwarp")
    assert spec.family == "hybrid"
    assert spec.options is ShearWarpOptions


# -- agreement with the reference at several angles ----------------------------------------------------
# both sides of 45 degrees, where the principal axis switches from z to x
VIEWS = [(30, 20, "z"), (44, 0, "z"), (46, 0, "x"), (135, -30, "x"), (60, 35, "x"), (10, 5, "z")]
SCENES = {"gaussian_blob": (32, 64, {}), "nested_shells": (48, 96, {}),
          "marschner_lobb": (41, 96, {"shading": None})}


@pytest.fixture(scope="module")
def references():
    """One reference image per (scene, view), rendered once for the module."""
    cache = {}

    def get(name, azimuth, elevation, **changes):
        key = (name, azimuth, elevation, tuple(sorted(changes.items())))
        if key not in cache:
            size, width, base = SCENES[name]
            scene = toolkit.scenes.load(name, size=size, width=width, azimuth=azimuth, elevation=elevation,
                                        **{**base, **changes})
            cache[key] = (scene, _reference(scene).image)
        return cache[key]
    return get


@pytest.mark.parametrize("name", list(SCENES))
@pytest.mark.parametrize("azimuth, elevation, axis", VIEWS)
def test_matches_the_reference(references, name, azimuth, elevation, axis):
    scene, ref = references(name, azimuth, elevation)
    res = toolkit.render(scene, "shearwarp")
    assert res.stats.counters["principal_axis"] == axis
    assert res.stats.counters["sample_distance"] <= ShearWarpOptions.step + 1e-9
    assert ssim(res.image, ref) >= SSIM_MIN
    assert res.image.shape == (scene.camera.height, scene.camera.width, 3)


@pytest.mark.parametrize("azimuth, elevation", [(44, 0), (46, 0)])
def test_shaded_marschner_lobb_matches_the_reference(references, azimuth, elevation):
    scene, ref = references("marschner_lobb", azimuth, elevation, shading=toolkit.BlinnPhong())
    assert ssim(toolkit.render(scene, "shearwarp").image, ref) >= SSIM_MIN


def test_step_sets_the_planes_per_slice():
    """m = ceil(slice distance along the ray / step): 2 along an axis at step 0.7, 3 for a view
    54.7° off every axis; steps longer than a slice skip slices."""
    along = toolkit.render(_blob(0, 0), "shearwarp", step=0.7).stats.counters
    assert along["plane_spacing"] == 0.5 and along["sample_planes"] == 2 * 31 + 1
    diagonal = toolkit.render(_blob(45, math.degrees(math.atan(1 / math.sqrt(2)))), "shearwarp", step=0.7)
    assert diagonal.stats.counters["plane_spacing"] == pytest.approx(1 / 3)
    coarse = toolkit.render(_blob(0, 0), "shearwarp", step=4.0).stats.counters
    assert coarse["plane_spacing"] > 1 and coarse["sample_distance"] <= 4.0
    assert toolkit.render(_blob(0, 0), "shearwarp", slice_oversampling=1).stats.counters["sample_planes"] == 32


def test_default_sampling_resolves_thin_shells(references):
    """Nested shells are thin (sigma ~ 0.7 voxel at 48³): one sample per slice misses them."""
    scene, ref = references("nested_shells", 44, 0)
    classic = ssim(toolkit.render(scene, "shearwarp", slice_oversampling=1).image, ref)
    assert classic < 0.96 < SSIM_MIN <= ssim(toolkit.render(scene, "shearwarp").image, ref)


def test_oversampled_planes_cached_or_per_chunk_agree(monkeypatch):
    """The in-between planes come from the cache or are interpolated per chunk: same image."""
    import toolkit.methods.shearwarp.slices as sw
    def scene():
        return toolkit.scenes.load("nested_shells", size=32, width=64, azimuth=30, elevation=20, shading=True)
    cached = toolkit.render(scene(), "shearwarp", slice_oversampling=3)
    monkeypatch.setattr(sw, "_PLANES_MAX", 0)
    per_chunk = toolkit.render(scene(), "shearwarp", slice_oversampling=3)
    assert max_abs_diff(cached.image, per_chunk.image) < 1e-3


def test_principal_axis_switch_is_continuous():
    """44 and 46 degrees factor along different axes but show (mirror-)similar images."""
    a = toolkit.render(_blob(44, 0), "shearwarp")
    b = toolkit.render(_blob(46, 0), "shearwarp")
    assert (a.stats.counters["principal_axis"], b.stats.counters["principal_axis"]) == ("z", "x")
    # the blob is symmetric: the two views differ by a tiny rotation only
    assert ssim(a.image, b.image) >= 0.99


def test_axis_parallel_view_is_exact():
    """No shear and a warp by whole pixels: the reference's image up to the lattices' difference."""
    scene = _blob()
    cam = toolkit.Camera.look_at((0.0, 0.0, 3.0), (0.0, 0.0, 0.0), width=64, height=64, view_height=2.5)
    scene = scene.replace(camera=cam)
    res = toolkit.render(scene, "shearwarp")
    assert res.stats.counters["principal_axis"] == "z" and res.stats.counters["slices"] == 32
    assert res.stats.counters["edge_rays"] == 0
    assert max_abs_diff(res.image, _reference(scene).image) < 1e-2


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
    assert ssim(res.image, _reference(scene).image) >= 0.99
    s2 = scene.replace(camera=toolkit.Camera.orbit(vol, 10, 70, width=64, height=56))
    assert ssim(toolkit.render(s2, "shearwarp").image, _reference(s2).image) >= 0.99


def test_shaded_matches_the_reference_and_reports_stages():
    scene = toolkit.scenes.load("sphere", size=32, width=64, shading=True)
    res = toolkit.render(scene, "shearwarp")
    assert {"gradient", "shading"} <= set(res.stats.stages)
    assert ssim(res.image, _reference(scene).image) >= 0.99            # measured 0.9989
    plain = toolkit.render(scene.replace(shading=None), "shearwarp")
    assert "gradient" not in plain.stats.stages and "shading" not in plain.stats.stages
    assert not torch.allclose(plain.image, res.image)


@pytest.mark.parametrize("op", ["mip", "minip", "average", "xray"])
def test_profile_operators_match_the_reference(op):
    # the blob's own TF (scenes.load(compositing=op) would swap in a steeper profile TF, under which
    # the MIP of resampled slices misses the peak by up to 0.03 where the ramp reaches 1)
    scene = _blob().replace(compositing=op)
    res = toolkit.render(scene, "shearwarp")
    assert ssim(res.image, _reference(scene).image) >= 0.999           # measured >= 0.9998
    assert max_abs_diff(res.image, _reference(scene).image) < 2e-2     # measured 0.0104 (mip)


def test_perspective_matches_the_reference():
    scene = _blob(fov=40)
    assert ssim(toolkit.render(scene, "shearwarp").image, _reference(scene).image) >= 0.999
    shaded = toolkit.scenes.load("sphere", size=32, width=64, azimuth=46, elevation=0, fov=40, shading=True)
    assert ssim(toolkit.render(shaded, "shearwarp").image, _reference(shaded).image) >= 0.99   # 0.9986


def test_zoomed_view_uses_only_the_visible_part():
    scene = _blob()
    cam = toolkit.Camera.look_at((2.0, 1.0, 3.0), (0.1, 0.0, 0.0), width=80, height=56, view_height=0.8)
    zoomed = scene.replace(camera=cam)
    res = toolkit.render(zoomed, "shearwarp")
    assert ssim(res.image, _reference(zoomed).image) >= 0.99
    # the intermediate image covers the visible part (80 pixels wide and margins), not the volume
    assert res.stats.counters["intermediate_width"] < 100


# -- every transfer-function kind ------------------------------------------------------------------
def _ellipsoid(p):
    """An off-centre ellipsoidal Gaussian: smooth, but no symmetry that hides a swapped axis."""
    q = p - torch.tensor([0.15, -0.1, 0.05], dtype=p.dtype)
    return torch.exp(-0.5 * ((q[..., 0] / 0.4) ** 2 + (q[..., 1] / 0.28) ** 2 + (q[..., 2] / 0.2) ** 2))


_BASE = toolkit.TransferFunction1D([(0.0, 0.2, 0.3, 0.9, 0.0), (0.3, 0.2, 0.5, 0.9, 0.0), (0.5, 0.9, 0.8, 0.5, 0.3),
                                    (0.7, 0.9, 0.4, 0.2, 0.05), (1.0, 0.9, 0.2, 0.1, 0.4)])
# kind -> (TF, stages it plans, SSIM and max |difference| floors); measured at 32³ -> 64², 30/20:
# SSIM 0.9998 / 0.9981 / 0.9991 / 0.9998 / 0.9997 / 0.9999 / 0.9965 / 0.9988 / 0.9973 and max
# difference 0.040 / 0.170 / 0.126 / 0.036 / 0.063 / 0.034 / 0.080 / 0.056 / 0.094 in this order;
# a swapped position axis, Hessian entry or gradient axis drops them to 0.94-0.98 and 0.2-0.5
TF_KINDS = {
    "1d": (lambda: _BASE, set(), 0.995, 0.08),
    "levoy_2d": (lambda: toolkit.TransferFunction2D([(0.3, 0.2, 0.5, 0.9, 0.5), (0.7, 0.9, 0.6, 0.2, 0.8)], width=0.08),
                 {"gradient"}, 0.99, 0.25),
    "label": (lambda: toolkit.LabelTransferFunction({1: (0.2, 0.3, 0.9, 0.02), 2: (0.9, 0.6, 0.2, 0.3),
                                                     3: (0.3, 0.9, 0.3, 0.2)}), set(), 0.99, 0.2),
    "curvature": (lambda: toolkit.CurvatureTransferFunction(_BASE, scale=5.0), {"gradient", "hessian"}, 0.995, 0.08),
    "fuzzy": (lambda: toolkit.FuzzyTransferFunction([(0.4, 0.15, (0.2, 0.5, 0.9, 0.3)),
                                                     (0.8, 0.2, (0.9, 0.5, 0.2, 0.5))]), set(), 0.995, 0.12),
    "roi_box": (lambda: toolkit.RegionOfInterest(_BASE, box=((-1.0, -1.0, -1.0), (0.1, 1.0, 1.0)), outside=0.15,
                                                 falloff=0.1), set(), 0.995, 0.08),
    "roi_labels": (lambda: toolkit.RegionOfInterest(_BASE, labels={2}, outside=0.2), set(), 0.99, 0.15),
    "style_ranges": (lambda: toolkit.StyleTransferFunction(_BASE, ranges=[(0.0, 0.5, "toon"), (0.5, 1.0, "metal")]),
                     {"gradient"}, 0.99, 0.12),
    "style_labels": (lambda: toolkit.StyleTransferFunction(_BASE, styles={1: "chalk", 2: "toon", 3: "metal"}),
                     {"gradient"}, 0.99, 0.15),
}


@pytest.fixture(scope="module")
def ellipsoid():
    vol = toolkit.scenes.cube_volume(_ellipsoid, 32, "ellipsoid")
    labels = (vol.data > 0.4).long() + 1 + (vol.grid_points()[..., 0] > 0.2).long()
    labelled = toolkit.Volume(vol.data, spacing=vol.spacing, origin=vol.origin, labels=labels)
    return vol, labelled


@pytest.mark.parametrize("kind", list(TF_KINDS))
def test_every_tf_kind_matches_the_reference(ellipsoid, kind):
    make, stages, ssim_min, diff_max = TF_KINDS[kind]
    vol, labelled = ellipsoid
    tf = make()
    v = labelled if "labels" in tf.needs else vol
    scene = toolkit.Scene(volume=v, transfer=tf, camera=toolkit.Camera.orbit(v, 30, 20, width=64, height=64))
    res = toolkit.render(scene, "shearwarp")
    ref = _reference(scene)
    assert ref.alpha.max() > 0.85
    assert ssim(res.image, ref.image) >= ssim_min
    assert max_abs_diff(res.image, ref.image) <= diff_max
    assert set(res.stats.stages) - {"skipping"} == stages
    if "normal_eye" not in tf.needs:   # view-independent fields can also be classified on the grid
        pre = toolkit.render(scene, "shearwarp", classification="pre")
        assert ssim(pre.image, ref.image) >= 0.98                       # measured >= 0.9889


def test_pre_classification_refuses_view_dependent_tfs():
    tf = toolkit.StyleTransferFunction(_BASE, ranges=[(0.0, 1.0, "toon")])
    with pytest.raises(ValueError, match="classification='post'"):
        toolkit.render(_blob(transfer=tf), "shearwarp", classification="pre")


# -- closed forms and the box's faces, edges and corners ----------------------------------------------
@pytest.mark.parametrize("azimuth, elevation, fov, tol", [(0, 0, None, 1e-5), (20, 0, None, 1e-5),
                                                          (30, 20, None, 2e-2), (135, -30, 40.0, 2e-2)])
def test_homogeneous_medium_beer_lambert_on_every_ray(azimuth, elevation, fov, tol):
    """Every ray, also those that enter or leave through a side face between two planes, gets
    opacity 1 - (1 - a)^(L / unit) for its exact chord L: the end samples' clipped weights add up
    to it. Where the warp is a translation that holds per pixel to float precision; elsewhere the
    warp's interpolation across the chord's kinks leaves ~1e-2 (mean ~1e-3)."""
    n = 21
    vol = toolkit.Volume(torch.full((n, n, n), 0.5), spacing=(0.1, 0.1, 0.1), origin=(-1, -1, -1))
    a = 0.05
    tf = toolkit.TransferFunction1D([(0.0, 1.0, 1.0, 1.0, a), (1.0, 1.0, 1.0, 1.0, a)])
    cam = toolkit.Camera.orbit(vol, azimuth, elevation, width=33, height=33, fov=fov)
    res = toolkit.render(toolkit.Scene(volume=vol, transfer=tf, camera=cam), "shearwarp", early_termination=None)
    origins, dirs = cam.rays(dtype=torch.float64)
    t0, t1 = ray_box(origins, dirs, *vol.bounds)
    chord = (t1 - t0.clamp_min(0)).clamp_min(0)
    err = (res.alpha.double() - (1 - (1 - a) ** (chord / 0.1))).abs()
    assert float(err.max()) < tol and float(err.mean()) < 2e-3


def test_saturated_medium_is_opaque_exactly_where_rays_meet_the_box():
    """alpha = 1 over the whole range: a ray that clips an edge or corner of the box between two
    planes is opaque, one that misses is empty, and the silhouette is as sharp as the reference's
    (no warp blending with the background)."""
    scene = toolkit.scenes.load("hard_saturated", width=24)
    res = toolkit.render(scene, "shearwarp")
    ref = toolkit.render(scene, "reference", step=0.5, use_field=False)
    assert torch.equal(res.alpha > 0.5, ref.alpha > 0.5)
    assert max_abs_diff(res.image, ref.image) < 1e-5
    assert res.stats.counters["edge_rays"] > 0 and res.stats.counters["face_samples"] > 0


def test_tiny_volume_converges_to_the_reference():
    """A 2x2x2 volume is all faces and corners: with fine steps both lattices converge."""
    scene = toolkit.scenes.load("hard_2x2x2", width=24)
    for op, tol in (("alpha", 2e-2), ("mip", 3e-2), ("average", 2e-2), ("xray", 2e-2)):
        s = scene.replace(compositing=op)
        diff = max_abs_diff(toolkit.render(s, "shearwarp", step=0.02).image,
                            toolkit.render(s, "reference", step=0.02, use_field=False).image)
        assert diff < tol, op


def test_xray_line_integral_of_gaussian():
    """Through the blob's centre: grey = 1 - exp(-sigma sqrt(2 pi))."""
    scene = toolkit.scenes.load("gaussian_blob", size=48, width=65, azimuth=0, elevation=0,
                                compositing="xray")
    res = toolkit.render(scene, "shearwarp")
    expected = 1 - math.exp(-0.25 * math.sqrt(2 * math.pi))
    assert abs(float(res.image[32, 32, 0]) - expected) < 5e-3


# -- the factorization, exposed ------------------------------------------------------------------------
def test_extras_hold_the_intermediate_image_and_the_factorization():
    scene = _blob()
    res = toolkit.render(scene, "shearwarp", warp="bilinear")
    ex = res.extras
    c = res.stats.counters
    assert ex["principal_axis"] == c["principal_axis"] == "z"
    assert ex["intermediate_image"].shape == (c["intermediate_height"], c["intermediate_width"], 3)
    assert ex["intermediate_alpha"].shape == (c["intermediate_height"], c["intermediate_width"])
    assert ex["slice_maps"].shape == (c["sample_planes"], 4) and ex["slice_scale"] is None
    # orthographic: the shear per slice is the view direction's slope in index space
    fwd = torch.tensor(scene.camera.forward, dtype=torch.float64) / torch.tensor(scene.volume.spacing)
    assert ex["shear"] == pytest.approx((float(fwd[0] / fwd[2]), float(fwd[1] / fwd[2])))
    # the warp matrix maps final pixels to intermediate ones: warping by it reproduces the image
    m = ex["warp_matrix"]
    h, w = scene.camera.height, scene.camera.width
    rows, cols = torch.meshgrid(torch.arange(h, dtype=torch.float64), torch.arange(w, dtype=torch.float64),
                                indexing="ij")
    p = m @ torch.stack([cols, rows, torch.ones_like(cols)]).reshape(3, -1)
    iu, iv = (p[:2] / p[2]).reshape(2, h, w)
    inter = torch.cat([ex["intermediate_image"].permute(2, 0, 1), ex["intermediate_alpha"][None]])
    hi, wi = inter.shape[1:]
    grid = torch.stack([iu * 2 / (wi - 1) - 1, iv * 2 / (hi - 1) - 1], -1)[None].float()
    alpha = torch.nn.functional.grid_sample(inter[None], grid, align_corners=True)[0, 3]
    interior = res.alpha > 0
    assert float((alpha - res.alpha)[interior].abs().max()) < 1e-2


def test_extras_of_a_perspective_view():
    res = toolkit.render(_blob(fov=40), "shearwarp")
    ex = res.extras
    assert ex["shear"] is None and ex["slice_scale"].shape == (res.stats.counters["sample_planes"],)
    assert float(ex["slice_scale"].min()) > 0 and ex["warp_matrix"].shape == (3, 3)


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
    assert max_abs_diff(fast.image, exact.image) < 2e-3


def test_early_termination_counts_and_bounds_the_error():
    scene = toolkit.scenes.load("sphere", size=40, width=96).replace(
        transfer=toolkit.TransferFunction1D([(0.0, 1.0, 1.0, 1.0, 0.0), (1.0, 0.9, 0.8, 0.7, 0.6)]))
    full = toolkit.render(scene, "shearwarp", early_termination=None, tile=8)
    early = toolkit.render(scene, "shearwarp", early_termination=0.95, chunk_slices=4, tile=8)
    assert early.stats.counters["tile_chunks_terminated"] > 0
    assert early.stats.samples < full.stats.samples
    assert max_abs_diff(early.image, full.image) < 0.06


def test_working_set_knobs_do_not_change_the_image():
    scene = _blob(shading=True)
    ref = toolkit.render(scene, "shearwarp", early_termination=None)
    for opts in ({"chunk_slices": 3}, {"tile": 8}, {"chunk_slices": 64, "tile": 32}):
        res = toolkit.render(scene, "shearwarp", early_termination=None, **opts)
        assert max_abs_diff(res.image, ref.image) < 1e-5



@pytest.mark.parametrize("case", ["blob", "small_blobs", "saturated", "boxed"])
def test_silhouette_rays_skip_empty_windows_exactly(case, monkeypatch):
    """The silhouette's exact rays skip the windows of planes whose chunks see no non-transparent
    cell along them (the tiles' empty-space skipping, per ray): the image is the same bit for bit
    (saturated opacity and an opaque box face included), with fewer samples where the box's edges
    are transparent."""
    import importlib
    comp = importlib.import_module("toolkit.methods.shearwarp.composite")
    scene = {"blob": lambda: _blob(), "small_blobs": lambda: toolkit.scenes.load("small_blobs", size=40, width=96),
             "saturated": lambda: toolkit.scenes.load("hard_saturated", width=24),
             "boxed": lambda: _boxed_blob(0.9)}[case]()
    fast = toolkit.render(scene, "shearwarp")
    windows = comp._ray_windows
    monkeypatch.setattr(comp, "_ray_windows", lambda fac, chunks, rays, sat=None: windows(fac, chunks, rays))
    full = toolkit.render(scene, "shearwarp")
    assert torch.equal(fast.image, full.image) and torch.equal(fast.alpha, full.alpha)
    assert fast.stats.counters["edge_rays"] == full.stats.counters["edge_rays"] > 0
    assert fast.stats.samples <= full.stats.samples
    if case in ("blob", "small_blobs"):
        assert fast.stats.samples < full.stats.samples


def _boxed_blob(face_value: float):
    """16³ blob whose box faces read 0 (transparent under the TF below), except the face x = 0,
    which reads ``face_value``."""
    n = 16
    z, y, x = torch.meshgrid(*(torch.linspace(-1, 1, n),) * 3, indexing="ij")
    data = torch.exp(-4 * (x * x + y * y + z * z))
    data[[0, -1]] = 0.0
    data[:, [0, -1]] = 0.0
    data[:, :, [0, -1]] = 0.0
    data[1:-1, 1:-1, 0] = face_value
    vol = toolkit.Volume(data.float())
    tf = toolkit.TransferFunction1D([(0.0, 1.0, 0.5, 0.2, 0.0), (0.3, 1.0, 0.5, 0.2, 0.0), (1.0, 0.2, 0.4, 1.0, 0.8)])
    cam = toolkit.Camera.orbit(vol, 30, 20, width=40, height=40)
    return toolkit.Scene(vol, tf, cam)


@pytest.mark.parametrize("face_value", [0.0, 0.9])
@pytest.mark.parametrize("classification", ["post", "pre"])
def test_end_samples_on_transparent_faces_are_left_out_exactly(monkeypatch, face_value, classification):
    """An end sample on a face the TF makes transparent everywhere adds nothing: leaving those
    samples out keeps the image bit for bit; the face with opaque values keeps its samples."""
    import importlib
    from toolkit.methods.shearwarp import factorize
    from toolkit.methods.shearwarp.factorization import _slice_axes
    from toolkit.methods.shearwarp.options import _principal
    sw_render = importlib.import_module("toolkit.methods.shearwarp.render")
    scene = _boxed_blob(face_value)
    got = {}
    real = sw_render._transparent_faces

    def spy(*args):
        got["faces"] = real(*args)
        return got["faces"]
    monkeypatch.setattr(sw_render, "_transparent_faces", spy)
    fast = toolkit.render(scene, "shearwarp", classification=classification)
    monkeypatch.setattr(sw_render, "_transparent_faces", lambda *args: None)
    full = toolkit.render(scene, "shearwarp", classification=classification)
    assert torch.equal(fast.image, full.image) and torch.equal(fast.alpha, full.alpha)
    c = _principal(scene.camera, scene.volume)[0]
    a, b = _slice_axes(c)
    x_face = {a: 0, b: 2, c: 4}[0]                       # index axis 0's low face, in atlas order
    expected = torch.ones(6, dtype=torch.bool)
    expected[x_face] = face_value == 0.0
    assert torch.equal(got["faces"].cpu(), expected)
    assert fast.stats.counters["face_samples"] < full.stats.counters["face_samples"]
    if face_value == 0.0:
        assert fast.stats.counters["face_samples"] == 0
    assert factorize(scene, ShearWarpOptions()).slice_axis == c


@pytest.mark.parametrize("warp", ["bilinear", "bicubic"])
def test_warp_resamples_only_what_reads_the_intermediate_image(warp):
    """The warp restricted to the final pixels whose stencil reaches non-zero intermediate
    pixels equals the warp of the whole image at once (zeros elsewhere, exactly)."""
    import importlib
    import torch.nn.functional as F
    from toolkit.methods.shearwarp import factorize
    sw_render = importlib.import_module("toolkit.methods.shearwarp.render")
    scene = _blob()
    opts = ShearWarpOptions(warp=warp)
    fac = factorize(scene, opts)
    gen = torch.Generator().manual_seed(3)
    h, w = fac.final_iu.shape
    u, v = fac.final_iu.reshape(-1), fac.final_iv.reshape(-1)
    reach = 2 if warp == "bicubic" else 1
    for r0, c0 in ((0, 0), (fac.padded_height // 2, fac.padded_width // 3)):
        inter = torch.zeros(4, fac.padded_height, fac.padded_width)
        inter[:, r0:r0 + 5, c0:c0 + 7] = torch.rand(4, 5, 7, generator=gen)
        c_img, a_img = sw_render._warp(opts, inter, u, v, sw_render._nonzero_box(inter), reach)
        full = F.grid_sample(inter[None], fac.warp_grid.float(), mode=warp, padding_mode="zeros",
                             align_corners=True)[0]
        assert torch.equal(c_img.reshape(3, h, w), full[:3].clamp(min=0))
        assert torch.equal(a_img.reshape(h, w), full[3].clamp(0, 1))
        assert 0 < int((a_img > 0).sum()) < h * w
    empty = torch.zeros(4, fac.padded_height, fac.padded_width)
    c_img, a_img = sw_render._warp(opts, empty, u, v, sw_render._nonzero_box(empty), reach)
    assert not bool(a_img.any()) and not bool(c_img.any())


@pytest.mark.parametrize("case", ["orthographic", "perspective", "bilinear", "mip", "shaded"])
def test_intermediate_bands_equal_one_band(case, monkeypatch):
    """A large intermediate image is composited in bands of tile rows, each warped to the final
    pixels that read it before the next (it never exists whole): forced on a small frame, bands
    of a few tile rows give the one-band image, with the same samples and silhouette rays. (Not
    bit for bit: each band's warp grid is normalized over the band, so the float32 grid
    coordinates round differently, by ~1e-6 of a pixel.)"""
    import importlib
    sw_render = importlib.import_module("toolkit.methods.shearwarp.render")
    scene = {"perspective": _blob(60, 35, fov=40), "mip": _blob(compositing="mip"),
             "shaded": _blob(shading=toolkit.BlinnPhong())}.get(case, _blob(135, -30))
    opts = {"warp": "bilinear"} if case == "bilinear" else {}
    one = toolkit.render(scene, "shearwarp", **opts)
    assert one.stats.counters["intermediate_bands"] == 1 and one.extras["intermediate_image"] is not None
    monkeypatch.setattr(sw_render, "_ONE_BAND_PIXELS", 0)
    monkeypatch.setattr(sw_render, "_INTER_BAND_PIXELS", 700)         # 2 tile rows a band
    banded = toolkit.render(scene, "shearwarp", **opts)
    c1, c2 = one.stats.counters, banded.stats.counters
    assert c2["intermediate_bands"] > 3 and banded.extras["intermediate_image"] is None
    assert one.stats.samples == banded.stats.samples and c1["edge_rays"] == c2["edge_rays"] > 0
    for key in ("tile_chunks_sampled", "tile_chunks_empty", "tile_chunks_terminated", "face_samples"):
        assert c1[key] == c2[key], key
    assert float((one.image - banded.image).abs().max()) < 1e-5
    assert float((one.alpha - banded.alpha).abs().max()) < 1e-5
    assert float(one.alpha.max()) > 0.5


@pytest.mark.parametrize("case", ["alpha", "mip", "shaded"])
def test_tile_runs_on_worker_threads_equal_one_run(case, monkeypatch):
    """The tiles are independent: composited in runs of about equal work on worker threads, they
    give the one-run image bit for bit, with the same samples and counters."""
    import importlib
    sw_render = importlib.import_module("toolkit.methods.shearwarp.render")
    scene = {"mip": _blob(compositing="mip"), "shaded": _blob(shading=toolkit.BlinnPhong())}.get(case, _blob(135, -30))
    original, runs = sw_render._tile_parts, []

    def parts(todo, workers):
        got = original(todo, n)
        runs.append(len(got))
        return got
    monkeypatch.setattr(sw_render, "_tile_parts", parts)
    monkeypatch.setattr(sw_render, "_PART_WORK", 1)
    n = 1
    one = toolkit.render(scene, "shearwarp")
    n = 3
    split = toolkit.render(scene, "shearwarp")
    assert runs[0] == 1 and runs[1] == 3
    assert torch.equal(one.image, split.image) and torch.equal(one.alpha, split.alpha)
    assert one.stats.samples == split.stats.samples and one.stats.counters == split.stats.counters


@pytest.mark.parametrize("warp", ["bicubic", "bilinear"])
def test_band_coverage_from_the_tiles_rays_equals_recomputed(warp, monkeypatch):
    """Each band's silhouette test takes its rows' coverage from the tiles' rays (and the
    previous band's last rows), computing only the rows beyond them: equal to the coverage
    computed from the segments of every row the band reads."""
    import importlib
    sw_render = importlib.import_module("toolkit.methods.shearwarp.render")
    original, calls = sw_render._covered, []

    def checked(fac, row0, rows, cubic, dtype, device, known=None):
        got = original(fac, row0, rows, cubic, dtype, device, known)
        want = original(fac, row0, rows, cubic, dtype, device, None)
        assert known is not None and torch.equal(got[0], want[0]) and torch.equal(got[1], want[1])
        calls.append(row0)
        return got
    monkeypatch.setattr(sw_render, "_covered", checked)
    monkeypatch.setattr(sw_render, "_ONE_BAND_PIXELS", 0)
    monkeypatch.setattr(sw_render, "_INTER_BAND_PIXELS", 700)
    res = toolkit.render(_blob(135, -30), "shearwarp", warp=warp)
    assert len(calls) > 3 and res.stats.counters["edge_rays"] > 0


@pytest.mark.parametrize("camera", ["orthographic", "perspective"])
def test_banded_frame_equals_one_band(camera, monkeypatch):
    """The silhouette test and the warp band by band of final rows (their per-pixel maps one band
    at a time) give the same image as one band, silhouette rays included."""
    import importlib
    sw_render = importlib.import_module("toolkit.methods.shearwarp.render")
    scene = _blob(60, 35, fov=40) if camera == "perspective" else _blob(60, 35)
    one = toolkit.render(scene, "shearwarp")
    monkeypatch.setattr(sw_render, "_BAND_PIXELS", 3 * 64 + 5)
    banded = toolkit.render(scene, "shearwarp")
    assert one.stats.counters["edge_rays"] > 0
    assert torch.equal(one.image, banded.image) and torch.equal(one.alpha, banded.alpha)


def test_shaded_gradient_from_the_data_equals_the_stack(monkeypatch):
    """Where a shaded stack with its gradient channels would exceed the cache limit (a 512³ frame),
    the gradient is differenced from the data per chunk and on the faces: element for element the
    central differences of the whole volume (the same image as with the gradient in the stack),
    pre- and post-classified, on and between slices."""
    import importlib
    from toolkit import reconstruction as rec
    slices = importlib.import_module("toolkit.methods.shearwarp.slices")
    vol = toolkit.scenes.load("marschner_lobb", size=21, width=32).volume
    full = rec.central_differences(vol.data, vol.spacing)
    for c, (a, b) in ((2, (0, 1)), (1, (0, 2)), (0, (1, 2))):
        st = slices._slice_view(full, c, a, b)
        n_c, _, n_b, n_a = st.shape
        for k0, k1, (r0, r1, c0, c1) in ((0, 0, (0, n_b - 1, 0, n_a - 1)), (3, 7, (2, 9, 0, 4)),
                                         (n_c - 2, n_c - 1, (n_b - 1, n_b - 1, 5, n_a - 1))):
            g = slices._gradient_slices(vol.data, vol.spacing, c, a, b, k0, k1, (r0, r1, c0, c1))
            assert torch.equal(g, st[k0:k1 + 1, :, r0:r1 + 1, c0:c1 + 1])
    # the planes interpolated per chunk in both (a cached plane stack rounds its weights apart)
    monkeypatch.setattr(slices, "_PLANES_MAX", 16)
    for opts in ({}, {"classification": "pre"}, {"slice_oversampling": 1}, {"step": 3.0}):
        want = toolkit.render(_blob(135, -30, shading=True), "shearwarp", **opts)
        monkeypatch.setattr(slices, "_STACK_MAX", 16)
        got = toolkit.render(_blob(135, -30, shading=True), "shearwarp", **opts)
        monkeypatch.setattr(slices, "_STACK_MAX", 1 << 27)
        assert torch.equal(got.image, want.image), opts


def test_counters_and_frame_coherence():
    scene = _blob(shading=True)
    first = toolkit.render(scene, "shearwarp")
    again = toolkit.render(scene, "shearwarp")
    c = again.stats.counters
    assert c["slices"] == 32 and c["sample_planes"] == 2 * 31 + 1
    assert again.stats.samples > 0 and c["tile_chunks_sampled"] > 0
    assert first.stats.precompute_seconds > 0 and again.stats.precompute_seconds == 0
    assert torch.equal(first.image, again.image)
    finer = toolkit.render(scene, "shearwarp", intermediate_scale=2.0)
    assert finer.stats.counters["intermediate_width"] > 1.8 * c["intermediate_width"]


# -- what it refuses -----------------------------------------------------------------------------
def test_unsupported_operator_names_the_supported_ones():
    with pytest.raises(ValueError, match="alpha, mip, minip, average, xray"):
        toolkit.render(_blob(compositing="first_hit"), "shearwarp")


def test_profile_operators_need_a_1d_tf():
    tf2 = toolkit.TransferFunction2D([(0.5, 1.0, 1.0, 1.0, 0.5)], width=0.2)
    with pytest.raises(ValueError, match="1-D value TF"):
        toolkit.render(_blob(transfer=tf2, compositing="mip"), "shearwarp")


def test_pre_classification_is_for_alpha_only():
    with pytest.raises(ValueError, match="alpha"):
        toolkit.render(_blob(compositing="mip"), "shearwarp", classification="pre")


@pytest.mark.parametrize("opts", [{"intermediate_scale": 0}, {"classification": "pre_weighted"},
                                  {"chunk_slices": 0}, {"tile": 1}, {"slice_oversampling": 0},
                                  {"early_termination": 1.5}, {"step": 0}, {"step": math.inf},
                                  {"warp": "lanczos"}, {"bogus": 1}])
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


# -- smooth reconstruction filters (issue #15) --------------------------------------------------------
SMOOTH = ["catmull_rom", "cubic_bspline", "cubic_bspline_interp", "cubic_bspline_quasi"]


@pytest.mark.parametrize("filt", SMOOTH)
def test_smooth_filters_agree_with_the_ray_caster(filt):
    """Shear-warp's planes reconstructed through a smooth filter against the ray caster with the
    same filter (step 0.25): on Marschner–Lobb (unshaded, 41³ → 64²) as close as trilinear
    shear-warp is to the trilinear ray caster (measured: trilinear 0.949, the four filters 0.946-0.969;
    at 96² 0.976 and 0.973-0.992: the gap is the warp's, it shrinks with the image size), and on
    the shaded blob, where every filter nearly agrees with trilinear shear-warp too (a smooth field)."""
    ml = toolkit.scenes.load("marschner_lobb", size=41, width=64, azimuth=30, elevation=20, shading=None)
    sw = toolkit.render(ml, "shearwarp", filter=filt)
    rc = toolkit.render(ml, "raycast", filter=filt, step=REF_STEP)
    trilinear = ssim(toolkit.render(ml, "shearwarp").image, toolkit.render(ml, "raycast", step=REF_STEP).image)
    assert ssim(sw.image, rc.image) >= max(0.93, trilinear - 0.01)
    blob = toolkit.scenes.load("gaussian_blob", size=24, width=40, azimuth=30, elevation=20, shading=True)
    sw = toolkit.render(blob, "shearwarp", filter=filt)
    assert ssim(sw.image, toolkit.render(blob, "raycast", filter=filt, step=REF_STEP).image) >= 0.999
    assert ssim(sw.image, toolkit.render(blob, "shearwarp").image) >= 0.999
    assert sw.stats.counters["tile_chunks_empty"] >= 0 and torch.isfinite(sw.image).all()


def test_a_smooth_filter_changes_the_image_where_the_field_is_not_smooth():
    """The filter is applied, not ignored: on Marschner–Lobb the plain cubic B-spline blurs the
    rings (it is not interpolating) and its image differs from trilinear shear-warp's, and from the
    interpolating B-spline's."""
    ml = toolkit.scenes.load("marschner_lobb", size=41, width=64, azimuth=30, elevation=20, shading=None)
    tri = toolkit.render(ml, "shearwarp").image
    plain = toolkit.render(ml, "shearwarp", filter="cubic_bspline").image
    interp = toolkit.render(ml, "shearwarp", filter="cubic_bspline_interp").image
    assert max_abs_diff(plain, tri) > 0.02 and max_abs_diff(plain, interp) > 0.02


def test_smooth_filter_profiles_and_perspective():
    """MIP and a perspective view through a smooth filter agree with the ray caster's."""
    mip = _blob(compositing="mip")
    assert ssim(toolkit.render(mip, "shearwarp", filter="cubic_bspline_interp").image,
                toolkit.render(mip, "raycast", filter="cubic_bspline_interp", step=REF_STEP).image) >= 0.99
    persp = _blob(fov=40)
    assert ssim(toolkit.render(persp, "shearwarp", filter="catmull_rom").image,
                toolkit.render(persp, "raycast", filter="catmull_rom", step=REF_STEP).image) >= 0.999


@pytest.mark.parametrize("filt", SMOOTH + ["quintic_bspline_interp"])
def test_smooth_filter_tiles_equal_the_64_tap_evaluation(filt, monkeypatch):
    """The tiles' separable per-plane evaluation (z taps combined per plane, then along columns
    and rows) gives every sample the filter's tensor-product value: the same fields (value and
    gradient channels) as the float64 tap-by-tap sampler at the same points, to 1e-5 of their
    range; orthographic (columns and rows about one index unit apart, and a finer intermediate
    image) and perspective."""
    from toolkit.methods.shearwarp import resample
    from toolkit.reconstruction.fast import FetchSampler
    real, seen, truth = resample._separable, [], {}

    def checked(src, fac, z, pa, pb, dtype):
        out = real(src, fac, z, pa, pb, dtype)
        K, B, w = pa.shape
        shape = (K, B, pb.shape[2], w)
        index = torch.empty(*shape, 3, dtype=torch.float64)
        index[..., fac.column_axis] = pa[:, :, None, :].expand(shape)
        index[..., fac.row_axis] = pb[:, :, :, None].expand(shape)
        index[..., fac.slice_axis] = z.reshape(K, 1, 1, 1).expand(shape)
        if id(src.sampler) not in truth:
            truth[id(src.sampler)] = FetchSampler(src.sampler.stack.double(), filter=filt,
                                                  coefficients=toolkit.reconstruction.is_prefiltered(filt))
        ref = truth[id(src.sampler)].derivatives_index(index.reshape(-1, 3), [(0, 0, 0)])[0]
        ref = ref.reshape(src.channels, *shape).movedim(0, 1)
        scale = ref.abs().amax(dim=(0, 2, 3, 4)).clamp(min=1.0)
        seen.append(float(((out.double() - ref).abs().amax(dim=(0, 2, 3, 4)) / scale).max()))
        return out

    monkeypatch.setattr(resample, "_separable", checked)
    ml = toolkit.scenes.load("marschner_lobb", size=12, width=20, azimuth=30, elevation=20)
    for scene, kw in ((ml, {}), (ml, {"intermediate_scale": 1.5}),
                      (toolkit.scenes.load("marschner_lobb", size=12, width=20, fov=40.0), {})):
        toolkit.render(scene, "shearwarp", filter=filt, **kw)
    assert len(seen) >= 3 and max(seen) <= 1e-5


def test_filters_it_does_not_take_are_refused():
    with pytest.raises(ValueError, match="filter"):
        toolkit.render(_blob(), "shearwarp", filter="nearest")
    with pytest.raises(ValueError, match="classification='post'"):
        toolkit.render(_blob(), "shearwarp", filter="cubic_bspline", classification="pre")
    vol = _blob().volume
    labelled = toolkit.Volume(vol.data, spacing=vol.spacing, origin=vol.origin,
                              labels=(vol.data > 0.4).long() + 1)
    tf = toolkit.LabelTransferFunction({1: (0.2, 0.3, 0.9, 0.02), 2: (0.9, 0.6, 0.2, 0.3)})
    with pytest.raises(ValueError, match="label"):
        toolkit.render(_blob().replace(volume=labelled, transfer=tf), "shearwarp", filter="catmull_rom")


def test_occupancy_in_blocks_keeps_the_image(monkeypatch):
    """Occupancy tables too large to keep per cell (``_OCC_MAX``) are kept per block of cells: a
    coarser, still conservative test that resamples a few more tiles and gives the same image."""
    import importlib
    skipping = importlib.import_module("toolkit.methods.shearwarp.skipping")
    scene = _blob()
    fine = toolkit.render(scene, "shearwarp")
    monkeypatch.setattr(skipping, "_OCC_MAX", 1)
    assert skipping._occupancy_block(4, 32, 32) == 32
    monkeypatch.setattr(skipping, "_OCC_MAX", 4 * 9 * 9)
    assert skipping._occupancy_block(4, 32, 32) == 4
    scene.volume.clear_cache()                  # (the fine tables are cached on the volume)
    coarse = toolkit.render(scene, "shearwarp")
    scene.volume.clear_cache()
    c1, c2 = fine.stats.counters, coarse.stats.counters
    assert c1["tile_chunks_sampled"] < c2["tile_chunks_sampled"] < c1["tile_chunks_sampled"] + c1["tile_chunks_empty"]
    assert torch.equal(fine.image, coarse.image) and torch.equal(fine.alpha, coarse.alpha)
