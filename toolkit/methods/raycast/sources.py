"""The ray caster's view-independent inputs, cached on the volume (build time reported apart):
the sampler of the planned fields, the gradient sampler, the pre-classified grid, the
pre-integration table, and the skipping structure."""
from __future__ import annotations

import copy

import torch

from ... import acceleration
from ... import reconstruction as rec
from ...classify import classify_grid
from ...compositing import Alpha
from ...transfer import TransferFunction1D, ValueTable, corrected_opacity_from_log, preintegration_table
from .._skipping import DistanceSkipper, OctreeSkipper


def field_sampler(scene, opts, pl, stats, dtype):
    """The GridSampler over the channels this scene samples, and the channel names."""
    vol, tf = scene.volume, scene.transfer
    names: list[str] = []
    parts = []
    # what the filter samples: the raw data, or the prefiltered filters' cached coefficients
    prefiltered = rec.is_prefiltered(opts.filter)
    per_sample = scene.compositing.kind == "per_sample"
    if per_sample and opts.classification in ("pre", "pre_weighted"):
        rgba = stats.cached(vol, ("classified", tf.key, dtype),
                             lambda: classify_grid_planes(vol, tf, dtype))
        if prefiltered:  # the classified grid's coefficients (its samples may overshoot [0, 1]: clamped after)
            kind = rec.PREFILTERED[opts.filter]
            rgba = stats.cached(vol, ("classified", tf.key, dtype, "bspline_coefficients", kind),
                                lambda: rec.prefilter(rgba, kind))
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
            parts.append(value_source(vol, opts, stats).to(dtype)[None])
    needs_grad = pl.gradient and not (per_sample and opts.classification in ("pre", "pre_weighted")
                                      and not pl.shading)
    if needs_grad and opts.gradient == "central" and not shades_visible_only(scene, opts, pl):
        names += ["gx", "gy", "gz"]
        parts.append(central_gradients(vol, opts, stats).to(dtype))
    if pl.hessian and not prefiltered:  # (the prefiltered filters differentiate their kernel twice)
        hess = stats.cached(vol, ("hessian", "central", vol.data.dtype), lambda: rec.grid_hessian(vol))
        names += ["hxx", "hxy", "hxz", "hyy", "hyz", "hzz"]
        parts.append(torch.stack([hess[0, 0], hess[0, 1], hess[0, 2], hess[1, 1], hess[1, 2], hess[2, 2]]).to(dtype))
    if pl.hessian:
        stats.ran("hessian")
    if pl.gradient:
        stats.ran("gradient")
    pre = opts.classification in ("pre", "pre_weighted")
    key = ("sampler", tuple(names), opts.filter, opts.classification if pre else "post", tf.key if pre else None,
           dtype)
    # (torch.cat copies even one tensor: a second volume beside the sampler's own while it is built)
    sampler = stats.cached(vol, key, lambda: rec.make_sampler(parts[0] if len(parts) == 1 else torch.cat(parts, 0),
                                                              opts.filter, coefficients=prefiltered))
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


def value_source(vol, opts, stats):
    """The ``(D, H, W)`` tensor ``opts.filter`` samples for the value: the data, or the cached
    B-spline coefficients of the prefiltered filters (``rec.source_for``; build time reported)."""
    if not rec.is_prefiltered(opts.filter):
        return vol.data
    key = ("bspline_coefficients", rec.PREFILTERED[opts.filter])
    return stats.timed_build(vol, key, lambda: rec.source_for(vol, opts.filter))


def central_gradients(vol, opts, stats):
    """The ``(3, D, H, W)`` stack of central-difference gradients ``opts.filter`` samples (for the
    prefiltered filters: their coefficients, see ``rec.central_gradient_source``), cached."""
    if not rec.is_prefiltered(opts.filter):
        return stats.cached(vol, ("gradient", "central", vol.data.dtype), lambda: rec.grid_gradient(vol))
    key = ("bspline_coefficients", rec.PREFILTERED[opts.filter], "central_gradient")
    return stats.timed_build(vol, key, lambda: rec.central_gradient_source(vol, opts.filter))


#: above this many voxels the trilinear ray caster does not cache the central-difference gradient
#: (three volumes) and its sampler (six more: the slice-pair image) for shading, but differences
#: the values at each visible sample (:class:`ValueDifferences`: 2-3 times the sampler's time per gradient)
GRADIENT_CACHE_VOXELS = 1 << 25


def gradient_sampler(scene, opts, stats, dtype, values=None):
    """The sampler of the grid's central-difference gradients ``(3, D, H, W)``; for a trilinear
    volume, channels-last with the value as channel 0 (``(4, D, H, W)``: value, gx, gy, gz;
    :class:`InterleavedSlabSampler`), and for one of more than :data:`GRADIENT_CACHE_VOXELS` voxels a
    :class:`ValueDifferences` over the value sampler ``values`` (same coordinates, no cache)."""
    vol = scene.volume
    if values is not None and opts.filter == "trilinear" and getattr(values, "channels", 0) == 1 \
            and vol.data.numel() > GRADIENT_CACHE_VOXELS:
        return ValueDifferences(values, vol.spacing)
    grad = central_gradients(vol, opts, stats)
    if opts.filter == "trilinear" and getattr(values, "channels", 0) == 1:
        # the value beside its gradient: frames that shade most of their samples take both in one
        # fetch (Frame.joint_gradients); the others read the gradient channels at visible points
        return stats.cached(vol, ("sampler", ("value", "gx", "gy", "gz"), "trilinear", "post", None, dtype,
                                  "channels_last"),
                            lambda: InterleavedSlabSampler(torch.cat([vol.data.to(dtype)[None], grad.to(dtype)])))
    return stats.cached(vol, ("sampler", ("gx", "gy", "gz"), opts.filter, "post", None, dtype),
                        lambda: rec.make_sampler(grad.to(dtype), opts.filter,
                                                 coefficients=rec.is_prefiltered(opts.filter)))


class InterleavedSlabSampler(rec.SlabSampler):
    """:class:`~toolkit.reconstruction.SlabSampler` of several channels whose slice-pair image keeps
    each voxel's ``2C`` values side by side (``channels_last``: memory ``(D·H, W, 2C)``), so a
    bilinear corner's channels share a cache line instead of lying ``2C`` planes apart: the
    gradients are sampled at the scattered visible points of a volume far larger than the caches.
    Same values, bit for bit."""

    def _pair_image(self, stack: torch.Tensor) -> torch.Tensor:
        c, d, h, w = stack.shape
        if c == 1:
            return super()._pair_image(stack)
        pair = torch.empty(1, 2 * c, d * h, w, dtype=stack.dtype, device=stack.device,
                           memory_format=torch.channels_last)
        planes = pair[0].view(2 * c, d, h, w)
        planes[:c].copy_(stack)
        planes[c:, :-1].copy_(stack[:, 1:])
        planes[c:, -1].copy_(stack[:, -1])
        self.stack = planes[:c]
        return pair.expand(2, -1, -1, -1)  # grid_sample reads the batch's stride 0


class ValueDifferences:
    """The trilinear interpolation of the grid's central-difference gradient, computed at each point
    from the 32 values around it, never stored for the grid: equal (to rounding) to sampling
    ``rec.central_differences`` (one-sided at the faces) with the trilinear filter.

    ``values``: the value :class:`~toolkit.reconstruction.SlabSampler` (one channel; its stack is
    gathered from and its coordinate convention read); ``spacing``: (x, y, z) world spacing.
    Points are taken in blocks of :data:`BLOCK` (about 0.5 kB of temporaries each).
    """

    #: points per block of gathers
    BLOCK = 1 << 15

    def __init__(self, values, spacing):
        self.values = values
        self.spacing = tuple(float(s) for s in spacing)
        stack = values.stack[0]
        self.shape = tuple(stack.shape)                                # (D, H, W)
        self.flat = stack.reshape(-1)                                  # a view: the sampler's own copy
        d, h, w = self.shape
        self.itype = torch.int32 if stack.numel() < 1 << 31 else torch.int64
        # the 32 values' offsets from the cell's (x0, y0, z0) corner, as (dz, dy, dx) rows: the four
        # x taps of the cell's four x edges (16), then the y taps -1, 2 (8), then the z taps -1, 2 (8)
        taps = [(z, y, x) for z in (0, 1) for y in (0, 1) for x in (-1, 0, 1, 2)] + \
            [(z, y, x) for z in (0, 1) for y in (-1, 2) for x in (0, 1)] + \
            [(z, y, x) for z in (-1, 2) for y in (0, 1) for x in (0, 1)]
        self.taps = torch.tensor(taps, dtype=self.itype, device=stack.device)   # (32, 3)
        self.offsets = self.taps[:, 0] * (h * w) + self.taps[:, 1] * w + self.taps[:, 2]

    def sample_planes(self, planes: torch.Tensor) -> torch.Tensor:
        """Coordinates as planes ``(3, R, S)`` in the value sampler's convention -> world
        gradients ``(3, R, S)``."""
        index = self.values.to_index(planes.movedim(0, -1)).reshape(-1, 3).T   # (3, M) x, y, z
        out = torch.empty(3, index.shape[1], dtype=self.flat.dtype, device=self.flat.device)
        for s in range(0, index.shape[1], self.BLOCK):
            out[:, s:s + self.BLOCK] = self.gradient_at(index[:, s:s + self.BLOCK])
        return out.reshape(3, *planes.shape[1:])

    def gradient_at(self, p: torch.Tensor) -> torch.Tensor:
        """Index coordinates ``(3, M)`` (x, y, z; clamped to the grid) -> world gradients ``(3, M)``."""
        d, h, w = self.shape
        frac, base, inv, near_face = [], 0, [], None
        for a, (n, stride, sp) in enumerate(zip((w, h, d), (1, w, h * w), self.spacing)):
            u = p[a].clamp(0, n - 1)
            i0 = u.floor().clamp_(max=max(n - 2, 0))      # the cell [i0, i0+1] (the last one at u = n-1)
            frac.append(u - i0)
            # per-node 1 / (world distance of its difference): 1/(2s) inside, 1/s at a face, 0 on
            # a one-sample axis (no derivative)
            nodes = torch.stack([i0, i0 + 1])
            den = ((nodes + 1).clamp_(max=n - 1) - (nodes - 1).clamp_(min=0)).mul_(sp)
            inv.append(torch.where(den > 0, den.reciprocal(), torch.zeros_like(den)))
            face = (i0 < 1) | (i0 > n - 3)                # a tap -1 or +2 lies outside the grid
            near_face = face if near_face is None else near_face.logical_or_(face)
            base = base + i0.to(self.itype) * stride
        # per point its 32 values in a row (the gathers of one point lie together in memory)
        ind = base[:, None] + self.offsets                                      # (M, 32)
        edge = near_face.nonzero()[:, 0]
        if len(edge):  # taps outside the grid take the face's value (the differences go one-sided)
            lo = [p[a].index_select(0, edge).clamp(0, n - 1).floor().clamp_(max=max(n - 2, 0)).to(self.itype)
                  for a, n in enumerate((w, h, d))]
            cz = (lo[2][:, None] + self.taps[:, 0]).clamp_(0, d - 1)
            cy = (lo[1][:, None] + self.taps[:, 1]).clamp_(0, h - 1)
            cx = (lo[0][:, None] + self.taps[:, 2]).clamp_(0, w - 1)
            ind[edge] = (cz * h + cy) * w + cx
        v = self.flat.index_select(0, ind.reshape(-1)).reshape(ind.shape).T.contiguous()   # (32, M)
        xs, ys, zs = v[:16].reshape(2, 2, 4, -1), v[16:24].reshape(2, 2, 2, -1), v[24:].reshape(2, 2, 2, -1)
        corner = xs[:, :, 1:3]                                                   # (z, y, x, M)
        gx = (xs[:, :, 2:] - xs[:, :, :2]) * inv[0]
        gy = torch.stack([(corner[:, 1] - ys[:, 0]) * inv[1][0], (ys[:, 1] - corner[:, 0]) * inv[1][1]], 1)
        gz = torch.stack([(corner[1] - zs[0]) * inv[2][0], (zs[1] - corner[0]) * inv[2][1]], 0)
        g = torch.stack([gx, gy, gz])                                            # (3, z, y, x, M) at the nodes
        fx, fy, fz = frac
        g = torch.lerp(g[:, :, :, 0], g[:, :, :, 1], fx)
        g = torch.lerp(g[:, :, 0], g[:, :, 1], fy)
        return torch.lerp(g[:, 0], g[:, 1], fz)


def derivative_sampler(scene, opts, stats, dtype):
    """The value-only trilinear-fetch sampler whose kernel derivatives give ``gradient="filter"``
    and the prefiltered filters' Hessians (``FetchSampler.derivatives_index``); None for nearest and
    trilinear (their derivatives are the exact gather's, ``Frame.filter_gradient``)."""
    if opts.filter not in rec.FETCH_FILTERS:
        return None
    vol = scene.volume
    prefiltered = rec.is_prefiltered(opts.filter)
    src = value_source(vol, opts, stats)   # (cached: timed apart, not inside the sampler's build)
    return stats.cached(vol, ("sampler", ("value",), opts.filter, "post", None, dtype), lambda: rec.make_sampler(
        src.to(dtype)[None], opts.filter, coefficients=prefiltered))


def bounding_scene(scene, filter: str):
    """``scene`` whose volume's samples bound ``filter``'s reconstruction (for the skipping
    structures): itself, or over the prefiltered filters' coefficients (``rec.coefficient_volume``)."""
    vol = rec.coefficient_volume(scene.volume, filter)
    return scene if vol is scene.volume else scene.replace(volume=vol)


def needs_labels_only(tf, opts) -> bool:
    """A post-classified label TF samples only the labels (through its own nearest sampler)."""
    return tf.needs == frozenset({"labels"}) and opts.classification == "post"


def classify_grid_planes(volume, tf, dtype) -> torch.Tensor:
    """Pre-classification: RGBA at every grid point, ``(4, D, H, W)``."""
    return classify_grid(volume, tf).movedim(-1, 0).to(dtype).contiguous()


def preintegration(scene, step, stats, dtype):
    """The cached pre-integration table for this TF and step, ``(1, 4, N, N)`` in ``dtype``."""
    tf = scene.transfer
    unit = tf.unit_distance(scene.volume)
    key = ("preintegration", tf.key, step, unit, dtype)
    return stats.cached(scene.volume, key, lambda: preintegration_table(tf, step, unit).to(dtype))


#: skipping (any structure, and ``"auto"``) runs only where fewer cells than this share are visible
#: under the TF; over more, rays are brute forced
AUTO_OCCUPANCY = 0.5


def skipping_kind(scene, opts, stats) -> str | None:
    """The skipping structure the frame uses: "octree", "distance" or None (brute force).

    ``opts.skipping="auto"`` takes the distance field (one lookup per leap) where the scene allows
    skipping (alpha or first hit, front to back, no prefiltered pre-classification). Every
    structure, asked for by name or by "auto", falls back to brute force where at least
    :data:`AUTO_OCCUPANCY` of the cells are visible under the TF (the cached occupancy, known
    before any ray is cast; the ``skipping_fallback`` counter says so): leaps there remove too few
    samples to pay for the leaps themselves (the 64³ → 128² sphere, frog and anisotropic frames
    saved no samples and ran 3-14% slower with a structure)."""
    if opts.skipping is None:
        return None
    op = scene.compositing
    if opts.skipping == "auto" and (
            op.name not in ("alpha", "first_hit") or opts.order != "front_to_back" or
            (opts.classification in ("pre", "pre_weighted") and rec.is_prefiltered(opts.filter))):
        return None
    if occupied_share(scene, opts, stats) >= AUTO_OCCUPANCY:
        stats.counters["skipping_fallback"] = 1
        return None
    return "distance" if opts.skipping == "auto" else opts.skipping


#: voxels :func:`visible_share` classifies (drawn at random, the same ones every time)
SHARE_SAMPLE = 1 << 16


def visible_share(scene) -> float:
    """The share of the volume's voxels visible under the 1-D TF (opacity above 0), estimated
    from :data:`SHARE_SAMPLE` voxels drawn with a fixed seed (a strided sample can alias with the
    grid: every 256th voxel of a 256³ volume is one column); cached per data version and TF.
    Nothing volume-sized is built: it steers a speed choice, not the image."""
    vol, tf = scene.volume, scene.transfer

    def build():
        flat = vol.data.reshape(-1)
        if flat.numel() > SHARE_SAMPLE:
            pick = torch.randint(flat.numel(), (SHARE_SAMPLE,), generator=torch.Generator().manual_seed(0))
            flat = flat.index_select(0, pick.to(flat.device))
        return float((tf.classify(flat)[..., 3] > 0).float().mean())
    return vol.cached(("visible_share", tf.key), build)


def occupied_share(scene, opts, stats) -> float:
    """The share of the volume's cells visible under the TF (with ``opts.filter``'s halo; over the
    prefiltered filters' coefficients), from the cached occupancy (build time reported)."""
    op = scene.compositing
    bounded = bounding_scene(scene, opts.filter)
    halo = rec.halo_of(opts.filter)
    key = acceleration.occupancy_key(bounded.transfer, op, 1, halo)
    return bounded.volume.cached(("occupied_share", halo, bounded.transfer.key, op.key), lambda: float(
        stats.timed_build(bounded.volume, key, lambda: acceleration.occupancy(
            bounded.volume, bounded.transfer, op, 1, halo))[0].float().mean()))


def dense_path(scene, opts) -> bool:
    """Whether the frame takes the alpha fast path (:func:`.march.march_dense`): front-to-back
    alpha compositing of a post-classified 1-D TF. With skipping, each ray then samples the one
    stretch between its first and last sample outside empty space (the skipper's ``interval``)."""
    return (isinstance(scene.transfer, TransferFunction1D) and opts.classification == "post"
            and isinstance(scene.compositing, Alpha) and opts.order == "front_to_back")


def make_skipper(scene, opts, rays, stats, kind: str | None = None):
    """The skipping structure ``kind`` ("octree", "distance"; default: :func:`skipping_kind`),
    its view-independent parts cached and timed."""
    kind = kind or skipping_kind(scene, opts, stats)
    stats.ran("skipping")
    halo = rec.halo_of(opts.filter)
    # min/max over what the filter interpolates (the coefficients of the prefiltered filters)
    scene = bounding_scene(scene, opts.filter)
    tf, op = scene.transfer, scene.compositing
    if kind == "distance":
        cls, key = DistanceSkipper, acceleration.distance_field_key(tf, op, 1, halo)
    else:
        cls, key = OctreeSkipper, acceleration.occupancy_key(tf, op, opts.block, halo)
    return stats.timed_build(scene.volume, key, lambda: cls(scene, rays, halo, opts.block))


def step_table(scene, step: float, stats, dtype, device) -> ValueTable:
    """The post-classification table of a 1-D TF for samples that stand for one whole lattice step
    ``step`` (world units), premultiplied: rows ``α'·r, α'·g, α'·b, ln(1 - α')`` with
    ``α' = 1 - (1 - α)^(step/unit)`` the corrected opacity; same bins and lookup as the
    :class:`ValueTable` it is derived from (cached per TF, unit distance and step), plus one spare
    all-zero column at index ``bins`` (``table`` is ``(4, bins + 1)``).

    Interior samples (all but a ray's first and last) read their premultiplied colour and log
    transmittance straight from it: no per-sample opacity correction."""
    vol, tf = scene.volume, scene.transfer
    unit = tf.unit_distance(vol)
    base = stats.cached(vol, ("value_table", tf.key, unit, dtype, str(device)),
                        lambda: ValueTable(tf, 1.0 / unit, dtype, device))

    def build():
        log_t = base.table[3].to(torch.float64) * step                   # ln(1 - α') per step
        alpha = corrected_opacity_from_log(log_t, 1.0)
        table = copy.copy(base)
        table.table = torch.cat([base.table[:3].to(torch.float64) * alpha, log_t[None]], 0).to(dtype)
        # a spare all-zero column past the bins: what slots with no sample read (march_dense)
        table.table = torch.cat([table.table, torch.zeros_like(table.table[:, :1])], 1).contiguous()
        return table
    return stats.cached(vol, ("value_table_step", tf.key, unit, step, dtype, str(device)), build)
