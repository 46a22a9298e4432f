"""Transfer functions: sample fields -> colour and opacity.

Every transfer function declares the fields it ``needs`` ("value", "gradient_magnitude",
"labels", ...), so the plan computes exactly those. ``classify`` is the exact evaluation (any dtype,
used by the reference method and pre-classification); 1-D functions also give a lookup table for the
fast paths. Opacities are per ``opacity_unit_distance`` world units (None: the volume's smallest
spacing) and are corrected for the actual step with :func:`correct_opacity`.
"""
from __future__ import annotations

import math
from typing import Mapping, Sequence

import torch
import torch.nn.functional as F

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
        lo, hi = tf.domain
        hi = hi if hi > lo else lo + 1.0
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

    def lookup(self, value: torch.Tensor) -> torch.Tensor:
        """Values ``(...)`` -> ``(4, ...)``: r, g, b, ``log_scale·ln(1 - α)``."""
        i = torch.addcmul(self._c, value, self._k).clamp_(0, self.bins - 1).to(torch.int32)
        return self.table.index_select(1, i.reshape(-1)).reshape(4, *value.shape)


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
    value = float(value)
    if not math.isfinite(value) or value <= 0:
        raise ValueError(f"opacity_unit_distance must be positive, got {value}")
    return value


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
            lo, hi = self.domain
            if hi <= lo:
                hi = lo + 1.0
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
        size = max(items) + 1
        table = torch.tensor([self.default] * size, dtype=torch.float64)
        for k, v in items.items():
            table[k] = torch.tensor(v, dtype=torch.float64)
        self.table = table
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
        table = self.table.to(dtype=dtype, device=lab.device)
        inside = (lab >= 0) & (lab < table.shape[0])
        out = table[lab.clamp(0, table.shape[0] - 1)]
        return torch.where(inside[..., None], out, torch.tensor(self.default, dtype=dtype, device=lab.device))

    def __repr__(self) -> str:
        return f"LabelTransferFunction({len(self.colors)} labels)"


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
    lo, hi = tf.domain
    if hi <= lo:
        hi = lo + 1.0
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


# -- the transfer-function zoo (slides 13, 27-32) --------------------------------------------------
class CurvatureTransferFunction(TransferFunction):
    """Colour by surface shape from the principal curvatures (Kindlmann et al. 2003; slides 31–32).

    Opacity comes from ``base`` (a 1-D TF over the value); colour from the shape index
    ``S = (2/π)·atan((κ1 + κ2)/(κ1 - κ2))`` through ``colormap`` (-1 valley/cup, 0 saddle, +1
    ridge/cap; where the value decreases outward a blob is a cap). ``emphasis`` > 0 scales opacity
    by curvedness ``sqrt((κ1² + κ2²)/2) / scale`` (clamped to 1), so flat regions fade.
    Needs the Hessian: the plan runs the "hessian" stage only for this TF.
    """

    needs = frozenset({"value", "curvature"})

    def __init__(self, base: TransferFunction1D, *, colormap: str = "coolwarm", scale: float = 1.0,
                 emphasis: float = 0.0):
        if not isinstance(base, TransferFunction1D):
            raise ValueError("base must be a TransferFunction1D (the opacity over the value)")
        if not scale > 0:
            raise ValueError(f"scale must be positive, got {scale}")
        self.base, self.colormap, self.scale, self.emphasis = base, colormap, float(scale), float(emphasis)
        self.opacity_unit_distance = base.opacity_unit_distance
        self._cmap = TransferFunction1D.from_colormap(colormap, [(-1.0, 1.0), (1.0, 1.0)], range=(-1.0, 1.0))

    @property
    def key(self):
        return ("curvature_tf", self.base.key, self.colormap, self.scale, self.emphasis)

    @staticmethod
    def shape_index(k1: torch.Tensor, k2: torch.Tensor) -> torch.Tensor:
        return (2 / math.pi) * torch.atan2(k1 + k2, (k1 - k2).clamp_min(1e-12))

    def classify(self, value, *, curvature=None, **fields):
        if curvature is None:
            raise ValueError("CurvatureTransferFunction needs curvature=(k1, k2)")
        k1, k2 = curvature
        rgba = self.base.classify(value)
        rgb = self._cmap.classify(self.shape_index(k1, k2).to(value.dtype))[..., :3]
        alpha = rgba[..., 3]
        if self.emphasis > 0:
            curvedness = torch.sqrt((k1 * k1 + k2 * k2) / 2).to(value.dtype) / self.scale
            alpha = alpha * (curvedness.clamp(0, 1) ** self.emphasis)
        return torch.cat([rgb, alpha[..., None]], -1)


class FuzzyTransferFunction(TransferFunction):
    """Materials as basis functions over the value; a sample mixes at most two (slide 29).

    Each material ``(centre, width, (r, g, b, a))`` has a tent membership ``max(0, 1 - |v - c|/w)``.
    The two materials with the largest memberships ``m1 ≥ m2`` are kept; the sample's opacity is
    ``m1·a1 + m2·a2`` (clamped to 1) and its colour the opacity-weighted mean of their colours. One
    material is exactly the 1-D TF through ``(c - w, 0), (c, a), (c + w, 0)``.
    """

    needs = frozenset({"value"})

    def __init__(self, materials, *, opacity_unit_distance: float | None = None):
        mats = [(float(c), float(w), tuple(map(float, rgba))) for c, w, rgba in materials]
        if not mats:
            raise ValueError("materials must hold at least one (centre, width, (r, g, b, a))")
        for c, w, rgba in mats:
            if not w > 0 or len(rgba) != 4 or not all(0 <= x <= 1 for x in rgba):
                raise ValueError(f"material ({c}, {w}, {rgba}) needs width > 0 and RGBA in [0, 1]")
        self.materials = mats
        self.opacity_unit_distance = _check_unit_distance(opacity_unit_distance)

    @property
    def key(self):
        return ("fuzzy_tf", tuple(self.materials), self.opacity_unit_distance)

    def classify(self, value, **fields):
        centres = torch.tensor([m[0] for m in self.materials], dtype=value.dtype, device=value.device)
        widths = torch.tensor([m[1] for m in self.materials], dtype=value.dtype, device=value.device)
        rgba = torch.tensor([m[2] for m in self.materials], dtype=value.dtype, device=value.device)
        member = (1 - (value[..., None] - centres).abs() / widths).clamp_min(0)   # (..., M)
        k = min(2, len(self.materials))
        m, i = member.topk(k, dim=-1)
        a = m * rgba[i][..., 3]
        alpha = a.sum(-1).clamp(0, 1)
        total = a.sum(-1, keepdim=True)
        positive = total > 0
        colour = (a[..., None] * rgba[i][..., :3]).sum(-2) / torch.where(positive, total, torch.ones_like(total))
        colour = torch.where(positive, colour, rgba[i[..., 0]][..., :3])
        return torch.cat([colour, alpha[..., None]], -1)

    def max_opacity_in_range(self, lo, hi):
        out = torch.zeros_like(lo)
        for c, w, (_, _, _, a) in self.materials:
            overlaps = (hi > c - w) & (lo < c + w)
            out = torch.where(overlaps, torch.maximum(out, torch.full_like(lo, min(1.0, 2 * a))), out)
        return out


class RegionOfInterest(TransferFunction):
    """Position as a TF input (slide 27): ``transfer`` inside a region, faded to ``outside``·α out of it.

    The region is a world box ``box=(lo, hi)``, a sphere ``sphere=(centre, radius)`` or a set of
    ``labels`` of the volume's segmentation; ``falloff`` (world units) smooths a box/sphere edge.
    """

    def __init__(self, transfer: TransferFunction, *, box=None, sphere=None, labels=None,
                 outside: float = 0.0, falloff: float = 0.0):
        if sum(x is not None for x in (box, sphere, labels)) != 1:
            raise ValueError("give exactly one region: box=(lo, hi), sphere=(centre, radius) or labels={...}")
        if not 0 <= outside <= 1:
            raise ValueError(f"outside must lie in [0, 1], got {outside}")
        self.transfer, self.outside, self.falloff = transfer, float(outside), float(falloff)
        self.box = None if box is None else (tuple(map(float, box[0])), tuple(map(float, box[1])))
        self.sphere = None if sphere is None else (tuple(map(float, sphere[0])), float(sphere[1]))
        self.labels = None if labels is None else frozenset(int(x) for x in labels)
        self.needs = frozenset(transfer.needs | ({"labels"} if labels is not None else {"position"}))
        self.opacity_unit_distance = transfer.opacity_unit_distance

    @property
    def key(self):
        return ("roi", self.transfer.key, self.box, self.sphere, self.labels, self.outside, self.falloff)

    def weight(self, position=None, labels=None) -> torch.Tensor:
        """1 inside the region, ``outside`` beyond it (with a linear ``falloff``).

        ``labels (...)`` (for a label region) or world ``position (..., 3)`` -> weights ``(...)`` on
        the input's device, in its floating dtype (float64 for integer labels)."""
        if self.labels is not None:
            if labels is None:
                raise ValueError("this RegionOfInterest selects labels: it needs labels=")
            dtype = labels.dtype if labels.is_floating_point() else torch.float64
            lab = labels.round().long() if labels.is_floating_point() else labels
            inside = torch.zeros_like(lab, dtype=torch.bool)
            for x in self.labels:
                inside |= lab == x
            w = inside.to(dtype)
        else:
            if position is None:
                raise ValueError("this RegionOfInterest is a box or sphere in world space: it needs position=")
            p = position if position.is_floating_point() else position.to(torch.float64)
            # the region's constants follow the points' device and dtype (no CPU tensors mixed in)
            const = lambda v: torch.tensor(v, dtype=p.dtype, device=p.device)  # noqa: E731
            if self.box is not None:
                dist = torch.maximum(const(self.box[0]) - p, p - const(self.box[1])).clamp_min(0)
                dist = torch.linalg.vector_norm(dist, dim=-1)
            else:
                dist = (torch.linalg.vector_norm(p - const(self.sphere[0]), dim=-1) - self.sphere[1]).clamp_min(0)
            w = (1 - dist / self.falloff).clamp(0, 1) if self.falloff > 0 else (dist <= 0).to(p.dtype)
        return self.outside + (1 - self.outside) * w

    def classify(self, value, *, position=None, labels=None, **fields):
        rgba = self.transfer.classify(value, labels=labels, **fields)
        w = self.weight(position, labels).to(rgba.dtype)
        return torch.cat([rgba[..., :3], rgba[..., 3:] * w[..., None]], -1)

    def max_opacity_in_range(self, lo, hi):
        return self.transfer.max_opacity_in_range(lo, hi)


def matcap(style: str, size: int = 65) -> torch.Tensor:
    """A procedural lit-sphere image ``(size, size, 3)`` (row 0 at the top, normal x right, y up):
    "toon" (two bands and a rim), "metal" (sharp highlight over dark), "chalk" (soft, flat) or
    "contour" (white with a dark silhouette rim)."""
    y, x = torch.meshgrid(torch.linspace(1, -1, size, dtype=torch.float64),
                          torch.linspace(-1, 1, size, dtype=torch.float64), indexing="ij")
    z = (1 - x * x - y * y).clamp_min(0).sqrt()
    light = torch.tensor([-0.4, 0.5, 0.77], dtype=torch.float64)
    light = light / light.norm()
    lam = (x * light[0] + y * light[1] + z * light[2]).clamp_min(0)
    if style == "toon":
        g = torch.where(lam > 0.6, 1.0, torch.where(lam > 0.25, 0.6, 0.3)) * (z > 0.25) + 0.1 * (z <= 0.25)
        rgb = torch.stack([g * 0.95, g * 0.6, g * 0.3], -1)
    elif style == "metal":
        spec = lam ** 40
        base = 0.15 + 0.5 * lam ** 2
        rgb = torch.stack([base + spec, base + spec, base * 1.1 + spec], -1)
    elif style == "chalk":
        g = 0.55 + 0.35 * lam
        rgb = torch.stack([g, g * 0.97, g * 0.9], -1)
    elif style == "contour":
        g = torch.where(z < 0.35, 0.05, 0.95)
        rgb = torch.stack([g, g, g], -1)
    else:
        raise ValueError(f"style must be toon, metal, chalk or contour (or an image); got {style!r}")
    return rgb.clamp(0, 1).to(torch.float32)


class StyleTransferFunction(TransferFunction):
    """Lit-sphere (matcap) styles per region (Bruckner & Gröller 2007; slide 13).

    Opacity from ``opacity`` (a 1-D TF over the value); colour looked up in a lit-sphere image by
    the eye-space normal ``(n·right, n·up)`` (the normal turned toward the viewer). ``styles`` maps
    labels to styles (needs ``volume.labels``) or ``ranges`` lists ``(lo, hi, style)`` over the value;
    a style is a name for :func:`matcap` or an ``(H, W, 3)`` image. ``default`` styles the rest.
    """

    def __init__(self, opacity: TransferFunction1D, *, styles=None, ranges=None, default="chalk"):
        if (styles is None) == (ranges is None):
            raise ValueError("give exactly one of styles={label: style} or ranges=[(lo, hi, style), ...]")
        self.opacity = opacity
        self.styles = None if styles is None else {int(k): v for k, v in styles.items()}
        self.ranges = None if ranges is None else [(float(lo), float(hi), s) for lo, hi, s in ranges]
        self.default = default
        self.needs = frozenset({"value", "normal_eye"} | ({"labels"} if styles is not None else set()))
        self.opacity_unit_distance = opacity.opacity_unit_distance
        self._images = {}

    def image(self, style) -> torch.Tensor:
        if isinstance(style, str):
            if style not in self._images:
                self._images[style] = matcap(style)
            return self._images[style]
        img = torch.as_tensor(style, dtype=torch.float32)
        if img.dim() != 3 or img.shape[-1] != 3:
            raise ValueError("a style image must be (H, W, 3)")
        return img

    @property
    def key(self):
        def k(s):
            return s if isinstance(s, str) else ("image", id(s))
        return ("style_tf", self.opacity.key, None if self.styles is None else tuple(sorted(
            (a, k(b)) for a, b in self.styles.items())), None if self.ranges is None else tuple(
            (a, b, k(c)) for a, b, c in self.ranges), k(self.default))

    @staticmethod
    def lookup_image(img: torch.Tensor, normal_eye: torch.Tensor) -> torch.Tensor:
        """Colours ``(..., 3)`` of a lit-sphere image at eye-space normals ``(..., 3)`` (x right, y up)."""
        g = normal_eye[..., :2].to(torch.float32).reshape(1, 1, -1, 2).clone()
        g[..., 1] = -g[..., 1]  # image rows run downward
        img = img.to(device=normal_eye.device)  # the style image follows the normals' device
        out = F.grid_sample(img.permute(2, 0, 1)[None], g, mode="bilinear", padding_mode="border",
                            align_corners=True)
        return out[0, :, 0].T.reshape(*normal_eye.shape[:-1], 3)

    def classify(self, value, *, normal_eye=None, labels=None, **fields):
        if normal_eye is None:
            raise ValueError("StyleTransferFunction needs normal_eye")
        alpha = self.opacity.classify(value)[..., 3]
        rgb = self.lookup_image(self.image(self.default), normal_eye).to(value.dtype)
        regions = (self.styles or {}).items() if self.styles is not None else \
            [((lo, hi), s) for lo, hi, s in self.ranges]
        for sel, style in regions:
            if self.styles is not None:
                lab = labels.round().long() if labels.is_floating_point() else labels
                mask = lab == sel
            else:
                mask = (value >= sel[0]) & (value < sel[1])
            if bool(mask.any()):
                rgb = torch.where(mask[..., None], self.lookup_image(self.image(style), normal_eye).to(value.dtype), rgb)
        return torch.cat([rgb, alpha[..., None]], -1)

    def max_opacity_in_range(self, lo, hi):
        return self.opacity.max_opacity_in_range(lo, hi)
