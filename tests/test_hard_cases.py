"""Hard cases: every method on every case it supports stays finite, deterministic and close to the oracle.

Tolerances (max abs pixel difference against ``reference`` at the same step, float64, the grid's
own trilinear field) are per method: the ray casters share the oracle's lattice, so they agree to
float32 rounding; object-order and hybrid methods resample differently and get a looser bound.
Where a method does not support a case (an operator, a camera) it must raise a ValueError that
names what is supported.
"""
import math

import pytest
import torch
from hypothesis import given, settings, strategies as st

import toolkit
from toolkit.camera import ray_box
from toolkit.compositing import Alpha
from toolkit.scenes import HARD_CASE_OPTIONS
from toolkit.transfer import correct_opacity

HARD = toolkit.scenes.names(hard=True)
COMPOSITING = ["alpha", "mip", "average", "xray", "first_hit"]
WIDTH = {"hard_camera_inside": 16, "hard_tiny_step": 6, "hard_splat_tiny": 16, "hard_splat_huge": 64}
# max |pixel - reference| per method; ray casters follow the oracle's lattice exactly
TOLERANCE = {"raycast": 2e-4, "parc": 2e-4}
# cases whose content is a knife edge for float32 rounding: values jump by 1e4 per voxel
LOOSE = {"hard_out_of_range": 5e-2}
# splatting reconstructs with its own kernel (a truncated Gaussian, prefiltered), not trilinear, so
# its bound is per case: about twice the worst seen over alpha, mip, average and xray. Switching
# the reference's own filter to a cubic one moves it by as much on the worst cases (2x2x2: 0.35
# on mip, anisotropic: 0.15 on alpha), so these are reconstruction differences, not errors.
SPLAT = {"hard_saturated": 2e-3, "hard_transparent": 1e-3, "hard_underflow": 1e-3, "hard_tiny_step": 0.015,
         "hard_huge_step": 0.02, "hard_axis_rays": 0.06, "hard_camera_on_face": 0.04, "hard_camera_inside": 0.08,
         "hard_looking_away": 1e-6, "hard_near_plane": 0.07, "hard_constant_shaded": 2e-3, "hard_one_slice": 1e-6,
         "hard_2x2x2": 0.45, "hard_anisotropic": 0.08, "hard_out_of_range": 0.05, "hard_plateau": 5e-3,
         "hard_splat_tiny": 0.04, "hard_splat_huge": 0.10}
# shear-warp samples planes through the slices and warps an intermediate image, so it also
# gets a bound per case: about 1.2-2x the worst seen. The large ones are lattice differences that
# vanish as both steps shrink (2x2x2: <= 0.015 at step 0.02), the huge step's different sample
# positions, and the warp interpolating values that jump by 1e4 per voxel (out of range).
SHEARWARP = {"hard_saturated": 1e-2, "hard_transparent": 1e-3, "hard_underflow": 1e-3, "hard_tiny_step": 1e-3,
             "hard_huge_step": 0.35, "hard_axis_rays": 1e-3, "hard_camera_on_face": 1e-3, "hard_looking_away": 1e-3,
             "hard_constant_shaded": 3e-2, "hard_2x2x2": 0.2, "hard_anisotropic": 3e-2, "hard_out_of_range": 0.4,
             "hard_plateau": 3e-2, "hard_splat_tiny": 5e-2, "hard_splat_huge": 2e-2}
# huge steps: splatting has no step, so it is compared with the reference at step 0.5 (the
# reference at its own step 8 is the coarse one there)
SPLAT_REFERENCE_STEP = 0.5
METHODS = [m for m in toolkit.methods() if m != "reference"]


def _case(name, compositing):
    scene = toolkit.scenes.load(name, width=WIDTH.get(name, 24))
    return scene.replace(compositing=compositing)


def _render_or_refusal(scene, method, **options):
    spec = toolkit.methods.get(method)
    opts = {k: v for k, v in options.items() if k in spec.options.__dataclass_fields__}
    try:
        return toolkit.render(scene, method, **opts), opts
    except ValueError as exc:
        # a refusal must say what is supported, or name the option / case it refuses
        assert any(w in str(exc) for w in ("support", "only", "applies", "needs")), str(exc)
        return None, opts


@pytest.mark.parametrize("compositing", COMPOSITING)
@pytest.mark.parametrize("case", HARD)
@pytest.mark.parametrize("method", METHODS)
def test_matrix(method, case, compositing):
    scene = _case(case, compositing)
    options = HARD_CASE_OPTIONS.get(case, {})
    res, used = _render_or_refusal(scene, method, **options)
    if res is None:
        return
    img = res.image
    assert torch.isfinite(img).all() and torch.isfinite(res.alpha).all()
    assert float(img.min()) >= 0 and float(img.max()) <= 1
    again, _ = _render_or_refusal(scene, method, **options)
    assert torch.equal(again.image, img), "rendering twice must be bit-identical"
    if method in TOLERANCE:
        ref = toolkit.render(scene, "reference", step=used.get("step", 0.5), use_field=False)
        tol = LOOSE.get(case, TOLERANCE[method])
        assert float((img - ref.image).abs().max()) <= tol
    elif method == "shearwarp":
        ref = toolkit.render(scene, "reference", step=used.get("step", 0.5), use_field=False)
        assert float((img - ref.image).abs().max()) <= SHEARWARP[case]
    elif method == "splat":
        ref = toolkit.render(scene, "reference", step=SPLAT_REFERENCE_STEP, use_field=False)
        assert float((img - ref.image).abs().max()) <= SPLAT[case]


@pytest.mark.parametrize("case", ["hard_axis_rays", "hard_camera_inside", "hard_anisotropic", "hard_saturated"])
@pytest.mark.parametrize("method", METHODS)
def test_thread_count_does_not_change_the_image(method, case):
    scene = _case(case, "alpha")
    torch.set_num_threads(1)
    one, _ = _render_or_refusal(scene, method)
    torch.set_num_threads(2)
    two, _ = _render_or_refusal(scene, method)
    if one is None:
        return
    assert float((one.image - two.image).abs().max()) <= 1e-5


@pytest.mark.parametrize("name", ["gaussian_blob", "nested_shells", "marschner_lobb"])
def test_float32_and_float64_agree(name):
    scene = toolkit.scenes.load(name, size=24, width=32)
    vol64 = scene.volume.to(torch.float64)
    a = toolkit.render(scene, "raycast")
    b = toolkit.render(scene.replace(volume=vol64), "raycast")
    assert float((a.image - b.image).abs().max()) <= 1e-4


def test_known_results_of_the_cases():
    # looking away: nothing at all
    res = toolkit.render(_case("hard_looking_away", "alpha"), "raycast")
    assert res.alpha.max() == 0 and res.stats.samples == 0
    # saturated alpha: the front sample's colour, fully opaque where rays cross the box
    res = toolkit.render(_case("hard_saturated", "alpha"), "raycast")
    inside = res.alpha > 0
    assert torch.allclose(res.alpha[inside], torch.ones_like(res.alpha[inside]))
    # long, nearly transparent slab: alpha = 1 - (1 - 1e-6)^L to float64 accuracy
    scene = _case("hard_transparent", "alpha")
    res = toolkit.render(scene, "raycast")
    length = scene.volume.bounds[1][2] - scene.volume.bounds[0][2]
    expected = -math.expm1(float(length) * math.log1p(-1e-6))
    assert res.alpha.max().item() == pytest.approx(expected, rel=1e-4)
    # transmittance underflow: thousands of samples at alpha ~ 1 give alpha 1, colour finite
    res = toolkit.render(_case("hard_underflow", "alpha"), "raycast")
    assert res.alpha.max().item() == 1.0 and torch.isfinite(res.image).all()
    # a constant volume shades by the ambient term only (zero gradients, no NaN)
    res = toolkit.render(_case("hard_constant_shaded", "first_hit"), "raycast")
    hit = res.alpha > 0
    assert torch.allclose(res.image[hit][:, 0], torch.full_like(res.image[hit][:, 0], 0.9 * 0.3), atol=1e-6)


# -- properties of the core pieces ---------------------------------------------------------------
@settings(max_examples=40, deadline=None)
@given(st.lists(st.tuples(st.floats(0, 1), st.floats(0, 1), st.floats(0, 1), st.floats(0, 1)), min_size=1,
                max_size=40), st.integers(1, 7))
def test_compositing_order_invariance(samples, split):
    rgba = torch.tensor(samples, dtype=torch.float64)
    rgb = rgba[None, :, :3].permute(2, 0, 1)          # (3, 1, S)
    log_t = torch.log1p(-rgba[None, :, 3].clamp(max=1 - 1e-12))
    op = Alpha()
    f2b = op.start(1, torch.float64, None)
    b2f = op.start(1, torch.float64, None)
    cuts = list(range(0, rgba.shape[0], split)) + [rgba.shape[0]]
    for a, b in zip(cuts[:-1], cuts[1:]):
        op.accumulate(f2b, rgb=rgb[:, :, a:b], log_t=log_t[:, a:b])
    for a, b in reversed(list(zip(cuts[:-1], cuts[1:]))):
        op.accumulate_back_to_front(b2f, rgb=rgb[:, :, a:b], log_t=log_t[:, a:b])
    # the textbook recursion
    c, acc = torch.zeros(3, dtype=torch.float64), 0.0
    for r, g, bl, al in samples:
        al = min(al, 1 - 1e-12)
        c += (1 - acc) * al * torch.tensor([r, g, bl], dtype=torch.float64)
        acc += (1 - acc) * al
    assert torch.allclose(f2b["colour"][0], c, atol=1e-9)
    assert torch.allclose(b2f["colour"][0], c, atol=1e-9)


@settings(max_examples=60, deadline=None)
@given(st.floats(0, 1), st.floats(1e-4, 20))
def test_opacity_correction_composes(alpha, ratio):
    a = torch.tensor([alpha], dtype=torch.float64)
    whole = correct_opacity(a, ratio)
    half = correct_opacity(a, ratio / 2)
    assert float(1 - (1 - half) ** 2) == pytest.approx(float(whole), abs=1e-9)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(-3, 3), min_size=3, max_size=3), st.lists(st.sampled_from([-1.0, -0.5, 0.0, 0.5, 1.0]),
                                                                    min_size=3, max_size=3))
def test_ray_box_against_brute_force(origin, direction):
    if not any(direction):
        return
    o = torch.tensor([origin], dtype=torch.float64)
    d = torch.tensor([direction], dtype=torch.float64)
    lo, hi = -torch.ones(3, dtype=torch.float64), torch.ones(3, dtype=torch.float64)
    t0, t1 = ray_box(o, d, lo, hi)
    ts = torch.linspace(-20, 20, 40001, dtype=torch.float64)
    p = o + ts[:, None] * d
    inside = ((p >= lo - 1e-12) & (p <= hi + 1e-12)).all(1)
    if bool(inside.any()):
        assert float(t0) <= float(ts[inside].min()) + 1e-3 and float(t1) >= float(ts[inside].max()) - 1e-3
        assert float(t0) >= float(ts[inside].min()) - 1e-3 - 1e-9 and float(t1) <= float(ts[inside].max()) + 1e-3
    else:
        assert not float(t0) <= float(t1) or float(t1 - t0) < 2e-3


@settings(max_examples=40, deadline=None)
@given(st.lists(st.tuples(st.floats(0, 1), st.floats(0, 1), st.floats(0, 1), st.floats(0, 1)), min_size=2, max_size=8),
       st.lists(st.floats(-2, 3), min_size=1, max_size=50))
def test_tf_interpolation_stays_within_control_points(colours, values):
    xs = torch.linspace(0, 1, len(colours))
    tf = toolkit.TransferFunction1D([(float(x), *c) for x, c in zip(xs, colours)])
    out = tf.classify(torch.tensor(values, dtype=torch.float64))
    pts = torch.tensor(colours, dtype=torch.float64)
    assert (out >= pts.min(0).values - 1e-12).all() and (out <= pts.max(0).values + 1e-12).all()
    table = tf.lookup(torch.tensor(values, dtype=torch.float32))
    assert (table[:3].T >= pts[:, :3].min(0).values.float() - 1e-6).all()
    assert (table[:3].T <= pts[:, :3].max(0).values.float() + 1e-6).all()
