"""What one ray-casting frame's chunks share: the rays' sample lattice in sampler coordinates,
the samplers, the tables, and the skipper (:class:`Frame`), and sampling fields along it.

Each ray ``r`` maps its parameter ``t`` to normalized sampler coordinates by an affine map
``grid(t) = origin_grid[r] + t·direction_grid[r]`` (set up in float64); its lattice sample ``s``
sits at ``first_sample_grid[r] + s·step_grid[r]``, except the first and last samples, which are
clamped into the ray's segment (see :mod:`toolkit.methods._rays`).
"""
from __future__ import annotations

from dataclasses import dataclass

import torch

from ... import reconstruction as rec
from ...transfer import TransferFunction1D, ValueTable
from .._rays import RaySet
from .options import RaycastOptions
from . import samples
from .sources import GRADIENT_CACHE_VOXELS, dense_path, derivative_sampler, field_sampler, gradient_sampler, \
    make_skipper, preintegration, shades_visible_only, skipping_kind, step_table, visible_share


@dataclass(frozen=True, eq=False)
class Frame:
    """Everything a frame's chunks share, built complete by :meth:`build` (never mutated).

    scene, opts, plan: what is rendered and how. sampler, channels: the one sampler of the planned
    fields (``channels``: field name -> channel), label_sampler: nearest labels (or None).
    rays: the :class:`RaySet`; ratio: world length -> opacity unit distances; dtype: working dtype.
    origin_grid, direction_grid ``(N, 3)`` float64 (and ``_w``: in the working dtype): the affine
    map ``t -> grid``. segment: ``(t_near, t_far)`` ``(N,)`` in the working dtype.
    first_sample_grid, step_grid ``(N, 3)``: the lattice; entry_grid, exit_grid ``(N, 3)``: the
    first and last samples clamped into the segment, at ``t_entry``, ``t_exit`` ``(N,)``, standing
    for ``first_length``, ``last_length`` of ray; t_first ``(N,)``: the first lattice position.
    preintegration: the pre-integrated table (classification="preintegrated") or None;
    value_table: the post-classification table of a 1-D TF or None; visible_only: gradients are
    sampled at visible samples only (see :func:`shades_visible_only`), through gradient_sampler
    (central differences: a sampler of the cached gradient grid or, for large volumes, the values
    differenced at each point, :class:`.sources.ValueDifferences`) or the filter's derivative
    (None); skipper: ``.leap(...)`` or None.
    derivative_sampler: the value-only fetch sampler of the cubic filters (their kernel gradients
    and, for the prefiltered filters, Hessians), or None.
    step_table: the premultiplied per-step table of the alpha fast path (front-to-back alpha
    compositing of a post-classified 1-D TF, :func:`.sources.step_table`), or None.
    span: with skipping on the fast path, ``(k0, k1)`` ``(N,)``: the stretch of each ray's lattice
    between its first and last sample outside empty space (the skipper's ``interval``, found for
    all rays at once), and span_work its work counters; else None. Then ``rays`` (and the
    skipper's) holds only the rays whose stretch is not empty, a subset of those :meth:`build` was
    given. compact_colours: the fast path reads colours at the visible samples only
    (:func:`compacts_colours`). joint_gradients: the fast path samples values and shading gradients
    in one fetch of gradient_sampler (value, gx, gy, gz), in frames with skipping: their samples lie
    in the occupied stretches, mostly visible, so most are shaded; fields_at then gives
    ``"coords"`` as those gradients.
    """
    scene: object
    opts: RaycastOptions
    plan: object
    sampler: object
    channels: dict
    label_sampler: object
    rays: RaySet
    ratio: float
    dtype: torch.dtype
    origin_grid: torch.Tensor
    direction_grid: torch.Tensor
    origin_grid_w: torch.Tensor
    direction_grid_w: torch.Tensor
    segment: tuple
    first_sample_grid: torch.Tensor
    step_grid: torch.Tensor
    entry_grid: torch.Tensor
    exit_grid: torch.Tensor
    t_first: torch.Tensor
    t_entry: torch.Tensor
    t_exit: torch.Tensor
    first_length: torch.Tensor
    last_length: torch.Tensor
    preintegration: torch.Tensor | None
    value_table: ValueTable | None
    visible_only: bool
    gradient_sampler: object
    skipper: object
    derivative_sampler: object = None
    step_table: ValueTable | None = None
    span: tuple | None = None
    span_work: dict | None = None
    compact_colours: bool = False
    joint_gradients: bool = False

    @classmethod
    def build(cls, scene, opts: RaycastOptions, plan, stats, rays: RaySet, *, bounded: bool = False) -> "Frame":
        """Samplers and tables (cached on the volume, build time reported), and the rays' lattice.
        ``bounded``: the rays' segments are already clipped to occupied space (PARC's bounds), so
        their samples are mostly visible and colours are read for every slot (no compact_colours)."""
        vol, tf, op = scene.volume, scene.transfer, scene.compositing
        dtype, device = vol.data.dtype, vol.data.device
        sampler, channels, label_sampler = field_sampler(scene, opts, plan, stats, dtype)
        if plan.shading:
            stats.ran("shading")
        unit = tf.unit_distance(vol)
        preint = table = None
        if opts.classification == "preintegrated":
            preint = preintegration(scene, rays.step, stats, dtype)
        elif isinstance(tf, TransferFunction1D) and op.kind == "per_sample":
            table = stats.cached(vol, ("value_table", tf.key, unit, dtype, str(device)),
                                 lambda: ValueTable(tf, 1.0 / unit, dtype, device))
        fast = table is not None and dense_path(scene, opts)
        kind = skipping_kind(scene, opts, stats)
        skipper = make_skipper(scene, opts, rays, stats, kind) if kind is not None else None
        span = span_work = None
        if fast and skipper is not None:
            span_work = {}
            span = spans(skipper, rays, span_work)
            # the frame keeps only the rays whose stretch holds samples (the others see nothing:
            # their pixels stay clear), so the lattice below is set up for those alone
            todo = (span[1] > span[0]).nonzero()[:, 0]
            if len(todo) < len(rays):
                rays = rays.subset(todo)
                skipper = skipper.subset(todo, rays)
                span = tuple(torch.index_select(k, 0, todo) for k in span)
        # per-ray affine map t -> normalized grid coordinates: grid(t) = origin + t·direction
        s = torch.tensor(vol.spacing, dtype=torch.float64, device=device)
        o = torch.tensor(vol.origin, dtype=torch.float64, device=device)
        scale = sampler.scale.to(torch.float64)
        origin = (rays.origin - o) / s * scale - sampler.shift.to(torch.float64)
        direction = rays.direction / s * scale
        visible_only = shades_visible_only(scene, opts, plan)
        # the lattice in float64, kept in the working dtype; first and last samples: their
        # lattice points clamped into the segment (see _rays)
        step = rays.step
        t_first = rays.k_first.to(torch.float64) * step
        t_last = (rays.k_first + rays.count - 1).to(torch.float64) * step
        t_in = torch.minimum(torch.maximum(t_first, rays.t_near), rays.t_far)
        t_out = torch.minimum(torch.maximum(t_last, rays.t_near), rays.t_far)
        len_first, len_last = rays.end_lengths()
        grad_sampler = gradient_sampler(scene, opts, stats, dtype, values=sampler) \
            if visible_only and opts.gradient == "central" else None
        return cls(
            scene=scene, opts=opts, plan=plan, sampler=sampler, channels=channels,
            label_sampler=label_sampler, rays=rays, ratio=1.0 / unit, dtype=dtype,
            origin_grid=origin, direction_grid=direction,
            origin_grid_w=origin.to(dtype), direction_grid_w=direction.to(dtype),
            segment=(rays.t_near.to(dtype), rays.t_far.to(dtype)),
            first_sample_grid=(origin + t_first[:, None] * direction).to(dtype),
            step_grid=(direction * step).to(dtype),
            entry_grid=(origin + t_in[:, None] * direction).to(dtype),
            exit_grid=(origin + t_out[:, None] * direction).to(dtype),
            t_first=t_first.to(dtype), t_entry=t_in.to(dtype), t_exit=t_out.to(dtype),
            first_length=len_first.to(dtype), last_length=len_last.to(dtype),
            preintegration=preint, value_table=table, visible_only=visible_only,
            gradient_sampler=grad_sampler,
            skipper=skipper, span=span, span_work=span_work,
            derivative_sampler=derivative_sampler(scene, opts, stats, dtype)
            if (plan.gradient and opts.gradient == "filter") or (plan.hessian and rec.is_prefiltered(opts.filter)
                                                                 and opts.classification == "post") else None,
            step_table=step_table(scene, rays.step, stats, dtype, device) if fast else None,
            compact_colours=fast and span is None and not bounded and compacts_colours(scene),
            joint_gradients=fast and span is not None and grad_sampler is not None and visible_only
            and getattr(grad_sampler, "channels", 0) == 4)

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
        b = take(self.step_grid, 0, idx)                                          # (R, 3)
        a = torch.addcmul(take(self.first_sample_grid, 0, idx), first[:, None].to(self.dtype), b)  # sample `first`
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
            t_prev = torch.maximum(t - self.rays.step, self.t_entry[idx][:, None])
        # the first and last samples of a ray stand for partial cells at the box faces
        starts = (first == 0).nonzero()[:, 0]
        if len(starts):
            ray = take(idx, 0, starts)
            g[:, starts, 0] = take(self.entry_grid, 0, ray).T
            length[starts, 0] = take(self.first_length, 0, ray)
            if t is not None:
                t[starts, 0] = take(self.t_entry, 0, ray)
        last = take(self.rays.count, 0, idx) - 1 - first
        ends = ((last >= 0) & (last < n) & (last < rem)).nonzero()[:, 0]
        if len(ends):
            li = take(last, 0, ends)
            ray = take(idx, 0, ends)
            g[:, ends, li] = take(self.exit_grid, 0, ray).T
            length[ends, li] = take(self.last_length, 0, ray)
            if t is not None:
                t[ends, li] = take(self.t_exit, 0, ray)
        return g, length, (t, t_prev)

    def cell_ends(self, idx, first):
        """Coordinates as planes ``(3, R, n+1)`` of the cell boundaries ``t_k - Δ/2`` of samples ``first ..
        first+n`` on rays ``idx``, clamped into the ray's segment."""
        n = self.run_length()
        take = torch.index_select
        sidx = (first[:, None] + torch.arange(n + 1, device=idx.device)[None, :]).to(self.dtype) - 0.5
        t = torch.addcmul(take(self.t_first, 0, idx)[:, None], sidx, torch.tensor(self.rays.step, dtype=self.dtype))
        t = torch.minimum(torch.maximum(t, take(self.segment[0], 0, idx)[:, None]), take(self.segment[1], 0, idx)[:, None])
        return torch.addcmul(take(self.origin_grid_w, 0, idx)[:, None, :], t[:, :, None],
                             take(self.direction_grid_w, 0, idx)[:, None, :]).movedim(-1, 0)

    def grid(self, idx, t):
        """Normalized coordinates ``(R, S, 3)`` of positions ``t (R, S)`` on rays ``idx``."""
        a = self.origin_grid[idx].to(self.dtype)
        b = self.direction_grid[idx].to(self.dtype)
        return torch.addcmul(a[:, None, :], t[:, :, None], b[:, None, :])

    def fields(self, idx, t):
        """Sample every planned field at ``t (R, S)`` on rays ``idx`` -> dict of ``(R, S)`` / ``(3, R, S)``."""
        return self.fields_at(idx, self.grid(idx, t).movedim(-1, 0))

    def fields_at(self, idx, g):
        """Sample every planned field at sampler coordinates given as planes ``g (3, R, S)``
        (consumed: the sampler uses it as scratch space)."""
        kernel_hessian = self.plan.hessian and "hxx" not in self.channels and self.opts.classification == "post"
        need_index = self.label_sampler is not None or ("gx" not in self.channels and self.plan.gradient
                                                        and self.opts.gradient == "filter"
                                                        and not self.visible_only) \
            or "position" in self.scene.transfer.needs or kernel_hessian
        index = self.sampler.to_index(g.movedim(0, -1)) if need_index else None
        if self.joint_gradients:  # values and gradients in one fetch (the gradients as "coords")
            out = self.gradient_sampler.sample_planes(g)
            return {"value": out[0], "coords": out[1:]}
        coords = g.clone() if self.visible_only else None  # the sampler overwrites g
        out = self.sampler.sample_planes(g)
        ch = self.channels
        f = {name: out[i] for name, i in ch.items()}
        if coords is not None:
            f["coords"] = coords
        elif "gx" in ch:
            f["gradient"] = out[ch["gx"]:ch["gx"] + 3]
        elif self.plan.gradient and self.opts.gradient == "filter":
            f["gradient"] = self.filter_gradient(index)
        if kernel_hessian:
            f.update(self.filter_hessian(index))
        if self.label_sampler is not None:
            ls = self.label_sampler  # its own coordinate convention
            f["labels"] = ls(index * ls.scale - ls.shift)[0]
        if index is not None:
            f["index"] = index
        return f

    def filter_gradient(self, index):
        """The filter's own gradient ``(3, ...)`` (world units) at index coordinates ``(..., 3)``:
        trilinear fetches of the kernel derivative for the cubic filters, the exact gather for
        trilinear (nearest: zero)."""
        vol = self.scene.volume
        sp = torch.tensor(vol.spacing, dtype=self.dtype, device=index.device)
        if self.derivative_sampler is not None:
            g = self.derivative_sampler.derivatives_index(index, ((1, 0, 0), (0, 1, 0), (0, 0, 1)))[:, 0]
        else:
            data = vol.data.to(self.dtype)
            g = torch.stack([rec.sample_index(data, index, filter=self.opts.filter,
                                              derivative=tuple(int(a == b) for b in range(3))) for a in range(3)], 0)
        return g / sp.reshape(3, *([1] * (g.dim() - 1)))

    def filter_hessian(self, index):
        """The prefiltered filters' Hessian entries at index coordinates ``(..., 3)`` (world units),
        as the fields ``hxx, hxy, hxz, hyy, hyz, hzz`` ``(...)``: the kernel's second derivatives
        over the coefficients (``rec.hessian``'s)."""
        pairs = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))
        orders = [tuple(int(a == k) + int(b == k) for k in range(3)) for a, b in pairs]
        h = self.derivative_sampler.derivatives_index(index, orders)[:, 0]
        sp = self.scene.volume.spacing
        return {"h" + "xyz"[a] + "xyz"[b]: h[i] / (sp[a] * sp[b]) for i, (a, b) in enumerate(pairs)}


def compacts_colours(scene) -> bool:
    """Whether a brute-force frame of the fast path reads colours at its visible samples only:
    where fewer than :data:`.samples.COMPACT_OCCUPANCY` of the volume's voxels are visible (most
    samples then are transparent; :func:`.sources.visible_share`, which builds nothing
    volume-sized, so a frame without skipping does not pay for skipping's structures), for volumes
    of at most :data:`.sources.GRADIENT_CACHE_VOXELS` voxels. One choice per frame: every run of
    every chunk composites the same way, so the image does not follow the grouping."""
    return scene.volume.data.numel() <= GRADIENT_CACHE_VOXELS and visible_share(scene) < samples.COMPACT_OCCUPANCY


def spans(skipper, rays: RaySet, counters: dict):
    """The skipper's stretches ``(k0, k1)`` ``(N,)`` of all rays (its ``interval``), found in one
    part on the calling thread: the walk is many small tensor ops on ever fewer rays, which worker
    threads (as the chunks are marched) contend for more than they share, so split frames were
    slower at every size measured. One part also keeps the stretches, and so the sample counts,
    independent of the worker count.
    ``counters`` gets the walk's work counters."""
    return skipper.interval(torch.arange(len(rays), device=rays.count.device), rays.count, counters)
