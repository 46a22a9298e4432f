"""Ray casting against closed forms, the reference, and its own equalities."""
import math
import re

import pytest
import torch

import toolkit
from toolkit.camera import ray_box
from toolkit.metrics import max_abs_diff, mean_abs_diff
from toolkit.scenes import cube_volume, gaussian_blob_field, sphere_field

SIGMA = 0.25


def _front_camera(vol, size=48, fov=None):
    return toolkit.Camera.look_at((0, 0, 3), (0, 0, 0), (0, 1, 0), width=size, height=size,
                                  view_height=2.0, fov=fov)


def _grey_tf(opacity=1.0):
    return toolkit.TransferFunction1D([(0.0, 0, 0, 0, 0), (1.0, 1, 1, 1, opacity)])


@pytest.mark.parametrize("method, tol", [("raycast", 4e-3), ("reference", 2e-4)])
def test_xray_of_gaussian_blob_matches_line_integral(method, tol):
    vol = cube_volume(gaussian_blob_field, 41, "blob")
    cam = _front_camera(vol)
    scene = toolkit.Scene(vol, _grey_tf(), cam, compositing=toolkit.XRay(scale=1.0))
    res = toolkit.render(scene, method, step=0.5 if method == "raycast" else 0.2)
    o, _ = cam.rays(torch.float64)
    b2 = o[..., 0] ** 2 + o[..., 1] ** 2
    integral = SIGMA * math.sqrt(2 * math.pi) * torch.exp(-b2 / (2 * SIGMA ** 2))
    inside = (o[..., 0].abs() <= 1) & (o[..., 1].abs() <= 1)
    expected = torch.where(inside, -torch.expm1(-integral), torch.zeros_like(integral))
    assert (res.image[..., 0].double() - expected).abs().max() < tol


def test_mip_of_gaussian_blob_is_its_peak_profile():
    vol = cube_volume(gaussian_blob_field, 41, "blob")  # odd size: z = 0 is a grid plane
    cam = _front_camera(vol)
    opaque_grey = toolkit.TransferFunction1D([(0.0, 0, 0, 0, 1), (1.0, 1, 1, 1, 1)])  # pixel = max value
    res = toolkit.render(toolkit.Scene(vol, opaque_grey, cam, compositing="mip"), "raycast", step=0.5)
    o, _ = cam.rays(torch.float64)
    expected = torch.exp(-(o[..., 0] ** 2 + o[..., 1] ** 2) / (2 * SIGMA ** 2))
    inside = (o[..., 0].abs() <= 1) & (o[..., 1].abs() <= 1)
    err = (res.image[..., 0].double() - expected)[inside].abs().max()
    # trilinear's own error at the peak: about h²/8·|f''| per axis = 0.005 for h = 0.05, σ = 0.25
    assert err < 0.012


@pytest.mark.parametrize("step", [0.5, 0.37, 3.0])
@pytest.mark.parametrize("fov", [None, 35.0])
def test_homogeneous_slab_obeys_beer_lambert(step, fov):
    alpha0, colour = 0.05, (0.8, 0.4, 0.2)
    vol = toolkit.Volume(torch.ones(6, 9, 9), spacing=(0.25, 0.25, 0.25), origin=(-1, -1, -0.6))
    tf = toolkit.TransferFunction1D([(0.0, *colour, alpha0), (2.0, *colour, alpha0)])
    cam = toolkit.Camera.look_at((0.3, 0.2, 4), (0, 0, 0), (0, 1, 0), width=24, height=24, fov=fov,
                                 view_height=2.5)
    res = toolkit.render(toolkit.Scene(vol, tf, cam), "raycast", step=step)
    o, d = cam.rays(torch.float64)
    lo, hi = vol.bounds
    t0, t1 = ray_box(o, d, lo, hi)
    chord = (t1 - t0.clamp_min(0)).clamp_min(0)
    expected_a = 1 - (1 - alpha0) ** (chord / vol.min_spacing)
    assert torch.allclose(res.alpha.double(), expected_a, atol=2e-6)
    assert torch.allclose(res.image.double(), expected_a[..., None] * torch.tensor(colour, dtype=torch.float64),
                          atol=2e-6)


def _sphere_scene(size=64, shading=None, width=48):
    # a wide edge ramp (6 voxels) keeps central-difference normals accurate; its 0.5 level is r = 0.6
    vol = cube_volume(lambda p: sphere_field(p, ramp=0.2), size, "sphere")
    tf = toolkit.TransferFunction1D([(0.0, 1.0, 0.8, 0.6, 0.0), (1.0, 1.0, 0.8, 0.6, 0.5)])
    return toolkit.Scene(vol, tf, _front_camera(vol, width), compositing=toolkit.FirstHit(0.5), shading=shading)


@pytest.mark.parametrize("method", ["raycast", "reference"])
def test_first_hit_sphere_depth_and_lambert(method):
    shading = toolkit.BlinnPhong(ambient=0.0, diffuse=1.0, specular=0.0)
    scene = _sphere_scene(shading=shading)
    res = toolkit.render(scene, method, use_field=False) if method == "reference" else toolkit.render(scene, method)
    o, _ = scene.camera.rays(torch.float64)
    b2 = o[..., 0] ** 2 + o[..., 1] ** 2
    hit = b2 < 0.55 ** 2  # away from the silhouette
    z = torch.sqrt((0.36 - b2).clamp_min(0))
    depth = 3 - z
    assert res.depth is not None
    assert (res.depth.double() - depth)[hit].abs().max() < 0.01
    lambert = z / 0.6
    colour = torch.tensor([1.0, 0.8, 0.6], dtype=torch.float64)
    facing = b2 < 0.45 ** 2  # normals from central differences are least accurate at grazing angles
    assert (res.image.double() - lambert[..., None] * colour)[facing].abs().max() < 0.04
    miss = b2 > 0.62 ** 2
    assert (res.alpha[miss] == 0).all() and (res.alpha[hit] == 1).all()


def test_front_to_back_equals_back_to_front():
    scene = toolkit.scenes.load("nested_shells", size=32, width=48)
    a = toolkit.render(scene, "raycast", order="front_to_back")
    b = toolkit.render(scene, "raycast", order="back_to_front")
    assert max_abs_diff(a.image, b.image) < 1e-5
    shaded = toolkit.scenes.load("marschner_lobb", size=24, width=32)
    a = toolkit.render(shaded, "raycast", order="front_to_back", chunk_samples=7)
    b = toolkit.render(shaded, "raycast", order="back_to_front", chunk_samples=7)
    assert max_abs_diff(a.image, b.image) < 1e-5


def test_halving_the_step_changes_little_with_opacity_correction():
    scene = toolkit.scenes.load("gaussian_blob", size=32, width=48)
    a = toolkit.render(scene, "raycast", step=1.0)
    b = toolkit.render(scene, "raycast", step=0.5)
    assert mean_abs_diff(a.image, b.image) < 0.01
    assert b.stats.samples > 1.8 * a.stats.samples


def test_pre_equals_post_classification_for_a_linear_tf():
    scene = toolkit.scenes.load("gaussian_blob", size=32, width=48)
    scene = scene.replace(transfer=toolkit.TransferFunction1D([(0.0, 0.2, 0.4, 0.6, 0.0), (1.0, 1.0, 0.6, 0.2, 0.3)]))
    post = toolkit.render(scene, "raycast", classification="post")
    pre = toolkit.render(scene, "raycast", classification="pre")
    assert max_abs_diff(post.image, pre.image) < 1e-4
    weighted = toolkit.render(scene, "raycast", classification="pre_weighted")
    assert max_abs_diff(post.image, weighted.image) < 0.05


def test_early_termination_saves_samples_on_an_opaque_scene():
    vol = toolkit.Volume(torch.ones(40, 40, 40))  # a solid block: every ray saturates within ~5 voxels
    tf = toolkit.TransferFunction1D([(0.0, 1, 1, 1, 0.0), (1.0, 0.9, 0.7, 0.5, 0.6)])
    scene = toolkit.Scene(vol, tf, toolkit.Camera.orbit(vol, 20, 10, width=48, height=48))
    full = toolkit.render(scene, "raycast")
    early = toolkit.render(scene, "raycast", early_termination=0.99)
    assert early.stats.samples * 2 <= full.stats.samples
    assert early.stats.counters["rays_terminated_early"] > 0
    assert max_abs_diff(full.image, early.image) <= 0.01


@pytest.mark.parametrize("name", ["gaussian_blob", "nested_shells", "sphere"])
@pytest.mark.parametrize("compositing", ["alpha", "mip", "minip", "average", "xray"])
def test_raycast_agrees_with_reference(name, compositing):
    scene = toolkit.scenes.load(name, size=24, width=32, compositing=compositing)
    ref = toolkit.render(scene, "reference", step=0.25, use_field=False)
    res = toolkit.render(scene, "raycast", step=0.25)
    assert max_abs_diff(ref.image, res.image) < 2e-3


def test_shaded_scene_agrees_with_reference_and_filters_run():
    scene = toolkit.scenes.load("marschner_lobb", size=24, width=32)
    ref = toolkit.render(scene, "reference", step=0.25, use_field=False)
    res = toolkit.render(scene, "raycast", step=0.25)
    assert toolkit.metrics.ssim(ref.image, res.image) > 0.99
    for filt, floor in (("nearest", 0.3), ("cubic_bspline", 0.7), ("catmull_rom", 0.8)):
        for grad in ("central", "filter"):
            r = toolkit.render(scene, "raycast", filter=filt, gradient=grad)
            assert torch.isfinite(r.image).all()
            assert toolkit.metrics.ssim(r.image, res.image) > floor


def test_the_plan_runs_only_what_the_scene_needs():
    scene = toolkit.scenes.load("gaussian_blob", size=16, width=16)
    mip = toolkit.render(scene.replace(compositing="mip"), "raycast")
    assert "gradient" not in mip.stats.stages and "shading" not in mip.stats.stages
    shaded = toolkit.render(scene.replace(shading=toolkit.BlinnPhong()), "raycast")
    assert {"gradient", "shading"} <= set(shaded.stats.stages)
    mip_shaded = toolkit.render(scene.replace(compositing="mip", shading=toolkit.BlinnPhong()), "raycast")
    assert "gradient" not in mip_shaded.stats.stages  # a MIP is not shaded
    levoy = scene.replace(transfer=toolkit.TransferFunction2D([(0.5, 1, 1, 1, 0.5)], width=0.1))
    res = toolkit.render(levoy, "raycast")
    assert res.stats.stages == ["gradient"]
    assert res.alpha.max() > 0


def test_label_transfer_function_renders():
    labels = torch.zeros(16, 16, 16, dtype=torch.int64)
    labels[4:12, 4:12, 4:12] = 1
    labels[6:10, 6:10, 6:10] = 2
    vol = toolkit.Volume(torch.rand(16, 16, 16), labels=labels)
    tf = toolkit.LabelTransferFunction({1: (1, 0, 0, 0.1), 2: (0, 0, 1, 0.9)})
    scene = toolkit.Scene(vol, tf, toolkit.Camera.orbit(vol, 0, 0, width=24, height=24))
    post = toolkit.render(scene, "raycast")
    ref = toolkit.render(scene, "reference", step=0.5)
    assert max_abs_diff(post.image, ref.image) < 0.05
    assert post.image[12, 12, 2] > post.image[12, 12, 0]  # the blue core shows through the red


def test_frame_cache_is_reused_and_precompute_reported_apart():
    scene = toolkit.scenes.load("marschner_lobb", size=20, width=16)
    first = toolkit.render(scene, "raycast")
    second = toolkit.render(scene.replace(camera=toolkit.Camera.orbit(scene.volume, 80, 10, width=16, height=16)),
                            "raycast")
    assert first.stats.precompute_seconds > 0
    assert second.stats.precompute_seconds == 0


def test_unknown_method_and_option_errors_name_what_is_supported():
    scene = toolkit.scenes.load("gaussian_blob", size=8, width=8)
    with pytest.raises(ValueError, match="raycast"):
        toolkit.render(scene, "magic")
    with pytest.raises(ValueError, match="supported options: step"):
        toolkit.render(scene, "raycast", stepp=1)
    with pytest.raises(ValueError, match="step"):
        toolkit.render(scene, "raycast", step=0)
    with pytest.raises(ValueError, match="filter"):
        toolkit.render(scene, "raycast", filter="sinc")
    with pytest.raises(ValueError, match="front_to_back"):
        toolkit.render(scene, "raycast", order="back_to_front", early_termination=0.9)
    assert {"raycast", "reference"} <= set(toolkit.methods())


def _spike_scene():
    scene = toolkit.scenes.load("gaussian_blob", size=32, width=40)
    spike = toolkit.TransferFunction1D([(0.0, 0, 0, 0, 0), (0.45, 1, 0.6, 0.2, 0), (0.5, 1, 0.6, 0.2, 0.9),
                                        (0.55, 1, 0.6, 0.2, 0), (1.0, 0, 0, 0, 0)])
    return scene.replace(transfer=spike)


def test_preintegration_keeps_thin_tf_features_at_large_steps():
    scene = _spike_scene()
    ref = toolkit.render(scene, "reference", step=0.05, use_field=False)
    post = toolkit.render(scene, "raycast", step=4.0)
    pre = toolkit.render(scene, "raycast", step=4.0, classification="preintegrated")
    assert mean_abs_diff(pre.image, ref.image) * 2 < mean_abs_diff(post.image, ref.image)
    assert toolkit.metrics.ssim(pre.image, ref.image) > toolkit.metrics.ssim(post.image, ref.image)


def test_preintegration_equals_post_classification_for_a_linear_tf_at_a_fine_step():
    scene = toolkit.scenes.load("gaussian_blob", size=24, width=32)
    scene = scene.replace(transfer=toolkit.TransferFunction1D([(0.0, 0.2, 0.4, 0.6, 0.0), (1.0, 1.0, 0.6, 0.2, 0.4)]))
    post = toolkit.render(scene, "raycast", step=0.1)
    pre = toolkit.render(scene, "raycast", step=0.1, classification="preintegrated")
    assert max_abs_diff(post.image, pre.image) < 2e-3  # the 256² table's own resolution
    with pytest.raises(ValueError, match="unshaded"):
        toolkit.render(scene.replace(shading=toolkit.BlinnPhong()), "raycast", classification="preintegrated")


def test_preintegration_table_diagonal_is_exact():
    from toolkit.transfer import preintegration_table
    tf = toolkit.TransferFunction1D([(0.0, 0.1, 0.2, 0.3, 0.2), (1.0, 0.9, 0.5, 0.1, 0.7)])
    table = preintegration_table(tf, 0.5, 0.25, size=16)
    xs = torch.linspace(0, 1, 16, dtype=torch.float64)
    exact = tf.classify(xs)
    d = torch.arange(16)
    assert torch.allclose(table[0, :3, d, d].T, exact[:, :3], atol=1e-12)
    assert torch.allclose(table[0, 3, d, d], torch.log1p(-exact[:, 3]) * 2 / 0.5, atol=1e-12)


def test_worker_threads_and_chunking_do_not_change_the_image():
    scene = toolkit.scenes.load("marschner_lobb", size=24, width=40).replace(shading=toolkit.BlinnPhong())
    one = toolkit.render(scene, "raycast", workers=1, chunk_rays=16384)
    two = toolkit.render(scene, "raycast", workers=2, chunk_rays=256)
    assert torch.equal(one.image, two.image)
    assert one.stats.samples == two.stats.samples
    assert two.stats.counters["sample_runs"] >= one.stats.counters["sample_runs"]
    with pytest.raises(ValueError, match="workers"):
        toolkit.render(scene, "raycast", workers=0)


def test_value_table_is_within_half_a_bin_of_the_transfer_function():
    from toolkit.methods.raycast import ValueTable
    from toolkit.transfer import log_transmittance
    tf = toolkit.TransferFunction1D.from_colormap("viridis", [(0.0, 0.0), (0.3, 0.9), (1.0, 0.2)], range=(0, 1))
    table = ValueTable(tf, 1.0, torch.float64, None)
    v = torch.cat([torch.rand(5000, dtype=torch.float64), torch.tensor([-3.0, 0.0, 1.0, 7.0], dtype=torch.float64)])
    got = table.lookup(v)
    exact = tf.classify(v.clamp(0, 1))
    # the steepest TF segment changes by 3 per unit value: half a bin is 0.5 / 65535 of the domain
    bound = 3.0 * 0.5 / (table.bins - 1) + 1e-12
    assert (got[:3].T - exact[:, :3]).abs().max() <= bound
    assert (got[3] - log_transmittance(exact[:, 3])).abs().max() <= 2 * bound / (1 - 0.9)
    assert torch.equal(got[:, -2:], table.lookup(torch.tensor([1.0, 7.0], dtype=torch.float64)))


@pytest.mark.parametrize("shaded", [False, True])
@pytest.mark.parametrize("options", [{"chunk_samples": 7}, {"chunk_samples": 7, "early_termination": 0.9},
                                     {"skipping": "octree"}, {"skipping": "distance", "fov": 40.0}])
def test_alpha_fast_path_equals_the_general_march(monkeypatch, shaded, options):
    """The dense, premultiplied alpha march (sorted rays, per-step table, one stretch per ray
    with skipping) against the general chunk march with per-sample opacity correction."""
    import dataclasses
    import importlib
    march = importlib.import_module("toolkit.methods.raycast.march")
    options = dict(options)
    scene = toolkit.scenes.load("marschner_lobb", size=24, width=32, fov=options.pop("fov", None))
    if not shaded:
        scene = scene.replace(shading=None)
    fast = toolkit.render(scene, "raycast", **options)
    monkeypatch.setattr(march, "march_dense", lambda frame, idx: march.march_chunk(
        dataclasses.replace(frame, step_table=None, span=None), idx))
    general = toolkit.render(scene, "raycast", **options)
    # skipping: both take every sample outside empty space, but a sample's float32 coordinates
    # depend on where its run started (a + j·b): rounding of ~1e-5
    tol = 1e-4 if "skipping" in options else 1e-5
    assert max_abs_diff(fast.image, general.image) < tol
    assert float((fast.alpha - general.alpha).abs().max()) < tol
    if "skipping" not in options:
        assert fast.stats.samples == general.stats.samples
        assert fast.stats.counters["rays_terminated_early"] == general.stats.counters["rays_terminated_early"]


def test_skipping_auto_skips_sparse_volumes_only():
    sparse = toolkit.scenes.load("small_blobs", size=32, width=32)
    brute = toolkit.render(sparse, "raycast")
    auto = toolkit.render(sparse, "raycast", skipping="auto")
    assert "skipping" in auto.stats.stages and auto.stats.samples * 3 <= brute.stats.samples
    assert max_abs_diff(brute.image, auto.image) <= 1 / 255
    # every cell visible: nothing to skip, no skipping structure
    vol = toolkit.Volume(torch.full((8, 8, 8), 0.5))
    dense = toolkit.Scene(vol, _grey_tf(0.2), toolkit.Camera.orbit(vol, 30, 20, width=16, height=16))
    assert "skipping" not in toolkit.render(dense, "raycast", skipping="auto").stats.stages
    # operators that take every sample: "auto" means none (no error)
    mip = toolkit.render(sparse.replace(compositing="mip"), "raycast", skipping="auto")
    assert "skipping" not in mip.stats.stages


def test_chunks_are_balanced_over_the_workers():
    import importlib
    size = importlib.import_module("toolkit.methods.raycast.render")._chunk_size
    assert size(8812, 8192, 2) == 4406            # two equal chunks, not 8192 + 620
    assert size(100, 8192, 1) == 100
    assert size(142108, 8192, 2) == 7895          # 18 chunks: 9 per worker
    assert all(size(n, c, w) <= c for n in (1, 7, 5000, 10 ** 6) for c in (1, 64, 8192) for w in (1, 2, 3))


@pytest.mark.parametrize("fov", [None, 35.0])
def test_camera_rows_are_the_cameras_rays_bit_for_bit(fov):
    from toolkit.methods._rays import CameraRows, cast_rays, row_bands
    vol = cube_volume(sphere_field, 12, "sphere")
    cam = toolkit.Camera.orbit(vol, 30, 20, width=37, height=23, fov=fov)
    o, d = cam.rays(torch.float64)
    bands = row_bands(cam.height, cam.width, 100)
    assert bands[0] == (0, 2) and bands[-1][1] == 23 and all(a[1] == b[0] for a, b in zip(bands, bands[1:]))
    whole = cast_rays(cam, vol, 0.5 * vol.min_spacing)
    parts = [cast_rays(cam, vol, 0.5 * vol.min_spacing, rows=r) for r in bands]
    for r0, r1 in bands:
        ob, db = CameraRows(cam, r0, r1).rays(torch.float64)
        assert torch.equal(ob, o[r0:r1]) and torch.equal(db, d[r0:r1])
    for name in ("pixel", "origin", "direction", "t_near", "t_far", "k_first", "count"):
        assert torch.equal(torch.cat([getattr(p, name) for p in parts]), getattr(whole, name)), name
    assert {(p.height, p.width) for p in parts} == {(23, 37)}


@pytest.mark.parametrize("options", [{}, {"skipping": "octree", "early_termination": 0.99},
                                     {"classification": "pre"}, {"compositing": "first_hit"}])
def test_a_frame_cast_in_bands_of_rows_is_the_whole_frame(monkeypatch, options):
    """Large frames are cast band by band (bounded memory): the same image, alpha, depth and counts."""
    import importlib
    render_mod = importlib.import_module("toolkit.methods.raycast.render")
    options = dict(options)
    scene = toolkit.scenes.load("marschner_lobb", size=20, width=30)
    if "compositing" in options:
        scene = scene.replace(compositing=options.pop("compositing"))
    whole = toolkit.render(scene, "raycast", **options)
    monkeypatch.setattr(render_mod, "ONE_BAND_PIXELS", 899)
    monkeypatch.setattr(render_mod, "BAND_PIXELS", 97)   # bands of 3 rows, the last one short
    banded = toolkit.render(scene, "raycast", **options)
    assert banded.stats.counters["rays"] == whole.stats.counters["rays"]
    assert torch.equal(banded.image, whole.image) and torch.equal(banded.alpha, whole.alpha)
    if whole.depth is not None:
        assert torch.equal(banded.depth, whole.depth)
    if "skipping" not in options:   # (a stretch's leaps stop by the share of rays still leaping)
        assert banded.stats.samples == whole.stats.samples
    # the work budget counts the whole frame's lattice (10 bands) before any band is marched
    from toolkit.methods._rays import cast_rays
    total = int(cast_rays(scene.camera, scene.volume, 0.5 * scene.volume.min_spacing).count.sum())
    with pytest.raises(ValueError, match=re.escape(f"about {float(total):.3g} ray samples, beyond max_samples")):
        toolkit.render(scene, "raycast", max_samples=total - 1, **options)


@pytest.mark.parametrize("shape", [(7, 1, 5), (2, 9, 4), (11, 13, 17)])
def test_value_differences_are_the_interpolated_central_gradient(shape):
    """Large volumes shade with gradients differenced from the values at each point: the trilinear
    interpolation of the grid's central differences (one-sided at the faces, zero on a one-sample
    axis), computed from 32 values, equal to sampling the cached gradient grid."""
    from toolkit import reconstruction as rec
    from toolkit.methods.raycast.sources import ValueDifferences
    gen = torch.Generator().manual_seed(3)
    data = torch.rand(shape, dtype=torch.float64, generator=gen)
    spacing = (1.0, 0.7, 1.3)
    hi = torch.tensor([shape[2] - 1, shape[1] - 1, shape[0] - 1], dtype=torch.float64)
    p = torch.rand(4000, 3, dtype=torch.float64, generator=gen) * hi * 1.1 - 0.05 * hi  # a few beyond the faces
    p[:200] = p[:200].round()                                                           # grid nodes and faces
    expected = rec.sample_index(rec.central_differences(data, spacing), p, filter="trilinear")
    values = rec.make_sampler(data, "trilinear")
    diff = ValueDifferences(values, spacing)
    diff.BLOCK = 999                                                                    # several blocks
    got = diff.sample_planes((p.clamp_min(0).minimum(hi) * values.scale - values.shift).T[:, None, :])[:, 0]
    assert float((got - expected).abs().max()) < 1e-12


@pytest.mark.parametrize("method", ["raycast", "parc"])
@pytest.mark.parametrize("options", [{}, {"skipping": "distance"}, {"early_termination": 0.99},
                                     {"order": "back_to_front"}])
def test_large_volumes_shade_without_a_gradient_cache(monkeypatch, method, options):
    """Above GRADIENT_CACHE_VOXELS the shaded frame differences the values at its visible samples:
    the cached frame's image (to float32 rounding), and no gradient volume is built."""
    import importlib
    sources = importlib.import_module("toolkit.methods.raycast.sources")
    scene = toolkit.scenes.load("marschner_lobb", size=20, width=32)
    cached = toolkit.render(scene, method, **options)
    assert any(k[0] == "gradient" for k in scene.volume._cache)
    scene = toolkit.scenes.load("marschner_lobb", size=20, width=32)
    monkeypatch.setattr(sources, "GRADIENT_CACHE_VOXELS", 0)
    diffed = toolkit.render(scene, method, **options)
    assert not any(k[0] == "gradient" for k in scene.volume._cache)
    assert max_abs_diff(cached.image, diffed.image) < 1e-5
    assert torch.equal(cached.alpha, diffed.alpha) and cached.stats.samples == diffed.stats.samples


@pytest.mark.parametrize("method", ["raycast", "parc"])
@pytest.mark.parametrize("options", [{}, {"fov": 40.0}, {"order": "back_to_front"}, {"early_termination": 0.95}])
def test_shading_every_slot_equals_shading_the_visible_samples(monkeypatch, method, options):
    """A run mostly visible is shaded whole (transparent slots keep α'·c = 0), a sparse one through
    its compacted visible samples: the same image, perspective and orthographic, both marches."""
    import importlib
    samples = importlib.import_module("toolkit.methods.raycast.samples")
    options = dict(options)
    scene = toolkit.scenes.load("nested_shells", size=20, width=28, fov=options.pop("fov", None))
    scene = scene.replace(shading=toolkit.BlinnPhong())
    monkeypatch.setattr(samples, "DENSE_SHADING", 2.0)     # never: compact the visible samples
    compact = toolkit.render(scene, method, **options)
    monkeypatch.setattr(samples, "DENSE_SHADING", 0.0)     # always: shade every slot
    whole = toolkit.render(scene, method, **options)
    assert max_abs_diff(compact.image, whole.image) < 1e-6
    assert torch.equal(compact.alpha, whole.alpha)


@pytest.mark.parametrize("method", ["raycast", "parc"])
@pytest.mark.parametrize("shaded", [False, True])
@pytest.mark.parametrize("fov", [None, 40.0])
def test_colours_at_the_visible_samples_equal_every_slots(monkeypatch, method, shaded, fov):
    """A brute-force frame that reads colours (and shades) at its visible samples only and
    scatter-adds them per ray gives the image of the frame that reads every slot's colour (PARC's
    bounded rays always read every slot's)."""
    import importlib
    frame_mod = importlib.import_module("toolkit.methods.raycast.frame")
    scene = toolkit.scenes.load("nested_shells", size=20, width=28, fov=fov)
    scene = scene.replace(shading=toolkit.BlinnPhong() if shaded else None)
    seen = []
    build = frame_mod.Frame.build.__func__

    def spy(cls, *args, **kwargs):
        frame = build(cls, *args, **kwargs)
        seen.append(frame.compact_colours)
        return frame
    monkeypatch.setattr(frame_mod.Frame, "build", classmethod(spy))
    samples_mod = importlib.import_module("toolkit.methods.raycast.samples")
    monkeypatch.setattr(samples_mod, "COMPACT_OCCUPANCY", 2.0)    # always compact
    compact = toolkit.render(scene, method, skipping=None)
    monkeypatch.setattr(samples_mod, "COMPACT_OCCUPANCY", 0.0)    # never
    whole = toolkit.render(scene, method, skipping=None)
    if method == "parc":   # its rays are bounded to occupied space: colours read for every slot
        assert seen and not any(seen)
    else:
        assert seen and all(seen[:len(seen) // 2]) and not any(seen[len(seen) // 2:])
    assert max_abs_diff(compact.image, whole.image) < 1e-6
    assert float((compact.alpha - whole.alpha).abs().max()) < 1e-6
    assert compact.stats.samples == whole.stats.samples


def test_brute_force_frames_build_no_skipping_structure():
    """Choosing whether to compact colours estimates the visible share from a sample of voxels:
    a frame without skipping builds no pyramid, occupancy or distance field (they are volume-sized)."""
    from toolkit.methods.raycast.sources import visible_share
    scene = toolkit.scenes.load("nested_shells", size=48, width=24).replace(shading=toolkit.BlinnPhong())
    res = toolkit.render(scene, "raycast")
    assert "skipping" not in res.stats.stages
    kinds = {k[0] for k in scene.volume._cache}
    assert "visible_share" in kinds and not kinds & {"minmax_pyramid", "occupancy", "distance_field", "occupied_share"}
    full = float((scene.transfer.classify(scene.volume.data.reshape(-1))[..., 3] > 0).float().mean())
    assert abs(visible_share(scene) - full) < 0.02      # 2^16 of 110,592 voxels drawn


def test_interleaved_gradient_sampler_equals_the_planar_one():
    """The channels-last slice-pair image samples the same values, bit for bit."""
    from toolkit import reconstruction as rec
    from toolkit.methods.raycast.sources import InterleavedSlabSampler
    g = torch.rand(3, 9, 7, 6, generator=torch.Generator().manual_seed(3))
    planar, inter = rec.make_sampler(g, "trilinear"), InterleavedSlabSampler(g)
    assert inter.image.stride(1) == 1 and torch.equal(planar.stack, inter.stack)
    idx = torch.rand(2, 50, 3, generator=torch.Generator().manual_seed(4)) * torch.tensor([5.0, 6.0, 8.0])
    pts = (idx * planar.scale - planar.shift).movedim(-1, 0).contiguous()
    assert torch.equal(planar.sample_planes(pts.clone()), inter.sample_planes(pts.clone()))


@pytest.mark.parametrize("skipping", ["octree", "distance"])
def test_values_and_gradients_in_one_fetch_equal_two(monkeypatch, skipping):
    """A shaded frame with skipping samples value and gradient in one channels-last fetch: the
    image of the frame that samples the value, then the gradients at the visible samples."""
    import dataclasses
    import importlib
    frame_mod = importlib.import_module("toolkit.methods.raycast.frame")
    scene = toolkit.scenes.load("nested_shells", size=20, width=28, fov=40.0).replace(shading=toolkit.BlinnPhong())
    build = frame_mod.Frame.build.__func__
    seen = []

    def two_fetches(cls, *args, **kwargs):
        frame = build(cls, *args, **kwargs)
        seen.append(frame.joint_gradients)
        return dataclasses.replace(frame, joint_gradients=False)
    one = toolkit.render(scene, "raycast", skipping=skipping)
    monkeypatch.setattr(frame_mod.Frame, "build", classmethod(two_fetches))
    two = toolkit.render(scene, "raycast", skipping=skipping)
    assert seen and all(seen)
    assert torch.equal(one.image, two.image) and torch.equal(one.alpha, two.alpha)
