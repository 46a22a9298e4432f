"""Classification and shading of resampled plane samples (through the shared stages:
:mod:`toolkit.classify`, :mod:`toolkit.shading`)."""
from __future__ import annotations

import torch

from ...classify import hessian_from_planes, tf_inputs
from ...shading import headlight_cos
from ...transfer import log_transmittance
from .rays import _plane_weight, _Rays
from .slices import _frame_table, _lut_table
from .resample import _Samples


class _Classifier:
    """Per-sample premultiplied colour, channels first ``(3, ...)``, and transmittance ``(...)`` of
    one frame: ``full`` for a chunk of planes (the planes' default weights), ``weighted`` for the
    rays' end samples (``w`` plane steps each). Channels-first keeps the compositing loop's inner
    dimension contiguous (4x faster than RGBA rows, whose size-4 inner dimension does not vectorize)."""

    def __init__(self, scene, opts, pl, fac, src, dtype, device):
        self.scene, self.tf, self.src, self.fac = scene, scene.transfer, src, fac
        self.shading = scene.shading if pl.shading else None
        self.dtype = dtype
        self.ortho = fac.eye_index is None
        self.fast = None
        if src.kind == "lut":
            lut = _lut_table(scene, opts, torch.float64)
            self.base = lut.T.to(device=device, dtype=dtype).contiguous()            # (4, L)
            if self.ortho:    # the frame's step folded in: α'·rgb and 1 - α' per LUT row
                ratio = fac.world_step / fac.opacity_unit
                self.fast = _frame_table(lut, ratio, dtype).T.contiguous().to(device)
                self.half = _frame_table(lut, 0.5 * ratio, dtype).T.contiguous().to(device)
        if self.ortho:
            self.to_eye = -torch.tensor(scene.camera.forward, dtype=dtype, device=device)

    def _ratio(self, step_world):
        return self.fac.world_step / self.fac.opacity_unit if step_world is None else step_world / self.fac.opacity_unit

    def _rgb_log_t(self, x: torch.Tensor, labels, index):
        """Fields ``x (C, ...)`` -> RGB ``(3, ...)`` and ``ln(1 - α)`` per opacity unit distance ``(...)``."""
        kind = self.src.kind
        if kind == "lut":
            rows = _rows(self.base, x[0])
            return rows[:3], rows[3]
        if kind == "rgba":
            return x[:3], log_transmittance(x[3])
        rgba = self.tf.classify(x[0], **self._extra_fields(x, labels, index)).to(self.dtype)
        return rgba.movedim(-1, 0)[:3], log_transmittance(rgba[..., 3])

    def _extra_fields(self, x, labels, index) -> dict:
        """The TF inputs beyond the value, from the resampled channels (as the ray caster's)."""
        ch = self.src.ch
        grad = x[ch["gradient"]:ch["gradient"] + 3] if "gradient" in ch else None
        return tf_inputs(self.tf.needs, gradient=grad, labels=labels, camera=self.scene.camera,
                         hessian=lambda: hessian_from_planes(x[ch["hessian"]:ch["hessian"] + 6]),
                         position=lambda: self.scene.volume.index_to_world(index))

    def _cos(self, x, to_eye):
        g = self.src.ch["gradient"]
        return headlight_cos(x[g:g + 3], self.to_eye if to_eye is None else to_eye)

    def full(self, smp: _Samples, rays: _Rays, j0: int):
        """Premultiplied colour ``(3, K, *S)`` and transmittance ``(K, *S)`` of a chunk's samples
        (planes ``j0 ..``), with the planes' default weights (:func:`_plane_weight`)."""
        x = smp.out.movedim(1, 0)                                                 # (C, K, *S)
        K = x.shape[1]
        to_eye = None if rays.to_eye is None else rays.to_eye[:, None]
        ends = [p for p in range(K) if _plane_weight(j0 + p, self.fac.last_plane) != 1.0]
        if self.fast is not None:   # orthographic LUT: one gather per sample
            g = _rows(self.fast, x[0])
            for p in ends:
                g[:, p] = _rows(self.half, x[0, p])
            prem, tr = g[:3], g[3]
            if self.shading is not None:
                prem = self.shading.shade_premultiplied(prem, tr, self._cos(x, to_eye))
            return prem, tr
        rgb, log_t = self._rgb_log_t(x, smp.labels, smp.index)
        ratio = self._ratio(rays.step_world)
        log_t = log_t * (ratio if self.ortho else ratio[None])
        for p in ends:
            log_t[p] *= 0.5
        prem, tr = self._finish(rgb, log_t, x, to_eye)
        if smp.valid is not None:       # off the rays' segments: transparent
            prem = prem.masked_fill_(~smp.valid[None], 0.0)
            tr = tr.masked_fill_(~smp.valid, 1.0)
        return prem, tr

    def weighted(self, vals, labels, index, w, step_world, to_eye):
        """End samples: fields ``vals (C, N)``, weights ``w (N)`` in plane steps -> ``(3, N)``, ``(N,)``."""
        rgb, log_t = self._rgb_log_t(vals, labels, index)
        return self._finish(rgb, log_t * (w * self._ratio(step_world)), vals, to_eye)

    def _finish(self, rgb, log_t, x, to_eye):
        if self.shading is not None:
            rgb = self.shading.shade_planes(rgb, self._cos(x, to_eye))
        return rgb * (-torch.expm1(log_t))[None], torch.exp(log_t)


def _rows(table: torch.Tensor, coord: torch.Tensor) -> torch.Tensor:
    """Columns of a ``(4, L)`` table at the LUT coordinates ``coord (...)`` (truncated: the nearest
    bin, see :func:`_lut_map`) -> ``(4, ...)``; int32 indices and ``index_select`` are the fastest
    gather here."""
    return table.index_select(1, coord.reshape(-1).to(torch.int32)).reshape(4, *coord.shape)
