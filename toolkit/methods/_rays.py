"""Primary rays clipped to the volume box, and the sample lattice they share.

Every ray samples the lattice ``t_k = k·Δ`` measured from its origin (the eye, or the eye plane for
orthographic cameras). Sample ``k`` stands for the interval ``[t_k - Δ/2, t_k + Δ/2]`` clipped to
the ray's segment ``[t_near, t_far]`` inside the box; it is taken at ``t_k`` clamped into the segment
and weighted by the clipped interval length. The lengths therefore add up to the exact segment
length (a homogeneous slab obeys Beer-Lambert exactly), and the lattice does not depend on where a
ray enters, so skipping structures can jump along it without changing the image.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch

from .._validate import RAY_SHARE, step_voxels, within_budget
from ..camera import ray_box


@dataclass
class RaySet:
    """The rays of an image that meet the volume.

    ``pixel (N,)`` flat pixel indices; ``origin``, ``direction`` ``(N, 3)`` world (unit direction);
    ``t_near``, ``t_far`` ``(N,)``; ``k_first``, ``count`` ``(N,)`` int64: the lattice indices of the
    first sample and the number of samples; ``step`` Δ in world units; ``height``, ``width``.
    """
    pixel: torch.Tensor
    origin: torch.Tensor
    direction: torch.Tensor
    t_near: torch.Tensor
    t_far: torch.Tensor
    k_first: torch.Tensor
    count: torch.Tensor
    step: float
    height: int
    width: int

    def __len__(self) -> int:
        return self.pixel.numel()

    def subset(self, index: torch.Tensor) -> "RaySet":
        """The rays ``index (M,)`` (ascending) of this set, as a set of their own."""
        take = torch.index_select
        return RaySet(*(take(x, 0, index) for x in (self.pixel, self.origin, self.direction, self.t_near,
                                                      self.t_far, self.k_first, self.count)),
                      self.step, self.height, self.width)

    def end_lengths(self) -> tuple[torch.Tensor, torch.Tensor]:
        """World lengths ``(N,)`` of each ray's first and last sample (partial cells; equal to the
        whole segment when a ray has a single sample)."""
        t_first = self.k_first.to(torch.float64) * self.step
        t_last = (self.k_first + self.count - 1).to(torch.float64) * self.step
        t0, t1 = self.t_near.to(torch.float64), self.t_far.to(torch.float64)
        single = self.count == 1
        first = torch.where(single, t1 - t0, torch.minimum(t_first + self.step / 2, t1) - t0)
        last = torch.where(single, t1 - t0, t1 - torch.maximum(t_last - self.step / 2, t0))
        return first.clamp_min(0), last.clamp_min(0)

    def lattice(self, ray_index: torch.Tensor, first: torch.Tensor, n: int):
        """Samples ``first .. first+n-1`` (per ray, relative to its first sample) of the rays
        ``ray_index (R,)``: ``t (R, n)`` clamped positions and ``length (R, n)`` (0 beyond the end)."""
        k = (self.k_first[ray_index] + first)[:, None] + torch.arange(n, device=first.device)
        return lattice_samples(k, self.t_near[ray_index], self.t_far[ray_index], self.step)


def lattice_samples(k: torch.Tensor, t_near: torch.Tensor, t_far: torch.Tensor, step: float):
    """Lattice indices ``k (R, n)`` -> ``(t, length)`` each ``(R, n)`` (see the module docstring)."""
    dtype = t_near.dtype
    tk = k.to(torch.float64) * step
    lo = torch.maximum(tk - step / 2, t_near[:, None].to(torch.float64))
    hi = torch.minimum(tk + step / 2, t_far[:, None].to(torch.float64))
    length = (hi - lo).clamp_min(0)
    t = torch.minimum(torch.maximum(tk, t_near[:, None].to(torch.float64)), t_far[:, None].to(torch.float64))
    return t.to(dtype), length.to(dtype)


class CameraRows:
    """Rows ``r0 .. r1-1`` of ``camera``'s image as the camera :func:`cast_rays` reads (``rays()``,
    ``near``): :meth:`Camera.rays <toolkit.camera.Camera.rays>` with ``rows=(r0, r1)``, so a large
    image can be cast one band of rows at a time."""

    def __init__(self, camera, r0: int, r1: int):
        self.camera, self.r0, self.r1, self.near = camera, int(r0), int(r1), camera.near

    def rays(self, dtype=torch.float64, device=None) -> tuple[torch.Tensor, torch.Tensor]:
        """Origins and unit directions ``(r1 - r0, W, 3)``."""
        return self.camera.rays(dtype, device, rows=(self.r0, self.r1))


def row_bands(height: int, width: int, pixels: int) -> list[tuple[int, int]]:
    """The image's rows in bands ``(r0, r1)`` of at most ``pixels`` pixels each (at least one row)."""
    rows = max(1, pixels // max(width, 1))
    return [(r0, min(r0 + rows, height)) for r0 in range(0, height, rows)]


def cast_rays(camera, volume, step_world: float, dtype=torch.float64, device=None, *,
              rows: tuple[int, int] | None = None) -> RaySet:
    """Rays of ``camera`` that meet ``volume``'s box, with their lattice ranges (float64 setup).
    ``rows=(r0, r1)``: only the pixels of those image rows (``pixel`` stays the flat index in the
    whole image; see :class:`CameraRows`)."""
    source = camera if rows is None else CameraRows(camera, *rows)
    origins, dirs = source.rays(dtype=torch.float64, device=device)
    h, w = origins.shape[:2]
    origins = origins.reshape(-1, 3)
    dirs = dirs.reshape(-1, 3)
    lo, hi = volume.bounds
    t0, t1 = ray_box(origins, dirs, lo.to(device), hi.to(device))
    t0 = t0.clamp_min(camera.near)
    hit = t0 <= t1
    pixel = hit.nonzero()[:, 0]
    t0, t1 = t0[pixel], t1[pixel]
    check_resolution(t0, t1, step_world, volume.min_spacing)
    k_first = torch.floor(t0 / step_world + 0.5)
    k_last = torch.floor(t1 / step_world + 0.5)
    count = (k_last - k_first + 1).clamp_min(1).to(torch.int64)
    flat = pixel if rows is None else pixel + rows[0] * w
    if rows is not None:
        h = camera.height
    return RaySet(flat, origins[pixel].to(dtype), dirs[pixel].to(dtype), t0.to(dtype), t1.to(dtype),
                  k_first.to(torch.int64), count, float(step_world), h, w)


def check_step(step) -> float:
    """A step in units of the smallest voxel spacing (:func:`toolkit._validate.step_voxels`)."""
    return step_voxels(step)


#: lattice indices ``t / Δ`` stay exact integers in float64 below this (and fit int64 counts)
_MAX_LATTICE_INDEX = float(1 << 52)


def check_resolution(t_near: torch.Tensor, t_far: torch.Tensor, step_world: float, min_spacing: float) -> None:
    """Refuse a step the rays cannot resolve: lattice positions ``t / Δ`` beyond 2^52 (the step is
    below float64 resolution of the ray parameter, or the sample count overflows), which would
    give garbage counts or no samples at all. ``t_near``, ``t_far`` ``(N,)``: the rays' segments."""
    if len(t_near) == 0:
        return
    reach = max(float(t_near.abs().max()), float(t_far.abs().max()))
    if not reach / step_world < _MAX_LATTICE_INDEX:
        raise ValueError(f"step={step_world / min_spacing:.3g} voxels is below the float64 resolution of the "
                         f"ray parameter (rays reach t = {reach:.3g}, the sample index {reach / step_world:.3g} "
                         f"overflows): use a larger step")


def check_ray_work(rays: RaySet, max_samples: int, method: str, *, used: int = 0) -> None:
    """The work budget of a ray-marching frame, from the lattice before any sample is taken: all
    rays' samples at most ``max_samples`` (less the ``used`` samples of earlier renders of the same
    frame), one ray's at most ``max_samples // RAY_SHARE``."""
    if len(rays) == 0:
        return
    check_lattice_work(float(rays.count.sum()), float(rays.count.max()), max_samples, method, used=used)


def check_bands_work(ray_sets, max_samples: int, method: str, *, used: int = 0) -> None:
    """:func:`check_lattice_work` over the ray sets of a frame's bands (an iterable of
    :class:`RaySet`, each dropped after its counts are added), before any band is marched;
    ``used``: samples the frame has already taken (added to the total)."""
    total = longest = 0.0
    for rays in ray_sets:
        if len(rays.count):
            total, longest = total + float(rays.count.sum()), max(longest, float(rays.count.max()))
    check_lattice_work(total, longest, max_samples, method, used=used)


def check_lattice_work(total: float, longest: float, max_samples: int, method: str, *, used: int = 0) -> None:
    """:func:`check_ray_work` from the rays' lattice counts already summed: ``total`` samples of all
    rays, ``longest`` the most of one ray (a frame cast in bands of rows adds the bands up first)."""
    knobs = "raise step, lower the image size"
    within_budget(total + used, max_samples, what="ray samples", method=method, knobs=knobs)
    within_budget(longest, max_samples // RAY_SHARE,
                  what=f"samples along one ray (a ray may take max_samples // {RAY_SHARE})", method=method,
                  knobs=knobs + " or make the spacing less anisotropic")
