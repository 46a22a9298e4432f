"""The compositing steps for whole planes of pixels at once (a splat's sheets, shear-warp's
slices): the alpha step in log transmittance (:func:`alpha_planes`) or in transmittance and
premultiplied colour (:func:`over_planes`), and the profile operators' fold (:func:`reduce_planes`)."""
from __future__ import annotations

import torch

from .operators import _Extremum, _front_to_back_weights, floor_transmittance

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
