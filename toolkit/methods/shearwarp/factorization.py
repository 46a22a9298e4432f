"""The shear-warp factorization of a view: principal axis, per-plane shear, intermediate image, warp
(:func:`factorize`)."""
from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from ..._validate import RAY_SHARE, within_budget
from .options import _FAR, _principal, ShearWarpOptions

# intermediate pixels kept around the volume's footprint: the bicubic warp's stencil reaches 2
_MARGIN = 2


@dataclass
class _Factor:
    """Geometry of one frame's factorization (all index-space, float64).

    Sample planes sit at slice coordinate ``z_j = j·dz`` along the principal axis ``c`` (``j = 0 ..
    n_pos - 1``; the first and last plane are the volume's end slices; ``m`` planes per slice when
    ``dz = 1/m``, else None; ``front`` is the slice nearest the eye, the base plane). Plane ``j`` is
    sampled at column ``a = au[j]·iu + ab[j]`` and row ``b = bv[j]·iv + bb[j]`` for intermediate
    pixel ``(iv, iu)``, all ``(n_pos,)``; both are affine in ``j`` along a ray. The intermediate
    image is ``hi × wi`` pixels, padded to ``hp × wp`` (whole tiles); pixel ``(iv, iu)`` is the ray
    through base-plane point ``(a0 + iu·du, b0 + iv·dv)``.
    ``step_world``: the world distance between planes along the rays (float, orthographic; per
    ray for perspective, see :func:`_ray_steps`). ``pix_u``, ``pix_v`` ``(H, W)``: the final
    pixel centres in intermediate pixel coordinates, ``pix_ok`` whether the pixel's ray meets the
    base plane going forward; ``warp`` ``(1, H, W, 2)`` the same, normalized for ``grid_sample``
    (align_corners=True); ``warp_matrix`` ``(3, 3)``: ``(iu, iv, 1) ~ M·(col, row, 1)`` (affine or
    projective).
    """
    c: int
    a: int
    b: int
    n_c: int
    n_a: int
    n_b: int
    dz: float
    m: int | None
    n_pos: int
    front: int
    au: torch.Tensor
    ab: torch.Tensor
    bv: torch.Tensor
    bb: torch.Tensor
    a0: float
    du: float
    b0: float
    dv: float
    hi: int
    wi: int
    hp: int
    wp: int
    unit: float
    step_world: object
    eye: torch.Tensor | None
    spacing: torch.Tensor
    pix_u: torch.Tensor
    pix_v: torch.Tensor
    pix_ok: torch.Tensor
    warp: torch.Tensor
    warp_matrix: torch.Tensor

    @property
    def last(self) -> int:
        return self.n_pos - 1


def _slice_axes(c: int) -> tuple[int, int]:
    """(column axis a, row axis b) of slices perpendicular to index axis ``c``."""
    return {2: (0, 1), 1: (0, 2), 0: (1, 2)}[c]


def _pixel_rays(cam, cols: torch.Tensor, rows: torch.Tensor):
    """World rays (origins, directions), each ``(..., 3)`` float64, through continuous pixel
    coordinates ``cols``, ``rows`` (same shape): the camera's own mapping (see ``Camera.rays``)."""
    k = cam.pixel_matrix(torch.float64)
    x = (cols - k[0, 2]) / k[0, 0]
    y = (rows - k[1, 2]) / k[1, 1]
    right = torch.tensor(cam.right, dtype=torch.float64)
    up = torch.tensor(cam.up, dtype=torch.float64)
    fwd = torch.tensor(cam.forward, dtype=torch.float64)
    eye = torch.tensor(cam.eye, dtype=torch.float64)
    plane = x[..., None] * right + y[..., None] * up
    if cam.orthographic:
        return eye + plane, fwd.expand_as(plane)
    d = plane + fwd
    return eye.expand_as(d), d / torch.linalg.vector_norm(d, dim=-1, keepdim=True)


def _plane_spacing(scene, opts, c: int, d: torch.Tensor) -> tuple[float, int | None, int]:
    """``(dz, m, n_pos)``: slices between sample planes, planes per slice (None unless ``dz = 1/m``)
    and the number of planes, from ``opts.step`` and the view direction ``d`` (index space)."""
    vol = scene.volume
    n_c = vol.dims[c]
    if opts.slice_oversampling is not None:
        m = opts.slice_oversampling
        return 1.0 / m, m, (n_c - 1) * m + 1
    s = torch.tensor(vol.spacing, dtype=torch.float64)
    # world length of the central ray between two slices, in units of the smallest spacing
    per_slice = float(torch.linalg.vector_norm(d * s) / abs(float(d[c]))) / vol.min_spacing
    ratio = per_slice / float(opts.step)
    if not ratio < 2.0 ** 52:   # planes per slice no float64 plane coordinate resolves (or inf)
        raise ValueError(f"step={opts.step:.3g} voxels is below the float64 resolution of the slice "
                         f"coordinate ({ratio:.3g} planes per slice): use a larger step")
    if ratio > 1 + 1e-9:
        m = math.ceil(ratio - 1e-9)
        return 1.0 / m, m, (n_c - 1) * m + 1
    intervals = max(1, math.ceil((n_c - 1) * ratio - 1e-9))   # fewer planes than slices
    if intervals >= n_c - 1:
        return 1.0, 1, n_c
    return (n_c - 1) / intervals, None, intervals + 1


def _homography(src: torch.Tensor, dst: torch.Tensor) -> torch.Tensor:
    """The 3x3 projective map taking 4 points ``src (4, 2)`` to ``dst (4, 2)`` (float64)."""
    rows, rhs = [], []
    for (x, y), (u, v) in zip(src.tolist(), dst.tolist()):
        rows.append([x, y, 1, 0, 0, 0, -u * x, -u * y]); rhs.append(u)
        rows.append([0, 0, 0, x, y, 1, -v * x, -v * y]); rhs.append(v)
    h = torch.linalg.solve(torch.tensor(rows, dtype=torch.float64), torch.tensor(rhs, dtype=torch.float64))
    return torch.cat([h, torch.ones(1, dtype=torch.float64)]).reshape(3, 3)


@dataclass(frozen=True, eq=False)
class _BasePlane:
    """The front slice (the base plane) of a factorization in index space: where world rays meet
    it, and its points in world space. ``c``, ``a``, ``b``: principal and slice axes; ``front``: the
    front slice; ``origin``, ``spacing`` ``(3,)``: the volume's; ``eye``: index-space eye (perspective)
    or None."""
    c: int
    a: int
    b: int
    front: int
    origin: torch.Tensor
    spacing: torch.Tensor
    eye: torch.Tensor | None

    def meet(self, origins, dirs):
        """Rays (world) -> base-plane coordinates (A, B) and whether they meet it going forward."""
        pi = (origins - self.origin) / self.spacing
        di = dirs / self.spacing
        dc = di[..., self.c]
        safe = torch.where(dc.abs() > 1e-300, dc, torch.full_like(dc, 1e-300))
        t = (self.front - pi[..., self.c]) / safe
        ok = dc.abs() > 1e-300
        if self.eye is not None:
            ok = ok & (t > 0)
        return pi[..., self.a] + t * di[..., self.a], pi[..., self.b] + t * di[..., self.b], ok

    def world(self, ai, bi):
        """Base-plane coordinates ``(A, B)`` -> world points ``(..., 3)``."""
        idx = torch.zeros(*ai.shape, 3, dtype=torch.float64)
        idx[..., self.a], idx[..., self.b], idx[..., self.c] = ai, bi, float(self.front)
        return idx * self.spacing + self.origin


def _shear(k, c, a, b, n_c, d, eye):
    """Front slice and the per-plane shear: base point (A, B) -> slice k at
    ``(A·p + qa, B·p + qb)``; ``k`` the planes' slice coordinates ``(n_pos,)``."""
    if eye is None:
        front = 0 if float(d[c]) > 0 else n_c - 1
        p = torch.ones_like(k)
        return front, p, (k - front) * float(d[a] / d[c]), (k - front) * float(d[b] / d[c])
    front = 0 if float(eye[c]) < 0 else n_c - 1
    lam = (k - eye[c]) / (front - eye[c])       # >= 1 behind the front slice
    return front, lam, (1 - lam) * eye[a], (1 - lam) * eye[b]


def _extent(cam, base: _BasePlane, p, qa, qb, n_a, n_b):
    """``(a_lo, a_hi, b_lo, b_hi)`` on the base plane: the union of the slices' footprints
    (extremes at the end slices), clipped to what the final image sees (zoomed-in views need only
    part of the volume)."""
    a_lo = min(float(-qa[i] / p[i]) for i in (0, -1))
    a_hi = max(float((n_a - 1 - qa[i]) / p[i]) for i in (0, -1))
    b_lo = min(float(-qb[i] / p[i]) for i in (0, -1))
    b_hi = max(float((n_b - 1 - qb[i]) / p[i]) for i in (0, -1))
    w, h = cam.width, cam.height
    cc = torch.tensor([-0.5, w - 0.5, -0.5, w - 0.5], dtype=torch.float64)
    rr = torch.tensor([-0.5, -0.5, h - 0.5, h - 0.5], dtype=torch.float64)
    ca, cb, cok = base.meet(*_pixel_rays(cam, cc, rr))
    if bool(cok.all()):
        a_lo, a_hi = max(a_lo, float(ca.min())), min(a_hi, float(ca.max()))
        b_lo, b_hi = max(b_lo, float(cb.min())), min(b_hi, float(cb.max()))
    if not (a_hi > a_lo and b_hi > b_lo):  # the volume is outside the image
        a_hi, b_hi = a_lo + 1.0, b_lo + 1.0
    return a_lo, a_hi, b_lo, b_hi


def _resolution(cam, base: _BasePlane, extent, scale: float):
    """Intermediate pixel size ``(du, dv)`` in index units: an intermediate pixel projects to
    1/scale final pixels along each image axis, measured where the base plane is magnified most
    (the corners and centre of the extent)."""
    a_lo, a_hi, b_lo, b_hi = extent
    aa = torch.tensor([a_lo, a_hi, a_lo, a_hi, (a_lo + a_hi) / 2], dtype=torch.float64)
    bb = torch.tensor([b_lo, b_lo, b_hi, b_hi, (b_lo + b_hi) / 2], dtype=torch.float64)
    eps = 1e-3
    p0 = cam.project(base.world(aa, bb))[..., :2]
    ja = (cam.project(base.world(aa + eps, bb))[..., :2] - p0) / eps     # pixels per index unit along a
    jb = (cam.project(base.world(aa, bb + eps))[..., :2] - p0) / eps
    du = 1.0 / (scale * max(float(torch.linalg.vector_norm(ja, dim=-1).max()), 1e-12))
    dv = 1.0 / (scale * max(float(torch.linalg.vector_norm(jb, dim=-1).max()), 1e-12))
    return du, dv


def _image_origin(cam, base: _BasePlane, extent, du: float, dv: float):
    """``(a0, b0)``: the base-plane point of intermediate pixel (0, 0). Phase: anchored where the
    ray through the image centre meets the base plane, so mirroring the scene mirrors the
    intermediate grid (an anchor at pixel ``(w//2, h//2)`` is off-centre at even sizes). The
    anchor is an intermediate pixel centre, or a boundary between two where the central pixel's
    ray lies half an intermediate pixel from it (even sizes of axis-parallel views): then every
    final pixel's ray hits an intermediate centre, and views whose warp is a translation resample
    nothing in the warp. A margin of whole pixels keeps the warp's stencil inside the image."""
    a_lo, _, b_lo, _ = extent
    w, h = cam.width, cam.height
    centre = _pixel_rays(cam, torch.tensor((w - 1) / 2, dtype=torch.float64),
                         torch.tensor((h - 1) / 2, dtype=torch.float64))
    mid_a, mid_b, mid_ok = base.meet(*centre)
    pix_a, pix_b, pix_ok = base.meet(*_pixel_rays(cam, torch.tensor(float(w // 2), dtype=torch.float64),
                                                  torch.tensor(float(h // 2), dtype=torch.float64)))
    if bool(mid_ok):
        def anchor(mid, pix, size):
            # 0 or 1/2 of a pixel, from |offset| (mirror-invariant) rounded to halves
            half = 0.5 * (round(2 * abs(pix - mid) / size) % 2) if bool(pix_ok) else 0.0
            return mid + half * size
        ma = anchor(float(mid_a), float(pix_a), du)
        mb = anchor(float(mid_b), float(pix_b), dv)
        a0 = ma - (math.ceil((ma - a_lo) / du - 1e-9) + _MARGIN) * du
        b0 = mb - (math.ceil((mb - b_lo) / dv - 1e-9) + _MARGIN) * dv
        return a0, b0
    return a_lo - _MARGIN * du, b_lo - _MARGIN * dv


def _warp(cam, base: _BasePlane, a0, du, b0, dv, hp, wp):
    """The warp: final pixel centres -> intermediate pixel coordinates ``pix_u``, ``pix_v``
    ``(H, W)``, whether each pixel's ray meets the base plane, the ``grid_sample`` grid
    ``(1, H, W, 2)`` and the ``(3, 3)`` matrix (affine, or projective for perspective)."""
    w, h = cam.width, cam.height
    cols = torch.arange(w, dtype=torch.float64)
    rows = torch.arange(h, dtype=torch.float64)
    if base.eye is None:    # orthographic: the map is affine, from three pixels
        pa, pb, _ = base.meet(*_pixel_rays(cam, torch.tensor([0.0, 1.0, 0.0], dtype=torch.float64),
                                           torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64)))
        iu3, iv3 = (pa - a0) / du, (pb - b0) / dv
        matrix = torch.tensor([[iu3[1] - iu3[0], iu3[2] - iu3[0], iu3[0]],
                               [iv3[1] - iv3[0], iv3[2] - iv3[0], iv3[0]], [0.0, 0.0, 1.0]], dtype=torch.float64)
        pix_u = iu3[0] + (iu3[1] - iu3[0]) * cols[None, :] + (iu3[2] - iu3[0]) * rows[:, None]
        pix_v = iv3[0] + (iv3[1] - iv3[0]) * cols[None, :] + (iv3[2] - iv3[0]) * rows[:, None]
        pok = torch.ones(h, w, dtype=torch.bool)
    else:                   # perspective: projective, per pixel
        pa, pb, pok = base.meet(*_pixel_rays(cam, cols[None, :].expand(h, w), rows[:, None].expand(h, w)))
        pix_u, pix_v = (pa - a0) / du, (pb - b0) / dv
        # the image's corners, not its corner pixels' centres: those coincide in an image one
        # pixel wide or tall (a singular system); a projective map is fixed by any four points
        corners = torch.tensor([[-0.5, -0.5], [w - 0.5, -0.5], [-0.5, h - 0.5], [w - 0.5, h - 0.5]],
                               dtype=torch.float64)
        ca_, cb_, _ = base.meet(*_pixel_rays(cam, corners[:, 0], corners[:, 1]))
        matrix = _homography(corners, torch.stack([(ca_ - a0) / du, (cb_ - b0) / dv], -1))
    gx = torch.where(pok, pix_u * (2.0 / (wp - 1)) - 1.0, torch.full_like(pix_u, _FAR))
    gy = torch.where(pok, pix_v * (2.0 / (hp - 1)) - 1.0, torch.full_like(pix_v, _FAR))
    return pix_u, pix_v, pok, torch.stack([gx, gy], -1)[None], matrix


def factorize(scene, opts: ShearWarpOptions) -> _Factor:
    """The shear (per-plane maps), the intermediate image's extent and resolution, and the warp."""
    cam, vol = scene.camera, scene.volume
    c, d, eye = _principal(cam, vol)
    a, b = _slice_axes(c)
    n_c, n_a, n_b = (vol.dims[i] for i in (c, a, b))
    s = torch.tensor(vol.spacing, dtype=torch.float64)
    o = torch.tensor(vol.origin, dtype=torch.float64)
    dz, m, n_pos = _plane_spacing(scene, opts, c, d)
    knobs = "raise step (or lower slice_oversampling), lower the image size or intermediate_scale"
    within_budget(n_pos, opts.max_samples // RAY_SHARE, method="shearwarp", knobs=knobs,
                  what=f"sample planes (at most max_samples // {RAY_SHARE})")
    j = torch.arange(n_pos, dtype=torch.float64)
    k = (j / m if m is not None else j * dz).clamp_(max=n_c - 1)   # slice coordinate of each plane
    front, p, qa, qb = _shear(k, c, a, b, n_c, d, eye)
    base = _BasePlane(c, a, b, front, o, s, eye)
    extent = _extent(cam, base, p, qa, qb, n_a, n_b)
    scale = float(opts.intermediate_scale)
    du, dv = _resolution(cam, base, extent, scale)
    a0, b0 = _image_origin(cam, base, extent, du, dv)
    wi = int(math.ceil((extent[1] - a0) / du - 1e-9)) + 1 + _MARGIN
    hi = int(math.ceil((extent[3] - b0) / dv - 1e-9)) + 1 + _MARGIN
    if wi * hi > (1 << 26):
        raise ValueError(f"shearwarp supports intermediate images up to 2^26 pixels; this view needs "
                         f"{hi}x{wi}: lower intermediate_scale (now {scale}) or frame the volume")
    t = opts.tile
    wp, hp = -(-wi // t) * t, -(-hi // t) * t
    # every plane is resampled over the padded intermediate image, and cached at the slice size
    within_budget(n_pos * max(hp * wp, n_a * n_b), opts.max_samples, method="shearwarp", knobs=knobs,
                  what="resampled plane pixels")
    step_world = None
    if eye is None:   # world distance between planes along every ray
        step_world = float(torch.linalg.vector_norm(d * s) / abs(float(d[c]))) * dz
    pix_u, pix_v, pok, warp, matrix = _warp(cam, base, a0, du, b0, dv, hp, wp)
    # per-plane maps from intermediate pixels to slice coordinates
    return _Factor(c, a, b, n_c, n_a, n_b, dz, m, n_pos, front, p * du, p * a0 + qa, p * dv, p * b0 + qb,
                   a0, du, b0, dv, hi, wi, hp, wp, scene.transfer.unit_distance(vol), step_world, eye, s,
                   pix_u, pix_v, pok, warp, matrix)


def _ray_steps(fac: _Factor, iu: torch.Tensor, iv: torch.Tensor):
    """World distance between planes and the unit direction to the eye of the rays at intermediate
    coordinates ``iu``, ``iv`` (broadcasting to a shape ``S``): ``(float, (3,))`` orthographic,
    ``((S), (3, *S))`` perspective (float64)."""
    if fac.eye is None:
        return None
    eye = fac.eye
    da = fac.a0 + iu * fac.du - eye[fac.a]
    db = fac.b0 + iv * fac.dv - eye[fac.b]
    da, db = torch.broadcast_tensors(da, db)
    dirn = torch.zeros(3, *da.shape, dtype=torch.float64, device=da.device)
    dirn[fac.a], dirn[fac.b] = da, db
    dirn[fac.c] = float(fac.front - eye[fac.c])
    dw = dirn * fac.spacing.reshape(3, *([1] * da.dim()))
    norm = torch.sqrt((dw * dw).sum(0))
    return norm / abs(float(fac.front - eye[fac.c])) * fac.dz, -dw / norm
