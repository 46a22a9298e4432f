"""Empty-space skipping for the ray caster: rays leap along their own sample lattice.

A skipper moves each live ray's cursor (its next lattice sample) past empty space before a run of
samples is taken. Leaps land on lattice points, so every sample that is taken is one brute force
takes too (same position, same weight); only samples of empty space — zero opacity — are left out.

- :class:`OctreeSkipper` (slide 40): find the coarsest empty block of the occupancy pyramid that
  holds the ray's current point and jump to its exit.
- :class:`DistanceSkipper` (slide 41): the distance field bounds the distance to anything
  non-empty; jump that far.
"""
from __future__ import annotations

import math

import torch

from .. import acceleration


class _Skipper:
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
        self.occ = acceleration.occupancy(vol, scene.transfer, scene.compositing, block, halo)

    def position(self, ray, cursor):
        """The cursor sample's ``t`` and a probe point just past it: the block the ray moves into
        there is the one whose emptiness decides the leap (the sample itself lies in its closure)."""
        t = ((self.rays.k_first[ray] + cursor).to(torch.float64) * self.step).clamp(
            self.rays.t_near[ray].to(torch.float64), self.rays.t_far[ray].to(torch.float64))
        probe = t + 1e-6 * self.step
        return t, self.o[ray] + probe[:, None] * self.d[ray]

    def leap(self, ray: torch.Tensor, cursor: torch.Tensor, counters: dict) -> torch.Tensor:
        """New cursors ``(R,)`` for rays ``ray (R,)`` at ``cursor (R,)``; counts the work saved."""
        count = self.rays.count[ray]
        active = cursor < count
        for _ in range(self.max_leaps):
            idx = active.nonzero()[:, 0]
            if len(idx) == 0:
                break
            t, p = self.position(ray[idx], cursor[idx])
            t_exit = self.exit(ray[idx], t, p)
            if t_exit is None:
                break
            # every lattice sample up to the exit lies in the closed empty block: skip them all
            k_new = torch.floor(t_exit / self.step - 1e-9).to(torch.int64) + 1 - self.rays.k_first[ray[idx]]
            k_new = torch.where(t_exit > t, k_new, cursor[idx])
            k_new = torch.minimum(k_new, count[idx])
            moved = k_new > cursor[idx]
            if not bool(moved.any()):
                break
            gain = (k_new - cursor[idx]).clamp_min(0)
            counters["samples_skipped"] = counters.get("samples_skipped", 0) + int(gain.sum())
            counters["leaps"] = counters.get("leaps", 0) + int(moved.sum())
            cursor = cursor.clone()
            cursor[idx] = torch.maximum(cursor[idx], k_new)
            active = torch.zeros_like(active)
            active[idx[moved]] = True
            active &= cursor < count
        return cursor

    def block_of(self, p, level):
        """Block indices ``(R, 3)`` (x, y, z) of index-space points at pyramid ``level``."""
        size = self.block * (2 ** level)
        occ = self.occ[level]
        n = torch.tensor([occ.shape[2], occ.shape[1], occ.shape[0]])
        b = torch.floor(p / size).to(torch.int64)
        return torch.minimum(b.clamp_min(0), n - 1)


class OctreeSkipper(_Skipper):
    def exit(self, ray, t, p):
        """Exit ``t`` of the coarsest empty block holding each point (``t`` itself where none is empty)."""
        best_size = torch.zeros(len(t), dtype=torch.float64)
        best_block = torch.zeros(len(t), 3, dtype=torch.int64)
        found = torch.zeros(len(t), dtype=torch.bool)
        for level in range(len(self.occ) - 1, -1, -1):
            b = self.block_of(p, level)
            occ = self.occ[level]
            empty = ~occ[b[:, 2], b[:, 1], b[:, 0]] & ~found
            best_size = torch.where(empty, torch.tensor(float(self.block * 2 ** level), dtype=torch.float64), best_size)
            best_block = torch.where(empty[:, None], b, best_block)
            found |= empty
        if not bool(found.any()):
            return None
        lo = best_block.to(torch.float64) * best_size[:, None]
        hi = torch.minimum(lo + best_size[:, None], self.dims - 1)
        d = self.d[ray]
        far = torch.where(d > 0, hi, lo)
        safe = torch.where(d == 0, torch.ones_like(d), d)
        dt = torch.where(d == 0, torch.full_like(d, math.inf), (far - p) / safe).amin(1).clamp_min(0)
        return torch.where(found, t + dt, t)


class DistanceSkipper(_Skipper):
    """Leaps by a distance field over cells (block size 1: the tightest bound; the EDT is built
    once per volume, TF and operator)."""

    def __init__(self, scene, rays, halo: int, block: int, max_leaps: int = 32):
        super().__init__(scene, rays, halo, 1, max_leaps)
        self.dist = acceleration.distance_field(scene.volume, scene.transfer, scene.compositing, 1, halo)

    def exit(self, ray, t, p):
        """``t`` plus the distance field's safe leap at each point (world units; directions are unit)."""
        b = self.block_of(p, 0)
        leap = self.dist[b[:, 2], b[:, 1], b[:, 0]]
        if not bool((leap > 0).any()):
            return None
        return t + torch.minimum(leap, torch.full_like(leap, 1e30))
