import pytest
import torch

import toolkit
from toolkit import reconstruction as rec
from toolkit.scenes import marschner_lobb_field


def _linear_volume(n=8):
    vol = toolkit.Volume(torch.zeros(n, n, n, dtype=torch.float64), spacing=(0.5, 1.0, 2.0))
    p = vol.grid_points()
    f = lambda q: 1 + 2 * q[..., 0] - 3 * q[..., 1] + 0.5 * q[..., 2]  # noqa: E731
    return toolkit.Volume(f(p), spacing=vol.spacing, field=f), f


@pytest.mark.parametrize("filt", ["nearest", "trilinear", "catmull_rom"])
def test_interpolating_filters_hit_grid_values(filt):
    data = torch.rand(5, 6, 7, dtype=torch.float64)
    idx = torch.stack(torch.meshgrid(torch.arange(7.0), torch.arange(6.0), torch.arange(5.0), indexing="ij"), -1)
    vals = rec.sample_index(data, idx.double(), filter=filt)
    assert torch.allclose(vals, data.permute(2, 1, 0), atol=1e-12)


@pytest.mark.parametrize("filt", ["trilinear", "cubic_bspline", "catmull_rom"])
def test_linear_fields_reproduced_with_exact_gradient(filt):
    vol, f = _linear_volume()
    pts = torch.rand(200, 3, dtype=torch.float64) * torch.tensor([1.0, 2.0, 4.0]) + torch.tensor([1.0, 2.0, 4.0])
    assert torch.allclose(rec.sample(vol, pts, filter=filt), f(pts), atol=1e-10)
    g = rec.gradient(vol, pts, filter=filt, estimator="filter")
    assert torch.allclose(g, torch.tensor([2.0, -3.0, 0.5], dtype=torch.float64).expand_as(g), atol=1e-9)
    g = rec.gradient(vol, pts, filter=filt, estimator="central")
    assert torch.allclose(g, torch.tensor([2.0, -3.0, 0.5], dtype=torch.float64).expand_as(g), atol=1e-9)


def test_fast_samplers_match_exact_gather():
    data = torch.rand(9, 10, 11)
    idx = torch.rand(64, 16, 3) * torch.tensor([10.0, 9.0, 8.0])
    exact = rec.sample_index(data.double(), idx.double(), filter="trilinear")
    slab = rec.SlabSampler(data)
    grid = idx * slab.scale - slab.shift
    assert torch.allclose(slab(grid)[0].double(), exact, atol=1e-5)
    gs = rec.GridSampler(data)
    assert torch.allclose(gs(idx * gs.scale - gs.shift)[0].double(), exact, atol=1e-5)


def test_hessian_of_quadratic_and_sphere_curvature():
    n = 24
    base = toolkit.Volume(torch.zeros(n, n, n, dtype=torch.float64), spacing=(2 / (n - 1),) * 3, origin=(-1,) * 3)
    f = lambda q: 1 - (q ** 2).sum(-1)  # noqa: E731  value decreases outward
    vol = toolkit.Volume(f(base.grid_points()), spacing=base.spacing, origin=base.origin)
    for r in (0.3, 0.5, 0.7):
        pts = torch.nn.functional.normalize(torch.randn(50, 3, dtype=torch.float64), dim=-1) * r
        h = rec.hessian(vol, pts, filter="cubic_bspline")
        assert torch.allclose(h, -2 * torch.eye(3, dtype=torch.float64).expand_as(h), atol=1e-6)
        k1, k2 = toolkit.reconstruction.principal_curvatures(vol, pts)
        assert torch.allclose(k1, torch.full_like(k1, 1 / r), rtol=1e-4)
        assert torch.allclose(k2, torch.full_like(k2, 1 / r), rtol=1e-4)


def test_marschner_lobb_known_values():
    pts = torch.tensor([[0.0, 0.0, 1.0], [0.0, 0.0, -1.0], [0.0, 0.0, 0.0]], dtype=torch.float64)
    # (1 - sin(pi z/2) + a(1 + rho_r)) / (2(1 + a)), a = 0.25, rho_r(0) = cos(12 pi) = 1
    assert marschner_lobb_field(pts).tolist() == pytest.approx([0.2, 1.0, 0.6])
    g = marschner_lobb_field(torch.rand(10000, 3, dtype=torch.float64) * 2 - 1)
    assert float(g.min()) >= 0 and float(g.max()) <= 1


@pytest.mark.parametrize("filt", rec.FILTERS)
def test_points_beyond_the_faces_take_the_face_value(filt):
    data = torch.rand(5, 6, 7, dtype=torch.float64)
    co = rec.is_prefiltered(filt)
    src = rec.source_for(toolkit.Volume(data), filt)
    inside = torch.rand(50, 3, dtype=torch.float64) * torch.tensor([6.0, 5.0, 4.0])
    beyond = inside.clone()
    beyond[:25, 0] = -0.7           # past the x = 0 face
    beyond[25:, 2] = 4.3            # past the z = D-1 face
    on_face = beyond.clone()
    on_face[:25, 0] = 0.0
    on_face[25:, 2] = 4.0
    a = rec.sample_index(src, beyond, filter=filt, coefficients=co)
    b = rec.sample_index(src, on_face, filter=filt, coefficients=co)
    assert torch.allclose(a, b, atol=1e-12)
