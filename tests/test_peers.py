"""toolkit.peers: VTK's ray casters on the same scene agree with ours (small volumes and images)."""
from __future__ import annotations

import pytest
import torch

import toolkit
from toolkit import peers
from toolkit.metrics import ssim
from toolkit.scenes import cube_volume

pytest.importorskip("pyvista")


@pytest.fixture(scope="module")
def blob_scene():
    return toolkit.scenes.load("gaussian_blob", size=32, width=64)


@pytest.fixture(scope="module", autouse=True)
def vtk_can_render():
    """Skip the module where VTK cannot open an off-screen window (no EGL/OSMesa)."""
    tiny = toolkit.scenes.load("gaussian_blob", size=8, width=8)
    try:
        peers.render_vtk(tiny)
    except RuntimeError as exc:
        pytest.skip(f"VTK cannot render off screen here: {exc}")


def offset_blob_scene(*, fov=None, width=64, height=48) -> toolkit.Scene:
    """A blob displaced toward +x and +y, seen from +z with +y up: it must appear top right."""
    centre = torch.tensor([0.5, 0.4, 0.0], dtype=torch.float64)

    def field(p):
        return torch.exp(-((p - centre.to(p.dtype)) ** 2).sum(-1) / (2 * 0.15 ** 2))

    vol = cube_volume(field, 32, "offset_blob")
    tf = toolkit.TransferFunction1D([(0.0, 1.0, 1.0, 1.0, 0.0), (1.0, 1.0, 1.0, 1.0, 0.3)])
    cam = toolkit.Camera.look_at((0.0, 0.0, 4.0), (0.0, 0.0, 0.0), width=width, height=height,
                                 fov=fov, view_height=3.0)
    return toolkit.Scene(volume=vol, transfer=tf, camera=cam)


def centroid(image: torch.Tensor) -> tuple[float, float]:
    """Brightness-weighted (row, col) centre of an ``(H, W, 3)`` image."""
    w = image.to(torch.float64).mean(-1)
    rows = torch.arange(w.shape[0], dtype=torch.float64)[:, None]
    cols = torch.arange(w.shape[1], dtype=torch.float64)[None, :]
    return float((w * rows).sum() / w.sum()), float((w * cols).sum() / w.sum())


def test_alpha_matches_our_raycaster(blob_scene):
    ours = toolkit.render(blob_scene, "raycast", step=0.5)
    theirs = peers.render_vtk(blob_scene, sample_distance=0.5)
    score = ssim(ours.image, theirs.image)
    print(f"gaussian_blob 32^3 -> 64^2, alpha: SSIM(raycast, VTK fixed point) = {score:.4f}")
    assert score >= 0.9
    assert float((ours.alpha - theirs.alpha).abs().mean()) < 0.02


def test_result_is_a_render_result_and_not_blank(blob_scene):
    res = peers.render_vtk(blob_scene)
    assert isinstance(res, toolkit.RenderResult)
    assert res.image.shape == (64, 64, 3) and res.alpha.shape == (64, 64)
    assert res.image.dtype == torch.float32 and res.alpha.dtype == torch.float32
    assert 0.0 <= float(res.image.min()) and float(res.image.max()) <= 1.0
    assert float(res.image.max()) > 0.2          # something was drawn
    assert float(res.alpha.max()) > 0.3
    assert float(res.alpha[0, 0]) == 0.0          # the corner misses the volume
    assert res.stats.method == "vtk_fixed_point"
    assert res.stats.options == {"mapper": "fixed_point", "sample_distance": 0.5}
    assert res.stats.samples == 0
    assert res.stats.threads >= 1
    assert res.stats.seconds >= 0.0 and res.stats.precompute_seconds >= 0.0


@pytest.mark.parametrize("fov", [None, 40.0])
def test_orientation_matches(fov):
    scene = offset_blob_scene(fov=fov)
    ours = toolkit.render(scene, "raycast", step=0.5)
    theirs = peers.render_vtk(scene)
    h, w = 48, 64
    for img in (ours.image, theirs.image):
        r, c = centroid(img)
        assert r < h / 2 and c > w / 2, "the +x +y blob must be in the top-right quadrant"
        quadrant = img[: h // 2, w // 2:].sum()
        assert quadrant > 0.8 * img.sum()
    (r0, c0), (r1, c1) = centroid(ours.image), centroid(theirs.image)
    # the fixed-point mapper's display stretch moves a corner feature by a fraction of a pixel
    assert abs(r0 - r1) < 0.5 and abs(c0 - c1) < 0.5


def test_ray_image_readback_has_no_display_shift():
    scene = offset_blob_scene()
    ours = toolkit.render(scene, "raycast", step=0.5)
    theirs = peers.render_vtk(scene, readback="ray_image")
    (r0, c0), (r1, c1) = centroid(ours.image), centroid(theirs.image)
    assert abs(r0 - r1) < 0.05 and abs(c0 - c1) < 0.05
    assert ssim(ours.image, theirs.image) > 0.99
    assert float((ours.alpha - theirs.alpha).abs().max()) < 0.02


def test_mip_blend(blob_scene):
    scene = blob_scene.replace(compositing="mip")
    ours = toolkit.render(scene, "raycast", step=0.5)
    theirs = peers.render_vtk(scene)
    score = ssim(ours.image, theirs.image)
    print(f"gaussian_blob 32^3 -> 64^2, mip: SSIM = {score:.4f}")
    assert score >= 0.9
    # MIP of the blob: the peak value 1 maps to the TF's top opacity 0.15 (no step correction)
    assert float(theirs.alpha.max()) == pytest.approx(float(ours.alpha.max()), abs=0.01)


def test_minip_blend_and_background(blob_scene):
    scene = blob_scene.replace(compositing="minip", background=(0.2, 0.3, 0.4))
    ours = toolkit.render(scene, "raycast", step=0.5)
    theirs = peers.render_vtk(scene)
    assert ssim(ours.image, theirs.image) >= 0.9
    corner = theirs.image[0, 0]
    assert torch.allclose(corner, torch.tensor([0.2, 0.3, 0.4]), atol=1 / 255)


def test_shaded_sphere_matches():
    scene = toolkit.scenes.load("sphere", size=32, width=64, shading=toolkit.BlinnPhong())
    ours = toolkit.render(scene, "raycast", step=0.5)
    theirs = peers.render_vtk(scene)
    score = ssim(ours.image, theirs.image)
    print(f"sphere 32^3 -> 64^2, Blinn-Phong: SSIM = {score:.4f}")
    assert score >= 0.9


def test_threads_option_sets_and_restores_vtk_threads(blob_scene):
    from vtkmodules.vtkCommonCore import vtkMultiThreader

    before = vtkMultiThreader.GetGlobalMaximumNumberOfThreads()
    res = peers.render_vtk(blob_scene, threads=1)
    assert res.stats.threads == 1
    assert vtkMultiThreader.GetGlobalMaximumNumberOfThreads() == before
    with pytest.raises(ValueError, match="threads"):
        peers.render_vtk(blob_scene, threads=0)


@pytest.mark.parametrize("op", ["xray", "first_hit"])
def test_unsupported_operator_raises(blob_scene, op):
    with pytest.raises(ValueError, match="alpha, mip, minip, average"):
        peers.render_vtk(blob_scene.replace(compositing=op))


def test_other_bad_arguments_raise(blob_scene):
    with pytest.raises(ValueError, match="fixed_point, gpu, smart"):
        peers.render_vtk(blob_scene, mapper="opengl")
    with pytest.raises(ValueError, match="mapper='gpu'"):
        peers.render_vtk(blob_scene.replace(compositing="average"))
    with pytest.raises(ValueError, match="sample_distance"):
        peers.render_vtk(blob_scene, sample_distance=0.0)
    with pytest.raises(ValueError, match="readback"):
        peers.render_vtk(blob_scene, readback="front")
    with pytest.raises(ValueError, match="fixed_point"):
        peers.render_vtk(blob_scene, mapper="gpu", readback="ray_image")
    tf2 = toolkit.TransferFunction2D([(0.5, 1.0, 1.0, 1.0, 0.5)])
    with pytest.raises(ValueError, match="TransferFunction1D"):
        peers.render_vtk(blob_scene.replace(transfer=tf2))
    with pytest.raises(ValueError, match="Scene"):
        peers.render_vtk("not a scene")


def test_gpu_mapper_average_blend(blob_scene):
    scene = blob_scene.replace(compositing="average")
    try:
        theirs = peers.render_vtk(scene, mapper="gpu")
    except RuntimeError as exc:
        pytest.skip(f"no GPU volume mapper here: {exc}")
    ours = toolkit.render(scene, "raycast", step=0.5)
    assert theirs.stats.method == "vtk_gpu"
    assert ssim(ours.image, theirs.image) >= 0.9
    assert float((ours.alpha - theirs.alpha).abs().mean()) < 0.02
