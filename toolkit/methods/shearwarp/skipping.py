"""Empty-space skipping per chunk of planes and tile of the intermediate image (summed-area tables
of non-transparent cells), and early ray termination per tile."""
from __future__ import annotations

import math

import torch
import torch.nn.functional as F

from .factorization import _Factor
from .slices import _lut_bins, _lut_table

# slices per slab of the occupancy build (its working set: a few slices)
_OCC_SLAB = 16
# entries of a frame's occupancy tables (int32) beyond which their cells are taken in blocks (a
# 512³ volume's 64 chunks of 512² cells would be 64 MiB; a 256³ volume's stay whole)
_OCC_MAX = 1 << 22


def _opaque_between(scene, opts, kind: str, device):
    """A test ``occupied(lo, hi)`` (tensors of LUT coordinates, or pre-classified α) -> bool: is the
    TF non-zero anywhere in ``[lo, hi]`` (post: any opaque LUT row between the two coordinates'
    rows), or ``hi > 0`` (pre: the largest α)."""
    if kind != "lut":
        return lambda lo, hi: hi > 0
    base = _lut_table(scene, opts, torch.float64)
    opaque = (base[:, 3] < 0).to(torch.int32)
    prefix = torch.cat([torch.zeros(1, dtype=torch.int32), torch.cumsum(opaque, 0, dtype=torch.int32)]).to(device)
    top = len(prefix) - 2

    def occupied(lo, hi):           # any opaque LUT row in [row(lo), row(hi)]
        i0 = lo.to(torch.int64).clamp_(0, top)
        i1 = hi.to(torch.int64).clamp_(0, top)
        return (prefix[i1 + 1] - prefix[i0]) > 0
    return occupied


def _transparent_faces(scene, opts, fac, src, stats):
    """Which of the box's six faces (in :func:`.slices._face_atlas` order) are transparent
    everywhere: ``(6,)`` bool, or None where that is not known (per-sample TFs). A ray's end
    sample on such a face adds nothing (transmittance 1, colour 0), so it is not taken. A face is
    transparent when no opaque LUT row lies between its smallest and largest coordinate (widened
    by a rounding margin; bilinear samples never leave that range), or its largest α is 0."""
    if src.kind not in ("lut", "rgba") or src.sampler is not None:   # (smooth filters overshoot)
        return None
    stack = src.stack
    key = ("shearwarp", "transparent_faces", src.kind, fac.slice_axis, _lut_bins(scene, opts), scene.transfer.key,
           stack.dtype)

    def build():
        ch = stack[:, 3] if src.kind == "rgba" else stack[:, 0]             # (slices, rows, columns)
        faces = (ch[:, :, 0], ch[:, :, -1], ch[:, 0, :], ch[:, -1, :], ch[0], ch[-1])
        lo = torch.stack([f.min() for f in faces]).to(torch.float64)
        hi = torch.stack([f.max() for f in faces]).to(torch.float64)
        if src.kind == "lut":       # a bilinear sample may round across a bin edge
            lo, hi = lo - 1e-3 * (1 + lo.abs()), hi + 1e-3 * (1 + hi.abs())
        return ~_opaque_between(scene, opts, src.kind, stack.device)(lo, hi)

    return stats.cached(scene.volume, key, build)


def _occupancy_block(chunks: int, n_b: int, n_a: int) -> int:
    """Cells per side of the occupancy tables' blocks: 1, or the smallest power of 2 that keeps the
    tables within ``_OCC_MAX`` entries."""
    f = 1
    while f < max(n_a, n_b) and chunks * (-(-(n_b - 1) // f) + 1) * (-(-(n_a - 1) // f) + 1) > _OCC_MAX:
        f *= 2
    return f


def _occupancy(scene, opts, fac, src, chunks, stats):
    """Summed-area tables ``(n_chunks, rows + 1, columns + 1)`` int32 of the chunks' non-transparent
    cells (or blocks of ``f × f`` cells, :func:`_occupancy_block`) and ``f``.

    A cell (the square between four neighbouring samples of a slice; between two slices, the cube
    of eight) is non-transparent when the TF is non-zero anywhere in its value range (post, via the
    LUT) or any corner's α > 0 (pre); bilinear and trilinear interpolation never leave that range.
    A chunk's table ORs the cells of every slice and slice pair that its planes can read; a block
    is non-transparent when any of its cells is (the test stays conservative: a tile that reads
    only transparent cells adds nothing, whether resampled or not)."""
    vol, tf, kind, stack = scene.volume, scene.transfer, src.kind, src.stack
    key = ("shearwarp", "occupancy", kind, fac.slice_axis, tuple(chunks), fac.planes, _lut_bins(scene, opts), tf.key,
           stack.dtype)

    def build():
        n_c, dev = stack.shape[0], stack.device
        occupied = _opaque_between(scene, opts, kind, dev)
        ch = slice(3, 4) if kind == "rgba" else slice(0, 1)
        n_b, n_a = stack.shape[2], stack.shape[3]
        f = _occupancy_block(len(chunks), n_b, n_a)
        rows, cols = -(-(n_b - 1) // f), -(-(n_a - 1) // f)
        sums = torch.zeros(len(chunks), rows + 1, cols + 1, dtype=torch.int32, device=dev)
        # chunk by chunk, in slabs of a few slices: the working set stays a few slices (a 512³
        # volume's per-slice tables for all slices at once were a quarter of the volume each)
        for i, (j0, j1) in enumerate(chunks):
            k0 = int(math.floor(j0 * fac.plane_spacing + 1e-9))
            k1 = min(int(math.ceil(j1 * fac.plane_spacing - 1e-9)), n_c - 1)
            occ = None
            for s0 in range(k0, k1 + 1, _OCC_SLAB):
                s1 = min(s0 + _OCC_SLAB, k1)            # slices s0 .. s1: the pairs up to s1 - 1, s1
                v = stack[s0:s1 + 1, ch]
                hi = F.max_pool2d(v, 2, stride=1)[:, 0]
                lo = -F.max_pool2d(-v, 2, stride=1)[:, 0] if kind == "lut" else hi
                part = occupied(lo, hi).any(0)          # cells of a slice (2-D)
                if s1 > s0:                              # cells between neighbouring slices (3-D)
                    part |= occupied(torch.minimum(lo[:-1], lo[1:]), torch.maximum(hi[:-1], hi[1:])).any(0)
                occ = part if occ is None else occ.logical_or_(part)
            if f > 1:   # OR over blocks of f x f cells
                occ = F.max_pool2d(occ[None].float(), f, ceil_mode=True)[0] > 0
            sums[i, 1:, 1:] = occ.to(torch.int32).cumsum(0).cumsum(1)
        return sums, f

    return stats.cached(vol, key, build)


class _Tiles:
    """The intermediate image in tiles: ``n = nty·ntx`` tiles of ``t × t`` pixels."""

    def __init__(self, fac: _Factor, t: int, device):
        self.t = t
        self.ntx, self.nty = fac.padded_width // t, fac.padded_height // t
        self.n = self.ntx * self.nty
        ids = torch.arange(self.n, device=device)
        self.tx, self.ty = ids % self.ntx, ids // self.ntx

    def to_image(self, x: torch.Tensor, out: torch.Tensor | None = None, rows: int | None = None) -> torch.Tensor:
        """``(C, n, t, t)`` tile layout -> ``(C, Hp, Wp)`` (written into ``out`` when given: no
        temporary); ``rows``: the tiles of that many tile rows only (a band), ``(C, rows·t, Wp)``."""
        ch = x.shape[0]
        nty = self.nty if rows is None else rows
        tiles = x.reshape(ch, nty, self.ntx, self.t, self.t).permute(0, 1, 3, 2, 4)
        if out is None:
            return tiles.reshape(ch, nty * self.t, self.ntx * self.t)
        out.view(ch, nty, self.t, self.ntx, self.t).copy_(tiles)
        return out

    def from_image(self, x: torch.Tensor) -> torch.Tensor:
        """``(C, Hp, Wp)`` -> ``(C, n, t, t)``."""
        ch = x.shape[0]
        return x.reshape(ch, self.nty, self.t, self.ntx, self.t).permute(0, 1, 3, 2, 4).reshape(
            ch, self.n, self.t, self.t)

    def coords(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Intermediate pixel coordinates of every tile's columns ``(n, 1, t)`` and rows ``(n, t, 1)``."""
        ar = torch.arange(self.t, dtype=torch.float64, device=self.tx.device)
        iu = (self.tx * self.t).to(torch.float64)[:, None] + ar
        iv = (self.ty * self.t).to(torch.float64)[:, None] + ar
        return iu[:, None, :], iv[:, :, None]


def _pixel_ranges(fac: _Factor, u: torch.Tensor, v: torch.Tensor, j0, j1):
    """Slice-coordinate ranges ``(a_lo, a_hi, b_lo, b_hi)`` that rectangles of intermediate pixels
    (columns ``u[0] .. u[1]``, rows ``v[0] .. v[1]``, each ``(2, n)`` float64) cover on any plane
    ``j0 .. j1`` (the maps are affine in j and in the pixel: the extremes lie at the corners on
    the end planes). ``j0``, ``j1``: ints -> ranges ``(n,)``; ``(M,)`` tensors (M chunks) ->
    ``(M, n)``."""
    dev = fac.column_scale.device

    def extremes(scale, offset, x):
        ends = [scale[j] * x[k] + offset[j] for j in (torch.as_tensor(j0, device=dev)[..., None],
                                                      torch.as_tensor(j1, device=dev)[..., None]) for k in (0, 1)]
        return (torch.minimum(torch.minimum(ends[0], ends[1]), torch.minimum(ends[2], ends[3])),
                torch.maximum(torch.maximum(ends[0], ends[1]), torch.maximum(ends[2], ends[3])))

    return extremes(fac.column_scale, fac.column_offset, u) + extremes(fac.row_scale, fac.row_offset, v)


def _tile_ranges(fac: _Factor, tiles: _Tiles, j0, j1, ids=None):
    """:func:`_pixel_ranges` of tiles ``ids`` (all by default)."""
    t = tiles.t
    tx, ty = (tiles.tx, tiles.ty) if ids is None else (tiles.tx[ids], tiles.ty[ids])
    u = torch.stack([tx * t, tx * t + (t - 1)]).to(torch.float64)          # (2, n) first/last column
    v = torch.stack([ty * t, ty * t + (t - 1)]).to(torch.float64)
    return _pixel_ranges(fac, u, v, j0, j1)


def _chunk_cover(fac, chunks, ranges, sat):
    """Per chunk of planes, which of ``n`` pixel rectangles to resample ``(n_chunks, n)`` bool:
    those whose slice ranges ``ranges`` (:func:`_pixel_ranges` over the chunks, ``(n_chunks, n)``
    each) meet the slices and, with ``sat`` (:func:`_occupancy`), see a non-transparent cell."""
    tol = 1e-9
    a_lo, a_hi, b_lo, b_hi = ranges
    inside = ((a_hi >= -tol) & (a_lo <= fac.slice_columns - 1 + tol)
              & (b_hi >= -tol) & (b_lo <= fac.slice_rows - 1 + tol))
    if sat is not None:
        sat, f = sat
        i0 = a_lo.floor().clamp(0, fac.slice_columns - 2).long() // f
        i1 = a_hi.floor().clamp(0, fac.slice_columns - 2).long() // f
        k0 = b_lo.floor().clamp(0, fac.slice_rows - 2).long() // f
        k1 = b_hi.floor().clamp(0, fac.slice_rows - 2).long() // f
        # the four corners of each rectangle in the chunk's table, gathered from its flat rows
        flat, w = sat.reshape(sat.shape[0], -1), sat.shape[2]

        def at(k, i):
            return flat.gather(1, k * w + i)
        count = at(k1 + 1, i1 + 1) - at(k0, i1 + 1) - at(k1 + 1, i0) + at(k0, i0)
        inside = inside & (count > 0)
    return inside


def _chunk_js(chunks, device):
    """The chunks' first and last planes, ``(n_chunks,)`` each."""
    return (torch.tensor([c[0] for c in chunks], device=device),
            torch.tensor([c[1] for c in chunks], device=device))


def _chunk_tiles(fac, tiles, chunks, sat):
    """Per chunk of planes, the tiles to resample ``(n_chunks, n)`` bool: those the chunk's planes
    project onto and, with ``sat`` (:func:`_occupancy`), that see a non-transparent cell."""
    return _chunk_cover(fac, chunks, _tile_ranges(fac, tiles, *_chunk_js(chunks, tiles.tx.device)), sat)


def _chunk_rays(fac, chunks, iu: torch.Tensor, iv: torch.Tensor, sat):
    """:func:`_chunk_tiles` for single rays at intermediate coordinates ``iu``, ``iv`` ``(R,)``:
    ``(n_chunks, R)`` bool."""
    u, v = torch.stack([iu, iu]), torch.stack([iv, iv])
    return _chunk_cover(fac, chunks, _pixel_ranges(fac, u, v, *_chunk_js(chunks, iu.device)), sat)
