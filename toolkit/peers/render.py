"""The VTK peer's entry point: :func:`render_vtk` checks the scene and options, builds the VTK
pipeline, times one frame after a warm-up and returns a :class:`~toolkit.RenderResult`."""
from __future__ import annotations

import time

import torch

from .._validate import check_image_size, integer, step_voxels
from ..compositing import Alpha, Average, MIP, MinIP
from ..scene import RenderResult, RenderStats, Scene
from ..transfer import TransferFunction1D
from .pipeline import BLEND_MODES, _ErrorLog, _pipeline, _render_frames
from .readback import _over_background, _read_ray_image, _read_screen

MAPPERS = ("fixed_point", "gpu", "smart")
READBACKS = ("screen", "ray_image")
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


#: VTK's multithreader holds at most this many threads (``VTK_MAX_THREADS``)
MAX_THREADS = 4096


def _check_options(scene: Scene, mapper: str, sample_distance, threads, readback: str) -> tuple[float, int | None]:
    """Validate :func:`render_vtk`'s arguments; returns ``(sample_distance, threads)`` as numbers."""
    check_supported(scene, mapper)
    sample_distance = step_voxels(sample_distance, "sample_distance")
    if readback not in READBACKS:
        raise ValueError(f"unknown readback {readback!r}; supported: {', '.join(READBACKS)}")
    if readback == "ray_image" and mapper != "fixed_point":
        raise ValueError("readback='ray_image' needs mapper='fixed_point' (only it keeps a ray image)")
    threads = integer(threads, "threads", lo=1, hi=MAX_THREADS, allow_none=True)
    check_image_size(scene.camera)
    return sample_distance, threads
