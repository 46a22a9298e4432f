"""Orthographic and perspective cameras; primary rays and projection come from one matrix pair.

Camera space: x along ``right``, y along the true ``up``, z along ``forward`` (depth grows away from
the eye). ``view_matrix`` (4x4) maps world to camera space; ``pixel_matrix`` (3x3) maps camera
space to pixels (homogeneous for perspective). Pixel ``(row r, col c)`` has its centre at continuous
pixel coordinates ``(c, r)``. :meth:`Camera.rays` inverts exactly the mapping :meth:`Camera.project`
applies, so object-order methods (splatting, PARC) and ray casting see the same image plane.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from ._validate import WORLD_COORDINATE_MAX, as_positive_float, as_positive_int, as_triple, number

#: the narrowest perspective field of view (degrees): below it the pixel scale ``1/tan(fov/2)``
#: overflows in projections of ordinary world coordinates
MIN_FOV = 1e-6
#: the largest |coordinate| of an eye or target: beyond it rays lose their direction in float64
MAX_COORDINATE = WORLD_COORDINATE_MAX
#: the zoom range of an orbit: beyond it the view's scale leaves the world-length range
MIN_ZOOM, MAX_ZOOM = 1e-6, 1e6


def _finite(value, name: str) -> float:
    try:
        value = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number (degrees), got {value!r}") from None
    if not math.isfinite(value):
        raise ValueError(f"{name} must be a finite angle in degrees, got {value}")
    return value


def check_fov(fov) -> float | None:
    """``fov`` as a float in (0, 180) degrees, or None (orthographic); else a ValueError naming fov."""
    if fov is None:
        return None
    try:
        fov = float(fov)
    except (TypeError, ValueError):
        raise ValueError(f"fov must be a number of degrees in (0, 180) or None, got {fov!r}") from None
    if not (0.0 < fov < 180.0):
        raise ValueError(f"fov must lie in (0, 180) degrees (0 < fov < 180) or be None, got {fov}")
    if fov < MIN_FOV:
        raise ValueError(f"fov must be at least {MIN_FOV:g} degrees (narrower views overflow the pixel "
                         f"scale; use fov=None for an orthographic camera), got {fov:g}")
    return fov


@dataclass(frozen=True, eq=False)
class Camera:
    """A pinhole (``fov`` in degrees) or orthographic (``fov=None``) camera.

    Build it with :meth:`look_at` or :meth:`orbit`. ``view_height`` is the orthographic image height
    in world units; ``fov`` the perspective vertical field of view. Rays start at the eye (perspective)
    or on the eye plane (orthographic), and only ``t >= near`` counts.
    """
    eye: tuple[float, float, float]
    forward: tuple[float, float, float]
    right: tuple[float, float, float]
    up: tuple[float, float, float]
    width: int
    height: int
    fov: float | None
    view_height: float
    near: float = 0.0

    # -- construction -------------------------------------------------------------------------
    @classmethod
    def look_at(cls, eye, target, up=(0.0, 1.0, 0.0), *, width: int = 256, height: int = 256,
                fov: float | None = None, view_height: float = 2.0, near: float = 0.0) -> "Camera":
        eye_t = torch.tensor(as_triple(eye, "eye"), dtype=torch.float64)
        target_t = torch.tensor(as_triple(target, "target"), dtype=torch.float64)
        up_t = torch.tensor(as_triple(up, "up"), dtype=torch.float64)
        width = as_positive_int(width, "width")
        height = as_positive_int(height, "height")
        fov = check_fov(fov)
        view_height = as_positive_float(view_height, "view_height")
        near = as_positive_float(near, "near", allow_zero=True)
        for name, p in (("eye", eye_t), ("target", target_t)):
            if float(p.abs().max()) > MAX_COORDINATE:
                raise ValueError(f"{name} must lie within ±{MAX_COORDINATE:g} world units (float64 ray "
                                 f"arithmetic loses the view beyond), got {tuple(p.tolist())}")
        d = target_t - eye_t
        dist = float(torch.linalg.vector_norm(d))
        if dist == 0.0 or dist < 1e-12 * max(1.0, float(eye_t.abs().max())):
            raise ValueError("eye and target must differ (eye == target gives no view direction)")
        forward = d / dist
        if float(torch.linalg.vector_norm(up_t)) == 0.0:
            raise ValueError("up must be a non-zero vector")
        right = torch.linalg.cross(forward, up_t)
        rn = float(torch.linalg.vector_norm(right))
        if rn < 1e-9 * float(torch.linalg.vector_norm(up_t)):
            raise ValueError("up must not be parallel to the view direction (target - eye)")
        right = right / rn
        true_up = torch.linalg.cross(right, forward)
        return cls(tuple(eye_t.tolist()), tuple(forward.tolist()), tuple(right.tolist()),
                   tuple(true_up.tolist()), width, height, fov, view_height, near)

    @classmethod
    def orbit(cls, volume, azimuth: float = 30.0, elevation: float = 20.0, *, width: int = 256,
              height: int = 256, fov: float | None = None, zoom: float = 1.0,
              near: float = 0.0) -> "Camera":
        """A camera on a sphere around ``volume``'s centre that frames its bounding sphere.

        Azimuth turns about +y starting from +z (azimuth 0, elevation 0 looks along -z); elevation
        lifts toward +y. The bounding sphere fills the shorter image side from every direction, so
        views of an orbit share one scale. ``zoom`` > 1 magnifies.
        """
        width = as_positive_int(width, "width")
        height = as_positive_int(height, "height")
        zoom = number(zoom, "zoom", lo=MIN_ZOOM, hi=MAX_ZOOM)
        fov = check_fov(fov)
        az, el = (math.radians(_finite(v, n)) for v, n in ((azimuth, "azimuth"), (elevation, "elevation")))
        target = volume.center
        r = volume.radius if volume.radius > 0 else volume.min_spacing
        direction = torch.tensor([math.cos(el) * math.sin(az), math.sin(el),
                                  math.cos(el) * math.cos(az)], dtype=torch.float64)
        aspect = width / height
        up = (0.0, 1.0, 0.0)
        if abs(math.cos(el)) < 1e-6:  # looking straight down or up: any horizontal up will do
            up = (0.0, 0.0, -1.0 if el > 0 else 1.0)
        if fov is None:
            view_height = 2.0 * r * max(1.0, 1.0 / aspect) / zoom
            eye = target + direction * (2.0 * r)
            return cls.look_at(eye, target, up, width=width, height=height, fov=None,
                               view_height=view_height, near=near)
        half_v = math.radians(float(fov)) / 2
        half = min(half_v, math.atan(math.tan(half_v) * aspect))
        distance = r / math.sin(half) / zoom
        if not distance <= MAX_COORDINATE / 2:
            raise ValueError(f"fov={fov:g} (with zoom={zoom:g}) is too narrow: the camera would stand "
                             f"{distance:.3g} world units away to frame the volume; use a wider fov or "
                             f"fov=None (orthographic)")
        eye = target + direction * distance
        return cls.look_at(eye, target, up, width=width, height=height, fov=fov, near=near)

    # -- the one mapping ----------------------------------------------------------------------
    @property
    def orthographic(self) -> bool:
        return self.fov is None

    @property
    def half_height(self) -> float:
        """Half the image height on the plane z = 1 (perspective) or in world units (orthographic)."""
        if self.fov is None:
            return self.view_height / 2
        return math.tan(math.radians(self.fov) / 2)

    def view_matrix(self, dtype=torch.float64, device=None) -> torch.Tensor:
        """``(4, 4)`` world -> camera (x right, y up, z forward)."""
        rot = torch.tensor([self.right, self.up, self.forward], dtype=torch.float64)
        eye = torch.tensor(self.eye, dtype=torch.float64)
        m = torch.eye(4, dtype=torch.float64)
        m[:3, :3] = rot
        m[:3, 3] = -rot @ eye
        return m.to(dtype=dtype, device=device)

    def pixel_matrix(self, dtype=torch.float64, device=None) -> torch.Tensor:
        """``(3, 3)`` camera -> pixels: ``(c, r, 1)`` for orthographic (applied to ``(x, y, 1)``),
        ``(c·z, r·z, z)`` for perspective (applied to ``(x, y, z)``)."""
        f = self.height / (2 * self.half_height)
        cx, cy = (self.width - 1) / 2, (self.height - 1) / 2
        m = torch.tensor([[f, 0.0, cx], [0.0, -f, cy], [0.0, 0.0, 1.0]], dtype=torch.float64)
        return m.to(dtype=dtype, device=device)

    def project(self, points: torch.Tensor) -> torch.Tensor:
        """World points ``(..., 3)`` -> ``(..., 3)``: continuous column, row, and depth along forward."""
        dtype = points.dtype
        v = self.view_matrix(dtype, points.device)
        cam = points @ v[:3, :3].T + v[:3, 3]
        k = self.pixel_matrix(dtype, points.device)
        z = cam[..., 2]
        if self.orthographic:
            col = k[0, 0] * cam[..., 0] + k[0, 2]
            row = k[1, 1] * cam[..., 1] + k[1, 2]
        else:
            zs = torch.where(z.abs() > 1e-12, z, torch.full_like(z, 1e-12))
            col = k[0, 0] * cam[..., 0] / zs + k[0, 2]
            row = k[1, 1] * cam[..., 1] / zs + k[1, 2]
        return torch.stack([col, row, z], dim=-1)

    def pixel_to_camera_plane(self, dtype=torch.float64, device=None) -> tuple[torch.Tensor, torch.Tensor]:
        """Camera-plane coordinates ``x (W,)`` and ``y (H,)`` of the pixel centres (inverse of K)."""
        k = self.pixel_matrix(torch.float64)
        cols = torch.arange(self.width, dtype=torch.float64)
        rows = torch.arange(self.height, dtype=torch.float64)
        x = (cols - k[0, 2]) / k[0, 0]
        y = (rows - k[1, 2]) / k[1, 1]
        return x.to(dtype=dtype, device=device), y.to(dtype=dtype, device=device)

    def rays(self, dtype=torch.float32, device=None, *,
             rows: tuple[int, int] | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """Primary rays: origins and unit directions, each ``(H, W, 3)``, row 0 at the top.
        ``rows=(r0, r1)``: those image rows only, ``(r1 - r0, W, 3)``, the same values bit for bit
        (the formula is element-wise), so a large image can be cast band by band."""
        x, y = self.pixel_to_camera_plane(torch.float64)
        if rows is not None:
            y = y[int(rows[0]):int(rows[1])]
        right = torch.tensor(self.right, dtype=torch.float64)
        up = torch.tensor(self.up, dtype=torch.float64)
        fwd = torch.tensor(self.forward, dtype=torch.float64)
        eye = torch.tensor(self.eye, dtype=torch.float64)
        plane = x[None, :, None] * right + y[:, None, None] * up  # (H, W, 3)
        if self.orthographic:
            origins = eye + plane
            dirs = fwd.expand_as(origins)
        else:
            d = plane + fwd
            dirs = d / torch.linalg.vector_norm(d, dim=-1, keepdim=True)
            origins = eye.expand_as(dirs)
        return (origins.to(dtype=dtype, device=device).contiguous(),
                dirs.to(dtype=dtype, device=device).contiguous())

    def __repr__(self) -> str:
        kind = "orthographic" if self.orthographic else f"perspective fov={self.fov}"
        return (f"Camera({kind}, eye={tuple(round(v, 4) for v in self.eye)}, "
                f"forward={tuple(round(v, 4) for v in self.forward)}, {self.width}x{self.height})")


def ray_box(origins: torch.Tensor, dirs: torch.Tensor, lo, hi) -> tuple[torch.Tensor, torch.Tensor]:
    """Slab intersection of rays with an axis-aligned box.

    Args:
        origins, dirs: ``(..., 3)``; ``dirs`` need not be unit length.
        lo, hi: ``(3,)`` box corners.
    Returns:
        ``(t_near, t_far)``, each ``(...)``; the ray meets the box iff ``t_near <= t_far``.
    A zero direction component is handled exactly (no 0·∞): the ray is inside that slab for all t
    when its origin lies within ``[lo, hi]`` (inclusive), and nowhere otherwise. Rays through edges
    and corners count as hits.
    """
    lo = torch.as_tensor(lo, dtype=origins.dtype, device=origins.device)
    hi = torch.as_tensor(hi, dtype=origins.dtype, device=origins.device)
    zero = dirs == 0
    if not bool(zero.any()):  # the common case: the same quotients, without the zero-component masks
        t1 = (lo - origins) / dirs
        t2 = (hi - origins) / dirs
        return torch.minimum(t1, t2).amax(dim=-1), torch.maximum(t1, t2).amin(dim=-1)
    safe = torch.where(zero, torch.ones_like(dirs), dirs)
    t1 = (lo - origins) / safe
    t2 = (hi - origins) / safe
    tmin = torch.minimum(t1, t2)
    tmax = torch.maximum(t1, t2)
    inside = (origins >= lo) & (origins <= hi)
    inf = torch.full_like(tmin, math.inf)
    tmin = torch.where(zero, torch.where(inside, -inf, inf), tmin)
    tmax = torch.where(zero, torch.where(inside, inf, -inf), tmax)
    return tmin.amax(dim=-1), tmax.amin(dim=-1)
