"""A splatting frame: voxels, footprints, sheets, compositing, the image."""
from __future__ import annotations

import dataclasses

import torch

from ... import reconstruction as rec
from ...classify import grid_inputs
from ...compositing import Alpha, alpha_planes, Average, classify_profile, MIP, on_background, XRay
from ...footprint import prefilter
from ...plan import plan as make_plan
from ...transfer import TransferFunction1D, ValueTable
from ...shading import normal_dot_eye
from .options import classification, SplatOptions, TENSOR_BSPLINE
from .bspline import render_tensor_bspline
from .axes import major_axis
from .voxels import (_coefficients, _component_gradients, _post_voxels, _pre_voxels, _profile_voxels, _table,
                     _Voxels, COEFFICIENT_CACHE_SAMPLES, ghost_layers)
from .ewa import Geometry, LatticeProjection, LazyRows, project_footprints, project_slice_footprints
from .frame import _Frame, _to_image
from .raster import _canvas, _splat
from .sheets import _make_sheets
from .composite import _Compositor, _mip


def _prefilter_dims(scene, opts: SplatOptions) -> tuple[int, ...]:
    """Data dims the prefilter deconvolves: within the slices of axis-aligned sheets (what they
    reconstruct is the 2-D footprint of a slice) for sheet-based value splatting, else all three."""
    if opts.sheet_mode == "axis_aligned" and isinstance(scene.compositing, (Alpha, MIP)):
        axis, _ = major_axis(scene.camera, scene.volume)
        return tuple(d for d in range(3) if d != 2 - axis)
    return (0, 1, 2)


def render(scene, opts: SplatOptions, stats):
    if opts.kernel == TENSOR_BSPLINE:
        table_1d = _value_table(scene, stats) if isinstance(scene.compositing, Alpha) else None
        return render_tensor_bspline(scene, opts, stats, table_1d)
    vol, cam, op, tf = scene.volume, scene.camera, scene.compositing, scene.transfer
    dtype, device = vol.data.dtype, vol.data.device
    pl = make_plan(scene)
    table = _table(opts, stats)
    stats.ran("footprint")
    pre = isinstance(op, Alpha) and classification(scene, opts) == "pre"
    accumulate = pre or isinstance(op, (Average, XRay))      # kernels cut to the box along the rays
    dims = _prefilter_dims(scene, opts)
    pads = ghost_layers(scene, opts, accumulate)
    vox = _voxels(scene, opts, pl, table, pre, dims, pads, stats)
    if pl.gradient:
        stats.ran("gradient")
    if pl.hessian:
        stats.ran("hessian")
    if pl.shading:
        stats.ran("shading")

    slices = opts.sheet_mode == "axis_aligned" and (isinstance(op, MIP) or (isinstance(op, Alpha) and not pre))
    # an orthographic camera's centres and depths, from the lattice index (the geometries' q and z)
    centres = LatticeProjection(cam, vox.origin, vox.spacing) if cam.orthographic else None
    if slices:   # sheets of values reconstruct each slice where the rays cross it
        axis, _ = major_axis(cam, vol)
        geom = _project(vox, lambda world: project_slice_footprints(cam, vol.spacing, world, axis), centres)
    else:
        geom = _project(vox, lambda world: project_footprints(cam, vol.spacing, world), centres)
    frame = _Frame(scene, opts, table, vox, geom, dtype, device)
    frame.slice_axis = axis if slices else None
    # the splatted voxels, int32 (the voxel set has < 2^31): one index a voxel kept for the frame
    idx = torch.arange(len(vox), dtype=torch.int32, device=device) if bool(frame.ahead.all()) else \
        frame.ahead.nonzero()[:, 0].to(torch.int32)
    frame.set_window(idx)
    table_1d = _value_table(scene, stats) if isinstance(op, Alpha) and not pre else None

    regions = _regions(frame)
    if regions is None:   # the whole image at once
        colour, alpha = _region_image(frame, vox, idx, pre, table_1d)
        image = on_background(colour, alpha, scene.background)
    else:                 # region by region into the finished image (see _regions)
        if isinstance(op, (Alpha, MIP)):   # the whole frame's sheets: the work budget and their range
            frame.sheet_extent = _make_sheets(frame, vox, idx).extent
        frame.canvas_origin = frame.window[0], frame.window[2]
        image = torch.empty(cam.height, cam.width, 3, dtype=dtype, device=device)
        alpha = torch.empty(cam.height, cam.width, dtype=dtype, device=device)
        chunk = min(int(opts.chunk_entries), REGION_CHUNK_ENTRIES)
        for region, part in frame.touching_regions(idx, regions):
            frame.set_region(region, chunk)
            frame.set_window(part)
            colour_r, alpha_r = _region_image(frame, vox, part, pre, table_1d)
            r0, r1, c0, c1 = region
            image[r0:r1, c0:c1] = on_background(colour_r, alpha_r, scene.background).reshape(r1 - r0, c1 - c0, 3)
            alpha[r0:r1, c0:c1] = alpha_r.reshape(r1 - r0, c1 - c0)
            del colour_r, alpha_r

    stats.samples = int(idx.numel())
    ghosts = vox.ghost_count() if len(idx) == len(vox) else 0   # every voxel: the set's own count
    exact = clipped = 0
    shape = torch.tensor(vol.shape, device=device)
    for s in range(0, len(idx), _PROJECT_CHUNK):   # per batch: no voxel-set-sized temporaries
        part = idx[s:s + _PROJECT_CHUNK]
        if len(idx) != len(vox):
            ijk = vox.ijk[part]
            ghosts += int(((ijk < 0) | (ijk >= shape)).any(1).sum())
        if not cam.orthographic:   # only perspective voxels get exact footprints
            exact += int(frame.near[part].sum())
        clipped += int((~frame.whole[part]).sum()) if accumulate else 0
    stats.counters.update({"voxels_splatted": int(idx.numel()), "ghost_voxels": ghosts,
                           "exact_voxels": exact, "clipped_voxels": clipped,
                           "sheets": int(frame.n_sheets), "regions": 1 if regions is None else len(regions),
                           "footprint_entries": int(frame.entries),
                           "slice_entries": int(frame.pairs), "convolved_sheets": int(frame.convolutions)})
    return image.reshape(cam.height, cam.width, 3), alpha.reshape(cam.height, cam.width), None


def _region_image(frame: _Frame, vox: _Voxels, idx, pre: bool, table_1d):
    """The frame's region (the whole image unless it is rendered region by region) from voxels
    ``idx``: colour ``(h·w, 3)`` and opacity ``(h·w,)`` in the volume's dtype, before the background."""
    scene, dtype = frame.scene, frame.dtype
    op, tf = scene.compositing, scene.transfer
    if isinstance(op, Alpha):
        if pre:
            colour, alpha = _alpha_pre(frame, vox, idx)
        else:
            colour, alpha = _alpha_post(frame, vox, idx, table_1d)
    elif isinstance(op, MIP):
        value = _mip(frame, vox, idx)
        colour, alpha = classify_profile(value.reshape(-1), frame.box_length().reshape(-1) > 0, tf)
    else:
        integral = _accumulate(frame, idx, vox.value[:, None])[0].reshape(-1)
        if isinstance(op, XRay):
            alpha = -torch.expm1(-op.scale * integral.clamp_min(0))
            colour = alpha[:, None].expand(-1, 3)
        else:
            length = frame.box_length().reshape(-1).to(dtype)
            hit = length > 0
            value = integral / torch.where(hit, length, torch.ones_like(length))
            colour, alpha = classify_profile(value, hit, tf)
    return colour.reshape(-1, 3).to(dtype), alpha.reshape(-1).to(dtype)


#: images of more pixels than this are rendered region by region (:func:`_regions`); smaller ones
#: at once (a region's set-up repeats per region, and the whole image is the fastest)
ONE_REGION_PIXELS = 1 << 20

#: pixels of one region at most; fewer where the convolution's canvas margins (the footprint's
#: size in half-pixel cells) would make a region's canvas larger than :data:`REGION_CANVAS_CELLS`
REGION_PIXELS = 1 << 16

#: half-pixel canvas cells of one region's canvas (margins included) at most, unless the footprint
#: alone is larger (then regions of :data:`MIN_REGION_SIDE` pixels)
REGION_CANVAS_CELLS = 1 << 20

#: the least side of a region in pixels
MIN_REGION_SIDE = 32

#: batch sizes (``chunk_entries``) in a region: its buffers, canvases and compositing temporaries
#: are bounded by a few times this many cells whatever the option says, so that what one region
#: holds stays within a fixed working set
REGION_CHUNK_ENTRIES = 1 << 18


def _regions(frame: _Frame):
    """The image rectangles ``(R0, R1, C0, C1)`` a large frame is rendered in, row by row, or None
    for one at once (images of at most :data:`ONE_REGION_PIXELS`).

    Each region composites the sheets of the voxels whose footprints touch it into the finished
    image's pixels, so the rays, the sheet buffers and canvases, and the compositor's planes are
    those of one region; the image is the same as at once (up to the order of float sums): every
    pixel sees the same voxels through the same footprints. Square regions: the convolution's canvas
    adds the footprint's width on every side, so a region's canvas over its pixels is smallest for
    a square, of side ``√REGION_PIXELS`` or less where the margins would make the canvas larger
    than :data:`REGION_CANVAS_CELLS`."""
    h, w = frame.h, frame.w
    if h * w <= ONE_REGION_PIXELS:
        return None
    side = int(REGION_PIXELS ** 0.5)
    if frame.use_convolution(True) and frame.hw:
        _, (kx, ky), _ = _canvas(frame)
        margin = 2 * max(kx, ky) + 1
        fit = (int(REGION_CANVAS_CELLS ** 0.5) - margin) // 2
        side = min(side, max(fit, MIN_REGION_SIDE))
    side = max(side, MIN_REGION_SIDE)
    return [(r0, min(r0 + side, h), c0, min(c0 + side, w)) for r0 in range(0, h, side) for c0 in range(0, w, side)]


#: voxels projected per batch by :func:`_project` (its float64 temporaries are ~50 times this in bytes)
_PROJECT_CHUNK = 1 << 20


def _project(vox: _Voxels, project, centres) -> Geometry:
    """``project(world (n, 3)) -> Geometry`` over all voxels. ``centres``: the
    :class:`~.ewa.LatticeProjection` of an orthographic camera (None otherwise): every field but
    the centres and depths is shared (leading dimension 1), taken from one voxel's projection, and
    ``q`` and ``z`` come from ``centres`` — kept for a small set (the frame reads them often), else
    :class:`~.ewa.LazyRows` that project the voxels asked for when asked (affine in the lattice
    index: no per-voxel arrays kept). Perspective cameras: a batch of :data:`_PROJECT_CHUNK`
    voxels at a time into preallocated fields."""
    n = len(vox)
    dev = vox.ijk.device
    if centres is not None and n > 0:
        one = project(vox.world_at(torch.zeros(1, dtype=torch.int64, device=dev)))
        fields = {f.name: getattr(one, f.name) for f in dataclasses.fields(Geometry)}
        if n <= _PROJECT_CHUNK:   # a small set: its centres and depths kept (the frame reads them often)
            fields["q"], fields["z"] = centres.centres(vox.ijk), centres.depths(vox.ijk)
            return Geometry(**fields)
        fields["q"] = LazyRows((n, 2), lambda idx: centres.centres(vox.ijk.index_select(0, idx)))
        fields["z"] = LazyRows((n,), lambda idx: centres.depths(vox.ijk.index_select(0, idx)))
        return Geometry(**fields)
    first = project(vox.world_at(torch.arange(min(n, _PROJECT_CHUNK), device=dev)))
    if n <= _PROJECT_CHUNK:
        return first
    fields = {}
    for f in dataclasses.fields(Geometry):
        t = getattr(first, f.name)
        fields[f.name] = t if (f.name not in ("q", "z") and t.shape[0] == 1) else t.new_empty((n, *t.shape[1:]))
    for s in range(0, n, _PROJECT_CHUNK):
        e = min(s + _PROJECT_CHUNK, n)
        part = first if s == 0 else project(vox.world_at(torch.arange(s, e, device=dev)))
        for name, t in fields.items():
            if t.shape[0] == n:
                t[s:e] = getattr(part, name)
        del part
    return Geometry(**fields)


def _voxels(scene, opts: SplatOptions, pl, table, pre: bool, dims, pads, stats) -> _Voxels:
    """The frame's voxel set: pre-classified (``pre``), post-classified (alpha) or profile values,
    cached on the volume, with the gradients and curvatures the plan and the TF call for."""
    vol, cam, op, tf = scene.volume, scene.camera, scene.compositing, scene.transfer
    dtype, radius = vol.data.dtype, opts.support
    kernel = (opts.kernel, opts.support, opts.sigma if opts.kernel == "gaussian" else None)
    if pre and "normal_eye" in tf.needs:   # a view-dependent TF: classified in every frame
        vox = _pre_voxels(vol, tf, dtype, radius, pads, cam)
    elif pre:
        vox = stats.cached(vol, ("splat_voxels", "pre", tf.key, radius, pads, dtype),
                           lambda: _pre_voxels(vol, tf, dtype, radius, pads))
    elif isinstance(op, Alpha):
        key = ("splat_voxels", "post", tf.key, opts.prefilter and dims, kernel, pads, dtype)
        vox = stats.cached(vol, key, lambda: _post_voxels(vol, tf, radius, dtype,
                                                          _coefficients(vol, opts, table, dims, stats), pads))
    else:
        key = ("splat_voxels", "profile", float(opts.cull), opts.prefilter and dims, kernel, pads, dtype)
        vox = stats.cached(vol, key, lambda: _profile_voxels(vol, float(opts.cull), dtype,
                                                             _coefficients(vol, opts, table, dims, stats),
                                                             radius, pads))
    if pl.gradient and vox.gradient is None and isinstance(op, Alpha):
        # the voxels' gradients, kept with the cached voxel set (built once per volume and TF);
        # a ghost carries its image's gradient with the mirrored components negated
        def voxel_gradients():
            dims_or_none = dims if (not pre and opts.prefilter) else None
            if vol.data.numel() > COEFFICIENT_CACHE_SAMPLES and not vol.is_cached(("gradient", "central", vol.data.dtype)):
                # a large volume: one component at a time (the cached grid and its prefiltered copy
                # would be six volumes at once)
                return _component_gradients(vol, vox, table, dims_or_none, dtype)
            grad = rec.grid_gradient(vol)
            if not pre and opts.prefilter:   # splatted like the values: prefiltered to interpolate
                grad = torch.stack([prefilter(g, table, dims) for g in grad], 0)
            return (grad.reshape(3, -1)[:, vox.src].T * vox.sign).to(dtype).contiguous()
        vox.gradient = stats.timed(True, voxel_gradients)
    if not pre and isinstance(op, Alpha) and "curvature" in tf.needs and vox.curvature is None:
        # κ1, κ2 at the voxels, splatted like the values (a ghost's mirror image has the same)
        def voxel_curvatures():
            k = torch.stack(grid_inputs(vol, tf)["curvature"], 0).to(vol.data.dtype)
            if opts.prefilter:
                k = torch.stack([prefilter(c, table, dims) for c in k], 0)
            return k.reshape(2, -1)[:, vox.src].T.to(dtype).contiguous()
        vox.curvature = stats.timed(True, voxel_curvatures)
    return vox


def _accumulate(frame: _Frame, idx, vals):
    """Order-independent accumulation of the line integrals ``Σ vals·∫k ds`` over voxels ``idx``,
    every kernel cut to the box -> ``(C, H, W)``."""
    local = torch.zeros(len(idx), dtype=torch.int64, device=frame.device)
    buf = _splat(frame, idx, local, 1, vals[idx], False, clip=True)
    return _to_image(frame, buf[:, 0]) * frame.hits()


def _alpha_pre(frame: _Frame, vox: _Voxels, idx):
    """Pre-classified sheets: extinction and premultiplied colour add up within a sheet (kernels cut
    to the box), sheets composite front to back. Returns colour ``(H·W, 3)`` and opacity ``(H·W,)``."""
    scene, dt, dev = frame.scene, frame.dtype, frame.device
    rgb = vox.rgb
    if scene.shading is not None:
        if frame.cam.orthographic:
            to_eye = -torch.tensor(frame.cam.forward, dtype=dt, device=dev)[None]
        else:
            d = torch.tensor(frame.cam.eye, dtype=torch.float64, device=dev) - vox.world_at()
            to_eye = (d / torch.linalg.vector_norm(d, dim=-1, keepdim=True).clamp_min(1e-300)).to(dt)
        rgb = scene.shading.shade_cos(rgb, normal_dot_eye(vox.gradient, to_eye))
    tau = -vox.log_t / scene.transfer.unit_distance(frame.vol)          # extinction per world unit
    vals = torch.cat([tau[:, None], tau[:, None] * rgb], 1)
    r0, r1, c0, c1 = frame.window
    colour = torch.zeros(3, r1 - r0, c1 - c0, dtype=dt, device=dev)
    log_t = torch.zeros(r1 - r0, c1 - c0, dtype=dt, device=dev)
    if len(idx) and frame.hw:
        for buf, s0, s1 in _make_sheets(frame, vox, idx).chunks(vals, 4, clip=True):
            e = buf[0]                                                # (n, h, w) sheet optical depths
            # a sheet is a homogeneous slab: its colour is the extinction-weighted mean ∫τc / ∫τ
            rgb = buf[1:4] / torch.where(e > 0, e, torch.ones_like(e))
            colour, log_t = alpha_planes(colour, log_t, rgb, -e)
    hits = frame.hits()
    colour, log_t = _to_image(frame, colour) * hits, _to_image(frame, log_t) * hits
    return colour.permute(1, 2, 0).reshape(-1, 3), -torch.expm1(log_t).reshape(-1)


def _value_table(scene, stats) -> ValueTable | None:
    """A 1-D TF's post-classification table, the ray caster's (the same cache entry), or None."""
    vol, tf = scene.volume, scene.transfer
    if not isinstance(tf, TransferFunction1D):
        return None
    unit, dtype, device = tf.unit_distance(vol), vol.data.dtype, vol.data.device
    return stats.cached(vol, ("value_table", tf.key, unit, dtype, str(device)),
                        lambda: ValueTable(tf, 1.0 / unit, dtype, device))


def _alpha_post(frame: _Frame, vox: _Voxels, idx, table: ValueTable | None = None):
    """Post-classified sheets: every sheet holds its reconstructed value (and gradient, curvatures)
    where each ray crosses it; along each ray the values are interpolated linearly between consecutive
    sheets, classified at ``subsamples`` points per interval, shaded, opacity-corrected for the
    length of the ray each point stands for (clipped to the box) and composited front to back."""
    scene, dt, dev = frame.scene, frame.dtype, frame.device
    pl = make_plan(scene)
    # channels: the value, then (per the plan / TF) the gradient and the curvatures
    extra = ([vox.gradient] if pl.gradient else []) + ([vox.curvature] if vox.curvature is not None else [])
    # the value alone is a view (no copy of a voxel-set-sized array)
    vals = torch.cat([vox.value[:, None]] + extra, 1) if extra else vox.value[:, None]
    chans = vals.shape[1]
    if len(idx) == 0 or frame.hw == 0:
        rr0, rr1, cc0, cc1 = frame.region
        n = (rr1 - rr0) * (cc1 - cc0)
        return torch.zeros(n, 3, dtype=dt, device=dev), torch.zeros(n, dtype=dt, device=dev)
    r0, r1, c0, c1 = frame.window
    t_near, t_far = (frame.window_part(k).to(dt) for k in (2, 3))
    to_eye = -frame.window_part(1).to(dt) if pl.shading else None
    comp = _Compositor(frame, frame.window, to_eye, gradient=pl.gradient, curvature=vox.curvature is not None,
                       table=table)
    m = int(frame.opts.subsamples)
    skip_zero = comp.transparent_at_zero()
    prev = None                                                       # (value, aux, t) of the last sheet
    sheets = _make_sheets(frame, vox, idx)
    for buf, s0, s1 in sheets.chunks(vals, chans):
        inv = (1.0 / sheets.path(s0, s1)).to(dt)
        value = buf[0] * inv
        grad = buf[1:] * inv[None] if chans > 1 else None             # the other channels
        t = sheets.crossings(s0, s1).to(dt)
        if prev is None:                                              # the ray before the first sheet
            comp.segment(value[:1], None if grad is None else grad[:, :1], t_near, t[0].clamp_min(t_near),
                         t_near, t_far)
        else:
            value = torch.cat([prev[0], value], 0)
            t = torch.cat([prev[2], t], 0)
            grad = None if grad is None else torch.cat([prev[1], grad], 1)
        # the compositor's temporaries hold ~10 planes per sample: runs of sheets bounded by
        # chunk_entries / 4 samples (consecutive runs share their boundary sheet)
        run = max(1, frame.chunk_entries // (4 * m * frame.hw))
        for i in range(0, value.shape[0] - 1, run):
            j = min(i + run, value.shape[0] - 1) + 1
            rect = None
            if skip_zero:   # the run's samples between sheets of value 0 change nothing: only its
                # pixels where a sheet is not 0 (a sheet of a slice covers a third of the window)
                rect = _nonzero_rect(value[i:j])
                if rect is None:
                    continue
                if (rect[1] - rect[0]) * (rect[3] - rect[2]) > _RECT_SHARE * frame.hw:
                    rect = None                              # about the window: no crop
            comp.intervals(value[i:j], None if grad is None else grad[:, i:j], t[i:j], m, t_near, t_far, rect)
        prev = (value[-1:], None if grad is None else grad[:, -1:], t[-1:])
    if prev is not None:                                              # the ray after the last sheet
        comp.segment(prev[0], prev[1], prev[2][0].clamp_max(t_far), t_far, t_near, t_far)
    colour, log_t = _to_image(frame, comp.colour), _to_image(frame, comp.log_t)
    return colour.permute(1, 2, 0).reshape(-1, 3), -torch.expm1(log_t).reshape(-1)


#: a run of sheets is composited over its pixels' rectangle where that covers at most this share of
#: the window (else over the window as it is: a copy of every plane's part would cost more)
_RECT_SHARE = 0.8


def _nonzero_rect(value: torch.Tensor):
    """The rows and columns ``(r0, r1, c0, c1)`` of the pixels where any of the planes
    ``value (S, h, w)`` is not 0, or None where all are 0."""
    nz = (value != 0).any(0)
    rows, cols = nz.any(1).nonzero()[:, 0], nz.any(0).nonzero()[:, 0]
    if rows.numel() == 0:
        return None
    return int(rows[0]), int(rows[-1]) + 1, int(cols[0]), int(cols[-1]) + 1
