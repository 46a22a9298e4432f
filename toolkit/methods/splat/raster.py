"""Rasterizing footprints into sheet buffers: stamps from the footprint table, pairs, or one shared-
footprint convolution."""
from __future__ import annotations

import torch
import torch.nn.functional as F

from .options import SUPERSAMPLE
from .frame import _Frame


def _splat(frame: _Frame, idx, local, n: int, vals, ordered: bool, clip: bool = False):
    """Splat voxels ``idx (N,)`` into ``n`` sheet buffers by their local sheet index ``local (N,)``:
    channel values ``vals (N, C)`` × the kernel's line integral along each pixel's ray. ``clip``:
    cut the kernels that reach out of the box or before the rays' start to the rays' segments
    (accumulating operators). Returns the buffers ``(C, n, h, w)`` over ``frame.window``.

    Voxels take the cheapest exact route: a shared footprint through the convolution where the
    camera allows and nothing is cut, per-voxel EWA stamps, exact footprints near a perspective eye.
    """
    r0, r1, c0, c1 = frame.window
    buf = torch.zeros(vals.shape[1], n, r1 - r0, c1 - c0, dtype=frame.dtype, device=frame.device)
    if len(idx) == 0 or frame.hw == 0:
        return buf
    near = frame.near[idx]
    cut = ~near & ~frame.whole[idx] if clip else torch.zeros_like(near)
    plain = ~near & ~cut
    convolve = frame.use_convolution(ordered)
    if bool(plain.any()):
        sel = plain.nonzero()[:, 0]
        if convolve:
            buf += _splat_convolve(frame, idx[sel], local[sel], n, vals[sel])
        else:
            buf += _splat_pairs(frame, frame.ewa_pairs(idx[sel]), local[sel], n, vals[sel], False)
    if bool(cut.any()):
        sel = cut.nonzero()[:, 0]
        pairs = frame.ewa_pairs(idx[sel], geometry=True, like_canvas=convolve)
        buf += _splat_pairs(frame, pairs, local[sel], n, vals[sel], True)
    if bool(near.any()):
        sel = near.nonzero()[:, 0]
        buf += _splat_pairs(frame, frame.exact_pairs(idx[sel], geometry=clip), local[sel], n, vals[sel], clip)
    return buf


def _splat_pairs(frame: _Frame, pairs, local, n, vals, clip: bool):
    """Accumulate voxel-pixel ``pairs`` (see :meth:`_Frame.ewa_pairs`) into ``n`` sheet buffers
    ``(C, n, h, w)``, weights cut to the box with ``clip``."""
    r0, r1, c0, c1 = frame.window
    hw = frame.hw
    chans = vals.shape[1]
    buf = torch.zeros(chans, n * hw, dtype=frame.dtype, device=frame.device)
    scaled = vals.T.contiguous()
    for vi, pix, weight, *geo in pairs:
        if clip:
            weight = weight * frame.clip_fraction(pix, *geo)
        flat = pix + local.index_select(0, vi) * hw
        for ch in range(chans):
            buf[ch].index_add_(0, flat, weight * scaled[ch].index_select(0, vi))
    return buf.reshape(chans, n, r1 - r0, c1 - c0)


def _quadratic_bspline(d: torch.Tensor):
    """Weights of the quadratic B-spline at offsets ``-1, 0, 1`` from the nearest cell, for
    positions ``d (N,)`` in ``[-1/2, 1/2]`` relative to it: three ``(N,)`` tensors summing to 1."""
    return (0.5 * (0.5 - d) ** 2, 0.75 - d * d, 0.5 * (0.5 + d) ** 2)


def _splat_convolve(frame: _Frame, idx, local, n, vals):
    """Shared footprint: splat the voxel centres into sheet canvases at half-pixel resolution with
    quadratic B-spline weights, then one depthwise ``conv2d`` (stride 2: evaluated at the pixel
    centres only) of every canvas with the footprint sampled at half-pixel offsets.

    Splatting bilinearly at the pixel resolution itself makes each footprint the linear
    interpolant of a pixel-sampled kernel, whose lattice sums ripple by ~4 % where voxels project
    about a pixel apart (homogeneous regions show moiré); half-pixel cells and the smoother
    B-spline bring that to ~0.2 %, adding ``(1/4)·(1/2)²`` px² of blur to every footprint
    (:meth:`_Frame.low_pass`: the low-pass needs that much less, stamps sharing a sheet that much
    more)."""
    dt = frame.dtype
    q = frame.geom.q[idx]
    conic, (px, py), _ = frame.conic_for(idx[:1], True)
    r0, r1, c0, c1 = frame.window
    chans = vals.shape[1]
    if r1 <= r0 or c1 <= c0 or len(idx) == 0:
        return torch.zeros(chans, n, r1 - r0, c1 - c0, dtype=dt, device=frame.device)
    sub = SUPERSAMPLE
    kx, ky = sub * px, sub * py                                        # kernel half-widths (canvas cells)
    a, b, c = (float(t[0]) / sub ** 2 for t in conic)
    kernel = frame.table.stamp((a, b, c), (kx, ky), normalize=True).to(dtype=dt, device=frame.device) * sub ** 2
    hc, wc = sub * (r1 - r0 - 1) + 1 + 2 * ky, sub * (c1 - c0 - 1) + 1 + 2 * kx
    size = hc * wc
    buf = torch.zeros(chans, n * size + 1, dtype=dt, device=frame.device)
    x = ((q[:, 0] - c0) * sub + kx).to(dt)
    y = ((q[:, 1] - r0) * sub + ky).to(dt)
    xi, yi = torch.round(x), torch.round(y)
    wx, wy = _quadratic_bspline(x - xi), _quadratic_bspline(y - yi)
    xi, yi = xi.to(torch.int64), yi.to(torch.int64)
    scaled = (vals * float(frame.geom.mass[0])).T.contiguous()
    base = local * size
    for ddy in (-1, 0, 1):
        yy = yi + ddy
        for ddx in (-1, 0, 1):
            xx = xi + ddx
            wb = wx[ddx + 1] * wy[ddy + 1]
            ok = (xx >= 0) & (xx < wc) & (yy >= 0) & (yy < hc)
            flat = torch.where(ok, base + yy * wc + xx, torch.full_like(xx, n * size))
            for ch in range(chans):
                buf[ch].index_add_(0, flat, wb * scaled[ch])
    frame.entries += 9 * len(idx)
    canvas = buf[:, :-1].reshape(1, chans * n, hc, wc)
    weight = kernel[None, None].expand(chans * n, 1, *kernel.shape).contiguous()
    out = F.conv2d(canvas, weight, stride=sub, groups=chans * n)
    frame.convolutions += n
    return out.reshape(chans, n, r1 - r0, c1 - c0)
