"""The catalogue of named scenes: analytic volumes (with their exact fields) and real data.

``names()`` lists them; ``load(name, size=..., width=..., height=..., **changes)`` builds the scene
(``changes`` go to :meth:`Scene.replace`, e.g. ``compositing="mip"``). Analytic scenes live on the
cube [-1, 1]³ sampled with ``size`` points per axis and carry the analytic ``field`` that the
reference method samples exactly. ``from_volume(volume_or_path, ...)`` builds a scene for your own
volume with a transfer function chosen from its histogram; ``parse_tf(spec, volume)`` reads the
``--tf`` specs of the command line (a colormap with an opacity ramp, or a JSON file of points).
"""
from __future__ import annotations

import functools
import json
import math
import os
import re
from pathlib import Path
from typing import Callable

import torch

from .camera import Camera
from .compositing import MIP, Average, MinIP, TwoLevel, as_compositing
from .scene import Scene
from .shading import BlinnPhong
from .transfer import (CurvatureTransferFunction, FuzzyTransferFunction, LabelTransferFunction,
                       StyleTransferFunction, TransferFunction1D)
from .volume import Volume

_CATALOGUE: dict[str, Callable] = {}


def register(name: str):
    def deco(fn):
        _CATALOGUE[name] = fn
        return fn
    return deco


def names(*, hard: bool | None = None) -> list[str]:
    """Names of the registered scenes (``hard=True``: only the ``hard_`` cases, False: none of them)."""
    return [n for n in _CATALOGUE if hard is None or n.startswith("hard_") == hard]


def describe(name: str) -> str:
    """One line about the scene ``name``: the first sentence of its builder's docstring."""
    if name not in _CATALOGUE:
        raise ValueError(f"unknown scene {name!r}; available scenes: {', '.join(names())}")
    doc = " ".join((_CATALOGUE[name].__doc__ or "").split())
    doc = re.sub(r":\w+:`([^`]*)`", r"\1", doc).replace("``", "")
    first = re.split(r"(?<!\bal)\.\s+(?=[A-Z(])", doc, maxsplit=1)[0] if doc else ""
    first = first.rstrip(".")
    if len(first) > 100:  # keep the catalogue listing to one line a scene: the first clause
        first = re.split(r":\s|;\s", first, maxsplit=1)[0]
    if len(first) > 100:
        first = first[:99].rsplit(" ", 1)[0] + "…"
    return (first[:1].upper() + first[1:]) or name


def load(name: str, *, size: int | None = None, width: int = 128, height: int | None = None,
         azimuth: float = 30.0, elevation: float = 20.0, fov: float | None = None, **changes) -> Scene:
    """Build the scene ``name``; ``size`` is the volume's samples per axis (scene default if None)."""
    if name not in _CATALOGUE:
        raise ValueError(f"unknown scene {name!r}; available scenes: {', '.join(names())}")
    if size is not None and (int(size) < 1):
        raise ValueError(f"size must be a positive integer, got {size}")
    height = width if height is None else height
    volume, transfer, extra = _CATALOGUE[name](size)
    extra = dict(extra)
    camera = extra.pop("_camera", None) or Camera.orbit(volume, azimuth, elevation, width=width, height=height,
                                                         fov=fov)
    scene = Scene(volume=volume, transfer=transfer, camera=camera, name=name, **extra)
    if not changes:
        return scene
    if "compositing" in changes and "transfer" not in changes:
        op = as_compositing(changes["compositing"])
        if op.name != scene.compositing.name and _is_profile(op) and isinstance(transfer, TransferFunction1D):
            # the scene's TF holds opacities per unit distance for alpha compositing (often a few
            # percent): as the final opacity of a ray's maximum it would leave the image nearly black
            changes = dict(changes, transfer=profile_tf(transfer, volume, op))
    return scene.replace(**changes)


def _is_profile(op) -> bool:
    return isinstance(op, (MIP, MinIP, Average))


def profile_tf(transfer: TransferFunction1D, volume: Volume, compositing="mip", *,
               samples: int = 32) -> TransferFunction1D:
    """A TF for the ray-profile operators (mip / minip / average) from an alpha-compositing TF.

    Those operators map one value per ray (its max, min or mean) through the TF as the pixel's final
    opacity, so a TF made for alpha compositing (small opacities per unit distance) shows almost
    nothing. This keeps ``transfer``'s colours and replaces its opacity by a linear ramp from 0 where
    ``transfer`` starts to show anything (its last fully transparent point before the first opaque
    one; the volume's minimum if it is opaque from the start) to 1 at the largest value the operator
    can return: the volume's maximum for mip and minip, so what the scene hid stays hidden. For
    average the ramp runs from the minimum to the largest mean along a grid axis (a ray's mean mixes
    in the empty space and stays far below the maximum). Above the ramp the opacity stays 1.
    """
    vmin, hi = volume.value_range
    average = isinstance(as_compositing(compositing), Average)
    if average:
        data = volume.data.detach().to(torch.float64)
        hi = max(float(data.mean(dim=d).max()) for d in range(3))
    pts = transfer.points.detach().cpu()
    shown = (pts[:, 4] > 0).nonzero()
    lo = vmin
    if not average and len(shown) and int(shown[0]) > 0:
        lo = max(vmin, float(pts[int(shown[0]) - 1, 0]))
    if not hi > lo:
        lo = vmin
    if not hi > lo:
        hi = lo + 1.0
    xs = torch.linspace(lo, hi, samples, dtype=torch.float64)
    rgb = transfer.classify(xs)[:, :3].clamp(0, 1)
    ramp = (xs - lo) / (hi - lo)
    pts = torch.cat([xs[:, None], rgb, ramp[:, None]], 1)
    return TransferFunction1D(pts.tolist(), opacity_unit_distance=transfer.opacity_unit_distance)


# -- your own volume --------------------------------------------------------------------------------
DEFAULT_COLORMAP = "viridis"


def _as_volume(volume) -> Volume:
    if isinstance(volume, Volume):
        return volume
    if isinstance(volume, (str, os.PathLike)):
        from .io import load as load_volume

        return load_volume(volume)
    raise ValueError(f"volume must be a toolkit.Volume or a path to a volume file, got {type(volume).__name__}")


def _default_alpha(volume: Volume) -> float:
    """Opacity per unit distance for an auto TF: about ten fully weighted samples along the longest
    axis make a ray opaque, whatever the volume's size (capped at 0.8 for tiny volumes)."""
    return min(0.8, 10.0 / max(volume.shape))


def histogram_ramp(volume: Volume) -> tuple[float, float]:
    """``(lo, hi)``: the value range of the default opacity ramp of :func:`from_volume`.

    The background is taken to be the values at the volume's minimum (air, zero padding: usually
    the most common value); over the remaining voxels the ramp runs from their median to their
    99.5th percentile, so the densest half of the structure shows and the outliers do not set the
    scale. Falls back to the whole range when no such voxels exist (a constant volume).
    """
    data = volume.data.detach().reshape(-1)
    if data.numel() > 2_000_000:  # a strided subset gives the same quantiles to well below a bin
        data = data[:: data.numel() // 1_000_000]
    data = data.to(torch.float64)
    vmin, vmax = float(data.min()), float(data.max())
    if not vmax > vmin:
        return vmin, vmin + 1.0
    fg = data[data > vmin + 1e-6 * (vmax - vmin)]
    if fg.numel() < 2:
        return vmin, vmax
    lo, hi = (float(v) for v in torch.quantile(fg.cpu(), torch.tensor([0.5, 0.995], dtype=torch.float64)))
    if not hi > lo:
        lo, hi = vmin, vmax
    return lo, hi


def _ramp_tf(colormap: str, lo: float, hi: float, alpha: float) -> TransferFunction1D:
    """Colours of ``colormap`` over [lo, hi]; opacity 0 up to ``lo``, rising linearly to ``alpha``
    at ``hi`` and held there."""
    return TransferFunction1D.from_colormap(colormap, [(lo, 0.0), (hi, alpha)], range=(lo, hi))


def default_tf(volume: Volume, colormap: str = DEFAULT_COLORMAP) -> TransferFunction1D:
    """The histogram-based default TF of :func:`from_volume` (see :func:`histogram_ramp`)."""
    lo, hi = histogram_ramp(volume)
    return _ramp_tf(colormap, lo, hi, _default_alpha(volume))


_RAMP = re.compile(r"^\s*([0-9]*\.?[0-9]+(?:[eE][-+]?[0-9]+)?)\s*-\s*([0-9]*\.?[0-9]+(?:[eE][-+]?[0-9]+)?)\s*$")


def parse_tf(spec: str, volume: Volume | None = None) -> TransferFunction1D:
    """A 1-D transfer function from a ``--tf`` spec.

    Forms:
        ``"viridis"``: a matplotlib colormap with the default opacity ramp of :func:`default_tf`
            (from ``volume``'s histogram; over [0, 1] without a volume).
        ``"viridis:0.2-0.8"``: opacity 0 at 20 % of the volume's value range rising to the maximum
            at 80 % (fractions in [0, 1], lo < hi), colours over the same span.
        ``"magma:0.3-1.0:0.6"``: the same with the maximum opacity (0 < a <= 1; default about ten
            samples' worth per longest axis, see :func:`from_volume`).
        ``"tf.json"``: a path to a JSON file holding control points ``[[value, r, g, b, a], ...]``
            (values in the volume's units, increasing; colour and opacity in [0, 1]), or an object
            ``{"points": [...]}``.
    Opacities are per unit distance (the smallest spacing) for alpha compositing.
    Raises:
        ValueError naming ``--tf`` for an unknown colormap, a malformed ramp or a bad file.
    """
    if not isinstance(spec, str) or not spec.strip():
        raise ValueError(f"--tf must be a colormap name (e.g. 'viridis:0.2-0.8') or a JSON file, got {spec!r}")
    spec = spec.strip()
    if spec.lower().endswith(".json") or os.sep in spec or Path(spec).is_file():
        return _tf_from_json(Path(spec).expanduser())
    name, *rest = spec.split(":")
    import matplotlib

    if name not in matplotlib.colormaps:
        raise ValueError(f"--tf {spec!r}: unknown colormap {name!r} (any matplotlib colormap, e.g. viridis, "
                         f"magma, inferno, bone; or a .json file of [value, r, g, b, a] points)")
    if len(rest) > 2:
        raise ValueError(f"--tf {spec!r}: expected NAME[:LO-HI[:ALPHA]], e.g. 'magma:0.3-1.0:0.6'")
    if volume is not None:
        vmin, vmax = volume.value_range
    else:
        vmin, vmax = 0.0, 1.0
    if not vmax > vmin:
        vmax = vmin + 1.0
    alpha = _default_alpha(volume) if volume is not None else 0.5
    if len(rest) == 2:
        try:
            alpha = float(rest[1])
        except ValueError:
            raise ValueError(f"--tf {spec!r}: the maximum opacity must be a number in (0, 1], got {rest[1]!r}") from None
        if not 0 < alpha <= 1:
            raise ValueError(f"--tf {spec!r}: the maximum opacity must lie in (0, 1], got {alpha}")
    if rest:
        m = _RAMP.match(rest[0])
        if m is None:
            raise ValueError(f"--tf {spec!r}: the ramp must be LO-HI fractions of the value range, e.g. 0.2-0.8; "
                             f"got {rest[0]!r}")
        f_lo, f_hi = float(m.group(1)), float(m.group(2))
        if not (0 <= f_lo < f_hi <= 1):
            raise ValueError(f"--tf {spec!r}: the ramp needs 0 <= LO < HI <= 1, got {f_lo}-{f_hi}")
        lo, hi = vmin + f_lo * (vmax - vmin), vmin + f_hi * (vmax - vmin)
    elif volume is not None:
        lo, hi = histogram_ramp(volume)
    else:
        lo, hi = vmin, vmax
    return _ramp_tf(name, lo, hi, alpha)


def _tf_from_json(path: Path) -> TransferFunction1D:
    if not path.is_file():
        raise ValueError(f"--tf: no such file {str(path)!r} (give a colormap name or a JSON file of points)")
    try:
        points = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"--tf {str(path)!r}: not a readable JSON file ({exc})".replace("\n", " ")) from None
    if isinstance(points, dict):
        points = points.get("points")
    if not isinstance(points, list) or not points or not all(
            isinstance(p, list) and len(p) == 5 and all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                                        for v in p) for p in points):
        raise ValueError(f"--tf {str(path)!r}: expected a JSON list of [value, r, g, b, a] points")
    try:
        return TransferFunction1D(points)
    except ValueError as exc:
        raise ValueError(f"--tf {str(path)!r}: {exc}") from None


def from_volume(volume, *, transfer=None, width: int = 256, height: int | None = None, azimuth: float = 30.0,
                elevation: float = 20.0, fov: float | None = None, compositing="alpha", shading=None,
                background=(0.0, 0.0, 0.0)) -> Scene:
    """A scene for your own volume: a :class:`Volume`, or a path read by :func:`toolkit.io.load`.

    ``transfer``: a transfer function, a ``--tf`` spec string (:func:`parse_tf`), or None for the
    histogram default (:func:`default_tf`): the ``viridis`` colours over an opacity ramp from the
    median to the 99.5th percentile of the non-background values (the background: the voxels at the
    volume's minimum), with a maximum opacity of ``min(0.8, 10 / longest axis)`` per unit distance,
    so that a ray through the whole volume is just about opaque. For the profile operators (mip,
    minip, average) the default is a ramp over the whole value range reaching full opacity at the
    maximum (:func:`profile_tf`). The camera orbits the volume (:meth:`Camera.orbit`);
    ``height`` defaults to ``width``.
    """
    vol = _as_volume(volume)
    op = as_compositing(compositing)
    if transfer is None:
        transfer = default_tf(vol)
        if _is_profile(op):
            transfer = profile_tf(transfer, vol, op)
    elif isinstance(transfer, str):
        transfer = parse_tf(transfer, vol)
    height = width if height is None else height
    camera = Camera.orbit(vol, azimuth, elevation, width=width, height=height, fov=fov)
    return Scene(volume=vol, transfer=transfer, camera=camera, compositing=op, shading=shading,
                 background=background, name=vol.name)


def cube_volume(field: Callable[[torch.Tensor], torch.Tensor], size: int, name: str,
                half: float = 1.0) -> Volume:
    """Sample ``field`` (world points ``(..., 3)`` float64 -> ``(...)``) on [-half, half]³."""
    spacing = 2 * half / (size - 1) if size > 1 else 1.0
    vol = Volume(torch.zeros(size, size, size), spacing=(spacing,) * 3, origin=(-half,) * 3)
    data = field(vol.grid_points(torch.float64))
    return Volume(data.to(torch.float32), spacing=vol.spacing, origin=vol.origin, field=field, name=name)


# -- analytic fields --------------------------------------------------------------------------------
def marschner_lobb_field(points: torch.Tensor, fm: float = 6.0, alpha: float = 0.25) -> torch.Tensor:
    """Marschner & Lobb (1994): ``(1 - sin(πz/2) + α(1 + ρr(√(x²+y²)))) / (2(1 + α))`` with
    ``ρr(r) = cos(2π fM cos(πr/2))``; values in [0, 1], e.g. ρ(0, 0, 1) = 0.2, ρ(0, 0, -1) = 1."""
    x, y, z = points[..., 0], points[..., 1], points[..., 2]
    r = torch.sqrt(x * x + y * y)
    rho_r = torch.cos(2 * math.pi * fm * torch.cos(math.pi * r / 2))
    return (1 - torch.sin(math.pi * z / 2) + alpha * (1 + rho_r)) / (2 * (1 + alpha))


def gaussian_blob_field(points: torch.Tensor, sigma: float = 0.25) -> torch.Tensor:
    """``exp(-|x|² / (2σ²))``; its line integral at distance b from the centre is
    ``σ√(2π) exp(-b²/(2σ²))`` (truncation at the box edge: below 1e-4 for σ = 0.25)."""
    return torch.exp(-(points ** 2).sum(-1) / (2 * sigma ** 2))


def sphere_field(points: torch.Tensor, radius: float = 0.6, ramp: float = 0.05) -> torch.Tensor:
    """A ball of constant density 1 inside ``radius`` with a linear edge ``ramp`` wide; the
    0.5 level set is exactly the sphere of ``radius``."""
    r = torch.linalg.vector_norm(points, dim=-1)
    return (0.5 + (radius - r) / ramp).clamp(0, 1)


SHELL_RADII = (0.35, 0.75)


def nested_shells_field(points: torch.Tensor, width: float = 0.03) -> torch.Tensor:
    """Thin Gaussian shells at the radii of :data:`SHELL_RADII`: mostly empty space."""
    r = torch.linalg.vector_norm(points, dim=-1)
    return sum(torch.exp(-((r - ri) ** 2) / (2 * width ** 2)) for ri in SHELL_RADII)


TORUS_RADIUS, TORUS_SIGMA, TORUS_TILT = 0.55, 0.18, 30.0


def torus_axes(tilt: float = TORUS_TILT) -> tuple[tuple[float, ...], ...]:
    """The torus frame: its symmetry axis is +y turned by ``tilt`` degrees about x toward +z.
    Returns the world directions ``(u, axis, w)`` of the frame's x, y (axis) and z."""
    t = math.radians(tilt)
    return (1.0, 0.0, 0.0), (0.0, math.cos(t), math.sin(t)), (0.0, -math.sin(t), math.cos(t))


def torus_field(points: torch.Tensor, radius: float = TORUS_RADIUS, sigma: float = TORUS_SIGMA,
                tilt: float = TORUS_TILT) -> torch.Tensor:
    """A Gaussian tube ``exp(-d²/(2σ²))`` around a circle of ``radius`` (``d`` the distance to the
    circle) whose axis is tilted by ``tilt`` degrees (see :func:`torus_axes`): world points
    ``(..., 3)`` -> ``(...)``. Every level set ``c`` is an exact torus of tube radius
    ``r = σ·sqrt(-2 ln c)`` (0.5: r ≈ 0.212), elliptic outside (κ1 = 1/r, κ2 = cos θ/(R + r cos θ) > 0)
    and hyperbolic inside the ring (κ2 < 0): the value decreases away from the core, so both signs
    follow the toolkit's convention (a sphere's κ = +1/r)."""
    u, a, w = (torch.tensor(v, dtype=points.dtype, device=points.device) for v in torus_axes(tilt))
    x, y, z = points @ u, points @ a, points @ w
    rho = torch.sqrt(x * x + z * z)
    return torch.exp(-((rho - radius) ** 2 + y * y) / (2 * sigma ** 2))


# -- the scenes -------------------------------------------------------------------------------------
@register("marschner_lobb")
def _marschner_lobb(size):
    """The Marschner–Lobb test function (41³), a thin shaded layer at 0.5: aliasing shows as broken rings."""
    vol = cube_volume(marschner_lobb_field, size or 41, "marschner_lobb")
    tf = TransferFunction1D([(0.0, 0.2, 0.3, 0.9, 0.0), (0.4, 0.2, 0.5, 0.9, 0.0),
                             (0.5, 0.9, 0.8, 0.5, 0.5), (0.6, 0.9, 0.4, 0.2, 0.0),
                             (1.0, 0.9, 0.2, 0.1, 0.0)])
    return vol, tf, {"shading": BlinnPhong()}


@register("gaussian_blob")
def _gaussian_blob(size):
    """A Gaussian blob (64³) in an inferno ramp: closed-form X-ray and MIP oracles."""
    vol = cube_volume(gaussian_blob_field, size or 64, "gaussian_blob")
    tf = TransferFunction1D.from_colormap("inferno", [(0.0, 0.0), (0.1, 0.0), (1.0, 0.15)],
                                          range=(0.0, 1.0))
    return vol, tf, {}


@register("sphere")
def _sphere(size):
    """A ball of constant density with a sharp edge (64³), faint white: Beer–Lambert chords."""
    vol = cube_volume(sphere_field, size or 64, "sphere")
    tf = TransferFunction1D([(0.0, 1.0, 1.0, 1.0, 0.0), (1.0, 0.9, 0.9, 0.8, 0.05)])
    return vol, tf, {}


@register("nested_shells")
def _nested_shells(size):
    """Two thin Gaussian shells (64³) in mostly empty space: skipping and thin features."""
    vol = cube_volume(nested_shells_field, size or 64, "nested_shells")
    tf = TransferFunction1D([(0.0, 0.0, 0.0, 0.0, 0.0), (0.45, 0.2, 0.4, 1.0, 0.0),
                             (0.7, 0.3, 0.9, 0.6, 0.25), (1.0, 1.0, 0.5, 0.2, 0.6)])
    return vol, tf, {}


def small_blobs_field(points: torch.Tensor, sigma: float = 0.06) -> torch.Tensor:
    """Four small Gaussian blobs in otherwise empty space (a sparse scene for skipping)."""
    centres = torch.tensor([[-0.5, -0.4, -0.3], [0.5, 0.3, -0.5], [-0.3, 0.5, 0.5], [0.4, -0.5, 0.4]],
                           dtype=points.dtype, device=points.device)
    d2 = ((points[..., None, :] - centres) ** 2).sum(-1)
    return torch.exp(-d2 / (2 * sigma ** 2)).sum(-1)


@register("small_blobs")
def _small_blobs(size):
    """Four small Gaussian blobs in empty space (64³): a sparse scene for empty-space skipping."""
    vol = cube_volume(small_blobs_field, size or 64, "small_blobs")
    tf = TransferFunction1D([(0.0, 0.0, 0.0, 0.0, 0.0), (0.2, 0.9, 0.6, 0.2, 0.0),
                             (1.0, 1.0, 0.9, 0.6, 0.8)])
    return vol, tf, {}


def surface_tf(iso: float, half_width: float, alpha: float, colour=(1.0, 1.0, 1.0)) -> TransferFunction1D:
    """A thin tent of opacity around ``iso``: an iso-surface-like layer ``2·half_width`` wide in value."""
    return TransferFunction1D([(iso - half_width, *colour, 0.0), (iso, *colour, alpha),
                               (iso + half_width, *colour, 0.0)])


@register("torus_curvature")
def _torus_curvature(size):
    """The 0.5 level set of :func:`torus_field` coloured by the shape index of (κ1, κ2) (slides
    31–32): caps on the outer rim (red), cylinder-like ridges on top and bottom (orange/yellow) and
    saddles inside the ring (green); Blinn-Phong for depth."""
    vol = cube_volume(torus_field, size or 48, "torus")
    tf = CurvatureTransferFunction(surface_tf(0.5, 0.15, 0.9), colormap="turbo")
    return vol, tf, {"shading": BlinnPhong()}


@register("marschner_lobb_curvature")
def _marschner_lobb_curvature(size):
    """Marschner–Lobb's 0.5 level set coloured by the shape index: its rings alternate between
    ridges (orange) and valleys (cyan). 64³ by default: at 41³ the second derivatives alias."""
    vol = cube_volume(marschner_lobb_field, size or 64, "marschner_lobb")
    tf = CurvatureTransferFunction(surface_tf(0.5, 0.06, 0.7), colormap="turbo")
    return vol, tf, {"shading": BlinnPhong()}


# -- real data ------------------------------------------------------------------------------------
def _downsample(volume: Volume, size: int | None, *, labels: bool) -> Volume:
    """Stride the volume so its largest axis has at most ``size`` samples (nearest for labels,
    block means otherwise); spacing grows accordingly, the world box stays put."""
    if size is None or max(volume.shape) <= size:
        return volume
    f = -(-max(volume.shape) // size)  # ceil
    data = volume.data
    if labels:
        small = data[::f, ::f, ::f]
    else:
        small = torch.nn.functional.avg_pool3d(data[None, None], f, f, ceil_mode=True)[0, 0]
    return Volume(small.contiguous(), spacing=tuple(s * f for s in volume.spacing), origin=volume.origin,
                  labels=small.to(torch.int64) if labels else None, name=volume.name)


downsample = _downsample

# Frog tissues (pyvista's bundled labels): 0 background; colours per tissue, skin kept faint
FROG_TISSUES = {0: (0.0, 0.0, 0.0, 0.0), 1: (0.85, 0.65, 0.55, 0.01), 2: (0.95, 0.95, 0.85, 0.25), 3: (0.8, 0.2, 0.2, 0.3),
                4: (0.9, 0.5, 0.3, 0.2), 5: (0.6, 0.3, 0.5, 0.3), 6: (0.3, 0.6, 0.3, 0.3),
                7: (0.9, 0.8, 0.3, 0.3), 8: (0.4, 0.4, 0.9, 0.3), 9: (0.7, 0.4, 0.2, 0.3),
                10: (0.5, 0.8, 0.8, 0.3), 11: (0.9, 0.3, 0.6, 0.3), 12: (0.6, 0.6, 0.2, 0.3),
                13: (0.3, 0.3, 0.6, 0.3), 14: (0.8, 0.6, 0.9, 0.3), 15: (0.5, 0.2, 0.2, 0.3),
                16: (0.2, 0.5, 0.7, 0.3), 17: (0.7, 0.7, 0.7, 0.3)}


@functools.lru_cache(maxsize=1)
def _frog_source() -> tuple[torch.Tensor, tuple, tuple]:
    """The full-resolution frog labels ``(136, 470, 500)`` uint8, spacing and origin, read once per
    process (reading and converting the file takes about a second; three scenes share it)."""
    from .io import frog_path, load as load_volume

    path = frog_path()
    if path is None:
        raise ValueError("the frog scenes need pyvista's bundled frog_tissues.vti, which was not found")
    vol = load_volume(path, name="frog")
    return vol.data.round().to(torch.uint8), vol.spacing, vol.origin


def _frog_labels(size: int | None) -> Volume:
    """The frog's tissue labels strided (nearest) to at most ``size`` samples on the longest axis
    (128 by default): ``data`` holds the label numbers as float32, ``labels`` the same as int64."""
    labels, spacing, origin = _frog_source()
    vol = Volume(labels.to(torch.float32), spacing=spacing, origin=origin, labels=labels.to(torch.int64),
                 name="frog")
    return _downsample(vol, 128 if size is None else size, labels=True)


@register("frog")
def _frog(size):
    """pyvista's frog tissue labels (128 on the longest axis) with a colour per tissue (label TF)."""
    vol = _frog_labels(size)
    tf = LabelTransferFunction(FROG_TISSUES, default=(0.8, 0.8, 0.8, 0.2))
    return vol, tf, {"background": (1.0, 1.0, 1.0)}


# The tissue numbers follow VTK's frog table (VTK's Frog examples; rendering each label alone shows the
# vessels, brain, heart, liver, lungs, skeleton and stomach where these names put them).
FROG_NAMES = {1: "blood", 2: "brain", 3: "duodenum", 4: "eye_retina", 5: "eye_white", 6: "heart", 7: "ileum",
              8: "kidney", 9: "intestine", 10: "liver", 11: "lung", 12: "nerve", 13: "skeleton", 14: "spleen",
              15: "stomach"}
# A made-up CT-like density per tissue for the two-level frog (the file holds labels only): bone
# densest, contrast-filled vessels next (as in a CT angiogram, where MIP shows them), soft organs in
# between, the air-filled lungs faint.
FROG_DENSITY = {1: 0.75, 2: 0.42, 3: 0.36, 4: 0.45, 5: 0.4, 6: 0.6, 7: 0.33, 8: 0.5, 9: 0.3, 10: 0.52,
                11: 0.12, 12: 0.45, 13: 1.0, 14: 0.55, 15: 0.38}
# two-level operators per tissue (slide 12): MIP for the vessels and a few compact organs (their
# densest core shows through what lies in front), alpha for the skeleton (the tissues carry no skin
# label, so the skeleton is the shell), average for the large organs as dim context
FROG_OPERATORS = {1: "mip", 2: "mip", 6: "mip", 8: "mip", 14: "mip", 13: "alpha",
                  3: "average", 4: "average", 5: "average", 7: "average", 9: "average", 10: "average",
                  11: "average", 12: "average", 15: "average"}


def frog_density_volume(vol: Volume, *, core: float = 0.1) -> Volume:
    """The frog for two-level rendering: ``value = density·(1 - core + core·depth)`` per tissue
    (:data:`FROG_DENSITY`), ``depth`` in [0, 1] the distance to the tissue's boundary over its largest,
    so each region has a profile to reduce (MIP finds the dense core, average the mean).

    Background voxels take the value of the nearest tissue voxel: at a tissue's edge the reconstructed
    value then stays that tissue's instead of falling toward 0 (which would drag a thin region's
    average into another tissue's colour). The two-level operator leaves the background out (label 0
    has no operator), so the filled values are never shown by it; render this volume with plain
    compositing and they are. ``vol``: the labels on the grid; returns a Volume on the same grid.
    """
    from scipy import ndimage

    lab = vol.labels.numpy()
    sampling = tuple(reversed(vol.spacing))  # (sz, sy, sx) for the [z, y, x] grid
    value = torch.zeros(vol.shape, dtype=torch.float64)
    for t, rho in FROG_DENSITY.items():
        inside = lab == t
        if not inside.any():
            continue
        # the distance transform on the tissue's bounding box (one voxel of margin, so every outside
        # voxel nearest to a tissue voxel is in it) instead of the whole grid: about 6x faster here
        box = tuple(slice(max(int(i.min()) - 1, 0), int(i.max()) + 2) for i in inside.nonzero())
        d = torch.from_numpy(ndimage.distance_transform_edt(inside[box], sampling=sampling))
        region = value[box]
        value[box] = torch.where(torch.from_numpy(inside[box]), rho * (1 - core + core * d / d.max()), region)
    background = lab == 0  # (the few voxels of labels beyond 15 stay 0: they have no operator either)
    if background.any() and not background.all():
        # the index (per axis) of each background voxel's nearest tissue voxel, whose value it takes
        nearest = ndimage.distance_transform_edt(background, return_distances=False, return_indices=True)
        value = value[tuple(torch.from_numpy(i) for i in nearest)]
    return Volume(value.to(torch.float32), spacing=vol.spacing, origin=vol.origin, labels=vol.labels,
                  name="frog_density")


# the density TF: lungs faint pink, soft tissue orange to brown, vessels red, bone ivory; opacities are
# per unit distance for the alpha-composited skeleton and final opacities for MIP / average regions
FROG_DENSITY_TF = [(0.0, 0.9, 0.6, 0.6, 0.0), (0.08, 0.95, 0.7, 0.7, 0.0), (0.12, 0.95, 0.7, 0.75, 0.15),
                   (0.25, 0.95, 0.75, 0.5, 0.2), (0.4, 0.9, 0.55, 0.25, 0.4), (0.58, 0.6, 0.3, 0.15, 0.6),
                   (0.65, 0.8, 0.1, 0.1, 0.9), (0.8, 0.95, 0.15, 0.1, 0.95), (0.86, 0.95, 0.92, 0.85, 0.6),
                   (1.0, 1.0, 0.97, 0.9, 0.8)]


@register("frog_two_level")
def _frog_two_level(size):
    """Two-level volume rendering of the frog (Hauser et al. 2001; slide 12) on a CT-like density
    (:func:`frog_density_volume`): each tissue's run of samples along a ray is composited by its own
    operator (:data:`FROG_OPERATORS`: MIP for vessels and compact organs, alpha for the skeleton,
    average for context), and the runs' results are alpha-composited front to back. Shaded, so the
    alpha-composited skeleton reads as a surface (MIP and average regions are not shaded)."""
    vol = frog_density_volume(_frog_labels(size))
    op = TwoLevel(per_label=dict(FROG_OPERATORS), default=None)  # the background is left out
    return vol, TransferFunction1D(FROG_DENSITY_TF), {"compositing": op, "background": (1.0, 1.0, 1.0),
                                                      "shading": BlinnPhong()}


# lit-sphere style per tissue (slide 13): the skeleton as chalk, the heart and vessels as metal, the
# digestive organs as toon, the rest (brain, lungs, ...) outlined by the contour style
FROG_STYLES = {13: "chalk", 1: "metal", 6: "metal", 3: "toon", 7: "toon", 9: "toon", 10: "toon", 15: "toon"}


def frog_body_volume(vol: Volume, sigma: float = 1.0) -> Volume:
    """The frog for style rendering: ``value`` = the tissue mask (label > 0) blurred by a Gaussian of
    ``sigma`` voxels, in [0, 1], so its 0.5 level is a smooth surface around the tissues whose
    gradient gives the normals the lit sphere is looked up by; the labels pick the style. Same grid."""
    from scipy import ndimage

    mask = (vol.labels > 0).numpy().astype("float64")
    value = torch.from_numpy(ndimage.gaussian_filter(mask, sigma, mode="constant"))
    return Volume(value.to(torch.float32), spacing=vol.spacing, origin=vol.origin, labels=vol.labels,
                  name="frog_body")


@register("frog_styles")
def _frog_styles(size):
    """Style transfer functions (Bruckner & Gröller 2007; slide 13): the frog's tissues as a smooth
    surface, each shaded by the lit-sphere (matcap) style of its label (:data:`FROG_STYLES`), looked
    up by the eye-space normal."""
    vol = frog_body_volume(_frog_labels(size))
    opacity = TransferFunction1D([(0.0, 1, 1, 1, 0.0), (0.3, 1, 1, 1, 0.0), (0.5, 1, 1, 1, 0.8), (1.0, 1, 1, 1, 0.8)])
    tf = StyleTransferFunction(opacity, styles=FROG_STYLES, default="contour")
    return vol, tf, {"background": (1.0, 1.0, 1.0)}


@register("mni_brain")
def _mni_brain(size):
    """The MNI152 T1 brain template (nilearn, 128 on the longest axis), shaded bone ramp."""
    from .io import load as load_volume, mni152_path

    path = mni152_path()
    if path is None:
        raise ValueError("the mni_brain scene needs the MNI152 template from nilearn: "
                         "pip install -e '.[data]'")
    vol = _downsample(load_volume(path, name="mni_brain"), 128 if size is None else size, labels=False)
    tf = TransferFunction1D.from_colormap("bone", [(0.0, 0.0), (40.0, 0.0), (90.0, 0.02), (160.0, 0.08),
                                                   (255.0, 0.3)], range=(0.0, 255.0))
    return vol, tf, {"shading": BlinnPhong()}


# Tissue classes of the MNI152 T1 template (skull-stripped, values 0..255): its histogram peaks near
# 170 (grey matter) and 215 (white matter); CSF is the dark 30..90 range. (centre, half width, RGBA)
MNI_MATERIALS = {"csf": (55.0, 35.0, (0.3, 0.5, 1.0, 0.02)),
                 "grey_matter": (165.0, 30.0, (0.9, 0.45, 0.35, 0.12)),
                 "white_matter": (215.0, 25.0, (1.0, 0.95, 0.8, 0.35))}


@register("mni_brain_fuzzy")
def _mni_brain_fuzzy(size):
    """A fuzzy (material-mixture) TF on the MNI152 template (slide 29): CSF, grey and white matter as
    tent basis functions over the T1 value (:data:`MNI_MATERIALS`); a sample mixes its two strongest
    materials. Grey matter is kept translucent so the white matter shows through the cortex."""
    from .io import load as load_volume, mni152_path

    path = mni152_path()
    if path is None:
        raise ValueError("the mni_brain_fuzzy scene needs the MNI152 template from nilearn: "
                         "pip install -e '.[data]'")
    vol = _downsample(load_volume(path, name="mni_brain"), 96 if size is None else size, labels=False)
    tf = FuzzyTransferFunction(list(MNI_MATERIALS.values()))
    return vol, tf, {"shading": BlinnPhong()}


# -- hard cases -------------------------------------------------------------------------------------
# Scenes that stress numerical stability; ``HARD_CASE_OPTIONS`` holds the render options that make
# a case hard (tiny or huge steps) for tests and benchmarks to apply.
HARD_CASE_OPTIONS: dict[str, dict] = {"hard_tiny_step": {"step": 1e-3}, "hard_huge_step": {"step": 8.0}}


def _blob_volume(size: int, **kw) -> Volume:
    return cube_volume(gaussian_blob_field, size, "blob")


def _hard(name):
    """Register a hard case: the builder returns ``(volume, transfer, camera or None, extra)``."""
    def deco(fn):
        def build(size):
            vol, tf, cam, extra = fn(size)
            if cam is not None:
                extra = dict(extra, _camera=cam)
            return vol, tf, extra
        build.__doc__ = fn.__doc__
        _CATALOGUE[name] = build
        return fn
    return deco


def _plain_tf(alpha: float, colour=(0.9, 0.7, 0.4)) -> TransferFunction1D:
    return TransferFunction1D([(0.0, *colour, alpha), (1.0, *colour, alpha)])


@_hard("hard_saturated")
def _hard_saturated(size):
    """a blob with opacity 1 everywhere (saturation after one sample)."""
    return _blob_volume(size or 24), _plain_tf(1.0), None, {}


@_hard("hard_transparent")
def _hard_transparent(size):
    """a long slab with opacity 1e-6 (accumulating tiny contributions)."""
    n = size or 16
    vol = Volume(torch.ones(n * 16, n, n), spacing=(1.0, 1.0, 1.0), name="long_slab")  # long along z
    cam = Camera.look_at((n / 2 - 0.5, n / 2 - 0.5, -5.0), (n / 2 - 0.5, n / 2 - 0.5, 0.0), (0, 1, 0),
                         width=16, height=16, view_height=n * 1.2)
    return vol, _plain_tf(1e-6), cam, {}


@_hard("hard_underflow")
def _hard_underflow(size):
    """a long slab with opacity 1 - 1e-6 (transmittance underflow)."""
    n = size or 16
    vol = Volume(torch.ones(n * 16, n, n), name="long_slab")
    cam = Camera.look_at((n / 2 - 0.5, n / 2 - 0.5, -5.0), (n / 2 - 0.5, n / 2 - 0.5, 0.0), (0, 1, 0),
                         width=16, height=16, view_height=n * 1.2)
    return vol, _plain_tf(1 - 1e-6), cam, {}


@_hard("hard_tiny_step")
def _hard_tiny_step(size):
    """a 4³ blob rendered with a tiny step (see HARD_CASE_OPTIONS)."""
    return _blob_volume(size or 4), TransferFunction1D.from_colormap("magma", [(0.0, 0.0), (1.0, 0.3)]), None, {}


@_hard("hard_huge_step")
def _hard_huge_step(size):
    """a blob rendered with a step of 8 voxels."""
    return _blob_volume(size or 24), TransferFunction1D.from_colormap("magma", [(0.0, 0.0), (1.0, 0.3)]), None, {}


@_hard("hard_axis_rays")
def _hard_axis_rays(size):
    """Orthographic rays along -z whose pixel centres sit exactly on grid lines, box faces, edges
    and corners (box [-4, 4]^2 in x, y; pixels at integer x, y from -5 to 5)."""
    vol = cube_volume(lambda p: gaussian_blob_field(p / 4), 9, "grid_aligned", half=4.0)
    cam = Camera.look_at((0.0, 0.0, 10.0), (0.0, 0.0, 0.0), (0, 1, 0), width=11, height=11, view_height=11.0)
    return vol, TransferFunction1D([(0.0, 1, 1, 1, 0.2), (1.0, 1, 0.5, 0.2, 0.8)]), cam, {}


@_hard("hard_camera_on_face")
def _hard_camera_on_face(size):
    """the camera on the volume's front face."""
    vol = _blob_volume(size or 24)
    cam = Camera.look_at((0.0, 0.0, 1.0), (0.0, 0.0, 0.0), (0, 1, 0), width=32, height=32, view_height=2.0)
    return vol, TransferFunction1D.from_colormap("viridis", [(0.0, 0.0), (1.0, 0.5)]), cam, {}


@_hard("hard_camera_inside")
def _hard_camera_inside(size):
    """a perspective camera inside the volume."""
    vol = _blob_volume(size or 24)
    cam = Camera.look_at((0.1, 0.2, 0.3), (0.0, 0.0, -1.0), (0, 1, 0), width=32, height=32, fov=90.0)
    return vol, TransferFunction1D.from_colormap("viridis", [(0.0, 0.02), (1.0, 0.5)]), cam, {}


@_hard("hard_looking_away")
def _hard_looking_away(size):
    """a camera looking away from the volume (an empty image)."""
    vol = _blob_volume(size or 16)
    cam = Camera.look_at((0.0, 0.0, 3.0), (0.0, 0.0, 6.0), (0, 1, 0), width=16, height=16, fov=40.0)
    return vol, _plain_tf(0.5), cam, {}


@_hard("hard_near_plane")
def _hard_near_plane(size):
    """a near plane that cuts the volume."""
    vol = _blob_volume(size or 24)
    cam = Camera.look_at((0.0, 0.0, 2.5), (0.0, 0.0, 0.0), (0, 1, 0), width=32, height=32, fov=40.0, near=2.4)
    return vol, TransferFunction1D.from_colormap("viridis", [(0.0, 0.02), (1.0, 0.5)]), cam, {}


@_hard("hard_constant_shaded")
def _hard_constant_shaded(size):
    """a constant volume, shaded (zero gradients must not give NaN)."""
    n = size or 12
    vol = Volume(torch.full((n, n, n), 0.5), name="constant")
    return vol, _plain_tf(0.1), None, {"shading": BlinnPhong()}


@_hard("hard_one_slice")
def _hard_one_slice(size):
    """a volume one slice thick."""
    n = size or 16
    vol = Volume(torch.rand(1, n, n, generator=torch.Generator().manual_seed(1)), name="one_slice")
    return vol, _plain_tf(0.5), None, {}


@_hard("hard_2x2x2")
def _hard_2x2x2(size):
    """the smallest volume, 2×2×2 samples."""
    vol = Volume(torch.tensor([[[0.0, 1.0], [0.5, 0.2]], [[0.9, 0.1], [0.3, 0.7]]]), name="2x2x2")
    return vol, TransferFunction1D.from_colormap("plasma", [(0.0, 0.1), (1.0, 0.9)]), None, {}


@_hard("hard_anisotropic")
def _hard_anisotropic(size):
    """strongly anisotropic spacing (1, 1, 8)."""
    n = size or 24
    base = Volume(torch.zeros(max(n // 8, 2), n, n), spacing=(1.0, 1.0, 8.0))
    p = base.grid_points()
    c = torch.tensor([(n - 1) / 2, (n - 1) / 2, (base.shape[0] - 1) * 4.0], dtype=torch.float64)
    data = torch.exp(-((p - c) ** 2).sum(-1) / (2 * (n / 5) ** 2))
    vol = Volume(data, spacing=(1.0, 1.0, 8.0), name="anisotropic")
    return vol, TransferFunction1D.from_colormap("viridis", [(0.0, 0.0), (1.0, 0.2)]), None, {}


@_hard("hard_out_of_range")
def _hard_out_of_range(size):
    """values far outside the TF's domain (clamped lookups)."""
    vol = Volume(_blob_volume(size or 16).data * 1e4 - 5e3, spacing=(2 / ((size or 16) - 1),) * 3,
                 origin=(-1.0,) * 3, name="out_of_range")
    return vol, TransferFunction1D([(0.2, 0.1, 0.2, 0.9, 0.1), (0.8, 0.9, 0.3, 0.1, 0.6)]), None, {}


@_hard("hard_plateau")
def _hard_plateau(size):
    """A plateau exactly at the first-hit threshold (0.5) around a bump to 1."""
    f = lambda p: torch.clamp(1.5 - 2 * torch.linalg.vector_norm(p, dim=-1), 0.5, 1.0)  # noqa: E731
    vol = cube_volume(f, size or 24, "plateau")
    return vol, _plain_tf(0.3), None, {"compositing": "first_hit"}


@_hard("hard_splat_tiny")
def _hard_splat_tiny(size):
    """A volume far below a pixel per voxel: 48³ voxels into a 16² image."""
    return _blob_volume(size or 48), TransferFunction1D.from_colormap("magma", [(0.0, 0.0), (1.0, 0.3)]), None, {}


@_hard("hard_splat_huge")
def _hard_splat_huge(size):
    """Voxels far above a pixel: a 6³ volume into a 64² image."""
    return _blob_volume(size or 6), TransferFunction1D.from_colormap("magma", [(0.0, 0.0), (1.0, 0.3)]), None, {}
