"""The rendered frame back from VTK as the toolkit's ``(image (H, W, 3), alpha (H, W))``: the RGBA
framebuffer, or the fixed-point caster's own 15-bit ray image; the average mode's grey mapped
through the TF."""
from __future__ import annotations

import ctypes

import numpy as np
import torch

from ..scene import Scene

def _over_background(scene: Scene, colour: torch.Tensor, alpha: torch.Tensor, readback: str):
    """The read-back colour as the toolkit's image over the background: ``(image, alpha)``."""
    bg = torch.tensor(scene.background, dtype=torch.float64)
    if scene.compositing.name == "average":
        return _classify_average(scene, colour, alpha, bg)
    if readback == "ray_image":  # premultiplied colour: composite over the background ourselves
        return colour + (1 - alpha)[..., None] * bg, alpha
    return colour, alpha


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
