"""The shear-warp factorization of a view: principal axis, per-plane shear, intermediate image, warp
(:func:`factorize`)."""
from __future__ import annotations

import math
from dataclasses import dataclass, replace

import torch

from ..._validate import RAY_SHARE, within_budget
from .options import _FAR, _principal, ShearWarpOptions

# intermediate pixels kept around the volume's footprint: the bicubic warp's stencil reaches 2
_MARGIN = 2


@dataclass(frozen=True, eq=False)
class _Factor:
    """Geometry of one frame's factorization, built complete by :func:`factorize` (index space;
    tensors float64 except ``final_meets_base``; :meth:`to` moves them to a device).

    Sample planes sit at slice coordinate ``z_j = j·plane_spacing`` along the slice axis (``j = 0
    .. planes - 1``; the first and last plane are the volume's end slices). Plane ``j`` is sampled
    at slice column ``column_scale[j]·iu + column_offset[j]`` and slice row ``row_scale[j]·iv +
    row_offset[j]`` for intermediate pixel ``(iv, iu)``: both affine in ``j`` along a ray.
    Intermediate pixel ``(iv, iu)`` is the ray through the base-plane point ``(base_column0 +
    iu·column_step, base_row0 + iv·row_step)`` (slice coordinates on the front slice).

    Shape:
        column_scale, column_offset, row_scale, row_offset: ``(planes,)``.
        spacing: ``(3,)``; eye_index: ``(3,)`` or None.
        warp_matrix: ``(3, 3)``; warp_affine: ``(2, 3)`` or None.
        final_iu, final_iv, final_meets_base (properties): ``(H, W)`` of the final image; warp_grid
        (property): ``(1, H, W, 2)``; :meth:`final_coords` gives the first three for a block of pixels.

    Fields:
        slice_axis: the principal axis (index axis 0, 1, 2 = x, y, z) the slices are perpendicular to.
        column_axis, row_axis: the index axes along a slice's columns and rows (the intermediate
            image's ``iu`` and ``iv`` directions).
        slices, slice_columns, slice_rows: the volume's samples along those three axes.
        plane_spacing: slices between consecutive sample planes (``1 / planes_per_slice``, or > 1
            for steps longer than a slice).
        planes_per_slice: ``m`` when ``plane_spacing = 1/m`` (the in-between planes interpolated
            between two slices), else None.
        planes: number of sample planes.
        front_slice: the end slice nearest the eye (0 or ``slices - 1``): the base plane.
        column_scale, column_offset, row_scale, row_offset: the per-plane maps from intermediate
            pixel coordinates to slice coordinates (the shear; perspective also scales).
        base_column0, base_row0: the base-plane point of intermediate pixel (0, 0).
        column_step, row_step: an intermediate pixel's size along the slice's columns and rows, in
            index units.
        intermediate_height, intermediate_width: the intermediate image's pixels (the volume's
            footprint and the warp's margin).
        padded_height, padded_width: the same rounded up to whole tiles (the planes are composited
            over the padded image).
        opacity_unit: the TF's opacity unit distance (world units).
        world_step: world distance between planes along every ray (orthographic), None for
            perspective (per ray: :func:`_ray_steps`).
        eye_index: the eye in index space (perspective), None for orthographic cameras.
        spacing: the volume's spacing per index axis.
        warp_matrix: ``(iu, iv, 1) ~ M·(col, row, 1)``, affine or projective.
        warp_affine: orthographic views: ``(iu, iv) = A[:, 0] + A[:, 1]·col + A[:, 2]·row`` (the
            warp from three pixels' rays); None for perspective views (per pixel, from the rays).
        camera, base_plane: the view and the front slice (:class:`_BasePlane`) the per-pixel maps
            are computed from.
        device: where :meth:`final_coords` returns the per-pixel maps (set by :meth:`to`).

    Per final pixel, computed on demand for a block of pixels (:meth:`final_coords`; the properties
    give the whole image, not kept): ``final_iu, final_iv``, its centre in intermediate pixel coordinates
    (where its ray meets the base plane); ``final_meets_base``, whether its ray meets the base
    plane going forward; ``warp_grid``, ``final_iu, final_iv`` normalized for ``grid_sample``
    over the padded image (align_corners=True), far outside where the ray does not meet the base
    plane. A 4096² image's maps in float64 are 0.5 GiB: the renderer takes them band by band.
    """
    slice_axis: int
    column_axis: int
    row_axis: int
    slices: int
    slice_columns: int
    slice_rows: int
    plane_spacing: float
    planes_per_slice: int | None
    planes: int
    front_slice: int
    column_scale: torch.Tensor
    column_offset: torch.Tensor
    row_scale: torch.Tensor
    row_offset: torch.Tensor
    base_column0: float
    column_step: float
    base_row0: float
    row_step: float
    intermediate_height: int
    intermediate_width: int
    padded_height: int
    padded_width: int
    opacity_unit: float
    world_step: float | None
    eye_index: torch.Tensor | None
    spacing: torch.Tensor
    warp_matrix: torch.Tensor
    warp_affine: torch.Tensor | None
    camera: object
    base_plane: _BasePlane
    device: torch.device | str = "cpu"

    @property
    def last_plane(self) -> int:
        """Index of the last sample plane."""
        return self.planes - 1

    def plane_slice(self, j: torch.Tensor) -> torch.Tensor:
        """Slice coordinate of planes ``j`` (float64, any shape): ``j·plane_spacing``, computed as
        ``j / planes_per_slice`` where that is whole, clamped to the last slice against rounding."""
        return _plane_slice(j, self.planes_per_slice, self.plane_spacing, self.slices)

    def to(self, device) -> "_Factor":
        """A copy whose per-plane maps and index-space vectors live on ``device``, and whose
        per-pixel maps are returned there (``warp_matrix`` stays where it is: it is only reported)."""
        moved = ("column_scale", "column_offset", "row_scale", "row_offset", "spacing")
        changes = {name: getattr(self, name).to(device) for name in moved}
        if self.eye_index is not None:
            changes["eye_index"] = self.eye_index.to(device)
        return replace(self, device=torch.device(device), **changes)

    def final_coords(self, y0: int, y1: int, x0: int = 0, x1: int | None = None):
        """``iu, iv (y1 - y0, x1 - x0)`` float64 and ``meets`` (bool, the same shape) of the final
        pixels in rows ``y0 .. y1 - 1`` and columns ``x0 .. x1 - 1`` (all by default; see the
        class), on ``device``; not kept."""
        iu, iv, ok = _final_coords(self.camera, self.base_plane, self.warp_affine, self.base_column0,
                                   self.column_step, self.base_row0, self.row_step, y0, y1, x0, x1)
        dev = self.device
        return iu.to(dev), iv.to(dev), ok.to(dev)

    @property
    def final_iu(self) -> torch.Tensor:
        """``(H, W)``: every final pixel's ``iu`` (see the class)."""
        return self.final_coords(0, self.camera.height)[0]

    @property
    def final_iv(self) -> torch.Tensor:
        """``(H, W)``: every final pixel's ``iv``."""
        return self.final_coords(0, self.camera.height)[1]

    @property
    def final_meets_base(self) -> torch.Tensor:
        """``(H, W)`` bool: whether every final pixel's ray meets the base plane going forward."""
        return self.final_coords(0, self.camera.height)[2]

    @property
    def warp_grid(self) -> torch.Tensor:
        """``(1, H, W, 2)`` float64: the whole image's ``grid_sample`` grid over the padded image."""
        iu, iv, ok = self.final_coords(0, self.camera.height)
        gx = torch.where(ok, iu * (2.0 / (self.padded_width - 1)) - 1.0, torch.full_like(iu, _FAR))
        gy = torch.where(ok, iv * (2.0 / (self.padded_height - 1)) - 1.0, torch.full_like(iv, _FAR))
        return torch.stack([gx, gy], -1)[None]


def _plane_slice(j: torch.Tensor, m: int | None, dz: float, n_c: int) -> torch.Tensor:
    """Slice coordinate of planes ``j`` (float64): ``j / m`` (m planes per slice) or ``j·dz``,
    clamped to the last slice ``n_c - 1``."""
    return (j / m if m is not None else j * dz).clamp(max=n_c - 1)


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
    p = cam.project(base.world(torch.cat([aa, aa + eps, aa]), torch.cat([bb, bb, bb + eps])))[..., :2]
    p0 = p[:5]
    ja = (p[5:10] - p0) / eps     # pixels per index unit along a
    jb = (p[10:] - p0) / eps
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
    # the image centre and pixel (w // 2, h // 2)
    pts_a, pts_b, pts_ok = base.meet(*_pixel_rays(cam, torch.tensor([(w - 1) / 2, float(w // 2)], dtype=torch.float64),
                                                  torch.tensor([(h - 1) / 2, float(h // 2)], dtype=torch.float64)))
    (mid_a, pix_a), (mid_b, pix_b), (mid_ok, pix_ok) = pts_a, pts_b, pts_ok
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


def _warp(cam, base: _BasePlane, a0, du, b0, dv):
    """The warp's ``(3, 3)`` matrix (final pixel -> intermediate pixel, affine or projective for
    perspective) and, orthographic, its affine coefficients ``(2, 3)`` (None for perspective)."""
    w, h = cam.width, cam.height
    if base.eye is None:    # orthographic: the map is affine, from three pixels
        pa, pb, _ = base.meet(*_pixel_rays(cam, torch.tensor([0.0, 1.0, 0.0], dtype=torch.float64),
                                           torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64)))
        iu3, iv3 = (pa - a0) / du, (pb - b0) / dv
        matrix = torch.tensor([[iu3[1] - iu3[0], iu3[2] - iu3[0], iu3[0]],
                               [iv3[1] - iv3[0], iv3[2] - iv3[0], iv3[0]], [0.0, 0.0, 1.0]], dtype=torch.float64)
        affine = torch.stack([torch.stack([iu3[0], iu3[1] - iu3[0], iu3[2] - iu3[0]]),
                              torch.stack([iv3[0], iv3[1] - iv3[0], iv3[2] - iv3[0]])])
        return matrix, affine
    # the image's corners, not its corner pixels' centres: those coincide in an image one
    # pixel wide or tall (a singular system); a projective map is fixed by any four points
    corners = torch.tensor([[-0.5, -0.5], [w - 0.5, -0.5], [-0.5, h - 0.5], [w - 0.5, h - 0.5]],
                           dtype=torch.float64)
    ca_, cb_, _ = base.meet(*_pixel_rays(cam, corners[:, 0], corners[:, 1]))
    return _homography(corners, torch.stack([(ca_ - a0) / du, (cb_ - b0) / dv], -1)), None


def _final_coords(cam, base: _BasePlane, affine, a0, du, b0, dv, y0: int, y1: int, x0: int = 0,
                  x1: int | None = None):
    """Final pixel centres of rows ``y0 .. y1 - 1`` and columns ``x0 .. x1 - 1`` (all by default)
    -> intermediate pixel coordinates ``pix_u``, ``pix_v`` ``(y1 - y0, x1 - x0)`` float64 and
    whether each pixel's ray meets the base plane (bool)."""
    x1 = cam.width if x1 is None else x1
    cols = torch.arange(x0, x1, dtype=torch.float64)
    rows = torch.arange(y0, y1, dtype=torch.float64)
    if affine is not None:  # orthographic
        pix_u = affine[0, 0] + affine[0, 1] * cols[None, :] + affine[0, 2] * rows[:, None]
        pix_v = affine[1, 0] + affine[1, 1] * cols[None, :] + affine[1, 2] * rows[:, None]
        return pix_u, pix_v, torch.ones(y1 - y0, x1 - x0, dtype=torch.bool)
    shape = (y1 - y0, x1 - x0)
    pa, pb, pok = base.meet(*_pixel_rays(cam, cols[None, :].expand(shape), rows[:, None].expand(shape)))
    return (pa - a0) / du, (pb - b0) / dv, pok


def factorize(scene, opts: ShearWarpOptions, *, principal=None) -> _Factor:
    """The shear (per-plane maps), the intermediate image's extent and resolution, and the warp.
    ``principal``: :func:`.options._principal` of the scene's view where the caller has it."""
    cam, vol = scene.camera, scene.volume
    c, d, eye = _principal(cam, vol) if principal is None else principal
    a, b = _slice_axes(c)
    n_c, n_a, n_b = (vol.dims[i] for i in (c, a, b))
    s = torch.tensor(vol.spacing, dtype=torch.float64)
    o = torch.tensor(vol.origin, dtype=torch.float64)
    dz, m, n_pos = _plane_spacing(scene, opts, c, d)
    knobs = "raise step (or lower slice_oversampling), lower the image size or intermediate_scale"
    within_budget(n_pos, opts.max_samples // RAY_SHARE, method="shearwarp", knobs=knobs,
                  what=f"sample planes (at most max_samples // {RAY_SHARE})")
    j = torch.arange(n_pos, dtype=torch.float64)
    k = _plane_slice(j, m, dz, n_c)                # slice coordinate of each plane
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
    matrix, affine = _warp(cam, base, a0, du, b0, dv)
    # per-plane maps from intermediate pixels to slice coordinates
    return _Factor(slice_axis=c, column_axis=a, row_axis=b, slices=n_c, slice_columns=n_a, slice_rows=n_b,
                   plane_spacing=dz, planes_per_slice=m, planes=n_pos, front_slice=front,
                   column_scale=p * du, column_offset=p * a0 + qa, row_scale=p * dv, row_offset=p * b0 + qb,
                   base_column0=a0, column_step=du, base_row0=b0, row_step=dv,
                   intermediate_height=hi, intermediate_width=wi, padded_height=hp, padded_width=wp,
                   opacity_unit=scene.transfer.unit_distance(vol), world_step=step_world, eye_index=eye,
                   spacing=s, warp_matrix=matrix, warp_affine=affine, camera=cam, base_plane=base)


def _ray_steps(fac: _Factor, iu: torch.Tensor, iv: torch.Tensor):
    """World distance between planes and the unit direction to the eye of the rays at intermediate
    coordinates ``iu``, ``iv`` (broadcasting to a shape ``S``): ``(float, (3,))`` orthographic,
    ``((S), (3, *S))`` perspective (float64)."""
    if fac.eye_index is None:
        return None
    eye = fac.eye_index
    da = fac.base_column0 + iu * fac.column_step - eye[fac.column_axis]
    db = fac.base_row0 + iv * fac.row_step - eye[fac.row_axis]
    da, db = torch.broadcast_tensors(da, db)
    dirn = torch.zeros(3, *da.shape, dtype=torch.float64, device=da.device)
    dirn[fac.column_axis], dirn[fac.row_axis] = da, db
    dirn[fac.slice_axis] = float(fac.front_slice - eye[fac.slice_axis])
    dw = dirn * fac.spacing.reshape(3, *([1] * da.dim()))
    norm = torch.sqrt((dw * dw).sum(0))
    return norm / abs(float(fac.front_slice - eye[fac.slice_axis])) * fac.plane_spacing, -dw / norm
