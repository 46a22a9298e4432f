"""PARC (slide 43): an object-order pass bounds the rays, image-order casting fills them in.

The non-empty blocks of the occupancy pyramid (see :mod:`toolkit.acceleration`) are projected into
two depth buffers: per pixel, the nearest and farthest depth of any non-empty block whose screen
footprint covers it (``scatter_reduce`` with amin / amax over each block's projected bounding
rectangle). Only the shell of the occupied blocks is projected (:func:`shell_blocks`: a ray's first
and last occupied points lie in it), unless the near plane cuts the volume. Rays are then cast
only through the pixels some block covers and only between the two buffers, with the bounds
snapped outward to the sample lattice's cell boundaries, so every sample taken is a sample brute
force takes, with the same weight. Counters: ``blocks_projected``, ``pixels_covered``,
``rays_bounded_out`` (pixels whose ray is not cast).
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import torch
import torch.nn.functional as F

from .. import acceleration
from .. import reconstruction as rec
from . import MethodSpec, register
from ._rays import cast_rays
from .raycast import RaycastOptions, render_rays, supports as raycast_supports
from .raycast.sources import bounding_scene


@dataclass(frozen=True)
class ParcOptions(RaycastOptions):
    """The ray caster's knobs; ``block`` sets the granularity of the projected blocks (default 4
    cells). ``skipping`` may be combined (octree or distance leaps between the PARC bounds).
    ``chunk_rays`` is an upper bound: with several workers each gets two chunks of the bounded
    rays (:func:`balanced_chunk`)."""
    block: int = 4


def supports(scene, options: ParcOptions) -> None:
    raycast_supports(scene, options)
    if scene.compositing.name not in ("alpha", "first_hit"):
        raise ValueError(f"parc bounds rays by non-empty blocks: alpha and first_hit compositing only, "
                         f"not {scene.compositing.name}")
    if options.classification in ("pre", "pre_weighted") and rec.is_prefiltered(options.filter):
        # the prefiltered RGBA rings into empty blocks (see raycast's skipping)
        raise ValueError(f"parc with classification={options.classification!r} supports the filters over "
                         f"samples only (not {options.filter!r}); use classification='post'")


def shell_blocks(occ: torch.Tensor) -> torch.Tensor:
    """The occupied blocks with an empty face neighbour (outside the grid counts as empty), bool
    ``(nz, ny, nx)`` like ``occ``.

    A ray that starts outside the volume meets the occupied blocks first and last at points of the
    union's boundary; the blocks around such a point are not all occupied, and since they are
    face-connected one occupied block among them has an empty face neighbour: a shell block holds
    every ray's first and last occupied point, so the interior blocks need not be projected."""
    p = F.pad(occ, [1] * 6, value=False)
    inner = (p[2:, 1:-1, 1:-1] & p[:-2, 1:-1, 1:-1] & p[1:-1, 2:, 1:-1] & p[1:-1, :-2, 1:-1]
             & p[1:-1, 1:-1, 2:] & p[1:-1, 1:-1, :-2])
    return occ & ~inner


def block_corners(vol, blocks: torch.Tensor, block: int) -> torch.Tensor:
    """World corners ``(N, 8, 3)`` float64 of the blocks ``blocks (N, 3)`` (z, y, x block indices),
    clipped to the grid; corner ``c`` takes the high end along x, y, z where bit 0, 1, 2 is set."""
    lo = blocks.flip(1).to(torch.float64) * block                     # x, y, z index coords
    hi = torch.minimum(lo + block, torch.tensor(vol.dims, dtype=torch.float64, device=lo.device) - 1)
    return vol.index_to_world(torch.where(_HIGH.to(lo.device), hi[:, None, :], lo[:, None, :]))


#: ``(8, 3)``: corner ``c`` takes the high end along axis ``a`` where bit ``a`` of ``c`` is set
_HIGH = torch.tensor([[bool((c >> a) & 1) for a in range(3)] for c in range(8)])


def _in_front(scene) -> bool:
    """Whether the whole volume box lies beyond the near plane (so every ray starts outside it)."""
    cam = scene.camera
    lo, hi = scene.volume.bounds
    box = torch.where(_HIGH, hi, lo)                                  # (8, 3) world corners
    return bool(cam.project(box)[:, 2].min() > max(cam.near, 1e-9))


def depth_bounds(scene, block: int, halo: int, chunk: int = 4096) -> tuple[torch.Tensor, torch.Tensor, int]:
    """Near and far depth buffers ``(H·W,)`` (float64, +inf / -inf where no block projects) and the
    number of projected blocks. Near is a lower bound on the ray parameter ``t`` (camera depth of the
    nearest corner); far an upper bound (farthest corner distance from the eye).

    When the volume lies wholly beyond the near plane only the shell blocks are projected
    (:func:`shell_blocks`, cached with their corners per TF and operator); otherwise every occupied
    block is (a ray may then start inside the occupied region)."""
    vol, cam = scene.volume, scene.camera
    h, w = cam.height, cam.width
    # one spare pixel past the end takes the padding of the blocks' rectangles (no masking)
    dev = vol.data.device
    near = torch.full((h * w + 1,), float("inf"), dtype=torch.float64, device=dev)
    far = torch.full((h * w + 1,), float("-inf"), dtype=torch.float64, device=dev)
    shell = _in_front(scene)
    key = acceleration.occupancy_key(scene.transfer, scene.compositing, block, halo) + ("parc_corners", shell)

    def corners_of_blocks():
        occ = acceleration.occupancy(vol, scene.transfer, scene.compositing, block, halo)[0]
        return block_corners(vol, (shell_blocks(occ) if shell else occ).nonzero(), block)
    corners = vol.cached(key, corners_of_blocks)                        # (N, 8, 3)
    if len(corners) == 0:
        return near[:-1], far[:-1], 0
    pix = cam.project(corners)                                        # col, row, depth
    z_near = pix[..., 2].amin(1).clamp_min(0)
    if cam.orthographic:
        t_far = pix[..., 2].amax(1)
    else:
        eye = torch.tensor(cam.eye, dtype=torch.float64, device=dev)
        t_far = torch.linalg.vector_norm(corners - eye, dim=-1).amax(1)
    if not cam.orthographic and bool((pix[..., 2] <= 1e-9).any()):
        # a block reaching behind the eye has no bounded footprint: it covers the whole image
        behind = (pix[..., 2] <= 1e-9).any(1)
        corner = torch.arange(8, device=dev)
        pix[..., 0] = torch.where(behind[:, None], torch.where(corner % 2 == 0, -1e9, 1e9).double(), pix[..., 0])
        pix[..., 1] = torch.where(behind[:, None], torch.where(corner < 4, -1e9, 1e9).double(), pix[..., 1])
    c0 = pix[..., 0].amin(1).floor().clamp(0, w - 1).long()
    c1 = pix[..., 0].amax(1).ceil().clamp(0, w - 1).long()
    r0 = pix[..., 1].amin(1).floor().clamp(0, h - 1).long()
    r1 = pix[..., 1].amax(1).ceil().clamp(0, h - 1).long()
    # one rectangle per block, padded to the chunk's largest (the padding lands on the spare pixel)
    for s in range(0, len(corners), chunk):
        sl = slice(s, s + chunk)
        bw = int((c1[sl] - c0[sl]).max()) + 1
        bh = int((r1[sl] - r0[sl]).max()) + 1
        cols = c0[sl, None, None] + torch.arange(bw, device=dev)[None, None, :]
        rows = r0[sl, None, None] + torch.arange(bh, device=dev)[None, :, None]
        inside = (cols <= c1[sl, None, None]) & (rows <= r1[sl, None, None])
        flat = torch.where(inside, rows * w + cols, h * w).reshape(-1)
        near.scatter_reduce_(0, flat, z_near[sl, None].expand(-1, bh * bw).reshape(-1), reduce="amin")
        far.scatter_reduce_(0, flat, t_far[sl, None].expand(-1, bh * bw).reshape(-1), reduce="amax")
    return near[:-1], far[:-1], len(corners)


class _CoveredPixels:
    """The camera's rays through the flat pixel indices ``pixels (M,)`` only, as the one-row image
    :func:`cast_rays` reads (``rays()``, ``near``): PARC casts just the pixels a block covers."""

    def __init__(self, camera, pixels: torch.Tensor):
        self.camera, self.pixels, self.near = camera, pixels, camera.near

    def rays(self, dtype=torch.float64, device=None):
        o, d = self.camera.rays(dtype=dtype, device=device)
        take = self.pixels.to(o.device)
        return o.reshape(-1, 3)[take][None], d.reshape(-1, 3)[take][None]


PER_WORKER = 2


def balanced_chunk(n_rays: int, opts: ParcOptions) -> int:
    """Rays per chunk: ``chunk_rays`` at most, and small enough that each worker gets several
    chunks (PARC's rays are few and of unequal length: three chunks on two workers leave one idle
    a third of the time)."""
    workers = torch.get_num_threads() if opts.workers is None else int(opts.workers)
    if workers <= 1:
        return opts.chunk_rays
    return max(1, min(opts.chunk_rays, -(-n_rays // (PER_WORKER * workers))))


def render(scene, opts: ParcOptions, stats):
    vol, cam = scene.volume, scene.camera
    step = opts.step * vol.min_spacing
    stats.ran("skipping")
    # blocks bound what the filter interpolates: the samples, or the prefiltered coefficients
    halo = rec.halo_of(opts.filter)
    bounds = bounding_scene(scene, opts.filter)
    key = acceleration.occupancy_key(scene.transfer, scene.compositing, opts.block, halo)
    stats.timed_build(bounds.volume, key, lambda: acceleration.occupancy(bounds.volume, scene.transfer,
                                                                         scene.compositing, opts.block, halo))
    near, far, blocks = depth_bounds(bounds, opts.block, halo)
    covered = torch.isfinite(near).nonzero()[:, 0]
    rays = cast_rays(_CoveredPixels(cam, covered), vol, step, dtype=torch.float64, device=vol.data.device)
    rays.pixel, rays.height, rays.width = covered[rays.pixel], cam.height, cam.width
    nb, fb = near[rays.pixel], far[rays.pixel]
    # snap outward to lattice cell boundaries so the samples kept have brute force's weights
    lo = (torch.floor(nb / step + 0.5) - 0.5) * step
    hi = (torch.floor(fb / step + 0.5) + 0.5) * step
    t0_, t1_ = torch.maximum(rays.t_near, lo), torch.minimum(rays.t_far, hi)
    keep = (t0_ <= t1_).nonzero()[:, 0]
    rays.pixel, rays.origin, rays.direction = rays.pixel[keep], rays.origin[keep], rays.direction[keep]
    rays.t_near, rays.t_far = t0_[keep], t1_[keep]
    rays.k_first = torch.floor(rays.t_near / step + 0.5).to(torch.int64)
    rays.count = (torch.floor(rays.t_far / step + 0.5).to(torch.int64) - rays.k_first + 1).clamp_min(1)
    chunk = balanced_chunk(len(rays), opts)
    image, alpha, depth = render_rays(scene, opts if chunk == opts.chunk_rays else replace(opts, chunk_rays=chunk),
                                      stats, rays)
    stats.counters.update({"blocks_projected": blocks, "pixels_covered": len(covered),
                           "rays_bounded_out": cam.height * cam.width - len(rays)})
    return image, alpha, depth


register(MethodSpec("parc", ParcOptions, render, supports, "hybrid",
                    "PARC: projected non-empty blocks bound the rays in near/far depth buffers",
    sweeps={"step": (1.0, 0.25, 0.125), "filter": ("nearest", "cubic_bspline", "cubic_bspline_interp",
                                                   "quintic_bspline_interp"),
            "classification": ("post", "pre", "pre_weighted"), "early_termination": (0.999, 0.99, 0.95),
            "skipping": ("octree", "distance"), "block": (2, 8)},
    combos=({"step": 0.25, "early_termination": 0.99, "skipping": "distance"},
            {"step": 0.25, "filter": "cubic_bspline_interp", "gradient": "filter", "early_termination": 0.99}),
    quick_sweeps={"step": (1.0, 0.25), "skipping": ("distance",), "early_termination": (0.99,)},
))
