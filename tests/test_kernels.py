"""Each fast kernel of the shared stages against its exact twin, on shared fixtures.

The renderers use fast forms (nearest-bin value tables, channel-first shading without
``vector_norm``, opacity correction from stored logarithms, leaps over empty space); each is
compared here with the plain form it stands for: ``TransferFunction1D.classify``,
``transfer.correct_opacity``, ``BlinnPhong.shade`` / ``shading.normal_dot_eye``, and the brute-force
sample lattice.
"""
from __future__ import annotations

import math

import pytest
import torch

import toolkit
from toolkit import reconstruction as rec
from toolkit.shading import (BlinnPhong, eye_normals, headlight_cos, normal_dot_eye, pow_,
                             vector_length)
from toolkit.transfer import (ValueTable, correct_opacity, corrected_opacity_from_log,
                              log_transmittance)


# -- shared fixtures ---------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def steep_tf():
    """A TF whose steepest segment is known: opacity rises by 0.9 over 0.3 (slope 3)."""
    return toolkit.TransferFunction1D.from_colormap("viridis", [(0.0, 0.0), (0.3, 0.9), (1.0, 0.2)],
                                                    range=(0, 1))


@pytest.fixture(scope="module")
def gradients():
    """Channel-first gradients ``(3, 40, 7)`` in float64, with zero and tiny vectors among them."""
    g = torch.randn(3, 40, 7, dtype=torch.float64, generator=torch.Generator().manual_seed(3))
    g[:, 0, :3] = 0.0
    g[:, 1, 0] = 1e-14
    return g


@pytest.fixture(scope="module")
def to_eye():
    d = torch.tensor([0.3, -0.5, 0.8], dtype=torch.float64)
    return d / d.norm()


# -- classification: the value table ------------------------------------------------------------------
@pytest.mark.parametrize("bins", [257, 4096, 65536])
def test_value_table_is_within_its_stated_bound_of_the_transfer_function(steep_tf, bins):
    table = ValueTable(steep_tf, 1.0, torch.float64, None, bins=bins)
    v = torch.cat([torch.rand(20000, dtype=torch.float64, generator=torch.Generator().manual_seed(1)),
                   torch.tensor([-3.0, 0.0, 0.3, 1.0, 7.0], dtype=torch.float64)])
    got = table.lookup(v)
    exact = steep_tf.classify(v.clamp(0, 1))
    slope = 3.0                                    # the TF's steepest segment, per unit value
    bound = slope * table.half_bin + 1e-12
    assert (got[:3].T - exact[:, :3]).abs().max() <= bound
    # ln(1 - α) has slope 1/(1 - α) <= 1/(1 - 0.9) in α
    assert (got[3] - log_transmittance(exact[:, 3])).abs().max() <= bound / (1 - 0.9)
    # the bound is tight to within a factor 2: coarse tables do show the error
    if bins == 257:
        assert (got[:3].T - exact[:, :3]).abs().max() > bound / 4


def test_value_table_scales_the_log_transmittance_and_keeps_the_working_dtype(steep_tf):
    t1 = ValueTable(steep_tf, 1.0, torch.float64, None)
    t2 = ValueTable(steep_tf, 2.5, torch.float32, None)
    v = torch.linspace(0, 1, 101, dtype=torch.float64)
    assert t2.lookup(v.float()).dtype == torch.float32
    assert torch.allclose(t2.lookup(v.float())[3].double(), 2.5 * t1.lookup(v)[3], rtol=1e-6, atol=1e-6)


# -- opacity correction ---------------------------------------------------------------------------------
def test_opacity_correction_from_the_log_form_equals_correct_opacity_and_the_closed_form():
    alpha = torch.tensor([0.0, 1e-9, 0.01, 0.5, 0.9, 0.999999, 1.0], dtype=torch.float64)
    for ratio in (0.0, 0.125, 0.5, 1.0, 3.0):
        fast = corrected_opacity_from_log(log_transmittance(alpha), ratio)
        assert torch.equal(fast, correct_opacity(alpha, ratio))
        closed = 1 - (1 - alpha[:-1]) ** ratio       # alpha = 1 is clamped finite (opaque)
        assert torch.allclose(fast[:-1], closed, rtol=1e-12, atol=1e-15)
    assert correct_opacity(torch.tensor([1.0], dtype=torch.float64), 1e-3).item() > 1 - 1e-4


def test_step_halving_with_opacity_correction_composites_to_the_same_opacity():
    alpha = torch.rand(100, dtype=torch.float64, generator=torch.Generator().manual_seed(2)) * 0.99
    half = correct_opacity(alpha, 0.5)
    assert torch.allclose(1 - (1 - half) ** 2, alpha, atol=1e-12)


# -- shading --------------------------------------------------------------------------------------------
def test_headlight_cos_equals_normal_dot_eye(gradients, to_eye):
    exact = normal_dot_eye(gradients.movedim(0, -1), to_eye)
    assert torch.allclose(headlight_cos(gradients, to_eye), exact, atol=1e-12)          # one direction
    per_sample = to_eye[:, None, None].expand(3, 40, 7)
    assert torch.allclose(headlight_cos(gradients, per_sample), exact, atol=1e-12)      # per sample
    assert torch.equal(headlight_cos(gradients, to_eye)[0, :3], torch.zeros(3, dtype=torch.float64))
    assert not torch.isnan(headlight_cos(gradients.float(), to_eye.float())).any()


def test_vector_length_equals_vector_norm(gradients):
    assert torch.allclose(vector_length(gradients), torch.linalg.vector_norm(gradients, dim=0), atol=1e-14)


@pytest.mark.parametrize("shading", [BlinnPhong(), BlinnPhong(specular=0.0),
                                     BlinnPhong(ambient=0.1, diffuse=0.5, specular=0.6, shininess=7.0),
                                     BlinnPhong(shininess=2.5)])
def test_channel_first_shading_equals_blinn_phong_shade(shading, gradients, to_eye):
    rgb = torch.rand(3, 40, 7, dtype=torch.float64, generator=torch.Generator().manual_seed(4))
    exact = shading.shade(rgb.movedim(0, -1), gradients.movedim(0, -1), to_eye).movedim(-1, 0)
    cos = headlight_cos(gradients, to_eye)
    assert torch.allclose(shading.shade_planes(rgb, cos), exact, atol=1e-12)
    # premultiplied: a·shade(c) from a·c and 1 - a, without dividing by a
    a = torch.rand(40, 7, dtype=torch.float64, generator=torch.Generator().manual_seed(5))
    prem = shading.shade_premultiplied(rgb * a, 1 - a, cos.clone())
    assert torch.allclose(prem, exact * a, atol=1e-12)


@pytest.mark.parametrize("n", [1, 2, 7, 16, 33, 2.5])
def test_pow_in_place_equals_pow(n):
    x = torch.rand(1000, dtype=torch.float64, generator=torch.Generator().manual_seed(6))
    assert torch.allclose(pow_(x.clone(), n), x.pow(n), rtol=1e-12, atol=1e-300)


def test_eye_normals_are_unit_face_the_viewer_and_vanish_with_the_gradient(gradients):
    cam = toolkit.Camera.look_at((3.0, 1.0, 2.0), (0.0, 0.0, 0.0), width=4, height=4)
    n = eye_normals(gradients.movedim(0, -1), cam)
    length = torch.linalg.vector_norm(n, dim=-1)
    moving = torch.linalg.vector_norm(gradients.movedim(0, -1), dim=-1) > 1e-9
    assert torch.allclose(length[moving], torch.ones_like(length[moving]), atol=1e-12)
    assert (n[..., 2] >= 0).all()
    assert torch.equal(n[0, :3], torch.zeros(3, 3, dtype=torch.float64))
    # the exact form: rotate into the camera frame, flip z toward the viewer, normalize, face it
    axes = torch.tensor([cam.right, cam.up, cam.forward], dtype=torch.float64)
    e = gradients.movedim(0, -1)[moving] @ axes.T
    e[:, 2] = -e[:, 2]
    e = e / e.norm(dim=-1, keepdim=True)
    e = torch.where(e[:, 2:] < 0, -e, e)
    assert torch.allclose(n[moving], e, atol=1e-12)


# -- skipping: leaps against the brute-force lattice --------------------------------------------------------
@pytest.mark.parametrize("kind", ["octree", "distance"])
@pytest.mark.parametrize("filter", ["trilinear", "cubic_bspline"])
def test_skipping_leaps_only_over_lattice_samples_that_brute_force_finds_transparent(kind, filter):
    from toolkit import acceleration
    from toolkit.methods._rays import cast_rays
    from toolkit.methods._skipping import DistanceSkipper, OctreeSkipper

    scene = toolkit.scenes.load("small_blobs", size=20, width=24)
    vol, tf = scene.volume, scene.transfer
    rays = cast_rays(scene.camera, vol, 0.5 * vol.min_spacing)
    halo = acceleration.filter_halo(filter)
    cls = OctreeSkipper if kind == "octree" else DistanceSkipper
    skipper = cls(scene, rays, halo, 2)
    ray = torch.arange(len(rays))
    cursor = torch.zeros(len(rays), dtype=torch.int64)
    skipped = 0
    for _ in range(4):            # leap, take a short run, leap again
        new = skipper.leap(ray, cursor, {})
        assert (new >= cursor).all() and (new <= rays.count).all()
        n = int((new - cursor).max())
        if n:
            t, length = rays.lattice(ray, cursor, n)
            jumped = torch.arange(n)[None, :] < (new - cursor)[:, None]
            pts = rays.origin[:, None, :] + t[..., None] * rays.direction[:, None, :]
            value = rec.sample(vol, pts[jumped].to(vol.data.dtype), filter=filter)
            assert (tf.classify(value.to(torch.float64))[:, 3] == 0).all()
            skipped += int(jumped.sum())
        cursor = torch.minimum(new + 3, rays.count)
    assert skipped > 0                 # the scene has empty space worth leaping over


def test_cos_of_the_headlight_is_one_for_a_gradient_along_the_view():
    g = torch.tensor([[0.0], [0.0], [-2.0]], dtype=torch.float64)
    assert math.isclose(float(headlight_cos(g, torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64))[0]), 1.0)


# -- classification: one gathering of TF inputs for every method ------------------------------------------
def test_tf_inputs_derive_exactly_the_needed_fields_as_the_plain_formulas():
    from toolkit.classify import hessian_from_planes, tf_inputs
    g = torch.randn(3, 5, 4, dtype=torch.float64, generator=torch.Generator().manual_seed(7))
    h6 = torch.randn(6, 5, 4, dtype=torch.float64, generator=torch.Generator().manual_seed(8))
    h = hessian_from_planes(h6)
    assert torch.equal(h, h.transpose(-1, -2)) and torch.equal(h[..., 0, 1], h6[1])
    out = tf_inputs({"value", "gradient_magnitude", "curvature"}, gradient=g, hessian=lambda: h,
                    position=lambda: pytest.fail("position is not needed"))
    assert set(out) == {"gradient_magnitude", "curvature"}
    assert torch.allclose(out["gradient_magnitude"], torch.linalg.vector_norm(g, dim=0), atol=1e-14)
    k1, k2 = rec.curvatures_from_derivatives(g.movedim(0, -1), h)
    assert torch.equal(out["curvature"][0], k1) and torch.equal(out["curvature"][1], k2)


def test_pre_classification_of_a_curvature_tf_works_in_the_ray_caster_and_matches_post():
    # the ray caster's private pre-classifier used to leave the curvature out (a ValueError);
    # through the shared stage it classifies every grid point like the other methods
    scene = toolkit.scenes.load("torus_curvature", size=20, width=24)
    post = toolkit.render(scene, method="raycast")
    pre = toolkit.render(scene, method="raycast", classification="pre")
    assert pre.alpha.max() > 0.05
    assert toolkit.metrics.ssim(pre.image, post.image) > 0.8


# -- shear-warp: slice resampling against 3-D reconstruction -----------------------------------------------
@pytest.mark.parametrize("oversampling", [1, 3])
def test_shear_warp_slice_resampling_equals_trilinear_reconstruction(oversampling):
    """A sample plane (a slice, or a plane interpolated between two) read by the bilinear 2-D
    ``grid_sample`` shear-warp uses equals ``reconstruction.sample`` (trilinear) at that point."""
    import torch.nn.functional as F
    from toolkit.methods.shearwarp import ShearWarpOptions, factorize
    from toolkit.methods.shearwarp.resample import _slab
    from toolkit.methods.shearwarp.slices import _to_slices

    scene = toolkit.scenes.load("marschner_lobb", size=13, width=24, azimuth=20, elevation=35)
    vol = toolkit.Volume(scene.volume.data, spacing=(1.0, 0.7, 1.3), origin=(0.5, -1.0, 2.0))
    scene = scene.replace(volume=vol, camera=toolkit.Camera.orbit(vol, 20, 35, width=24, height=24))
    fac = factorize(scene, ShearWarpOptions(slice_oversampling=oversampling))
    # (slices, 1, slice_rows, slice_columns)
    stack = _to_slices(vol.data.to(torch.float64)[None], fac.slice_axis, fac.column_axis, fac.row_axis)
    planes = _slab(stack, fac, 0, fac.planes - 1, (0, fac.slice_rows - 1, 0, fac.slice_columns - 1))
    gen = torch.Generator().manual_seed(9)
    j = torch.randint(0, fac.planes, (200,), generator=gen)
    col = torch.rand(200, dtype=torch.float64, generator=gen) * (fac.slice_columns - 1)
    row = torch.rand(200, dtype=torch.float64, generator=gen) * (fac.slice_rows - 1)
    grid = torch.stack([col / (fac.slice_columns - 1) * 2 - 1, row / (fac.slice_rows - 1) * 2 - 1], -1)     # (200, 2)
    got = F.grid_sample(planes[j], grid[:, None, None, :], mode="bilinear", align_corners=True)[:, 0, 0, 0]
    z = fac.plane_slice(j.to(torch.float64))
    index = torch.zeros(200, 3, dtype=torch.float64)
    index[:, fac.column_axis], index[:, fac.row_axis], index[:, fac.slice_axis] = col, row, z
    world = torch.tensor(vol.origin, dtype=torch.float64) + index * torch.tensor(vol.spacing, dtype=torch.float64)
    exact = rec.sample(vol, world.to(vol.data.dtype), filter="trilinear").to(torch.float64)
    assert (got - exact).abs().max() <= 1e-5
