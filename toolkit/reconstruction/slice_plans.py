"""The closed-form fetch plans of :class:`~.slice_fetch.SliceFetchSampler`: the cubic filters'
values (the cubic B-splines, Catmull-Rom with its paired mosaics) and the cubic B-splines' gradient,
with their pair weights and positions written out per axis instead of the general plan's tables
(:meth:`~.slice_fetch.SliceFetchSampler._derivatives`), so a chunk of points takes a few passes.

Each function takes the sampler (its mosaics, tile grid and scales) and index coordinates as rows
``q (3, N)``; :class:`Cell` is what they share: the points' cells, offsets and fetch layout.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F


class Cell:
    """Index coordinates' cells ``base`` and offsets ``t`` ``(3, N)``, their first z tap's tile
    ``col``, ``row`` ``(N,)``, and the point layout of the fetches for ``c`` channels: one channel's
    points split into a batch of two over one image (``grid_sample`` threads over the batch only),
    several channels as the batch over one grid."""

    def __init__(self, base, t, col, row, c, tile_pixels):
        self.base, self.t, self.col, self.row, self.c = base, t, col, row, c
        n = self.n = t.shape[1]
        # the cell's first padded sample, in pixels of the plain mosaic (x, y) (2, N)
        self.pixels = t.new_empty(2, n)
        torch.add(base[0], col, alpha=tile_pixels[0], out=self.pixels[0])
        torch.add(base[1], row, alpha=tile_pixels[1], out=self.pixels[1])
        self.split = c == 1 and n % 2 == 0 and n > 1 and torch.get_num_threads() > 1
        self.m = n // 2 if self.split else n

    def points(self, x: torch.Tensor) -> torch.Tensor:
        """``(..., N)`` -> ``(b or 1, ..., m)``: the fetched values' point layout."""
        return x.view(*x.shape[:-1], 2, self.m).movedim(-2, 0) if self.split else x[None]

    def fetch(self, image: torch.Tensor, grid: torch.Tensor) -> torch.Tensor:
        """Bilinear fetches of a mosaic ``image`` at a planar grid ``(2, F, N)`` -> ``(b, kz, F, m)``."""
        if self.split:
            image, view = image.expand(2, -1, -1, -1), grid.view(2, -1, 2, self.m).permute(2, 1, 3, 0)
        else:
            view = grid.permute(1, 2, 0)[None].expand(self.c, -1, -1, -1)
        return F.grid_sample(image, view, mode="bilinear", padding_mode="border", align_corners=True)

    def combine(self, vals: torch.Tensor, weights) -> list:
        """Fetched ``vals (b, kz, 4·K, m)`` of K pair plans (y pair, x pair) weighted by their pair
        weights ``(x weights, y weights)``, each ``(2 pairs, 2 axes, N)`` -> K sums over the fetches
        ``(b, kz, m)``."""
        out = []
        for k, (wx, wy) in enumerate(weights):
            wyx = self.points((wy[:, 1, None] * wx[None, :, 0]).view(4, -1))[:, None]   # (b|1, 1, 4, m)
            acc = vals[:, :, 4 * k] * wyx[:, :, 0]
            for f in range(1, 4):
                acc.addcmul_(vals[:, :, 4 * k + f], wyx[:, :, f])
            out.append(acc)
        return out

    def canonical(self, acc: torch.Tensor) -> torch.Tensor:
        """Per-z-tap sums ``(b, kz, m)`` -> ``(kz, C, N)``."""
        return acc.permute(1, 0, 2).reshape(acc.shape[1], self.c, self.n)

    def from_canonical(self, taps: torch.Tensor) -> torch.Tensor:
        """:meth:`canonical`'s inverse: ``(kz, C, N)`` -> ``(b, kz, m)``."""
        return taps.reshape(taps.shape[0], -1, self.m).permute(1, 0, 2)

    def weigh(self, acc: torch.Tensor, wz: torch.Tensor) -> torch.Tensor:
        """The z taps ``acc (b, kz, m)`` weighted by ``wz`` (kz tensors ``(N,)``) -> ``(b, m)``."""
        out = acc[:, 0] * self.points(wz[0])
        for k in range(1, acc.shape[1]):
            out.addcmul_(acc[:, k], self.points(wz[k]))
        return out


def cell_of(sampler, q: torch.Tensor) -> Cell:
    """What the closed-form plans share: the cells and offsets of index coordinates ``q (3, N)``
    and the point layout of the fetches."""
    key = (q.dtype, q.device)
    if key not in sampler._bounds:
        hi = torch.tensor([[float(m - 1)] for m in sampler.sizes], dtype=q.dtype, device=q.device)
        sampler._bounds[key] = (torch.zeros_like(hi), hi, (hi - 1).clamp_(min=0))
    lo, hi, last_cell = sampler._bounds[key]
    q = torch.clamp(q, min=lo, max=hi)                                         # (3, N)
    base = q.floor().clamp_(max=last_cell)
    cols = sampler.mosaic.cols
    row = torch.div(base[2], cols, rounding_mode="floor")
    col = torch.add(base[2], row, alpha=-cols)                                 # the first z tap's tile
    return Cell(base, q.sub_(base), col, row, sampler.channels, sampler.mosaic.tile_pixels)


def value(sampler, q: torch.Tensor, keep: bool = False):
    """The value alone of a 4-tap filter (the cubic B-splines; Catmull-Rom with its paired
    mosaics) at index coordinates ``q (3, N)`` -> ``(C, N)``: the fetch plans of
    :meth:`~.slice_fetch.SliceFetchSampler._derivatives` for ``(0, 0, 0)``, with the pair weights
    and positions in closed form and the fetch grid written in place, so a chunk takes a few passes
    over its points.

    Per axis at offset ``t``, in doubled or 6-fold weights (the scale is taken out at the end):
    Catmull-Rom's outer pair ``2(w0 + w3) = t² - t =: u`` reads its side-by-side taps at ``t``,
    the middle pair ``2(w1 + w2) = 2 - u`` at ``1 + 2w2 / (2 - u)`` with ``2w2 = t(1 + t - 3u)``
    (``2w0 = u - ut``, ``2w3 = ut``); the B-spline: :func:`bspline_pairs`.

    ``keep`` (B-splines): also return the z taps ``(4, C, N)`` (their 36-fold x and y pair sums)."""
    cell = cell_of(sampler, q)
    base, t, n = cell.base, cell.t, cell.n
    if sampler.degree != "cr":
        wz, pos, g = bspline_pairs(sampler, cell, 0)
        acc = cell.combine(cell.fetch(sampler.mosaic.image, pair_grid(cell, [(pos, pos)])), [(g, g)])[0]
        out = cell.weigh(acc, wz).mul_(1 / 216).view(cell.c, n)
        return (out, cell.canonical(acc)) if keep else out
    u = torch.mul(t, t).sub_(t)                                                # 2(w0 + w3)
    w2 = torch.add(t, u, alpha=-3).add_(1).mul_(t)                             # 2 w2
    mid = torch.rsub(u, 2)                                                     # 2(w1 + w2)
    w3z = u[2] * t[2]
    wz = (u[2] - w3z, mid[2] - w2[2], w2[2], w3z)                              # 2 wz
    # x and y positions, normalized: middle pair in the plain tiles, outer pair in the paired ones
    mosaics = (sampler.mosaic,) + sampler.pairs                       # plain, outer x, outer y, outer x and y
    xy = t.new_empty(4, n)                                      # rows: x middle, x outer, y middle, y outer
    torch.addcdiv(base[:2], w2[:2], mid[:2], out=xy[0::2])
    torch.add(t[:2], base[:2], alpha=2, out=xy[1::2])
    for r, (mo, a, rc) in enumerate(((mosaics[0], 0, cell.col), (mosaics[1], 0, cell.col),
                                     (mosaics[0], 1, cell.row), (mosaics[2], 1, cell.row))):
        xy[r].add_(rc, alpha=mo.tile_pixels[a])                                # mosaic pixels
    xy.mul_(sampler._cr_scales).sub_(sampler._cr_shifts)                             # normalized (+1 middle tap)
    wxy = (mid[0] * mid[1], u[0] * mid[1], mid[0] * u[1], u[0] * u[1])         # 4 wxy
    acc = None
    for k, (mo, (rx, ry)) in enumerate(zip(mosaics, ((0, 2), (1, 2), (0, 3), (1, 3)))):
        grid = xy.as_strided((2, 1, n), ((ry - rx) * n, n, 1), xy.storage_offset() + rx * n)
        vals = cell.fetch(mo.image, grid)[:, :, 0]                             # (b, kz, m)
        w = cell.points(wxy[k])[:, None]
        acc = vals.mul_(w) if acc is None else acc.addcmul_(vals, w)
    return cell.weigh(acc, wz).mul_(0.125).view(cell.c, n)


def bspline_pairs(sampler, cell: Cell, order: int):
    """The cubic B-spline's pairs at the offsets of ``cell``, in closed form: z tap weights (4
    tensors ``(N,)``), the x and y pairs' positions ``(2 axes, 2 pairs, N)`` (normalized
    mosaic coordinates) and weights ``(2 pairs, 2 axes, N)``; weights 6-fold for the value
    (``order`` 0), doubled for the first derivative (1).

    Value: ``6w = ((1-t)³, 3t³ - 6t² + 4, ·, t³)``, pairs ``g0 = 6w0 + 6w1`` at ``6w1 / g0`` and
    ``g1 = 6 - g0`` at ``2 + t³ / g1``. Derivative: ``2w' = (-(1-t)², 3t² - 4t, ·, t²)``, pairs
    ``g0 = 2u - 1`` (``u = t² - t``) at ``(3t² - 4t) / g0`` and ``-g0`` at ``2 + t² / -g0``."""
    t, n = cell.t, cell.n
    t2 = t * t
    g = t.new_empty(2, 3, n)                                                   # (pair, axis, N)
    if order == 0:
        last = t2 * t                                                          # t³
        w0 = torch.rsub(t, 1)
        w0 = (w0 * w0).mul_(w0)
        w1 = torch.add(last, t2, alpha=-2).mul_(3).add_(4)
        torch.add(w0, w1, out=g[0])
        torch.neg(g[0], out=g[1]).add_(6)
    else:
        last = t2
        w1 = torch.add(t2, t, alpha=-4 / 3).mul_(3)                            # 3t² - 4t
        torch.sub(t2, t, out=g[0]).mul_(2).sub_(1)                             # 2u - 1
        torch.neg(g[0], out=g[1])
        w0 = g[0] - w1
    wz = (w0[2], w1[2], g[1, 2] - last[2], last[2])
    pos = t.new_empty(2, 2, n)
    torch.addcdiv(cell.pixels, w1[:2], g[0, :2], out=pos[:, 0])
    torch.addcdiv(cell.pixels, last[:2], g[1, :2], out=pos[:, 1])
    pos.mul_(sampler._pair_scales).add_(sampler._pair_shifts)                         # (+2 second pair) normalized
    return wz, pos, g[:, :2]


def pair_grid(cell: Cell, plans) -> torch.Tensor:
    """The planar fetch grid ``(2, 4·K, N)`` of K plans ``(x positions, y positions)``, each
    :func:`bspline_pairs`' ``(2 axes, 2 pairs, N)``: per plan the fetches (y pair, x pair)."""
    n = cell.n
    grid = cell.t.new_empty(2, len(plans), 2, 2, n)
    for k, (px, py) in enumerate(plans):
        grid[0, k].copy_(px[0][None].expand(2, 2, n))
        grid[1, k].copy_(py[1][:, None].expand(2, 2, n))
    return grid.view(2, -1, n)


def bspline_gradient(sampler, q: torch.Tensor, value: bool, taps: torch.Tensor | None = None) -> torch.Tensor:
    """The cubic B-splines' gradient (d/dx, d/dy, d/dz, index units) at index coordinates ``q (3,
    N)``, after the value with ``value`` -> ``(3 or 4, C, N)``: 12 fetches of one ``grid_sample``
    call (the value's plan, which d/dz and the value share, the x and the y derivative's plans),
    weights in closed form (:func:`bspline_pairs`). ``taps`` ``(4, C, N)``: the value's z taps
    at these points (:func:`value` with ``keep``): 8 fetches."""
    cell = cell_of(sampler, q)
    wz, pv, gv = bspline_pairs(sampler, cell, 0)
    wdz, pd, gd = bspline_pairs(sampler, cell, 1)
    plans, weights = [(pd, pv), (pv, pd)], [(gd, gv), (gv, gd)]
    if taps is None:
        plans, weights = [(pv, pv)] + plans, [(gv, gv)] + weights
    acc = cell.combine(cell.fetch(sampler.mosaic.image, pair_grid(cell, plans)), weights)
    if taps is not None:
        acc.insert(0, cell.from_canonical(taps))
    out = [cell.weigh(acc[1], wz), cell.weigh(acc[2], wz), cell.weigh(acc[0], wdz)]
    if value:
        out.insert(0, cell.weigh(acc[0], wz).mul_(1 / 3))                       # 216 -> 72
    return torch.stack(out).mul_(1 / 72).view(len(out), cell.c, cell.n)
