"""Blinn-Phong shading with gradient normals and a headlight."""
from __future__ import annotations

from dataclasses import dataclass

import torch


@dataclass(frozen=True)
class BlinnPhong:
    """Headlight Blinn-Phong: ``c·(ambient + diffuse·|n·l|) + specular·|n·h|^shininess``.

    ``n`` is the normalized gradient (two-sided, hence the absolute values), ``l`` points from the
    sample to the eye and, with the light at the eye, ``h = l``. A zero gradient has no normal: it
    gets the ambient term only (never NaN).
    """
    ambient: float = 0.3
    diffuse: float = 0.7
    specular: float = 0.2
    shininess: float = 16.0

    def __post_init__(self):
        for name in ("ambient", "diffuse", "specular", "shininess"):
            v = float(getattr(self, name))
            if not (v >= 0 and v < float("inf")):
                raise ValueError(f"BlinnPhong {name} must be a finite non-negative number, got {v}")

    @property
    def key(self) -> tuple:
        return ("blinn_phong", self.ambient, self.diffuse, self.specular, self.shininess)

    def shade(self, rgb: torch.Tensor, grad: torch.Tensor, to_eye: torch.Tensor,
              eps: float = 1e-12) -> torch.Tensor:
        """``rgb (..., 3)``, ``grad (..., 3)``, unit ``to_eye (..., 3)`` (broadcast) -> ``(..., 3)``."""
        return self.shade_cos(rgb, normal_dot_eye(grad, to_eye, eps))

    def shade_cos(self, rgb: torch.Tensor, cos: torch.Tensor) -> torch.Tensor:
        """Shading from ``|n·l|`` ``(...)`` directly: ``rgb (..., 3)`` -> ``(..., 3)``."""
        cos = cos[..., None]
        lit = rgb * (self.ambient + self.diffuse * cos)
        if self.specular > 0:
            lit = lit + self.specular * cos.pow(self.shininess)
        return lit


def normal_dot_eye(grad: torch.Tensor, to_eye: torch.Tensor, eps: float = 1e-12) -> torch.Tensor:
    """``|n·l|`` for gradients ``(..., 3)``; 0 where the gradient vanishes."""
    gm = torch.linalg.vector_norm(grad, dim=-1)
    dot = (grad * to_eye).sum(-1).abs()
    return torch.where(gm > eps, dot / gm.clamp_min(eps), torch.zeros_like(dot)).clamp(0, 1)


def as_shading(shading):
    """None/False -> None; True or "phong"/"blinn_phong" -> default BlinnPhong; BlinnPhong as is."""
    if shading is None or shading is False:
        return None
    if shading is True or shading in ("phong", "blinn_phong"):
        return BlinnPhong()
    if isinstance(shading, BlinnPhong):
        return shading
    raise ValueError(f"shading must be None, True, 'blinn_phong' or a BlinnPhong, got {shading!r}")
