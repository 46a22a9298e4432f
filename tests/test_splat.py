"""Splatting (method="splat"): footprint tables, EWA footprint geometry, the box, sheet compositing.

Oracles: the footprint table's integral, a brute-force line integral of one voxel's kernel (and its
mirror images beyond the faces) along every pixel ray, cut to the box — the slow twin of the
footprint path —, the Gaussian blob's closed-form X-ray, the Beer–Lambert law in a homogeneous cube,
and the float64 ``reference`` method (its analytic field for the smooth scenes; the grid's own
trilinear field, ``use_field=False``, where the question is how the splat treats the same samples).
Volumes ≤ 64³, images ≤ 128². SSIM bounds are the measured values less a margin (noted inline).
"""
from __future__ import annotations

import math

import pytest
import torch

import toolkit
from toolkit import Camera, Scene, TransferFunction1D, Volume
from toolkit import footprint as fp
from toolkit.camera import ray_box
from toolkit.methods import splat
from toolkit.metrics import mean_abs_diff, ssim
from toolkit.plan import plan as make_plan
from toolkit.scenes import gaussian_blob_field



@pytest.mark.parametrize("dims", [(0, 1, 2), (1, 2)])
def test_large_volume_prefilter_in_the_datas_dtype_matches_the_float64_one(monkeypatch, dims):
    # above FLOAT64_PREFILTER_SAMPLES the partial transforms are stored in float32 (no float64 copy
    # of the volume): the coefficients agree with the float64 working copy to float32 rounding
    data = torch.rand(17, 23, 30, generator=torch.Generator().manual_seed(5))
    data[4:9] += 3.0
    table = fp.build_table("gaussian", 2.0, 0.6, 64)
    exact = fp.prefilter(data, table, dims)
    monkeypatch.setattr(fp, "FLOAT64_PREFILTER_SAMPLES", 0)
    narrow = fp.prefilter(data, table, dims)
    assert narrow.dtype == exact.dtype == torch.float32
    assert float((narrow - exact).abs().max()) <= 2e-6 * float(exact.abs().max())
    assert float((narrow - exact).abs().max()) > 0          # the float32 path did run


@pytest.mark.parametrize("options", [{}, {"sheet_mode": "image_aligned"}, {"classification": "pre"}])
def test_batching_changes_no_image(monkeypatch, options):
    # voxel batches of the projection, the canvas splat and the compositor's runs of sheets bound
    # the frame's memory; tiny batches give the same image up to float32 summation order
    import importlib

    render_module = importlib.import_module("toolkit.methods.splat.render")
    scene = toolkit.scenes.load("marschner_lobb", size=20, width=32)
    scene.volume.clear_cache()
    whole = toolkit.render(scene, "splat", **options)
    monkeypatch.setattr(render_module, "_PROJECT_CHUNK", 1000)
    scene.volume.clear_cache()
    batched = toolkit.render(scene, "splat", chunk_entries=1024, **options)
    same = lambda c: {k: v for k, v in c.items() if k != "convolved_sheets"}   # noqa: E731 (per chunk)
    assert same(batched.stats.counters) == same(whole.stats.counters)
    # (image-aligned: 90 slabs composited in runs of a few, float32 log-space sums in another order)
    assert float((batched.image - whole.image).abs().max()) < 3e-5
    assert float((batched.alpha - whole.alpha).abs().max()) < 3e-5


def test_voxel_sets_hold_compact_indices_and_no_positions():
    # the cached voxel set: int16 lattice indices, int32 sources; world positions derived on demand
    from toolkit.methods.splat.voxels import _make_voxels

    vol = Volume(torch.rand(6, 7, 8), spacing=(0.5, 1.0, 2.0), origin=(1.0, -2.0, 3.0))
    vox = _make_voxels(vol, vol.data > 0.5, torch.float32, 2.0, (2, 3, 1))
    assert vox.ijk.dtype == torch.int16 and vox.src.dtype == torch.int32 and vox.sign.dtype == torch.int8
    assert not hasattr(vox, "world")
    ijk = vox.ijk.to(torch.float64)
    expected = torch.tensor(vol.origin, dtype=torch.float64) + ijk.flip(1) * torch.tensor(vol.spacing, dtype=torch.float64)
    assert torch.equal(vox.world_at(), expected)
    some = torch.tensor([0, len(vox) - 1])
    assert torch.equal(vox.world_at(some), expected[some])
    assert torch.equal(vox.value, vol.data.reshape(-1)[vox.src.long()])

# -- helpers ----------------------------------------------------------------------------------------
def single_voxel(*, spacing=(1.0, 1.0, 1.0), n=9, at=None, value=0.05, camera=None, origin=(0.0, 0.0, 0.0),
                 **orbit):
    """An X-ray scene of one non-zero voxel ``data[i, j, k]`` (the centre of an ``n³`` grid unless
    ``at``), seen by ``camera`` or an orbit camera (``orbit`` options), and the voxel's position."""
    data = torch.zeros(n, n, n, dtype=torch.float64)
    i, j, k = at if at is not None else (n // 2,) * 3
    data[i, j, k] = value
    vol = Volume(data, spacing=spacing, origin=origin)
    cam_opts = dict(azimuth=30.0, elevation=20.0, width=48, height=48)
    cam_opts.update(orbit)
    cam = camera if camera is not None else Camera.orbit(vol, **cam_opts)
    tf = TransferFunction1D([(0.0, 0, 0, 0, 0), (1.0, 1, 1, 1, 1)])
    world = torch.tensor(vol.origin, dtype=torch.float64) + torch.tensor([k, j, i], dtype=torch.float64) \
        * torch.tensor(vol.spacing, dtype=torch.float64)
    return Scene(volume=vol, transfer=tf, camera=cam, compositing="xray"), world


def line_integral_image(scene, **options) -> torch.Tensor:
    """The X-ray line integral ``(H, W)`` the splatter rendered (inverting ``1 - exp(-I)``)."""
    res = toolkit.render(scene, "splat", prefilter=False, **options)
    return -torch.log1p(-res.alpha.to(torch.float64).clamp(max=1 - 1e-7))


def brute_force_line_integral(scene, world, kernel="gaussian", radius=2.0, sigma=0.6, samples=801,
                              images=False):
    """Slow twin: the line integral of one voxel's kernel ``value·k(|S⁻¹(x - x_v)|)`` along every
    pixel ray, by dense sampling, counting only the part inside the volume's box (no projection, no
    affine approximation, no table). ``images``: add the kernels of the voxel's mirror images
    across the faces (the boundary condition the splat's ghost voxels carry)."""
    vol, cam = scene.volume, scene.camera
    table = fp.build_table(kernel, radius, sigma, 64)
    profile = fp.kernel_profile(kernel, radius, sigma)
    origins, dirs = cam.rays(dtype=torch.float64)
    sp = torch.tensor(vol.spacing, dtype=torch.float64)
    lo, hi = vol.bounds
    centres = [world]
    if images:   # every combination of reflections across the faces within the kernel's reach
        per_axis = [[world[a]] + [m for m in (2 * lo[a] - world[a], 2 * hi[a] - world[a])
                                  if 0 < abs(float(m - world[a])) < 2 * radius * float(sp[a])] for a in range(3)]
        centres = list(torch.cartesian_prod(*[torch.stack(p) for p in per_axis]).reshape(-1, 3))
    reach = radius * float(sp.max())
    total = torch.zeros(origins.shape[:-1], dtype=torch.float64)
    for centre in centres:
        tc = ((centre - origins) * dirs).sum(-1)                              # closest approach
        t = tc[..., None] + torch.linspace(-reach, reach, samples, dtype=torch.float64)
        pts = origins[..., None, :] + t[..., None] * dirs[..., None, :]
        rho = torch.linalg.vector_norm((pts - centre) / sp, dim=-1)
        inside = ((pts >= lo - 1e-9) & (pts <= hi + 1e-9)).all(-1) & (t >= cam.near)
        vals = torch.where(inside, profile(rho), torch.zeros_like(rho)) / table.kernel_integral
        total += torch.trapezoid(vals, t, dim=-1)
    return float(vol.data.max()) * total


def moments(img: torch.Tensor):
    """Centroid ``(2,)`` and covariance ``(2, 2)`` (x = column, y = row) of a non-negative image."""
    h, w = img.shape
    rows, cols = torch.meshgrid(torch.arange(h, dtype=torch.float64), torch.arange(w, dtype=torch.float64),
                                indexing="ij")
    m = img.sum()
    cx, cy = (img * cols).sum() / m, (img * rows).sum() / m
    dx, dy = cols - cx, rows - cy
    cov = torch.tensor([[(img * dx * dx).sum(), (img * dx * dy).sum()],
                        [(img * dx * dy).sum(), (img * dy * dy).sum()]]) / m
    return torch.stack([cx, cy]), cov


def axes(cov: torch.Tensor):
    """Ellipse semi-axis lengths (std. deviations, major first) and the major axis direction."""
    evals, evecs = torch.linalg.eigh(cov)
    return evals.flip(0).sqrt(), evecs[:, 1]


def supersampled_reference(scene, factor=6, **options):
    """The grid's reference image rendered at ``factor``× the resolution and box-filtered: every
    pixel the average over its area (what the EWA low-pass stands for)."""
    cam = scene.camera
    big = Camera.look_at(cam.eye, tuple(e + f for e, f in zip(cam.eye, cam.forward)), cam.up,
                         width=cam.width * factor, height=cam.height * factor, fov=cam.fov,
                         view_height=cam.view_height)
    img = toolkit.render(scene.replace(camera=big), "reference", use_field=False, **options).image
    return torch.nn.functional.avg_pool2d(img.permute(2, 0, 1)[None], factor)[0].permute(1, 2, 0)


# smooth scenes at 128² against the analytic reference: the volume sizes keep the shells resolved
SMOOTH = {"gaussian_blob": 48, "nested_shells": 64}


@pytest.fixture(scope="module")
def refs():
    """Reference images (analytic field, step 0.5) at 128², shared by the SSIM tests."""
    out = {}
    for name, size in SMOOTH.items():
        for fov in (None, 30.0):
            scene = toolkit.scenes.load(name, size=size, width=128, fov=fov)
            out[name, fov] = (scene, toolkit.render(scene, "reference", step=0.5).image)
    return out


# -- footprint tables -------------------------------------------------------------------------------
@pytest.mark.parametrize("kernel", fp.KERNELS)
@pytest.mark.parametrize("resolution", [8, 16, 64, 256])
def test_footprint_table_integrates_to_the_kernel_integral(kernel, resolution):
    table = fp.build_table(kernel, fp.DEFAULT_RADIUS[kernel], 0.6, resolution)
    assert table.integral() == pytest.approx(1.0, abs=1e-9)           # ∫∫F d²w = ∫k d³u = 1 voxel
    assert float(table.profile[-1]) == 0.0                            # continuous at the rim
    assert bool((table.profile[:-1] > 0).all())
    r = torch.linspace(0, table.radius, 7, dtype=torch.float64)
    assert torch.allclose(table.cumulative(r, torch.full_like(r, -table.radius)), torch.zeros_like(r), atol=1e-9)
    assert torch.allclose(table.cumulative(r[:-1], torch.full_like(r[:-1], table.radius)),
                          torch.ones_like(r[:-1]), atol=1e-9)
    zeta = torch.linspace(-table.radius, table.radius, 33, dtype=torch.float64)
    c = table.cumulative(torch.full_like(zeta, 0.3), zeta)
    assert bool((c[1:] >= c[:-1] - 1e-12).all())                      # slices are non-negative
    assert float(table.cumulative(torch.tensor([0.5]), torch.tensor([0.0]))) == pytest.approx(0.5, abs=1e-6)


def test_gaussian_footprint_matches_its_closed_form():
    # truncated Gaussian: F(r) ∝ exp(-r²/2σ²)·erf(√(R²-r²)/(σ√2))
    sigma, radius = 0.6, 2.0
    table = fp.build_table("gaussian", radius, sigma, 256)
    r = torch.linspace(0, 1.9, 20, dtype=torch.float64)
    exact = torch.exp(-r ** 2 / (2 * sigma ** 2)) * torch.erf(torch.sqrt(radius ** 2 - r ** 2) / (sigma * math.sqrt(2)))
    exact = exact / exact[0] * float(table.profile[0])
    assert torch.allclose(table(r), exact, rtol=2e-3, atol=1e-5)
    assert table.variance == pytest.approx(sigma ** 2, rel=0.05)       # truncation trims the variance


def test_footprint_tables_are_cached_and_reused_across_frames():
    fp.clear_cache()
    scene = toolkit.scenes.load("gaussian_blob", size=24, width=48)
    scene.volume.clear_cache()
    first = toolkit.render(scene, "splat", table_resolution=32)
    assert first.stats.precompute_seconds > 0
    table, fresh = fp.footprint_table("gaussian", 2.0, 0.6, 32)
    assert not fresh
    # another view with the same major axis: table, prefiltered coefficients and voxel set reused
    second = toolkit.render(scene.replace(camera=Camera.orbit(scene.volume, 40, -10, width=48, height=48)),
                            "splat", table_resolution=32)
    assert second.stats.precompute_seconds == 0.0
    assert second.stats.seconds > 0
    assert fp.footprint_table("gaussian", 2.0, 0.6, 32)[0] is table
    assert "footprint" in first.stats.stages and "footprint" in second.stats.stages
    # the sheets' in-slice prefilter depends on the major axis only: one more build for x sheets
    side = scene.replace(camera=Camera.orbit(scene.volume, 80, 0, width=48, height=48))
    assert toolkit.render(side, "splat", table_resolution=32).stats.precompute_seconds > 0
    assert toolkit.render(side, "splat", table_resolution=32).stats.precompute_seconds == 0.0


# -- one voxel: mass, shape, geometry ---------------------------------------------------------------
@pytest.mark.parametrize("resolution", [8, 16, 64, 256])
@pytest.mark.parametrize("rasterize", ["stamp", "convolve"])
def test_single_voxel_splat_integrates_to_the_kernel_integral(resolution, rasterize):
    # Σ over pixels of the line integral × pixel area = value × the kernel's integral (one cell)
    scene, _ = single_voxel(spacing=(1.0, 1.0, 1.0))
    f = scene.camera.height / (2 * scene.camera.half_height)             # pixels per world unit
    img = line_integral_image(scene, table_resolution=resolution, rasterize=rasterize)
    tol = 1e-5 if rasterize == "stamp" else 2e-3
    assert float(img.sum()) / f ** 2 == pytest.approx(0.05 * 1.0, rel=tol)
    # without the low-pass the stamp is the table sampled as is; a well-resolved footprint still sums right
    raw = line_integral_image(scene, table_resolution=resolution, rasterize="stamp", antialiasing=False)
    assert float(raw.sum()) / f ** 2 == pytest.approx(0.05, rel=5e-3)


def test_single_voxel_mass_with_anisotropic_spacing_and_perspective():
    scene, _ = single_voxel(spacing=(0.5, 1.0, 2.0))
    f = scene.camera.height / (2 * scene.camera.half_height)
    img = line_integral_image(scene, rasterize="stamp")
    assert float(img.sum()) / f ** 2 == pytest.approx(0.05 * (0.5 * 1.0 * 2.0), rel=1e-5)
    img = line_integral_image(scene, rasterize="convolve")
    assert float(img.sum()) / f ** 2 == pytest.approx(0.05 * (0.5 * 1.0 * 2.0), rel=2e-3)
    # perspective: a cell of volume V at depth z, θ off axis, covers V·(f/z)²/cos θ pixels × length
    scene, world = single_voxel(fov=40.0, at=(2, 6, 3))
    cam = scene.camera
    cam_pt = world - torch.tensor(cam.eye, dtype=torch.float64)
    z = float(cam_pt @ torch.tensor(cam.forward, dtype=torch.float64))
    cos = z / float(torch.linalg.vector_norm(cam_pt))
    f = cam.height / (2 * cam.half_height)
    img = line_integral_image(scene)
    assert float(img.sum()) == pytest.approx(0.05 * (f / z) ** 2 / cos, rel=1e-5)


@pytest.mark.parametrize("case", ["orthographic", "anisotropic", "perspective"])
def test_footprint_matches_brute_force_line_integrals(case):
    # the splat (no low-pass, per-voxel stamps) against the kernel integrated along each pixel's ray
    if case == "orthographic":
        scene, world = single_voxel(width=40, height=40)
    elif case == "anisotropic":
        scene, world = single_voxel(spacing=(1.0, 0.5, 2.0), azimuth=35.0, elevation=25.0, width=40, height=40)
    else:
        scene, world = single_voxel(n=11, fov=50.0, at=(3, 8, 3), width=40, height=40)
    splatted = line_integral_image(scene, rasterize="stamp", antialiasing=False, table_resolution=256)
    exact = brute_force_line_integral(scene, world)
    peak = float(exact.max())
    assert float((splatted - exact).abs().max()) < 0.02 * peak
    c1, m1 = moments(splatted)
    c2, m2 = moments(exact)
    assert torch.allclose(c1, c2, atol=0.05)
    assert torch.allclose(m1, m2, rtol=0.02, atol=0.02 * float(m2.diagonal().max()))


@pytest.mark.parametrize("fov", [None, 50.0])
@pytest.mark.parametrize("at", [(1, 7, 2), (0, 4, 8), (4, 4, 0)])
def test_kernels_at_the_box_are_cut_to_it_and_completed_by_mirror_images(fov, at):
    # a voxel on or next to faces, edges, a corner: its kernel reaches out of the box. The splat
    # keeps only the part inside and adds its ghosts (mirror images across the faces), as the
    # brute-force integral of the mirrored kernels over each ray's segment in the box does.
    scene, world = single_voxel(fov=fov, at=at, width=40, height=40)
    splatted = line_integral_image(scene, rasterize="stamp", antialiasing=False, table_resolution=256)
    exact = brute_force_line_integral(scene, world, images=True)
    peak = float(exact.max())
    # (measured: ≤ 0.3 % of the peak orthographic, ≤ 1.8 % perspective: EWA's affine depth at the cut)
    assert float((splatted - exact).abs().max()) < (0.01 if fov is None else 0.03) * peak
    assert float(splatted.sum()) == pytest.approx(float(exact.sum()), rel=0.01 if fov is None else 0.03)
    # nothing reaches the pixels whose rays miss the box
    origins, dirs = scene.camera.rays(dtype=torch.float64)
    t0, t1 = ray_box(origins, dirs, *scene.volume.bounds)
    assert float(splatted[~(t1 > t0)].abs().max()) == 0.0


def test_circular_footprint_is_the_same_for_every_orthographic_view():
    table, _ = fp.footprint_table("gaussian", 2.0, 0.6, 64)
    covs = []
    for az, el in [(0, 0), (30, 20), (45, 35.264), (90, 0), (123, -40), (-70, 80)]:
        scene, world = single_voxel(azimuth=az, elevation=el, width=40, height=40)
        cam = scene.camera
        f = cam.height / (2 * cam.half_height)
        geom = splat.project_footprints(cam, scene.volume.spacing, world[None])
        assert torch.allclose(geom.cov[0], torch.eye(2, dtype=torch.float64) * f ** 2, rtol=1e-9)
        img = line_integral_image(scene, rasterize="stamp", antialiasing=False)
        _, cov = moments(img)
        (major, minor), _ = axes(cov)
        assert float(major / minor) == pytest.approx(1.0, abs=0.01)       # a circle
        covs.append(cov)
    first = covs[0]
    for cov in covs[1:]:                                                   # of the same size
        assert torch.allclose(cov, first, rtol=0.01, atol=0.01 * float(first.diagonal().max()))
    # and its size is the kernel's variance carried to pixels
    assert float(first.diagonal().mean()) == pytest.approx(table.variance * f ** 2, rel=0.01)


def test_anisotropic_spacing_gives_an_elliptical_footprint():
    # spacing (x, y, z) = (1, 1, 3) seen along -x: the image's horizontal axis is world z
    scene, _ = single_voxel(spacing=(1.0, 1.0, 3.0), azimuth=90.0, elevation=0.0, width=64, height=64)
    img = line_integral_image(scene, rasterize="stamp", antialiasing=False)
    _, cov = moments(img)
    (major, minor), direction = axes(cov)
    assert float(major / minor) == pytest.approx(3.0, rel=0.02)
    assert abs(float(direction[0])) == pytest.approx(1.0, abs=1e-3)        # major axis horizontal
    # the orthographic footprint is shared: the convolution path gives the same ellipse
    _, cov2 = moments(line_integral_image(scene, rasterize="convolve", antialiasing=False))
    (major2, minor2), _ = axes(cov2)
    assert float(major2 / minor2) == pytest.approx(3.0, rel=0.03)


def test_perspective_gives_elliptical_footprints_stretched_radially():
    # the voxel at world (8, 8, 4) seen from (4, 4, 12) looking at (4, 4, 4): 35° off axis (the grid
    # reaches past the voxel, so its kernel lies inside the box)
    camera = Camera.look_at((4.0, 4.0, 12.0), (4.0, 4.0, 4.0), width=96, height=96, fov=75.0)
    scene, world = single_voxel(n=13, at=(6, 10, 10), origin=(-2.0, -2.0, -2.0), camera=camera)
    assert torch.equal(world, torch.tensor([8.0, 8.0, 4.0], dtype=torch.float64))
    cam = scene.camera
    cam_pt = world - torch.tensor(cam.eye, dtype=torch.float64)
    cos = float(cam_pt @ torch.tensor(cam.forward, dtype=torch.float64)) / float(torch.linalg.vector_norm(cam_pt))
    assert cos == pytest.approx(8 / math.sqrt(96))                          # well off axis
    img = line_integral_image(scene, rasterize="stamp", antialiasing=False)
    centre, cov = moments(img)
    (major, minor), direction = axes(cov)
    assert float(major / minor) == pytest.approx(1 / cos, rel=0.02)        # EWA: radial stretch 1/cos θ
    radial = centre - torch.tensor([(cam.width - 1) / 2, (cam.height - 1) / 2], dtype=torch.float64)
    radial = radial / torch.linalg.vector_norm(radial)
    assert abs(float(direction @ radial)) == pytest.approx(1.0, abs=0.01)  # along the radius
    # and the geometry says so directly: Σ's eigenvalues differ by 1/cos²θ
    geom = splat.project_footprints(cam, scene.volume.spacing, world[None])
    ev = torch.linalg.eigvalsh(geom.cov[0])
    assert float(ev[1] / ev[0]) == pytest.approx(1 / cos ** 2, rel=1e-6)


def test_in_slice_footprints_are_the_slice_plane_seen_obliquely():
    # sheets of values hold each slice's 2-D reconstruction where the rays cross it: a voxel's
    # in-slice disc seen θ off the slice normal is an ellipse foreshortened by cos θ, whatever
    # the kernel's 3-D footprint (a circle) does
    for az in (0.0, 20.0, 40.0):
        scene, world = single_voxel(azimuth=az, elevation=0.0, width=40, height=40)
        cam = scene.camera
        f = cam.height / (2 * cam.half_height)
        geom = splat.project_slice_footprints(cam, scene.volume.spacing, world[None], axis=2)  # z slices
        ev = torch.linalg.eigvalsh(geom.cov[0])
        c = math.cos(math.radians(az))
        assert torch.allclose(ev, torch.tensor(sorted([f ** 2 * c ** 2, f ** 2]), dtype=torch.float64), rtol=1e-9)
        assert float(geom.mass[0]) == pytest.approx(f ** 2 * c, rel=1e-9)   # its area: unit integral


# -- closed forms -----------------------------------------------------------------------------------
@pytest.mark.parametrize("fov", [None, 35.0])
def test_xray_of_a_gaussian_blob_matches_the_closed_form(fov):
    """Line integral σ√(2π)·exp(-b²/(2σ²)) at distance b from the centre (σ = 0.25, world units).

    The footprints here exceed a pixel, so the EWA low-pass leaves them as they are; the
    orthographic convolution path's half-pixel B-spline widens the projected blob by 1/16 px²
    and, without the prefilter, the kernel by its own variance v (both carried to world units):
    σ_e² = σ² + v, amplitude σ√(2π)·σ²/σ_e² (mass kept). Tolerance 0.2 % of the peak.
    """
    sigma = 0.25
    peak = sigma * math.sqrt(2 * math.pi)
    scene = toolkit.scenes.load("gaussian_blob", size=48, width=64, fov=fov, compositing=toolkit.XRay(scale=1.0))
    assert torch.allclose(scene.volume.data.double(),
                          gaussian_blob_field(scene.volume.grid_points(torch.float64), sigma), atol=1e-6)
    cam = scene.camera
    origins, dirs = cam.rays(dtype=torch.float64)
    closest = origins - (origins * dirs).sum(-1, keepdim=True) * dirs      # the blob sits at the origin
    b2 = (closest ** 2).sum(-1)
    world_per_pixel = 2 * cam.half_height / cam.height * (1.0 if fov is None else
                                                          float(torch.linalg.vector_norm(torch.tensor(cam.eye))))
    canvas = splat.SPLAT_VARIANCE * world_per_pixel ** 2 if fov is None else 0.0

    def closed_form(extra_variance):
        s2 = sigma ** 2 + extra_variance
        return peak * sigma ** 2 / s2 * torch.exp(-b2 / (2 * s2))

    def integral(**options):
        res = toolkit.render(scene, "splat", **options)
        return -torch.log1p(-res.alpha.to(torch.float64))

    assert float((integral() - closed_form(canvas)).abs().max()) < 0.002 * peak
    # footprints above a pixel: the low-pass leaves them alone (stamps: only their normalization
    # to a unit sum over the pixels differs)
    assert float((integral() - integral(antialiasing=False)).abs().max()) < 5e-4 * peak
    # without prefiltering, the kernel also blurs the blob, by its own variance (voxel units²)
    kernel = fp.footprint_table("gaussian", 2.0, 0.6, 64)[0].variance * (2.0 / 47) ** 2
    blurred = integral(prefilter=False)
    assert float((blurred - closed_form(canvas + kernel)).abs().max()) < 0.002 * peak
    assert float(blurred.max()) < 0.995 * float(integral().max())


def _face_rays(scene, lo, hi, margin):
    """Pixels ``(H, W)`` whose rays enter and leave the cube ``[lo, hi]³`` through faces at least
    ``margin`` from every edge."""
    origins, dirs = scene.camera.rays(dtype=torch.float64)
    t0, t1 = ray_box(origins, dirs, torch.full((3,), lo, dtype=torch.float64),
                     torch.full((3,), hi, dtype=torch.float64))
    ok = t0 <= t1
    for t in (t0, t1):
        p = origins + t[..., None] * dirs
        inside = ((p - lo) >= margin) & ((hi - p) >= margin)      # per coordinate
        ok &= inside.sum(-1) >= 2                                 # the face's two in-plane axes
    return ok


def _cube_scene(az, el, fov=None, a=0.05):
    """A homogeneous cube of value 1 (opacity a per voxel) inside zeros."""
    n = 24
    data = torch.zeros(n, n, n)
    data[4:20, 4:20, 4:20] = 1.0
    vol = Volume(data, spacing=(0.1, 0.1, 0.1))
    tf = TransferFunction1D([(0.0, 1.0, 1.0, 1.0, 0.0), (1.0, 0.8, 0.6, 0.4, a)])
    cam = Camera.orbit(vol, az, el, width=48, height=48, fov=fov)
    return Scene(volume=vol, transfer=tf, camera=cam)


@pytest.fixture(scope="module")
def cube_refs():
    views = [(30.0, 20.0, None), (45.0, 35.0, 30.0)]
    return [(scene, toolkit.render(scene, "reference", step=0.25, use_field=False).alpha.double())
            for scene in (_cube_scene(az, el, fov) for az, el, fov in views)]


@pytest.mark.parametrize("classification", ["pre", "post"])
@pytest.mark.parametrize("sheet_mode", ["axis_aligned", "image_aligned"])
def test_homogeneous_region_obeys_beer_lambert_like_the_reference(cube_refs, classification, sheet_mode):
    a = 0.05
    # face on: 16 voxels of opacity a per voxel spacing -> 1 - (1 - a)^16 through the middle
    scene = _cube_scene(0.0, 0.0, a=a)
    res = toolkit.render(scene, "splat", classification=classification, sheet_mode=sheet_mode)
    middle = res.alpha[20:28, 20:28].double()
    assert torch.allclose(middle, torch.full_like(middle, 1 - (1 - a) ** 16), atol=4e-3)
    # any view: the reference's optical depth where rays cross the cube's interior
    for scene, ref in cube_refs:
        res = toolkit.render(scene, "splat", classification=classification, sheet_mode=sheet_mode).alpha.double()
        # rays through the cube's faces at least 3 voxels from its edges (at edges the kernel's
        # and the trilinear filter's ramps differ in shape, not in Beer-Lambert behaviour)
        inner = _face_rays(scene, 0.35, 1.95, margin=0.3)
        assert int(inner.sum()) > 20
        assert float((res - ref)[inner].abs().max()) < 0.01


# -- against the reference --------------------------------------------------------------------------
@pytest.mark.parametrize("name", list(SMOOTH))
@pytest.mark.parametrize("fov", [None, 30.0])
def test_splat_agrees_with_the_reference(refs, name, fov):
    # measured SSIM: gaussian_blob 1.000 (both cameras), nested_shells 0.974 / 0.973 (orthographic /
    # perspective): thin shells sampled once per slice along the rays
    scene, ref = refs[name, fov]
    res = toolkit.render(scene, "splat")
    assert ssim(res.image, ref) >= 0.95
    assert res.stats.counters["voxels_splatted"] > 0


def test_image_aligned_and_pre_classified_splats_agree_with_the_reference(refs):
    # measured: image-aligned nested_shells 0.995, pre-classified gaussian_blob 0.9994 / 0.9995
    scene, ref = refs["nested_shells", None]
    assert ssim(toolkit.render(scene, "splat", sheet_mode="image_aligned").image, ref) >= 0.98
    for fov in (None, 30.0):
        scene, ref = refs["gaussian_blob", fov]
        assert ssim(toolkit.render(scene, "splat", classification="pre").image, ref) >= 0.99
    # perspective image-aligned slabs go through per-voxel footprint slices (slow): a smaller frame
    scene = toolkit.scenes.load("nested_shells", size=48, width=64, fov=30.0)
    ref = toolkit.render(scene, "reference", step=0.5).image
    assert ssim(toolkit.render(scene, "splat", sheet_mode="image_aligned").image, ref) >= 0.95


@pytest.mark.parametrize("compositing", ["mip", "average", "xray"])
def test_profile_operators_agree_with_the_reference(compositing):
    # against the grid's reference (48³ does not resolve the shells for a MIP: the analytic one
    # gives the splat 0.951 and the ray caster 0.947). Measured: 1.000 everywhere but the
    # nested_shells MIP (0.971) and X-ray (0.999)
    for name in ("gaussian_blob", "nested_shells"):
        scene = toolkit.scenes.load(name, size=48, width=96, compositing=compositing)
        ref = toolkit.render(scene, "reference", step=0.5, use_field=False)
        res = toolkit.render(scene, "splat")
        assert ssim(res.image, ref.image) >= (0.95 if compositing == "mip" else 0.99), name


def test_every_kernel_renders_smooth_scenes():
    for fov, mode in ((None, "axis_aligned"), (None, "image_aligned"), (30.0, "axis_aligned")):
        scene = toolkit.scenes.load("gaussian_blob", size=24, width=48, fov=fov)
        ref = toolkit.render(scene, "reference", step=0.5)
        for kernel in fp.KERNELS:
            res = toolkit.render(scene, "splat", kernel=kernel, sheet_mode=mode)
            assert ssim(res.image, ref.image) > 0.99, (kernel, fov, mode)


# -- the box and the eye ----------------------------------------------------------------------------
def _hard(name, compositing, width=24):
    # the case's own TF, as the tolerances were measured with it (scenes.load(compositing=...) would
    # swap in a profile TF for mip / minip / average)
    return toolkit.scenes.load(name, width=width).replace(compositing=compositing)


def _grid_reference(scene, step=0.5):
    return toolkit.render(scene, "reference", step=step, use_field=False).image


def test_rays_that_miss_the_box_see_nothing():
    # a 256-voxel slab of ones seen face on: kernels at the side faces reach past them, and an
    # X-ray of a long ray saturates with any spill (it was 0.995 there, the reference 0)
    for name in ("hard_transparent", "hard_underflow"):
        scene = _hard(name, "xray")
        res = toolkit.render(scene, "splat")
        assert float((res.image - _grid_reference(scene)).abs().max()) < 1e-4
        origins, dirs = scene.camera.rays(dtype=torch.float64)
        t0, t1 = ray_box(origins, dirs, *scene.volume.bounds)
        assert float(res.alpha[~(t1 > t0)].max()) == 0.0


def test_a_one_slice_volume_has_no_thickness():
    # the box of a 1×N×N volume is a square: no ray has length inside it (as in the reference)
    for compositing in ("alpha", "mip", "average", "xray"):
        scene = _hard("hard_one_slice", compositing)
        res = toolkit.render(scene, "splat")
        assert float((res.image - _grid_reference(scene)).abs().max()) == 0.0
        assert float(res.alpha.max()) == 0.0


def test_faces_keep_the_data_with_ghost_voxels():
    # a ramp in x seen face on: the MIP of every column is the ramp's value at that x, up to the
    # faces (without mirrored ghosts the reconstruction fell towards half the face value)
    n = 16
    ramp = torch.linspace(0.0, 1.0, n)
    vol = Volume(ramp.expand(n, n, n).contiguous())
    tf = TransferFunction1D([(0.0, 0.0, 0.0, 0.0, 0.0), (1.0, 1.0, 1.0, 1.0, 1.0)])
    cam = Camera.look_at((7.5, 7.5, -10.0), (7.5, 7.5, 0.0), width=16, height=16, view_height=16.0)
    # (the image's x runs towards -x: column 0 is the face x = 15, of value 1)
    for compositing, mode in (("mip", "axis_aligned"), ("mip", "image_aligned"), ("average", "axis_aligned")):
        scene = Scene(volume=vol, transfer=tf, camera=cam, compositing=compositing)
        ref = _grid_reference(scene)
        exact = toolkit.render(scene, "splat", sheet_mode=mode, rasterize="stamp")
        assert float((exact.image - ref).abs().max()) < 1e-3, (compositing, mode)   # (measured ≤ 1.7e-4)
        # the convolution path's half-pixel canvas blurs by 1/16 px² (measured ≤ 0.022, at an edge)
        res = toolkit.render(scene, "splat", sheet_mode=mode)
        assert float((res.image - ref).abs().max()) < 0.03, (compositing, mode)
        assert float(res.alpha[8, 0]) == pytest.approx(1.0, abs=0.02)
    flat = toolkit.render(scene, "splat", rasterize="stamp", prefilter=False)      # no prefilter: the
    assert float(flat.alpha[8, 0]) < 0.99                                          # kernel blurs the face


def test_camera_inside_the_volume_gets_exact_footprints():
    # voxels at or behind the eye plane have no affine projection: the ones whose kernels come
    # within EXACT_DEPTH kernel depths of the eye get exact per-ray footprints, cut at the eye
    # for accumulating operators (mean error was 0.27 with huge, clipped EWA stamps)
    for compositing, tol in (("alpha", 0.03), ("mip", 0.08), ("xray", 0.01)):
        scene = _hard("hard_camera_inside", compositing)
        res = toolkit.render(scene, "splat")
        diff = (res.image - _grid_reference(scene)).abs()
        assert float(diff.max()) < tol and float(diff.mean()) < 0.006, compositing   # (measured: 0.017/0.0024,
        assert res.stats.counters["exact_voxels"] > 0                              # 0.051/0.0048, 0.0073/0.0032)
    # the same for image-aligned slabs
    scene = _hard("hard_camera_inside", "alpha")
    res = toolkit.render(scene, "splat", sheet_mode="image_aligned")
    assert float((res.image - _grid_reference(scene)).abs().mean()) < 0.006


def test_kernels_are_cut_at_the_near_plane():
    scene = _hard("hard_near_plane", "xray")
    res = toolkit.render(scene, "splat")
    assert res.stats.counters["clipped_voxels"] > 0
    assert float((res.image - _grid_reference(scene)).abs().max()) < 0.02      # (measured 0.0076)
    scene = _hard("hard_near_plane", "mip")
    assert float((toolkit.render(scene, "splat").image - _grid_reference(scene)).abs().max()) < 0.06  # (0.030)


# -- antialiasing -----------------------------------------------------------------------------------
def test_low_pass_reduces_error_against_a_supersampled_reference():
    # Marschner–Lobb 41³ into 16²: about 0.23 px per voxel, ripples below the pixel. The low-pass
    # averages footprints over the pixel as supersampling does; point-sampled footprints (stamps
    # without it) alias. Measured mean errors against the 6× supersampled reference:
    #            stamp aa / no aa    auto aa / no aa     point-sampled reference
    #   xray     0.0045 / 0.0068     0.0053 / 0.0049     0.0058
    #   alpha    0.0200 / 0.0239     0.0203 / 0.0203     0.0225
    # (the convolution path's canvas low-passes by its B-spline anyway; its remaining difference
    # is the stamps of the kernels cut at the box, normalized over the pixels or not)
    for compositing in ("xray", "alpha"):
        scene = toolkit.scenes.load("marschner_lobb", size=41, width=16, shading=None, compositing=compositing)
        ref = supersampled_reference(scene, step=0.5)
        err = {(ras, aa): mean_abs_diff(toolkit.render(scene, "splat", rasterize=ras, antialiasing=aa).image, ref)
               for ras in ("stamp", "auto") for aa in (True, False)}
        point = mean_abs_diff(toolkit.render(scene, "reference", step=0.5, use_field=False).image, ref)
        assert err["stamp", True] < 0.9 * err["stamp", False], (compositing, err)
        assert err["auto", True] <= 1.15 * err["auto", False], (compositing, err)
        assert err["stamp", True] < point and err["auto", True] < point, (compositing, err, point)


def test_low_pass_helps_subpixel_splats_and_leaves_magnified_ones_alone():
    # hard_splat_tiny: 48³ into 16² (voxels a fifth of a pixel). Measured mean error against the
    # supersampled reference: xray, stamp 0.00079 -> 0.00015 with the low-pass; default (auto)
    # 0.00038 either way
    scene = _hard("hard_splat_tiny", "xray", width=16)
    ref = supersampled_reference(scene, step=0.5)
    stamp = [mean_abs_diff(toolkit.render(scene, "splat", rasterize="stamp", antialiasing=aa).image, ref)
             for aa in (True, False)]
    assert stamp[0] < 0.5 * stamp[1]
    auto = [mean_abs_diff(toolkit.render(scene, "splat", antialiasing=aa).image, ref) for aa in (True, False)]
    assert auto[0] <= 1.01 * auto[1]
    # footprints above a pixel are not blurred: the image does not change (the stamps' discrete
    # normalization aside; measured max 0.0011, mean 2e-5)
    scene = toolkit.scenes.load("nested_shells", size=24, width=96)
    assert torch.equal(toolkit.render(scene, "splat").image, toolkit.render(scene, "splat", antialiasing=False).image)
    diff = (toolkit.render(scene, "splat", rasterize="stamp").image
            - toolkit.render(scene, "splat", rasterize="stamp", antialiasing=False).image).abs()
    assert float(diff.max()) < 0.005 and float(diff.mean()) < 1e-4


def test_antialiasing_keeps_subpixel_footprints_from_aliasing():
    # stripes of period 4 voxels, seen face on at 0.3 px per voxel: 1.2 px per period, beyond the
    # pixel Nyquist limit. Point-sampled footprints alias into a beat; the low-pass (the pixel's
    # box variance) damps it as area sampling would (a box pixel keeps sinc(1/1.2) ≈ 19 % of it)
    n = 48
    k = torch.arange(n, dtype=torch.float32)
    vol = Volume((1 + 0.8 * torch.cos(2 * math.pi * k / 4)).expand(n, n, n).contiguous())
    tf = TransferFunction1D([(0.0, 0, 0, 0, 0), (2.0, 1, 1, 1, 1)])
    cam = Camera.orbit(vol, 0.0, 0.0, width=24, height=24)
    scale = 0.002
    scene = Scene(volume=vol, transfer=tf, camera=cam, compositing=toolkit.XRay(scale=scale))
    mean_grey = 1 - math.exp(-scale * (n - 1))                 # the stripes' mean line integral
    middle = (slice(8, 16), slice(8, 16))
    aa = toolkit.render(scene, "splat", rasterize="stamp").alpha[middle].double()
    raw = toolkit.render(scene, "splat", rasterize="stamp", antialiasing=False).alpha[middle].double()
    assert float(raw.std()) > 0.01                              # aliasing: a beat of ~6 px
    assert float(aa.std()) < 0.4 * float(raw.std())             # (measured ratio 0.20)
    assert float(aa.mean()) == pytest.approx(mean_grey, abs=2e-3)
    # one voxel whose footprint is a fifth of a pixel keeps its whole mass only with the low-pass
    scene, _ = single_voxel(n=33, width=12, height=12)
    f = scene.camera.height / (2 * scene.camera.half_height)
    assert f * 1.0 < 0.25
    assert float(line_integral_image(scene, rasterize="stamp").sum()) / f ** 2 == pytest.approx(0.05, rel=1e-5)
    lost = float(line_integral_image(scene, rasterize="stamp", antialiasing=False).sum()) / f ** 2
    assert abs(lost / 0.05 - 1) > 0.1


# -- rasterization and sheets -----------------------------------------------------------------------
def test_convolution_matches_per_voxel_stamps():
    # the shared-footprint fast path and the per-voxel slow path render the same frame
    for compositing in ("alpha", "xray"):
        scene = toolkit.scenes.load("gaussian_blob", size=32, width=64, compositing=compositing)
        fast = toolkit.render(scene, "splat", rasterize="convolve")
        slow = toolkit.render(scene, "splat", rasterize="stamp")
        assert fast.stats.counters["convolved_sheets"] > 0 and slow.stats.counters["convolved_sheets"] == 0
        assert mean_abs_diff(fast.image, slow.image) < 2e-3
        assert float((fast.image - slow.image).abs().max()) < 0.02


def test_image_aligned_sheets_do_not_pop_at_the_45_degree_switch():
    # azimuth 44 -> 46 switches the axis-aligned sheets from z to x slices; image-aligned slabs
    # follow the image plane and change only as much as the view does
    for classification in ("post", "pre"):
        change = {}
        for mode in ("axis_aligned", "image_aligned"):
            a, b = (toolkit.render(toolkit.scenes.load("nested_shells", size=40, width=64, azimuth=az), "splat",
                                   sheet_mode=mode, classification=classification).image for az in (44.0, 46.0))
            change[mode] = mean_abs_diff(a, b)
        # (measured: post 0.0016 vs 0.0053, pre 0.0014 vs 0.0021)
        assert 1.2 * change["image_aligned"] < change["axis_aligned"], (classification, change)


def test_sheets_follow_the_major_axis_in_index_space():
    # 8x thicker z slices: a view 35° off z crosses x slices most often per unit length
    vol = Volume(torch.zeros(3, 24, 24), spacing=(1.0, 1.0, 8.0))
    cam = Camera.orbit(vol, 30.0, 20.0, width=16, height=16)
    assert splat.major_axis(cam, vol) == (0, False)
    iso = Volume(torch.zeros(24, 24, 24))
    assert splat.major_axis(Camera.orbit(iso, 30.0, 20.0, width=16, height=16), iso) == (2, False)
    assert splat.major_axis(Camera.orbit(iso, 60.0, 20.0, width=16, height=16), iso) == (0, False)


def test_mirror_index_is_the_prefilters_boundary_condition():
    src, sign = splat.mirror_index(4, 3)
    assert src.tolist() == [3, 2, 1, 0, 1, 2, 3, 2, 1, 0]
    assert sign.tolist() == [-1, -1, -1, 1, 1, 1, 1, -1, -1, -1]   # ∂/∂x flips across a face
    assert splat.mirror_index(1, 2)[0].tolist() == [0] * 5
    assert splat.mirror_index(2, 2)[0].tolist() == [0, 1, 0, 1, 0, 1]


# -- what is splatted and what ran ------------------------------------------------------------------
def test_zero_opacity_voxels_are_never_splatted_and_stages_are_reported():
    scene = toolkit.scenes.load("nested_shells", size=32, width=48)
    alpha = scene.transfer.classify(scene.volume.data.double())[..., 3]
    visible = int((alpha > 0).sum())
    pre = toolkit.render(scene, "splat", classification="pre")
    assert pre.stats.counters["voxels_splatted"] == visible < scene.volume.data.numel()
    assert pre.stats.counters["ghost_voxels"] == 0                # the shells do not touch the faces
    post = toolkit.render(scene, "splat")
    # post-classification also splats the transparent neighbours that shape visible values, but
    # never a voxel whose whole kernel neighbourhood is transparent
    assert visible <= post.stats.counters["voxels_splatted"] < scene.volume.data.numel()
    for res in (pre, post):
        assert res.stats.stages == ["footprint"]
        assert res.stats.samples == res.stats.counters["voxels_splatted"]
    shaded = toolkit.scenes.load("marschner_lobb", size=24, width=48)
    for classification in ("pre", "post"):
        res = toolkit.render(shaded, "splat", classification=classification)
        assert set(res.stats.stages) == {"footprint", "gradient", "shading"}
        assert res.stats.counters["ghost_voxels"] > 0             # Marschner–Lobb fills its faces
    mip = toolkit.render(scene.replace(compositing="mip"), "splat")
    assert mip.stats.stages == ["footprint"]


def _tf_scene(kind):
    """Marschner–Lobb 24³ at 32² (no shading) with one transfer function of each kind (the scenes
    of tests/test_transfer_zoo.py)."""
    from toolkit import transfer as T
    scene = toolkit.scenes.load("marschner_lobb", size=24, width=32, shading=None)
    base, vol = scene.transfer, scene.volume
    if kind == "label":
        labels = (vol.data > 0.5).long() + 1
        vol = Volume(vol.data, spacing=vol.spacing, origin=vol.origin, labels=labels)
    tf = {"1d": lambda: base,
          "levoy": lambda: T.TransferFunction2D([(0.5, 0.9, 0.7, 0.3, 0.8)], width=0.05),
          "label": lambda: T.LabelTransferFunction({1: (0.2, 0.3, 0.9, 0.05), 2: (0.9, 0.6, 0.2, 0.4)}),
          "curvature": lambda: T.CurvatureTransferFunction(base, scale=5.0),
          "fuzzy": lambda: T.FuzzyTransferFunction([(0.5, 0.1, (0.9, 0.7, 0.3, 0.6))]),
          "roi": lambda: T.RegionOfInterest(base, sphere=((0, 0, 0), 0.6), outside=0.1, falloff=0.1),
          "style": lambda: T.StyleTransferFunction(base, ranges=[(0.0, 0.5, "toon"), (0.5, 1.0, "metal")]),
          }[kind]()
    return scene.replace(volume=vol, transfer=tf)


# SSIM against the grid's reference, measured (default options) less a margin of about 0.02.
# Marschner–Lobb is the reconstruction test volume: the kernel and the slice-by-slice sampling of
# the rays differ from trilinear sampling at half-voxel steps (image-aligned slabs, which sample
# twice as densely, measure 0.988 for the 1-D TF). Levoy's narrow gradient-scaled band and the
# labels' hard edges differ most.
TF_KINDS = {"1d": 0.955, "levoy": 0.84, "label": 0.955, "curvature": 0.91, "fuzzy": 0.96, "roi": 0.97,
            "style": 0.93}   # measured 0.975, 0.865, 0.978, 0.933, 0.984, 0.991, 0.954


@pytest.mark.parametrize("kind", list(TF_KINDS))
def test_every_transfer_function_kind_renders_like_the_reference(kind):
    scene = _tf_scene(kind)
    ref = toolkit.render(scene, "reference", step=0.5, use_field=False)
    res = toolkit.render(scene, "splat")
    assert ssim(res.image, ref.image) >= TF_KINDS[kind]
    assert float(res.alpha.max()) > 0.1
    assert set(res.stats.stages) == set(make_plan(scene).stages) | {"footprint"}
    assert ("hessian" in res.stats.stages) == (kind == "curvature")
    assert ("gradient" in res.stats.stages) == (kind in ("curvature", "style", "levoy"))


def test_labels_are_classified_at_the_voxels():
    scene = _tf_scene("label")
    assert splat.classification(scene, splat.SplatOptions()) == "pre"
    with pytest.raises(ValueError, match="classification='pre'"):
        toolkit.render(scene, "splat", classification="post")
    # curvature can go either way: post splats κ1, κ2 taken at the voxels (measured 0.933 vs 0.809 pre)
    scene = _tf_scene("curvature")
    ref = toolkit.render(scene, "reference", step=0.5, use_field=False).image
    post = ssim(toolkit.render(scene, "splat").image, ref)
    pre = ssim(toolkit.render(scene, "splat", classification="pre").image, ref)
    assert post > pre > 0.78


# -- errors -----------------------------------------------------------------------------------------
@pytest.mark.parametrize("compositing", ["first_hit", "minip"])
def test_unsupported_operators_raise_naming_the_supported_ones(compositing):
    scene = toolkit.scenes.load("sphere", size=16, width=32, compositing=compositing)
    with pytest.raises(ValueError, match="alpha, mip, average, xray"):
        toolkit.render(scene, "splat")


@pytest.mark.parametrize("options, word", [
    (dict(kernel="box"), "kernel"), (dict(radius=0.1), "radius"), (dict(sigma=-1.0), "sigma"),
    (dict(sigma=3.0), "sigma"), (dict(table_resolution=2), "table_resolution"),
    (dict(classification="both"), "classification"), (dict(sheet_mode="diagonal"), "sheet_mode"),
    (dict(sheet_thickness=0.0), "sheet_thickness"), (dict(subsamples=0), "subsamples"),
    (dict(antialiasing="yes"), "antialiasing"), (dict(pixel_variance=-0.1), "pixel_variance"),
    (dict(rasterize="gpu"), "rasterize"), (dict(cull=1.5), "cull"), (dict(bogus=1), "supported options"),
])
def test_bad_options_raise(options, word):
    scene = toolkit.scenes.load("sphere", size=16, width=32)
    with pytest.raises(ValueError, match=word):
        toolkit.render(scene, "splat", **options)


def test_convolution_needs_a_shared_footprint():
    scene = toolkit.scenes.load("sphere", size=16, width=32, fov=30.0)
    with pytest.raises(ValueError, match="orthographic"):
        toolkit.render(scene, "splat", rasterize="convolve")


def test_registered_as_object_order():
    assert "splat" in toolkit.methods()
    spec = toolkit.methods.get("splat")
    assert spec.family == "object-order" and spec.options is splat.SplatOptions


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("shape", [(3, 50, 61, 13, 13), (2, 31, 30, 5, 7), (1, 181, 163, 121, 97)])
@pytest.mark.parametrize("stride", [1, 2, 3])
@pytest.mark.parametrize("route", [{"fft": True}, {"sparse": True}])
def test_fft_footprint_convolution_equals_the_direct_one(dtype, shape, stride, route):
    # the FFT route (large stamps, float64 canvases) against its exact twin, the direct conv2d: a
    # sparse canvas of large values under a stamp of small weights (a magnified view) is its hard case;
    # the sparse route (the shifted stamp added per non-zero cell) likewise
    from toolkit.methods.splat.raster import convolve_canvases

    p, hc, wc, kh, kw = shape
    g = torch.Generator().manual_seed(3)
    canvas = torch.zeros(p, hc, wc, dtype=dtype)
    spots = torch.randint(0, canvas.numel(), (max(canvas.numel() // 200, 4),), generator=g)
    canvas.view(-1)[spots] = torch.rand(spots.numel(), generator=g, dtype=dtype) * 1e3
    canvas[:, : hc // 3] = 0                                  # a band no footprint reaches
    kernel = torch.rand(kh, kw, generator=g, dtype=dtype)
    kernel /= kernel.sum()
    fast = convolve_canvases(canvas, kernel, stride, **route)
    exact = convolve_canvases(canvas, kernel, stride, fft=False)
    assert fast.shape == exact.shape and fast.dtype == exact.dtype
    assert float((fast - exact).abs().max()) <= (2e-6 if dtype == torch.float32 else 1e-12) * float(exact.abs().max())
    assert torch.equal(fast == 0, exact == 0)                 # untouched cells stay exactly 0



@pytest.mark.parametrize("stride", [1, 2])
def test_fft_convolution_in_bands_equals_the_direct_one(monkeypatch, stride):
    # canvases too large for one FFT go through in bands of output rows: same result
    from toolkit.methods.splat import raster

    g = torch.Generator().manual_seed(6)
    canvas = torch.zeros(2, 97, 61)
    spots = torch.randint(0, canvas.numel(), (300,), generator=g)
    canvas.view(-1)[spots] = torch.rand(300, generator=g) * 1e3
    canvas[:, 40:60] = 0
    kernel = torch.rand(11, 9, generator=g)
    kernel /= kernel.sum()
    exact = raster.convolve_canvases(canvas, kernel, stride, fft=False)
    whole = raster.convolve_canvases(canvas, kernel, stride, fft=True)
    monkeypatch.setattr(raster, "FFT_BAND_CELLS", 2 * 61 * 25)       # bands of a few output rows
    banded = raster.convolve_canvases(canvas, kernel, stride, fft=True)
    assert banded.shape == exact.shape
    assert float((banded - exact).abs().max()) <= 2e-6 * float(exact.abs().max())
    assert float((banded - whole).abs().max()) <= 2e-6 * float(exact.abs().max())
    assert torch.equal(banded == 0, exact == 0)

@pytest.mark.parametrize("stride", [1, 2])
def test_fft_convolution_in_groups_of_canvases_equals_one_batch(monkeypatch, stride):
    # many canvases (a shaded frame's 4 channels of several sheets) go through in groups: the same
    # outputs as one batch, and as the direct convolution
    from toolkit.methods.splat import raster

    g = torch.Generator().manual_seed(7)
    canvas = torch.zeros(7, 31, 29)
    spots = torch.randint(0, canvas.numel(), (400,), generator=g)
    canvas.view(-1)[spots] = torch.rand(400, generator=g)
    kernel = torch.rand(9, 7, generator=g)
    exact = raster.convolve_canvases(canvas, kernel, stride, fft=False)
    whole = raster.convolve_canvases(canvas, kernel, stride, fft=True)
    monkeypatch.setattr(raster, "FFT_BAND_CELLS", 2 * 31 * 29 + 5)  # groups of two canvases
    grouped = raster.convolve_canvases(canvas, kernel, stride, fft=True)
    assert grouped.shape == exact.shape
    assert float((grouped - whole).abs().max()) <= 1e-7 * float(exact.abs().max())
    assert float((grouped - exact).abs().max()) <= 2e-6 * float(exact.abs().max())
    assert torch.equal(grouped == 0, exact == 0)


def test_neighbourhood_range_equals_max_pooling():
    import torch.nn.functional as F
    from toolkit.methods.splat.voxels import _neighbourhood_range

    data = torch.randn(9, 14, 11, generator=torch.Generator().manual_seed(4))
    for reach in (1, 3):
        k = 2 * reach + 1
        hi = F.max_pool3d(data[None, None], k, stride=1, padding=reach)[0, 0]
        lo = -F.max_pool3d(-data[None, None], k, stride=1, padding=reach)[0, 0]
        assert torch.equal(_neighbourhood_range(data, reach)[0], lo)
        assert torch.equal(_neighbourhood_range(data, reach)[1], hi)


_REGION_CASES = [({}, {}, 1e-6), ({}, {"classification": "pre"}, 1e-6), ({"compositing": "mip"}, {}, 1e-6),
                 ({"compositing": "xray"}, {}, 1e-6), ({"compositing": "average"}, {}, 1e-6),
                 ({"shading": "phong"}, {}, 1e-6), ({"fov": 40}, {}, 1e-6),
                 ({"fov": 40}, {"classification": "pre"}, 1e-6), ({}, {"rasterize": "stamp"}, 1e-6),
                 ({}, {"fft": True}, 1e-6), ({}, {"classification": "pre", "fft": True}, 1e-6),
                 ({"shading": "phong"}, {"fft": True}, 1e-6),   # regions convolve one channel at a time
                 ({}, {"fft": "sparse"}, 1e-6), ({"shading": "phong"}, {"fft": "sparse"}, 1e-6),
                 # image-aligned: slabs composited in runs of another length (float32 log-space sums)
                 ({}, {"sheet_mode": "image_aligned"}, 3e-5),
                 ({"compositing": "mip"}, {"sheet_mode": "image_aligned"}, 1e-6)]


@pytest.mark.parametrize("change, options, tol", _REGION_CASES)
def test_a_frame_in_regions_equals_the_frame_at_once(monkeypatch, change, options, tol):
    # a large image is rendered region by region (each region splats the voxels whose footprints
    # touch it, its sheets composited into the finished image's pixels): forced here on a small one
    import importlib

    render_module = importlib.import_module("toolkit.methods.splat.render")
    raster = importlib.import_module("toolkit.methods.splat.raster")
    options, change = dict(options), dict(change)
    route = options.pop("fft", False)
    if route:      # the convolution's FFT route (its stamp spectrum cached per size) or its sparse one
        monkeypatch.setattr(raster, "FFT_TAPS", {torch.float32: 10, torch.float64: 10})
        monkeypatch.setattr(raster, "SPARSE_CELL_COST", 0.0 if route == "sparse" else math.inf)
        monkeypatch.setattr(raster, "SPARSE_OUTPUT_COST", 0.0 if route == "sparse" else math.inf)
    scene = toolkit.scenes.load("marschner_lobb", size=20, width=48)
    if "fov" in change:
        scene = scene.replace(camera=Camera.orbit(scene.volume, 30, 20, width=48, height=40, fov=change.pop("fov")))
    if change.pop("shading", None):
        scene = scene.replace(shading=toolkit.BlinnPhong())
    scene = scene.replace(**change)
    whole = toolkit.render(scene, "splat", **options)
    monkeypatch.setattr(render_module, "ONE_REGION_PIXELS", 0)
    monkeypatch.setattr(render_module, "REGION_PIXELS", 17 * 13)
    monkeypatch.setattr(render_module, "MIN_REGION_SIDE", 4)
    parts = toolkit.render(scene, "splat", **options)
    assert whole.stats.counters["regions"] == 1
    assert parts.stats.counters["regions"] > 9                     # 14-pixel squares (and the edges)
    assert float(whole.alpha.max()) > 0.2
    assert float((parts.image - whole.image).abs().max()) <= tol
    assert float((parts.alpha - whole.alpha).abs().max()) <= tol


@pytest.mark.parametrize("size, zoom, fov", [(20, 1.0, None), (8, 2.5, None), (20, 1.6, 40.0), (6, 1.0, None)])
def test_regions_binned_once_equal_the_all_voxel_test(monkeypatch, size, zoom, fov):
    # the voxels touching each region, binned once per band of regions, are the voxels (in their
    # order) of the all-voxels test of every region, including footprints that cross region
    # borders (wide ones, magnified) and the image edge (zoomed in: the volume exceeds the image)
    import importlib

    render_module = importlib.import_module("toolkit.methods.splat.render")
    frame_module = importlib.import_module("toolkit.methods.splat.frame")
    real = frame_module._Frame.touching_regions
    seen = []

    def every_voxel_tested(frame, idx, region):   # the definition: each voxel against the region
        if len(idx) == 0 or bool(frame.near[idx].any()):
            return idx
        r0, r1, c0, c1 = region
        _, (hx, hy), _ = frame.conic_for(idx, False)
        x, y = frame.geom.q[idx, 0], frame.geom.q[idx, 1]
        return idx[(x - hx - 3 < c1) & (x + hx + 3 > c0) & (y - hy - 3 < r1) & (y + hy + 3 > r0)]

    def checked(self, idx, regions):
        for region, part in real(self, idx, regions):
            assert torch.equal(part, every_voxel_tested(self, idx, region))
            seen.append((len(part), len(idx)))
            yield region, part

    monkeypatch.setattr(frame_module._Frame, "touching_regions", checked)
    monkeypatch.setattr(render_module, "ONE_REGION_PIXELS", 0)
    monkeypatch.setattr(render_module, "REGION_PIXELS", 17 * 13)
    monkeypatch.setattr(render_module, "MIN_REGION_SIDE", 4)
    scene = toolkit.scenes.load("marschner_lobb", size=size, width=48)
    scene = scene.replace(camera=Camera.orbit(scene.volume, 30, 20, width=48, height=40, zoom=zoom, fov=fov))
    toolkit.render(scene, "splat")
    assert len(seen) > 9
    if fov is None:   # orthographic: regions see proper subsets, some none, some several of them
        assert any(0 < n < total for n, total in seen)


def test_regions_tile_the_image_and_shrink_for_wide_footprints(monkeypatch):
    import importlib

    render_module = importlib.import_module("toolkit.methods.splat.render")
    scene = toolkit.scenes.load("gaussian_blob", size=12, width=40)
    monkeypatch.setattr(render_module, "ONE_REGION_PIXELS", 0)
    monkeypatch.setattr(render_module, "MIN_REGION_SIDE", 2)
    seen = []
    real = render_module._regions
    monkeypatch.setattr(render_module, "_regions", lambda frame: seen.append(real(frame)) or seen[-1])
    toolkit.render(scene, "splat")
    cover = torch.zeros(40, 40, dtype=torch.int64)
    for r0, r1, c0, c1 in seen[0]:
        cover[r0:r1, c0:c1] += 1
    assert torch.equal(cover, torch.ones_like(cover))            # every pixel once
    side = seen[0][0][1] - seen[0][0][0]
    # a canvas of REGION_CANVAS_CELLS half-pixel cells holds a region and the footprint's margins
    monkeypatch.setattr(render_module, "REGION_CANVAS_CELLS", (2 * side) ** 2)
    seen.clear()
    toolkit.render(scene, "splat")
    assert seen[0][0][1] - seen[0][0][0] < side


@pytest.mark.parametrize("slab", [None, 1])
@pytest.mark.parametrize("options", [{}, {"classification": "pre"}, {"sheet_mode": "image_aligned"},
                                     {"prefilter": False}])
def test_large_volume_gradients_one_component_at_a_time_equal_the_cached_grids(monkeypatch, options, slab):
    # above COEFFICIENT_CACHE_SAMPLES the voxels' gradients are taken one component of the grid at
    # a time (no cached (3, D, H, W) gradient and prefiltered copy beside the data): same values
    import importlib

    render_module = importlib.import_module("toolkit.methods.splat.render")
    scene = toolkit.scenes.load("marschner_lobb", size=20, width=40).replace(shading=toolkit.BlinnPhong())
    scene.volume.clear_cache()
    cached = toolkit.render(scene, "splat", **options)
    assert scene.volume.is_cached(("gradient", "central", scene.volume.data.dtype))
    scene.volume.clear_cache()
    monkeypatch.setattr(render_module, "COEFFICIENT_CACHE_SAMPLES", 0)
    if slab is not None:   # slabs of one slice across the sheet axis (within-slice prefilters, no prefilter)
        monkeypatch.setattr(importlib.import_module("toolkit.methods.splat.voxels"), "_GRADIENT_SLAB_SAMPLES", slab)
    parts = toolkit.render(scene, "splat", **options)
    assert not scene.volume.is_cached(("gradient", "central", scene.volume.data.dtype))
    assert torch.equal(parts.image, cached.image)
    assert torch.equal(parts.alpha, cached.alpha)


# -- the tensor-product B-spline kernel (interpolating splats) ----------------------------------------

def _smooth_volume(n=16):
    z, y, x = torch.meshgrid(*[torch.arange(n, dtype=torch.float32)] * 3, indexing="ij")
    return Volume(0.5 + 0.3 * torch.sin(x * 0.35 + 0.2 * y) * torch.cos(0.3 * z + 0.1 * x))


def _smooth_scene(compositing, shaded, n=16, width=32, azimuth=35.0, elevation=25.0):
    vol = _smooth_volume(n)
    base = toolkit.scenes.load("marschner_lobb", size=n, width=width)
    return base.replace(volume=vol, camera=Camera.orbit(vol, azimuth, elevation, width=width, height=width),
                        compositing=compositing, shading=base.shading if shaded else None)


@pytest.mark.parametrize("operator", ["xray", "alpha"])
def test_tensor_bspline_splat_equals_the_interpolating_bspline_ray_caster(operator):
    # the splatted field is the interpolating cubic B-spline (filter="cubic_bspline_interp", its own
    # derivative for shading), sampled on planes m per slice: with m = 8 against the ray caster at
    # step 0.05 only the sampling differs. Measured (oblique view, 16³ -> 32²): xray max error 1.0e-5
    # (radial default 5.7e-4); shaded alpha max 0.022, SSIM 0.99976 (radial 0.157, SSIM 0.969)
    op = toolkit.compositing.XRay(scale=0.05) if operator == "xray" else toolkit.compositing.Alpha()
    scene = _smooth_scene(op, shaded=operator == "alpha")
    ray = toolkit.render(scene, "raycast", filter="cubic_bspline_interp", step=0.05, gradient="filter")
    tensor = toolkit.render(scene, "splat", kernel="tensor_bspline", subsamples=8)
    radial = toolkit.render(scene, "splat")
    err, err_radial = (float((r.image - ray.image).abs().max()) for r in (tensor, radial))
    if operator == "xray":
        assert err < 3e-5 and err_radial > 10 * err
    else:
        assert err < 0.05 and err_radial > 3 * err
        assert ssim(tensor.image, ray.image) > 0.999 > ssim(radial.image, ray.image)


def test_tensor_bspline_splat_reproduces_the_samples_face_on():
    # rays parallel to the sheet axis through a volume constant along it: each ray's x-ray integral
    # is the length times the 2-D interpolating spline where the ray crosses, which at a pixel over a
    # grid line pair equals the sample there (the prefilter interpolates); average gives the sample
    n = 9
    slice_ = torch.rand(n, n, generator=torch.Generator().manual_seed(3))
    vol = Volume(slice_[None].expand(n, n, n).contiguous())
    # orthographic view along -z whose pixel centres sit on the grid's (x, y) lines: one pixel per voxel
    cam = Camera.look_at((4.0, 4.0, 20.0), (4.0, 4.0, 4.0), (0.0, 1.0, 0.0), width=n, height=n, fov=None,
                         view_height=float(n))
    tf = toolkit.scenes.load("marschner_lobb", size=8, width=8).transfer
    scene = Scene(vol, tf, cam, compositing=toolkit.compositing.XRay(scale=1e-3))
    res = toolkit.render(scene, "splat", kernel="tensor_bspline")
    integral = -torch.log1p(-res.alpha.to(torch.float64)) / 1e-3
    expected = slice_.flip(0).to(torch.float64) * (n - 1)   # image row 0 is the top (largest y)
    assert float((integral - expected).abs().max()) < 1e-4 * (n - 1)


def test_tensor_bspline_footprint_of_one_voxel_is_the_kernels_line_integral():
    # one sample of 1 and no prefilter: the splat's x-ray is the tensor-product kernel
    # B3(x)B3(y)B3(z) integrated along each pixel's (oblique) ray, against a dense quadrature
    n = 11
    data = torch.zeros(n, n, n, dtype=torch.float64)
    data[5, 5, 5] = 1.0
    vol = Volume(data)
    cam = Camera.orbit(vol, 30.0, 20.0, width=24, height=24)
    scene = Scene(vol, toolkit.scenes.load("marschner_lobb", size=8, width=8).transfer, cam,
                  compositing=toolkit.compositing.XRay(scale=1e-3))
    res = toolkit.render(scene, "splat", kernel="tensor_bspline", prefilter=False, subsamples=16, cull=0.0)
    got = -torch.log1p(-res.alpha) / 1e-3
    from toolkit.methods.splat.bspline import b3
    origins, dirs = cam.rays(dtype=torch.float64)
    t0, t1 = ray_box(origins.reshape(-1, 3), dirs.reshape(-1, 3), *vol.bounds)
    t = torch.linspace(0, 1, 4001, dtype=torch.float64)
    seg = t0.clamp_min(0)[:, None] + (t1 - t0).clamp_min(0)[:, None] * t[None]
    p = origins.reshape(-1, 1, 3) + seg[..., None] * dirs.reshape(-1, 1, 3) - 5.0
    k = b3(p[..., 0]) * b3(p[..., 1]) * b3(p[..., 2])
    want = torch.trapezoid(k, seg, dim=1).reshape(24, 24)
    assert float(want.max()) > 0.3
    assert float((got - want).abs().max()) < 2e-3 * float(want.max())


@pytest.mark.parametrize("options, word", [
    ({"radius": 1.5}, "radius"), ({"classification": "pre"}, "classification"),
    ({"sheet_mode": "image_aligned"}, "sheet_mode"), ({"sheet_thickness": 2.0}, "sheet_thickness"),
    ({"rasterize": "convolve"}, "rasterize")])
def test_tensor_bspline_refuses_options_it_cannot_honour(options, word):
    scene = toolkit.scenes.load("sphere", size=8, width=8)
    with pytest.raises(ValueError, match=word):
        toolkit.render(scene, "splat", kernel="tensor_bspline", **options)


def test_tensor_bspline_refuses_scenes_it_cannot_render():
    scene = toolkit.scenes.load("sphere", size=8, width=8)
    big = scene.replace(camera=Camera.orbit(scene.volume, width=1100, height=1000))
    with pytest.raises(ValueError, match="tensor_bspline.*pixels"):
        toolkit.render(big, "splat", kernel="tensor_bspline")
    c = scene.volume.center.tolist()
    inside = scene.replace(camera=Camera.look_at(c, (c[0], c[1], c[2] - 1.0), (0.0, 1.0, 0.0),
                                                 width=8, height=8, fov=60.0))
    with pytest.raises(ValueError, match="perspective eye"):
        toolkit.render(inside, "splat", kernel="tensor_bspline")


@pytest.mark.parametrize("fov", [None, 30.0])
@pytest.mark.parametrize("operator", ["alpha", "mip", "average"])
def test_tensor_bspline_renders_smooth_scenes(fov, operator):
    scene = toolkit.scenes.load("gaussian_blob", size=20, width=32)
    scene = scene.replace(camera=Camera.orbit(scene.volume, 25.0, 15.0, width=32, height=32, fov=fov),
                          compositing=toolkit.compositing.as_compositing(operator))
    ref = toolkit.render(scene, "reference")
    res = toolkit.render(scene, "splat", kernel="tensor_bspline")
    assert torch.isfinite(res.image).all()
    assert ssim(res.image, ref.image) > 0.99


# -- the fast paths against their plain twins ------------------------------------------------------
def test_lattice_projection_equals_projecting_world_points():
    """The orthographic camera's index-affine projection gives the centres and depths that
    projecting each voxel's world point does (anisotropic spacing, an origin, an oblique view)."""
    from toolkit.methods.splat.ewa import LatticeProjection, _ray_space
    vol = Volume(torch.rand(5, 7, 9), spacing=(0.7, 1.3, 2.1), origin=(-3.0, 1.5, 0.25))
    cam = Camera.orbit(vol, 37, -23, width=40, height=30)
    ijk = torch.cartesian_prod(torch.arange(5), torch.arange(7), torch.arange(9))
    world = torch.tensor(vol.origin, dtype=torch.float64) + ijk.flip(1).double() * torch.tensor(vol.spacing, dtype=torch.float64)
    q, z, _, _ = _ray_space(cam, world)
    lat = LatticeProjection(cam, vol.origin, vol.spacing)
    assert float((lat.centres(ijk) - q).abs().max()) < 1e-9
    assert float((lat.depths(ijk) - z).abs().max()) < 1e-9


@pytest.mark.parametrize("shaded", [False, True])
def test_grouped_sorted_canvases_and_cropped_runs_equal_the_plain_route(monkeypatch, shaded):
    """Sheets splatted in groups onto canvases cut to their voxels (sorted by sheet) and runs of
    sheets composited over their non-zero rectangle give the image of one group per chunk in the
    voxels' order composited over the whole window."""
    import importlib
    raster = importlib.import_module("toolkit.methods.splat.raster")
    splat_render = importlib.import_module("toolkit.methods.splat.render")
    scene = toolkit.scenes.load("marschner_lobb", size=20, width=40)
    scene = scene.replace(shading=toolkit.BlinnPhong() if shaded else None)
    monkeypatch.setattr(raster, "SMALL_CANVAS_CELLS", 0)          # always grouped, sorted, cut
    monkeypatch.setattr(splat_render, "_RECT_SHARE", 1.0)         # always the non-zero rectangle
    fast = toolkit.render(scene, "splat")
    monkeypatch.setattr(raster, "SMALL_CANVAS_CELLS", 1 << 62)    # one group in the voxels' order
    monkeypatch.setattr(splat_render, "_RECT_SHARE", -1.0)        # the whole window
    plain = toolkit.render(scene, "splat")
    assert float((fast.image - plain.image).abs().max()) < 1e-6
    assert float((fast.alpha - plain.alpha).abs().max()) < 1e-6
    assert float(plain.alpha.max()) > 0.1
