"""The same scene rendered by VTK's volume ray casters, off screen, matched setting by setting.

:func:`render_vtk` is the outside reference the benchmarks compare against: it hands VTK exactly
what the scene says (grid, spacing and origin; the TF's points; the camera; the operator; the
shading; the background; the step) and returns a :class:`~toolkit.RenderResult` like ``render``.

What is matched, and how:

- **Camera**: orthographic -> parallel projection with parallel scale ``view_height / 2``;
  perspective -> view angle ``fov`` (vertical); the same eye, view direction and up, the same
  image size. VTK maps the viewport to NDC edge to edge, so its pixel centres are ours. The
  clipping range is set from the volume's box so nothing is clipped; for orthographic cameras the
  near plane is put on our sample lattice (see below).
- **Volume**: the grid as VTK image data (:func:`toolkit.io.to_pyvista`), trilinear interpolation,
  no automatic sample-distance adjustment, sample distance ``sample_distance * min(spacing)``
  world units (our ``step``), image sample distance 1 (one ray per pixel).
- **Transfer function**: a ``vtkColorTransferFunction`` and ``vtkPiecewiseFunction`` through
  exactly the TF's points, clamped outside, ``ScalarOpacityUnitDistance = tf.unit_distance(vol)``.
- **Compositing**: alpha -> composite, mip -> maximum, minip -> minimum, average -> average
  intensity (the GPU mapper only; VTK's fixed-point caster has no average mode). VTK's average
  mode shows the ray's mean scalar, normalized over the data range, as an opaque grey without the
  TF; we read that mean back and map it through the TF as our ``Average`` does (8-bit mean).
- **Shading**: ``None`` -> ShadeOff; ``BlinnPhong`` -> ShadeOn with its ambient, diffuse, specular
  and shininess, one white headlight of intensity 1 (ambient colour white too: the CPU caster
  scales the ambient term by the light's ambient colour, black by default), two-sided lighting,
  no other lights.

Measured agreement with ``toolkit.render(scene, "raycast", step=0.5)`` (SSIM, 64³ -> 128²,
``sample_distance=0.5``, orthographic orbit views; "gpu" was Mesa's llvmpipe here):

======================  ==================  =====================  ==========
scene, operator         fixed_point screen  fixed_point ray_image  gpu screen
======================  ==================  =====================  ==========
gaussian_blob, alpha    0.9995              1.0000                 0.9999
nested_shells, alpha    0.984               0.9999                 0.994
gaussian_blob, mip      0.9999              1.0000                 0.9999
nested_shells, mip      0.989               1.0000                 0.980
sphere, Blinn-Phong     0.989               0.991                  0.997
marschner_lobb, shaded  0.895               0.92                   0.94
======================  ==================  =====================  ==========

What still differs, and why:

1. *Display stretch* (fixed-point, ``readback="screen"``): the mapper casts one ray per pixel
   centre over the box's screen footprint (plus 2 pixels), then draws that N-pixel ray image as a
   texture whose coordinates run from the first to the last texel *centre* across the whole quad,
   so the frame is the ray image magnified by ``N / (N - 1)`` about the footprint's middle: up to
   half a pixel of shift at its edges (a blob in a corner moves by ~0.2 px; the main loss on the
   thin shells). ``readback="ray_image"`` reads the mapper's ray image itself and has no shift.
2. *Sample placement*: the fixed-point caster steps every ray from where it leaves the near
   clipping plane, in steps of the sample distance, starting at the first step inside the box;
   each sample counts a full step and there is no partial first or last step. We sample the
   lattice ``t = kΔ`` from the eye plane and weight the end samples by their clipped length. For
   orthographic cameras the near plane is put at a multiple of Δ from the eye, so both take the
   same samples inside the volume (without that, MIP of the shells drops from 1.0 to 0.986); for
   perspective the lattices differ by ``near / cos θ``, and the GPU mapper starts at the box's
   front faces. Only the ends differ then: a homogeneous box differs by up to one step's opacity.
3. *Fixed-point arithmetic*: positions and trilinear weights are 15-bit fixed point; float scalars
   are mapped to a table of about 2¹⁵ entries over the data range; colours and opacities are
   15-bit. The opacity correction is the same ``1 - (1 - α)^(Δ / unit)`` as ours.
4. *Early termination*: the fixed-point caster stops a ray once its remaining transparency drops
   below 255/32767 (opacity > 0.992); we do not by default (visible only behind opaque matter).
5. *Shading* (the largest remaining difference): the fixed-point caster computes central-difference
   normals on the grid, quantizes their directions (spherical encoding) and interpolates the
   *shaded* intensities of the 8 cell corners (Gouraud-like), where we shade with the normalized,
   interpolated gradient per sample; the GPU mapper estimates normals in its shader. Both light
   ``c·(ka + kd·max(n·l, 0)) + ks·(n·h)^p`` with the normal flipped toward the viewer, i.e. our
   ``|n·l|``; ambient-only shading agrees to SSIM 0.998, so the gap is the normals' estimation
   (high-frequency Marschner-Lobb shows it most).
6. *Quantization of the frame*: ``readback="screen"`` reads the 8-bit framebuffer (±1/510);
   ``"ray_image"`` reads the 15-bit ray image.

The frame time (``stats.seconds``) is one ``Render()`` call after a warm-up render inside this
function (data upload, table and gradient building, shader compilation go to
``stats.precompute_seconds``); reading the image back is not timed.
"""
from __future__ import annotations

import ctypes
import math
import os
import sys
import time

import numpy as np
import torch

from ._validate import step_voxels
from .compositing import Alpha, Average, MIP, MinIP
from .scene import RenderResult, RenderStats, Scene
from .transfer import TransferFunction1D

if sys.platform.startswith("linux"):
    # off-screen rendering without a display server; must be set before VTK makes a window
    os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")

MAPPERS = ("fixed_point", "gpu", "smart")
READBACKS = ("screen", "ray_image")
#: our operator name -> VTK blend mode (the setter's suffix)
BLEND_MODES = {"alpha": "Composite", "mip": "MaximumIntensity", "minip": "MinimumIntensity",
               "average": "AverageIntensity"}
_FIXED_POINT_BLENDS = ("alpha", "mip", "minip")
_OPERATOR_TYPES = {"alpha": Alpha, "mip": MIP, "minip": MinIP, "average": Average}


def available() -> bool:
    """Whether pyvista/VTK with volume rendering can be imported here."""
    try:
        _vtk()
        return True
    except ImportError:
        return False


def _vtk():
    """Import the VTK pieces lazily (pyvista first, so its environment settings apply)."""
    import pyvista  # noqa: F401  (makes sure the pyvista-compatible VTK is the one loaded)
    import vtkmodules.vtkRenderingOpenGL2  # noqa: F401  (OpenGL render window and factories)
    import vtkmodules.vtkRenderingVolumeOpenGL2  # noqa: F401  (GPU mapper, ray-cast display)
    from vtkmodules import vtkCommonCore, vtkCommonDataModel, vtkRenderingCore, vtkRenderingVolume
    from vtkmodules import vtkRenderingVolumeOpenGL2

    class Mods:
        core = vtkCommonCore
        data = vtkCommonDataModel
        rendering = vtkRenderingCore
        volume = vtkRenderingVolume
        volume_gl = vtkRenderingVolumeOpenGL2

    return Mods


def check_supported(scene: Scene, mapper: str = "fixed_point") -> None:
    """Raise ``ValueError`` naming what is supported if VTK cannot render ``scene`` with ``mapper``."""
    if not isinstance(scene, Scene):
        raise ValueError(f"scene must be a toolkit.Scene, got {type(scene).__name__}")
    if mapper not in MAPPERS:
        raise ValueError(f"unknown mapper {mapper!r}; supported mappers: {', '.join(MAPPERS)}")
    op = scene.compositing
    name = getattr(op, "name", type(op).__name__)
    if name not in BLEND_MODES or not isinstance(op, _OPERATOR_TYPES[name]):
        raise ValueError(f"the VTK peer supports compositing {', '.join(BLEND_MODES)}; "
                         f"got {name!r}")
    if mapper == "fixed_point" and name not in _FIXED_POINT_BLENDS:
        raise ValueError(f"VTK's fixed-point mapper supports compositing {', '.join(_FIXED_POINT_BLENDS)}; "
                         f"{name!r} needs mapper='gpu' (or 'smart')")
    tf = scene.transfer
    if not isinstance(tf, TransferFunction1D):
        raise ValueError(f"the VTK peer supports 1-D value transfer functions (TransferFunction1D); "
                         f"got {type(tf).__name__}")


def render_vtk(scene: Scene, mapper: str = "fixed_point", sample_distance: float = 0.5, *,
               threads: int | None = None, readback: str = "screen") -> RenderResult:
    """Render ``scene`` with VTK off screen, matched to the toolkit's conventions.

    Args:
        scene: a :class:`~toolkit.Scene` with a :class:`~toolkit.TransferFunction1D` and compositing
            "alpha", "mip", "minip" or "average" (the last with the GPU mapper only).
        mapper: "fixed_point" (``vtkFixedPointVolumeRayCastMapper``, CPU), "gpu"
            (``vtkGPUVolumeRayCastMapper``, OpenGL; a ``RuntimeError`` when it cannot run here) or
            "smart" (``vtkSmartVolumeMapper``: GPU when it can, else the fixed-point caster).
        sample_distance: the step in units of the volume's smallest spacing, like ``step``.
        threads: VTK worker threads for the fixed-point caster (None: VTK's default, all cores).
        readback: "screen" (the RGBA framebuffer, what VTK displays; 8 bits) or "ray_image" (the
            fixed-point caster's own 15-bit ray image, without the display's texture stretch).
    Returns:
        :class:`~toolkit.RenderResult`: ``image (H, W, 3)`` float32 in [0, 1] over the background,
        row 0 at the top; ``alpha (H, W)``; ``stats.method`` "vtk_fixed_point" or "vtk_gpu",
        ``stats.seconds`` the time of one ``Render()`` after a warm-up, ``stats.threads``,
        ``stats.samples`` 0 (VTK does not report it), ``stats.options`` ``{"mapper",
        "sample_distance"}``; ``extras`` the VTK version, readback and the render window class.
    Raises:
        ValueError: unsupported scene, mapper, option values. RuntimeError: VTK failed to render
        (e.g. no OpenGL for the GPU mapper).
    """
    sample_distance, threads = _check_options(scene, mapper, sample_distance, threads, readback)
    scene.volume.check_data()
    try:
        vtk = _vtk()
    except ImportError as exc:
        raise RuntimeError(f"the VTK peer needs pyvista/VTK with rendering: {exc}") from exc

    multithreader = vtk.core.vtkMultiThreader
    previous_max = multithreader.GetGlobalMaximumNumberOfThreads()
    t_setup = time.perf_counter()
    if threads is not None:
        multithreader.SetGlobalMaximumNumberOfThreads(threads)
    window = None
    try:
        errors = _ErrorLog()
        step_world = sample_distance * scene.volume.min_spacing
        window, renderer, vmapper, prop = _pipeline(vtk, scene, mapper, step_world, threads, errors)
        seconds = _render_frames(window, vmapper, prop, mapper, errors)
        precompute = time.perf_counter() - t_setup - seconds
        used = mapper
        if mapper == "smart":
            mode = vmapper.GetLastUsedRenderMode()
            used = "gpu" if mode == vmapper.GPURenderMode else "fixed_point"
        if readback == "ray_image":
            colour, alpha = _read_ray_image(vmapper, scene.camera.width, scene.camera.height)
        else:
            colour, alpha = _read_screen(vtk, window, renderer, scene.background)
        n_threads = (vmapper.GetNumberOfThreads() if hasattr(vmapper, "GetNumberOfThreads")
                     else multithreader.GetGlobalDefaultNumberOfThreads())
        extras = {"vtk_version": vtk.core.vtkVersion.GetVTKVersion(), "readback": readback,
                  "render_window": window.GetClassName(), "mapper_used": used}
    finally:
        if threads is not None:
            multithreader.SetGlobalMaximumNumberOfThreads(previous_max)
        if window is not None:
            window.Finalize()

    image, alpha = _over_background(scene, colour, alpha, readback)
    stats = RenderStats(method=f"vtk_{used}", options={"mapper": mapper, "sample_distance": sample_distance},
                        seconds=seconds, precompute_seconds=precompute, samples=0, threads=int(n_threads))
    device = scene.volume.data.device
    return RenderResult(image=image.clamp(0, 1).to(torch.float32).to(device).contiguous(),
                        alpha=alpha.clamp(0, 1).to(torch.float32).to(device).contiguous(),
                        stats=stats, extras=extras)


def _check_options(scene: Scene, mapper: str, sample_distance, threads, readback: str) -> tuple[float, int | None]:
    """Validate :func:`render_vtk`'s arguments; returns ``(sample_distance, threads)`` as numbers."""
    check_supported(scene, mapper)
    sample_distance = step_voxels(sample_distance, "sample_distance")
    if readback not in READBACKS:
        raise ValueError(f"unknown readback {readback!r}; supported: {', '.join(READBACKS)}")
    if readback == "ray_image" and mapper != "fixed_point":
        raise ValueError("readback='ray_image' needs mapper='fixed_point' (only it keeps a ray image)")
    if threads is not None:
        if isinstance(threads, bool) or int(threads) != threads or int(threads) < 1:
            raise ValueError(f"threads must be a positive integer or None, got {threads!r}")
        threads = int(threads)
    return sample_distance, threads


def _headlight_renderer(vtk, scene: Scene):
    """A renderer with the scene's background (alpha plane cleared, so it collects the accumulated
    opacity) and one white headlight, two-sided like the toolkit's ``|n·l|``."""
    renderer = vtk.rendering.vtkRenderer()
    renderer.SetBackground(*scene.background)
    renderer.SetBackgroundAlpha(0.0)  # the alpha plane then holds the accumulated opacity
    renderer.AutomaticLightCreationOff()
    renderer.RemoveAllLights()
    light = vtk.rendering.vtkLight()
    light.SetLightTypeToHeadlight()
    light.SetIntensity(1.0)
    light.SetColor(1.0, 1.0, 1.0)  # diffuse and specular colour
    light.SetAmbientColor(1.0, 1.0, 1.0)  # black by default: the CPU caster's ambient term scales by it
    renderer.TwoSidedLightingOn()  # our |n·l|: normals facing away are flipped
    renderer.AddLight(light)
    return renderer


def _pipeline(vtk, scene: Scene, mapper: str, step_world: float, threads: int | None, errors):
    """The VTK objects for one off-screen frame of ``scene``: ``(window, renderer, mapper, property)``,
    each watched by ``errors``; the camera matches the scene's."""
    from .io import to_pyvista

    vmapper = _make_mapper(vtk, mapper, step_world, scene.compositing.name, threads)
    errors.watch(vmapper)
    vmapper.SetInputData(to_pyvista(scene.volume, include_labels=False))
    prop = _volume_property(vtk, scene, scene.volume)
    actor = vtk.rendering.vtkVolume()
    actor.SetMapper(vmapper)
    actor.SetProperty(prop)
    renderer = _headlight_renderer(vtk, scene)
    renderer.AddVolume(actor)
    errors.watch(renderer)

    window = vtk.rendering.vtkRenderWindow()
    window.SetOffScreenRendering(1)
    window.SetSize(scene.camera.width, scene.camera.height)
    window.SetAlphaBitPlanes(1)
    window.SetMultiSamples(0)
    window.AddRenderer(renderer)
    errors.watch(window)
    _set_camera(renderer.GetActiveCamera(), scene, step_world)
    return window, renderer, vmapper, prop


def _render_frames(window, vmapper, prop, mapper: str, errors) -> float:
    """A warm-up frame (upload, tables, gradients, shaders), then the timed one: its seconds."""
    window.Render()
    _wait(window)
    errors.raise_if_any(f"VTK's {mapper} mapper failed to render")
    if mapper == "gpu" and not vmapper.IsRenderSupported(window, prop):
        raise RuntimeError("VTK's GPU volume mapper is not supported by this OpenGL context "
                           f"({window.GetClassName()}); use mapper='fixed_point'")
    t0 = time.perf_counter()
    window.Render()
    _wait(window)
    seconds = time.perf_counter() - t0
    errors.raise_if_any(f"VTK's {mapper} mapper failed to render")
    return seconds


def _over_background(scene: Scene, colour: torch.Tensor, alpha: torch.Tensor, readback: str):
    """The read-back colour as the toolkit's image over the background: ``(image, alpha)``."""
    bg = torch.tensor(scene.background, dtype=torch.float64)
    if scene.compositing.name == "average":
        return _classify_average(scene, colour, alpha, bg)
    if readback == "ray_image":  # premultiplied colour: composite over the background ourselves
        return colour + (1 - alpha)[..., None] * bg, alpha
    return colour, alpha


# -- pieces -----------------------------------------------------------------------------------------
def _make_mapper(vtk, mapper: str, step_world: float, op: str, threads: int | None):
    if mapper == "fixed_point":
        m = vtk.volume.vtkFixedPointVolumeRayCastMapper()
        m.SetImageSampleDistance(1.0)
        m.SetMinimumImageSampleDistance(1.0)
        m.SetMaximumImageSampleDistance(1.0)
        m.SetInteractiveSampleDistance(step_world)
        if threads is not None:
            m.SetNumberOfThreads(threads)
    elif mapper == "gpu":
        m = vtk.volume.vtkGPUVolumeRayCastMapper()  # the OpenGL override via the factory
        m.SetUseJittering(False)
        m.SetImageSampleDistance(1.0)
        m.SetMinimumImageSampleDistance(1.0)
        m.SetMaximumImageSampleDistance(1.0)
    else:
        m = vtk.volume_gl.vtkSmartVolumeMapper()
        m.SetRequestedRenderModeToDefault()
        # the interactive path (coarser, resampled) runs when the window's desired update rate
        # reaches this; the default window asks for 0.0001 frames/s, so a huge rate keeps it off
        m.SetInteractiveUpdateRate(1e9)
        if hasattr(m, "InteractiveAdjustSampleDistancesOff"):
            m.InteractiveAdjustSampleDistancesOff()
    m.SetAutoAdjustSampleDistances(False)
    m.SetSampleDistance(step_world)
    if hasattr(m, "LockSampleDistanceToInputSpacingOff"):
        m.LockSampleDistanceToInputSpacingOff()
    getattr(m, "SetBlendModeTo" + BLEND_MODES[op])()
    return m


def _volume_property(vtk, scene: Scene, vol):
    tf = scene.transfer
    colour = vtk.rendering.vtkColorTransferFunction()
    opacity = vtk.data.vtkPiecewiseFunction()
    for value, r, g, b, a in tf.points.tolist():
        colour.AddRGBPoint(value, r, g, b)
        opacity.AddPoint(value, a)
    colour.ClampingOn()
    opacity.ClampingOn()
    prop = vtk.rendering.vtkVolumeProperty()
    prop.SetColor(colour)
    prop.SetScalarOpacity(opacity)
    prop.SetScalarOpacityUnitDistance(tf.unit_distance(vol))
    prop.SetInterpolationTypeToLinear()
    prop.IndependentComponentsOn()
    shading = scene.shading
    if shading is not None and scene.compositing.name == "alpha":
        prop.ShadeOn()
        prop.SetAmbient(shading.ambient)
        prop.SetDiffuse(shading.diffuse)
        prop.SetSpecular(shading.specular)
        prop.SetSpecularPower(shading.shininess)
    else:
        prop.ShadeOff()
    return prop


def _set_camera(vcam, scene: Scene, step_world: float) -> None:
    cam = scene.camera
    eye = np.asarray(cam.eye, dtype=np.float64)
    fwd = np.asarray(cam.forward, dtype=np.float64)
    lo, hi = (b.numpy() for b in scene.volume.bounds)
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    depth = (corners - eye) @ fwd
    d_min, d_max = float(depth.min()), float(depth.max())
    extent = max(d_max - d_min, step_world)
    focus = max(0.5 * (d_min + d_max), 1e-3 * extent)
    vcam.SetPosition(*eye)
    vcam.SetFocalPoint(*(eye + fwd * focus))
    vcam.SetViewUp(*cam.up)
    far = d_max + 2 * step_world + 1e-3 * extent
    near = max(d_min - 2 * step_world, cam.near)
    if cam.orthographic:
        vcam.ParallelProjectionOn()
        vcam.SetParallelScale(cam.view_height / 2)
        # VTK steps each ray from the near plane: put it on our lattice t = kΔ (exact when > 0)
        k = math.floor(near / step_world)
        near = k * step_world if k >= 1 else max(near, 1e-6 * far)
    else:
        vcam.ParallelProjectionOff()
        vcam.SetViewAngle(cam.fov)
        near = max(near, 1e-3 * far)
    vcam.SetClippingRange(near, far)


def _classify_average(scene: Scene, grey: torch.Tensor, coverage: torch.Tensor, bg: torch.Tensor):
    """VTK's average-intensity blend shows the ray's mean scalar, normalized over the data range,
    as an opaque grey (no TF). Map that mean through the scene's TF as our Average does:
    ``(image (H, W, 3), alpha (H, W))``."""
    lo, hi = scene.volume.value_range
    mean = lo + grey.mean(-1) * (hi - lo)
    rgba = scene.transfer.classify(mean)
    hit = coverage > 0.5
    alpha = torch.where(hit, rgba[..., 3], torch.zeros_like(mean))
    return rgba[..., :3] * alpha[..., None] + (1 - alpha)[..., None] * bg, alpha


def _wait(window) -> None:
    if hasattr(window, "WaitForCompletion"):
        window.WaitForCompletion()


def _read_screen(vtk, window, renderer, background):
    """RGBA framebuffer -> ``(colour (H, W, 3), alpha (H, W))`` float64, row 0 at the top."""
    rgba = _grab(vtk, window)
    colour = torch.from_numpy(rgba[..., :3].astype(np.float64) / 255.0)
    alpha = torch.from_numpy(rgba[..., 3].astype(np.float64) / 255.0)
    if bool((rgba[..., 3] == 255).all()):
        # no alpha plane: estimate from a second frame on another background, A = 1 - ΔI/Δbg
        bg = np.asarray(background, dtype=np.float64)
        other = np.where(bg < 0.5, 1.0, 0.0)
        renderer.SetBackground(*other)
        window.Render()
        rgb2 = _grab(vtk, window)[..., :3].astype(np.float64) / 255.0
        renderer.SetBackground(*bg)
        diff = torch.from_numpy(rgb2) - colour
        scale = torch.from_numpy(other - bg)
        alpha = (1 - (diff * scale).sum(-1) / (scale * scale).sum()).clamp(0, 1)
    return colour, alpha


def _grab(vtk, window) -> np.ndarray:
    from vtkmodules.util.numpy_support import vtk_to_numpy

    grab = vtk.rendering.vtkWindowToImageFilter()
    grab.SetInput(window)
    grab.SetInputBufferTypeToRGBA()
    grab.ReadFrontBufferOff()
    grab.ShouldRerenderOff()
    grab.Update()
    out = grab.GetOutput()
    w, h, _ = out.GetDimensions()
    arr = vtk_to_numpy(out.GetPointData().GetScalars()).reshape(h, w, -1)
    return np.ascontiguousarray(arr[::-1])  # VTK's row 0 is the bottom


def _read_ray_image(vmapper, width: int, height: int):
    """The fixed-point caster's ray image (15-bit premultiplied RGBA over the box's footprint) as
    ``(colour (H, W, 3), alpha (H, W))`` float64, row 0 at the top."""
    ray_image = vmapper.GetRayCastImage()
    ox, oy = ray_image.GetImageOrigin()
    nx, ny = ray_image.GetImageInUseSize()
    mx, my = ray_image.GetImageMemorySize()
    full = np.zeros((height, width, 4), dtype=np.float64)
    if nx > 0 and ny > 0:
        pointer = ray_image.GetImage()  # VTK's mangled pointer string "_<hex address>_p_void"
        try:
            address = int(str(pointer).lstrip("_").split("_")[0], 16)
        except (ValueError, IndexError):
            raise RuntimeError(f"cannot read VTK's ray image (unexpected pointer {pointer!r})") from None
        if address == 0:
            raise RuntimeError("VTK's ray image is empty")
        raw = np.ctypeslib.as_array((ctypes.c_uint16 * (mx * my * 4)).from_address(address))
        buf = raw.reshape(my, mx, 4)[:ny, :nx].astype(np.float64) / 32767.0
        x1, y1 = min(ox + nx, width), min(oy + ny, height)
        full[oy:y1, ox:x1] = buf[: y1 - oy, : x1 - ox]
    full = np.ascontiguousarray(full[::-1])
    return torch.from_numpy(full[..., :3].copy()), torch.from_numpy(full[..., 3].copy())


class _ErrorLog:
    """Collects VTK ErrorEvents from the objects it watches (instead of printing them)."""

    def __init__(self):
        self.messages: list[str] = []
        from vtkmodules.util.misc import calldata_type
        from vtkmodules.util.vtkConstants import VTK_STRING

        @calldata_type(VTK_STRING)
        def on_error(obj, event, message=None):
            self.messages.append(f"{obj.GetClassName()}: {str(message).strip()}")

        self._callback = on_error

    def watch(self, obj) -> None:
        obj.AddObserver("ErrorEvent", self._callback)

    def raise_if_any(self, what: str) -> None:
        if self.messages:
            text = "; ".join(self.messages[:3])
            self.messages.clear()
            raise RuntimeError(f"{what}: {text}")
