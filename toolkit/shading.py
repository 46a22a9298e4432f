"""The shading stage: Blinn-Phong with gradient normals and a headlight, and eye-space normals.

Every method shades through this module. :meth:`BlinnPhong.shade` / :func:`normal_dot_eye` are the
exact forms in channels-last layout ``(..., 3)``. The renderers' sample tensors are channel first
``(3, ...)`` (as the samplers return them); the channel-first fast paths :func:`headlight_cos`,
:meth:`BlinnPhong.shade_planes` and :meth:`BlinnPhong.shade_premultiplied` compute the same numbers
without moving channels or calling ``vector_norm`` (both slow on these CPUs).
``tests/test_kernels.py`` compares each fast path with its exact twin.
"""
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

    def shade_planes(self, rgb: torch.Tensor, cos: torch.Tensor) -> torch.Tensor:
        """:meth:`shade_cos` for channel-first colours.

        Shape:
            rgb ``(3, *S)``, cos ``(*S)`` -> ``(3, *S)``.
        """
        lit = rgb * (cos * self.diffuse + self.ambient)[None]
        if self.specular > 0:
            lit = lit + (self.specular * cos.pow(self.shininess))[None]
        return lit

    def shade_premultiplied(self, prem: torch.Tensor, transmittance: torch.Tensor | None,
                            cos: torch.Tensor, *, opacity: torch.Tensor | None = None) -> torch.Tensor:
        """Shading of opacity-weighted colours: ``a·shade(c)`` from ``prem = a·c`` and
        ``transmittance = 1 - a`` (``a`` the corrected opacity); ``cos`` is overwritten.

        Equal to ``a · shade_planes(c, cos)`` without dividing by ``a`` (a table may hold ``a·c`` only).
        ``opacity``: ``a`` itself, where the caller has it (then ``transmittance`` may be None):
        ``1 - transmittance`` loses the digits of small opacities in float32.

        Shape:
            prem ``(3, *S)``, transmittance ``(*S)``, cos ``(*S)``, opacity ``(*S)`` -> ``(3, *S)``.
        """
        lit_factor = cos.mul(self.diffuse).add_(self.ambient)
        if self.specular <= 0:
            return prem * lit_factor[None]
        weight = opacity * self.specular if opacity is not None else \
            torch.sub(self.specular, transmittance, alpha=self.specular)
        spec = pow_(cos, self.shininess).mul_(weight)
        return torch.addcmul(spec[None], prem, lit_factor[None])


def normal_dot_eye(grad: torch.Tensor, to_eye: torch.Tensor, eps: float = 1e-12) -> torch.Tensor:
    """``|n·l|`` for gradients ``(..., 3)``; 0 where the gradient vanishes."""
    gm = torch.linalg.vector_norm(grad, dim=-1)
    dot = (grad * to_eye).sum(-1).abs()
    return torch.where(gm > eps, dot / gm.clamp_min(eps), torch.zeros_like(dot)).clamp(0, 1)


def vector_length(v: torch.Tensor) -> torch.Tensor:
    """Length of channel-first vectors ``(3, ...)`` -> ``(...)``; ``linalg.vector_norm`` over the
    leading dimension is ~50x slower here."""
    return torch.addcmul(torch.addcmul(v[0] * v[0], v[1], v[1]), v[2], v[2]).sqrt()


def headlight_cos(grad: torch.Tensor, to_eye: torch.Tensor, eps: float = 1e-12) -> torch.Tensor:
    """:func:`normal_dot_eye` for channel-first gradients; 0 where the gradient vanishes.

    ``to_eye``: unit directions to the eye, one for all samples (orthographic) or per sample.
    No ``vector_norm`` or ``where`` (both are slow here).

    Shape:
        grad ``(3, *S)``, to_eye ``(3,)`` or broadcastable to ``(3, *S)`` -> ``(*S)``.
    """
    if to_eye.dim() == 1 and grad.dim() > 1:
        to_eye = to_eye.reshape(3, *([1] * (grad.dim() - 1)))
    gm = vector_length(grad)
    # three fused multiply-adds into one buffer: (grad * to_eye).sum(0) makes a (3, *S) product first
    dot = torch.mul(grad[0], to_eye[0]).addcmul_(grad[1], to_eye[1]).addcmul_(grad[2], to_eye[2]).abs_()
    return dot.div_(gm.clamp_min(eps)).mul_(gm > eps).clamp_(0, 1)


def eye_normals(grad: torch.Tensor, camera) -> torch.Tensor:
    """Unit normals in eye space (x right, y up, z toward the viewer) from gradients, turned to
    face the viewer; zero where the gradient vanishes (the input of normal-based TFs).

    Shape:
        grad ``(..., 3)`` -> ``(..., 3)``.
    """
    axes = torch.tensor([camera.right, camera.up, camera.forward], dtype=grad.dtype, device=grad.device)
    e = grad @ axes.T
    e = torch.cat([e[..., :2], -e[..., 2:]], -1)  # z toward the viewer
    n = e / torch.linalg.vector_norm(e, dim=-1, keepdim=True).clamp_min(1e-12)
    return torch.where(n[..., 2:] < 0, -n, n)


def pow_(x: torch.Tensor, n: float) -> torch.Tensor:
    """``x ** n`` in place; whole exponents by repeated squaring (several times faster than pow)."""
    if float(n).is_integer() and 1 <= n <= 256:
        n = int(n)
        if n & (n - 1) == 0:                       # a power of two: square in place
            while n > 1:
                x.mul_(x)
                n >>= 1
            return x
        result, base = None, x.clone()
        while n:
            if n & 1:
                result = base.clone() if result is None else result.mul_(base)
            n >>= 1
            if n:
                base.mul_(base)
        return x.copy_(result)
    return x.pow_(n)


def as_shading(shading):
    """None/False -> None; True or "phong"/"blinn_phong" -> default BlinnPhong; BlinnPhong as is."""
    if shading is None or shading is False:
        return None
    if shading is True or shading in ("phong", "blinn_phong"):
        return BlinnPhong()
    if isinstance(shading, BlinnPhong):
        return shading
    raise ValueError(f"shading must be None, True, 'blinn_phong' or a BlinnPhong, got {shading!r}")
