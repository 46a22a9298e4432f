"""The ray operators (alpha, mip, minip, average, xray, first hit), each folding in runs of samples
``(R, S)`` front to back; :func:`over` combines segment results, and the transmittance floor keeps
long opaque rays out of denormal arithmetic."""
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
    before, after = transmittance_before(log_t_before, log_t, dim)
    return before.mul_(torch.expm1(log_t)), after


def transmittance_before(log_t_before: torch.Tensor, log_t: torch.Tensor, dim: int):
    """The transmittance ``T_before`` in front of each sample of a run ``log_t`` along ``dim``
    (shaped like ``log_t``) behind ``log_t_before`` (``log_t`` without ``dim``), and the log
    transmittance after the run; both floored at :data:`LOG_T_FLOOR`."""
    inclusive = torch.cumsum(log_t, dim=dim).add_(log_t_before.unsqueeze(dim))
    before = torch.sub(inclusive, log_t).clamp_min_(LOG_T_FLOOR).exp_()
    return before, inclusive.select(dim, -1).clamp_min(LOG_T_FLOOR)


def accumulate_premultiplied(colour: torch.Tensor, log_t_acc: torch.Tensor, prem: torch.Tensor,
                             log_t: torch.Tensor) -> None:
    """:meth:`Alpha.accumulate` (front to back) for premultiplied colours, in place:
    ``C += Σ T_before·(α'·c)``, ``ln T += Σ ln(1 - α')``, in log space with the floor.

    Shape:
        colour ``(R, 3)``, log_t_acc ``(R,)`` (the state so far); prem ``(3, R, S)`` (overwritten),
        log_t ``(R, S)`` (the run).
    """
    before, after = transmittance_before(log_t_acc, log_t, 1)
    colour += prem.mul_(before).sum(2).T   # a multiply-and-sum: faster than einsum here
    log_t_acc.copy_(after)


def accumulate_premultiplied_at(colour: torch.Tensor, log_t_acc: torch.Tensor, prem: torch.Tensor,
                                log_t: torch.Tensor, where: torch.Tensor) -> None:
    """:func:`accumulate_premultiplied` for a run whose only coloured samples are ``where``: the
    others have ``α' = 0``, so ``α'·c = 0`` (``log_t`` holds every sample's ``ln(1 - α')``). In place;
    the same arithmetic as :func:`transmittance_before`, element for element, at those samples.

    Shape:
        colour ``(R, 3)``, log_t_acc ``(R,)``; prem ``(3, M)`` (overwritten): the premultiplied
        colours of the samples ``where (M,)`` (flat indices into ``(R, S)``); log_t ``(R, S)``.
    """
    inclusive = torch.cumsum(log_t, dim=1)
    ray = torch.div(where, log_t.shape[1], rounding_mode="floor")
    before = inclusive.reshape(-1).index_select(0, where).add_(log_t_acc.index_select(0, ray))
    before.sub_(log_t.reshape(-1).index_select(0, where)).clamp_min_(LOG_T_FLOOR).exp_()
    prem.mul_(before)
    after = inclusive[:, -1].add(log_t_acc).clamp_min_(LOG_T_FLOOR)
    for k in range(3):   # one 1-D scatter-add per channel: a (M, 3) index_add_ over rows is slower
        colour[:, k].index_add_(0, ray, prem[k])
    log_t_acc.copy_(after)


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
