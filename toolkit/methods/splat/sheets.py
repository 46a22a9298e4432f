"""Sheets: axis-aligned slabs (Westover 1991) or image-aligned sheets (Mueller & Crawfis 1998) the
voxels are splatted into, front to back."""
from __future__ import annotations

import torch

from ..._validate import RAY_SHARE, within_budget
from .options import SUPERSAMPLE
from .axes import _slices_per_sheet, major_axis
from .voxels import _Voxels
from .frame import _Frame
from .raster import _splat, _splat_convolve, canvas_cells


class _AxisSheets:
    """Westover's sheet buffers: voxel slices perpendicular to the major viewing axis, ``per``
    slices to a sheet, ranked front to back; every voxel's whole kernel goes to its sheet. Ghost
    slices beyond the box (accumulating operators) make sheets of their own."""

    def __init__(self, frame: _Frame, vox: _Voxels, idx):
        vol = frame.vol
        self.frame = frame
        self.axis, self.ascending = major_axis(frame.cam, vol)
        self.per = _slices_per_sheet(frame.opts, vol, self.axis)
        along = vox.ijk[idx, 2 - self.axis].to(torch.int32)
        if frame.sheet_extent is not None:   # a region of a large frame: the whole frame's sheets
            self.lo, self.hi = frame.sheet_extent
        else:
            self.lo = min(int(along.min()), 0) if len(idx) else 0
            self.hi = max(int(along.max()), vol.dims[self.axis] - 1) if len(idx) else vol.dims[self.axis] - 1
        self.count = (self.hi - self.lo) // self.per + 1
        # int32 ranks, one per voxel, kept for the frame. Voxel sets come in lattice order: sheets
        # along the first index axis are in order already (a chunk of sheets is a slice of them);
        # otherwise each chunk selects its voxels by rank, in their lattice order as a stable sort
        # would, without a sorted copy of the voxel indices
        rank = along.sub_(self.lo).div_(self.per, rounding_mode="floor")
        if not self.ascending:
            rank = rank.neg_().add_(self.count - 1)
        self.rank, self.idx = rank, idx
        self.ordered = len(rank) < 2 or bool((rank[1:] >= rank[:-1]).all())

    @property
    def extent(self):
        """What fixes the sheets whatever voxels they hold: the first and last slice index."""
        return self.lo, self.hi

    def _chunk(self, s0: int, s1: int):
        """The voxels (rows of the frame's voxel set) of sheets ``s0 .. s1-1`` and their local sheet
        index ``(n,)`` int64, front to back within each sheet's lattice order."""
        if self.ordered:
            lo, hi = (int(torch.searchsorted(self.rank, torch.tensor(b, dtype=self.rank.dtype, device=self.rank.device)))
                      for b in (s0, s1))
            return self.idx[lo:hi], self.rank[lo:hi].to(torch.int64) - s0
        if s0 == 0 and s1 >= self.count:
            return self.idx, self.rank.to(torch.int64)
        sel = ((self.rank >= s0) & (self.rank < s1)).nonzero()[:, 0]
        return self.idx.index_select(0, sel), self.rank.index_select(0, sel).to(torch.int64) - s0

    def chunks(self, vals_all, chans: int, clip: bool = False):
        """Yield ``(buffers (C, n, h, w), s0, s1)`` for chunks of sheets ``s0 .. s1-1``, front to back."""
        frame = self.frame
        per_chunk = _sheets_per_chunk(frame, chans)
        for s0 in range(0, self.count, per_chunk):
            s1 = min(s0 + per_chunk, self.count)
            idx, local = self._chunk(s0, s1)
            buf = _splat(frame, idx, local, s1 - s0, vals_all[idx], True, clip)
            yield buf, s0, s1

    def _slices(self, s0, s1):
        rank = torch.arange(s0, s1, dtype=torch.float64, device=self.frame.device)
        sheet = rank if self.ascending else self.count - 1 - rank
        i0 = self.lo + sheet * self.per
        i1 = torch.clamp(i0 + self.per, max=float(self.hi + 1)) - 1
        return i0, i1

    def path(self, s0: int, s1: int) -> torch.Tensor:
        """Each window pixel's path length ``(n, h, w)`` across sheets ``s0 .. s1-1`` (unclipped):
        what the sheet's kernels integrate to along the ray for a field of ones (with in-slice
        footprints: the number of slices)."""
        r0, r1, c0, c1 = self.frame.window
        i0, i1 = self._slices(s0, s1)
        if self.frame.slice_axis is not None:   # in-slice footprints: each slice adds its value
            return (i1 - i0 + 1)[:, None, None].expand(-1, r1 - r0, c1 - c0)
        d_a = self.frame.window_part(1)[..., self.axis].abs().clamp_min(1e-12)
        return ((i1 - i0 + 1) * self.frame.vol.spacing[self.axis])[:, None, None] / d_a[None]

    def crossings(self, s0: int, s1: int) -> torch.Tensor:
        """Ray parameter ``t (n, h, w)`` where each window pixel's ray crosses each sheet's centre plane."""
        origins, dirs = (self.frame.window_part(k)[..., self.axis] for k in range(2))
        i0, i1 = self._slices(s0, s1)
        plane = self.frame.vol.origin[self.axis] + (i0 + i1) / 2 * self.frame.vol.spacing[self.axis]
        safe = torch.where(dirs.abs() > 1e-12, dirs, torch.full_like(dirs, 1e-12))
        return (plane[:, None, None] - origins[None]) / safe[None]


class _ImageSheets:
    """Mueller & Crawfis's image-aligned sheets: slabs of camera depth ``Δ`` parallel to the image
    plane; a kernel is cut by the slab boundaries, and each slab receives the footprint slice
    ``F(r)·(C(r, ζ₁) - C(r, ζ₀))`` of every footprint line crossing it."""

    def __init__(self, frame: _Frame, vox: _Voxels, idx):
        self.frame = frame
        geom, table = frame.geom, frame.table
        thickness = 0.5 if frame.opts.sheet_thickness is None else float(frame.opts.sheet_thickness)
        self.delta = thickness * frame.vol.min_spacing
        z = geom.z[idx]
        ext = table.radius * geom.rows("depth_extent", idx)
        if frame.sheet_extent is not None:   # a region of a large frame: the whole frame's slabs
            self.z0, self.count = frame.sheet_extent
        else:
            self.z0 = float((z - ext).min()) if len(z) else 0.0
        k_lo = torch.floor((z - ext - self.z0) / self.delta).to(torch.int64)
        k_hi = torch.floor((z + ext - self.z0) / self.delta).to(torch.int64)
        if frame.sheet_extent is None:
            self.count = int(k_hi.max()) + 1 if len(z) else 0
        self.span = int((k_hi - k_lo).max()) + 1 if len(z) else 1
        self.k_lo, order = torch.sort(k_lo, stable=True)
        self.order = idx[order]

    @property
    def extent(self):
        """What fixes the slabs whatever voxels they hold: the first slab's depth and the count."""
        return self.z0, self.count

    def chunks(self, vals_all, chans: int, clip: bool = False):
        frame = self.frame
        per_chunk = _sheets_per_chunk(frame, chans)
        r0, r1, c0, c1 = frame.window
        for s0 in range(0, self.count, per_chunk):
            s1 = min(s0 + per_chunk, self.count)
            lo = int(torch.searchsorted(self.k_lo, torch.tensor(s0 - self.span + 1, device=self.k_lo.device)))
            hi = int(torch.searchsorted(self.k_lo, torch.tensor(s1, device=self.k_lo.device)))
            idx, k_lo, vals = self.order[lo:hi], self.k_lo[lo:hi], vals_all[self.order[lo:hi]]
            buf = torch.zeros(chans, s1 - s0, r1 - r0, c1 - c0, dtype=frame.dtype, device=frame.device)
            near = frame.near[idx]
            cut = ~near & ~frame.whole[idx] if clip else torch.zeros_like(near)
            plain = ~near & ~cut
            convolve = frame.use_convolution(True)
            if bool(plain.any()) and convolve:
                sel = plain.nonzero()[:, 0]
                buf += self._splat_separable(idx[sel], k_lo[sel], s0, s1, vals[sel])
                plain = torch.zeros_like(plain)
            for group, pairs in ((plain, frame.ewa_pairs), (cut, lambda i, geometry: frame.ewa_pairs(
                    i, geometry, like_canvas=convolve)), (near, frame.exact_pairs)):
                if bool(group.any()):
                    sel = group.nonzero()[:, 0]
                    buf += self._splat_pairs(pairs(idx[sel], geometry=True), s0, s1, vals[sel], clip)
            yield buf, s0, s1

    def _splat_separable(self, idx, k_lo, s0, s1, vals):
        """Orthographic slabs with a separable slicing: every slab a voxel overlaps receives its
        shared footprint scaled by the fraction of the kernel's central line inside the slab, so the
        slabs go through the splat-and-convolve path (exact for an untruncated Gaussian,
        whose footprint lines are all the same Gaussian in depth)."""
        frame, table, dt = self.frame, self.frame.table, self.frame.dtype
        geom = frame.geom
        j = torch.arange(self.span, device=frame.device)
        slab = k_lo[:, None] + j[None]                                              # (N, J)
        ds = float(geom.depth_scale[0])
        zrel = (geom.z[idx] - self.z0)[:, None]
        zeta = (slab.to(torch.float64) * self.delta - zrel) * ds
        zero = torch.zeros_like(zeta)
        frac = (table.cumulative(zero, zeta + self.delta * ds) - table.cumulative(zero, zeta)).to(dt)
        keep = ((slab >= s0) & (slab < s1) & (frac > 0)).reshape(-1).nonzero()[:, 0]
        row = torch.div(keep, self.span, rounding_mode="floor")
        local = slab.reshape(-1).index_select(0, keep) - s0
        weighted = vals.index_select(0, row) * frac.reshape(-1).index_select(0, keep)[:, None]
        frame.pairs += keep.numel()
        return _splat_convolve(frame, idx.index_select(0, row), local, s1 - s0, weighted)

    def _splat_pairs(self, pairs, s0, s1, vals, clip: bool):
        """Footprint slices of voxel-pixel ``pairs`` (with geometry) into slabs ``s0 .. s1-1``: every
        footprint line is cut at the slab boundaries it crosses (and, with ``clip``, at its pixel's
        segment of the box), each piece going to its slab."""
        frame, table = self.frame, self.frame.table
        r0, r1, c0, c1 = frame.window
        n, hw = s1 - s0, frame.hw
        chans = vals.shape[1]
        buf = torch.zeros(chans, n * hw + 1, dtype=frame.dtype, device=frame.device)
        scaled = vals.T.contiguous()
        radius2 = table.radius ** 2
        _, z_near, z_far = frame.window_rays()
        for vi, pix, weight, r, zmid, ds in pairs:
            zm = zmid - self.z0
            half_chord = torch.sqrt((radius2 - r * r).clamp_min(0)) / ds
            lo, hi = zm - half_chord, zm + half_chord
            if clip:
                lo = torch.maximum(lo, z_near.index_select(0, pix) - self.z0)
                hi = torch.minimum(hi, z_far.index_select(0, pix) - self.z0)
            first = torch.floor(lo / self.delta).clamp_min(s0)
            last = torch.floor(hi / self.delta).clamp_max(s1 - 1)
            crossed = int((last - first).max()) + 1 if len(vi) else 0
            if crossed <= 0:
                continue
            # the slab boundaries each line crosses, dense per line (the padding is masked)
            jj = torch.arange(crossed + 1, device=frame.device, dtype=torch.float64)
            slab = first[:, None] + jj[None]                                         # (L, J+1)
            bounds = torch.minimum(torch.maximum(slab * self.delta, lo[:, None]), hi[:, None])
            zeta = ((bounds - zm[:, None]) * ds[:, None]).to(frame.dtype)
            cum = table.cumulative(r.to(frame.dtype)[:, None].expand_as(zeta), zeta)
            frac = (cum[:, 1:] - cum[:, :-1]).clamp_min(0)                           # (L, J)
            slab = slab[:, :-1]
            ok = slab <= last[:, None]
            flat = torch.where(ok, pix[:, None] + (slab.to(torch.int64) - s0) * hw,
                               torch.full_like(pix, n * hw)[:, None]).reshape(-1)
            w3 = weight[:, None] * frac
            for ch in range(chans):
                buf[ch].index_add_(0, flat, (w3 * scaled[ch].index_select(0, vi)[:, None]).reshape(-1))
            frame.pairs += flat.numel()
        return buf[:, :-1].reshape(chans, n, r1 - r0, c1 - c0)

    def _cos(self):
        fwd = torch.tensor(self.frame.cam.forward, dtype=torch.float64, device=self.frame.device)
        return (self.frame.window_part(1) @ fwd).clamp_min(1e-12)   # camera depth per ray length

    def path(self, s0: int, s1: int) -> torch.Tensor:
        return (self.delta / self._cos())[None].expand(s1 - s0, -1, -1)

    def crossings(self, s0: int, s1: int) -> torch.Tensor:
        k = torch.arange(s0, s1, dtype=torch.float64, device=self.frame.device)
        return (self.z0 + (k + 0.5) * self.delta)[:, None, None] / self._cos()[None]


def _sheets_per_chunk(frame: _Frame, chans: int) -> int:
    """Sheets buffered at once: about ``4·chunk_entries`` buffer cells (a half-pixel canvas has
    ``SUPERSAMPLE²`` cells per pixel; in a region of a large frame the canvas's margins count too,
    and the FFT route's float64 copy and spectra, about :data:`FFT_CELL_FACTOR` cells a cell)."""
    if frame.banded and frame.use_convolution(True):
        cells, fft = canvas_cells(frame)
        cells *= chans * (FFT_CELL_FACTOR if fft else 1)
    else:
        cells = chans * max(frame.hw, 1) * (SUPERSAMPLE ** 2 if frame.use_convolution(True) else 1)
    return max(1, frame.chunk_entries * 4 // max(cells, 1))


#: float32 canvas cells' worth of memory the FFT route holds per canvas cell (a float64 copy, its
#: spectrum and the footprint's: about 7)
FFT_CELL_FACTOR = 7


def _make_sheets(frame: _Frame, vox: _Voxels, idx):
    """The frame's sheets of voxels ``idx``, the work budget checked first (a frame rendered region
    by region checks the whole frame's sheets once, before its first region)."""
    sheets = _AxisSheets(frame, vox, idx) if frame.opts.sheet_mode == "axis_aligned" \
        else _ImageSheets(frame, vox, idx)
    if not frame.banded:
        _check_work(frame, sheets, len(idx))
    frame.n_sheets = sheets.count
    return sheets


def _check_work(frame: _Frame, sheets, voxels: int) -> None:
    """The work budget (``max_samples``), before anything is splatted: the sheets' buffer cells
    (sheets × window pixels, × the half-pixel canvas's cells where footprints are convolved) plus
    the voxels' pieces (each kernel cut into ``span`` image-aligned slabs), and the sheets, which
    are composited one after another, at most ``max_samples // RAY_SHARE``."""
    cells = SUPERSAMPLE ** 2 if frame.use_convolution(True) else 1
    pieces = voxels * getattr(sheets, "span", 1)
    knobs = "raise sheet_thickness, lower the image size, use sheet_mode='axis_aligned'"
    limit = frame.opts.max_samples
    within_budget(float(sheets.count), limit // RAY_SHARE, method="splat", knobs=knobs,
                  what=f"sheets (at most max_samples // {RAY_SHARE})")
    within_budget(float(sheets.count) * max(frame.hw, 1) * cells + pieces, limit, method="splat", knobs=knobs,
                  what="sheet cells and voxel pieces")


# -- the frame --------------------------------------------------------------------------------------
