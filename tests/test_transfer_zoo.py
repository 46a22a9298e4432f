"""Transfer functions over every input the lecture names: curvature, materials, position, style."""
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
