"""Splatting (method="splat"): footprint tables, EWA footprint geometry, sheet compositing.

Oracles: the footprint table's integral, a brute-force line integral of one voxel's kernel along
every pixel ray (the slow twin of the footprint path), the Gaussian blob's closed-form X-ray, the
Beer–Lambert law in a homogeneous cube, and the ray caster. Volumes ≤ 48³, images ≤ 128².
"""
from __future__ import annotations

import math

import pytest
import torch

import toolkit
from toolkit import Camera, LabelTransferFunction, Scene, TransferFunction1D, TransferFunction2D, Volume
from toolkit import footprint as fp
from toolkit.camera import ray_box
from toolkit.methods import splat
from toolkit.metrics import mean_abs_diff, ssim
from toolkit.plan import plan as make_plan
from toolkit.scenes import gaussian_blob_field


# -- helpers ----------------------------------------------------------------------------------------
def single_voxel(*, spacing=(1.0, 1.0, 1.0), n=9, at=None, value=0.05, camera=None, **orbit):
    """An X-ray scene of one non-zero voxel ``data[i, j, k]`` (the centre of an ``n³`` grid unless
    ``at``), seen by ``camera`` or an orbit camera (``orbit`` options), and the voxel's position."""
    data = torch.zeros(n, n, n, dtype=torch.float64)
    i, j, k = at if at is not None else (n // 2,) * 3
    data[i, j, k] = value
    vol = Volume(data, spacing=spacing)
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


def brute_force_line_integral(scene, world, kernel="gaussian", radius=2.0, sigma=0.6, samples=801):
    """Slow twin: the line integral of one voxel's kernel ``value·k(|S⁻¹(x - x_v)|)`` along every
    pixel ray, by dense sampling (no projection, no affine approximation, no table)."""
    vol, cam = scene.volume, scene.camera
    table = fp.build_table(kernel, radius, sigma, 64)
    profile = fp.kernel_profile(kernel, radius, sigma)
    origins, dirs = cam.rays(dtype=torch.float64)
    sp = torch.tensor(vol.spacing, dtype=torch.float64)
    reach = radius * float(sp.max())
    tc = ((world - origins) * dirs).sum(-1)                                   # closest approach
    t = tc[..., None] + torch.linspace(-reach, reach, samples, dtype=torch.float64)
    pts = origins[..., None, :] + t[..., None] * dirs[..., None, :]
    rho = torch.linalg.vector_norm((pts - world) / sp, dim=-1)
    vals = profile(rho) / table.kernel_integral
    value = float(vol.data.max())
    return value * torch.trapezoid(vals, t, dim=-1)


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


@pytest.fixture(scope="module")
def refs():
    """Ray-cast references at 128² (step 0.25), shared by the SSIM tests."""
    out = {}
    for name in ("gaussian_blob", "nested_shells"):
        for fov in (None, 30.0):
            scene = toolkit.scenes.load(name, size=48, width=128, fov=fov)
            out[name, fov] = (scene, toolkit.render(scene, "raycast", step=0.25).image)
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
        scene, world = single_voxel(fov=50.0, at=(1, 7, 2), width=40, height=40)
    splatted = line_integral_image(scene, rasterize="stamp", antialiasing=False, table_resolution=256)
    exact = brute_force_line_integral(scene, world)
    peak = float(exact.max())
    assert float((splatted - exact).abs().max()) < 0.02 * peak
    c1, m1 = moments(splatted)
    c2, m2 = moments(exact)
    assert torch.allclose(c1, c2, atol=0.05)
    assert torch.allclose(m1, m2, rtol=0.02, atol=0.02 * float(m2.diagonal().max()))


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
    # the voxel at world (8, 8, 4) seen from (4, 4, 12) looking at the grid's centre: 35° off axis
    camera = Camera.look_at((4.0, 4.0, 12.0), (4.0, 4.0, 4.0), width=96, height=96, fov=75.0)
    scene, world = single_voxel(at=(4, 8, 8), camera=camera)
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


# -- closed forms -----------------------------------------------------------------------------------
@pytest.mark.parametrize("fov", [None, 35.0])
def test_xray_of_a_gaussian_blob_matches_the_closed_form(fov):
    """Line integral σ√(2π)·exp(-b²/(2σ²)) at distance b from the centre (σ = 0.25, world units).

    The EWA low-pass widens the projected blob by the pixel variance v (carried to world units at
    the blob's depth): σ_e² = σ² + v/f², amplitude σ√(2π)·σ²/σ_e² (mass kept). Tolerances: 0.2 % of
    the peak with the low-pass accounted for, 0.5 % against the plain closed form without it.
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

    def closed_form(extra_variance):
        s2 = sigma ** 2 + extra_variance
        return peak * sigma ** 2 / s2 * torch.exp(-b2 / (2 * s2))

    def integral(**options):
        res = toolkit.render(scene, "splat", **options)
        return -torch.log1p(-res.alpha.to(torch.float64))

    low_pass = 0.25 * world_per_pixel ** 2                                   # pixel_variance = 1/4 px²
    assert float((integral() - closed_form(low_pass)).abs().max()) < 0.002 * peak
    assert float((integral(antialiasing=False) - closed_form(0.0)).abs().max()) < 0.005 * peak
    # without prefiltering, the kernel also blurs the blob, by its own variance (voxel units²)
    kernel = fp.footprint_table("gaussian", 2.0, 0.6, 64)[0].variance * (2.0 / 47) ** 2
    blurred = integral(prefilter=False)
    assert float((blurred - closed_form(low_pass + kernel)).abs().max()) < 0.002 * peak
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
    return [(scene, toolkit.render(scene, "raycast", step=0.25).alpha.double())
            for scene in (_cube_scene(az, el, fov) for az, el, fov in views)]


@pytest.mark.parametrize("classification", ["pre", "post"])
@pytest.mark.parametrize("sheet_mode", ["axis_aligned", "image_aligned"])
def test_homogeneous_region_obeys_beer_lambert_like_the_ray_caster(cube_refs, classification, sheet_mode):
    a = 0.05
    # face on: 16 voxels of opacity a per voxel spacing -> 1 - (1 - a)^16 through the middle
    scene = _cube_scene(0.0, 0.0, a=a)
    res = toolkit.render(scene, "splat", classification=classification, sheet_mode=sheet_mode)
    middle = res.alpha[20:28, 20:28].double()
    assert torch.allclose(middle, torch.full_like(middle, 1 - (1 - a) ** 16), atol=4e-3)
    # any view: the ray caster's optical depth where rays cross the cube's interior
    for scene, ref in cube_refs:
        res = toolkit.render(scene, "splat", classification=classification, sheet_mode=sheet_mode).alpha.double()
        # rays through the cube's faces at least 3 voxels from its edges (at edges the kernel's
        # and the trilinear filter's ramps differ in shape, not in Beer-Lambert behaviour)
        inner = _face_rays(scene, 0.35, 1.95, margin=0.3)
        assert int(inner.sum()) > 20
        assert float((res - ref)[inner].abs().max()) < 0.01


# -- against the ray caster -------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["gaussian_blob", "nested_shells"])
@pytest.mark.parametrize("fov", [None, 30.0])
def test_splat_agrees_with_raycast(refs, name, fov):
    scene, ref = refs[name, fov]
    res = toolkit.render(scene, "splat")
    assert ssim(res.image, ref) >= 0.95
    assert res.stats.counters["voxels_splatted"] > 0


def test_image_aligned_and_pre_classified_splats_agree_with_raycast(refs):
    scene, ref = refs["nested_shells", None]
    assert ssim(toolkit.render(scene, "splat", sheet_mode="image_aligned").image, ref) >= 0.97
    for fov in (None, 30.0):
        scene, ref = refs["gaussian_blob", fov]
        assert ssim(toolkit.render(scene, "splat", classification="pre").image, ref) >= 0.99
    # perspective image-aligned slabs go through per-voxel footprint slices (slow): a smaller frame
    scene = toolkit.scenes.load("nested_shells", size=32, width=64, fov=30.0)
    ref = toolkit.render(scene, "raycast", step=0.25).image
    assert ssim(toolkit.render(scene, "splat", sheet_mode="image_aligned").image, ref) >= 0.95


@pytest.mark.parametrize("compositing", ["mip", "average", "xray"])
def test_profile_operators_agree_with_raycast(compositing):
    for name in ("gaussian_blob", "nested_shells"):
        scene = toolkit.scenes.load(name, size=48, width=96, compositing=compositing)
        ref = toolkit.render(scene, "raycast", step=0.25)
        res = toolkit.render(scene, "splat")
        assert ssim(res.image, ref.image) >= 0.95, name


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
        # (measured: post 0.0006 vs 0.0061, pre 0.0009 vs 0.0015)
        assert 1.2 * change["image_aligned"] < change["axis_aligned"], (classification, change)


# -- antialiasing -----------------------------------------------------------------------------------
def test_antialiasing_keeps_subpixel_footprints_from_aliasing():
    # stripes of period 4 voxels, seen face on at 0.3 px per voxel: 1.2 px per period, beyond the
    # pixel Nyquist limit. Point-sampled footprints alias into a beat; the EWA low-pass removes it.
    n = 48
    k = torch.arange(n, dtype=torch.float32)
    vol = Volume((1 + 0.8 * torch.cos(2 * math.pi * k / 4)).expand(n, n, n).contiguous())
    tf = TransferFunction1D([(0.0, 0, 0, 0, 0), (2.0, 1, 1, 1, 1)])
    cam = Camera.orbit(vol, 0.0, 0.0, width=24, height=24)
    scale = 0.002
    scene = Scene(volume=vol, transfer=tf, camera=cam, compositing=toolkit.XRay(scale=scale))
    mean_grey = 1 - math.exp(-scale * (n - 1))                 # the stripes' mean line integral
    middle = (slice(8, 16), slice(8, 16))
    for rasterize in ("convolve", "stamp"):
        aa = toolkit.render(scene, "splat", rasterize=rasterize).alpha[middle].double()
        raw = toolkit.render(scene, "splat", rasterize=rasterize, antialiasing=False).alpha[middle].double()
        assert float(raw.std()) > 0.01                          # aliasing: a beat of ~6 px
        assert float(aa.std()) < 0.1 * float(raw.std())
        assert float(aa.mean()) == pytest.approx(mean_grey, abs=2e-3)
    # one voxel whose footprint is a fifth of a pixel keeps its whole mass only with the low-pass
    scene, _ = single_voxel(n=33, width=12, height=12)
    f = scene.camera.height / (2 * scene.camera.half_height)
    assert f * 1.0 < 0.25
    assert float(line_integral_image(scene, rasterize="stamp").sum()) / f ** 2 == pytest.approx(0.05, rel=1e-5)
    lost = float(line_integral_image(scene, rasterize="stamp", antialiasing=False).sum()) / f ** 2
    assert abs(lost / 0.05 - 1) > 0.1


# -- what is splatted and what ran ------------------------------------------------------------------
def test_zero_opacity_voxels_are_never_splatted_and_stages_are_reported():
    scene = toolkit.scenes.load("nested_shells", size=32, width=48)
    alpha = scene.transfer.classify(scene.volume.data.double())[..., 3]
    visible = int((alpha > 0).sum())
    pre = toolkit.render(scene, "splat", classification="pre")
    assert pre.stats.counters["voxels_splatted"] == visible < scene.volume.data.numel()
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
    mip = toolkit.render(scene.replace(compositing="mip"), "splat")
    assert mip.stats.stages == ["footprint"]


def test_transfer_function_kinds():
    scene = toolkit.scenes.load("sphere", size=24, width=48)
    tf2 = TransferFunction2D([(0.5, 1.0, 0.5, 0.2, 0.8)], width=0.1)
    for classification in ("pre", "post"):
        res = toolkit.render(scene.replace(transfer=tf2), "splat", classification=classification)
        assert "gradient" in res.stats.stages and float(res.alpha.max()) > 0.1
    labels = (scene.volume.data > 0.5).long()
    vol = Volume(scene.volume.data, scene.volume.spacing, scene.volume.origin, labels=labels)
    labelled = scene.replace(volume=vol, transfer=LabelTransferFunction({1: (1.0, 0.0, 0.0, 0.3)}))
    res = toolkit.render(labelled, "splat")                                  # labels: pre-classified
    ref = toolkit.render(labelled, "raycast", step=0.25)
    assert ssim(res.image, ref.image) > 0.95
    with pytest.raises(ValueError, match="classification='pre'"):
        toolkit.render(labelled, "splat", classification="post")


def test_transfer_function_zoo_renders_like_the_ray_caster():
    # every TF kind the ray caster renders with alpha compositing: position, eye normals and the
    # value through post-classification; curvature is classified at the voxels (pre)
    from toolkit import transfer as T
    scene = toolkit.scenes.load("sphere", size=24, width=48)
    base = scene.transfer
    zoo = {
        "fuzzy": T.FuzzyTransferFunction([(0.5, 0.3, (1, 0.5, 0.2, 0.3)), (0.9, 0.2, (0.2, 0.5, 1.0, 0.2))]),
        "roi": T.RegionOfInterest(base, box=((-1, -1, -1), (0.2, 1, 1)), outside=0.1, falloff=0.1),
        "style": T.StyleTransferFunction(T.TransferFunction1D([(0, 0, 0, 0, 0), (1, 1, 1, 1, 0.2)]),
                                         ranges=[(0.0, 0.5, "toon")], default="metal"),
        "curvature": T.CurvatureTransferFunction(base),
    }
    for name, tf in zoo.items():
        s2 = scene.replace(transfer=tf)
        ref = toolkit.render(s2, "raycast", step=0.25)
        res = toolkit.render(s2, "splat")
        assert ssim(res.image, ref.image) > 0.95, name
        assert set(make_plan(s2).stages) | {"footprint"} == set(res.stats.stages), name
    with pytest.raises(ValueError, match="curvature"):
        toolkit.render(scene.replace(transfer=zoo["curvature"]), "splat", classification="post")


def test_sheets_follow_the_major_axis_in_index_space():
    # 8x thicker z slices: a view 35° off z crosses x slices most often per unit length
    vol = Volume(torch.zeros(3, 24, 24), spacing=(1.0, 1.0, 8.0))
    cam = Camera.orbit(vol, 30.0, 20.0, width=16, height=16)
    assert splat.major_axis(cam, vol) == (0, False)
    iso = Volume(torch.zeros(24, 24, 24))
    assert splat.major_axis(Camera.orbit(iso, 30.0, 20.0, width=16, height=16), iso) == (2, False)
    assert splat.major_axis(Camera.orbit(iso, 60.0, 20.0, width=16, height=16), iso) == (0, False)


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


def test_every_kernel_renders_smooth_scenes():
    for fov, mode in ((None, "axis_aligned"), (None, "image_aligned"), (30.0, "axis_aligned")):
        scene = toolkit.scenes.load("gaussian_blob", size=24, width=48, fov=fov)
        ref = toolkit.render(scene, "raycast", step=0.25)
        for kernel in fp.KERNELS:
            res = toolkit.render(scene, "splat", kernel=kernel, sheet_mode=mode)
            assert ssim(res.image, ref.image) > 0.99, (kernel, fov, mode)
