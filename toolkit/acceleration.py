"""Acceleration structures: a min/max block pyramid, its occupancy under a TF, a distance field.

Blocks are ``block`` cells wide along each axis (block ``b`` covers grid points
``b·block .. (b+1)·block`` inclusive, so every trilinear cell lies in exactly one block). Level 0
holds the blocks; level ``L + 1`` merges 2×2×2 blocks of level ``L`` (an octree stored as a
pyramid). All are cached on the volume: the pyramid per volume, occupancy per TF and operator.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F


@dataclass
class MinMaxPyramid:
    """``mins[L]``, ``maxs[L]``: ``(nz, ny, nx)`` value ranges of the blocks of level ``L``."""
    block: int
    mins: list
    maxs: list

    @property
    def levels(self) -> int:
        return len(self.mins)


def _block_axis(n: int, block: int, halo: int) -> torch.Tensor:
    """Grid indices ``(nb·block + 1 + 2·halo,)`` of one axis's blocks, from ``-halo`` to
    ``nb·block + halo`` (nb ≥ 1 blocks), clamped into ``0 .. n-1``: replicate padding, so a block
    past the grid's end, or a halo beyond it, repeats the edge sample."""
    nb = max(1, math.ceil((n - 1) / block))
    return torch.arange(-halo, nb * block + halo + 1).clamp(0, n - 1)


#: grid samples per slab of level-0 blocks (the pooling's working set: a few slabs of the volume,
#: not float64 copies of all of it)
SLAB_SAMPLES = 1 << 21


def build_pyramid(volume, block: int = 8, *, halo: int = 0) -> MinMaxPyramid:
    """Min/max pyramid of ``volume.data``; ``halo`` widens every block by that many samples (for
    filters whose support reaches beyond the cell, e.g. 1 for cubic filters).

    Level 0 is pooled slab by slab (whole blocks along z) in the data's own dtype, whose min and
    max are exact, and stored as float64."""
    data = volume.data
    if not data.is_floating_point():
        data = data.to(torch.float32)
    zi, yi, xi = (_block_axis(n, block, halo).to(data.device) for n in data.shape)
    k = block + 1 + 2 * halo
    per_slab = max(1, SLAB_SAMPLES // (block * len(yi) * len(xi)))
    n_blocks = (len(zi) - 1 - 2 * halo) // block
    mns, mxs = [], []
    for b0 in range(0, n_blocks, per_slab):
        b1 = min(n_blocks, b0 + per_slab)
        slab = data.index_select(0, zi[b0 * block:b1 * block + 1 + 2 * halo])
        slab = slab.index_select(1, yi).index_select(2, xi)[None, None]
        mxs.append(F.max_pool3d(slab, kernel_size=k, stride=block)[0, 0])
        mns.append(-F.max_pool3d(slab.neg_(), kernel_size=k, stride=block)[0, 0])
    mins, maxs = [torch.cat(mns).to(torch.float64)], [torch.cat(mxs).to(torch.float64)]
    while max(mins[-1].shape) > 1:
        mins.append(-F.max_pool3d(-mins[-1][None, None], 2, 2, ceil_mode=True)[0, 0])
        maxs.append(F.max_pool3d(maxs[-1][None, None], 2, 2, ceil_mode=True)[0, 0])
    return MinMaxPyramid(block, mins, maxs)


def pyramid(volume, block: int = 8, halo: int = 0) -> MinMaxPyramid:
    """The cached :func:`build_pyramid`."""
    return volume.cached(("minmax_pyramid", block, halo), lambda: build_pyramid(volume, block, halo=halo))


def block_occupancy(pyr: MinMaxPyramid, transfer, compositing) -> list:
    """``occupied[L]``: bool ``(nz, ny, nx)`` per level; a block is empty (False) when nothing in it
    can contribute: for alpha compositing, the TF's opacity is zero over the block's value range
    (widened by one lookup-table cell, so the fast path's table interpolation is covered too); for
    first hit, the threshold lies above the block's maximum."""
    lo, hi = pyr.mins[0], pyr.maxs[0]
    if compositing.name == "first_hit":
        occ = hi >= compositing.threshold
    elif compositing.name == "alpha":
        shape = lo.shape
        pad = 0.0
        if hasattr(transfer, "domain"):
            d0, d1 = transfer.domain
            pad = (d1 - d0) / max(getattr(transfer, "lut_size", 1) - 1, 1)
        # in chunks: a TF's bound may build (blocks, nodes) tables, too big at once for millions of blocks
        amax = torch.cat([transfer.max_opacity_in_range(a - pad, b + pad)
                          for a, b in zip(lo.reshape(-1).split(1 << 16), hi.reshape(-1).split(1 << 16))])
        occ = (amax > 0).reshape(shape)
    else:
        raise ValueError(f"empty-space skipping applies to alpha and first_hit compositing, not {compositing.name}")
    levels = [occ]
    while max(levels[-1].shape) > 1:
        levels.append(F.max_pool3d(levels[-1][None, None].to(torch.float32), 2, 2, ceil_mode=True)[0, 0] > 0)
    return levels


def filter_halo(filter: str) -> int:
    """Cells a reconstruction filter reaches beyond its sample's own cell: a block is empty for
    a filter only if its min/max range, widened by this halo, is transparent (cubic filters reach
    one cell further than trilinear and nearest, the quintic two)."""
    from .reconstruction import halo_of  # the filters' own table: one place to add a filter
    return halo_of(filter)


def occupancy_key(transfer, compositing, block: int, halo: int) -> tuple:
    """The cache key of :func:`occupancy` (so callers can tell a first build from a reuse)."""
    return ("occupancy", block, halo, transfer.key, compositing.key)


def distance_field_key(transfer, compositing, block: int, halo: int) -> tuple:
    """The cache key of :func:`distance_field`."""
    return ("distance_field", block, halo, transfer.key, compositing.key)


def occupancy(volume, transfer, compositing, block: int = 8, halo: int = 0) -> list:
    """The cached :func:`block_occupancy` of the volume's pyramid."""
    key = occupancy_key(transfer, compositing, block, halo)
    return volume.cached(key, lambda: block_occupancy(pyramid(volume, block, halo), transfer, compositing))


def distance_field(volume, transfer, compositing, block: int = 1, halo: int = 0) -> torch.Tensor:
    """Per block ``(nz, ny, nx)`` float64 (cells by default: ``block=1``): a lower bound (world
    units) on the distance from any point of the block to any non-empty block; 0 for non-empty
    blocks, inf if all are empty.

    Euclidean distance transform of the block grid (centre to centre, anisotropic block sizes),
    minus one block diagonal so the bound holds for every point of both blocks.
    """
    def build():
        from scipy.ndimage import distance_transform_edt

        occ = occupancy(volume, transfer, compositing, block, halo)[0]
        size = [block * s for s in (volume.spacing[2], volume.spacing[1], volume.spacing[0])]  # z, y, x
        if not bool(occ.any()):
            return torch.full(occ.shape, math.inf, dtype=torch.float64)
        edt = distance_transform_edt((~occ).numpy(), sampling=size)
        diag = math.sqrt(sum(s * s for s in size))
        dist = torch.as_tensor(edt, dtype=torch.float64) - diag
        return torch.where(occ, torch.zeros_like(dist), dist.clamp_min(0))
    return volume.cached(distance_field_key(transfer, compositing, block, halo), build)
