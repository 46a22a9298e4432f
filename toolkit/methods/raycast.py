"""Image-order ray casting (Levoy 1988), vectorized over chunks of rays and runs of samples.

Per chunk of rays, samples are taken in runs of ``chunk_samples`` along the ray lattice (see
``_rays``): reconstruction (one batched ``grid_sample`` over all fields the plan needs),
classification (post, pre, or pre with opacity-weighted colours), optional Blinn-Phong shading, and
compositing of the run by the scene's operator. Rays that finished or terminated early are dropped
from the working set after each run (compaction), so dead rays cost nothing.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from .. import acceleration
from .. import reconstruction as rec
from ..classify import classify_grid, hessian_from_planes, tf_inputs
from ..compositing import Alpha, FirstHit, on_background
from ..plan import plan as make_plan
from ..shading import headlight_cos, normal_dot_eye
from ..transfer import TransferFunction1D, ValueTable, log_transmittance
from . import MethodSpec, register
from ._rays import RaySet, cast_rays, check_step

CLASSIFICATIONS = ("post", "pre", "pre_weighted", "preintegrated")
ORDERS = ("front_to_back", "back_to_front")
SKIPPING = (None, "octree", "distance")


@dataclass(frozen=True)
class RaycastOptions:
    """Knobs of the ray caster.

    step: sample distance in units of the smallest voxel spacing.
    filter: reconstruction filter: "nearest", "trilinear", "cubic_bspline", "catmull_rom".
    gradient: "central" (grid central differences, interpolated) or "filter" (the filter's own
        derivative).
    classification: "post" (classify the reconstructed value), "pre" (classify the grid, interpolate
        colour and opacity), "pre_weighted" (interpolate opacity-weighted colours: no colour bleeding),
        "preintegrated" (Engel et al. 2001: each sample's cell is classified from the values at its
        two ends through a pre-integrated 2-D table; keeps thin TF features at large steps).
    order: "front_to_back" or "back_to_front" compositing (alpha only; same image).
    early_termination: stop a ray once its opacity reaches this (e.g. 0.99), or None.
    skipping: None, "octree" (leap over the coarsest empty block of the min/max pyramid) or
        "distance" (leap by the distance field); alpha and first_hit only. Same image, fewer samples.
    block: cells per block of the octree's finest level (the distance field always works on cells).
    chunk_rays, chunk_samples: working-set size (speed only, never the image); with skipping a
        run holds at most the skipper's ``run_samples`` (a sixth of the largest dimension, at least
        8 for the octree and 16 for the distance field), so rays get back to leaping soon after they
        leave matter, and with early termination at most 16.
    workers: chunks rendered concurrently, each on one thread (None: ``torch.get_num_threads()``).
        Whole chunks in parallel scale better than splitting each small tensor op over the
        threads; every chunk is computed the same way whatever the count, so the image is too.
    """
    step: float = 0.5
    filter: str = "trilinear"
    gradient: str = "central"
    classification: str = "post"
    order: str = "front_to_back"
    early_termination: float | None = None
    skipping: str | None = None
    block: int = 2
    chunk_rays: int = 8192
    chunk_samples: int = 48
    workers: int | None = None

    def __post_init__(self):
        check_step(self.step)
        rec.check_filter(self.filter)
        if self.gradient not in rec.GRADIENTS:
            raise ValueError(f"gradient must be one of {', '.join(rec.GRADIENTS)}; got {self.gradient!r}")
        if self.classification not in CLASSIFICATIONS:
            raise ValueError(f"classification must be one of {', '.join(CLASSIFICATIONS)}; "
                             f"got {self.classification!r}")
        if self.order not in ORDERS:
            raise ValueError(f"order must be one of {', '.join(ORDERS)}; got {self.order!r}")
        if self.early_termination is not None and not (0 < float(self.early_termination) <= 1):
            raise ValueError(f"early_termination must lie in (0, 1] or be None, got {self.early_termination}")
        if self.skipping not in SKIPPING:
            raise ValueError(f"skipping must be one of None, 'octree', 'distance'; got {self.skipping!r}")
        if self.workers is not None and int(self.workers) < 1:
            raise ValueError(f"workers must be a positive integer or None, got {self.workers}")
        for name in ("chunk_rays", "chunk_samples", "block"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be a positive integer")


def supports(scene, options: RaycastOptions) -> None:
    op = scene.compositing
    tf = scene.transfer
    if options.order == "back_to_front" and not isinstance(op, Alpha):
        raise ValueError("order='back_to_front' applies to alpha compositing only; "
                         "other operators are order-independent")
    if options.order == "back_to_front" and options.early_termination is not None:
        raise ValueError("early_termination needs order='front_to_back' (back to front cannot stop early)")
    if op.name == "two_level":
        if not isinstance(tf, TransferFunction1D):
            raise ValueError("two_level compositing maps region profiles through a 1-D value TF only")
        if options.order != "front_to_back" or options.skipping is not None or options.early_termination:
            raise ValueError("two_level compositing supports order='front_to_back' without skipping or "
                             "early termination only")
    if op.kind in ("profile", "surface") and not isinstance(tf, TransferFunction1D):
        raise ValueError(f"{op.name} compositing maps the profile through a 1-D value TF; "
                         f"{type(tf).__name__} is supported with alpha compositing only")
    if options.skipping is not None:
        if op.name not in ("alpha", "first_hit"):
            raise ValueError(f"skipping={options.skipping!r} applies to alpha and first_hit compositing "
                             f"(every sample counts for {op.name})")
        if options.order != "front_to_back":
            raise ValueError("skipping needs order='front_to_back'")
    if options.classification == "preintegrated":
        if op.name != "alpha" or not isinstance(tf, TransferFunction1D):
            raise ValueError("classification='preintegrated' supports alpha compositing with a 1-D TF only")
        if scene.shading is not None:
            raise ValueError("classification='preintegrated' supports unshaded scenes only")
    if options.classification != "post" and op.kind != "per_sample":
        raise ValueError(f"classification={options.classification!r} applies to alpha compositing; "
                         f"{op.name} classifies the reduced profile")


# -- view-independent precomputation, cached on the volume -------------------------------------------
def _sampler(scene, opts, pl, stats, dtype):
    """The GridSampler over the channels this scene samples, and the channel names."""
    vol, tf = scene.volume, scene.transfer
    names: list[str] = []
    parts = []
    data = vol.data.to(dtype)
    per_sample = scene.compositing.kind == "per_sample"
    if per_sample and opts.classification in ("pre", "pre_weighted"):
        rgba = stats.cached(vol, ("classified", tf.key, dtype),
                             lambda: _classify_grid(vol, tf, dtype))
        if opts.classification == "pre_weighted":
            names += ["rw", "gw", "bw", "a"]
            parts.append(torch.cat([rgba[:3] * rgba[3:], rgba[3:]], 0))
        else:
            names += ["r", "g", "b", "a"]
            parts.append(rgba)
    else:
        # a label-only TF still gets the value channel: the sampler carries the ray coordinates
        if "value" in pl.fields or not per_sample or needs_labels_only(tf, opts):
            names.append("value")
            parts.append(data[None])
    needs_grad = pl.gradient and not (per_sample and opts.classification in ("pre", "pre_weighted")
                                      and not pl.shading)
    if needs_grad and opts.gradient == "central" and not shades_visible_only(scene, opts, pl):
        grad = stats.cached(vol, ("gradient", "central", vol.data.dtype), lambda: rec.grid_gradient(vol))
        names += ["gx", "gy", "gz"]
        parts.append(grad.to(dtype))
    if pl.hessian:
        hess = stats.cached(vol, ("hessian", "central", vol.data.dtype), lambda: rec.grid_hessian(vol))
        names += ["hxx", "hxy", "hxz", "hyy", "hyz", "hzz"]
        parts.append(torch.stack([hess[0, 0], hess[0, 1], hess[0, 2], hess[1, 1], hess[1, 2], hess[2, 2]]).to(dtype))
        stats.ran("hessian")
    if pl.gradient:
        stats.ran("gradient")
    pre = opts.classification in ("pre", "pre_weighted")
    key = ("sampler", tuple(names), opts.filter, opts.classification if pre else "post", tf.key if pre else None,
           dtype)
    sampler = stats.cached(vol, key, lambda: rec.make_sampler(torch.cat(parts, 0), opts.filter))
    label_sampler = None
    if ("labels" in tf.needs and opts.classification == "post" and per_sample) or scene.compositing.name == "two_level":
        label_sampler = stats.cached(vol, ("sampler", "labels", dtype), lambda: rec.GridSampler(
            vol.labels.to(dtype)[None], filter="nearest"))
    return sampler, {n: i for i, n in enumerate(names)}, label_sampler


def shades_visible_only(scene, opts, pl) -> bool:
    """Whether gradients are sampled only where a sample is visible (classified opacity > 0).

    With a post-classified 1-D TF the opacity needs no gradient, so the caster classifies first
    and samples gradients for shading only at the visible samples (a sample with α = 0 adds
    nothing, whatever its colour): on typical scenes most samples are transparent."""
    return (pl.shading and scene.compositing.kind == "per_sample" and opts.classification == "post"
            and isinstance(scene.transfer, TransferFunction1D))


def _gradient_sampler(scene, opts, stats, dtype):
    """The sampler of the grid's central-difference gradients alone ``(3, D, H, W)``."""
    vol = scene.volume
    grad = stats.cached(vol, ("gradient", "central", vol.data.dtype), lambda: rec.grid_gradient(vol))
    return stats.cached(vol, ("sampler", ("gx", "gy", "gz"), opts.filter, "post", None, dtype),
                        lambda: rec.make_sampler(grad.to(dtype), opts.filter))


def needs_labels_only(tf, opts) -> bool:
    """A post-classified label TF samples only the labels (through its own nearest sampler)."""
    return tf.needs == frozenset({"labels"}) and opts.classification == "post"


def _classify_grid(volume, tf, dtype) -> torch.Tensor:
    """Pre-classification: RGBA at every grid point, ``(4, D, H, W)``."""
    return classify_grid(volume, tf).movedim(-1, 0).to(dtype).contiguous()


# -- the frame -------------------------------------------------------------------------------------
def render(scene, opts: RaycastOptions, stats):
    vol = scene.volume
    rays = cast_rays(scene.camera, vol, opts.step * vol.min_spacing, dtype=torch.float64, device=vol.data.device)
    return render_rays(scene, opts, stats, rays)


def render_rays(scene, opts: RaycastOptions, stats, rays: RaySet):
    """Ray cast the given rays (hybrid methods pass rays already clipped by an object-order pass)."""
    dtype = scene.volume.data.dtype
    device = scene.volume.data.device
    vol, cam, op, tf = scene.volume, scene.camera, scene.compositing, scene.transfer
    pl = make_plan(scene)
    sampler, ch, label_sampler = _sampler(scene, opts, pl, stats, dtype)
    if pl.shading:
        stats.ran("shading")
    n_pix = cam.height * cam.width
    colour = torch.zeros(n_pix, 3, dtype=dtype, device=device)
    alpha = torch.zeros(n_pix, dtype=dtype, device=device)
    depth = torch.full((n_pix,), math.inf, dtype=dtype, device=device) if isinstance(op, FirstHit) else None
    counters = {"rays": len(rays), "rays_terminated_early": 0}
    samples = 0

    # per-ray affine map t -> normalized grid coordinates: grid(t) = a + t·b
    s = torch.tensor(vol.spacing, dtype=torch.float64, device=device)
    o = torch.tensor(vol.origin, dtype=torch.float64, device=device)
    scale = sampler.scale.to(torch.float64)
    a_all = (rays.origin - o) / s * scale - sampler.shift.to(torch.float64)
    b_all = rays.direction / s * scale
    unit = tf.unit_distance(vol)

    ctx = _Context(scene, opts, pl, sampler, ch, label_sampler, rays, a_all, b_all, unit, dtype)
    if shades_visible_only(scene, opts, pl):
        ctx.visible_only = True
        if opts.gradient == "central":
            ctx.gradient_sampler = _gradient_sampler(scene, opts, stats, dtype)
    if opts.skipping is not None:
        ctx.skipper = make_skipper(scene, opts, rays, stats)
    if opts.classification == "preintegrated":
        ctx.preint = _preintegration(scene, rays.step, stats, dtype)
    elif isinstance(tf, TransferFunction1D) and op.kind == "per_sample":
        ctx.value_table = stats.cached(vol, ("value_table", tf.key, unit, dtype, str(device)),
                                       lambda: ValueTable(tf, 1.0 / unit, dtype, device))
    chunks = [torch.arange(start, min(start + opts.chunk_rays, len(rays)), device=device)
              for start in range(0, len(rays), opts.chunk_rays)]
    for idx, (c, a_, d_, n, terminated, work) in zip(chunks, _map_chunks(ctx.chunk, chunks, opts.workers)):
        colour[rays.pixel[idx]] = c
        alpha[rays.pixel[idx]] = a_
        if depth is not None:
            depth[rays.pixel[idx]] = d_
        samples += n
        counters["rays_terminated_early"] += terminated
        for k, v in work.items():
            counters[k] = counters.get(k, 0) + v
    stats.samples = int(samples)
    stats.counters.update(counters)
    image = on_background(colour, alpha, scene.background).reshape(cam.height, cam.width, 3)
    return image, alpha.reshape(cam.height, cam.width), None if depth is None else depth.reshape(cam.height, cam.width)


def _map_chunks(render_chunk, chunks: list, workers: int | None):
    """``render_chunk`` over ``chunks``, in order; with several workers, chunks run concurrently on
    a thread pool with torch's intra-op threads set to one (restored after), so each worker thread
    keeps one core busy with whole chunks instead of all threads sharing every small op."""
    workers = torch.get_num_threads() if workers is None else int(workers)
    workers = min(workers, len(chunks))
    if workers <= 1:
        return [render_chunk(c) for c in chunks]
    from concurrent.futures import ThreadPoolExecutor
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        with ThreadPoolExecutor(workers) as pool:
            return list(pool.map(render_chunk, chunks))
    finally:
        torch.set_num_threads(threads)


def _preintegration(scene, step, stats, dtype):
    """The cached pre-integration table for this TF and step, ``(1, 4, N, N)`` in ``dtype``."""
    from ..transfer import preintegration_table
    tf = scene.transfer
    unit = tf.unit_distance(scene.volume)
    key = ("preintegration", tf.key, step, unit, dtype)
    return stats.cached(scene.volume, key, lambda: preintegration_table(tf, step, unit).to(dtype))


def make_skipper(scene, opts, rays, stats):
    """The skipping structure for ``opts.skipping`` (its view-independent parts cached and timed)."""
    from ._skipping import DistanceSkipper, OctreeSkipper

    stats.ran("skipping")
    halo = acceleration.filter_halo(opts.filter)
    tf, op = scene.transfer, scene.compositing
    if opts.skipping == "distance":
        cls, key = DistanceSkipper, acceleration.distance_field_key(tf, op, 1, halo)
    else:
        cls, key = OctreeSkipper, acceleration.occupancy_key(tf, op, opts.block, halo)
    return stats.timed_build(scene.volume, key, lambda: cls(scene, rays, halo, opts.block))


class _Context:
    """What one frame's chunks share; :meth:`chunk` renders one chunk of rays."""

    def __init__(self, scene, opts, pl, sampler, ch, label_sampler, rays: RaySet, a_all, b_all, unit, dtype):
        self.scene, self.opts, self.pl = scene, opts, pl
        self.sampler, self.ch, self.label_sampler = sampler, ch, label_sampler
        self.rays, self.a_all, self.b_all = rays, a_all, b_all
        self.ratio = 1.0 / unit  # length (world) -> opacity unit distances
        self.dtype = dtype
        self.preint = None       # pre-integration table when classification="preintegrated"
        self.value_table = None  # post-classification table of a 1-D TF (set by render_rays)
        self.visible_only = False    # gradients sampled at visible samples only (see shades_visible_only)
        self.gradient_sampler = None  # their sampler (central differences)
        self.a_dt, self.b_dt = a_all.to(dtype), b_all.to(dtype)
        self.box = (rays.t_near.to(dtype), rays.t_far.to(dtype))
        self.skipper = None      # set by skipping modes: .leap(rays, cursor, counters) -> cursor
        # per-ray lattice set-up in float64, kept in the working dtype: sample s of a ray sits at
        # a_first + s·b_step (its first sample is clamped to the entry point, its last to the exit)
        step = rays.step
        t_first = rays.k_first.to(torch.float64) * step
        self.a_first = (a_all + t_first[:, None] * b_all).to(dtype)
        self.b_step = (b_all * step).to(dtype)
        # first and last samples: their lattice points clamped into the segment (see _rays)
        t_last = (rays.k_first + rays.count - 1).to(torch.float64) * step
        t_in = torch.minimum(torch.maximum(t_first, rays.t_near), rays.t_far)
        t_out = torch.minimum(torch.maximum(t_last, rays.t_near), rays.t_far)
        self.g_near = (a_all + t_in[:, None] * b_all).to(dtype)
        self.g_far = (a_all + t_out[:, None] * b_all).to(dtype)
        self.t_first = t_first.to(dtype)
        len_first, len_last = rays.end_lengths()
        self.len_first, self.len_last = len_first.to(dtype), len_last.to(dtype)
        self.t_near, self.t_far = t_in.to(dtype), t_out.to(dtype)

    def run_length(self) -> int:
        """Samples per run: ``chunk_samples``, fewer with skipping (rays get back to leaping) or
        early termination (rays stop soon after they saturate): both act between runs."""
        n = self.opts.chunk_samples
        if self.skipper is not None:
            n = min(n, self.skipper.run_samples)
        if self.opts.early_termination is not None:
            n = min(n, 16)
        return n

    def run(self, idx, first: torch.Tensor, end: torch.Tensor, n: int, need_t: bool):
        """Samples ``first .. first+n-1`` (per ray, ``(R,)`` int) of rays ``idx (R,)``, those at or
        past ``end (R,)`` (exclusive) masked out: coordinates as planes ``(3, R, n)``, world lengths
        ``(R, n)`` (0 where masked) and, if ``need_t``, positions ``t (R, n)``."""
        dev = idx.device
        take = torch.index_select  # much cheaper than advanced indexing for these gathers
        cols = torch.arange(n, device=dev)
        b = take(self.b_step, 0, idx)                                          # (R, 3)
        a = torch.addcmul(take(self.a_first, 0, idx), first[:, None].to(self.dtype), b)  # sample `first`
        # sample j of the run at a + j·b, for all rays and axes at once as one small matmul: a
        # broadcast addcmul into (R, n, 3) is ~8x slower here
        ramp = torch.stack([torch.ones(n, dtype=self.dtype, device=dev), cols.to(self.dtype)])  # (2, n)
        g = torch.stack([a.T, b.T], -1) @ ramp                                 # (3, R, n)
        rem = end - first
        length = torch.full((len(idx), n), self.rays.step, dtype=self.dtype, device=dev)
        short = (rem < n).nonzero()[:, 0]  # rays whose lattice ends within this run
        if len(short):  # (a bool times a scalar: torch.where is ~5x slower here)
            length[short] = (cols[None, :] < take(rem, 0, short)[:, None]).to(self.dtype).mul_(self.rays.step)
        t = t_prev = None
        if need_t:
            sidx = (first[:, None] + cols[None, :]).to(self.dtype)
            t = torch.addcmul(self.t_first[idx][:, None], sidx, torch.tensor(self.rays.step, dtype=self.dtype))
            # the lattice sample before each one (where a first-hit bracket starts)
            t_prev = torch.maximum(t - self.rays.step, self.t_near[idx][:, None])
        # the first and last samples of a ray stand for partial cells at the box faces
        starts = (first == 0).nonzero()[:, 0]
        if len(starts):
            ray = take(idx, 0, starts)
            g[:, starts, 0] = take(self.g_near, 0, ray).T
            length[starts, 0] = take(self.len_first, 0, ray)
            if t is not None:
                t[starts, 0] = take(self.t_near, 0, ray)
        last = take(self.rays.count, 0, idx) - 1 - first
        ends = ((last >= 0) & (last < n) & (last < rem)).nonzero()[:, 0]
        if len(ends):
            li = take(last, 0, ends)
            ray = take(idx, 0, ends)
            g[:, ends, li] = take(self.g_far, 0, ray).T
            length[ends, li] = take(self.len_last, 0, ray)
            if t is not None:
                t[ends, li] = take(self.t_far, 0, ray)
        return g, length, (t, t_prev)

    def cell_ends(self, idx, first):
        """Coordinates as planes ``(3, R, n+1)`` of the cell boundaries ``t_k - Δ/2`` of samples ``first ..
        first+n`` on rays ``idx``, clamped into the ray's segment."""
        n = self.run_length()
        take = torch.index_select
        sidx = (first[:, None] + torch.arange(n + 1, device=idx.device)[None, :]).to(self.dtype) - 0.5
        t = torch.addcmul(take(self.t_first, 0, idx)[:, None], sidx, torch.tensor(self.rays.step, dtype=self.dtype))
        t = torch.minimum(torch.maximum(t, take(self.box[0], 0, idx)[:, None]), take(self.box[1], 0, idx)[:, None])
        return torch.addcmul(take(self.a_dt, 0, idx)[:, None, :], t[:, :, None],
                             take(self.b_dt, 0, idx)[:, None, :]).movedim(-1, 0)

    def grid(self, idx, t):
        """Normalized coordinates ``(R, S, 3)`` of positions ``t (R, S)`` on rays ``idx``."""
        a = self.a_all[idx].to(self.dtype)
        b = self.b_all[idx].to(self.dtype)
        return torch.addcmul(a[:, None, :], t[:, :, None], b[:, None, :])

    def fields(self, idx, t):
        """Sample every planned field at ``t (R, S)`` on rays ``idx`` -> dict of ``(R, S)`` / ``(3, R, S)``."""
        return self.fields_at(idx, self.grid(idx, t).movedim(-1, 0))

    def fields_at(self, idx, g):
        """Sample every planned field at sampler coordinates given as planes ``g (3, R, S)``
        (consumed: the sampler uses it as scratch space)."""
        need_index = self.label_sampler is not None or ("gx" not in self.ch and self.pl.gradient
                                                        and self.opts.gradient == "filter"
                                                        and not self.visible_only) \
            or "position" in self.scene.transfer.needs
        index = self.sampler.to_index(g.movedim(0, -1)) if need_index else None
        coords = g.clone() if self.visible_only else None  # the sampler overwrites g
        out = self.sampler.sample_planes(g)
        ch = self.ch
        f = {name: out[i] for name, i in ch.items()}
        if coords is not None:
            f["coords"] = coords
        elif "gx" in ch:
            f["gradient"] = out[ch["gx"]:ch["gx"] + 3]
        elif self.pl.gradient and self.opts.gradient == "filter":
            f["gradient"] = self._filter_gradient(index)
        if self.label_sampler is not None:
            ls = self.label_sampler  # its own coordinate convention
            f["labels"] = ls(index * ls.scale - ls.shift)[0]
        if index is not None:
            f["index"] = index
        return f

    def _filter_gradient(self, index):
        vol = self.scene.volume
        data = vol.data.to(self.dtype)
        parts = [rec.sample_index(data, index, filter=self.opts.filter,
                                  derivative=tuple(int(a == b) for b in range(3))) for a in range(3)]
        sp = torch.tensor(vol.spacing, dtype=self.dtype, device=index.device)
        return torch.stack(parts, 0) / sp[:, None, None]

    def classify(self, f, idx, length):
        """Per-sample RGB ``(3, R, S)`` and ``ln(1 - α')`` ``(R, S)`` after opacity correction."""
        tf, opts = self.scene.transfer, self.opts
        if self.preint is not None:
            v = f["value"]
            lo, hi = tf.domain
            k = 2.0 / ((hi - lo) if hi > lo else 1.0)
            front, back = v[:, :-1], v[:, 1:]
            grid = torch.stack([(front - lo) * k - 1, (back - lo) * k - 1], -1).reshape(1, 1, -1, 2)
            out = torch.nn.functional.grid_sample(self.preint, grid, mode="bilinear", padding_mode="border",
                                                  align_corners=True).reshape(4, *front.shape)
            return out[:3], out[3] * length
        if opts.classification == "pre":
            rgb = torch.stack([f["r"], f["g"], f["b"]], 0)
            sigma = log_transmittance(f["a"])
        elif opts.classification == "pre_weighted":
            a = f["a"]
            safe = torch.where(a > 1e-12, a, torch.ones_like(a))
            rgb = torch.stack([f["rw"], f["gw"], f["bw"]], 0) / safe
            rgb = torch.where(a > 1e-12, rgb, torch.zeros_like(rgb)).clamp(0, 1)
            sigma = log_transmittance(a)
        elif isinstance(tf, TransferFunction1D):
            table = self.value_table.lookup(f["value"])
            log_t = table[3] * length  # ln(1 - α') per world length
            if self.visible_only:
                return self._shade_visible(table[:3], log_t, f["coords"], idx), log_t
            return self._shade(table[:3], f, idx), log_t
        else:
            value = f.get("value", torch.zeros_like(length))
            rgba = tf.classify(value, **self.extra_fields(f, idx))
            rgb, sigma = rgba.movedim(-1, 0)[:3], log_transmittance(rgba[..., 3])
        return self._shade(rgb, f, idx), sigma * (length * self.ratio)

    def extra_fields(self, f, idx) -> dict:
        """The TF inputs beyond the value, each ``(R, S)`` (curvature: a pair), from sampled fields."""
        hess = ("hxx", "hxy", "hxz", "hyy", "hyz", "hzz")
        return tf_inputs(self.scene.transfer.needs, gradient=f.get("gradient"),
                         hessian=lambda: hessian_from_planes(torch.stack([f[h] for h in hess])),
                         labels=f.get("labels"), camera=self.scene.camera,
                         position=lambda: self.scene.volume.index_to_world(f["index"]))

    def _shade_visible(self, rgb, log_t, coords, idx):
        """Shade ``rgb (3, R, S)`` (in place) at the samples with ``log_t (R, S) < 0`` only, their
        gradients sampled at ``coords (3, R, S)`` there; the others have α' = 0 and add nothing."""
        s_ = log_t.shape[1]
        visible = (log_t.reshape(-1) < 0).nonzero()[:, 0]
        if len(visible) == 0:
            return rgb
        pts = coords.reshape(3, -1).index_select(1, visible)[:, None, :]          # (3, 1, M)
        if self.gradient_sampler is not None:
            grad = self.gradient_sampler.sample_planes(pts)[:, 0]                  # (3, M)
        else:
            grad = self._filter_gradient(self.sampler.to_index(pts.movedim(0, -1)))[:, 0]
        ray = torch.div(visible, s_, rounding_mode="floor")
        to_eye = -self.rays.direction.index_select(0, idx.index_select(0, ray)).to(self.dtype)  # (M, 3)
        flat = rgb.reshape(3, -1)
        sub = flat.index_select(1, visible)
        flat[:, visible] = self.scene.shading.shade_planes(sub, headlight_cos(grad, to_eye.T))
        return rgb

    def _shade(self, rgb, f, idx):
        """Blinn-Phong headlight shading of ``rgb (3, R, S)`` with the sampled gradient."""
        if self.pl.shading:
            to_eye = -self.rays.direction[idx].to(self.dtype)  # (R, 3)
            rgb = self.scene.shading.shade_planes(rgb, headlight_cos(f["gradient"], to_eye.T[:, :, None]))
        return rgb

    def chunk(self, idx):
        """Render rays ``idx (R,)``: colour ``(R, 3)``, alpha ``(R,)``, depth, samples, #terminated,
        and a dict of work counters.

        Each live ray keeps a cursor on its lattice; a run of ``chunk_samples`` samples is taken
        from every live ray's cursor at once. Skipping moves cursors over empty space first; rays
        that finish or terminate early leave the working set (compaction)."""
        op, opts = self.scene.compositing, self.opts
        dev = idx.device
        count = self.rays.count[idx]
        state = op.start(len(idx), self.dtype, dev)
        out_c = torch.zeros(len(idx), 3, dtype=self.dtype, device=dev)
        out_a = torch.zeros(len(idx), dtype=self.dtype, device=dev)
        out_d = torch.full((len(idx),), math.inf, dtype=self.dtype, device=dev)
        pos = torch.arange(len(idx), device=dev)  # positions of the live rays within this chunk
        live = idx
        live_count = count
        S = self.run_length()
        b2f = opts.order == "back_to_front"
        cursor = count.clone() if b2f else torch.zeros_like(count)  # B2F: exclusive end of what is left
        surface = isinstance(op, FirstHit)
        samples = terminated = 0
        work = {"sample_runs": 0}  # this chunk's work counters (chunks may run on several threads)
        finished = []
        take = torch.index_select

        def compact(mask):
            nonlocal state, pos, live, cursor, live_count
            gone, kept = (~mask).nonzero()[:, 0], mask.nonzero()[:, 0]
            finished.append((take(pos, 0, gone), op.select(state, gone)))
            state = op.select(state, kept)
            pos, live, cursor, live_count = (take(x, 0, kept) for x in (pos, live, cursor, live_count))

        while len(pos):
            if self.skipper is not None:
                cursor = self.skipper.leap(live, cursor, work)
            keep = cursor > 0 if b2f else cursor < live_count
            if not bool(keep.all()):
                compact(keep)
                if len(pos) == 0:
                    break
            if b2f:  # runs start at multiples of S, as front to back: the same samples, bit for bit
                first, end = torch.div(cursor - 1, S, rounding_mode="floor") * S, cursor
            else:
                first, end = cursor, live_count
            g, length, t = self.run(live, first, end, S, need_t=surface)
            samples += int((end - first).clamp(0, S).sum())
            if self.preint is not None:  # the cells' end points instead of their centres
                g = self.cell_ends(live, first)
                samples += int((end - first).clamp(0, S).sum()) + len(live)
            f = self.fields_at(live, g)
            work["sample_runs"] += 1
            if op.kind == "per_sample":
                rgb, log_t = self.classify(f, live, length)
                if b2f:
                    op.accumulate_back_to_front(state, rgb=rgb, log_t=log_t)
                else:
                    op.accumulate(state, rgb=rgb, log_t=log_t, value=f.get("value"), length=length,
                                  labels=f.get("labels"), transfer=self.scene.transfer)
            else:
                valid = torch.arange(S, device=dev)[None, :] < (end - first)[:, None]
                op.accumulate(state, value=f["value"], length=length, t=t[0], t_prev=t[1], valid=valid)
            cursor = first if b2f else first + S
            alive = op.alive(state, opts.early_termination if op.kind == "per_sample" else 0.0)
            if alive is not None and not bool(alive.all()):
                if op.kind == "per_sample":
                    terminated += int(((cursor < live_count) & ~alive).sum())
                compact(alive)
        finished.append((pos, state))
        for where, st in finished:
            if len(where) == 0:
                continue
            if surface:
                c, a_, d_ = self._finish_first_hit(st, idx[where])
                out_d[where] = d_
            else:
                c, a_ = op.finish(st, self.scene.transfer)
            out_c[where] = c.to(self.dtype)
            out_a[where] = a_.to(self.dtype)
        return out_c, out_a, out_d, samples, terminated, work

    # -- first hit --------------------------------------------------------------------------------
    def _finish_first_hit(self, state, idx, iterations: int = 12):
        """Bisection on the bracket ``[t_lo, t_hi]``, then linear (secant) interpolation inside the
        final bracket; shading with the gradient at the hit."""
        op = self.scene.compositing
        thr = op.reach
        hit = ~torch.isnan(state["t_hi"])
        r = len(idx)
        colour = torch.zeros(r, 3, dtype=self.dtype, device=idx.device)
        alpha = torch.zeros(r, dtype=self.dtype, device=idx.device)
        depth = torch.full((r,), math.inf, dtype=self.dtype, device=idx.device)
        if not bool(hit.any()):
            return colour, alpha, depth
        h_idx = idx[hit]
        lo = state["t_lo"][hit].to(self.dtype)
        hi = state["t_hi"][hit].to(self.dtype)

        def value_at(t):
            return self.sampler(self.grid(h_idx, t[:, None]))[self.ch["value"], :, 0]

        v_lo = value_at(lo)
        v_hi = value_at(hi)
        # a bracket that starts above the threshold (entry sample) is a hit at its entry
        entry = v_lo >= thr
        for _ in range(iterations):
            mid = (lo + hi) / 2
            vm = value_at(mid)
            up = vm >= thr
            hi = torch.where(up & ~entry, mid, hi)
            v_hi = torch.where(up & ~entry, vm, v_hi)
            lo = torch.where(~up & ~entry, mid, lo)
            v_lo = torch.where(~up & ~entry, vm, v_lo)
        denom = v_hi - v_lo
        frac = torch.where(denom.abs() > 1e-12, (thr - v_lo) / torch.where(denom.abs() > 1e-12, denom, torch.ones_like(denom)),
                           torch.zeros_like(denom)).clamp(0, 1)
        t_hit = torch.where(entry, lo, lo + frac * (hi - lo))
        tf = self.scene.transfer
        base = tf.classify(torch.full_like(t_hit, float(op.threshold)))[..., :3]
        if self.pl.shading:
            f = self.fields(h_idx, t_hit[:, None])
            grad = f["gradient"][:, :, 0].T  # (N, 3)
            to_eye = -self.rays.direction[h_idx].to(self.dtype)
            base = self.scene.shading.shade_cos(base, normal_dot_eye(grad, to_eye))
        colour[hit] = base
        alpha[hit] = 1.0
        depth[hit] = t_hit
        return colour, alpha, depth


register(MethodSpec("raycast", RaycastOptions, render, supports, "image-order",
                    "ray casting: chunks of rays, grid_sample reconstruction, post/pre classification",
    sweeps={"step": (1.0, 0.25, 0.125), "filter": ("nearest", "cubic_bspline", "catmull_rom"),
            "gradient": ("filter",), "classification": ("post", "pre", "pre_weighted"),
            "order": ("back_to_front",), "early_termination": (0.9, 0.99, 0.999),
            "skipping": ("octree", "distance"), "block": (4, 8)},
    combos=({"step": 1.0, "early_termination": 0.99, "skipping": "octree"},
            {"step": 0.25, "early_termination": 0.99, "skipping": "octree"},
            {"step": 0.25, "filter": "cubic_bspline"}),
    quick_sweeps={"step": (1.0, 0.25), "filter": ("nearest", "cubic_bspline"),
                  "classification": ("post", "pre"), "early_termination": (0.99,),
                  "skipping": ("octree",)},
    quick_combos=({"step": 1.0, "early_termination": 0.99, "skipping": "octree"},),
))
