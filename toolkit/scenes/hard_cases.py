"""Scenes that stress numerical stability (saturation, underflow, tiny and huge steps, cameras on
or inside the box, degenerate volumes); :data:`HARD_CASE_OPTIONS` holds the render options that make
a case hard, for tests and benchmarks to apply."""
from __future__ import annotations

import torch

from ..camera import Camera
from ..shading import BlinnPhong
from ..transfer import TransferFunction1D
from ..volume import Volume
from .analytic import cube_volume, gaussian_blob_field
from .catalogue import _CATALOGUE

HARD_CASE_OPTIONS: dict[str, dict] = {"hard_tiny_step": {"step": 1e-3}, "hard_huge_step": {"step": 8.0}}


def _blob_volume(size: int, **kw) -> Volume:
    return cube_volume(gaussian_blob_field, size, "blob")


def _hard(name):
    """Register a hard case: the builder returns ``(volume, transfer, camera or None, extra)``."""
    def deco(fn):
        def build(size):
            vol, tf, cam, extra = fn(size)
            if cam is not None:
                extra = dict(extra, _camera=cam)
            return vol, tf, extra
        build.__doc__ = fn.__doc__
        _CATALOGUE[name] = build
        return fn
    return deco


def _plain_tf(alpha: float, colour=(0.9, 0.7, 0.4)) -> TransferFunction1D:
    return TransferFunction1D([(0.0, *colour, alpha), (1.0, *colour, alpha)])


def _magma_blob(size: int, default_size: int):
    """The blob in a magma ramp (opacity 0 to 0.3), ``default_size`` samples per axis unless given."""
    tf = TransferFunction1D.from_colormap("magma", [(0.0, 0.0), (1.0, 0.3)])
    return _blob_volume(size or default_size), tf, None, {}


@_hard("hard_saturated")
def _hard_saturated(size):
    """a blob with opacity 1 everywhere (saturation after one sample)."""
    return _blob_volume(size or 24), _plain_tf(1.0), None, {}


@_hard("hard_transparent")
def _hard_transparent(size):
    """a long slab with opacity 1e-6 (accumulating tiny contributions)."""
    n = size or 16
    vol = Volume(torch.ones(n * 16, n, n), spacing=(1.0, 1.0, 1.0), name="long_slab")  # long along z
    cam = Camera.look_at((n / 2 - 0.5, n / 2 - 0.5, -5.0), (n / 2 - 0.5, n / 2 - 0.5, 0.0), (0, 1, 0),
                         width=16, height=16, view_height=n * 1.2)
    return vol, _plain_tf(1e-6), cam, {}


@_hard("hard_underflow")
def _hard_underflow(size):
    """a long slab with opacity 1 - 1e-6 (transmittance underflow)."""
    n = size or 16
    vol = Volume(torch.ones(n * 16, n, n), name="long_slab")
    cam = Camera.look_at((n / 2 - 0.5, n / 2 - 0.5, -5.0), (n / 2 - 0.5, n / 2 - 0.5, 0.0), (0, 1, 0),
                         width=16, height=16, view_height=n * 1.2)
    return vol, _plain_tf(1 - 1e-6), cam, {}


@_hard("hard_tiny_step")
def _hard_tiny_step(size):
    """a 4³ blob rendered with a tiny step (see HARD_CASE_OPTIONS)."""
    return _magma_blob(size, 4)


@_hard("hard_huge_step")
def _hard_huge_step(size):
    """a blob rendered with a step of 8 voxels."""
    return _magma_blob(size, 24)


@_hard("hard_axis_rays")
def _hard_axis_rays(size):
    """Orthographic rays along -z whose pixel centres sit exactly on grid lines, box faces, edges
    and corners (box [-4, 4]^2 in x, y; pixels at integer x, y from -5 to 5)."""
    vol = cube_volume(lambda p: gaussian_blob_field(p / 4), 9, "grid_aligned", half=4.0)
    cam = Camera.look_at((0.0, 0.0, 10.0), (0.0, 0.0, 0.0), (0, 1, 0), width=11, height=11, view_height=11.0)
    return vol, TransferFunction1D([(0.0, 1, 1, 1, 0.2), (1.0, 1, 0.5, 0.2, 0.8)]), cam, {}


@_hard("hard_camera_on_face")
def _hard_camera_on_face(size):
    """the camera on the volume's front face."""
    vol = _blob_volume(size or 24)
    cam = Camera.look_at((0.0, 0.0, 1.0), (0.0, 0.0, 0.0), (0, 1, 0), width=32, height=32, view_height=2.0)
    return vol, TransferFunction1D.from_colormap("viridis", [(0.0, 0.0), (1.0, 0.5)]), cam, {}


@_hard("hard_camera_inside")
def _hard_camera_inside(size):
    """a perspective camera inside the volume."""
    vol = _blob_volume(size or 24)
    cam = Camera.look_at((0.1, 0.2, 0.3), (0.0, 0.0, -1.0), (0, 1, 0), width=32, height=32, fov=90.0)
    return vol, TransferFunction1D.from_colormap("viridis", [(0.0, 0.02), (1.0, 0.5)]), cam, {}


@_hard("hard_looking_away")
def _hard_looking_away(size):
    """a camera looking away from the volume (an empty image)."""
    vol = _blob_volume(size or 16)
    cam = Camera.look_at((0.0, 0.0, 3.0), (0.0, 0.0, 6.0), (0, 1, 0), width=16, height=16, fov=40.0)
    return vol, _plain_tf(0.5), cam, {}


@_hard("hard_near_plane")
def _hard_near_plane(size):
    """a near plane that cuts the volume."""
    vol = _blob_volume(size or 24)
    cam = Camera.look_at((0.0, 0.0, 2.5), (0.0, 0.0, 0.0), (0, 1, 0), width=32, height=32, fov=40.0, near=2.4)
    return vol, TransferFunction1D.from_colormap("viridis", [(0.0, 0.02), (1.0, 0.5)]), cam, {}


@_hard("hard_constant_shaded")
def _hard_constant_shaded(size):
    """a constant volume, shaded (zero gradients must not give NaN)."""
    n = size or 12
    vol = Volume(torch.full((n, n, n), 0.5), name="constant")
    return vol, _plain_tf(0.1), None, {"shading": BlinnPhong()}


@_hard("hard_one_slice")
def _hard_one_slice(size):
    """a volume one slice thick."""
    n = size or 16
    vol = Volume(torch.rand(1, n, n, generator=torch.Generator().manual_seed(1)), name="one_slice")
    return vol, _plain_tf(0.5), None, {}


@_hard("hard_2x2x2")
def _hard_2x2x2(size):
    """the smallest volume, 2×2×2 samples."""
    vol = Volume(torch.tensor([[[0.0, 1.0], [0.5, 0.2]], [[0.9, 0.1], [0.3, 0.7]]]), name="2x2x2")
    return vol, TransferFunction1D.from_colormap("plasma", [(0.0, 0.1), (1.0, 0.9)]), None, {}


@_hard("hard_anisotropic")
def _hard_anisotropic(size):
    """strongly anisotropic spacing (1, 1, 8)."""
    n = size or 24
    base = Volume(torch.zeros(max(n // 8, 2), n, n), spacing=(1.0, 1.0, 8.0))
    p = base.grid_points()
    c = torch.tensor([(n - 1) / 2, (n - 1) / 2, (base.shape[0] - 1) * 4.0], dtype=torch.float64)
    data = torch.exp(-((p - c) ** 2).sum(-1) / (2 * (n / 5) ** 2)).float()  # float32 as every other scene
    vol = Volume(data, spacing=(1.0, 1.0, 8.0), name="anisotropic")
    return vol, TransferFunction1D.from_colormap("viridis", [(0.0, 0.0), (1.0, 0.2)]), None, {}


@_hard("hard_out_of_range")
def _hard_out_of_range(size):
    """values far outside the TF's domain (clamped lookups)."""
    vol = Volume(_blob_volume(size or 16).data * 1e4 - 5e3, spacing=(2 / ((size or 16) - 1),) * 3,
                 origin=(-1.0,) * 3, name="out_of_range")
    return vol, TransferFunction1D([(0.2, 0.1, 0.2, 0.9, 0.1), (0.8, 0.9, 0.3, 0.1, 0.6)]), None, {}


@_hard("hard_plateau")
def _hard_plateau(size):
    """A plateau exactly at the first-hit threshold (0.5) around a bump to 1."""
    f = lambda p: torch.clamp(1.5 - 2 * torch.linalg.vector_norm(p, dim=-1), 0.5, 1.0)  # noqa: E731
    vol = cube_volume(f, size or 24, "plateau")
    return vol, _plain_tf(0.3), None, {"compositing": "first_hit"}


@_hard("hard_splat_tiny")
def _hard_splat_tiny(size):
    """A volume far below a pixel per voxel: 48³ voxels into a 16² image."""
    return _magma_blob(size, 48)


@_hard("hard_splat_huge")
def _hard_splat_huge(size):
    """Voxels far above a pixel: a 6³ volume into a 64² image."""
    return _magma_blob(size, 6)
