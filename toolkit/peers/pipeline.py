"""The scene as VTK objects, setting by setting (see the package docstring): the mapper and its
sample distances, the volume property (the TF's points, shading), the headlight renderer, the
camera with its near plane on our sample lattice; the warm-up and the timed frame; VTK's error
events collected instead of printed."""
from __future__ import annotations

import math
import time

import numpy as np

from ..scene import Scene

#: our operator name -> VTK blend mode (the setter's suffix)
BLEND_MODES = {"alpha": "Composite", "mip": "MaximumIntensity", "minip": "MinimumIntensity",
               "average": "AverageIntensity"}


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
    from ..io import to_pyvista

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


def _wait(window) -> None:
    if hasattr(window, "WaitForCompletion"):
        window.WaitForCompletion()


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
