"""Compositing the planes in the intermediate image: alpha front to back (with the rays' end
samples) and the order-independent reductions (mip, minip, average, xray)."""
from __future__ import annotations

import math

import torch

from ...compositing import Average, classify_profile, MinIP, MIP, over_planes, reduce_planes, XRay
from .rays import _End, _plane_weight, _Rays
from .slices import _lut_bins, _lut_map
from .skipping import _chunk_rays, _chunk_tiles, _occupancy
from .resample import _resample
from .samples import _Classifier

# samples resampled per batched grid_sample call (the working set; never changes the image)
_GROUP_SAMPLES = 1 << 20


def _groups(act: torch.Tensor, planes: int, tile: int):
    """Split the active tiles of a chunk into groups of about ``_GROUP_SAMPLES`` samples, which
    bounds the working set (and keeps it in cache) whatever the image size."""
    size = max(1, _GROUP_SAMPLES // (planes * tile * tile))
    return [act[i:i + size] for i in range(0, len(act), size)]


# chunks of planes per window of the silhouette's single rays (few rays with short segments: wider
# windows save calls)
_RAY_WINDOW = 4


def _ray_windows(fac, chunks, rays: _Rays, sat=None):
    """Windows of planes for ``R`` single rays (``(R, 1, 1)``), each ``_RAY_WINDOW`` chunks, and per
    window the rays to resample ``(n_windows, R)`` bool: those whose samples reach its planes and,
    with ``sat`` (:func:`.skipping._occupancy` over ``chunks``), that see a non-transparent cell
    in one of its chunks (the tiles' empty-space skipping, per ray)."""
    k = _RAY_WINDOW
    windows = [(chunks[i][0], chunks[min(i + k, len(chunks)) - 1][1]) for i in range(0, len(chunks), k)]
    dev = rays.first.device
    j0 = torch.tensor([w[0] for w in windows], device=dev)[:, None]
    j1 = torch.tensor([w[1] for w in windows], device=dev)[:, None]
    todo = (rays.first.reshape(1, -1) <= j1) & (rays.last.reshape(1, -1) >= j0)
    if sat is not None:
        cover = _chunk_rays(fac, chunks, rays.iu.reshape(-1), rays.iv.reshape(-1), sat)       # (n_chunks, R)
        pad = -len(chunks) % k
        if pad:
            cover = torch.cat([cover, cover.new_zeros(pad, cover.shape[1])])
        todo &= cover.reshape(len(windows), k, -1).any(1)
    return windows, todo


def _alpha_setup(scene, opts, pl, fac, src, tiles, chunks, stats, dtype, device):
    """What every band of a frame's alpha compositing shares: the classifier and, per chunk of
    planes, the tiles to resample ``(n_chunks, n)`` bool (footprint and empty-space skipping), and the
    occupancy tables (:func:`.skipping._occupancy`; None: no skipping) the silhouette's rays skip by."""
    cls = _Classifier(scene, opts, pl, fac, src, dtype, device)
    sat = None
    # (the smooth filters reach a cell beyond and overshoot: no cell-range test bounds them)
    if opts.skip_empty and src.kind in ("lut", "rgba") and src.sampler is None:
        sat = _occupancy(scene, opts, fac, src, chunks, stats)
        stats.ran("skipping")
    return cls, _chunk_tiles(fac, tiles, chunks, sat).to(device), sat


def _alive_threshold(opts):
    """The transmittance above which a ray still composites (None: no early termination)."""
    thr = opts.early_termination
    return None if thr is None or thr >= 1 else 1.0 - float(thr)


def _render_alpha(cls, todo, opts, fac, src, rays: _Rays, t: int, chunks, counters, dtype, device):
    """Front-to-back alpha compositing of the tiles of ``rays`` (``B`` tiles of ``t × t`` pixels, or
    ``B`` single rays with ``t = 1``; ``todo (n_chunks, B)``: the tiles each chunk of planes
    resamples): premultiplied colour ``(3, B, t, t)``, opacity ``(B, t, t)`` and the number of
    samples. ``counters``: the tile counters to add to (None: not counted)."""
    n = rays.s_in.shape[0]
    trans = torch.ones(n, t, t, dtype=dtype, device=device)
    colour = torch.zeros(3, n, t, t, dtype=dtype, device=device)          # channels first
    t_alive = _alive_threshold(opts)
    order = range(len(chunks)) if fac.front_slice == 0 else range(len(chunks) - 1, -1, -1)
    near, far = (0, 1) if fac.front_slice == 0 else (1, 0)        # the ends' order along the view
    samples = _composite_ends(cls, rays, rays.ends[near], trans, colour)
    # each tile's largest transmittance, updated where a group composites (not read per chunk)
    tile_max = None if t_alive is None else trans.reshape(n, -1).amax(1)
    # the tiles each chunk has to do, counted once (chunks with none cost no tensor operation)
    todo_count = todo.sum(1).tolist()
    for i in order:
        j0, j1 = chunks[i]
        if counters is not None:
            counters["tile_chunks_empty"] += n - todo_count[i]
        if todo_count[i] == 0:
            continue
        active = todo[i] if t_alive is None else todo[i] & (tile_max > t_alive)
        act_all = active.nonzero()[:, 0]
        if counters is not None:
            counters["tile_chunks_terminated"] += todo_count[i] - len(act_all)
            counters["tile_chunks_sampled"] += len(act_all)
        for act in _groups(act_all, j1 - j0 + 1, t):
            tr_a, c_a = trans[act], colour[:, act]
            samples += _composite_chunk(src, cls, fac, rays, act, j0, j1, tr_a, c_a, dtype)
            trans[act], colour[:, act] = tr_a, c_a
            if tile_max is not None:
                tile_max[act] = tr_a.reshape(len(act), -1).amax(1)
    samples += _composite_ends(cls, rays, rays.ends[far], trans, colour)
    return colour, 1.0 - trans, samples


def _render_alpha_rays(cls, sat, opts, fac, src, edges: _Rays, chunks, dtype, device):
    """Front-to-back alpha compositing of ``R`` single rays (the silhouette's exact rays, ``(R, 1,
    1)``) in windows of planes (:func:`_ray_windows`; ``sat``: its occupancy tables or None):
    colour ``(3, R)``, opacity ``(R,)`` and the number of samples."""
    R = edges.s_in.shape[0]
    windows, todo = _ray_windows(fac, chunks, edges, sat)
    colour, alpha, samples = _render_alpha(cls, todo, opts, fac, src, edges, 1, windows, None, dtype, device)
    return colour.reshape(3, R), alpha.reshape(R), samples


def _composite_chunk(src, cls, fac, rays: _Rays, group, j0, j1, trans, colour, dtype) -> int:
    """Composite planes ``j0 .. j1`` of the batch entries ``group (G,)`` of ``rays`` front to back into
    ``trans (G, h, w)`` and ``colour (3, G, h, w)`` (in place, :func:`toolkit.compositing.over_planes`).
    Returns the samples taken."""
    part = rays.take(group)
    smp = _resample(src, fac, part, j0, j1, dtype)
    prem, tr = cls.full(smp, part, j0)                              # (3, K, G, h, w), (K, G, h, w)
    over_planes(colour, trans, prem, tr, reverse=fac.front_slice != 0)
    return smp.out.shape[0] * smp.out[0, 0].numel()


def _composite_ends(cls, rays: _Rays, end: _End, trans, colour) -> int:
    """Composite the rays' first or last samples, all at once, behind what ``trans (*S)`` and
    ``colour (3, *S)`` hold (in place). Returns the samples."""
    if len(end.ray) == 0:
        return 0
    flat = end.ray
    step = None if rays.step_world is None else rays.step_world.reshape(-1)[flat]
    to_eye = None if rays.to_eye is None else rays.to_eye.reshape(3, -1)[:, flat]
    prem, tr = cls.weighted(end.vals, end.labels, end.index, end.w, step, to_eye)
    t_flat, c_flat = trans.view(-1), colour.view(3, -1)
    t_end, c_end = t_flat[flat], c_flat[:, flat]
    over_planes(c_end, t_end, prem.to(colour.dtype)[:, None], tr.to(trans.dtype)[None])
    t_flat[flat], c_flat[:, flat] = t_end, c_end
    return len(flat)


def _profile_setup(fac, tiles, chunks, device):
    """Per chunk of planes, the tiles its planes project onto ``(n_chunks, n)`` bool."""
    return _chunk_tiles(fac, tiles, chunks, None).to(device)


def _profile_empty(op) -> float:
    """The reduction's start value: 0 for max and sums, inf for min."""
    return 0.0 if isinstance(op, MIP) else (math.inf if isinstance(op, MinIP) else 0.0)


def _render_profile(scene, opts, fac, src, rays: _Rays, t: int, todo, chunks, counters, dtype, device):
    """mip / minip / average / xray: order-independent reductions over the planes of the tiles of
    ``rays`` (or single rays, see :func:`_render_alpha`); returns what it does."""
    op = scene.compositing
    n = rays.s_in.shape[0]
    acc = torch.full((n, t, t), _profile_empty(op), dtype=dtype, device=device)     # max / min / sum per ray
    samples = 0
    for end in rays.ends:     # the rays' first and last samples
        samples += _reduce_ends(end, op, acc)
    todo_count = todo.sum(1).tolist()
    for i, (j0, j1) in enumerate(chunks):
        if todo_count[i] == 0:
            if counters is not None:
                counters["tile_chunks_empty"] += n
            continue
        act_all = todo[i].nonzero()[:, 0]
        if counters is not None:
            counters["tile_chunks_empty"] += int(n - len(act_all))
            counters["tile_chunks_sampled"] += len(act_all)
        for act in _groups(act_all, j1 - j0 + 1, t):
            a_ = acc[act]
            samples += _reduce_chunk(src, fac, rays, act, j0, j1, op, a_, dtype)
            acc[act] = a_
    c, a_ = _profile_finish(scene, opts, fac, acc, rays, dtype)
    return c.reshape(3, n, t, t), a_.reshape(n, t, t), samples


def _render_profile_rays(scene, opts, fac, src, edges: _Rays, chunks, dtype, device):
    """The reductions of ``R`` single rays (see :func:`_render_alpha_rays`); returns what it does."""
    R = edges.s_in.shape[0]
    windows, todo = _ray_windows(fac, chunks, edges)
    c, a_, samples = _render_profile(scene, opts, fac, src, edges, 1, todo, windows, None, dtype, device)
    return c.reshape(3, R), a_.reshape(R), samples


def _profile_finish(scene, opts, fac, acc, rays: _Rays, dtype):
    """The reduced profiles ``acc (*S)`` classified: colour ``(3, N)`` and opacity ``(N,)``."""
    op, tf = scene.compositing, scene.transfer
    length = rays.s_out - rays.s_in                              # plane steps inside the box
    if isinstance(op, (MIP, MinIP)):
        lo, sc = _lut_map(scene.volume, _lut_bins(scene, opts))
        hit = (acc > 0) & torch.isfinite(acc)
        value = lo + (acc - 1.5) / sc if sc > 0 else torch.full_like(acc, lo)
        value = torch.where(hit, value, torch.zeros_like(value))
    else:
        hit = length > 0
        if isinstance(op, Average):
            value = acc / torch.where(hit, length, torch.ones_like(length)).to(dtype)
        else:
            step = fac.world_step if rays.step_world is None else rays.step_world
            value = acc * step
    if isinstance(op, XRay):
        c, a_ = op.finish({"integral": value.reshape(-1)})
    else:
        c, a_ = classify_profile(value.reshape(-1), hit.reshape(-1), tf)
    return c.to(dtype).T, a_.to(dtype)


def _reduce_chunk(src, fac, rays: _Rays, group, j0, j1, op, acc, dtype) -> int:
    """Reduce planes ``j0 .. j1`` of the batch entries ``group`` of ``rays`` into ``acc (G, h, w)``
    (in place, :func:`toolkit.compositing.reduce_planes`): max / min of the LUT coordinate (0: no
    sample) or the sum of values weighted by their plane steps."""
    smp = _resample(src, fac, rays.take(group), j0, j1, dtype)
    v = smp.out[:, 0]                                                  # (K, G, h, w)
    plane_w = torch.tensor([_plane_weight(j, fac.last_plane) for j in range(j0, j0 + v.shape[0])],
                           dtype=v.dtype, device=v.device)
    # LUT coordinate 0 (the zero padding outside the box) is no sample; a zero value adds nothing
    reduce_planes(op, acc, v, (v != 0) * plane_w[:, None, None, None])
    return v.numel()


def _reduce_ends(end: _End, op, acc) -> int:
    """Fold the rays' first or last samples into ``acc (*S)``: their values, or weight · value."""
    if len(end.ray) == 0:
        return 0
    a_flat, v = acc.view(-1), end.vals[0].to(acc.dtype)
    a_end = a_flat[end.ray]
    reduce_planes(op, a_end, v[None], end.w.to(acc.dtype)[None])
    a_flat[end.ray] = a_end
    return len(end.ray)
