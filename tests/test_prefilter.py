"""Prefiltered cubic B-splines and the 8-fetch tricubic evaluation, against their oracles:
scipy.ndimage's spline filter, polynomial reproduction, the 64-tap gather, analytic derivatives."""
import math

import numpy as np
import pytest
import torch

import toolkit
from toolkit import reconstruction as rec

ndi = pytest.importorskip("scipy.ndimage")

ORDERS = [(0, 0, 0), (1, 0, 0), (0, 1, 0), (0, 0, 1),
          (2, 0, 0), (1, 1, 0), (1, 0, 1), (0, 2, 0), (0, 1, 1), (0, 0, 2)]


def _grid_index(shape, dtype=torch.float64):
    d, h, w = shape
    k, j, i = torch.meshgrid(torch.arange(w, dtype=dtype), torch.arange(h, dtype=dtype),
                             torch.arange(d, dtype=dtype), indexing="ij")
    return torch.stack([k, j, i], -1)  # (W, H, D, 3): sample_index gives data.permute(2, 1, 0)


# -- the interpolating prefilter ---------------------------------------------------------------------
# shapes: a 1-sample and a 2-sample axis (the exact mirror initial value), and one axis longer than
# the causal filter's horizon (the truncated initial value: 28 terms in float64, 13 in float32)
@pytest.mark.parametrize("shape", [(5, 6, 7), (1, 4, 3), (2, 2, 9), (7, 40, 33)])
@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
@pytest.mark.parametrize("kind, order", [("interp", 3), ("quintic_interp", 5)])
def test_interp_prefilter_matches_scipy_spline_filter(shape, dtype, kind, order):
    data = torch.rand(*shape, dtype=torch.float64)
    expected = ndi.spline_filter(data.numpy(), order=order, mode="mirror")
    coeffs = rec.prefilter(data.to(dtype), kind)
    assert coeffs.dtype == dtype and coeffs.shape == data.shape
    # relative to the coefficients' size (the quintic's reach ~5 for data in [0, 1])
    assert np.abs(coeffs.double().numpy() - expected).max() < 1e-5 * max(1.0, np.abs(expected).max())
    # channels are filtered independently
    stacked = rec.prefilter(torch.stack([data, 2 * data]).to(dtype), kind)
    assert torch.allclose(stacked[1], 2 * coeffs, atol=1e-5)


@pytest.mark.parametrize("shape", [(1, 1, 9), (6, 1, 1), (4, 5, 6)])
def test_prefilters_leave_their_input_alone(shape):
    data = torch.rand(*shape, dtype=torch.float64)
    keep = data.clone()
    vol = toolkit.Volume(data)
    for kind in ("interp", "quasi"):
        rec.prefilter(data, kind)
        rec.bspline_coefficients(vol, kind)
    assert torch.equal(data, keep) and torch.equal(vol.data, keep)
    # the coefficients of one kind are not the other's (a shared buffer would make them equal)
    assert not torch.allclose(rec.bspline_coefficients(vol, "interp"), rec.bspline_coefficients(vol, "quasi"))


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
@pytest.mark.parametrize("filt, order", [("cubic_bspline_interp", 3), ("quintic_bspline_interp", 5)])
def test_interp_bspline_reproduces_the_samples_and_scipy_between_them(dtype, filt, order):
    data = torch.rand(6, 9, 11, dtype=torch.float64)
    vol = toolkit.Volume(data.to(dtype), spacing=(0.5, 1.0, 2.0), origin=(1.0, -2.0, 0.5))
    at_grid = rec.sample(vol, vol.grid_points(dtype), filter=filt)
    assert (at_grid.double() - data).abs().max() < 1e-5
    # the fast sampler hits the samples too
    src = rec.source_for(vol, filt)
    fast = rec.make_sampler(src, filt, coefficients=True)
    idx = _grid_index(data.shape, dtype)
    assert (fast.derivatives_index(idx, [(0, 0, 0)])[0, 0].double() - data.permute(2, 1, 0)).abs().max() < 1e-5
    # between the samples it is scipy's spline of that order with mirror boundaries
    pts = torch.rand(400, 3, dtype=torch.float64) * torch.tensor([10.0, 8.0, 5.0])
    mine = rec.sample_index(src, pts.to(dtype), filter=filt, coefficients=True)
    theirs = ndi.map_coordinates(data.numpy(), pts.flip(-1).T.numpy(), order=order, mode="mirror")
    assert np.abs(mine.double().numpy() - theirs).max() < 1e-5
    # while the plain B-spline over the raw samples does not interpolate
    plain = rec.sample(vol, vol.grid_points(dtype), filter="cubic_bspline")
    assert (plain.double() - data).abs().max() > 0.05


# -- the quasi-interpolating prefilter -----------------------------------------------------------------
def test_quasi_bspline_reproduces_cubic_polynomials_away_from_faces():
    n = 14
    base = toolkit.Volume(torch.zeros(n, n + 1, n + 2, dtype=torch.float64), spacing=(0.3, 0.5, 0.7))
    f = lambda q: (1 + q[..., 0] - 2 * q[..., 1] ** 2 + 0.5 * q[..., 0] * q[..., 1] * q[..., 2]  # noqa: E731
                   + 0.2 * q[..., 2] ** 3 - 0.3 * q[..., 0] ** 2 * q[..., 1])
    vol = toolkit.Volume(f(base.grid_points()), spacing=base.spacing)
    lo, hi = vol.bounds
    sp = torch.tensor(vol.spacing, dtype=torch.float64)
    # exact where neither the prefilter (1 tap) nor the spline (2 taps) crosses a face: >= 2 samples in
    inner_lo, inner_hi = lo + 2 * sp, hi - 2 * sp
    pts = inner_lo + torch.rand(500, 3, dtype=torch.float64) * (inner_hi - inner_lo)
    vals = rec.sample(vol, pts, filter="cubic_bspline_quasi")
    assert (vals - f(pts)).abs().max() < 1e-10
    # so are its derivatives (autograd of the polynomial)
    p = pts.clone().requires_grad_(True)
    f(p).sum().backward()
    g = rec.gradient(vol, pts, filter="cubic_bspline_quasi", estimator="filter")
    assert (g - p.grad).abs().max() < 1e-9
    # the plain B-spline and the interpolating one (mirror boundaries reach inside) are not exact
    assert (rec.sample(vol, pts, filter="cubic_bspline") - f(pts)).abs().max() > 1e-3
    assert (rec.sample(vol, pts, filter="cubic_bspline_interp") - f(pts)).abs().max() > 1e-6
    # and at the faces the mirror boundary breaks the cubic
    face = torch.cat([pts[:50, :2], torch.full((50, 1), float(lo[2]) + 0.2, dtype=torch.float64)], -1)
    assert (rec.sample(vol, face, filter="cubic_bspline_quasi") - f(face)).abs().max() > 1e-6


def test_quasi_prefilter_is_the_three_tap_stencil_with_mirror_ends():
    data = torch.rand(1, 1, 6, dtype=torch.float64)
    c = rec.prefilter(data, "quasi")[0, 0]
    x = data[0, 0]
    ext = torch.cat([x[1:2], x, x[-2:-1]])
    assert torch.allclose(c, (-ext[:-2] + 8 * ext[1:-1] - ext[2:]) / 6, atol=1e-14)


# -- 8 fetches = 64 taps -------------------------------------------------------------------------------
@pytest.mark.parametrize("filt", rec.FETCH_FILTERS)
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_eight_fetch_equals_64_tap_values_gradients_hessians(filt, dtype):
    # the cubic B-splines in 8 fetches per value; Catmull-Rom and the quintic in 27
    torch.manual_seed(1)
    data = torch.rand(9, 10, 11, dtype=dtype)
    co = rec.is_prefiltered(filt)
    src = rec.prefilter(data, rec.PREFILTERED[filt]) if co else data
    sampler = rec.FetchSampler(src, filter=filt, coefficients=co)
    size = torch.tensor([10.0, 9.0, 8.0], dtype=dtype)
    idx = torch.rand(1200, 3, dtype=dtype) * size
    idx[:200, 0] = 0                                     # on faces
    idx[200:400, 1] = 9
    idx[400:500, 2] = idx[400:500, 2] * 0.01             # a hair inside a face
    idx[500:600] = idx[500:600] * 1.2 - 0.1 * size       # beyond the faces: clamped by both
    fast = sampler.derivatives_index(idx, ORDERS)[:, 0]
    for k, order in enumerate(ORDERS):
        exact = rec.sample_index(src, idx, filter=filt, derivative=order, coefficients=co)
        # float rounding is relative to what is summed: the coefficients (up to ~5 for the quintic)
        scale = max(1.0, float(exact.abs().max()), float(src.abs().max()))
        assert (fast[k] - exact).abs().max() <= 1e-5 * scale, order
    # (the quintic's twin has 216 taps: 27 fetches per value)
    # the sampler interface (normalized coordinates, channels) agrees with the same numbers
    two = torch.stack([src, -src])
    s2 = rec.FetchSampler(two, filter=filt, coefficients=co)
    grid = (idx * s2.scale - s2.shift).reshape(40, 30, 3)
    vals, grad = s2.value_and_gradient(grid)
    assert vals.shape == (2, 40, 30) and grad.shape == (3, 2, 40, 30)
    assert torch.allclose(vals[0].reshape(-1), fast[0], atol=1e-5) and torch.allclose(vals[1], -vals[0])
    assert torch.allclose(grad[:, 0].reshape(3, -1), fast[1:4], atol=1e-5)
    assert torch.allclose(s2.sample_planes(grid.movedim(-1, 0)), vals)
    hess = s2.hessian(grid)[:, 0].reshape(6, -1)
    assert torch.allclose(hess, fast[[4, 5, 6, 7, 8, 9]], atol=1e-5 * max(1.0, float(fast[4:].abs().max())))
    # GridSampler takes the same fast path
    gs = rec.GridSampler(two, filter=filt, coefficients=co)
    assert torch.allclose(gs(grid), vals)


def test_eight_fetch_on_one_and_two_sample_axes():
    data = torch.rand(1, 2, 5, dtype=torch.float64)
    for filt in rec.BSPLINE_FAMILY:
        co = rec.is_prefiltered(filt)
        src = rec.prefilter(data, rec.PREFILTERED[filt]) if co else data
        idx = torch.rand(300, 3, dtype=torch.float64) * torch.tensor([4.0, 1.0, 0.0])
        fast = rec.FetchSampler(src, filter=filt, coefficients=co).derivatives_index(idx, ORDERS)[:, 0]
        for k, order in enumerate(ORDERS):
            exact = rec.sample_index(src, idx, filter=filt, derivative=order, coefficients=co)
            assert torch.allclose(fast[k], exact, atol=1e-12), (filt, order)


# -- the same fetch plans as 2-D fetches of the slices (what make_sampler returns) -----------------------
@pytest.mark.parametrize("filt", rec.CUBIC)
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_slice_fetches_equal_the_64_tap_gather(filt, dtype):
    # 4 bilinear fetches of the 4 z taps (channels) per cubic B-spline (and paired Catmull-Rom) value,
    # 9 of 6 per quintic value
    # (float64 only here: make_sampler keeps the quintic on FetchSampler, whose float32 rounding
    # stays within 1e-5 of the gather where the mosaic's does not: its coefficients reach ~50 on
    # random data)
    if filt == "quintic_bspline_interp" and dtype == torch.float32:
        pytest.skip("the quintic's float32 fast path is FetchSampler (tested above)")
    torch.manual_seed(1)
    data = torch.rand(9, 10, 11, dtype=dtype)
    co = rec.is_prefiltered(filt)
    src = rec.prefilter(data, rec.PREFILTERED[filt]) if co else data
    sampler = rec.SliceFetchSampler(src, filter=filt, coefficients=co)
    assert isinstance(rec.make_sampler(src, filt, coefficients=co),
                      rec.FetchSampler if filt == "quintic_bspline_interp" else rec.SliceFetchSampler)
    assert (sampler.pairs is not None) == (filt == "catmull_rom")
    size = torch.tensor([10.0, 9.0, 8.0], dtype=dtype)
    idx = torch.rand(1200, 3, dtype=dtype) * size
    idx[:200, 0] = 0                                     # on faces
    idx[200:400, 1] = 9
    idx[400:500, 2] = idx[400:500, 2] * 0.01             # a hair inside a face
    idx[500:600] = idx[500:600] * 1.2 - 0.1 * size       # beyond the faces: clamped
    idx[600:700] = idx[600:700].round()                  # on samples (t = 0: Catmull-Rom's outer pair vanishes)
    sampler.chunk = 500                                  # several chunks, a short last one
    for orders in (ORDERS, [(0, 0, 0)], [(1, 0, 0), (0, 1, 0), (0, 0, 1)]):
        fast = sampler.derivatives_index(idx, orders)[:, 0]
        for k, order in enumerate(orders):
            exact = rec.sample_index(src, idx, filter=filt, derivative=order, coefficients=co)
            scale = max(1.0, float(exact.abs().max()), float(src.abs().max()))
            assert (fast[k] - exact).abs().max() <= (1e-5 if dtype == torch.float32 else 1e-12) * scale, order
    # the sampler interface, channels included
    two = torch.stack([src, -src])
    s2 = rec.SliceFetchSampler(two, filter=filt, coefficients=co)
    grid = (idx * s2.scale - s2.shift).reshape(40, 30, 3)
    vals, grad = s2.value_and_gradient(grid)
    ref = rec.FetchSampler(two, filter=filt, coefficients=co)
    rv, rg = ref.value_and_gradient(grid)
    assert vals.shape == (2, 40, 30) and grad.shape == (3, 2, 40, 30)
    assert torch.allclose(vals, rv, atol=1e-5) and torch.allclose(vals[1], -vals[0])
    assert torch.allclose(grad, rg, atol=1e-5 * max(1.0, float(rg.abs().max())))
    # the value alone takes its own closed-form plan (SliceFetchSampler._value): the same taps, other rounding
    assert torch.allclose(s2.sample_planes(grid.movedim(-1, 0)), vals, atol=1e-5 if dtype == torch.float32 else 1e-12)


@pytest.mark.parametrize("threads", [1, 2])
def test_kept_taps_give_the_gradient_of_the_64_tap_gather(threads):
    # the value's z taps kept by sample_planes(taps=True) stand in for the gradient's value plan
    # (d/dz): at a subset of the same coordinates the gradient equals the gather's, with or without
    # them (points on samples included: there a rounding apart would be another cell)
    old = torch.get_num_threads()
    torch.set_num_threads(threads)        # 2: the points split into a batch of two
    try:
        torch.manual_seed(5)
        data = torch.rand(7, 8, 9, dtype=torch.float64)
        for filt in ("cubic_bspline", "cubic_bspline_interp", "cubic_bspline_quasi"):
            co = rec.is_prefiltered(filt)
            src = rec.prefilter(data, rec.PREFILTERED[filt]) if co else data
            for stack in (src, torch.stack([src, 2 * src])):
                sampler = rec.SliceFetchSampler(stack, filter=filt, coefficients=co)
                sampler.chunk = 300                                     # several chunks, a short last one
                idx = torch.rand(1000, 3, dtype=torch.float64) * torch.tensor([8.0, 7.0, 6.0])
                idx[:50] = idx[:50].round()
                planes = (idx * sampler.scale - sampler.shift).T.reshape(3, 25, 40)
                values, taps = sampler.sample_planes(planes.clone(), taps=True)
                assert torch.equal(values, sampler.sample_planes(planes.clone()))
                sel = torch.randperm(1000)[:600]
                pts = planes.reshape(3, -1)[:, sel]
                grad = sampler.gradient_planes(pts, taps.index_select(2, sel))
                exact = torch.stack([rec.sample_index(stack, idx[sel], filter=filt, derivative=o, coefficients=co)
                                     for o in ORDERS[1:4]]).reshape(grad.shape)
                assert torch.allclose(grad, exact, atol=1e-12), filt
                assert torch.allclose(sampler.gradient_planes(pts), exact, atol=1e-12), filt
    finally:
        torch.set_num_threads(old)
    cr = rec.SliceFetchSampler(data, filter="catmull_rom")
    with pytest.raises(ValueError, match="cubic B-splines"):
        cr.sample_planes(torch.zeros(3, 2, 2), taps=True)
    with pytest.raises(ValueError, match="taps must be"):
        sampler.gradient_planes(pts[:, :5], taps[:, :, :4])


@pytest.mark.parametrize("shape", [(1, 2, 5), (2, 1, 1), (1, 1, 1), (3, 1, 2), (2, 2, 2), (4, 3, 2)])
def test_slice_fetches_on_one_and_two_sample_axes(shape):
    torch.manual_seed(2)
    data = torch.rand(*shape, dtype=torch.float64)
    hi = torch.tensor([shape[2] - 1.0, shape[1] - 1.0, shape[0] - 1.0], dtype=torch.float64)
    idx = torch.rand(300, 3, dtype=torch.float64) * hi * 1.2 - 0.1
    idx[:20] = idx[:20].round()
    for filt in rec.FETCH_FILTERS:
        co = rec.is_prefiltered(filt)
        src = rec.prefilter(data, rec.PREFILTERED[filt]) if co else data
        fast = rec.SliceFetchSampler(src, filter=filt, coefficients=co).derivatives_index(idx, ORDERS)[:, 0]
        for k, order in enumerate(ORDERS):
            exact = rec.sample_index(src, idx, filter=filt, derivative=order, coefficients=co)
            assert torch.allclose(fast[k], exact, atol=1e-12), (filt, order)


def test_slice_fetch_position_rounding_stays_within_its_bound():
    """The mosaic's float32 coordinates land within about 6e-8 of the image side (in pixels) of the
    exact position: on the 64³ Marschner-Lobb coefficients (a 603-pixel-wide mosaic) values and
    gradients stay within twice that times the coefficients' largest step, plus float32 sums.
    Measured: 1.2e-5 (values), 2.0e-5 (gradients) against the float64 gather; FetchSampler 1.2e-6."""
    vol = toolkit.scenes.load("marschner_lobb", size=64).volume
    src = rec.source_for(vol, "cubic_bspline_interp")
    torch.manual_seed(4)
    idx = torch.rand(20000, 3) * 63
    orders = [(0, 0, 0), (1, 0, 0), (0, 1, 0), (0, 0, 1)]
    sampler = rec.make_sampler(src, "cubic_bspline_interp", coefficients=True)
    fast = sampler.derivatives_index(idx, orders)[:, 0].double()
    side = max(sampler.image.shape[-2:])
    step = max(float(src.diff(dim=a).abs().max()) for a in range(3))
    bound = 2 * 6e-8 * side * step + 2e-6
    for k, order in enumerate(orders):
        exact = rec.sample_index(src.double(), idx.double(), filter="cubic_bspline_interp", derivative=order,
                                 coefficients=True)
        assert float((fast[k] - exact).abs().max()) <= bound * (1 if k == 0 else 2), order


# -- gradients of a smooth field -----------------------------------------------------------------------
def test_bspline_gradients_match_the_analytic_derivative():
    """A low-frequency sine product sampled at 32³ on [0, 1]³ (1.5 periods along x): the
    filter-derivative gradients at random points at least 6 samples inside the faces (mirror
    boundaries reach ~5 samples in for the recursive prefilter: |z1|^6 ≈ 4e-4). Measured relative
    errors: interp 3.9e-4, quasi 3.8e-4, against Catmull-Rom 1.4e-2 and the plain B-spline 2.2e-2."""
    n = 32
    h = 1 / (n - 1)
    k = 2 * math.pi * 1.5
    f = lambda q: (torch.sin(k * q[..., 0]) * torch.cos(0.7 * k * q[..., 1])  # noqa: E731
                   + 0.5 * torch.sin(0.5 * k * q[..., 2] + 0.3))
    base = toolkit.Volume(torch.zeros(n, n, n, dtype=torch.float64), spacing=(h,) * 3)
    vol = toolkit.Volume(f(base.grid_points()), spacing=base.spacing)
    torch.manual_seed(0)
    pts = torch.rand(2000, 3, dtype=torch.float64) * (1 - 12 * h) + 6 * h
    p = pts.clone().requires_grad_(True)
    f(p).sum().backward()
    true = p.grad
    scale = float(torch.linalg.vector_norm(true, dim=-1).max())

    def rel(filt, where=pts, exact=true):
        g = rec.gradient(vol, where, filter=filt, estimator="filter")
        return float(torch.linalg.vector_norm(g - exact, dim=-1).max()) / scale

    assert rel("cubic_bspline_interp") < 1e-3
    assert rel("cubic_bspline_quasi") < 1e-3
    # the quintic's mirror boundaries reach deeper (|z1| = 0.43): 11 samples in, it beats the cubic
    # (measured 7.0e-5 against 2.3e-4)
    deep = pts[((pts > 11 * h) & (pts < 1 - 11 * h)).all(-1)]
    deep_true = true[((pts > 11 * h) & (pts < 1 - 11 * h)).all(-1)]
    assert len(deep) > 20
    assert rel("quintic_bspline_interp", deep, deep_true) < min(1e-4, rel("cubic_bspline_interp", deep, deep_true))
    assert rel("cubic_bspline") > 1e-2 and rel("catmull_rom") > 5e-3
    # values too: the interpolating spline is the most accurate
    assert float((rec.sample(vol, pts, filter="cubic_bspline_interp") - f(pts)).abs().max()) < 1e-4
    # the float32 fast path, in world units, agrees with the exact float64 gradient
    v32 = vol.to(torch.float32)
    src = rec.source_for(v32, "cubic_bspline_interp")
    s = rec.make_sampler(src, "cubic_bspline_interp", coefficients=True)
    idx = v32.world_to_index(pts.float())
    g32 = s.gradient(idx * s.scale - s.shift)[:, 0].T / torch.tensor(v32.spacing)
    assert float(torch.linalg.vector_norm(g32.double() - true, dim=-1).max()) / scale < 2e-3


def test_prefiltered_hessian_and_curvature_of_a_sphere():
    n = 24
    base = toolkit.Volume(torch.zeros(n, n, n, dtype=torch.float64), spacing=(2 / (n - 1),) * 3, origin=(-1,) * 3)
    f = lambda q: 1 - (q ** 2).sum(-1)  # noqa: E731
    vol = toolkit.Volume(f(base.grid_points()), spacing=base.spacing, origin=base.origin)
    # the quasi-interpolant reproduces the quadratic exactly (>= 2 samples inside; the curvature's
    # square root of a vanishing discriminant leaves ~2e-8); the interpolating spline's mirror
    # boundaries (the kink of 1 - x² mirrored at a face) reach inside: at r = 0.5, 5.75 samples from
    # a face, the Hessian is off by up to 0.03 (1.5 %), the curvature by 0.16 %
    for r in (0.3, 0.5):
        pts = torch.nn.functional.normalize(torch.randn(50, 3, dtype=torch.float64), dim=-1) * r
        for filt, h_tol, k_tol in (("cubic_bspline_interp", 0.05, 5e-3), ("cubic_bspline_quasi", 1e-9, 1e-6)):
            h = rec.hessian(vol, pts, filter=filt)
            assert torch.allclose(h, -2 * torch.eye(3, dtype=torch.float64).expand_as(h), atol=h_tol), filt
            k1, k2 = rec.principal_curvatures(vol, pts, filter=filt)
            assert torch.allclose(k1, torch.full_like(k1, 1 / r), rtol=k_tol)
            assert torch.allclose(k2, torch.full_like(k2, 1 / r), rtol=k_tol)


def test_central_estimator_with_prefiltered_filters():
    n = 8
    base = toolkit.Volume(torch.zeros(n, n, n, dtype=torch.float64), spacing=(0.5, 1.0, 2.0))
    f = lambda q: 1 + 2 * q[..., 0] - 3 * q[..., 1] + 0.5 * q[..., 2]  # noqa: E731
    vol = toolkit.Volume(f(base.grid_points()), spacing=base.spacing)
    pts = torch.rand(100, 3, dtype=torch.float64) * torch.tensor([3.5, 7.0, 14.0])
    for filt in rec.PREFILTERED:
        g = rec.gradient(vol, pts, filter=filt, estimator="central")
        assert torch.allclose(g, torch.tensor([2.0, -3.0, 0.5], dtype=torch.float64).expand_as(g), atol=1e-9)
    assert vol.is_cached(("bspline_coefficients", "interp", "central_gradient"))


# -- the cache and the API guard -----------------------------------------------------------------------
def test_coefficients_are_cached_reused_and_invalidated_by_in_place_edits():
    vol = toolkit.Volume(torch.rand(6, 7, 8))
    key = ("bspline_coefficients", "interp")
    assert not vol.is_cached(key)
    c1 = rec.bspline_coefficients(vol, "interp")
    assert vol.is_cached(key) and key in vol.build_seconds
    assert rec.bspline_coefficients(vol, "cubic_bspline_interp") is c1      # the filter name: same entry
    assert rec.source_for(vol, "cubic_bspline_interp") is c1
    assert rec.source_for(vol, "cubic_bspline") is vol.data
    assert rec.source_for(vol, "cubic_bspline_quasi") is rec.bspline_coefficients(vol, "quasi")
    rec.sample(vol, torch.zeros(1, 3), filter="cubic_bspline_interp")
    assert rec.bspline_coefficients(vol, "interp") is c1                   # sampling reused it
    vol.data[2, 3, 4] += 1.0                                               # an in-place edit
    assert not vol.is_cached(key)
    c2 = rec.bspline_coefficients(vol, "interp")
    assert c2 is not c1 and torch.allclose(c2, rec.prefilter(vol.data, "interp"))
    assert float((c2 - c1).abs().max()) > 0.5


def test_prefiltered_filters_refuse_raw_data():
    data = torch.rand(4, 4, 4)
    idx = torch.rand(5, 3) * 3
    for filt in rec.PREFILTERED:
        with pytest.raises(ValueError, match="source_for"):
            rec.sample_index(data, idx, filter=filt)
        with pytest.raises(ValueError, match="coefficients=True"):
            rec.make_sampler(data, filt)
        with pytest.raises(ValueError, match="coefficients"):
            rec.GridSampler(data, filter=filt)
        with pytest.raises(ValueError, match="coefficients"):
            rec.BSplineSampler(data, filter=filt)
    with pytest.raises(ValueError, match="kind"):
        rec.prefilter(data, "quintic")
    with pytest.raises(ValueError, match="filter must be one of"):
        rec.source_for(toolkit.Volume(data), "lanczos")
    with pytest.raises(ValueError, match="BSplineSampler"):
        rec.BSplineSampler(data, filter="catmull_rom")


# -- what bounds a prefiltered spline (for min/max structures) -------------------------------------------
def test_coefficient_volume_bounds_the_prefiltered_spline_where_the_samples_do_not():
    vol = toolkit.scenes.load("marschner_lobb", size=16).volume
    torch.manual_seed(3)
    lo, hi = (torch.as_tensor(b, dtype=torch.float64) for b in vol.bounds)
    pts = (lo + (hi - lo) * torch.rand(20000, 3, dtype=torch.float64)).to(torch.float32)
    assert rec.coefficient_volume(vol, "trilinear") is vol
    for filt in rec.PREFILTERED:
        cvol = rec.coefficient_volume(vol, filt)
        assert cvol is rec.coefficient_volume(vol, filt)                       # cached
        assert cvol.spacing == vol.spacing and cvol.origin == vol.origin
        assert torch.equal(cvol.data, rec.bspline_coefficients(vol, filt))
        v = rec.sample(vol, pts, filter=filt)
        # the spline is a convex combination of coefficients (all B-spline weights >= 0) ...
        assert float(v.min()) >= float(cvol.data.min()) - 1e-5 and float(v.max()) <= float(cvol.data.max()) + 1e-5
    # ... but the interpolating one overshoots the samples' range
    v = rec.sample(vol, pts, filter="cubic_bspline_interp")
    assert float(v.max()) > float(vol.data.max()) + 1e-3 or float(v.min()) < float(vol.data.min()) - 1e-3


def test_halo_is_the_taps_reach_beyond_the_cell():
    assert [rec.halo_of(f) for f in ("nearest", "trilinear", "cubic_bspline", "catmull_rom", "cubic_bspline_interp",
                                     "cubic_bspline_quasi", "quintic_bspline_interp")] == [0, 0, 1, 1, 1, 1, 2]
    with pytest.raises(ValueError, match="filter must be one of"):
        rec.halo_of("lanczos")
