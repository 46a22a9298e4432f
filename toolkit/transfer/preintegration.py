"""Pre-integrated classification (Engel, Kraus & Ertl 2001): the table of segment colour and opacity
for a 1-D TF."""
from __future__ import annotations

import torch

from .opacity import log_transmittance
from .functions import TransferFunction1D


def preintegration_table(tf: TransferFunction1D, length: float, unit: float, *, size: int = 256,
                         substeps: int = 64, device=None) -> torch.Tensor:
    """Pre-integrated classification (Engel, Kraus & Ertl 2001) of ``tf`` for segments of ``length``.

    Entry ``[b, f]`` is the segment whose value runs linearly from ``front = x_f`` to
    ``back = x_b`` (``x`` evenly over the TF's domain, ``size`` values). Emission-absorption is
    integrated in float64 with ``substeps`` midpoint steps, each opacity-corrected exactly as the
    ray casters do, so a constant segment (the diagonal ``f == b``) is exact:
    ``α = 1 - (1 - α_tf)^(length/unit)`` and colour ``c_tf``.

    Returns ``(1, 4, size, size)`` float64 laid out for 2-D ``grid_sample`` (x = front, y = back):
    the segment's mean colour ``C/α`` (RGB, the TF colour where α = 0) and ``ln(1 - α)/length``
    (so a partial segment of length L gets ``exp(L·that)`` transmittance), on ``device``.
    """
    lo, hi = tf.table_domain
    xs = torch.linspace(lo, hi, size, dtype=torch.float64, device=device)
    front, back = xs[None, :], xs[:, None]                          # [b, f]
    u = (torch.arange(substeps, dtype=torch.float64, device=device) + 0.5) / substeps
    s = front[..., None] + (back - front)[..., None] * u            # (size, size, substeps)
    rgba = tf.classify(s)
    log_t = log_transmittance(rgba[..., 3]) * (length / substeps / unit)   # each substep, ≤ 0
    before = torch.cumsum(log_t, -1) - log_t
    weight = torch.exp(before) * -torch.expm1(log_t)
    colour = (weight[..., None] * rgba[..., :3]).sum(-2)
    total = log_t.sum(-1)
    alpha = -torch.expm1(total)
    diag = torch.arange(size, device=device)
    exact = tf.classify(xs)
    colour[diag, diag] = exact[:, :3] * alpha[diag, diag, None]  # the diagonal in closed form
    mean = torch.where(alpha[..., None] > 1e-300, colour / alpha.clamp_min(1e-300)[..., None], rgba[..., 0, :3])
    table = torch.cat([mean, (total / length)[..., None]], -1)     # (size_b, size_f, 4)
    return table.permute(2, 0, 1)[None].contiguous()
