"""Opacity per step: ln(1 - alpha), opacity correction for the step (:func:`correct_opacity` and its
log-form twin), and the post-classification value table of a 1-D TF with its error bound
(:class:`ValueTable`)."""
from __future__ import annotations

import torch


# ln(1 - alpha) is clamped here so that alpha = 1 stays finite: exp(-1e4 * 1e-3) is 5e-5, so even
# a 1/1000-unit sample of a saturated TF is opaque to float32 precision, and no 0 * inf NaN arises.
MIN_LOG_TRANSMITTANCE = -1.0e4


def log_transmittance(alpha: torch.Tensor) -> torch.Tensor:
    """``ln(1 - alpha)`` per opacity unit distance, clamped finite for alpha = 1. Same shape."""
    return torch.log1p(-alpha.clamp(0.0, 1.0)).clamp_min(MIN_LOG_TRANSMITTANCE)


def correct_opacity(alpha: torch.Tensor, ratio) -> torch.Tensor:
    """Opacity for a step of ``ratio`` opacity unit distances: ``1 - (1 - alpha)**ratio``, stably.

    Computed as ``-expm1(ratio * log1p(-alpha))``; ``alpha`` and ``ratio`` broadcast.
    """
    return corrected_opacity_from_log(log_transmittance(alpha), ratio)


def corrected_opacity_from_log(log_t: torch.Tensor, ratio) -> torch.Tensor:
    """:func:`correct_opacity` from ``log_t = ln(1 - alpha)`` (:func:`log_transmittance`), for
    tables and samplers that keep the log form: ``-expm1(ratio * log_t)``. Shapes broadcast."""
    return -torch.expm1(torch.as_tensor(ratio, dtype=log_t.dtype, device=log_t.device) * log_t)


class ValueTable:
    """The post-classification table of a 1-D TF: RGB and ``log_scale·ln(1 - α)`` at ``bins``
    values evenly over the TF's domain, read by nearest bin (the fast twin of :meth:`classify`).

    Error bound: a value is read at most half a bin, ``(hi - lo) / (2·(bins - 1))``, from itself,
    so each entry is off by at most that times the TF's steepest slope (values outside the domain
    clamp to its ends, as the TF does). A gather from a fine table costs half of a bilinear
    ``grid_sample`` from a coarse one here; at the default 65536 bins the offset is at most 1/131070
    of the domain.

    Shape:
        :meth:`lookup`: values ``(*S)`` -> ``(4, *S)``.
    """

    def __init__(self, tf, log_scale: float, dtype, device, bins: int = 65536):
        lo, hi = tf.table_domain      # never collapsed: (bins - 1) / (hi - lo) stays finite
        xs = torch.linspace(lo, hi, bins, dtype=torch.float64, device=device)
        rgba = tf.classify(xs)
        self.table = torch.cat([rgba[:, :3].T, log_scale * log_transmittance(rgba[:, 3])[None]], 0) \
            .to(dtype).contiguous()                                   # (4, bins)
        self.bins = bins
        self.domain = (lo, hi)
        k = (bins - 1) / (hi - lo)
        self._k = torch.tensor(k, dtype=dtype, device=device)
        self._c = torch.tensor(0.5 - lo * k, dtype=dtype, device=device)  # +0.5: truncation rounds

    @property
    def half_bin(self) -> float:
        """The largest distance between a value and the table entry read for it (domain units)."""
        return (self.domain[1] - self.domain[0]) / (2 * (self.bins - 1))

    def bin_index(self, value: torch.Tensor) -> torch.Tensor:
        """Values ``(...)`` -> the nearest table entry's column ``(...)`` int32."""
        return torch.addcmul(self._c, value, self._k).clamp_(0, self.bins - 1).to(torch.int32)

    def lookup(self, value: torch.Tensor) -> torch.Tensor:
        """Values ``(...)`` -> ``(4, ...)``: r, g, b, ``log_scale·ln(1 - α)``."""
        return self.table.index_select(1, self.bin_index(value).reshape(-1)).reshape(4, *value.shape)
