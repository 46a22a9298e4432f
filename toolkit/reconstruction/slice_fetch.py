""":class:`SliceFetchSampler` (what :func:`~.sampling.make_sampler` returns for the cubic filters)
evaluates the fetch plans of :mod:`.fast` with 2-D bilinear fetches instead: the padded z-slices are tiles of
one 2-D image, the x and y fetch groups are bilinear fetches inside a tile and the z taps are whole
slices (tiles), weighted by the kernel's z weights. The mosaic is laid out so that the z taps of a
sample sit one tile apart in memory and are read as the channels of one fetch (:class:`_Mosaic`): 4
fetches of 4 channels per cubic B-spline value (the 64 taps), 9 of 6 per quintic value; Catmull-Rom:
4 with its outer taps paired, see the class. The 2-D kernel of ``grid_sample`` is vectorized where
the 3-D one is a scalar loop, and computes a fetch's bilinear weights once for all its channels.
The price is float32 coordinate rounding over a larger image (see the class). :class:`FetchSampler`
stays as the trilinear form and its twin, and serves the quintic (whose large coefficients would
turn the mosaic's rounding into errors above 1e-5).
"""
from __future__ import annotations

import math

import torch
import torch.nn.functional as F

from .fast import FetchSampler, _check_orders, pad_stack, _GROUPS
from .kernels import boundary_of, taps_of, weight_columns
from . import slice_plans as plans


class _Mosaic:
    """The slices of a padded stack ``(C, Dp, Hp, Wp)`` as tiles of one 2-D image, each tile the slice
    plus one replicated edge row and column, ``cols`` tiles to a row, with all ``taps`` z taps of a
    sample readable by one bilinear fetch.

    Each row of tiles carries on with the next ``taps - 1`` slices (tile ``(r, q)``, ``q < cols + taps
    - 1``, holds slice ``min(r·cols + q, Dp - 1)``), so slices ``s .. s + taps - 1`` lie one tile width
    apart in memory wherever ``s`` sits: :attr:`image` ``(C, taps, rows·th, cols·tw)`` is a strided
    view of :attr:`buffer` whose channel ``k`` is the mosaic shifted by ``k`` tiles (``grid_sample``
    reads the strides), so a fetch at a point of slice ``s``'s tile returns the ``taps`` slices from
    ``s`` on, at (1 + (taps - 1) / cols)× the stack's memory. ``tile_x``/``tile_y`` steps and
    ``scale`` ``(3, 1)``: tile pixels -> normalized units along x and y (1 for z), for
    ``align_corners=True``."""

    def __init__(self, padded: torch.Tensor, taps: int, cols: int | None = None):
        padded = torch.cat([padded, padded[:, :, -1:]], 2)
        padded = torch.cat([padded, padded[:, :, :, -1:]], 3)
        c, dp, th, tw = padded.shape
        if cols is None:   # near square: see SliceFetchSampler
            cols = max(1, min(dp, math.ceil(math.sqrt(dp * th / tw))))
        self.cols = cols
        rows = -(-dp // cols)
        ext = cols + taps - 1
        self.buffer = padded.new_empty(c, rows, th, ext, tw)
        for r in range(rows):   # one row of tiles at a time (no second full-size copy)
            sl = torch.arange(r * cols, r * cols + ext, device=padded.device).clamp_(max=dp - 1)
            self.buffer[:, r].copy_(padded.index_select(1, sl).permute(0, 2, 1, 3))
        plane = rows * th * ext * tw
        self.image = self.buffer.as_strided((c, taps, rows * th, cols * tw), (plane, tw, ext * tw, 1))
        sx, sy = 2.0 / max(cols * tw - 1, 1), 2.0 / max(rows * th - 1, 1)
        dtype, dev = padded.dtype, padded.device
        self.scale = torch.tensor([[sx], [sy], [1.0]], dtype=dtype, device=dev)
        self.slices = dp
        self.tile = (tw * sx, th * sy)     # one tile step along x and y, normalized
        self.tile_pixels = (tw, th)        # the same in pixels

    def corners(self, col: torch.Tensor, row: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Normalized tile corners ``(x, y)`` of tiles at (float) tile column ``col`` and row ``row``."""
        return col * self.tile[0] - 1, row * self.tile[1] - 1


def _outer_pairs(padded: torch.Tensor, dim: int) -> torch.Tensor:
    """Catmull-Rom's outer taps side by side along ``dim``: entries ``2b, 2b + 1`` hold padded
    samples ``b`` and ``b + 3`` (the taps ``floor - 1`` and ``floor + 2`` of cell ``b``), so one
    linear fetch at ``2b + w3 / (w0 + w3)`` gives ``(w0 c[b-1] + w3 c[b+2]) / (w0 + w3)``."""
    n = padded.shape[dim]
    b = torch.arange(n - 3, device=padded.device)
    return padded.index_select(dim, torch.stack([b, b + 3], 1).reshape(-1))


class SliceFetchSampler(FetchSampler):
    """:class:`FetchSampler`'s filters by 2-D bilinear fetches of the padded z-slices, laid out as
    tiles of one image (see the module docstring); same coordinates, interface and results (up to
    float rounding).

    Each tile is the padded slice plus one replicated edge row and column, so a fetch at the tile's
    last column that rounding pushes a hair beyond it reads the edge, not the next tile. Tiles fill a
    near-square grid: the image side, and with it the float32 coordinate rounding of ``grid_sample``
    (about ``6e-8`` of the side, in pixels), grows like ``sqrt(D)·H`` rather than ``D·H`` (one tall
    column): about 4e-5 voxel at 64³ (603 pixels), 3e-4 at 256³ (4403 pixels). Each tile row carries
    ``taps - 1`` more tiles (the z taps' channels, :class:`_Mosaic`): (1 + 3 / cols)× the padded
    stack for the cubics, 1.2× at 256³. Points are evaluated in chunks of :attr:`chunk`, which bounds
    the fetch grid (``2 x fetches x chunk``) and the fetched taps (``taps x fetches x chunk``: about
    13 MB for a float32 gradient) and is large enough that a chunk's few dozen tensor operations cost
    little beside its points (a ray caster's run of samples is one chunk).

    The value of the cubic B-splines and of paired Catmull-Rom, and the B-splines' gradient, take
    closed-form plans (:mod:`.slice_plans`: ``value``, ``bspline_gradient``); the other derivative sets the
    general one (:meth:`_derivatives`). ``sample_planes(..., taps=True)`` keeps a B-spline value's z
    taps for :meth:`gradient_planes` at the same coordinates (8 fetches instead of 12).

    Catmull-Rom's value also pairs its two negative outer taps (``w0, w3 <= 0``), in three more
    mosaics that hold them side by side (:func:`_outer_pairs`: along x, along y, along both): one
    fetch per mosaic, 4 per value instead of 9, for about 8x the stack's memory more (a one-channel
    256³ float32 stack: about 760 MB); where the four mosaics would exceed :attr:`pair_limit`
    elements (2^28: a one-channel 512³ stack, a four-channel 256³ one) it keeps 9 fetches instead.

    Args: as :class:`FetchSampler`.
    """
    chunk = 1 << 16
    pair_limit = 1 << 28

    def __init__(self, stack: torch.Tensor, *, filter: str = "cubic_bspline", coefficients: bool = False):
        stack = self._take_source(stack, filter, coefficients)
        dtype, dev = stack.dtype, stack.device
        padded = pad_stack(stack, boundary_of(filter), 2 if self.degree == 5 else 1)
        self._taps = taps_of(filter)[1]
        self.mosaic = _Mosaic(padded, self._taps)
        self.pairs = None
        if self.degree == "cr" and min(self.sizes[:2]) >= 2 and 9 * padded.numel() <= self.pair_limit:
            px = _outer_pairs(padded, 3)
            cols = self.mosaic.cols     # the same tile grid: one slice -> tile map for all four
            self.pairs = tuple(_Mosaic(m, self._taps, cols) for m in (px, _outer_pairs(padded, 2), _outer_pairs(px, 2)))
        self.image = self.mosaic.image
        self._bounds = {}       # (dtype, device) -> the clamp bounds of index coordinates and cells
        # the closed-form plans' pixels -> normalized coordinates (slice_plans.bspline_pairs, .value)
        sxy = self.mosaic.scale[:2]                                                # (2, 1)
        self._pair_scales = sxy[:, None]
        self._pair_shifts = torch.stack([-torch.ones_like(sxy), 2 * sxy - 1], 1)   # (2 axes, 2 pairs, 1)
        if self.pairs is not None:
            sc = torch.stack([self.mosaic.scale[0], self.pairs[0].scale[0], self.mosaic.scale[1],
                              self.pairs[1].scale[1]])                             # (4, 1)
            self._cr_scales = sc
            self._cr_shifts = torch.stack([1 - sc[0], torch.ones_like(sc[1]), 1 - sc[2], torch.ones_like(sc[3])])
        self.scale = torch.tensor([2.0 / (n - 1) if n > 1 else 0.0 for n in self.sizes], dtype=dtype, device=dev)
        self.shift = (self.scale > 0).to(dtype)

    def derivatives_index(self, index: torch.Tensor, orders) -> torch.Tensor:
        """Derivatives at index coordinates ``index (..., 3)`` (x, y, z) -> ``(len(orders), C, ...)``.

        ``orders``: a sequence of ``(ox, oy, oz)`` derivative orders (each 0..2, in index units);
        ``(0, 0, 0)`` is the value. Orders that share their x and y orders share their fetches
        (the value and d/dz, for instance)."""
        shape = index.shape[:-1]
        return self._chunked(index.reshape(-1, 3).to(self.stack.dtype).T, orders).reshape(
            len(orders), self.channels, *shape)

    def _chunked(self, q: torch.Tensor, orders) -> torch.Tensor:
        """Index coordinates as rows ``q (3, N)`` -> ``(len(orders), C, N)``, in chunks of :attr:`chunk`."""
        orders = _check_orders(orders)
        grad = [(1, 0, 0), (0, 1, 0), (0, 0, 1)]
        if orders == [(0, 0, 0)] and (self.degree == 3 or self.pairs is not None):
            work = lambda part: plans.value(self, part)[None]     # noqa: E731
        elif self.degree == 3 and orders in (grad, [(0, 0, 0)] + grad):
            work = lambda part: plans.bspline_gradient(self, part, len(orders) == 4)     # noqa: E731
        else:
            work = lambda part: self._derivatives(part, orders)     # noqa: E731
        return self._by_chunks(work, q)[0]

    def _by_chunks(self, work, *rows) -> tuple:
        """``work`` over chunks of :attr:`chunk` points of ``rows`` (tensors ``(..., N)``, sliced
        along their last axis) -> its results (a tensor or a tuple of them, each ``(..., N)``), as a tuple."""
        n = rows[0].shape[-1]
        if n <= self.chunk:
            out = work(*rows)
            return out if isinstance(out, tuple) else (out,)
        outs = None
        for start in range(0, n, self.chunk):
            part = work(*(r[..., start:start + self.chunk] for r in rows))
            part = part if isinstance(part, tuple) else (part,)
            if outs is None:
                outs = tuple(p.new_empty(*p.shape[:-1], n) for p in part)
            for o, p in zip(outs, part):
                o[..., start:start + self.chunk] = p
        return outs

    def __call__(self, grid: torch.Tensor) -> torch.Tensor:
        """Normalized coordinates ``(R, S, 3)`` -> values ``(C, R, S)``."""
        return self.sample_planes(grid.movedim(-1, 0))

    def sample_planes(self, planes: torch.Tensor, *, taps: bool = False):
        """Coordinates as planes ``(3, R, S)`` -> ``(C, R, S)`` (the ray caster's layout: no transposes).

        ``taps``: the cubic B-splines only; also return the value's z taps ``(4, C, R·S)`` (its x and y
        pairs summed per z tap), from which :meth:`gradient_planes` takes d/dz at the same
        coordinates and saves the value's 4 fetches of its 12."""
        _, r, s = planes.shape
        q = self._planes_index(planes)
        if not taps:
            return self._chunked(q, [(0, 0, 0)])[0].reshape(self.channels, r, s)
        self._check_taps()
        values, kept = self._by_chunks(lambda part: plans.value(self, part, keep=True), q)
        return values.reshape(self.channels, r, s), kept

    def gradient_planes(self, planes: torch.Tensor, taps: torch.Tensor | None = None) -> torch.Tensor:
        """The gradient (d/dx, d/dy, d/dz in index units) at coordinates as planes ``planes (3, ...)``
        -> ``(3, C, ...)``. ``taps`` ``(4, C, M)`` (M points): what :meth:`sample_planes` kept with
        ``taps=True`` at these very coordinates (the same floats, columns picked alike: a point a
        rounding away would sit in another cell), which spares the value's fetches."""
        shape = planes.shape[1:]
        q = self._planes_index(planes)
        if taps is None:
            out = self._chunked(q, [(1, 0, 0), (0, 1, 0), (0, 0, 1)])
        else:
            self._check_taps()
            if taps.shape != (self._taps, self.channels, q.shape[1]):
                raise ValueError(f"taps must be ({self._taps}, {self.channels}, {q.shape[1]}) for these "
                                 f"points; got {tuple(taps.shape)}")
            out = self._by_chunks(lambda part, kept: plans.bspline_gradient(self, part, False, kept), q, taps)[0]
        return out.reshape(3, self.channels, *shape)

    def _planes_index(self, planes: torch.Tensor) -> torch.Tensor:
        """Normalized coordinates as planes ``(3, ...)`` -> index coordinates ``(3, N)``."""
        safe = torch.where(self.scale > 0, self.scale, torch.ones_like(self.scale))[:, None]
        return (planes.reshape(3, -1).to(self.stack.dtype) + self.shift[:, None]).div_(safe)

    def _check_taps(self):
        if self.degree != 3:
            raise ValueError(f"taps are kept for the cubic B-splines only; got filter {self.filter!r}")

    def _groups(self, t, base, w, order, scale):
        """Fetch positions and weights, each ``(k, A, N)``, along A axes at once (x and y): ``t``,
        ``base`` ``(A, N)`` (the cell's first padded sample), ``w`` the tap weight columns ``(A, N)``
        of ``order``; positions in normalized units relative to the tile corner (``scale`` ``(A, 1)``:
        pixels -> normalized)."""
        if self.degree == 3 and order == 2:
            # the tent over second differences (see the module docstring): 3 fetches
            pos = (base + t) * scale
            one = torch.ones_like(t)
            return torch.stack([pos, pos + scale, pos + 2 * scale]), torch.stack([one, -2 * one, one])
        groups = _GROUPS[(self.degree, order)]
        pos = t.new_empty(len(groups), *t.shape)      # written in place (no stacking copies)
        wgt = t.new_empty(len(groups), *t.shape)
        for i, g in enumerate(groups):
            at = base + g[0] if g[0] else base
            if len(g) == 1:
                torch.mul(at, scale, out=pos[i])
                wgt[i].copy_(w[g[0]])
                continue
            total = torch.add(w[g[0]], w[g[1]], out=wgt[i])
            if self.degree == 5:  # the cubic pairs' totals are >= 1/6 (Catmull-Rom's middle pair: >= 1)
                total.copy_(torch.where(total != 0, total, torch.ones_like(total)))
            torch.addcdiv(at, w[g[1]], total, out=pos[i]).mul_(scale)
        return pos, wgt

    def _cr_pair_blocks(self, t, base, w):
        """Catmull-Rom's value as 4 blocks (mosaic, x plan, y plan), one fetch per axis each: the
        middle pair in the plain mosaic, the outer pair in the paired ones."""
        mid = w[1] + w[2]
        outer = w[0] + w[3]
        safe = torch.where(outer != 0, outer, torch.ones_like(outer))
        mid_pix = torch.addcdiv(base + 1, w[2], mid)                 # padded taps b+1, b+2
        outer_pix = torch.addcdiv(2 * base, w[3], safe)              # pair entries 2b, 2b+1
        blocks = []
        for mosaic, (x_outer, y_outer) in zip((self.mosaic,) + self.pairs,
                                              ((False, False), (True, False), (False, True), (True, True))):
            ax = (outer_pix if x_outer else mid_pix)[0:1] * mosaic.scale[0]
            ay = (outer_pix if y_outer else mid_pix)[1:2] * mosaic.scale[1]
            blocks.append((mosaic, (ax, (outer if x_outer else mid)[0:1]), (ay, (outer if y_outer else mid)[1:2])))
        return blocks

    def _derivatives(self, q: torch.Tensor, orders: list) -> torch.Tensor:
        """``q (3, N)`` index coordinates -> ``(len(orders), C, N)``: one ``grid_sample`` call per
        mosaic, each fetch returning all z taps (the mosaic's channels)."""
        n = q.shape[1]
        dt, dev = q.dtype, q.device
        hi = torch.tensor([[float(m - 1)] for m in self.sizes], dtype=dt, device=dev)
        q = torch.minimum(q.clamp(min=0), hi)                                      # (3, N)
        base = torch.minimum(q.floor(), (hi - 1).clamp_(min=0))
        t = q - base
        # the first z tap's padded slice is the cell's first padded sample, base[2]; its tile
        # (column, row) in the mosaics' common tile grid (exact in floats)
        row = torch.div(base[2], self.mosaic.cols, rounding_mode="floor")
        col = base[2] - row * self.mosaic.cols
        columns, plans = {}, {}
        for o in sorted({v for o in orders for v in o}):
            columns[o] = weight_columns(t, self.filter, o)                            # taps x (3, N)
        keys = list(dict.fromkeys(o[:2] for o in orders))
        # blocks: (mosaic, (x positions, x weights) (kx, N), (y positions, y weights) (ky, N)), by key
        blocks = {}
        txy, bxy = t[:2], base[:2]    # the fetch plans are along x and y (z: the mosaics' channels)
        for key in keys:
            if key == (0, 0) and self.pairs is not None:
                blocks[key] = self._cr_pair_blocks(txy, bxy, [w[:2] for w in columns[0]])
                continue
            for o in set(key) - set(plans):
                plans[o] = self._groups(txy, bxy, [w[:2] for w in columns[o]], o, self.mosaic.scale[:2])  # (k, 2, N)
            (px, wx), (py, wy) = plans[key[0]], plans[key[1]]
            blocks[key] = [(self.mosaic, (px[:, 0], wx[:, 0]), (py[:, 1], wy[:, 1]))]
        c, kz = self.channels, self._taps
        # one channel: the points split into a batch of two over one image (grid_sample threads over
        # the batch only); several: the batch is the channels, over one grid
        split = c == 1 and n % 2 == 0 and n > 1 and torch.get_num_threads() > 1
        b, m = (2, n // 2) if split else (c, n)

        def points(x):   # (..., N) -> (b or 1, ..., m): the fetched values' point layout
            return x.view(*x.shape[:-1], 2, m).movedim(-2, 0) if split else x[None]

        fetched = {}          # block -> values (b, kz, ky·kx, m)
        for mosaic in dict.fromkeys(bk[0] for bl in blocks.values() for bk in bl):
            mine = [bk for bl in blocks.values() for bk in bl if bk[0] is mosaic]
            counts = [by[0].shape[0] * bx[0].shape[0] for _, bx, by in mine]
            offx, offy = mosaic.corners(col, row)                                     # (N,)
            # planar grid (2, fetches, N), read by grid_sample through a strided view
            grid = torch.empty(2, sum(counts), n, dtype=dt, device=dev)
            start = 0
            for (_, (px, _), (py, _)), k in zip(mine, counts):
                kx, ky = px.shape[0], py.shape[0]
                g = grid[:, start:start + k].view(2, ky, kx, n)
                torch.add(px[None].expand(ky, kx, n), offx, out=g[0])
                torch.add(py[:, None].expand(ky, kx, n), offy, out=g[1])
                start += k
            if split:
                image, view = mosaic.image.expand(2, -1, -1, -1), grid.view(2, -1, 2, m).permute(2, 1, 3, 0)
            else:
                image, view = mosaic.image, grid.permute(1, 2, 0)[None].expand(c, -1, -1, -1)
            vals = F.grid_sample(image, view, mode="bilinear", padding_mode="border",
                                 align_corners=True)                                 # (b, kz, fetches, m)
            start = 0
            for bk, k in zip(mine, counts):
                fetched[id(bk)] = vals[:, :, start:start + k]
                start += k
        # weighted sums fetch by fetch and tap by tap (multiply-adds into one buffer: no (b, kz,
        # fetches, m) temporaries)
        per_key = {}
        for key, bl in blocks.items():
            acc = None
            for bk in bl:
                (_, (_, wx), (_, wy)) = bk
                wyx = points((wy[:, None] * wx[None]).view(-1, n))[:, :, None]          # (b|1, ky·kx, 1, m)
                vals = fetched[id(bk)]                                                  # (b, kz, ky·kx, m)
                for f in range(vals.shape[2]):
                    if acc is None:
                        acc = vals[:, :, f] * wyx[:, f]
                    else:
                        acc.addcmul_(vals[:, :, f], wyx[:, f])                          # (b, kz, m)
            per_key[key] = acc
        out = torch.empty(len(orders), c, n, dtype=dt, device=dev)
        wz = {}
        for i, o in enumerate(orders):
            if o[2] not in wz:
                wz[o[2]] = [points(w[2]) for w in columns[o[2]]]                       # kz x (b|1, m)
            acc, res = per_key[o[:2]], out[i].view(b, m)
            torch.mul(acc[:, 0], wz[o[2]][0], out=res)
            for k in range(1, kz):
                res.addcmul_(acc[:, k], wz[o[2]][k])
        return out
