"""PARC (slide 43): an object-order pass bounds the rays, image-order casting fills them in.

The non-empty blocks of the occupancy pyramid (see :mod:`toolkit.acceleration`) are projected into
two depth buffers: per pixel, the nearest and farthest depth of any non-empty block whose screen
footprint covers it (``scatter_reduce`` with amin / amax over each block's projected bounding
rectangle). Only the shell of the occupied blocks is projected (:func:`shell_blocks`: a ray's first
and last occupied points lie in it), unless the near plane cuts the volume. Rays are then cast
only through the pixels some block covers and only between the two buffers, with the bounds
snapped outward to the sample lattice's cell boundaries, so every sample taken is a sample brute
force takes, with the same weight. An image of more than :data:`ONE_BAND_PIXELS` pixels is bounded,
cast and marched in bands of rows of at most :data:`BAND_PIXELS`, written into one canvas, so the
frame's working memory beyond its image is a band's. Counters: ``blocks_projected``,
``pixels_covered``, ``rays_bounded_out`` (pixels whose ray is not cast).
"""
from __future__ import annotations

from dataclasses import dataclass, replace
from typing import NamedTuple

import torch
import torch.nn.functional as F

from .. import acceleration
from .. import reconstruction as rec
from . import MethodSpec, register
from ..plan import plan as make_plan
from ._rays import CameraRows, cast_rays, check_bands_work, check_ray_work, row_bands
from .raycast import RaycastOptions, supports as raycast_supports
from .raycast.render import Canvas
from .raycast.sources import bounding_scene, dense_path


@dataclass(frozen=True)
class ParcOptions(RaycastOptions):
    """The ray caster's knobs; ``block`` sets the granularity of the projected blocks (default 4
    cells). ``skipping`` may be combined (octree or distance leaps between the PARC bounds); on the
    alpha fast path the distance field ("distance", "auto") is used only where the bounds may leave
    at least :data:`PARC_LEAP_GAIN` samples a ray in empty space (:func:`leap_gain`: a block's
    diagonal at each end, in steps; e.g. block 8 at step 0.5, or block 4 at step 0.25) and the
    octree never (its finest blocks are PARC's own); else PARC's bounds alone are used (counter
    ``skipping_fallback``): the leaps would cost more time than they save.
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


class Footprints(NamedTuple):
    """The projected blocks' screen rectangles, each ``(N,)``: columns ``c0 .. c1`` and rows
    ``r0 .. r1`` (int64, inclusive, clamped into the image), ``near`` the nearest corner's camera
    depth (clamped at 0) and ``far`` the farthest corner's distance along the ray (float64)."""
    c0: torch.Tensor
    c1: torch.Tensor
    r0: torch.Tensor
    r1: torch.Tensor
    near: torch.Tensor
    far: torch.Tensor


def block_footprints(scene, block: int, halo: int) -> Footprints:
    """The screen rectangles and depth bounds of the blocks PARC projects.

    When the volume lies wholly beyond the near plane only the shell blocks are projected
    (:func:`shell_blocks`, cached with their corners per TF and operator); otherwise every occupied
    block is (a ray may then start inside the occupied region)."""
    vol, cam = scene.volume, scene.camera
    h, w = cam.height, cam.width
    dev = vol.data.device
    shell = _in_front(scene)
    key = acceleration.occupancy_key(scene.transfer, scene.compositing, block, halo) + ("parc_corners", shell)

    def corners_of_blocks():
        occ = acceleration.occupancy(vol, scene.transfer, scene.compositing, block, halo)[0]
        return block_corners(vol, (shell_blocks(occ) if shell else occ).nonzero(), block)
    corners = vol.cached(key, corners_of_blocks)                        # (N, 8, 3)
    # col, row, depth; projected as one (N·8, 3) matrix (a batch of N small products is slower)
    pix = cam.project(corners.reshape(-1, 3)).reshape(corners.shape)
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
    return Footprints(pix[..., 0].amin(1).floor().clamp(0, w - 1).long(),
                      pix[..., 0].amax(1).ceil().clamp(0, w - 1).long(),
                      pix[..., 1].amin(1).floor().clamp(0, h - 1).long(),
                      pix[..., 1].amax(1).ceil().clamp(0, h - 1).long(), z_near, t_far)


#: pixels of the blocks' rectangles written into the depth buffers per scatter (about 40 bytes
#: each of index and value temporaries), padding included
SCATTER_PIXELS = 1 << 20


def depth_bounds(scene, block: int, halo: int, *, rows: tuple[int, int] | None = None
                 ) -> tuple[torch.Tensor, torch.Tensor, int]:
    """Near and far depth buffers ``((r1 - r0)·W,)`` of the image rows ``rows=(r0, r1)`` (default:
    all), float64, +inf / -inf where no block projects, and the number of projected blocks. Near is
    a lower bound on the ray parameter ``t`` (camera depth of the nearest corner); far an upper
    bound (farthest corner distance from the eye). See :func:`block_footprints`."""
    fp = block_footprints(scene, block, halo)
    near, far = depth_buffers(scene.camera, fp, (0, scene.camera.height) if rows is None else rows)
    return near, far, len(fp.near)


def depth_buffers(camera, fp: Footprints, rows: tuple[int, int]) -> tuple[torch.Tensor, torch.Tensor]:
    """:func:`depth_bounds`'s buffers ``((r1 - r0)·W,)`` for the image rows ``rows=(r0, r1)`` from
    the blocks' footprints ``fp`` (a frame cast in bands projects its blocks once).

    Each block's rectangle is clipped to the rows and written pixel by pixel (amin / amax, so the
    order does not matter), in scatters of at most :data:`SCATTER_PIXELS` pixels (one block's
    rectangle at least), each padded to its blocks' widest and tallest rectangle (by repeating
    pixels of the block's own rectangle)."""
    w = camera.width
    r_lo, r_hi = rows
    dev = fp.near.device
    near = torch.full(((r_hi - r_lo) * w,), float("inf"), dtype=torch.float64, device=dev)
    far = torch.full(((r_hi - r_lo) * w,), float("-inf"), dtype=torch.float64, device=dev)
    take = ((fp.r1 >= r_lo) & (fp.r0 < r_hi)).nonzero()[:, 0]
    n = len(take)
    if n == 0:
        return near, far
    c0, c1, z_near, t_far = fp.c0[take], fp.c1[take], fp.near[take], fp.far[take]
    r0, r1 = fp.r0[take].clamp_min(r_lo) - r_lo, fp.r1[take].clamp_max(r_hi - 1) - r_lo   # rows in the band
    bw, bh = c1 - c0 + 1, r1 - r0 + 1
    many = n * int(bw.max()) * int(bh.max()) > SCATTER_PIXELS
    if many:  # several scatters: largest rectangles first, so each scatter pads its blocks little
        order = (bw * bh).argsort(descending=True)
        c0, c1, r0, r1, bw, bh, z_near, t_far = (v[order] for v in (c0, c1, r0, r1, bw, bh, z_near, t_far))
    s0 = 0
    while s0 < n:
        s1 = n
        if many:  # the most blocks whose rectangles, padded to their widest and tallest, fit
            padded = torch.cummax(bw[s0:], 0).values * torch.cummax(bh[s0:], 0).values \
                * torch.arange(1, n - s0 + 1, device=dev)
            s1 = s0 + max(1, int((padded <= SCATTER_PIXELS).sum()))
        sl = slice(s0, s1)
        pw, ph = int(bw[sl].max()), int(bh[sl].max())
        # the padding repeats a rectangle's last column and row: amin / amax do not mind the repeats
        cols = torch.minimum(c0[sl, None] + torch.arange(pw, device=dev), c1[sl, None])     # (n, pw)
        rws = torch.minimum(r0[sl, None] + torch.arange(ph, device=dev), r1[sl, None])      # (n, ph)
        flat = (rws.mul_(w)[:, :, None] + cols[:, None, :]).reshape(-1)
        near.scatter_reduce_(0, flat, z_near[sl, None].expand(-1, ph * pw).reshape(-1), reduce="amin")
        far.scatter_reduce_(0, flat, t_far[sl, None].expand(-1, ph * pw).reshape(-1), reduce="amax")
        s0 = s1
    return near, far


class _CoveredPixels:
    """The camera's rays through the pixels ``pixels (M,)`` (flat indices within the image rows
    ``rows=(r0, r1)``, ascending) only, as the one-row image :func:`cast_rays` reads (``rays()``,
    ``near``): PARC casts just the pixels a block covers, from the rows they span."""

    def __init__(self, camera, pixels: torch.Tensor, rows: tuple[int, int]):
        self.camera, self.pixels, self.rows, self.near = camera, pixels, rows, camera.near

    def rays(self, dtype=torch.float64, device=None):
        w = self.camera.width
        if len(self.pixels) == 0:
            empty = torch.empty(1, 0, 3, dtype=dtype, device=device)
            return empty, empty
        first, last = int(self.pixels[0]) // w, int(self.pixels[-1]) // w
        o, d = CameraRows(self.camera, self.rows[0] + first, self.rows[0] + last + 1).rays(dtype=dtype, device=device)
        take = self.pixels.to(o.device) - first * w
        return o.reshape(-1, 3).index_select(0, take)[None], d.reshape(-1, 3).index_select(0, take)[None]


PER_WORKER = 2


def balanced_chunk(n_rays: int, opts: ParcOptions) -> int:
    """Rays per chunk: ``chunk_rays`` at most, and small enough that each worker gets several
    chunks (PARC's rays are few and of unequal length: three chunks on two workers leave one idle
    a third of the time)."""
    workers = torch.get_num_threads() if opts.workers is None else int(opts.workers)
    if workers <= 1:
        return opts.chunk_rays
    return max(1, min(opts.chunk_rays, -(-n_rays // (PER_WORKER * workers))))


#: an image of at most this many pixels (512²) is one band; a larger one is bounded, cast and
#: marched in bands of :data:`BAND_PIXELS` pixels of rows, one at a time, so its rays' set-up (about
#: 0.3 kB a covered ray) and its depth buffers are a band's, not the image's: ≈ 10 MB per band,
#: the ray caster's band (bands of 2^18 pixels held ≈ 80 MB, over the frame's working set)
ONE_BAND_PIXELS = 1 << 18
BAND_PIXELS = 1 << 15


def bounded_rays(scene, step: float, footprints: Footprints, rows: tuple[int, int]):
    """The rays of the image rows ``rows=(r0, r1)`` that some projected block covers, clipped to
    the depth buffers' bounds snapped outward to lattice cell boundaries (a :class:`RaySet`), and
    the number of covered pixels."""
    vol, cam = scene.volume, scene.camera
    near, far = depth_buffers(cam, footprints, rows)
    covered = torch.isfinite(near).nonzero()[:, 0]                         # within the rows
    rays = cast_rays(_CoveredPixels(cam, covered, rows), vol, step, dtype=torch.float64, device=vol.data.device)
    local = covered.index_select(0, rays.pixel)
    # snap outward to lattice cell boundaries so the samples kept have brute force's weights
    lo = (torch.floor(near.index_select(0, local) / step + 0.5) - 0.5) * step
    hi = (torch.floor(far.index_select(0, local) / step + 0.5) + 0.5) * step
    t0_, t1_ = torch.maximum(rays.t_near, lo), torch.minimum(rays.t_far, hi)
    keep = (t0_ <= t1_).nonzero()[:, 0]
    if len(keep) < len(local):
        local, t0_, t1_ = local.index_select(0, keep), t0_.index_select(0, keep), t1_.index_select(0, keep)
        rays.origin, rays.direction = rays.origin.index_select(0, keep), rays.direction.index_select(0, keep)
    rays.pixel, rays.height, rays.width = local + rows[0] * cam.width, cam.height, cam.width
    rays.t_near, rays.t_far = t0_, t1_
    rays.k_first = torch.floor(t0_ / step + 0.5).to(torch.int64)
    rays.count = (torch.floor(t1_ / step + 0.5).to(torch.int64) - rays.k_first + 1).clamp_min(1)
    return rays, len(covered)


#: the fewest samples a ray that PARC's bounds may leave in empty space (:func:`leap_gain`) for
#: skipping's leaps to run between the bounds: a stretch walk costs about 24 samples' time a ray
#: (1-thread process time: 64³ → 128² bench scenes and the 256³ → 512² blob, where the default
#: block 4 at step 0.5, ~28 samples a ray, saved 13-41% of the samples and ran 1.0-1.36x slower;
#: at 55 samples a ray, distance leaps ran 0.81-1.05x PARC's frame)
PARC_LEAP_GAIN = 32


def leap_gain(volume, opts: ParcOptions) -> float:
    """Samples per ray that skipping's leaps can at most remove between PARC's bounds on the alpha
    fast path (:func:`~toolkit.methods.raycast.sources.dense_path`, where each ray samples one
    stretch): the bounds come from blocks of ``opts.block`` cells that hold something visible,
    so at each end of a ray at most a block's diagonal lies in empty space,
    ``2 · block · |spacing| / (step · min_spacing)``, for the distance field (over cells); 0 for
    the octree, whose finest blocks are PARC's own: it finds little that the bounds leave."""
    if opts.skipping == "octree":
        return 0.0
    diagonal = opts.block * sum(s * s for s in volume.spacing) ** 0.5
    return 2.0 * diagonal / (opts.step * volume.min_spacing)


def render(scene, opts: ParcOptions, stats):
    vol, cam = scene.volume, scene.camera
    step = opts.step * vol.min_spacing
    stats.ran("skipping")
    if opts.skipping is not None and dense_path(scene, opts) and leap_gain(vol, opts) < PARC_LEAP_GAIN:
        # the leaps would cost more than the few samples they can remove: PARC's bounds alone
        stats.counters["skipping_fallback"] = 1
        opts = replace(opts, skipping=None)
    # blocks bound what the filter interpolates: the samples, or the prefiltered coefficients
    halo = rec.halo_of(opts.filter)
    bounds = bounding_scene(scene, opts.filter)
    key = acceleration.occupancy_key(scene.transfer, scene.compositing, opts.block, halo)
    stats.timed_build(bounds.volume, key, lambda: acceleration.occupancy(bounds.volume, scene.transfer,
                                                                         scene.compositing, opts.block, halo))
    footprints = block_footprints(bounds, opts.block, halo)
    bands = [(0, cam.height)] if cam.height * cam.width <= ONE_BAND_PIXELS else \
        row_bands(cam.height, cam.width, BAND_PIXELS)
    if len(bands) > 1:  # the frame's work budget from every band's rays, before any is marched
        check_bands_work((bounded_rays(scene, step, footprints, rows)[0] for rows in bands), opts.max_samples,
                         stats.method or "parc")
    canvas, plan, covered = Canvas.empty(scene), make_plan(scene), 0
    for rows in bands:
        rays, n_covered = bounded_rays(scene, step, footprints, rows)
        if len(bands) == 1:
            check_ray_work(rays, opts.max_samples, stats.method or "parc")
        chunk = balanced_chunk(len(rays), opts)
        canvas.march(scene, opts if chunk == opts.chunk_rays else replace(opts, chunk_rays=chunk), stats, rays, plan,
                     bounded=True)
        covered += n_covered
    image, alpha, depth = canvas.finish(scene, stats)
    stats.counters.update({"blocks_projected": len(footprints.near), "pixels_covered": covered,
                           "rays_bounded_out": cam.height * cam.width - stats.counters["rays"]})
    return image, alpha, depth


register(MethodSpec("parc", ParcOptions, render, supports, "hybrid",
                    "PARC: projected non-empty blocks bound the rays in near/far depth buffers",
    sweeps={"step": (1.0, 0.25, 0.125), "filter": ("nearest", "cubic_bspline", "cubic_bspline_interp",
                                                   "quintic_bspline_interp"),
            "classification": ("post", "pre", "pre_weighted"), "early_termination": (0.999, 0.99, 0.95),
            "skipping": ("octree", "distance", "auto"), "block": (2, 8)},
    combos=({"step": 0.25, "early_termination": 0.99, "skipping": "distance"},
            {"step": 0.25, "filter": "cubic_bspline_interp", "gradient": "filter", "early_termination": 0.99},
            {"step": 0.33, "filter": "cubic_bspline_interp", "gradient": "filter", "early_termination": 0.99},
            {"step": 0.36, "filter": "cubic_bspline_interp", "gradient": "filter", "early_termination": 0.95}),
    quick_sweeps={"step": (1.0, 0.25), "skipping": ("distance",), "early_termination": (0.99,)},
))
