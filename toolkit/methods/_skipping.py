"""Empty-space skipping for the ray caster: rays leap along their own sample lattice.

A skipper moves each live ray's cursor (its next lattice sample) past empty space before a run of
samples is taken. Leaps land on lattice points, so every sample that is taken is one brute force
takes too (same position up to float32 rounding of its coordinates, same weight); only samples of
empty space — zero opacity — are left out.

- :class:`OctreeSkipper` (slide 40): find the coarsest empty block of the occupancy pyramid that
  holds the ray's current point and jump to its exit.
- :class:`DistanceSkipper` (slide 41): the distance field bounds the distance to anything
  non-empty; jump that far.
"""
from __future__ import annotations

import copy
import math

import torch

from .. import acceleration
from ..camera import ray_box

#: the fewest samples a ray's last leap of :meth:`_Skipper.interval`'s walk skipped for it to leap
#: again: a leap costs about as much time as this many samples of the march (1-thread process time,
#: 64³ → 128² frames: ~0.2 ms a round of the walk's ~40 small tensor ops plus 15-25 ns a ray, a
#: trilinear sample ~40 ns), and the leaps of a ray that nears matter shrink (the distance field's
#: geometrically). Decided per ray. The distance field's rule only: the octree's leaps are quantised
#: by its blocks (a short leap over the rest of a small block is often followed by a long one over a
#: coarser block; with the rule its 256³ → 512² frame took 17% more samples, no less time)
LEAP_COST_SAMPLES = 4


class _Skipper:
    """Common set-up: rays in index space (float64), a flat lookup of level-0 blocks."""

    min_run = 8  # the fewest samples per run between leaps (longer runs: fewer leaps, more empty samples)
    #: the fewest samples a leap of the stretch walk skips for the ray to leap again (0: no such rule)
    leap_cost = 0

    def __init__(self, scene, rays, halo: int, block: int, max_leaps: int = 8):
        vol = scene.volume
        self.rays = rays
        self.block = block
        self.max_leaps = max_leaps
        sp = torch.tensor(vol.spacing, dtype=torch.float64)
        org = torch.tensor(vol.origin, dtype=torch.float64)
        self.o = (rays.origin.to(torch.float64) - org) / sp      # index space, (N, 3) x, y, z
        self.d = rays.direction.to(torch.float64) / sp
        self.dims = torch.tensor(vol.dims, dtype=torch.float64)   # W, H, D
        self.step = rays.step
        self.k_first = rays.k_first
        self.t_near, self.t_far = rays.t_near.to(torch.float64), rays.t_far.to(torch.float64)
        self.occ = acceleration.occupancy(vol, scene.transfer, scene.compositing, block, halo)
        # a run after a leap may overshoot into empty space by up to its length: a length in
        # proportion to the volume keeps that a fixed share of a ray while leaps get rarer
        # (256³ → 512²: runs of 42 make octree skipping 3x faster than runs of 8)
        self.run_samples = max(self.min_run, max(vol.dims) // 6)
        nz, ny, nx = self.occ[0].shape
        self.n_blocks = torch.tensor([nx, ny, nz])
        self.strides = torch.tensor([1, nx, nx * ny])
        self._strides_f = self.strides.to(torch.float64)
        self._block_lo = torch.zeros(3, dtype=torch.float64)
        self._block_hi = (self.n_blocks - 1).to(torch.float64)
        # index-space box (x, y, z) around the occupied level-0 blocks: no ray sees anything outside it
        self.box = vol.cached(("occupied_box", block, halo, scene.transfer.key, scene.compositing.key),
                              lambda: occupied_box(self.occ[0], block, self.dims))

    def subset(self, index: torch.Tensor, rays) -> "_Skipper":
        """This skipper for the rays ``index (M,)`` of its ray set alone, ``rays`` (that set's
        ``subset(index)``): its per-ray arrays taken, the rest shared."""
        out = copy.copy(self)
        take = torch.index_select
        out.rays = rays
        out.o, out.d, out.k_first, out.t_near, out.t_far = (take(x, 0, index) for x in (
            self.o, self.d, self.k_first, self.t_near, self.t_far))
        return out

    def interval(self, ray: torch.Tensor, count: torch.Tensor, counters: dict, max_leaps: int = 8):
        """The stretch ``[k0, k1)`` ``(R,)`` of each ray's lattice (``ray (R,)``, ``count (R,)``
        samples) from its first to its last sample outside empty blocks: leaps forward from the
        first sample and backward from the last, up to ``max_leaps`` each (fewer leave more
        samples, never fewer; a ray whose leap skipped fewer than ``leap_cost`` samples
        (:data:`LEAP_COST_SAMPLES` for the distance field) leaps no more: the next would cost more
        than it saves). An empty ray gets ``k0 == k1``;
        counts the work saved."""
        k0, last = self.box_interval(ray, count)
        few = max(1, len(ray) // 256)  # a tail of fewer leaping rays is not worth another round
        # forward: k0 moves to the first sample that may be seen
        leaps, _ = self._walk(ray, k0, count, 1.0, max_leaps, few, worth=True)
        # backward: last moves to the last sample that may be seen, never before k0
        last = torch.maximum(last, k0)
        back, _ = self._walk(ray, last, k0, -1.0, max_leaps, few, worth=True)
        # a ray with no sample left (k0 == count: it misses the occupied box, or leaps past its
        # end) gets the empty stretch k1 == k0, not one sample past its lattice
        k1 = torch.minimum(last + 1, count)
        k1 = torch.maximum(k1, k0)
        counters["samples_skipped"] = counters.get("samples_skipped", 0) + int((count - (k1 - k0)).sum())
        counters["leaps"] = counters.get("leaps", 0) + leaps + back
        return k0, k1

    def box_interval(self, ray: torch.Tensor, count: torch.Tensor):
        """Per ray ``(R,)``: the first sample ``k0`` and the last one ``last`` inside the box around
        the occupied blocks (``k0 = count`` for a ray that misses it): the samples before and
        after lie in empty space. Sample ``k`` sits at ``clamp((k_first + k)·Δ, t_near, t_far)``."""
        take = torch.index_select
        if self.box is None:
            return count.clone(), count - 1
        tn, tf = take(self.t_near, 0, ray), take(self.t_far, 0, ray)
        t_in, t_out = ray_box(take(self.o, 0, ray), self.directions(ray), *self.box)
        t_in, t_out = t_in - 1e-6 * self.step, t_out + 1e-6 * self.step   # rounding: keep the boundary
        kf = take(self.k_first, 0, ray).to(torch.float64)
        miss = (t_in > t_out) | (t_in > tf) | (t_out < tn)
        k0 = torch.ceil(t_in / self.step - kf).clamp(0, None)
        k0 = torch.where(tn >= t_in, 0, k0)
        last = torch.floor(t_out / self.step - kf)
        last = torch.where(tf <= t_out, (count - 1).to(torch.float64), last)
        k0 = torch.minimum(k0.to(torch.int64), count)
        last = torch.minimum(last.clamp(-1, None).to(torch.int64), count - 1)
        return torch.where(miss, count, k0), torch.where(miss, count - 1, last)

    def _walk(self, ray: torch.Tensor, k: torch.Tensor, bound: torch.Tensor, sign: float, max_leaps: int,
              few: int = 1, worth: bool = False) -> tuple[int, int]:
        """Move the lattice cursors ``k (R,)`` of rays ``ray (R,)`` over empty blocks, in place:
        forward (``sign`` 1) up to ``bound (R,)`` (the lattice's end, exclusive: ``count``), or
        backward (``sign`` -1) down to ``bound`` (a first sample that stays), up to ``max_leaps``
        rounds, stopping once fewer than ``few`` rays still move (with ``worth``, a ray whose leap
        skipped fewer than ``leap_cost`` samples stops there). Returns (leaps, samples
        skipped).

        Sample ``k`` sits at ``t = clamp((k_first + k)·Δ, t_near, t_far)``; the block whose
        emptiness decides a leap is the one the ray moves into there, found at a probe just past
        ``t`` (just before it, backward): the sample itself lies in its closure. Each round works
        on the rays that still move, their constants carried along (compacted) rather than
        gathered from the whole frame's again."""
        take = torch.index_select
        fwd = sign > 0
        pos = ((k < bound) if fwd else (k > bound)).nonzero()[:, 0]   # rows of k that may move
        r = take(ray, 0, pos)
        c, lim = take(k, 0, pos), take(bound, 0, pos)
        kf = take(self.k_first, 0, r)
        tn, tf = take(self.t_near, 0, r), take(self.t_far, 0, r)
        o, d = take(self.o, 0, r), self.directions(r)
        inv = self.reciprocal(d)
        skipped = leaps = 0
        step = self.step
        for _ in range(max_leaps):
            if len(pos) < few:
                break
            t = torch.minimum(torch.maximum((kf + c).to(torch.float64) * step, tn), tf)
            p = torch.addcmul(o, (t + sign * 1e-6 * step)[:, None], d)
            t_new = self.exit(t, p, inv, sign)
            if t_new is None:
                break
            # every lattice sample between t and t_new lies in the closed empty block: skip them all
            if fwd:
                k_new = torch.minimum(torch.floor(t_new / step - 1e-9).to(torch.int64) + 1 - kf, lim)
                moved = (t_new > t) & (k_new > c)
            else:
                k_new = torch.maximum(torch.floor(t_new / step + 1e-9).to(torch.int64) - kf, lim)
                moved = (t_new < t) & (k_new < c)
            m = moved.nonzero()[:, 0]
            if len(m) == 0:
                break
            km = take(k_new, 0, m)
            gained = (km - take(c, 0, m)).abs_()
            skipped += int(gained.sum())
            leaps += len(m)
            k[take(pos, 0, m)] = km
            going = km != take(lim, 0, m)                                  # moved, and not at the bound yet
            if worth and self.leap_cost:  # and the leap paid: the next one may too
                going &= gained >= self.leap_cost
            keep = take(m, 0, going.nonzero()[:, 0])
            pos, c, lim, kf, tn, tf, o = (take(x, 0, keep) for x in (pos, k_new, lim, kf, tn, tf, o))
            d = take(d, 0, keep)
            if inv is not None:
                inv = take(inv, 0, keep)
        return leaps, skipped

    def directions(self, ray: torch.Tensor) -> torch.Tensor:
        """Index-space directions ``(R, 3)`` of rays ``ray (R,)``."""
        return torch.index_select(self.d, 0, ray)

    def reciprocal(self, d):
        """What :meth:`exit` needs of the index-space directions ``d (R, 3)`` besides the points:
        nothing here (the distance field's leaps do not depend on the direction)."""
        return None

    def leap(self, ray: torch.Tensor, cursor: torch.Tensor, counters: dict) -> torch.Tensor:
        """New cursors ``(R,)`` for rays ``ray (R,)`` at ``cursor (R,)``; counts the work saved."""
        count = torch.index_select(self.rays.count, 0, ray)
        cursor = cursor.clone()
        leaps, skipped = self._walk(ray, cursor, count, 1.0, self.max_leaps)
        counters["samples_skipped"] = counters.get("samples_skipped", 0) + skipped
        counters["leaps"] = counters.get("leaps", 0) + leaps
        return cursor

    def flat_block(self, p):
        """Flat level-0 block index ``(R,)`` of index-space points ``p (R, 3)``."""
        # in float64 (exact: block indices and flat indices are integers far below 2^53), clamped
        # in one op and combined by a matrix-vector product: a sum over a dimension of 3 is a slow
        # reduction here
        b = torch.floor(p if self.block == 1 else p / self.block)
        b = torch.clamp(b, self._block_lo, self._block_hi)
        return torch.mv(b, self._strides_f).to(torch.int64)


def occupied_box(occ: torch.Tensor, block: int, dims: torch.Tensor):
    """Index-space corners ``(lo, hi)`` ``(3,)`` (x, y, z) of the box around the occupied blocks of
    ``occ (nz, ny, nx)`` (blocks of ``block`` cells, clamped to ``dims - 1``), or None if none is."""
    axes = [occ.any(dim=d) for d in ((0, 1), (0, 2), (1, 2))]   # x, y, z: any occupied block per index
    if not bool(axes[0].any()):
        return None
    first = torch.tensor([float(a.nonzero()[0, 0]) for a in axes], dtype=torch.float64)
    last = torch.tensor([float(a.nonzero()[-1, 0]) for a in axes], dtype=torch.float64)
    return first * block, torch.minimum((last + 1) * block, dims - 1)


class OctreeSkipper(_Skipper):
    """Per level-0 block, the coarsest pyramid level whose block around it is empty (-1: the
    block is occupied), so a leap costs one lookup instead of a walk down the levels."""

    def __init__(self, scene, rays, halo: int, block: int, max_leaps: int = 8):
        super().__init__(scene, rays, halo, block, max_leaps)
        self.coarsest = scene.volume.cached(("coarsest_empty_level", block, halo, scene.transfer.key,
                                             scene.compositing.key),
                                            lambda: coarsest_empty_level(self.occ)).reshape(-1)
        # the edge in cells of a level's blocks, by level + 1, negated for -1 (occupied): the lookup
        # into the int8 table stays in cache, a table of sizes would be eight times larger
        levels = torch.arange(-1, 64, dtype=torch.float64)
        self.level_size = torch.where(levels >= 0, block * torch.pow(2.0, levels.clamp_min(0)), -float(block))

    def reciprocal(self, d):
        """``1 / d`` ``(R, 3)`` (±inf where a component is 0): the leaps' slab distances are products."""
        return torch.reciprocal(d)

    def exit(self, t, p, inv, sign: float = 1.0):
        """Exit ``t (R,)`` of the coarsest empty block holding each point ``p (R, 3)`` (``t`` itself
        where none is empty), moving along the index-space directions whose reciprocals are
        ``inv (R, 3)`` (:meth:`reciprocal`; ``sign`` -1: against them, the block's entry)."""
        size = self.level_size.take(self.coarsest.take(self.flat_block(p)).to(torch.int64).add_(1))
        empty = size > 0
        if not bool(empty.any()):
            return None
        size = size.abs_()[:, None]                                                    # (R, 1)
        lo = torch.floor(p / size).mul_(size)
        # the face the ray leaves by on each axis: the block's far side (clamped to the volume) along
        # the direction, its near side against it; a zero component gives ±inf or NaN below: never
        ahead = inv > 0 if sign > 0 else inv < 0
        far = torch.where(ahead, torch.minimum(lo + size, self.dims - 1), lo)
        gap = far.sub_(p) if sign > 0 else p - far
        dt = gap.mul_(inv).nan_to_num_(nan=math.inf, posinf=math.inf, neginf=math.inf).amin(1).clamp_min_(0)
        return torch.where(empty, t + sign * dt, t)


def coarsest_empty_level(occ: list) -> torch.Tensor:
    """``(nz, ny, nx)`` int8 over level-0 blocks: the highest level ``L`` whose block containing it
    is empty (``occ[L]`` False), or -1 where the level-0 block itself is occupied."""
    shape = occ[0].shape
    out = torch.full(shape, -1, dtype=torch.int8)
    for level, o in enumerate(occ):
        f = 2 ** level
        up = (~o).repeat_interleave(f, 0).repeat_interleave(f, 1).repeat_interleave(f, 2)
        up = up[:shape[0], :shape[1], :shape[2]]
        out = torch.where(up, torch.tensor(level, dtype=torch.int8), out)  # coarser levels win
    return out


class DistanceSkipper(_Skipper):
    """Leaps by a distance field over cells (block size 1: the tightest bound; the EDT is built
    once per volume, TF and operator)."""

    min_run = 16  # a leap is one lookup: cheaper, so runs may be longer
    # near matter its leaps shrink geometrically: a short one says the next is shorter still
    leap_cost = LEAP_COST_SAMPLES

    def __init__(self, scene, rays, halo: int, block: int, max_leaps: int = 32):
        super().__init__(scene, rays, halo, 1, max_leaps)
        self.dist = acceleration.distance_field(scene.volume, scene.transfer, scene.compositing, 1, halo).reshape(-1)

    def exit(self, t, p, inv=None, sign: float = 1.0):
        """``t (R,)`` plus (``sign`` -1: minus) the distance field's safe leap at each point
        ``p (R, 3)`` (world units; directions are unit, so they are not needed: ``inv`` is None)."""
        leap = self.dist.take(self.flat_block(p))
        if not bool((leap > 0).any()):
            return None
        return t + sign * leap.clamp_max(1e30)
