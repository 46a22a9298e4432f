"""Ray-profile operators, written to composite a segment (a run of samples) at a time.

Every operator keeps a small per-ray state and folds in runs of samples in ray order (front to
back); the result of a segment is a premultiplied colour and an opacity ``(C, A)``, and segment
results combine with :func:`over`. Ray casters feed chunks of samples; two-level rendering feeds the
samples of each labelled region to that region's operator and composites the region results.

Samples arrive as ``(R, S)`` tensors: ``value``, ``length`` (the world length each sample stands
for; 0 marks padding), and for alpha compositing ``rgb (3, R, S)`` (channel first, as the samplers return it) and ``log_t (R, S)`` = the
sample's ``ln(1 - α')`` after opacity correction (≤ 0).

Object-order methods composite whole planes of pixels at once (a splat's sheets, shear-warp's
slices): :func:`alpha_planes` (log transmittance, as the rays) and :func:`over_planes`
(transmittance and premultiplied colour, as a table gives them) are the alpha step for a stack of
planes ``(K, *P)``, and :func:`reduce_planes` folds planes into a mip / minip / average / xray
accumulator through the operators' own ``accumulate``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import torch

# Transmittance below exp(-80) (≈ 2e-35) is treated as zero: it stops denormal arithmetic on long
# opaque rays (denormals are ~100x slower on x86) and changes no pixel by more than 1e-30.
LOG_T_FLOOR = -80.0
#: the same floor for methods that accumulate transmittance itself rather than its logarithm
T_FLOOR = math.exp(LOG_T_FLOOR)


def over(front: tuple[torch.Tensor, torch.Tensor], back: tuple[torch.Tensor, torch.Tensor]):
    """Composite two segment results ``(C (..., 3), A (...))``, ``front`` nearer the eye."""
    cf, af = front
    cb, ab = back
    return cf + (1 - af)[..., None] * cb, af + (1 - af) * ab


def on_background(colour: torch.Tensor, alpha: torch.Tensor, background) -> torch.Tensor:
    """``C + (1 - A)·background``, clamped to [0, 1]: ``(..., 3)``, ``(...)`` -> ``(..., 3)``."""
    bg = torch.as_tensor(background, dtype=colour.dtype, device=colour.device)
    return (colour + (1 - alpha)[..., None] * bg).clamp(0, 1)


def floor_transmittance(trans: torch.Tensor) -> torch.Tensor:
    """Set transmittance below :data:`T_FLOOR` to zero, in place: ``(...)``."""
    return trans.masked_fill_(trans < T_FLOOR, 0.0)


def _front_to_back_weights(log_t_before: torch.Tensor, log_t: torch.Tensor, dim: int):
    """The weights ``-T_before·α'`` (≤ 0, shaped like ``log_t``) of a run of samples ``log_t`` along
    ``dim`` behind ``log_t_before`` (``log_t`` without ``dim``), and the log transmittance after the
    run; both floored at :data:`LOG_T_FLOOR`. Transmittance in log space: exact for nearly
    transparent media, and ``expm1`` keeps small opacities exact."""
    inclusive = torch.cumsum(log_t, dim=dim).add_(log_t_before.unsqueeze(dim))
    weight = torch.sub(inclusive, log_t).clamp_min_(LOG_T_FLOOR).exp_().mul_(torch.expm1(log_t))
    return weight, inclusive.select(dim, -1).clamp_min(LOG_T_FLOOR)


def alpha_planes(colour: torch.Tensor, log_t: torch.Tensor, rgb: torch.Tensor, sample_log_t: torch.Tensor):
    """Front-to-back emission–absorption of a stack of planes (sheets, slices) behind what the
    pixels hold: the :class:`Alpha` step for whole planes.

    Shape:
        colour ``(3, *P)`` premultiplied and ``log_t (*P)`` so far; ``rgb (3, K, *P)`` and
        ``sample_log_t (K, *P)`` (``ln(1 - α')``) of the K planes, nearest first. Returns the new
        ``(colour (3, *P), log_t (*P))``.
    """
    weight, after = _front_to_back_weights(log_t, sample_log_t, 0)
    # a multiply-and-sum: over large planes it is much faster than the einsum the rays use
    return colour - (rgb * weight).sum(1), after


def over_planes(colour: torch.Tensor, trans: torch.Tensor, premultiplied: torch.Tensor,
                transmittance: torch.Tensor, *, reverse: bool = False) -> None:
    """Front to back, in place: ``C += T·c̃ₖ, T *= τₖ`` for each plane k, then the transmittance
    floor. The form for methods whose table gives each sample's premultiplied (possibly
    opacity-weighted) colour and transmittance ``τ = 1 - α'`` directly; plane by plane keeps the
    working set to one plane.

    Shape:
        colour ``(3, *P)``, trans ``(*P)``; premultiplied ``(3, K, *P)``, transmittance ``(K, *P)``,
        nearest first (``reverse``: nearest last).
    """
    k = transmittance.shape[0]
    for p in (range(k - 1, -1, -1) if reverse else range(k)):
        colour.addcmul_(trans[None], premultiplied[:, p])
        trans.mul_(transmittance[p])
    floor_transmittance(trans)


def reduce_planes(op, acc: torch.Tensor, value: torch.Tensor, weight: torch.Tensor) -> None:
    """Fold a stack of planes into a profile accumulator, in place, through ``op.accumulate``:
    mip / minip keep the running max / min of the samples with ``weight > 0``; average and xray
    add ``Σ weight·value`` (the average's length is the method's: it knows the ray's extent).

    Shape:
        acc ``(*P)``; value and weight ``(K, *P)`` (weight broadcastable).
    """
    key = "value" if isinstance(op, _Extremum) else "integral"
    k = value.shape[0]
    state = {key: acc.reshape(-1), "length": acc.new_zeros(acc.numel())}
    op.accumulate(state, value=value.reshape(k, -1).T, length=weight.expand_as(value).reshape(k, -1).T)
    acc.copy_(state[key].view_as(acc))


class Compositing:
    """Base of the operators. ``profile`` operators reduce the scalar profile and classify the result
    once; ``per_sample`` operators need classified samples."""
    name = "?"
    kind = "per_sample"

    def start(self, rays: int, dtype, device) -> dict:
        raise NotImplementedError

    def accumulate(self, state: dict, **samples: torch.Tensor) -> None:
        raise NotImplementedError

    def alive(self, state: dict, threshold: float | None) -> torch.Tensor | None:
        """Rays still worth sampling ``(R,)``, or None when every ray must run to its end."""
        return None

    def select(self, state: dict, keep: torch.Tensor) -> dict:
        """The state of the rays ``keep`` (a bool mask or int64 indices), for compacting rays."""
        if keep.dtype == torch.bool:
            keep = keep.nonzero()[:, 0]
        return {k: (v.index_select(0, keep) if torch.is_tensor(v) and v.dim() > 0 else v) for k, v in state.items()}

    @property
    def key(self) -> tuple:
        return (self.name,)


@dataclass(frozen=True)
class Alpha(Compositing):
    """Emission-absorption: ``C = Σ cᵢαᵢΠ_{j<i}(1-αⱼ)``, ``A = 1 - Π(1-αᵢ)``."""
    name = "alpha"
    kind = "per_sample"

    def start(self, rays, dtype, device):
        return {"colour": torch.zeros(rays, 3, dtype=dtype, device=device),
                "log_t": torch.zeros(rays, dtype=dtype, device=device)}

    def accumulate(self, state, *, rgb, log_t, **_):
        """Front to back: transmittance in log space (exact for nearly transparent media)."""
        weight, state["log_t"] = _front_to_back_weights(state["log_t"], log_t, 1)
        state["colour"] -= torch.einsum("rs,crs->rc", weight, rgb)  # weight = -T_before·α'

    def accumulate_back_to_front(self, state, *, rgb, log_t, **_):
        """Back to front: a chunk further back has already been folded in; this chunk goes over it
        (``C ← C_chunk + T_chunk·C``, the B2F recursion applied to a whole run)."""
        inclusive = torch.cumsum(log_t, dim=1)
        exclusive = (inclusive - log_t).clamp_min(LOG_T_FLOOR)
        weight = torch.exp(exclusive) * -torch.expm1(log_t)
        chunk_colour = torch.einsum("rs,crs->rc", weight, rgb)
        chunk_log_t = inclusive[:, -1]
        state["colour"] = chunk_colour + torch.exp(chunk_log_t.clamp_min(LOG_T_FLOOR))[:, None] * state["colour"]
        state["log_t"] = (state["log_t"] + chunk_log_t).clamp_min(LOG_T_FLOOR)

    def alive(self, state, threshold):
        if threshold is None:
            return None
        return state["log_t"] > math.log1p(-threshold) if threshold < 1 else None

    def finish(self, state, transfer=None):
        return state["colour"], -torch.expm1(state["log_t"])


@dataclass(frozen=True)
class _Extremum(Compositing):
    kind = "profile"

    def start(self, rays, dtype, device):
        fill = -math.inf if self._max else math.inf
        return {"value": torch.full((rays,), fill, dtype=dtype, device=device)}

    def accumulate(self, state, *, value, length, **_):
        fill = -math.inf if self._max else math.inf
        v = torch.where(length > 0, value, torch.full_like(value, fill))
        if self._max:
            state["value"] = torch.maximum(state["value"], v.amax(1))
        else:
            state["value"] = torch.minimum(state["value"], v.amin(1))

    def profile_value(self, state):
        v = state["value"]
        return v, torch.isfinite(v)

    def finish(self, state, transfer):
        return classify_profile(*self.profile_value(state), transfer)


@dataclass(frozen=True)
class MIP(_Extremum):
    """Maximum intensity projection: the profile's maximum mapped through the TF."""
    name = "mip"
    _max = True


@dataclass(frozen=True)
class MinIP(_Extremum):
    """Minimum intensity projection: the profile's minimum mapped through the TF."""
    name = "minip"
    _max = False


@dataclass(frozen=True)
class Average(Compositing):
    """The profile's mean over the ray's length inside the volume, mapped through the TF."""
    name = "average"
    kind = "profile"

    def start(self, rays, dtype, device):
        return {"integral": torch.zeros(rays, dtype=dtype, device=device),
                "length": torch.zeros(rays, dtype=dtype, device=device)}

    def accumulate(self, state, *, value, length, **_):
        state["integral"] += (value * length).sum(1)
        state["length"] += length.sum(1)

    def profile_value(self, state):
        hit = state["length"] > 0
        return state["integral"] / torch.where(hit, state["length"], torch.ones_like(state["length"])), hit

    def finish(self, state, transfer):
        return classify_profile(*self.profile_value(state), transfer)


@dataclass(frozen=True)
class XRay(Compositing):
    """Attenuation only: grey ``1 - exp(-scale·∫f ds)``, the line integral in world units."""
    scale: float = 1.0
    name = "xray"
    kind = "profile"

    def __post_init__(self):
        if not (float(self.scale) > 0 and math.isfinite(float(self.scale))):
            raise ValueError(f"XRay scale must be positive, got {self.scale}")

    @property
    def key(self):
        return (self.name, float(self.scale))

    def start(self, rays, dtype, device):
        return {"integral": torch.zeros(rays, dtype=dtype, device=device)}

    def accumulate(self, state, *, value, length, **_):
        state["integral"] += (value * length).sum(1)

    def finish(self, state, transfer=None):
        grey = -torch.expm1(-self.scale * state["integral"].clamp_min(0))
        return grey[:, None].expand(-1, 3).clone(), grey


@dataclass(frozen=True)
class FirstHit(Compositing):
    """The first point where the reconstructed value reaches ``threshold`` (an iso-surface),
    refined below the step by bisection, shaded (or the TF's flat colour) and opaque."""
    threshold: float = 0.5
    name = "first_hit"
    kind = "surface"

    def __post_init__(self):
        if not math.isfinite(float(self.threshold)):
            raise ValueError(f"FirstHit threshold must be finite, got {self.threshold}")

    @property
    def reach(self) -> float:
        """The value that counts as reaching the threshold: 1e-6 (relative) below it, so a plateau
        exactly at the threshold is hit whatever the rounding of the interpolation weights."""
        t = float(self.threshold)
        return t - 1e-6 * max(1.0, abs(t))

    @property
    def key(self):
        return (self.name, float(self.threshold))

    def start(self, rays, dtype, device):
        return {"t_lo": torch.full((rays,), math.nan, dtype=dtype, device=device),
                "t_hi": torch.full((rays,), math.nan, dtype=dtype, device=device)}

    def accumulate(self, state, *, value, length, t, t_prev, valid=None, **_):
        """Record, per ray, the first bracket ``[t_prev, t]`` whose far end reaches the threshold
        (``t_prev`` is the lattice sample before, so skipped empty space does not widen it).
        ``valid (R, S)`` marks real samples; a ray that only grazes the box has one sample of zero
        length, and a surface can still be hit there (default: samples with length > 0)."""
        above = (value >= self.reach) & (length > 0 if valid is None else valid)
        r = value.shape[0]
        first = torch.where(above.any(1), above.to(torch.int8).argmax(1),
                            torch.full((r,), -1, device=value.device))
        found = (first >= 0) & torch.isnan(state["t_hi"])
        idx = first.clamp_min(0)[:, None]
        state["t_hi"] = torch.where(found, t.gather(1, idx)[:, 0], state["t_hi"])
        state["t_lo"] = torch.where(found, t_prev.gather(1, idx)[:, 0], state["t_lo"])

    def alive(self, state, threshold):
        return torch.isnan(state["t_hi"])

    def finish(self, state, transfer=None):
        raise RuntimeError("first_hit is finished by the method (refinement needs the field)")


@dataclass(frozen=True, eq=False)
class TwoLevel(Compositing):
    """Two-level volume rendering (Hauser et al. 2001; slide 12): an operator per labelled region.

    Along a ray, each run of consecutive samples with the same label (``volume.labels``, nearest)
    is one segment, composited by its region's operator (``per_label[label]``, else ``default``;
    ``default=None`` leaves unlisted regions out); the segments' results ``(C, A)`` are then
    alpha-composited front to back. With every region set to "alpha" this is plain alpha
    compositing. Operators: alpha, mip, minip, average, xray.
    """
    per_label: dict
    default: object = "alpha"
    name = "two_level"
    kind = "per_sample"

    def __post_init__(self):
        if not isinstance(self.per_label, dict) or not self.per_label:
            raise ValueError("TwoLevel per_label must map labels to operators, e.g. {1: 'mip', 2: 'alpha'}")
        ops = {int(k): as_compositing(v) for k, v in self.per_label.items()}
        default = None if self.default is None else as_compositing(self.default)
        for op in list(ops.values()) + ([default] if default is not None else []):
            if op.name not in ("alpha", "mip", "minip", "average", "xray"):
                raise ValueError(f"TwoLevel region operators must be alpha, mip, minip, average or xray; "
                                 f"got {op.name}")
        object.__setattr__(self, "per_label", ops)
        object.__setattr__(self, "default", default)

    @property
    def key(self):
        return (self.name, tuple(sorted((k, v.key) for k, v in self.per_label.items())),
                None if self.default is None else self.default.key)

    def operator_of(self, label: int):
        return self.per_label.get(int(label), self.default)

    def start(self, rays, dtype, device):
        z = lambda *shape: torch.zeros(*shape, dtype=dtype, device=device)  # noqa: E731
        return {"colour": z(rays, 3), "alpha": z(rays), "label": torch.full((rays,), -1, dtype=torch.long, device=device),
                "seg_colour": z(rays, 3), "seg_log_t": z(rays), "seg_max": torch.full((rays,), -math.inf, dtype=dtype,
                                                                                       device=device),
                "seg_min": torch.full((rays,), math.inf, dtype=dtype, device=device), "seg_sum": z(rays),
                "seg_len": z(rays)}

    def accumulate(self, state, *, rgb, log_t, value, length, labels, transfer, **_):
        """Fold in a run ``(R, S)`` at once: label changes split it into segments (dense ids
        ``0 .. S`` per ray, segment 0 continuing the ray's open segment); every segment's sums are
        scattered per (ray, segment), the closed ones composited in order, the last one kept open.

        Padding samples (length 0) take the label before them, so they never split a segment."""
        r, s = value.shape
        dev, dt = value.device, value.dtype
        valid = length > 0
        lab = labels.round().long()
        # forward-fill labels over padding: the label of the last valid sample at or before each one
        cols = torch.arange(s, device=dev).expand(r, s)
        last_valid = torch.where(valid, cols, torch.full_like(cols, -1)).cummax(1).values
        prev = torch.cat([state["label"][:, None], lab], 1)             # (R, S+1): the state label first
        lab = prev.gather(1, last_valid + 1)
        change = lab != torch.cat([state["label"][:, None], lab[:, :-1]], 1)
        seg = change.long().cumsum(1)                                    # (R, S) segment ids, 0 = open one
        n_seg = s + 1
        zeros = lambda *shape: torch.zeros(*shape, dtype=dt, device=dev)  # noqa: E731
        # alpha: transmittance within each segment (segment 0 starts at the open segment's)
        excl = torch.cumsum(log_t, 1) - log_t                            # exclusive, non-increasing
        start = zeros(r, n_seg).fill_(-math.inf).scatter_reduce(1, seg, excl, "amax", include_self=True)
        start[:, 0] = 0.0
        offset = torch.zeros(r, n_seg, dtype=dt, device=dev)
        offset[:, 0] = state["seg_log_t"]
        within = (excl - start.gather(1, seg) + offset.gather(1, seg)).clamp_min(LOG_T_FLOOR)
        weight = torch.exp(within) * -torch.expm1(log_t)                 # (R, S)
        seg_colour = zeros(3, r, n_seg).scatter_add_(2, seg.expand(3, r, s), weight * rgb)
        seg_colour[:, :, 0] += state["seg_colour"].T
        seg_log_t = offset.scatter_add(1, seg, log_t).clamp_min(LOG_T_FLOOR)
        seg_max = zeros(r, n_seg).fill_(-math.inf).scatter_reduce(
            1, seg, torch.where(valid, value, torch.full_like(value, -math.inf)), "amax", include_self=True)
        seg_min = zeros(r, n_seg).fill_(math.inf).scatter_reduce(
            1, seg, torch.where(valid, value, torch.full_like(value, math.inf)), "amin", include_self=True)
        seg_max[:, 0] = torch.maximum(seg_max[:, 0], state["seg_max"])
        seg_min[:, 0] = torch.minimum(seg_min[:, 0], state["seg_min"])
        seg_sum = zeros(r, n_seg).scatter_add_(1, seg, value * length)
        seg_len = zeros(r, n_seg).scatter_add_(1, seg, length)
        seg_sum[:, 0] += state["seg_sum"]
        seg_len[:, 0] += state["seg_len"]
        seg_label = torch.cat([state["label"][:, None], lab], 1).gather(
            1, torch.zeros(r, n_seg, dtype=torch.long, device=dev).scatter_(1, seg, cols + 1))
        # segments before the last are closed: their results, composited front to back
        last = seg[:, -1:]                                               # (R, 1)
        ids = torch.arange(n_seg, device=dev)[None]
        closed = (ids < last) & (seg_label >= 0)
        acc = {"seg_colour": seg_colour.permute(1, 2, 0), "seg_log_t": seg_log_t, "seg_max": seg_max,
               "seg_min": seg_min, "seg_sum": seg_sum, "seg_len": seg_len}
        c_seg, a_seg = zeros(r, n_seg, 3), zeros(r, n_seg)
        for label in seg_label[closed].unique().tolist():
            op = self.operator_of(label)
            where = (closed & (seg_label == label)).nonzero()
            if op is None or len(where) == 0:
                continue
            picked = {k: v[where[:, 0], where[:, 1]] for k, v in acc.items()}
            c, a = self._segment(op, picked, slice(None), transfer)
            c_seg[where[:, 0], where[:, 1]] = c.to(dt)
            a_seg[where[:, 0], where[:, 1]] = a.to(dt)
        t_before = torch.cumprod(torch.cat([torch.ones(r, 1, dtype=dt, device=dev), 1 - a_seg[:, :-1]], 1), 1)
        behind = 1 - state["alpha"]
        state["colour"] = state["colour"] + behind[:, None] * (t_before[:, :, None] * c_seg).sum(1)
        state["alpha"] = state["alpha"] + behind * (1 - t_before[:, -1] * (1 - a_seg[:, -1]))
        # the last segment stays open
        for k, v in acc.items():
            state[k] = v.gather(1, last if v.dim() == 2 else last[:, :, None].expand(-1, -1, 3))[:, 0]
        state["label"] = lab[:, -1]

    def _close(self, state, rays: torch.Tensor, transfer) -> None:
        """Composite the open segments of ``rays`` (int indices) behind what the rays hold."""
        labels = state["label"][rays]
        for lab in labels.unique().tolist():
            r = rays[labels == lab]
            op = self.operator_of(lab)
            if op is not None:
                c, a = self._segment(op, state, r, transfer)
                state["colour"][r], state["alpha"][r] = over((state["colour"][r], state["alpha"][r]), (c, a))
        for k, fill in (("seg_colour", 0.0), ("seg_log_t", 0.0), ("seg_max", -math.inf), ("seg_min", math.inf),
                        ("seg_sum", 0.0), ("seg_len", 0.0)):
            state[k][rays] = fill

    @staticmethod
    def _segment(op, state, r, transfer):
        if op.name == "alpha":
            return state["seg_colour"][r], -torch.expm1(state["seg_log_t"][r])
        if op.name in ("mip", "minip"):
            v = state["seg_max" if op.name == "mip" else "seg_min"][r]
            return classify_profile(v, torch.isfinite(v), transfer)
        if op.name == "average":
            n = state["seg_len"][r]
            return classify_profile(state["seg_sum"][r] / n.clamp_min(1e-30), n > 0, transfer)
        grey = -torch.expm1(-op.scale * state["seg_sum"][r].clamp_min(0))
        return grey[:, None].expand(-1, 3).clone(), grey

    def finish(self, state, transfer):
        open_ = (state["label"] >= 0).nonzero()[:, 0]
        if len(open_):
            self._close(state, open_, transfer)
        return state["colour"], state["alpha"]


def classify_profile(value: torch.Tensor, hit: torch.Tensor, transfer) -> tuple[torch.Tensor, torch.Tensor]:
    """Map a reduced profile value ``(R,)`` through the TF: ``(C (R, 3), A (R,))``; rays that
    missed the volume (``hit`` False) are transparent."""
    rgba = transfer.classify(torch.where(hit, value, torch.zeros_like(value)))
    alpha = torch.where(hit, rgba[..., 3], torch.zeros_like(value))
    return rgba[..., :3] * alpha[..., None], alpha


OPERATORS = {"alpha": Alpha, "mip": MIP, "minip": MinIP, "average": Average, "xray": XRay,
             "first_hit": FirstHit}


def as_compositing(op) -> Compositing:
    """A compositing object from a name in :data:`OPERATORS` or an operator instance."""
    if isinstance(op, Compositing):
        return op
    if isinstance(op, str) and op in OPERATORS:
        return OPERATORS[op]()
    raise ValueError(f"compositing must be one of {', '.join(OPERATORS)} or an operator object, got {op!r}")
