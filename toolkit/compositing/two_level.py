"""Two-level volume rendering (Hauser et al. 2001; lecture slide 12): each labelled region's run
of samples composited by its own operator, the runs' results alpha-composited along the ray."""
from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from .operators import LOG_T_FLOOR, Compositing, as_compositing, classify_profile, over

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
