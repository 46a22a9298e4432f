"""Compositing the sheet buffers front to back (alpha, post-classified) and the profile maximum (mip),
through :mod:`toolkit.compositing`'s plane steps."""
from __future__ import annotations

import math

import torch

from ...classify import tf_inputs
from ...compositing import alpha_planes, MIP, reduce_planes
from ...shading import headlight_cos
from ...transfer import log_transmittance, ValueTable
from .voxels import _Voxels
from .frame import _Frame, _to_image
from .sheets import _make_sheets

_MAX = MIP()


class _Compositor:
    """Front-to-back emission–absorption over runs of classified samples on a window of pixels:
    classified and shaded here, composited by :func:`toolkit.compositing.alpha_planes`."""

    def __init__(self, frame: _Frame, window, to_eye, *, gradient: bool = False, curvature: bool = False,
                 table: ValueTable | None = None):
        r0, r1, c0, c1 = window
        self.frame, self.to_eye = frame, to_eye
        self.has_gradient, self.has_curvature = gradient, curvature   # the layout of ``aux``
        self.tf, self.shading = frame.scene.transfer, frame.scene.shading
        self.table = table      # a 1-D TF's post-classification table (``ln(1 - α)`` per world unit)
        self.ratio = 1.0 / self.tf.unit_distance(frame.vol)
        self.window = window
        self.colour = torch.zeros(3, r1 - r0, c1 - c0, dtype=frame.dtype, device=frame.device)
        self.log_t = torch.zeros(r1 - r0, c1 - c0, dtype=frame.dtype, device=frame.device)

    def segment(self, value, grad, t0, t1, t_near, t_far):
        """One constant sample ``value (1, h, w)`` (and ``aux (C, 1, h, w)``) over the ray
        parameters ``[t0, t1]``, clipped."""
        lo, hi = torch.maximum(t0, t_near), torch.minimum(t1, t_far)
        self.run(value, grad, (hi - lo).clamp_min(0)[None], _midpoint(lo, hi)[None])

    def intervals(self, value, grad, t, m: int, t_near, t_far, rect=None):
        """Sheets ``value (S, h, w)`` at ray parameters ``t (S, h, w)``: ``m`` samples per interval
        between consecutive sheets, values interpolated linearly, lengths clipped to the box.
        ``rect = (r0, r1, c0, c1)``: only those of the window's pixels (rows, columns) are
        composited — the others' samples must all leave the pixels as they are (transparent)."""
        if rect is not None:
            r0, r1, c0, c1 = rect
            value, t = value[:, r0:r1, c0:c1], t[:, r0:r1, c0:c1]
            t_near, t_far = t_near[r0:r1, c0:c1], t_far[r0:r1, c0:c1]
            grad = None if grad is None else grad[:, :, r0:r1, c0:c1]
        u = (torch.arange(m, dtype=value.dtype, device=value.device) + 0.5) / m          # (m,)
        lo_u = u - 0.5 / m
        a, b = value[:-1, None], value[1:, None]                                          # (S-1, 1, h, w)
        ta, tb = t[:-1, None], t[1:, None]
        v = torch.lerp(a, b, u[None, :, None, None]).flatten(0, 1)
        t0 = ta + (tb - ta) * lo_u[None, :, None, None]
        t1 = t0 + (tb - ta) / m
        lo = torch.maximum(torch.minimum(t0, t1), t_near)
        hi = torch.minimum(torch.maximum(t0, t1), t_far)
        length = (hi - lo).clamp_min(0).flatten(0, 1)
        g = None
        if grad is not None:
            g = torch.lerp(grad[:, :-1, None], grad[:, 1:, None], u[None, None, :, None, None]).flatten(1, 2)
        self.run(v, g, length, _midpoint(lo, hi).flatten(0, 1), rect)

    def run(self, value, aux, length, t, rect=None):
        """Classify, shade and composite samples ``value (S, h, w)`` at ray parameters ``t (S, h, w)``
        standing for ``length (S, h, w)`` of ray; ``aux (C, S, h, w)``: the gradient (3 channels) and
        the curvatures (2), those the compositor was made with, or None. ``rect``: the samples are
        those of the window's pixels ``(r0, r1, c0, c1)`` (1-D table classification only: other
        transfer functions may read the window's positions)."""
        s, h, w = value.shape
        tf = self.tf
        grad = aux[:3] if self.has_gradient else None
        colour, log_t, to_eye = self.colour, self.log_t, self.to_eye
        if rect is not None:
            r0, r1, c0, c1 = rect
            colour, log_t = colour[:, r0:r1, c0:c1], log_t[r0:r1, c0:c1]
            to_eye = None if to_eye is None else to_eye[r0:r1, c0:c1]
        if self.table is not None:
            looked_up = self.table.lookup(value.reshape(-1))
            rgb, lt = looked_up[:3], looked_up[3]
        else:
            if rect is not None:
                raise ValueError("a compositing rectangle needs the 1-D table classification")
            fields = tf_inputs(tf.needs, gradient=grad, camera=self.frame.cam,
                               curvature=(aux[-2], aux[-1]) if self.has_curvature else None,
                               position=lambda: self._positions(t))
            rgba = tf.classify(value, **fields).reshape(-1, 4)
            rgb, lt = rgba[:, :3].T, log_transmittance(rgba[:, 3]) * self.ratio
        if self.shading is not None and grad is not None:
            # channel-first throughout: gradients (3, S, h, w), colours (3, S·h·w)
            cos = headlight_cos(grad, to_eye.permute(2, 0, 1)[:, None]).reshape(-1)
            rgb = self.shading.shade_planes(rgb, cos)
        lt = lt.reshape(s, h, w) * length                             # ln(1 - α') of each sample
        colour, log_t = alpha_planes(colour, log_t, rgb.reshape(3, s, h, w), lt)
        if rect is None:
            self.colour, self.log_t = colour, log_t
        else:
            self.colour[:, r0:r1, c0:c1], self.log_t[r0:r1, c0:c1] = colour, log_t

    def transparent_at_zero(self) -> bool:
        """Whether samples of value 0 leave every pixel as it is: the 1-D table's opacity there is
        exactly 0 (whatever their gradient: the colour is weighted by the opacity)."""
        if self.table is None:
            return False
        zero = torch.zeros(1, dtype=self.frame.dtype, device=self.frame.device)
        return bool(self.table.lookup(zero)[3, 0] == 0)

    def _positions(self, t):
        """World positions ``(S, h, w, 3)`` of samples at ray parameters ``t (S, h, w)``, for
        position-dependent TFs only (the window's ray origins and directions in the frame's dtype
        are made here, not for every frame: at 4096² each is 200 MB)."""
        origins, dirs = (self.frame.window_part(k).to(self.frame.dtype) for k in range(2))
        return origins[None] + t[..., None] * dirs[None]


def _midpoint(lo: torch.Tensor, hi: torch.Tensor) -> torch.Tensor:
    """The ray parameter a sample over ``[lo, hi]`` is classified at (same shapes): the middle,
    or 0 where the interval is empty. A ray that misses the box (axis-parallel rays beside it) has
    ``t_near = +inf``, ``t_far = -inf``, and ``(inf + -inf) / 2`` is NaN: its zero-length samples
    would carry a NaN position into a position-dependent TF (a region of interest), and
    ``NaN · 0`` would reach the image."""
    return torch.where(hi > lo, (lo + hi) / 2, torch.zeros_like(lo))


def _mip(frame: _Frame, vox: _Voxels, idx):
    """The maximum of each ray's profile inside the box, the profile being the sheets'
    reconstructed values at their crossings, linear in between and held before the
    first and after the last (as :func:`_alpha_post` composites it): the largest crossing value
    within ``[t_near, t_far]`` or the profile at either end. Pixels no kept voxel reaches hold 0
    (what culled voxels are worth)."""
    r0, r1, c0, c1 = frame.window
    dt = frame.dtype
    best = torch.full((r1 - r0, c1 - c0), -math.inf, dtype=dt, device=frame.device)
    if len(idx) and frame.hw:
        t_near, t_far = (frame.window_part(k).to(dt) for k in (2, 3))
        sheets = _make_sheets(frame, vox, idx)
        prev = None                                                  # (value, t) of the last sheet
        for buf, s0, s1 in sheets.chunks(vox.value[:, None], 1):
            value = buf[0] / sheets.path(s0, s1).to(dt)
            t = sheets.crossings(s0, s1).to(dt)
            inside = (t >= t_near) & (t <= t_far)
            reduce_planes(_MAX, best, value, inside.to(dt))          # the crossings inside the box
            if prev is None:                                         # held before the first sheet
                best = torch.where(t_near < t[0], torch.maximum(best, value[0]), best)
            else:
                value, t = torch.cat([prev[0], value], 0), torch.cat([prev[1], t], 0)
            best = torch.maximum(best, _profile_at_ends(value, t, t_near, t_far))
            prev = (value[-1:], t[-1:])
        if prev is not None:                                         # held after the last sheet
            best = torch.where(t_far > prev[1][0], torch.maximum(best, prev[0][0]), best)
    return _to_image(frame, torch.where(torch.isfinite(best), best, torch.zeros_like(best)))


def _profile_at_ends(value, t, t_near, t_far):
    """The largest of the profile's values at ``t_near`` and ``t_far (h, w)`` where consecutive
    sheets ``value, t (S, h, w)`` bracket them (linear in between); -inf elsewhere."""
    out = torch.full_like(t_near, -math.inf)
    if value.shape[0] < 2:
        return out
    a, b, ta, tb = value[:-1], value[1:], t[:-1], t[1:]
    span = tb - ta
    for end in (t_near, t_far):
        u = (end[None] - ta) / torch.where(span.abs() > 0, span, torch.ones_like(span))
        inside = (u >= 0) & (u <= 1) & (span.abs() > 0)
        v = torch.where(inside, torch.lerp(a, b, u.clamp(0, 1)), torch.full_like(a, -math.inf))
        out = torch.maximum(out, v.amax(0))
    return out
