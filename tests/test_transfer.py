import pytest
import torch

import toolkit
from toolkit.transfer import correct_opacity


def test_piecewise_linear_and_clamped():
    tf = toolkit.TransferFunction1D([(0.0, 0, 0, 0, 0), (1.0, 1, 0.5, 0, 1)])
    v = torch.tensor([-1.0, 0.0, 0.25, 1.0, 3.0], dtype=torch.float64)
    rgba = tf.classify(v)
    assert rgba[:, 3].tolist() == pytest.approx([0, 0, 0.25, 1, 1])
    assert rgba[:, 1].tolist() == pytest.approx([0, 0, 0.125, 0.5, 0.5])


def test_lookup_table_matches_exact_evaluation():
    tf = toolkit.TransferFunction1D.from_colormap("viridis", [(0.0, 0.0), (0.3, 0.1), (1.0, 0.9)])
    v = torch.rand(10000)
    table = tf.lookup(v)
    exact = tf.classify(v.double())
    assert torch.allclose(table[:3].T.double(), exact[:, :3], atol=2e-3)
    assert torch.allclose(table[3].double(), torch.log1p(-exact[:, 3]), atol=2e-3)


@pytest.mark.parametrize("points, match", [
    ([(1.0, 0, 0, 0, 0), (0.0, 1, 1, 1, 1)], "sorted"),
    ([(0.0, 0, 0, 0, 1.5)], r"\[0, 1\]"),
    ([(0.0, 0, 0, 0)], "value, r, g, b, a"),
    ([], "at least one"),
])
def test_bad_points(points, match):
    with pytest.raises(ValueError, match=match):
        toolkit.TransferFunction1D(points)


def test_opacity_correction_composes_and_saturates():
    a = torch.tensor([0.0, 1e-7, 0.3, 0.999, 1.0], dtype=torch.float64)
    half = correct_opacity(a, 0.5)
    two_halves = 1 - (1 - half) ** 2
    assert torch.allclose(two_halves, a, atol=1e-12)
    assert correct_opacity(torch.tensor([1.0]), 1e-3).item() == pytest.approx(1.0, abs=1e-4)
    assert torch.isfinite(correct_opacity(a.float(), 0.0)).all()


def test_levoy_2d_tf_contour_width():
    tf = toolkit.TransferFunction2D([(0.5, 1, 1, 1, 0.8)], width=2.0)
    v = torch.tensor([0.5, 0.6, 0.8, 0.5], dtype=torch.float64)
    g = torch.tensor([0.1, 0.1, 0.1, 0.0], dtype=torch.float64)
    a = tf.classify(v, gradient_magnitude=g)[:, 3]
    # distance to the iso-surface |0.5 - f|/|grad f| = 0, 1, 3 world units; width 2
    assert a.tolist() == pytest.approx([0.8, 0.4, 0.0, 0.8])
    assert tf.needs == {"value", "gradient_magnitude"}


def test_label_tf():
    tf = toolkit.LabelTransferFunction({1: (1, 0, 0, 0.5), 3: (0, 0, 1, 1)})
    rgba = tf.classify(None, labels=torch.tensor([0, 1, 2, 3, 7]))
    assert rgba[:, 3].tolist() == [0, 0.5, 0, 1, 0]
    assert tf.needs == {"labels"}


def test_transfer_functions_follow_the_inputs_device_and_dtype():
    """No CPU tensors are built behind the caller's back: on the meta device (shapes and devices
    only) every evaluation stays there, in the input's dtype."""
    tf = toolkit.TransferFunction1D([(0.0, 0, 0, 0, 0), (1.0, 1, 0.5, 0, 1)])
    single = toolkit.TransferFunction1D([(0.5, 1, 1, 1, 0.5)])
    v = torch.empty(7, device="meta")
    p = torch.empty(7, 3, device="meta")
    outs = {"classify": tf.classify(v), "one point": single.classify(v), "lookup": tf.lookup(v),
            "max opacity": tf.max_opacity_in_range(v, v), "correct": correct_opacity(v, torch.tensor(0.5)),
            "box": toolkit.RegionOfInterest(tf, box=((0, 0, 0), (1, 1, 1)), falloff=0.1).weight(p),
            "sphere": toolkit.RegionOfInterest(tf, sphere=((0, 0, 0), 1.0)).classify(v, position=p),
            "fuzzy": toolkit.FuzzyTransferFunction([(0.5, 0.2, (1, 1, 1, 1))]).classify(v)}
    for name, out in outs.items():
        assert out.device.type == "meta" and out.dtype == torch.float32, name
    labels = toolkit.RegionOfInterest(tf, labels={1}).weight(labels=torch.empty(7, dtype=torch.long, device="meta"))
    assert labels.device.type == "meta"
    pos = torch.tensor([[0.5, 0.5, 0.5], [3.0, 0.5, 0.5]], dtype=torch.float32)
    w = toolkit.RegionOfInterest(tf, box=((0, 0, 0), (1, 1, 1)), outside=0.25).weight(pos)
    assert w.dtype == torch.float32 and w.tolist() == [1.0, 0.25]
    from_tensor = toolkit.TransferFunction1D(torch.tensor([[0.0, 0, 0, 0, 0], [1.0, 1, 0.5, 0, 1]]))
    assert from_tensor.key == tf.key and from_tensor.points.dtype == torch.float64
