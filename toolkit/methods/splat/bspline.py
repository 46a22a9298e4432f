"""Interpolating splats: the tensor-product cubic B-spline kernel (``kernel="tensor_bspline"``).

The volume is modelled as ``f(x) = Σ_v c_v B3(x₁ - v₁) B3(x₂ - v₂) B3(x₃ - v₃)`` in index units, over
the interpolating coefficients ``c = reconstruction.bspline_coefficients(volume, "interp")`` (the
exact recursive prefilter, mirror boundaries; the coefficients the ray caster's
``filter="cubic_bspline_interp"`` samples), or over the samples themselves with ``prefilter=False``
(``filter="cubic_bspline"``: smooth, approximating, blurs).

**The footprint.** The kernel is separable, not radially symmetric, so no footprint table serves
every view. The samples are taken on *sample planes* perpendicular to the major viewing axis ``a``,
``subsamples = m`` per slice spacing (``s = (i + 1/2)/m`` in index units along ``a``, each standing
for its slab ``[i/m, (i + 1)/m]`` of every ray, clipped to the box). A voxel of slice ``k`` reaches
the planes with ``|s - k| < 2`` (4·m of them) and leaves on each the stamp
``c_v·B3(s - k)·B3(δ₁)·B3(δ₂)``, ``δ`` the in-plane index offset from the voxel to where the pixel's
ray crosses the plane. For an orthographic camera ``δ = A⁻¹(q - q_v(s))``, ``A`` the 2×2 map from
in-plane index to pixels: the footprint is a sheared 4×4-voxel parallelogram (its centre sliding
with ``s`` by the ray's in-plane shift), scaled by the kernel's third factor; for a perspective
camera each ray's crossing is computed (a quadrilateral). The gradient's stamps are the kernel's
derivatives over the same coefficients: ``B3'(s - k)B3B3``, ``B3(s - k)B3'B3``, ``B3(s - k)B3B3'``
(index units, divided by the spacing).

**What is exact.** Every plane holds, at every pixel, the interpolating B-spline field (and its
gradient) exactly at that ray's crossing, up to float rounding: the splat evaluates the same
function as the ray caster's ``filter="cubic_bspline_interp", gradient="filter"``, for every view
direction, and reproduces the samples at the grid points. What differs from the ray caster is the
sampling along the rays only: midpoint samples ``1/m`` slice apart (``step ≈ 1/(m·|cos|)`` voxels)
instead of a fixed step. Classification and shading are the ray caster's post-classification
(:class:`~.composite._Compositor`); xray and average integrate the same samples over their lengths,
mip takes the largest sample (of the samples, not of the continuous profile).

**Cost.** 4·m stamps per voxel (radial sheets: one), each over the pixels of a ``4×4``-voxel
parallelogram, evaluated per voxel-pixel pair (the stamps depend on each voxel's sub-pixel phase, so
the shared-footprint convolution does not apply).

Ghost voxels (mirrored) extend the coefficients one slice beyond the faces along ``a`` and two within
the slices, so the field inside the box is complete. Voxels whose whole ``±4``-voxel coefficient
neighbourhood classifies to zero opacity are not splatted (alpha: the field is a convex combination of
the coefficients within 2 voxels); mip / average / xray skip ``|c| <= cull·max|c|``.

Refused (``ValueError`` naming the option, :func:`.options._check_tensor_bspline` and
:func:`.options._supports_tensor_bspline`): ``classification="pre"`` and transfer functions over labels
(pre-classified splatting needs the kernel's line integral, a 2-D table per view, not built),
``sheet_mode="image_aligned"``, ``sheet_thickness``, ``rasterize="convolve"``, ``radius``, curvature
transfer functions, images over ``render.ONE_REGION_PIXELS`` (not rendered region by region), and a
perspective eye among the slices. The EWA low-pass (``antialiasing``, ``pixel_variance``) belongs to the
radial kernels' footprints: this kernel's planes are sampled at the rays' crossings, as a ray caster
samples (no low-pass where voxels project below a pixel).
"""
from __future__ import annotations

import math

import torch

from ... import reconstruction as rec
from ..._validate import within_budget
from ...compositing import Alpha, classify_profile, MIP, on_background, XRay
from ...plan import plan as make_plan
from ...footprint import b3
from .axes import major_axis
from .frame import box_rays
from .options import TENSOR_BSPLINE, TENSOR_BSPLINE_SUPPORT
from .voxels import _post_voxels, _profile_voxels, _Voxels
from .ewa import _ray_space
from .composite import _Compositor

#: the support radius of the cubic B-spline in voxel units (per axis)
SUPPORT = TENSOR_BSPLINE_SUPPORT


def b3_prime(x: torch.Tensor) -> torch.Tensor:
    """``B3'(x)``, same shape."""
    ax = x.abs()
    a, b = (2.0 - ax).clamp_min(0), (1.0 - ax).clamp_min(0)
    return torch.sign(x) * (2.0 * (b * b) - 0.5 * (a * a))


class _Planes:
    """The sample planes of a frame: the camera's rays over the image, the major axis ``a`` (world
    axis 0 = x .. 2 = z), the in-slice world axes ``(b1, b2)``, the ray segments in the box, and
    the planes ``s = (i + 1/2)/m`` (index units along ``a``, ``i = 0 .. m·(n_a - 1) - 1``) front to
    back, each standing for the slab ``[i/m, (i + 1)/m]``."""

    def __init__(self, scene, m: int, dtype, device):
        vol, cam = scene.volume, scene.camera
        self.vol, self.cam, self.m, self.dtype, self.device = vol, cam, m, dtype, device
        self.a, ascending = major_axis(cam, vol)
        self.b = tuple(d for d in range(3) if d != self.a)
        f64 = torch.float64
        origins, dirs, self.t_near, self.t_far = box_rays(cam, vol, device)
        self.h, self.w = origins.shape[:2]
        sp = torch.tensor(vol.spacing, dtype=f64, device=device)
        org = torch.tensor(vol.origin, dtype=f64, device=device)
        self.origins, self.dirs = origins, dirs
        self.o_index = (origins - org) / sp            # (h, w, 3) ray origins in index units
        self.d_index = dirs / sp                       # index units per unit of ray parameter
        da = self.d_index[..., self.a]
        self.da = torch.where(da.abs() > 1e-12, da, torch.full_like(da, 1e-12))
        n = m * (vol.dims[self.a] - 1)
        self.order = list(range(n)) if ascending else list(range(n - 1, -1, -1))

    def centre(self, i: int) -> float:
        return (i + 0.5) / self.m

    def crossing(self, s: float):
        """Ray parameter ``t (h, w)`` where each pixel's ray crosses the plane at index ``s`` along
        ``a`` and the in-slice index coordinates ``(h, w, 2)`` of the crossing."""
        t = (s - self.o_index[..., self.a]) / self.da
        x = torch.stack([self.o_index[..., b] + t * self.d_index[..., b] for b in self.b], -1)
        return t, x

    def segment(self, i: int):
        """Plane ``i``'s sample: the length ``(h, w)`` of its slab's piece of each ray inside the
        box, and the ray parameter ``(h, w)`` of the plane's crossing."""
        ta, _ = self.crossing(i / self.m)
        tb, _ = self.crossing((i + 1) / self.m)
        lo = torch.maximum(torch.minimum(ta, tb), self.t_near)
        hi = torch.minimum(torch.maximum(ta, tb), self.t_far)
        return (hi - lo).clamp_min(0), self.crossing(self.centre(i))[0]


def _stamp_boxes(planes: _Planes, vox: _Voxels, rows: torch.Tensor, s: float):
    """Pixel boxes of the footprints of voxels ``rows`` on the plane at ``s``: the projections of the
    corners of their in-slice support squares there -> first column / row ``(N,)`` and the box size."""
    vol, cam = planes.vol, planes.cam
    xyz = vox.ijk.index_select(0, rows).flip(1).to(torch.float64)     # (N, 3) x, y, z index
    xyz[:, planes.a] = s
    corners = []
    for s1 in (-SUPPORT, SUPPORT):
        for s2 in (-SUPPORT, SUPPORT):
            c = xyz.clone()
            c[:, planes.b[0]] += s1
            c[:, planes.b[1]] += s2
            corners.append(c)
    idx = torch.cat(corners, 0)
    sp = torch.tensor(vol.spacing, dtype=torch.float64, device=idx.device)
    org = torch.tensor(vol.origin, dtype=torch.float64, device=idx.device)
    q = _ray_space(cam, org + idx * sp)[0].reshape(4, -1, 2)
    qlo, qhi = q.amin(0), q.amax(0)
    c0 = torch.floor(qlo[:, 0]).to(torch.int64)
    r0 = torch.floor(qlo[:, 1]).to(torch.int64)
    bw = int((torch.ceil(qhi[:, 0]).to(torch.int64) - c0).max()) + 1
    bh = int((torch.ceil(qhi[:, 1]).to(torch.int64) - r0).max()) + 1
    return c0, r0, min(bw, planes.w + 1), min(bh, planes.h + 1)


def _splat_plane(buf: torch.Tensor, planes: _Planes, vox: _Voxels, rows: torch.Tensor, k: int, s: float,
                 x: torch.Tensor, chunk_entries: int, counters: dict) -> None:
    """Add the kernels of slice ``k``'s voxels ``rows`` to the plane at ``s``: ``buf (C, h·w + 1)``
    (the last cell takes what falls outside) gets the field's contributions ``c·B3(s - k)·B3(δ₁)B3(δ₂)``
    at each ray's crossing ``x (h, w, 2)`` (``δ`` the in-slice index offset from the voxel) and, with
    ``C = 4``, those of its index derivatives along ``a``, ``b1``, ``b2``."""
    h, w, dt = planes.h, planes.w, planes.dtype
    u = torch.tensor(s - k, dtype=dt, device=planes.device)
    axial, axial_d = b3(u), b3_prime(u)
    c0, r0, bw, bh = _stamp_boxes(planes, vox, rows, s)
    oy, ox = torch.meshgrid(torch.arange(bh, device=planes.device), torch.arange(bw, device=planes.device),
                            indexing="ij")
    oy, ox = oy.reshape(-1), ox.reshape(-1)
    xf = x.reshape(-1, 2).to(dt)
    ijk = vox.ijk.index_select(0, rows).flip(1)                   # (N, 3) x, y, z index
    v1 = ijk[:, planes.b[0]].to(dt)
    v2 = ijk[:, planes.b[1]].to(dt)
    coef = vox.value.index_select(0, rows).to(dt)
    chans = buf.shape[0]
    step = max(1, chunk_entries // max(bw * bh, 1))
    for s0 in range(0, len(rows), step):
        e = min(s0 + step, len(rows))
        col = c0[s0:e, None] + ox[None]
        row = r0[s0:e, None] + oy[None]
        inside = (col >= 0) & (col < w) & (row >= 0) & (row < h)
        pix = torch.where(inside, row * w + col, torch.zeros_like(col))
        cross = xf.index_select(0, pix.reshape(-1)).reshape(*pix.shape, 2)
        d1 = cross[..., 0] - v1[s0:e, None]
        d2 = cross[..., 1] - v2[s0:e, None]
        keep = inside & (d1.abs() < SUPPORT) & (d2.abs() < SUPPORT)
        ent = keep.reshape(-1).nonzero()[:, 0]
        d1, d2 = d1.reshape(-1).index_select(0, ent), d2.reshape(-1).index_select(0, ent)
        vi = torch.div(ent, bw * bh, rounding_mode="floor")
        c = coef[s0:e].index_select(0, vi)
        p = pix.reshape(-1).index_select(0, ent)
        b1, b2 = b3(d1), b3(d2)
        inplane = c * b1 * b2
        buf[0].index_add_(0, p, inplane * axial)
        if chans > 1:
            buf[1].index_add_(0, p, inplane * axial_d)
            buf[2].index_add_(0, p, c * b3_prime(d1) * b2 * axial)
            buf[3].index_add_(0, p, c * b1 * b3_prime(d2) * axial)
        counters["footprint_entries"] += ent.numel()


class _FrameView:
    """What :class:`~.composite._Compositor` reads of a frame, over the whole image."""

    def __init__(self, scene, planes: _Planes):
        self.scene, self.vol, self.cam = scene, scene.volume, scene.camera
        self.dtype, self.device = planes.dtype, planes.device
        self._parts = (planes.origins, planes.dirs, planes.t_near, planes.t_far)

    def window_part(self, k: int) -> torch.Tensor:
        return self._parts[k]


def render_tensor_bspline(scene, opts, stats, table_1d=None):
    """The frame with the tensor-product B-spline kernel: image ``(H, W, 3)``, alpha ``(H, W)``;
    ``table_1d``: a 1-D TF's post-classification table (alpha) or None."""
    vol, cam, op, tf = scene.volume, scene.camera, scene.compositing, scene.transfer
    dtype, device = vol.data.dtype, vol.data.device
    pl = make_plan(scene)
    coeffs = stats.timed_build(vol, ("bspline_coefficients", "interp"),
                               lambda: rec.bspline_coefficients(vol, "interp")) if opts.prefilter else vol.data
    stats.ran("footprint")
    # ghosts (z, y, x): one slice beyond each face across the planes (a plane in [0, 1] is reached
    # by slice -1); within the slices a sample's crossing lies at most half a slab's shift (at most
    # 1/(2m) <= 1/2 per axis, ``a`` being the major axis) outside the box, and the stamps reach 2
    a = major_axis(cam, vol)[0]
    pads = tuple(1 if d == 2 - a else 2 for d in range(3))
    if isinstance(op, Alpha):
        key = ("splat_voxels", "post", tf.key, TENSOR_BSPLINE, opts.prefilter, dtype)
        vox = stats.cached(vol, key, lambda: _post_voxels(vol, tf, SUPPORT, dtype, coeffs, pads))
    else:
        key = ("splat_voxels", "profile", float(opts.cull), TENSOR_BSPLINE, opts.prefilter, dtype)
        vox = stats.cached(vol, key, lambda: _profile_voxels(vol, float(opts.cull), dtype, coeffs, SUPPORT, pads))
    if pl.gradient:
        stats.ran("gradient")
    if pl.shading:
        stats.ran("shading")
    m = int(opts.subsamples)
    planes = _Planes(scene, m, dtype, device)
    h, w = planes.h, planes.w
    count = len(planes.order)
    chans = 4 if (isinstance(op, Alpha) and pl.gradient) else 1
    # every voxel is stamped on the 4·m planes its kernel spans (3·m + 1 where they meet its slice)
    box = len(vox) * 4 * m * 25.0
    within_budget(float(count) * h * w * chans + box, opts.max_samples, method="splat",
                  knobs="lower the image size or subsamples", what="plane cells and footprint entries")
    # voxels by slice (rows of the voxel set), through one stable sort of their slice index
    along = vox.ijk[:, 2 - a].to(torch.int64)
    order = torch.argsort(along, stable=True)
    bounds = torch.searchsorted(along.index_select(0, order),
                                torch.arange(-1, vol.dims[a] + 2, device=device)).tolist()
    counters = {"footprint_entries": 0}
    chunk = int(opts.chunk_entries)
    sp = vol.spacing
    if isinstance(op, Alpha):
        to_eye = -planes.dirs.to(dtype) if pl.shading else None
        comp = _Compositor(_FrameView(scene, planes), (0, h, 0, w), to_eye, gradient=pl.gradient, table=table_1d)
    else:
        best = torch.full((h, w), -math.inf, dtype=dtype, device=device)
        integral = torch.zeros(h, w, dtype=dtype, device=device)
    # planes in runs of about chunk_entries / 4 cells (the compositor's temporaries per sample)
    run = max(1, chunk // (4 * max(h * w, 1)))
    for r0 in range(0, count, run):
        run_planes = planes.order[r0:r0 + run]
        buf = torch.zeros(chans, len(run_planes), h * w + 1, dtype=dtype, device=device)
        lengths, ts = [], []
        for j, i in enumerate(run_planes):
            s = planes.centre(i)
            _, x = planes.crossing(s)
            for k in range(math.floor(s) - 1, math.floor(s) + 3):   # the slices B3 reaches
                lo, hi = bounds[k + 1], bounds[k + 2]
                if hi > lo and abs(s - k) < SUPPORT:
                    _splat_plane(buf[:, j], planes, vox, order[lo:hi], k, s, x, chunk, counters)
            length, t = planes.segment(i)
            lengths.append(length)
            ts.append(t)
        value = buf[0, :, :-1].reshape(-1, h, w)
        length = torch.stack(lengths).to(dtype)
        if isinstance(op, Alpha):
            grad = None
            if pl.gradient:   # index derivatives -> world (x, y, z) components
                comps = [None, None, None]
                comps[a] = buf[1, :, :-1].reshape(-1, h, w) / sp[a]
                for c, b in enumerate(planes.b):
                    comps[b] = buf[2 + c, :, :-1].reshape(-1, h, w) / sp[b]
                grad = torch.stack(comps, 0)
            comp.run(value, grad, length, torch.stack(ts).to(dtype))
        elif isinstance(op, MIP):
            best = torch.maximum(best, torch.where(length > 0, value, torch.full_like(value, -math.inf)).amax(0))
        else:
            integral += (value * length).sum(0)
        del buf
    t_near, t_far = planes.t_near, planes.t_far
    hit = (t_far > t_near)
    if isinstance(op, Alpha):
        colour, alpha = comp.colour.permute(1, 2, 0).reshape(-1, 3), -torch.expm1(comp.log_t).reshape(-1)
    elif isinstance(op, MIP):
        value = torch.where(torch.isfinite(best), best, torch.zeros_like(best))
        colour, alpha = classify_profile(value.reshape(-1), hit.reshape(-1), tf)
    elif isinstance(op, XRay):
        alpha = -torch.expm1(-op.scale * integral.clamp_min(0)).reshape(-1)
        colour = alpha[:, None].expand(-1, 3)
    else:
        length = (t_far - t_near).clamp_min(0).to(dtype)
        value = integral / torch.where(hit, length, torch.ones_like(length))
        colour, alpha = classify_profile(value.reshape(-1), hit.reshape(-1), tf)
    colour, alpha = colour.reshape(-1, 3).to(dtype), alpha.reshape(-1).to(dtype)
    image = on_background(colour, alpha, scene.background)
    stats.samples = len(vox)
    stats.counters.update({"voxels_splatted": len(vox), "sheets": count, "regions": 1,
                           "footprint_entries": counters["footprint_entries"]})
    return image.reshape(h, w, 3), alpha.reshape(h, w), None


