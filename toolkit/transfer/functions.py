"""The basic transfer functions: the base class, piecewise-linear 1-D (value), Levoy's 2-D (value x
gradient magnitude) and per-label TFs."""
from __future__ import annotations

import math
from typing import Mapping, Sequence

import torch
import torch.nn.functional as F

from .._validate import as_world_length
from .opacity import log_transmittance


class TransferFunction:
    """Base class. Subclasses set ``needs`` and implement :meth:`classify`."""

    needs: frozenset = frozenset({"value"})
    opacity_unit_distance: float | None = None

    def classify(self, value: torch.Tensor, **fields: torch.Tensor) -> torch.Tensor:
        """Fields of shape ``(...)`` -> RGBA ``(..., 4)`` in [0, 1] (opacity per unit distance)."""
        raise NotImplementedError

    @property
    def key(self) -> tuple:
        """A hashable description: caches of classified volumes are keyed by it."""
        raise NotImplementedError

    def unit_distance(self, volume) -> float:
        return self.opacity_unit_distance if self.opacity_unit_distance else volume.min_spacing

    @property
    def is_1d(self) -> bool:
        return self.needs == frozenset({"value"})

    def max_opacity_in_range(self, lo: torch.Tensor, hi: torch.Tensor) -> torch.Tensor:
        """Upper bound of the opacity over value intervals ``[lo, hi]`` (each ``(N,)``); used by
        empty-space skipping. The default, 1, never declares anything empty."""
        return torch.ones_like(lo)


def _check_unit_distance(value) -> float | None:
    if value is None:
        return None
    return as_world_length(value, "opacity_unit_distance")


class TransferFunction1D(TransferFunction):
    """Piecewise-linear colour and opacity over the scalar value.

    Args:
        points: ``[(value, r, g, b, a), ...]`` with strictly increasing values and colour/opacity in
            [0, 1] (or an ``(n, 5)`` tensor, kept on its device). Values below the first point take
            the first point's RGBA, above the last the last's (clamped, as VTK does). Evaluations
            follow their input's device and dtype whatever the points' device.
        opacity_unit_distance: world distance the opacities are given for (None: smallest spacing).
    """

    needs = frozenset({"value"})
    lut_size = 4096

    def __init__(self, points: Sequence[Sequence[float]], *, opacity_unit_distance: float | None = None):
        if isinstance(points, torch.Tensor):  # a tensor of points stays on its device (in float64)
            pts = points.detach().to(torch.float64)
        else:
            pts = torch.as_tensor([list(map(float, p)) for p in points], dtype=torch.float64) \
                if len(points) else torch.zeros(0, 5, dtype=torch.float64)
        if pts.dim() != 2 or pts.shape[1] != 5:
            raise ValueError("points must be a list of (value, r, g, b, a) tuples")
        if pts.shape[0] < 1:
            raise ValueError("points must hold at least one (value, r, g, b, a) point")
        if not torch.isfinite(pts).all():
            raise ValueError("points must be finite")
        if pts.shape[0] > 1 and not bool((pts[1:, 0] > pts[:-1, 0]).all()):
            raise ValueError("points must be sorted by strictly increasing value")
        if bool((pts[:, 1:] < 0).any() or (pts[:, 1:] > 1).any()):
            raise ValueError("points' r, g, b, a must lie in [0, 1]")
        self.points = pts
        self.opacity_unit_distance = _check_unit_distance(opacity_unit_distance)
        self._luts: dict = {}

    @classmethod
    def from_colormap(cls, name: str, opacity: Sequence[Sequence[float]], *, range=None,
                      samples: int = 32, opacity_unit_distance: float | None = None):
        """Colours from the matplotlib colormap ``name`` over ``range`` (default: the opacity points'
        span), opacity piecewise linear through ``opacity = [(value, a), ...]``."""
        import matplotlib

        try:
            cmap = matplotlib.colormaps[name]
        except KeyError:
            raise ValueError(f"unknown colormap {name!r}") from None
        op = torch.as_tensor([list(map(float, p)) for p in opacity], dtype=torch.float64)
        if op.dim() != 2 or op.shape[1] != 2 or op.shape[0] < 1:
            raise ValueError("opacity must be a list of (value, alpha) pairs")
        if op.shape[0] > 1 and not bool((op[1:, 0] > op[:-1, 0]).all()):
            raise ValueError("opacity points must be sorted by strictly increasing value")
        lo, hi = (float(op[0, 0]), float(op[-1, 0])) if range is None else map(float, range)
        if not hi > lo:
            hi = lo + 1.0
        xs = torch.unique(torch.cat([torch.linspace(lo, hi, samples, dtype=torch.float64), op[:, 0]]))
        rgb = torch.as_tensor(cmap(((xs - lo) / (hi - lo)).clamp(0, 1).numpy())[:, :3], dtype=torch.float64)
        a = _interp(xs, op[:, 0], op[:, 1:2])[:, 0]
        return cls(torch.cat([xs[:, None], rgb, a[:, None]], 1).tolist(),
                   opacity_unit_distance=opacity_unit_distance)

    @property
    def key(self) -> tuple:
        return ("tf1d", tuple(map(tuple, self.points.tolist())), self.opacity_unit_distance)

    @property
    def domain(self) -> tuple[float, float]:
        return float(self.points[0, 0]), float(self.points[-1, 0])

    @property
    def table_domain(self) -> tuple[float, float]:
        """The value range the lookup tables span (:class:`ValueTable`, :meth:`lut`, the
        pre-integration table): :attr:`domain`, widened where it collapses (one point, or ends
        float arithmetic cannot tell apart: ``lo + 1.0 == lo`` near 1e20) to a width well above the
        float32 resolution of its ends, so table scale factors stay finite and nonzero. Over a
        collapsed domain the TF is constant (or a step no table resolves), so nothing is lost."""
        lo, hi = self.domain
        width = max(abs(lo), abs(hi)) * 2.0 ** -16
        if not hi - lo > width:
            hi = lo + max(width, 1.0)
        return lo, hi

    def classify(self, value: torch.Tensor, **fields) -> torch.Tensor:
        pts = self.points.to(dtype=value.dtype if value.is_floating_point() else torch.float64,
                             device=value.device)
        return _interp(value, pts[:, 0], pts[:, 1:])

    def lut(self, dtype=torch.float32, device=None, log_scale: float = 1.0) -> tuple[torch.Tensor, float, float]:
        """``(table (1, 4, 2, L), lo, hi)``: RGB and ``log_scale·ln(1 - α)`` at ``L`` values evenly
        over the domain, laid out for 2-D :func:`torch.nn.functional.grid_sample` (two identical
        rows, so any row coordinate in [-1, 1] reads the same values)."""
        key = (dtype, device, float(log_scale))
        if key not in self._luts:
            lo, hi = self.table_domain
            # built in float64 on the target device (classify moves the nodes there)
            xs = torch.linspace(lo, hi, self.lut_size, dtype=torch.float64, device=device)
            rgba = self.classify(xs)
            table = torch.cat([rgba[:, :3], log_scale * log_transmittance(rgba[:, 3:])], 1)
            table = table.T.reshape(1, 4, 1, -1).expand(1, 4, 2, -1)
            self._luts[key] = (table.to(dtype=dtype, device=device).contiguous(), lo, hi)
        return self._luts[key]

    def lookup(self, value: torch.Tensor, log_scale: float = 1.0) -> torch.Tensor:
        """Fast table lookup: values ``(N,)`` -> ``(4, N)`` rows r, g, b, ``log_scale·ln(1 - α)``.

        One 2-D ``grid_sample`` (vectorized and threaded); the grid is the normalized value expanded
        to both coordinates, so it costs a single elementwise op."""
        table, lo, hi = self.lut(value.dtype, value.device, log_scale)
        k = 2.0 / (hi - lo)
        x = torch.addcmul(torch.tensor(-1.0 - lo * k, dtype=value.dtype, device=value.device),
                          value.reshape(-1), torch.tensor(k, dtype=value.dtype, device=value.device))
        grid = x.reshape(1, 1, -1, 1).expand(1, 1, x.numel(), 2)
        out = F.grid_sample(table, grid, mode="bilinear", padding_mode="border", align_corners=True)
        return out.reshape(4, -1)

    def max_opacity_in_range(self, lo: torch.Tensor, hi: torch.Tensor) -> torch.Tensor:
        pts = self.points.to(dtype=lo.dtype, device=lo.device)  # the nodes follow the query's device
        a = pts[:, 4]
        inside = (pts[None, :, 0] >= lo[:, None]) & (pts[None, :, 0] <= hi[:, None])
        at_nodes = torch.where(inside, a[None, :], torch.zeros_like(a)[None, :]).amax(1)
        ends = torch.maximum(self.classify(lo)[..., 3], self.classify(hi)[..., 3])
        return torch.maximum(at_nodes, ends)

    def __repr__(self) -> str:
        return f"TransferFunction1D({len(self.points)} points over {self.domain})"


def _interp(x: torch.Tensor, xs: torch.Tensor, ys: torch.Tensor) -> torch.Tensor:
    """Piecewise-linear interpolation, clamped at the ends. ``x (...)``, ``xs (n,)``, ``ys (n, C)``
    -> ``(..., C)``."""
    if xs.numel() == 1:
        return ys[0].to(dtype=x.dtype, device=x.device).expand(*x.shape, ys.shape[1]).clone()
    xs = xs.to(dtype=x.dtype, device=x.device)
    ys = ys.to(dtype=x.dtype, device=x.device)
    i = torch.searchsorted(xs.contiguous(), x.contiguous(), right=True).clamp(1, xs.numel() - 1)
    x0, x1 = xs[i - 1], xs[i]
    t = ((x - x0) / (x1 - x0)).clamp(0.0, 1.0)[..., None]
    return ys[i - 1] + t * (ys[i] - ys[i - 1])


class TransferFunction2D(TransferFunction):
    """Levoy's (1988) iso-value contour opacity over (value, gradient magnitude).

    For each iso-value ``f_v`` with opacity ``a_v``: ``α = a_v (1 - |f_v - f| / (width·|∇f|))``
    where that is positive (``|f_v - f| / |∇f|`` approximates the world distance to the iso-surface,
    so ``width`` is the contour's thickness in world units), ``a_v`` where ``|∇f| = 0`` and ``f =
    f_v``, else 0. Several iso-values combine as ``1 - Π(1 - α_v)``; colour runs piecewise linearly
    between the iso-values' colours. With ``gradient_scale`` the opacity is further modulated by
    ``min(1, |∇f| / gradient_scale)`` (Levoy's surface enhancement: strong gradients show, flat
    regions fade).

    Args:
        isovalues: ``[(value, r, g, b, a), ...]`` sorted by value.
        width: contour thickness in world units (> 0).
        gradient_scale: None (no modulation) or the gradient magnitude of full opacity (> 0).
    """

    needs = frozenset({"value", "gradient_magnitude"})

    def __init__(self, isovalues: Sequence[Sequence[float]], *, width: float = 1.0,
                 gradient_scale: float | None = None, opacity_unit_distance: float | None = None):
        self.colours = TransferFunction1D(isovalues)
        self.width = float(width)
        if not (self.width > 0 and math.isfinite(self.width)):
            raise ValueError(f"width must be positive, got {width}")
        if gradient_scale is not None and not (float(gradient_scale) > 0):
            raise ValueError(f"gradient_scale must be positive or None, got {gradient_scale}")
        self.gradient_scale = None if gradient_scale is None else float(gradient_scale)
        self.opacity_unit_distance = _check_unit_distance(opacity_unit_distance)

    @property
    def key(self) -> tuple:
        return ("tf2d", self.colours.key, self.width, self.gradient_scale, self.opacity_unit_distance)

    def classify(self, value: torch.Tensor, *, gradient_magnitude: torch.Tensor | None = None,
                 **fields) -> torch.Tensor:
        if gradient_magnitude is None:
            raise ValueError("TransferFunction2D needs gradient_magnitude")
        g = gradient_magnitude.to(value.dtype)
        rgb = self.colours.classify(value)[..., :3]
        transmit = torch.ones_like(value)
        for fv, av in self.colours.points[:, [0, 4]].tolist():
            dist = (value - fv).abs()
            flat = g <= 1e-12
            a = av * (1 - dist / (self.width * torch.where(flat, torch.ones_like(g), g)))
            a = torch.where(flat, torch.where(dist <= 1e-12, torch.full_like(g, av), torch.zeros_like(g)),
                            a.clamp_min(0))
            transmit = transmit * (1 - a)
        alpha = 1 - transmit
        if self.gradient_scale is not None:
            alpha = alpha * (g / self.gradient_scale).clamp(0, 1)
        return torch.cat([rgb, alpha[..., None]], dim=-1)

    def __repr__(self) -> str:
        return f"TransferFunction2D({len(self.colours.points)} iso-values, width={self.width})"


class LabelTransferFunction(TransferFunction):
    """Colour and opacity per label of the volume's segmentation (``volume.labels``).

    Args:
        colors: ``{label: (r, g, b, a)}``; labels not listed take ``default``.
        default: RGBA of unlisted labels (transparent by default).
    """

    needs = frozenset({"labels"})

    def __init__(self, colors: Mapping[int, Sequence[float]], *, default=(0.0, 0.0, 0.0, 0.0),
                 opacity_unit_distance: float | None = None):
        if not colors:
            raise ValueError("colors must map at least one label to (r, g, b, a)")
        items = {int(k): tuple(map(float, v)) for k, v in colors.items()}
        for k, v in list(items.items()) + [("default", tuple(map(float, default)))]:
            if len(v) != 4 or not all(0 <= c <= 1 for c in v):
                raise ValueError(f"colors[{k}] must be (r, g, b, a) in [0, 1], got {v}")
        if min(items) < 0:
            raise ValueError("labels must be non-negative integers")
        self.colors = items
        self.default = tuple(map(float, default))
        # a sparse map: the listed ids sorted, their RGBA, and the default as the last row (a dense
        # table indexed by id would hold max(id) + 1 rows: 600 MB for an id of 10^7)
        ids = sorted(items)
        self.ids = torch.tensor(ids, dtype=torch.int64)                                  # (n,)
        self.rgba = torch.tensor([items[k] for k in ids] + [self.default], dtype=torch.float64)  # (n + 1, 4)
        self.opacity_unit_distance = _check_unit_distance(opacity_unit_distance)

    @property
    def key(self) -> tuple:
        return ("label_tf", tuple(sorted(self.colors.items())), self.default, self.opacity_unit_distance)

    def classify(self, value: torch.Tensor | None = None, *, labels: torch.Tensor | None = None,
                 **fields) -> torch.Tensor:
        if labels is None:
            raise ValueError("LabelTransferFunction needs labels")
        lab = labels.round().to(torch.int64) if labels.is_floating_point() else labels.to(torch.int64)
        dtype = value.dtype if value is not None and value.is_floating_point() else torch.float64
        ids = self.ids.to(lab.device)
        n = ids.numel()
        # the row of each label: its position among the sorted ids where it is listed, else the default's
        pos = torch.searchsorted(ids, lab.contiguous()).clamp_(max=n - 1)
        row = torch.where(ids[pos] == lab, pos, torch.full_like(pos, n))
        return self.rgba.to(dtype=dtype, device=lab.device)[row]

    def __repr__(self) -> str:
        return f"LabelTransferFunction({len(self.colors)} labels)"
