"""Bad input at the method level: hostile options, unbounded work, degenerate TF domains, NaN
sources, degenerate images; and the two oracle findings of the fuzzing issue (the reference's
convergence, shear-warp's mirror symmetry).

Every case ends in a ValueError naming the argument (or the budget) or in a finite image in
[0, 1]; none may hang, so the slow ones run under an alarm.
"""
from __future__ import annotations

import contextlib
import dataclasses
import math
import signal
import time

import pytest
import torch

import toolkit
from toolkit import Camera, RegionOfInterest, Scene, TransferFunction1D, Volume
from toolkit.transfer import LabelTransferFunction

METHODS = toolkit.methods()
HOSTILE = [None, "abc", [1], math.inf, math.nan, -1, 0, 2 ** 31, True]


@contextlib.contextmanager
def deadline(seconds: int):
    """Fail (instead of hanging the suite) when the body runs longer than ``seconds``."""
    def expired(*_):
        raise AssertionError(f"still running after {seconds} s: work must be bounded")
    old = signal.signal(signal.SIGALRM, expired)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


def _scene(data=None, *, spacing=(1.0, 1.0, 1.0), tf=None, width=6, height=None, fov=None, **kw):
    data = torch.rand(5, 5, 5, generator=torch.Generator().manual_seed(0)) if data is None else data
    vol = Volume(data, spacing=spacing)
    tf = tf or TransferFunction1D([(0.0, 1.0, 1.0, 1.0, 0.0), (1.0, 1.0, 0.5, 0.2, 0.8)])
    cam = Camera.orbit(vol, azimuth=30, elevation=20, width=width, height=height or width, fov=fov)
    return Scene(volume=vol, transfer=tf, camera=cam, **kw)


def _finite_image(res):
    assert torch.isfinite(res.image).all() and torch.isfinite(res.alpha).all()
    assert float(res.image.min()) >= 0 and float(res.image.max()) <= 1
    assert float(res.alpha.min()) >= 0 and float(res.alpha.max()) <= 1


# -- item 6: every option of every method against hostile values ------------------------------------
def _option_cases():
    for m in METHODS:
        for f in dataclasses.fields(toolkit.methods.get(m).options):
            for v in HOSTILE:
                yield pytest.param(m, f.name, v, id=f"{m}-{f.name}-{v!r}")


@pytest.mark.parametrize("method, name, value", list(_option_cases()))
def test_hostile_option_values(method, name, value):
    spec = toolkit.methods.get(method)
    # the options class itself (direct construction, as the bench and the explorer do)
    try:
        spec.options(**{name: value})
        built = True
    except ValueError as exc:
        assert name in str(exc), str(exc)
        built = False
    # through render: a ValueError naming the option, or a finite image (quickly)
    with deadline(30):
        try:
            res = toolkit.render(_scene(), method, **{name: value})
        except ValueError as exc:
            assert name in str(exc), str(exc)
            return
    _finite_image(res)
    # render coerces ("0.5" -> 0.5, 2.0 -> 2); the class must not accept what render refuses
    assert built or isinstance(value, str), f"{name}={value!r} refused by the class, accepted by render"


@pytest.mark.parametrize("method", METHODS)
def test_boolean_options_must_be_bool(method):
    spec = toolkit.methods.get(method)
    defaults = spec.options()
    for f in dataclasses.fields(spec.options):
        if isinstance(getattr(defaults, f.name), bool):
            for bad in (1, 0, "yes", None, 1.0):
                with pytest.raises(ValueError, match=f.name):
                    spec.options(**{f.name: bad})


# -- item 1: a one-point TF far from zero (the TF domain collapses: lo + 1.0 == lo) -------------------
@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("value", [1e20, -3e30, 0.5])
def test_one_point_tf_with_a_collapsed_domain(method, value):
    tf = TransferFunction1D([(value, 0.8, 0.6, 0.4, 0.5)])
    res = toolkit.render(_scene(tf=tf), method)
    _finite_image(res)
    # a one-point TF is constant: every method sees a uniform, absorbing medium
    assert float(res.alpha.max()) > 0.5


def test_value_table_of_a_collapsed_domain_is_the_constant():
    from toolkit.transfer import ValueTable
    tf = TransferFunction1D([(1e20, 0.8, 0.6, 0.4, 0.5)])
    table = ValueTable(tf, 1.0, torch.float32, None, bins=16)
    out = table.lookup(torch.tensor([0.0, 1e20, -5.0, 3e21]))
    assert torch.isfinite(out).all()
    assert torch.allclose(out[:3], torch.tensor([0.8, 0.6, 0.4])[:, None].expand(3, 4))
    looked = tf.lookup(torch.tensor([0.0, 1e20]))
    assert torch.isfinite(looked).all() and torch.allclose(looked[:3], torch.tensor([0.8, 0.6, 0.4])[:, None])


# -- items 2, 3: work is bounded (max_samples) and underflowing steps are refused ------------------------
@pytest.mark.parametrize("method, options", [("raycast", {}), ("parc", {}), ("reference", {}), ("shearwarp", {}),
                                             ("splat", {}), ("splat", {"sheet_mode": "image_aligned"})])
def test_extreme_anisotropic_spacing_is_bounded(method, options):
    data = torch.rand(9, 6, 6, generator=torch.Generator().manual_seed(2))
    scene = _scene(data, spacing=(10.0, 0.5, 1e6), width=1)
    with deadline(60):
        try:
            res = toolkit.render(scene, method, **options)
        except ValueError as exc:
            assert "max_samples" in str(exc) and "about" in str(exc), str(exc)
            return
    _finite_image(res)


@pytest.mark.parametrize("method", ["raycast", "parc", "reference", "shearwarp"])
@pytest.mark.parametrize("step", [1e-300, 1e-20])
def test_underflowing_steps_are_refused(method, step):
    with deadline(30), pytest.raises(ValueError, match="step"):
        toolkit.render(_scene(), method, step=step)


@pytest.mark.parametrize("method", ["raycast", "parc", "reference", "shearwarp"])
def test_a_tiny_step_beyond_the_budget_is_refused_quickly(method):
    t0 = time.perf_counter()
    with deadline(30), pytest.raises(ValueError, match="max_samples") as info:
        toolkit.render(_scene(), method, step=1e-9)
    assert "step" in str(info.value)
    assert time.perf_counter() - t0 < 20


@pytest.mark.parametrize("method", METHODS)
def test_the_budget_option_raises_and_lowers_the_limit(method):
    scene = _scene()
    res = toolkit.render(scene, method)
    with pytest.raises(ValueError, match="max_samples"):
        toolkit.render(scene, method, max_samples=1)
    again = toolkit.render(scene, method, max_samples=10 ** 12)
    assert torch.equal(again.image, res.image)


# -- item 4: splat with a soft region of interest on axis-parallel rays ---------------------------------
@pytest.mark.parametrize("falloff", [0.0, 1.0])
def test_splat_region_of_interest_with_falloff_has_no_nan(falloff):
    base = TransferFunction1D([(0.0, 1.0, 1.0, 1.0, 0.0), (1.0, 1.0, 0.5, 0.2, 0.8)])
    tf = RegionOfInterest(base, sphere=((2.5, 2.5, 2.5), 2.0), falloff=falloff)
    data = torch.rand(6, 6, 6, generator=torch.Generator().manual_seed(0))
    vol = Volume(data)
    # azimuth 0, elevation 0: the rays are axis-parallel, those beside the box miss it (t_near = inf)
    cam = Camera.orbit(vol, azimuth=0, elevation=0, width=16, height=16)
    scene = Scene(volume=vol, transfer=tf, camera=cam)
    res = toolkit.render(scene, "splat")
    _finite_image(res)
    # the splat of random data differs from the ray caster's trilinear field by its kernel (about
    # 0.16 here with or without the falloff), not by the region's weights
    ray = toolkit.render(scene, "raycast")
    assert float((res.image - ray.image).abs().max()) < 0.25


# -- item 5: shear-warp, perspective, an image one pixel wide or tall ----------------------------------
@pytest.mark.parametrize("width, height", [(1, 8), (8, 1), (1, 1)])
def test_shearwarp_perspective_one_pixel_images(width, height):
    scene = _scene(width=width, height=height, fov=40)
    res = toolkit.render(scene, "shearwarp")
    _finite_image(res)
    assert res.image.shape == (height, width, 3)
    # the one pixel matches the same pixel of a larger image through the same camera centre
    ref = toolkit.render(scene, "raycast", step=0.25)
    assert float((res.image - ref.image).abs().max()) < 0.1


# -- item 16: a label id of 10**7 -----------------------------------------------------------------------
def test_label_tf_with_a_huge_label_id_is_sparse():
    labels = torch.zeros(5, 5, 5, dtype=torch.int64)
    labels[1:4, 1:4, 1:4] = 10 ** 7
    labels[2, 2, 2] = 3
    vol = Volume(torch.rand(5, 5, 5, generator=torch.Generator().manual_seed(0)), labels=labels)
    colours = {3: (1.0, 0.0, 0.0, 0.9), 10 ** 7: (0.0, 1.0, 0.0, 0.5), 10 ** 9: (0.0, 0.0, 1.0, 1.0)}
    t0 = time.perf_counter()
    tf = LabelTransferFunction(colours, default=(0.1, 0.1, 0.1, 0.05))
    assert time.perf_counter() - t0 < 1.0
    rgba = tf.classify(labels=torch.tensor([0, 3, 10 ** 7, 10 ** 9, 5, -1, 10 ** 12]))
    want = torch.tensor([[0.1, 0.1, 0.1, 0.05], [1.0, 0.0, 0.0, 0.9], [0.0, 1.0, 0.0, 0.5], [0.0, 0.0, 1.0, 1.0],
                         [0.1, 0.1, 0.1, 0.05], [0.1, 0.1, 0.1, 0.05], [0.1, 0.1, 0.1, 0.05]], dtype=torch.float64)
    assert torch.equal(rgba, want)
    cam = Camera.orbit(vol, azimuth=30, elevation=20, width=8, height=8)
    for method in ("raycast", "splat"):
        _finite_image(toolkit.render(Scene(volume=vol, transfer=tf, camera=cam), method))


def test_label_tf_lookup_is_unchanged_for_small_ids():
    tf = LabelTransferFunction({1: (1.0, 0.0, 0.0, 1.0), 4: (0.0, 0.5, 1.0, 0.25)})
    lab = torch.tensor([[0, 1, 2], [3, 4, 5]])
    rgba = tf.classify(labels=lab.to(torch.float32) + 0.2, value=torch.zeros(2, 3, dtype=torch.float32))
    assert rgba.dtype == torch.float32 and rgba.shape == (2, 3, 4)
    assert torch.equal(rgba[0, 1], torch.tensor([1.0, 0.0, 0.0, 1.0]))
    assert torch.equal(rgba[1, 1], torch.tensor([0.0, 0.5, 1.0, 0.25]))
    assert float(rgba[0, 0].abs().sum()) == 0 and float(rgba[1, 2].abs().sum()) == 0


# -- item 17: the reference is an oracle only where it has converged ------------------------------------
def _narrow_peak_scene():
    scene = toolkit.scenes.load("gaussian_blob", size=16, width=16)
    tf = TransferFunction1D([(0.0, 1.0, 1.0, 1.0, 0.0), (0.55, 1.0, 0.8, 0.5, 0.0), (0.6, 1.0, 0.8, 0.5, 0.6),
                             (0.65, 1.0, 0.8, 0.5, 0.0), (1.0, 1.0, 1.0, 1.0, 0.0)])
    return scene.replace(transfer=tf)


def test_reference_default_converges_on_a_narrow_tf_peak():
    scene = _narrow_peak_scene()
    converged = toolkit.render(scene, "reference", step=0.00625)
    res = toolkit.render(scene, "reference")
    est = res.stats.counters["error_estimate"]
    err = float((res.image - converged.image).abs().max())
    assert est <= 1e-3
    assert err <= 3e-3, (err, est)
    assert res.stats.counters["step"] < 0.1
    # the old fixed default (0.1) is measurably further off than the adaptive result
    old = toolkit.render(scene, "reference", step=0.1)
    assert float((old.image - converged.image).abs().max()) > err


def test_reference_explicit_step_means_exactly_that_step():
    scene = _narrow_peak_scene()
    res = toolkit.render(scene, "reference", step=0.25)
    assert res.stats.counters["step"] == 0.25
    assert "error_estimate" not in res.stats.counters
    again = toolkit.render(scene, "reference", step=0.25)
    assert torch.equal(res.image, again.image)


def test_reference_adaptive_exits_early_on_smooth_scenes():
    scene = toolkit.scenes.load("gaussian_blob", size=12, width=8)
    res = toolkit.render(scene, "reference")
    assert res.stats.counters["error_estimate"] <= 1e-3
    assert res.stats.counters["refinements"] == 1


# -- item 18: shear-warp is mirror-symmetric at even image widths ----------------------------------------
def _mirrored_pair(width, compositing, method, **options):
    data = torch.rand(9, 10, 11, generator=torch.Generator().manual_seed(1))
    vol, vol_m = Volume(data), Volume(data.flip(-1).contiguous())
    cx = 5.0                                                    # the box spans x in [0, 10]
    eye, target, up = (3.0, 14.0, 30.0), (5.5, 4.0, 4.0), (0.2, 1.0, 0.1)
    mirror = lambda p: (2 * cx - p[0], p[1], p[2])             # noqa: E731
    cam = Camera.look_at(eye, target, up, width=width, height=width, view_height=16.0)
    cam_m = Camera.look_at(mirror(eye), mirror(target), (-up[0], up[1], up[2]), width=width, height=width,
                           view_height=16.0)
    tf = TransferFunction1D([(0.0, 1.0, 0.5, 0.2, 0.0), (1.0, 0.2, 0.5, 1.0, 0.6)])
    a = toolkit.render(Scene(volume=vol, transfer=tf, camera=cam, compositing=compositing), method, **options)
    b = toolkit.render(Scene(volume=vol_m, transfer=tf, camera=cam_m, compositing=compositing), method, **options)
    return float((a.image - b.image.flip(1)).abs().max())


@pytest.mark.parametrize("width", [16, 17])
@pytest.mark.parametrize("compositing", ["mip", "alpha"])
def test_shearwarp_is_mirror_symmetric(width, compositing):
    # the ray caster is symmetric to float32 rounding: the scene pair is a true mirror pair
    assert _mirrored_pair(width, compositing, "raycast") < 1e-5
    assert _mirrored_pair(width, compositing, "shearwarp") < 1e-4


# -- scales beyond float32, images beyond memory ---------------------------------------------------
@pytest.mark.parametrize("method", METHODS)
def test_huge_images_are_refused_before_any_work(method):
    # a 20000² image of a 5³ volume: the image buffers alone would take 6 GiB
    scene = _scene(width=20000)
    t0 = time.perf_counter()
    with pytest.raises(ValueError, match=r"width=20000 × height=20000.*max_pixels"):
        toolkit.render(scene, method)
    assert time.perf_counter() - t0 < 5.0


def test_max_pixels_bounds_and_raises_the_image_limit():
    with pytest.raises(ValueError, match="max_pixels"):
        toolkit.render(_scene(width=6), "raycast", max_pixels=35)
    _finite_image(toolkit.render(_scene(width=6), "raycast", max_pixels=36))
    with pytest.raises(ValueError, match="max_pixels"):
        toolkit.render(_scene(width=6), "raycast", max_pixels=0)


@pytest.mark.parametrize("build, name", [
    (lambda: Volume(torch.rand(4, 4, 4), spacing=(1.0, 1e-300, 1.0)), "spacing"),
    (lambda: Volume(torch.rand(4, 4, 4), spacing=(1.0, 1e300, 1.0)), "spacing"),
    (lambda: Volume(torch.rand(4, 4, 4), origin=(1e300, 0.0, 0.0)), "origin"),
    (lambda: Camera.orbit(Volume(torch.rand(4, 4, 4)), zoom=1e300), "zoom"),
    (lambda: Camera.orbit(Volume(torch.rand(4, 4, 4)), zoom=1e-300), "zoom"),
    (lambda: TransferFunction1D([(0.0, 1, 1, 1, 0.0), (1.0, 1, 1, 1, 1.0)], opacity_unit_distance=1e-40),
     "opacity_unit_distance"),
])
def test_scales_that_overflow_float32_name_their_argument(build, name):
    # each rendered NaN images (or a division by zero deep in a method) before it was refused
    with pytest.raises(ValueError, match=rf"^{name} must"):
        build()


@pytest.mark.parametrize("method", ["raycast", "parc"])
def test_a_step_beyond_float32_is_refused_by_name(method):
    with pytest.raises(ValueError, match=r"step must be a finite number in \(0, 1e\+06\]"):
        toolkit.render(_scene(), method, step=1e39)


def test_extreme_but_valid_scales_render_finite_images():
    for method in METHODS:
        _finite_image(toolkit.render(_scene(spacing=(1e-6, 1e-6, 2e-6)), method))
        _finite_image(toolkit.render(_scene(spacing=(1e6, 1e6, 1e6)), method))


@pytest.mark.parametrize("size", [100000, 1500, 2.5, True, 0])
def test_scene_size_is_bounded_and_an_integer(size):
    with pytest.raises(ValueError, match="size must be an integer in"):
        toolkit.scenes.load("sphere", size=size)


@pytest.mark.parametrize("threads", ["abc", math.inf, 2 ** 31, [1], 0])
def test_vtk_peer_threads_name_themselves(threads):
    pytest.importorskip("pyvista")
    with pytest.raises(ValueError, match="threads must be an integer"):
        toolkit.peers.render_vtk(_scene(), threads=threads)


def test_vtk_peer_refuses_huge_images_and_steps():
    pytest.importorskip("pyvista")
    with pytest.raises(ValueError, match="max_pixels"):
        toolkit.peers.render_vtk(_scene(width=20000))
    with pytest.raises(ValueError, match="sample_distance"):
        toolkit.peers.render_vtk(_scene(), sample_distance=1e308)
