"""What one splatting frame shares: the camera's rays, the image window, the voxels' projected
footprints."""
from __future__ import annotations

import math

import torch

from ...camera import ray_box
from ...footprint import FootprintTable
from .options import EXACT_DEPTH, SPLAT_VARIANCE, SplatOptions
from .voxels import _Voxels
from .ewa import Geometry, screen_conic


class _Frame:
    """What one frame shares: the scene, options, footprint table, voxels and their geometry, the
    pixel window every footprint lies in, per-pixel ray data, counters.

    ``near (N,)``: voxels that get exact footprints (perspective, close to the eye); ``whole (N,)``:
    voxels whose kernel lies inside the box and beyond the rays' start, never clipped.
    """

    def __init__(self, scene, opts: SplatOptions, table: FootprintTable, vox: _Voxels, geom: Geometry,
                 dtype, device):
        self.scene, self.opts, self.table, self.vox, self.geom = scene, opts, table, vox, geom
        self.cam, self.vol = scene.camera, scene.volume
        self.h, self.w = scene.camera.height, scene.camera.width
        self.dtype, self.device = dtype, device
        # the image rectangle ``(R0, R1, C0, C1)`` rendered now: the whole image, or one region of a
        # large image (:meth:`set_region`); the rays, the window and the images are over it
        self.region = (0, self.h, 0, self.w)
        # batches' sizes (see ``SplatOptions.chunk_entries``); a region of a large image takes smaller
        # ones so that what it holds at once stays within a fixed working set (:meth:`set_region`)
        self.chunk_entries = int(opts.chunk_entries)
        self.banded = False
        self.sheet_extent = None   # the whole frame's sheet range when it is rendered region by region
        self.canvas_origin = None  # the whole frame's window corner (r0, c0) then (see raster._splat_convolve)
        self.fft_cache = {}        # footprint spectra per canvas size (the FFT route of the convolution)
        # the convolution's shared footprint, the same for every region and sheet of the frame: its
        # conic and half-widths (raster._canvas), its stamp per half-widths and dtype
        self.canvas_conic = None
        self.canvas_stamps = {}
        self.entries = 0
        self.pairs = 0
        self.convolutions = 0
        self.n_sheets = 1
        self._rays = None
        self._window_rays = None
        n = len(vox)
        start = self.cam.near if self.cam.orthographic else 0.0
        self.ahead = torch.empty(n, dtype=torch.bool, device=device)    # reaches past the rays' start
        self.near = torch.zeros(n, dtype=torch.bool, device=device)
        self.whole = torch.empty(n, dtype=torch.bool, device=device)
        for s, e, batch in _batches(n, device):   # depths may be computed per batch (LazyRows)
            z = geom.z[batch]
            ext = table.radius * geom.rows("depth_extent", batch)           # kernel half-depth (camera)
            self.ahead[s:e] = z + ext > start
            if not self.cam.orthographic:
                self.near[s:e] = z < EXACT_DEPTH * ext
            self.whole[s:e] = vox.inside[s:e] & (z - ext >= self.cam.near)
        self.window = (0, 0, 0, 0)
        self.slice_axis = None  # world axis of the slices when ``geom`` holds in-slice footprints

    def set_window(self, idx) -> None:
        """The pixels ``(r0, r1, c0, c1)`` of the region the footprints of voxels ``idx`` can touch
        (every sheet shares it, so sheets chain up along the rays); the whole region for exact
        footprints."""
        if len(idx) == 0:
            self.window = (0, 0, 0, 0)
        elif bool(self.near[idx].any()):
            self.window = self.region
        else:
            _, (hx, hy), _ = self.conic_for(idx, False)
            lo, hi = None, None
            for s, e, _ in _batches(len(idx), self.device, arange=False):  # centres per batch (LazyRows)
                q = self.geom.q[idx[s:e]]
                qlo, qhi = q.amin(0), q.amax(0)
                lo = qlo if lo is None else torch.minimum(lo, qlo)
                hi = qhi if hi is None else torch.maximum(hi, qhi)
            self.window = _window(torch.stack([lo, hi]), hx, hy, self.region)

    def set_region(self, region, chunk_entries: int) -> None:
        """Render the image rectangle ``region = (R0, R1, C0, C1)`` next, in batches of
        ``chunk_entries`` (the window is set by :meth:`set_window` after this)."""
        self.region = tuple(int(v) for v in region)
        self.chunk_entries = int(chunk_entries)
        self.banded = True
        self._rays = None
        self._window_rays = None
        self.window = (0, 0, 0, 0)

    def touching_regions(self, idx, regions):
        """Yield ``(region, voxels of idx touching it)`` for ``regions`` in their order: the voxels
        whose footprints can touch the region's pixels (a superset: the largest footprint's bounds,
        widened by :func:`_window`'s margins and a pixel more; every voxel where an exact footprint
        may cover the whole image), binned once per band of regions sharing their rows (the band's voxels by the row test over ``idx``, then each region
        of the band by the column test over the band's voxels only): ``O(N·(bands + columns))``
        instead of ``O(N·regions)``."""
        if len(idx) == 0 or bool(self.near[idx].any()):
            for region in regions:
                yield region, idx
            return
        _, (hx, hy), _ = self.conic_for(idx, False)
        rows, band, xs = None, None, None
        for region in regions:
            r0, r1, c0, c1 = region
            if (r0, r1) != rows:
                rows, keep, xk = (r0, r1), [], []
                for s, e, _ in _batches(len(idx), self.device, arange=False):
                    q = self.geom.q[idx[s:e]]
                    x, y = q[:, 0], q[:, 1]
                    ok = (y - hy - 3 < r1) & (y + hy + 3 > r0)
                    keep.append(idx[s:e][ok])
                    xk.append(x[ok])
                band, xs = (keep[0], xk[0]) if len(keep) == 1 else (torch.cat(keep), torch.cat(xk))
                del keep, xk
            yield region, band[(xs - hx - 3 < c1) & (xs + hx + 3 > c0)]

    @property
    def hw(self) -> int:
        r0, r1, c0, c1 = self.window
        return (r1 - r0) * (c1 - c0)

    @property
    def rays(self):
        """Per pixel of the region ``origin, direction (h, w, 3)``, ``t_near, t_far (h, w)`` (box),
        float64 (``h, w``: the region's rows and columns; the whole image unless it is rendered
        region by region).

        The camera's rays are cast and cut by the box a band of rows at a time (the box test's
        temporaries are several ``(h, w, 3)`` arrays); what all pixels share — an orthographic
        camera's direction, a perspective camera's eye — is one expanded (read-only) vector."""
        if self._rays is None:
            self._rays = box_rays(self.cam, self.vol, self.device, self.region,
                                  _BATCH if not self.banded else _REGION_RAY_BATCH)
        return self._rays

    def window_part(self, k: int) -> torch.Tensor:
        """The window's pixels of :attr:`rays` ``[k]``: ``(r1 - r0, c1 - c0, ...)``."""
        r0, r1, c0, c1 = self.window
        rr0, _, cc0, _ = self.region
        return self.rays[k][r0 - rr0:r1 - rr0, c0 - cc0:c1 - cc0]

    def box_length(self) -> torch.Tensor:
        """Length ``(h, w)`` of every region pixel's ray inside the volume box (float64)."""
        _, _, t0, t1 = self.rays
        return (t1 - t0).clamp_min(0)

    def hits(self) -> torch.Tensor:
        """``(h, w)`` 1 where the region pixel's ray meets the box, else 0: the low-pass and the
        convolution's B-spline spread footprints by up to a pixel beyond the kernels, and a ray that
        misses the volume sees nothing of it."""
        return (self.box_length() > 0).to(self.dtype)

    def window_rays(self):
        """Directions ``(hw, 3)`` and the camera depths ``z_near, z_far (hw,)`` of the segment of
        every window pixel's ray inside the box (equal where the ray misses it), float64."""
        if self._window_rays is None or self._window_rays[0] != self.window:
            _, dirs, t0, t1 = (self.window_part(k) for k in range(4))
            dirs = dirs.reshape(-1, 3)
            t0, t1 = t0.reshape(-1), t1.reshape(-1)
            hit = (t1 >= t0) & torch.isfinite(t0) & torch.isfinite(t1)
            t0 = torch.where(hit, t0, torch.zeros_like(t0))
            t1 = torch.where(hit, t1, t0)
            cos = dirs @ torch.tensor(self.cam.forward, dtype=torch.float64, device=self.device)
            self._window_rays = (self.window, dirs, t0 * cos, t1 * cos)
        return self._window_rays[1:]

    def use_convolution(self, ordered: bool) -> bool:
        """Whether footprints go through the shared-stamp convolution: orthographic cameras (one
        footprint for all voxels); for image-aligned slabs also a separable slicing (a Gaussian
        kernel whose footprint lines all have their midpoint at the voxel's depth: no shear)."""
        mode = self.opts.rasterize
        if mode == "stamp" or not self.cam.orthographic:
            return False
        if mode == "convolve" or not ordered or self.opts.sheet_mode == "axis_aligned":
            return True
        return self.opts.kernel == "gaussian" and float(self.geom.shear.abs().max()) < 1e-9

    def low_pass(self, convolve: bool, like_canvas: bool = False) -> tuple[float, float]:
        """The least variance (px²) a footprint gets — the low-pass — and a variance added to it
        first. The convolution path's half-pixel B-spline adds ``SPLAT_VARIANCE`` to every
        footprint: its stamp needs that much less low-pass, and per-voxel stamps that share a sheet
        with it (``like_canvas``) get as much blur (a Gaussian of that variance), lest a seam run
        where the two paths meet. (Narrowing the canvas stamp instead, to undo the blur, brings
        back the lattice ripple the canvas is there to smooth: ±0.4 % in a homogeneous cube.)"""
        v = float(self.opts.pixel_variance) if self.opts.antialiasing else 0.0
        if convolve:
            return max(v - SPLAT_VARIANCE, 0.0), 0.0
        if like_canvas:
            return max(v, SPLAT_VARIANCE), SPLAT_VARIANCE
        return v, 0.0

    def conic_for(self, idx, convolve: bool, like_canvas: bool = False):
        """Conic, integer half-widths and amplitude of the (filtered) footprints of voxels ``idx``."""
        cov = self.geom.rows("cov", idx)
        floor, shift = self.low_pass(convolve, like_canvas)
        conic, (hxw, hyw), amp = screen_conic(cov, self.table, floor, shift)
        cap = self.h + self.w
        hx = int(min(math.ceil(float(hxw.max())), cap)) if hxw.numel() else 0
        hy = int(min(math.ceil(float(hyw.max())), cap)) if hyw.numel() else 0
        return conic, (hx, hy), amp

    # -- voxel-pixel pairs ------------------------------------------------------------------------
    def stamps(self, q, conic, half, amp, geometry: bool = False):
        """Footprint weights of voxels centred at ``q (N, 2)`` on the pixels of the window,
        evaluated over a ``(2·hy + 1) × (2·hx + 1)`` box of ``K`` offsets per voxel.

        ``conic``: ``(a, b, c)`` each ``(N,)``; ``amp (N,)``: ``√det A'``, the continuous
        normalization used without antialiasing (with it, each footprint is normalized to sum 1 over
        its whole box, pixels outside the window included). Returns the ``E`` non-zero entries inside
        the window: voxel (row of ``q``) ``(E,)``, window pixel index ``(E,)``, weight ``(E,)``, and
        with ``geometry`` the offsets ``dx, dy (E,)`` from the centre and the squared index distance
        ``r2 (E,)``.

        The squared distance ``δqᵀA'δq`` of all ``N·K`` pairs is one matrix product: with the centre
        offset ``f = round(q) - q`` and the box offset ``o``, ``δq = f + o`` expands into per-voxel
        coefficients ``(N, 6)`` times per-offset monomials ``(6, K)``.
        """
        r0, r1, c0, c1 = self.window
        hx, hy = half
        dt, dev = self.dtype, self.device
        oyy, oxx = torch.meshgrid(torch.arange(-hy, hy + 1, device=dev), torch.arange(-hx, hx + 1, device=dev),
                                  indexing="ij")
        oxx, oyy = oxx.reshape(-1), oyy.reshape(-1)
        k = oxx.numel()
        ix, iy = torch.round(q[:, 0]), torch.round(q[:, 1])
        fx, fy = (ix - q[:, 0]).to(dt), (iy - q[:, 1]).to(dt)
        a, b, c = (t.to(dt) for t in conic)
        ox, oy = oxx.to(dt), oyy.to(dt)
        coef = torch.stack([a * fx * fx + 2 * b * fx * fy + c * fy * fy, 2 * (a * fx + b * fy),
                            2 * (b * fx + c * fy), a, 2 * b, c], 1)                      # (N, 6)
        mono = torch.stack([torch.ones_like(ox), ox, oy, ox * ox, ox * oy, oy * oy], 0)  # (6, K)
        r2 = coef @ mono                                                                  # (N, K)
        wgt = self.table.squared_lookup(r2)
        if self.opts.antialiasing:
            wgt = wgt / wgt.sum(1, keepdim=True).clamp_min(1e-30)
        else:
            wgt = wgt * amp.to(dt)[:, None]
        ixl, iyl = ix.to(torch.int64), iy.to(torch.int64)
        keep = wgt > 0
        clipped = (int(ixl.min()) - hx < c0 or int(ixl.max()) + hx >= c1 or
                   int(iyl.min()) - hy < r0 or int(iyl.max()) + hy >= r1) if len(q) else False
        if clipped:   # some boxes reach past the window: test the pixels themselves
            col = ixl[:, None] + oxx[None]
            row = iyl[:, None] + oyy[None]
            keep &= (col >= c0) & (col < c1) & (row >= r0) & (row < r1)
        ent = keep.reshape(-1).nonzero()[:, 0]
        vi = torch.div(ent, k, rounding_mode="floor")
        ki = ent - vi * k
        width = c1 - c0
        base = (iyl - r0) * width + (ixl - c0)
        pix = base.index_select(0, vi) + (oyy * width + oxx).index_select(0, ki)
        self.entries += ent.numel()
        out = (vi, pix, wgt.reshape(-1).index_select(0, ent))
        if geometry:
            out += (fx.index_select(0, vi) + ox.index_select(0, ki), fy.index_select(0, vi) + oy.index_select(0, ki),
                    r2.reshape(-1).index_select(0, ent))
        return out

    def ewa_pairs(self, idx, geometry: bool = False, like_canvas: bool = False):
        """Voxel-pixel pairs of the EWA stamps of voxels ``idx``, in batches of about
        ``chunk_entries``: yields ``(vi, pix, weight)`` — the row in ``idx``, the window pixel and the
        kernel's line integral (world units) along that pixel's ray, each ``(E,)`` — and with
        ``geometry`` the footprint line's index distance ``r``, its midpoint's camera depth ``zmid``
        and ``ds``, voxel units per camera depth along it (float64). ``like_canvas``: blurred as the
        convolution path's canvas blurs (:meth:`low_pass`)."""
        count = len(idx)
        if count == 0 or self.hw == 0:
            return
        dt, geom = self.dtype, self.geom
        q = geom.q[idx]
        conic, (hx, hy), amp = self.conic_for(idx, False, like_canvas)
        conic = tuple(_expand(t, count) for t in conic)
        amp = _expand(amp, count)
        mass = _expand(geom.rows("mass", idx), count).to(dt)
        if geometry:
            shear = _expand(geom.rows("shear", idx), count)
            dscale = _expand(geom.rows("depth_scale", idx), count)
            z = geom.z[idx]
        step = max(1, self.chunk_entries // ((2 * hx + 1) * (2 * hy + 1)))
        for s in range(0, count, step):
            e = min(s + step, count)
            out = self.stamps(q[s:e], tuple(t[s:e] for t in conic), (hx, hy), amp[s:e], geometry=geometry)
            vi = out[0] + s
            weight = out[2] * mass.index_select(0, vi)
            if not geometry:
                yield vi, out[1], weight
                continue
            dx, dy, r2 = (t.to(torch.float64) for t in out[3:])
            zmid = z.index_select(0, vi) + shear[:, 0].index_select(0, vi) * dx + shear[:, 1].index_select(0, vi) * dy
            yield vi, out[1], weight, torch.sqrt(r2.clamp_min(0)), zmid, dscale.index_select(0, vi)

    def exact_pairs(self, idx, geometry: bool = False):
        """The pairs of :meth:`ewa_pairs` (same outputs) without the affine approximation: the kernel's
        line integral ``F(r)/|S⁻¹d|`` along each window pixel's ray ``d``, ``r`` the index-space
        distance from the voxel to the (whole, infinite) ray line; for in-slice footprints
        (``slice_axis``) ``F`` of the in-slice index distance from the voxel to where the ray
        crosses its slice. For voxels close to a perspective eye, whose footprints may cover the
        whole window."""
        dirs, _, _ = self.window_rays()
        p = dirs.shape[0]
        count = len(idx)
        if count == 0 or p == 0:
            return
        sp = torch.tensor(self.vol.spacing, dtype=torch.float64, device=self.device)
        eye = torch.tensor(self.cam.eye, dtype=torch.float64, device=self.device)
        di = dirs / sp                                           # (P, 3) index units per world unit
        dn2 = (di * di).sum(-1)
        dn = torch.sqrt(dn2)
        cos = dirs @ torch.tensor(self.cam.forward, dtype=torch.float64, device=self.device)
        v = (self.vox.world_at(idx) - eye) / sp                  # (N, 3) voxel offsets from the eye
        vv = (v * v).sum(-1)
        radius2 = self.table.radius ** 2
        step = max(1, self.chunk_entries // p)
        for s in range(0, count, step):
            e = min(s + step, count)
            if self.slice_axis is not None:
                a = self.slice_axis
                da = di[:, a]
                t = v[s:e, a:a + 1] / torch.where(da.abs() > 1e-12, da, torch.full_like(da, 1e-12))
                r2 = sum((t * di[:, b] - v[s:e, b:b + 1]) ** 2 for b in range(3) if b != a)
                r2 = torch.where(da.abs() > 1e-12, r2, torch.full_like(r2, math.inf))
                ent = (r2 < radius2).reshape(-1).nonzero()[:, 0]
                vi = torch.div(ent, p, rounding_mode="floor")
                pix = ent - vi * p
                self.entries += ent.numel()
                yield vi + s, pix, self.table.squared_lookup(r2.reshape(-1).index_select(0, ent)).to(self.dtype)
                continue
            vd = v[s:e] @ di.T                                   # (n, P)
            r2 = (vv[s:e, None] - vd * vd / dn2).clamp_min(0)
            ent = (r2 < radius2).reshape(-1).nonzero()[:, 0]
            vi = torch.div(ent, p, rounding_mode="floor")
            pix = ent - vi * p
            r2e = r2.reshape(-1).index_select(0, ent)
            weight = (self.table.squared_lookup(r2e) / dn.index_select(0, pix)).to(self.dtype)
            self.entries += ent.numel()
            if not geometry:
                yield vi + s, pix, weight
                continue
            t_star = vd.reshape(-1).index_select(0, ent) / dn2.index_select(0, pix)   # closest approach
            c = cos.index_select(0, pix)
            yield vi + s, pix, weight, torch.sqrt(r2e), t_star * c, dn.index_select(0, pix) / c

    def clip_fraction(self, pix, r, zmid, ds) -> torch.Tensor:
        """The fraction ``(E,)`` of each footprint line (index distance ``r``, midpoint depth
        ``zmid``, ``ds`` voxel units per camera depth) inside its pixel's segment of the box."""
        _, z_near, z_far = self.window_rays()
        lo = ((z_near.index_select(0, pix) - zmid) * ds).to(self.dtype)
        hi = ((z_far.index_select(0, pix) - zmid) * ds).to(self.dtype)
        radius = self.table.radius
        frac = ((lo <= -radius) & (hi >= radius)).to(self.dtype)     # most lines: wholly inside
        cut = ((lo > -radius) | (hi < radius)) & (hi > -radius) & (lo < radius) & (hi > lo)
        sel = cut.nonzero()[:, 0]
        if sel.numel():
            rr, a, b = r.index_select(0, sel).to(self.dtype), lo.index_select(0, sel), hi.index_select(0, sel)
            frac[sel] = (self.table.cumulative(rr, b) - self.table.cumulative(rr, a)).clamp_min(0)
        self.pairs += sel.numel()
        return frac


def box_rays(cam, vol, device, region=None, batch: int = 1 << 20):
    """The camera's rays over the image rectangle ``region = (R0, R1, C0, C1)`` (the whole image
    if None): ``origin, direction (h, w, 3)`` and ``t_near, t_far (h, w)`` of the volume's box
    (``t_near`` at least the camera's near plane), float64.

    Cast and cut by the box a band of about ``batch`` pixels' rows at a time (the box test's
    temporaries are several ``(h, w, 3)`` arrays); what all pixels share — an orthographic
    camera's direction, a perspective camera's eye — is one expanded (read-only) vector."""
    f64 = torch.float64
    rr0, rr1, cc0, cc1 = region if region is not None else (0, cam.height, 0, cam.width)
    h, w = rr1 - rr0, cc1 - cc0
    lo, hi = vol.bounds
    ortho = cam.orthographic
    own = torch.empty(h, w, 3, dtype=f64, device=device)        # origins (orthographic) or directions
    t0 = torch.empty(h, w, dtype=f64, device=device)
    t1 = torch.empty(h, w, dtype=f64, device=device)
    # the camera casts whole rows (element-wise: a region's rays are the image's bit for bit)
    band = max(1, batch // max(cam.width, 1))
    for a in range(0, h, band):
        b = min(a + band, h)
        origins, dirs = cam.rays(dtype=f64, device=device, rows=(rr0 + a, rr0 + b))
        if w != cam.width:
            origins, dirs = origins[:, cc0:cc1], dirs[:, cc0:cc1]
        n0, n1 = ray_box(origins.reshape(-1, 3), dirs.reshape(-1, 3), lo, hi)
        t0[a:b] = n0.reshape(b - a, w).clamp_min(cam.near)
        t1[a:b] = n1.reshape(b - a, w)
        own[a:b] = origins if ortho else dirs
    shared = torch.tensor(cam.forward if ortho else cam.eye, dtype=f64, device=device).expand(h, w, 3)
    return (own, shared, t0, t1) if ortho else (shared, own, t0, t1)


def _window(q: torch.Tensor, hx: float, hy: float, region):
    """Pixel rows/columns ``(r0, r1, c0, c1)`` of ``region = (R0, R1, C0, C1)`` the footprints of
    voxels at ``q (N, 2)`` can touch (empty where they miss it)."""
    if q.numel() == 0:
        return 0, 0, 0, 0
    rr0, rr1, cc0, cc1 = region
    c0 = max(int(math.floor(float(q[:, 0].min()) - hx)) - 1, cc0)
    c1 = min(int(math.ceil(float(q[:, 0].max()) + hx)) + 2, cc1)
    r0 = max(int(math.floor(float(q[:, 1].min()) - hy)) - 1, rr0)
    r1 = min(int(math.ceil(float(q[:, 1].max()) + hy)) + 2, rr1)
    if r1 <= r0 or c1 <= c0:
        return 0, 0, 0, 0
    return r0, r1, c0, c1


#: voxels per batch where the frame walks over all of them (per-voxel temporaries ~50 B each)
_BATCH = 1 << 20

#: rays cast per batch for a region of a large image (the camera casts whole image rows)
_REGION_RAY_BATCH = 1 << 16


def _batches(n: int, device, arange: bool = True):
    """``(s, e, indices s..e-1 (e-s,) int64 or None)`` over ``n`` voxels in batches of :data:`_BATCH`."""
    for s in range(0, n, _BATCH):
        e = min(s + _BATCH, n)
        yield s, e, torch.arange(s, e, device=device) if arange else None


def _expand(t: torch.Tensor, n: int) -> torch.Tensor:
    return t.expand(n, *t.shape[1:]) if t.shape[0] == 1 else t


def _to_image(frame: _Frame, window_tensor: torch.Tensor, fill: float = 0.0) -> torch.Tensor:
    """A ``(..., h, w)`` tensor over the frame's window placed into a ``(..., H, W)`` image of the
    frame's region (the whole image unless it is rendered region by region)."""
    r0, r1, c0, c1 = frame.window
    rr0, rr1, cc0, cc1 = frame.region
    out = torch.full((*window_tensor.shape[:-2], rr1 - rr0, cc1 - cc0), fill, dtype=window_tensor.dtype,
                     device=window_tensor.device)
    if r1 > r0 and c1 > c0:
        out[..., r0 - rr0:r1 - rr0, c0 - cc0:c1 - cc0] = window_tensor
    return out
