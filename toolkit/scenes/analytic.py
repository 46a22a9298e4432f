"""Analytic fields on the cube [-1, 1]³ and the scenes built on them: each volume carries its exact
``field``, which the reference method samples instead of the grid."""
from __future__ import annotations

import math
from typing import Callable

import torch

from ..shading import BlinnPhong
from ..transfer import CurvatureTransferFunction, TransferFunction1D
from ..volume import Volume
from .catalogue import register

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
