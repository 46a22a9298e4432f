"""Transfer functions over every input the lecture names: curvature, materials, position, style."""
import math

import pytest
import torch

import toolkit
from toolkit.metrics import max_abs_diff
from toolkit.reconstruction import principal_curvatures
from toolkit.scenes import cube_volume


# (filter, max relative error, mean relative error): Catmull-Rom is only C1, its second derivative
# jumps between cells, so single points can be 20% off while the mean stays close
@pytest.mark.parametrize("filt, tol_max, tol_mean", [("cubic_bspline", 0.03, 0.01), ("catmull_rom", 0.2, 0.06),
                                                    ("trilinear", 0.08, 0.04)])
@pytest.mark.parametrize("r", [0.35, 0.5, 0.7])
def test_sphere_curvature_is_one_over_r(filt, tol_max, tol_mean, r):
    vol = cube_volume(lambda p: torch.exp(-(p ** 2).sum(-1) / 0.5), 41, "blob")  # value decreases outward
    pts = torch.nn.functional.normalize(torch.randn(64, 3, generator=torch.Generator().manual_seed(0),
                                                    dtype=torch.float64), dim=-1) * r
    for k in principal_curvatures(vol, pts, filter=filt):
        rel = (k.double() * r - 1).abs()
        assert float(rel.max()) < tol_max and float(rel.mean()) < tol_mean


def test_saddle_has_curvatures_of_opposite_sign():
    a = 0.5
    vol = cube_volume(lambda p: -p[..., 2] + a * (p[..., 0] ** 2 - p[..., 1] ** 2), 33, "saddle")
    pts = torch.zeros(1, 3, dtype=torch.float64)
    k1, k2 = principal_curvatures(vol, pts)
    assert float(k1) > 0.5 and float(k2) < -0.5
    assert float(k1) == pytest.approx(-float(k2), rel=0.05)
    assert float(k1) == pytest.approx(2 * a, rel=0.05)


def test_fuzzy_tf_of_one_material_is_the_plain_tf():
    fuzzy = toolkit.FuzzyTransferFunction([(0.5, 0.2, (0.9, 0.6, 0.3, 0.7))])
    plain = toolkit.TransferFunction1D([(0.3, 0.9, 0.6, 0.3, 0.0), (0.5, 0.9, 0.6, 0.3, 0.7), (0.7, 0.9, 0.6, 0.3, 0.0)])
    v = torch.linspace(-0.5, 1.5, 401, dtype=torch.float64)
    assert torch.allclose(fuzzy.classify(v), plain.classify(v), atol=1e-12)
    scene = toolkit.scenes.load("gaussian_blob", size=24, width=32)
    a = toolkit.render(scene.replace(transfer=fuzzy), "raycast")
    b = toolkit.render(scene.replace(transfer=plain), "raycast")
    assert max_abs_diff(a.image, b.image) < 2e-3  # the fuzzy TF is evaluated exactly, the plain one by table


def test_fuzzy_tf_mixes_at_most_two_materials():
    tf = toolkit.FuzzyTransferFunction([(0.4, 0.3, (1, 0, 0, 0.5)), (0.5, 0.3, (0, 1, 0, 0.5)),
                                        (0.6, 0.3, (0, 0, 1, 0.5))])
    rgba = tf.classify(torch.tensor([0.45], dtype=torch.float64))[0]
    assert rgba[2] == 0.0  # the blue material's membership is the smallest of three: left out
    assert rgba[0] > 0 and rgba[1] > 0


def test_lit_sphere_lookup_faces_the_viewer():
    for style in ("toon", "metal", "chalk", "contour"):
        img = toolkit.transfer.matcap(style, size=65)
        tf = toolkit.StyleTransferFunction(toolkit.TransferFunction1D([(0, 1, 1, 1, 1)]), ranges=[(0, 1, style)])
        out = tf.classify(torch.tensor([0.5]), normal_eye=torch.tensor([[0.0, 0.0, 1.0]]))
        assert torch.allclose(out[0, :3].float(), img[32, 32], atol=1e-5)
        up = tf.classify(torch.tensor([0.5]), normal_eye=torch.tensor([[0.0, 0.999, 0.0]]))
        assert torch.allclose(up[0, :3].float(), img[0, 32], atol=0.05)  # the sphere's top edge


def test_region_of_interest_fades_outside():
    base = toolkit.TransferFunction1D([(0.0, 1, 1, 1, 0.5), (1.0, 1, 1, 1, 0.5)])
    roi = toolkit.RegionOfInterest(base, box=((-0.5, -0.5, -0.5), (0.5, 0.5, 0.5)), outside=0.2)
    p = torch.tensor([[0.0, 0.0, 0.0], [0.9, 0.0, 0.0]], dtype=torch.float64)
    a = roi.classify(torch.tensor([0.3, 0.3], dtype=torch.float64), position=p)[:, 3]
    assert a.tolist() == pytest.approx([0.5, 0.1])
    assert roi.needs == {"value", "position"}


@pytest.mark.parametrize("kind", ["curvature", "fuzzy", "roi", "style", "levoy", "label"])
def test_every_tf_kind_renders_like_the_reference_and_plans_its_stages(kind):
    scene = toolkit.scenes.load("marschner_lobb", size=24, width=32, shading=None)
    base = scene.transfer
    vol = scene.volume
    if kind == "label":
        labels = (vol.data > 0.5).long() + 1
        vol = toolkit.Volume(vol.data, spacing=vol.spacing, origin=vol.origin, labels=labels)
    tf = {"curvature": lambda: toolkit.CurvatureTransferFunction(base, scale=5.0),
          "fuzzy": lambda: toolkit.FuzzyTransferFunction([(0.5, 0.1, (0.9, 0.7, 0.3, 0.6))]),
          "roi": lambda: toolkit.RegionOfInterest(base, sphere=((0, 0, 0), 0.6), outside=0.1, falloff=0.1),
          "style": lambda: toolkit.StyleTransferFunction(base, ranges=[(0.0, 0.5, "toon"), (0.5, 1.0, "metal")]),
          "levoy": lambda: toolkit.TransferFunction2D([(0.5, 0.9, 0.7, 0.3, 0.8)], width=0.05),
          "label": lambda: toolkit.LabelTransferFunction({1: (0.2, 0.3, 0.9, 0.05), 2: (0.9, 0.6, 0.2, 0.4)})}[kind]()
    s = scene.replace(volume=vol, transfer=tf)
    res = toolkit.render(s, "raycast")
    ref = toolkit.render(s, "reference", step=0.5, use_field=False)
    assert max_abs_diff(res.image, ref.image) < 2e-3
    assert res.alpha.max() > 0.1
    assert ("hessian" in res.stats.stages) == (kind == "curvature")
    assert ("gradient" in res.stats.stages) == (kind in ("curvature", "style", "levoy"))


# -- the zoo's scenes ---------------------------------------------------------------------------------
# the stages each zoo scene must run, and no others: the Hessian only for the curvature TFs, normals
# (gradients) for the style TF and for shading; labels only where a TF or the operator reads them
ZOO_STAGES = {"torus_curvature": {"gradient", "hessian", "shading"},
              "marschner_lobb_curvature": {"gradient", "hessian", "shading"},
              "frog_two_level": {"gradient", "shading"}, "frog_styles": {"gradient"},
              "mni_brain_fuzzy": {"gradient", "shading"}}
ZOO_SCENES = list(ZOO_STAGES)
CURVATURE_SCENES = {"torus_curvature", "marschner_lobb_curvature"}
LABEL_SCENES = {"frog_two_level", "frog_styles"}


def _load(name, **kw):
    """A zoo scene at a tiny size; skipped where its data (pyvista's frog, nilearn's MNI152) is missing."""
    try:
        return toolkit.scenes.load(name, **kw)
    except ValueError as exc:
        pytest.skip(str(exc))


@pytest.mark.parametrize("name", ZOO_SCENES)
def test_zoo_scene_renders_and_plans_only_its_stages(name):
    scene = _load(name, size=16 if name in CURVATURE_SCENES else 32, width=20)
    res = toolkit.render(scene, "raycast", step=1.0)
    assert torch.isfinite(res.image).all() and res.alpha.max() > 0.05
    assert set(res.stats.stages) == ZOO_STAGES[name]
    assert toolkit.plan.plan(scene).labels == (name in LABEL_SCENES)
    assert ("labels" in toolkit.plan.plan(scene).fields) == (name in LABEL_SCENES)
    if scene.shading is not None:  # without shading no gradient is needed, unless the TF reads normals
        bare = toolkit.render(scene.replace(shading=None), "raycast", step=1.0)
        assert set(bare.stats.stages) == ZOO_STAGES[name] - {"shading"} - (
            set() if "normal_eye" in scene.transfer.needs or name in CURVATURE_SCENES else {"gradient"})


@pytest.mark.parametrize("name", ["torus_curvature", "marschner_lobb_curvature", "frog_styles", "mni_brain_fuzzy"])
def test_zoo_scene_matches_the_reference(name):
    scene = _load(name, size=16 if name in CURVATURE_SCENES else 24, width=16)
    res = toolkit.render(scene, "raycast")
    ref = toolkit.render(scene, "reference", step=0.5, use_field=False)  # same lattice, float64, exact TF
    assert max_abs_diff(res.image, ref.image) < 2e-4  # seen: below 2e-5
    assert res.alpha.max() > 0.5
    assert set(res.stats.stages) == set(ref.stats.stages) == ZOO_STAGES[name]


def test_torus_curvatures_are_the_closed_form():
    """On the torus (tube radius r around a ring of radius R) κ1 = 1/r and κ2 = cos θ/(R + r cos θ):
    elliptic outside the ring (κ2 > 0), hyperbolic inside (κ2 < 0)."""
    from toolkit.scenes import TORUS_RADIUS as big_r, TORUS_SIGMA, torus_axes, torus_field

    r = TORUS_SIGMA * math.sqrt(-2 * math.log(0.5))  # the 0.5 level set's tube radius
    g = torch.Generator().manual_seed(0)
    phi, theta = (torch.rand(2, 200, generator=g, dtype=torch.float64) * 2 * math.pi).unbind(0)
    u, axis, w = (torch.tensor(v, dtype=torch.float64) for v in torus_axes())
    ring = (big_r + r * torch.cos(theta))[:, None]
    pts = ring * (torch.cos(phi)[:, None] * u + torch.sin(phi)[:, None] * w) + (r * torch.sin(theta))[:, None] * axis
    assert torch.allclose(torus_field(pts), torch.full((200,), 0.5, dtype=torch.float64), atol=1e-12)
    vol = toolkit.scenes.load("torus_curvature", size=32).volume
    k1, k2 = principal_curvatures(vol, pts)  # cubic B-spline
    assert float((k1.double() * r - 1).abs().max()) < 0.05
    exact_k2 = torch.cos(theta) / (big_r + r * torch.cos(theta))
    assert float((k2.double() - exact_k2).abs().max()) * r < 0.05
    clear = exact_k2.abs() > 0.5
    assert torch.equal((k2 > 0)[clear], (exact_k2 > 0)[clear])  # the saddles are where they should be


def _two_level_oracle(scene, step: float = 0.5):
    """Two-level compositing written out per ray in float64 (an independent twin of raycast's):
    the ray's samples (the shared lattice, trilinear values, nearest labels) are split into runs of
    one label; each run is reduced by its label's operator (alpha: front-to-back with opacity
    correction; mip: the TF at the run's maximum; average: the TF at its length-weighted mean),
    and the runs' (C, A) are composited front to back over the background. Unshaded scenes only.
    Returns ``(H, W, 3)``."""
    from itertools import groupby

    from toolkit.methods._rays import cast_rays, lattice_samples
    from toolkit.reconstruction import sample_index
    from toolkit.transfer import correct_opacity

    vol, cam, op, tf = scene.volume, scene.camera, scene.compositing, scene.transfer
    assert scene.shading is None
    rays = cast_rays(cam, vol, step * vol.min_spacing)
    unit = tf.unit_distance(vol)
    data, labels = vol.data.double(), vol.labels.double()
    origin, spacing = (torch.tensor(x, dtype=torch.float64) for x in (vol.origin, vol.spacing))
    image = torch.tensor(scene.background, dtype=torch.float64).repeat(cam.height * cam.width, 1)
    for i in range(len(rays)):
        k = rays.k_first[i] + torch.arange(int(rays.count[i]))
        t, length = lattice_samples(k[None], rays.t_near[i:i + 1], rays.t_far[i:i + 1], rays.step)
        keep = length[0] > 0
        t, length = t[0, keep], length[0, keep]
        index = (rays.origin[i] + t[:, None] * rays.direction[i] - origin) / spacing
        value = sample_index(data, index)
        label = sample_index(labels, index, filter="nearest").round().long().tolist()
        colour, alpha = torch.zeros(3, dtype=torch.float64), 0.0
        for lab, run in groupby(range(len(label)), key=lambda j: label[j]):
            region = op.operator_of(lab)
            if region is None:
                continue
            run = list(run)
            v, ln = value[run], length[run]
            if region.name == "alpha":
                rgba = tf.classify(v)
                a = correct_opacity(rgba[:, 3], ln / unit)
                c_seg, a_seg = torch.zeros(3, dtype=torch.float64), 0.0
                for j in range(len(run)):
                    c_seg += (1 - a_seg) * a[j] * rgba[j, :3]
                    a_seg += (1 - a_seg) * float(a[j])
            else:
                reduced = v.max() if region.name == "mip" else (v * ln).sum() / ln.sum()
                rgba = tf.classify(reduced[None])[0]
                c_seg, a_seg = rgba[:3] * rgba[3], float(rgba[3])
            colour += (1 - alpha) * c_seg
            alpha += (1 - alpha) * a_seg
        image[rays.pixel[i]] = colour + (1 - alpha) * image[rays.pixel[i]]
    return image.reshape(cam.height, cam.width, 3)


def test_frog_two_level_matches_a_per_ray_twin():
    scene = _load("frog_two_level", size=32, width=24, shading=None)
    assert {op.name for op in scene.compositing.per_label.values()} == {"mip", "alpha", "average"}
    res = toolkit.render(scene, "raycast")
    oracle = _two_level_oracle(scene)
    assert max_abs_diff(res.image, oracle) < 5e-4  # seen: 5e-5 (float32 against float64)
    assert int((res.alpha > 0.05).sum()) > 20


def test_frog_two_level_all_alpha_is_alpha_with_the_background_left_out():
    """Every region alpha (background left out) = plain alpha with a label ROI, as the reference renders it."""
    scene = _load("frog_two_level", size=32, width=16)
    tissues = set(scene.compositing.per_label)
    two = scene.replace(compositing=toolkit.TwoLevel({t: "alpha" for t in tissues}, default=None))
    roi = scene.replace(compositing="alpha", transfer=toolkit.RegionOfInterest(scene.transfer, labels=tissues))
    a = toolkit.render(two, "raycast")
    ref = toolkit.render(roi, "reference", step=0.5)
    assert max_abs_diff(a.image, ref.image) < 2e-4  # seen: 1e-5
    assert a.alpha.max() > 0.5
