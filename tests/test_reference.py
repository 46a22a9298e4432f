"""The float64 reference without float64 copies of the grid (#13 memory): taps gathered from the
volume's own data, central differences at the taps, prefiltered coefficients built in slabs, bands
of rays. Each new path equals the old one (the float64 grid copy and its cached gradient) to 1e-12."""
from __future__ import annotations

import pytest
import torch

import toolkit
from toolkit import reconstruction as rec
from toolkit.methods import reference

SAMPLES = ("nearest", "trilinear", "catmull_rom", "cubic_bspline")
FILTERS = SAMPLES + tuple(rec.PREFILTERED)
OPERATORS = ("alpha", "mip", "minip", "average", "xray", "first_hit")


def _data(shape=(5, 6, 7), seed=0):
    g = torch.Generator().manual_seed(seed)
    return torch.rand(shape, generator=g)


def _index(shape, n=300, seed=1):
    g = torch.Generator().manual_seed(seed)
    d, h, w = shape
    # a margin beyond the faces: the clamp and the one-sided differences are exercised too
    return (torch.rand(n, 3, generator=g, dtype=torch.float64) * torch.tensor([w + 1.0, h + 1.0, d + 1.0]) - 0.5)


@pytest.mark.parametrize("shape", [(5, 6, 7), (1, 4, 5), (3, 1, 2)])
@pytest.mark.parametrize("filt", SAMPLES)
def test_float32_taps_summed_in_float64_equal_the_float64_copy(shape, filt):
    data, idx = _data(shape), _index(shape)
    old = rec.sample_index(data.to(torch.float64), idx, filter=filt)
    new = rec.sample_index(data, idx, filter=filt, dtype=torch.float64, chunk=7)
    assert new.dtype == torch.float64
    assert float((new - old).abs().max()) <= 1e-12
    for der in ((1, 0, 0), (0, 0, 1)):
        old = rec.sample_index(data.to(torch.float64), idx, filter=filt, derivative=der)
        new = rec.sample_index(data, idx, filter=filt, derivative=der, dtype=torch.float64)
        assert float((new - old).abs().max()) <= 1e-12


@pytest.mark.parametrize("shape", [(5, 6, 7), (1, 4, 5), (3, 1, 2)])
@pytest.mark.parametrize("filt", SAMPLES)
def test_central_differences_at_the_taps_equal_the_gradient_and_hessian_volumes(shape, filt):
    data, idx = _data(shape), _index(shape)
    spacing = (0.7, 1.3, 2.0)
    d64 = data.to(torch.float64)
    grad = rec.central_differences(d64, spacing)
    old = rec.sample_index(grad, idx, filter=filt)
    new = rec.central_gradient_at(data, idx, spacing, filter=filt, dtype=torch.float64, chunk=11)
    assert new.shape == (3, len(idx)) and float((new - old).abs().max()) <= 1e-12
    rows = torch.stack([rec.central_differences(grad[a], spacing) for a in range(3)], 0)
    hess = (rows + rows.transpose(0, 1)) / 2
    old = rec.sample_index(hess.reshape(9, *shape), idx, filter=filt).reshape(3, 3, -1)
    new = rec.central_hessian_at(data, idx, spacing, filter=filt, dtype=torch.float64)
    assert float((new - old).abs().max()) <= 1e-12


def test_central_differences_at_the_taps_refuse_prefiltered_filters():
    with pytest.raises(ValueError, match="coefficients"):
        rec.central_gradient_at(_data(), _index((5, 6, 7)), (1, 1, 1), filter="cubic_bspline_interp")


@pytest.mark.parametrize("kind", ["interp", "quasi", "quintic_interp"])
@pytest.mark.parametrize("shape", [(40, 33, 35), (1, 4, 5), (3, 1, 2)])
def test_float64_coefficients_in_slabs_equal_the_whole_prefilter(kind, shape):
    data = _data(shape)
    old = rec.prefilter(data.to(torch.float64), kind)
    for block in (1, 5000, 1 << 23):       # one line per piece, a few slices, everything at once
        new = rec.prefilter_slabs(data, kind, dtype=torch.float64, block_bytes=block)
        assert new.dtype == torch.float64 and float((new - old).abs().max()) <= 1e-12


def _field_pair(filt, gradient):
    scene = toolkit.scenes.load("marschner_lobb", size=9, width=4)
    vol = scene.volume
    opts = reference.ReferenceOptions(filter=filt, gradient=gradient, use_field=False)
    return vol, reference._Field(vol, opts), vol.to(torch.float64)


@pytest.mark.parametrize("filt", FILTERS)
@pytest.mark.parametrize("gradient", ["central", "filter"])
def test_the_reference_field_equals_the_float64_copy(filt, gradient):
    vol, field, v64 = _field_pair(filt, gradient)
    pts = vol.index_to_world(_index(vol.data.shape, 200))
    assert float((field.value(pts) - rec.sample(v64, pts, filter=filt)).abs().max()) <= 1e-12
    old = rec.gradient(v64, pts, filter=filt, estimator=gradient)
    assert float((field.gradient(pts) - old).abs().max()) <= 1e-12
    assert float((field.hessian(pts) - rec.hessian(v64, pts, filter=filt)).abs().max()) <= 1e-12
    # no float64 copy of the grid is made; the prefiltered filters cache float64 coefficients only
    assert not vol.is_cached(("float64_copy",))
    if filt in rec.PREFILTERED:
        assert vol.is_cached(("bspline_coefficients", rec.PREFILTERED[filt], torch.float64))


def _scene(op, shaded):
    scene = toolkit.scenes.load("marschner_lobb", size=10, width=9)
    return scene.replace(compositing=op, shading=scene.shading if shaded else None)


@pytest.mark.parametrize("op", OPERATORS)
@pytest.mark.parametrize("shaded", [False, True])
@pytest.mark.parametrize("filt", ["trilinear", "catmull_rom", "cubic_bspline_interp"])
def test_bands_of_rows_equal_one_band(monkeypatch, op, shaded, filt):
    scene = _scene(op, shaded)
    opts = {"filter": filt, "use_field": False, "step": 0.5}
    one = toolkit.render(scene, method="reference", **opts)
    monkeypatch.setattr(reference, "BAND_PIXELS", 20)       # 2 rows of 9 pixels: 5 bands
    banded = toolkit.render(scene, method="reference", **opts)
    assert banded.stats.samples == one.stats.samples > 0
    assert torch.equal(banded.image, one.image) and torch.equal(banded.alpha, one.alpha)
    if op == "first_hit":
        assert torch.equal(banded.depth, one.depth)


def test_adaptive_refinement_in_bands_equals_one_band(monkeypatch):
    scene = _scene("alpha", True)
    one = toolkit.render(scene, method="reference", use_field=False, max_refinements=2, tolerance=1e-6)
    monkeypatch.setattr(reference, "BAND_PIXELS", 30)
    banded = toolkit.render(scene, method="reference", use_field=False, max_refinements=2, tolerance=1e-6)
    assert torch.equal(banded.image, one.image)
    assert banded.stats.counters == one.stats.counters
    assert one.stats.counters["refinements"] == 2


def test_a_float64_volume_keeps_a_float64_image():
    scene = _scene("alpha", True)
    s64 = scene.replace(volume=scene.volume.to(torch.float64))
    a = toolkit.render(scene, method="reference", use_field=False, step=0.5)
    b = toolkit.render(s64, method="reference", use_field=False, step=0.5)
    # the float32 grid's taps are the float64 grid's: one image (render returns float32)
    assert float((a.image - b.image).abs().max()) <= 1e-7


def test_prefiltered_central_gradients_beyond_max_bytes_are_refused_with_the_estimate():
    scene = _scene("alpha", True)
    voxels = scene.volume.data.numel()
    with pytest.raises(ValueError, match=r"max_bytes.*gradient='filter'"):
        toolkit.render(scene, method="reference", use_field=False, step=0.5, filter="cubic_bspline_interp",
                       max_bytes=56 * voxels - 1)
    # the spline's own derivative needs the value's coefficients only
    res = toolkit.render(scene, method="reference", use_field=False, step=0.5, filter="cubic_bspline_interp",
                         gradient="filter", max_bytes=8 * voxels)
    assert bool(torch.isfinite(res.image).all())
    with pytest.raises(ValueError, match="max_bytes"):
        toolkit.render(scene.replace(shading=None), method="reference", use_field=False, step=0.5,
                       filter="cubic_bspline_quasi", max_bytes=8 * voxels - 1)
    # the filters over samples build nothing beside the volume
    toolkit.render(scene, method="reference", use_field=False, step=0.5, filter="catmull_rom", max_bytes=1)
    with pytest.raises(ValueError, match="max_bytes"):
        toolkit.render(scene, method="reference", max_bytes=0)


@pytest.mark.parametrize("filt", ["trilinear", "cubic_bspline_interp", "quintic_bspline_interp"])
def test_reconstruction_dtype_keywords_equal_the_float64_copy_and_keep_the_default(filt):
    scene = toolkit.scenes.load("marschner_lobb", size=9, width=4)
    vol, v64 = scene.volume, scene.volume.to(torch.float64)
    pts = vol.index_to_world(_index(vol.data.shape, 150))
    for est in ("central", "filter"):
        new = rec.gradient(vol, pts, filter=filt, estimator=est, dtype=torch.float64, chunk=13)
        assert new.dtype == torch.float64
        assert float((new - rec.gradient(v64, pts, filter=filt, estimator=est)).abs().max()) <= 1e-12
        assert rec.gradient(vol, pts, filter=filt, estimator=est).dtype == torch.float32
    new = rec.hessian(vol, pts, filter=filt, dtype=torch.float64, chunk=13)
    assert new.shape == (150, 3, 3) and new.dtype == torch.float64
    assert float((new - rec.hessian(v64, pts, filter=filt)).abs().max()) <= 1e-12
    assert rec.hessian(vol, pts, filter=filt).dtype == torch.float32
    src = rec.central_gradient_source(vol, filt, dtype=torch.float64)
    assert src.dtype == torch.float64
    assert float((src - rec.central_gradient_source(v64, filt)).abs().max()) <= 1e-12


def test_reconstruction_dtype_keywords_map_float32_points_in_that_dtype():
    """float32 world points asked for in float64 become voxel coordinates in float64 (the same as
    the points widened first), not in float32 and then widened."""
    scene = toolkit.scenes.load("marschner_lobb", size=9, width=4)
    vol = scene.volume
    pts = vol.index_to_world(_index(vol.data.shape, 150)).to(torch.float32)
    wide = pts.to(torch.float64)
    for f in (rec.sample, rec.gradient, rec.hessian):
        assert torch.equal(f(vol, pts, filter="trilinear", dtype=torch.float64),
                           f(vol, wide, filter="trilinear", dtype=torch.float64))
    assert torch.equal(rec.sample(vol, pts), rec.sample(vol, pts, dtype=None))  # the default: as given


@pytest.mark.parametrize("kind", ["interp", "quasi", "quintic_interp"])
def test_prefilter_slabs_leaves_its_input_alone(kind):
    for dtype in (torch.float32, torch.float64):
        data = _data((6, 7, 8)).to(dtype)
        before = data.clone()
        out = rec.prefilter_slabs(data, kind, dtype=torch.float64, block_bytes=900)
        assert torch.equal(data, before) and out.data_ptr() != data.data_ptr()
        assert float((out - rec.prefilter(data.to(torch.float64), kind)).abs().max()) <= 1e-12
