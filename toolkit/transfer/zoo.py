"""The transfer-function zoo (slides 13, 27-32): curvature, fuzzy (material mixture), region of
interest, and lit-sphere style TFs."""
from __future__ import annotations

import math

import torch
import torch.nn.functional as F

from .functions import _check_unit_distance, TransferFunction, TransferFunction1D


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
