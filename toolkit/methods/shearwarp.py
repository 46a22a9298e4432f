"""Shear-warp factorization (Lacroute & Levoy 1994): a hybrid of object and image order.

The viewing transform is factored into a *shear* of the volume's slices and a 2-D *warp*:

1. Principal axis ``c``: the volume axis most parallel to the view direction in index space
   (``argmax |forward / spacing|``), so consecutive slices perpendicular to it are crossed at most
   one voxel apart sideways. The slices' own axes ``a`` (columns) and ``b`` (rows) span the
   *intermediate image*, which lies on the front slice (the base plane).
2. Shear: every intermediate pixel is one viewing ray; it meets sample plane ``j`` at
   ``(a, b) = (au[j]·iu + ab[j], bv[j]·iv + bb[j])`` — a per-plane translation (orthographic) or a
   translation and scale (perspective). All planes of a chunk are resampled by ONE batched bilinear
   2-D ``grid_sample`` (input ``(K, C, n_b, n_a)``, grid ``(K, rows, cols, 2)``): the vectorized,
   threaded fast path in torch.
3. Classification and compositing in the intermediate image, plane by plane front to back
   (alpha), or as order-independent reductions (mip, minip, average, xray).
4. Warp: one ``grid_sample`` (bicubic by default) maps the intermediate image (premultiplied
   colour and opacity) to the final image; affine for orthographic cameras, projective for
   perspective ones.

Sampling along the rays. Sample planes sit ``dz`` slices apart (``dz = 1/m`` with ``m`` planes per
slice, the in-between planes interpolated linearly from their two slices — trilinear
reconstruction; or ``dz > 1`` for steps longer than a slice), chosen from ``step`` so that the
distance between samples along the central ray is at most ``step`` (in units of the smallest
spacing, as in the ray caster). Each ray is clipped to the volume's box exactly: in plane units
its segment is ``[s_in, s_out]``. It samples the planes whose interval ``[j - 1/2, j + 1/2]``
(halved at the end slices: the trapezoid rule) lies inside the segment — the same planes for all
rays of a column of the intermediate image along one slice axis and of a row along the other, so
the test is free — and the two leftover pieces at its ends, each shorter than a plane step, are
one sample each, weighted by its length and taken where the ray enters (leaves) the box: a point
on a face, reconstructed exactly there (bilinearly on the face's own grid), as the ray caster
clamps its end samples into the segment. These end samples are the rays' first and last, so they
are classified for the whole image at once and composited before and after the planes. The
weights add up to the exact segment length (a homogeneous medium obeys Beer-Lambert for every
ray), and a ray that clips an edge or corner of the box between two planes still gets its
samples.

Silhouettes. The warp interpolates between intermediate rays; where its stencil reaches a ray that
misses the box, interpolation would blend the volume with the background. Those final pixels
(a band along the box's outline) are rendered as exact rays through the same sample planes
instead, and pixels whose own ray misses the box stay empty: the outline is as sharp as a ray
caster's.

Work is organised in tiles of the intermediate image: per chunk of planes only the tiles that the
chunk's non-transparent cells project onto (empty-space skipping, the torch analogue of Lacroute's
run-length encoding: a summed-area table of non-transparent cells per chunk, cached per TF) and
whose pixels are not yet opaque (early ray termination) are resampled. The tiles are processed in
groups of about ``_GROUP_SAMPLES`` samples, which bounds memory whatever the image size.

Classification. Post-classification with a value-only TF (1-D, fuzzy) uses a lookup table over the
volume's value range (``lut_bins`` bins, nearest bin) of opacity-weighted colour and transmittance
that already includes the frame's opacity correction: one gather per sample. Any other TF (2-D
Levoy, label, curvature, region of interest, style) is evaluated per sample from the resampled
fields it needs (value, central-difference gradient, Hessian, nearest labels, position, eye-space
normal), as the ray caster does. Pre-classification resamples RGBA classified on the grid.

Shading (``scene.shading``): the central-difference gradient (``reconstruction.grid_gradient``)
is resampled with the slices and normalized per sample, as the ray caster does; the headlight is
``-forward`` (orthographic) or the direction to the eye of each ray (perspective).

``RenderResult.extras``: the intermediate image and the factorization (see
:func:`render`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F

from .. import reconstruction as rec
from ..classify import classify_grid, hessian_from_planes, tf_inputs
from ..compositing import MIP, T_FLOOR, Alpha, Average, MinIP, XRay, classify_profile, on_background
from ..plan import plan as make_plan
from ..shading import headlight_cos
from ..transfer import TransferFunction1D, corrected_opacity_from_log, log_transmittance
from . import MethodSpec, register

CLASSIFICATIONS = ("post", "pre")
WARPS = ("bilinear", "bicubic")
SUPPORTED_OPERATORS = ("alpha", "mip", "minip", "average", "xray")
_OPERATOR_TYPES = (Alpha, MIP, MinIP, Average, XRay)
# a normalized grid coordinate far outside [-1, 1]: with zero padding every tap reads 0 (the
# sentinel of "no sample here": LUT index 0 is transparent, pre-classified RGBA 0 is transparent)
_FAR = -16.0
# samples resampled per batched grid_sample call (the working set; never changes the image)
_GROUP_SAMPLES = 1 << 21
# cache the oversampled sample planes up to this many elements (1 GiB of float32)
_PLANES_MAX = 1 << 28
# a ray parallel to a slice axis lies inside the slab when within this of its faces (index units)
_TOL = 1e-6
# intermediate pixels kept around the volume's footprint: the bicubic warp's stencil reaches 2
_MARGIN = 2
_AXES = "xyz"


@dataclass(frozen=True)
class ShearWarpOptions:
    """Knobs of the shear-warp renderer.

    step: the largest distance between samples along the rays, in units of the smallest spacing
        (as the ray caster's ``step``). The sample planes are ``dz`` slices apart: ``m =
        ceil(d / step)`` planes per slice when a slice is ``d`` apart along the central ray
        (``d = spacing_c / (|cos θ|·min_spacing)``, θ between the ray and the principal axis), or
        several slices apart when ``step > d``. The default 0.7 gives 2 planes per slice for views
        up to 44° off the principal axis (samples 0.5-0.7 apart) and 3 beyond (0.47-0.58), the
        ballpark of the ray caster's 0.5: thin features (nested shells at 48³) and narrow TF peaks
        (Marschner–Lobb) reach SSIM >= 0.97 against the reference, where one sample per slice
        (1.0-1.73 apart) gives 0.93-0.97. The in-between planes are cached per volume, so each
        costs what a slice does. A 256³ → 512² frame (30°/20°, 2 shared cores) takes 0.75-1.7x
        the time of VTK's fixed-point caster at sample distance 0.5 (Gaussian blob 0.75x,
        Marschner–Lobb 1.15x unshaded and 1.3x shaded, nested shells 1.7x); with
        ``slice_oversampling=1`` 0.55-1.2x. Lower ``step`` for accuracy (0.5: m = 2..4).
    slice_oversampling: planes per slice spacing, overriding ``step``: 1 is classic shear-warp
        (one bilinear sample per slice); m > 1 inserts m - 1 planes linearly interpolated between
        neighbouring slices (trilinear reconstruction); m times the work.
    intermediate_scale: intermediate-image pixels per final pixel along each image axis (the
        intermediate pixel's projection is ``1 / intermediate_scale`` final pixels). 1.0 keeps the
        final image as sharp as a ray caster's up to the warp's interpolation; 2.0 is sharper and
        ~4x the work; below 1 is faster and blurrier.
    warp: interpolation of the warp, "bicubic" (default: sharper; views whose warp rotates the
        intermediate image lose less detail) or "bilinear" (classic).
    classification: "post" (resample the fields, classify per sample; any TF) or "pre" (classify
        the grid once, resample RGBA; alpha compositing, TFs of view-independent fields).
    early_termination: stop compositing a tile of the intermediate image once all its pixels reach
        this opacity (lecture slide 39), or None to composite every plane.
    skip_empty: resample only tiles onto which non-transparent cells of the chunk project (alpha,
        with a value-only TF or pre-classification).
    chunk_slices: planes resampled by one batched ``grid_sample`` (memory and the granularity of
        skipping and termination; never the image).
    tile: side of the intermediate-image tiles, in pixels (granularity of skipping; not the image).
    lut_bins: bins of the post-classification lookup table (nearest bin; value-only TFs) over the
        volume's value range; None: 4096 bins across the TF's domain (4096 to 65536 in all). A
        small table stays in cache: the lookup is a large part of the frame.
    """
    step: float = 0.7
    slice_oversampling: int | None = None
    intermediate_scale: float = 1.0
    warp: str = "bicubic"
    classification: str = "post"
    early_termination: float | None = 0.999
    skip_empty: bool = True
    chunk_slices: int = 16
    tile: int = 16
    lut_bins: int | None = None

    def __post_init__(self):
        st = float(self.step)
        if not (math.isfinite(st) and st > 0):
            raise ValueError(f"step must be a positive number of voxels, got {self.step}")
        s = float(self.intermediate_scale)
        if not (math.isfinite(s) and 0.05 <= s <= 8):
            raise ValueError(f"intermediate_scale must lie in [0.05, 8], got {self.intermediate_scale}")
        if self.warp not in WARPS:
            raise ValueError(f"warp must be one of {', '.join(WARPS)}; got {self.warp!r}")
        if self.classification not in CLASSIFICATIONS:
            raise ValueError(f"classification must be one of {', '.join(CLASSIFICATIONS)}; "
                             f"got {self.classification!r}")
        if self.early_termination is not None and not (0 < float(self.early_termination) <= 1):
            raise ValueError(f"early_termination must lie in (0, 1] or be None, got {self.early_termination}")
        if not isinstance(self.skip_empty, bool):
            raise ValueError(f"skip_empty must be True or False, got {self.skip_empty!r}")
        for name, lo in (("chunk_slices", 1), ("tile", 2), ("lut_bins", 2), ("slice_oversampling", 1)):
            v = getattr(self, name)
            if name in ("lut_bins", "slice_oversampling") and v is None:
                continue
            if isinstance(v, bool) or not isinstance(v, int) or v < lo:
                raise ValueError(f"{name} must be an integer >= {lo}, got {v!r}")


# -- what is supported ------------------------------------------------------------------------------
def supports(scene, options: ShearWarpOptions) -> None:
    op, tf, vol = scene.compositing, scene.transfer, scene.volume
    if type(op) not in _OPERATOR_TYPES:
        raise ValueError(f"shearwarp supports compositing {', '.join(SUPPORTED_OPERATORS)}; got {op.name!r}")
    if isinstance(op, Alpha):
        if options.classification == "pre" and "normal_eye" in tf.needs:
            raise ValueError(f"classification='pre' supports TFs of view-independent fields; "
                             f"{type(tf).__name__} needs eye-space normals: use classification='post'")
    else:
        if options.classification != "post":
            raise ValueError(f"classification={options.classification!r} applies to alpha compositing; "
                             f"{op.name} classifies the reduced profile")
        if not isinstance(op, XRay) and not isinstance(tf, TransferFunction1D):
            raise ValueError(f"{op.name} compositing maps the profile through a 1-D value TF; "
                             f"{type(tf).__name__} is supported with alpha compositing only")
    if min(vol.dims) < 2:
        raise ValueError(f"shearwarp needs at least 2 samples along every axis, got dims {vol.dims}")
    _principal(scene.camera, vol)  # raises for views it cannot factor


def _box_corners(vol) -> torch.Tensor:
    lo, hi = vol.bounds
    corners = [[(hi if (i >> a) & 1 else lo)[a] for a in range(3)] for i in range(8)]
    return torch.tensor(corners, dtype=torch.float64)


def _principal(cam, vol):
    """Principal axis, the view direction in index space ``(3,)`` and the eye in index space (None
    for orthographic cameras); None when the whole volume lies behind the camera (nothing to
    draw). Raises ValueError for views the factorization cannot handle."""
    s = torch.tensor(vol.spacing, dtype=torch.float64)
    o = torch.tensor(vol.origin, dtype=torch.float64)
    depth = cam.project(_box_corners(vol))[:, 2]
    limit = cam.near if cam.orthographic else max(cam.near, 0.0)
    if float(depth.max()) < limit:
        return None
    if cam.orthographic:
        if float(depth.min()) < cam.near:
            raise ValueError("shearwarp needs the whole volume in front of the camera: the eye plane "
                             f"(near={cam.near}) cuts the volume's box")
        d = torch.tensor(cam.forward, dtype=torch.float64) / s
        c = int(d.abs().argmax())
        return c, d, None
    eye = (torch.tensor(cam.eye, dtype=torch.float64) - o) / s
    if float(depth.min()) <= max(cam.near, 0.0):
        raise ValueError("shearwarp needs the whole volume in front of the camera: the eye or the "
                         f"near plane (near={cam.near}) lies inside the volume's box")
    centre = (vol.center - o) / s
    d = centre - eye
    c = int(d.abs().argmax())
    n_c = vol.dims[c]
    if not (float(eye[c]) < 0 or float(eye[c]) > n_c - 1):
        raise ValueError(f"shearwarp perspective needs the eye outside the volume's slab along the "
                         f"principal axis {_AXES[c]} (index {float(eye[c]):.3g} lies in [0, {n_c - 1}])")
    return c, d, eye


# -- the factorization ---------------------------------------------------------------------------------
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


def factorize(scene, opts: ShearWarpOptions) -> _Factor:
    """The shear (per-plane maps), the intermediate image's extent and resolution, and the warp."""
    cam, vol = scene.camera, scene.volume
    c, d, eye = _principal(cam, vol)
    a, b = _slice_axes(c)
    dims = vol.dims
    n_c, n_a, n_b = dims[c], dims[a], dims[b]
    s = torch.tensor(vol.spacing, dtype=torch.float64)
    o = torch.tensor(vol.origin, dtype=torch.float64)
    dz, m, n_pos = _plane_spacing(scene, opts, c, d)
    j = torch.arange(n_pos, dtype=torch.float64)
    k = (j / m if m is not None else j * dz).clamp_(max=n_c - 1)   # slice coordinate of each plane
    if eye is None:
        front = 0 if float(d[c]) > 0 else n_c - 1
        # base point (A, B) on the front slice -> slice k: (A + (k - front)·sh_a, B + (k - front)·sh_b)
        p = torch.ones_like(k)
        qa = (k - front) * float(d[a] / d[c])
        qb = (k - front) * float(d[b] / d[c])
    else:
        front = 0 if float(eye[c]) < 0 else n_c - 1
        lam = (k - eye[c]) / (front - eye[c])       # >= 1 behind the front slice
        p = lam
        qa = (1 - lam) * eye[a]
        qb = (1 - lam) * eye[b]

    def base_of(origins, dirs):
        """Rays (world) -> base-plane coordinates (A, B) and whether they meet it going forward."""
        pi = (origins - o) / s
        di = dirs / s
        dc = di[..., c]
        safe = torch.where(dc.abs() > 1e-300, dc, torch.full_like(dc, 1e-300))
        t = (front - pi[..., c]) / safe
        ok = dc.abs() > 1e-300
        if eye is not None:
            ok = ok & (t > 0)
        return pi[..., a] + t * di[..., a], pi[..., b] + t * di[..., b], ok

    # extent on the base plane: the union of the slices' footprints (extremes at the end slices) ...
    a_lo = min(float(-qa[i] / p[i]) for i in (0, -1))
    a_hi = max(float((n_a - 1 - qa[i]) / p[i]) for i in (0, -1))
    b_lo = min(float(-qb[i] / p[i]) for i in (0, -1))
    b_hi = max(float((n_b - 1 - qb[i]) / p[i]) for i in (0, -1))
    # ... clipped to what the final image sees (zoomed-in views need only part of the volume)
    w, h = cam.width, cam.height
    cc = torch.tensor([-0.5, w - 0.5, -0.5, w - 0.5], dtype=torch.float64)
    rr = torch.tensor([-0.5, -0.5, h - 0.5, h - 0.5], dtype=torch.float64)
    ca, cb, cok = base_of(*_pixel_rays(cam, cc, rr))
    if bool(cok.all()):
        a_lo, a_hi = max(a_lo, float(ca.min())), min(a_hi, float(ca.max()))
        b_lo, b_hi = max(b_lo, float(cb.min())), min(b_hi, float(cb.max()))
    if not (a_hi > a_lo and b_hi > b_lo):  # the volume is outside the image
        a_hi, b_hi = a_lo + 1.0, b_lo + 1.0

    # resolution: an intermediate pixel projects to 1/scale final pixels along each image axis,
    # measured where the base plane is magnified most (the corners and centre of the extent)
    aa = torch.tensor([a_lo, a_hi, a_lo, a_hi, (a_lo + a_hi) / 2], dtype=torch.float64)
    bb_ = torch.tensor([b_lo, b_lo, b_hi, b_hi, (b_lo + b_hi) / 2], dtype=torch.float64)

    def world(ai, bi):
        idx = torch.zeros(*ai.shape, 3, dtype=torch.float64)
        idx[..., a], idx[..., b], idx[..., c] = ai, bi, float(front)
        return idx * s + o

    eps = 1e-3
    p0 = cam.project(world(aa, bb_))[..., :2]
    ja = (cam.project(world(aa + eps, bb_))[..., :2] - p0) / eps     # pixels per index unit along a
    jb = (cam.project(world(aa, bb_ + eps))[..., :2] - p0) / eps
    scale = float(opts.intermediate_scale)
    du = 1.0 / (scale * max(float(torch.linalg.vector_norm(ja, dim=-1).max()), 1e-12))
    dv = 1.0 / (scale * max(float(torch.linalg.vector_norm(jb, dim=-1).max()), 1e-12))
    # phase: the central final pixel's ray hits an intermediate pixel centre, so views whose warp
    # is a translation (axis-parallel views) resample nothing in the warp; a margin of whole
    # pixels keeps the warp's stencil inside the image
    mid_a, mid_b, mid_ok = base_of(*_pixel_rays(cam, torch.tensor(float(w // 2), dtype=torch.float64),
                                                torch.tensor(float(h // 2), dtype=torch.float64)))
    if bool(mid_ok):
        a0 = float(mid_a) - (math.ceil((float(mid_a) - a_lo) / du - 1e-9) + _MARGIN) * du
        b0 = float(mid_b) - (math.ceil((float(mid_b) - b_lo) / dv - 1e-9) + _MARGIN) * dv
    else:
        a0, b0 = a_lo - _MARGIN * du, b_lo - _MARGIN * dv
    wi = int(math.ceil((a_hi - a0) / du - 1e-9)) + 1 + _MARGIN
    hi = int(math.ceil((b_hi - b0) / dv - 1e-9)) + 1 + _MARGIN
    if wi * hi > (1 << 26):
        raise ValueError(f"shearwarp supports intermediate images up to 2^26 pixels; this view needs "
                         f"{hi}x{wi}: lower intermediate_scale (now {scale}) or frame the volume")
    t = opts.tile
    wp, hp = -(-wi // t) * t, -(-hi // t) * t

    # per-plane maps from intermediate pixels to slice coordinates
    au, ab = p * du, p * a0 + qa
    bv, bb = p * dv, p * b0 + qb
    unit = scene.transfer.unit_distance(vol)
    step_world = None
    if eye is None:   # world distance between planes along every ray
        step_world = float(torch.linalg.vector_norm(d * s) / abs(float(d[c]))) * dz

    # the warp: final pixel centres -> intermediate pixel coordinates
    cols = torch.arange(w, dtype=torch.float64)
    rows = torch.arange(h, dtype=torch.float64)
    if eye is None:    # orthographic: the map is affine, from three pixels
        pa, pb, _ = base_of(*_pixel_rays(cam, torch.tensor([0.0, 1.0, 0.0], dtype=torch.float64),
                                         torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64)))
        iu3, iv3 = (pa - a0) / du, (pb - b0) / dv
        matrix = torch.tensor([[iu3[1] - iu3[0], iu3[2] - iu3[0], iu3[0]],
                               [iv3[1] - iv3[0], iv3[2] - iv3[0], iv3[0]], [0.0, 0.0, 1.0]], dtype=torch.float64)
        pix_u = iu3[0] + (iu3[1] - iu3[0]) * cols[None, :] + (iu3[2] - iu3[0]) * rows[:, None]
        pix_v = iv3[0] + (iv3[1] - iv3[0]) * cols[None, :] + (iv3[2] - iv3[0]) * rows[:, None]
        pok = torch.ones(h, w, dtype=torch.bool)
    else:              # perspective: projective, per pixel
        pa, pb, pok = base_of(*_pixel_rays(cam, cols[None, :].expand(h, w), rows[:, None].expand(h, w)))
        pix_u, pix_v = (pa - a0) / du, (pb - b0) / dv
        corners = torch.tensor([[0.0, 0.0], [w - 1.0, 0.0], [0.0, h - 1.0], [w - 1.0, h - 1.0]], dtype=torch.float64)
        ca_, cb_, _ = base_of(*_pixel_rays(cam, corners[:, 0], corners[:, 1]))
        matrix = _homography(corners, torch.stack([(ca_ - a0) / du, (cb_ - b0) / dv], -1))
    gx = torch.where(pok, pix_u * (2.0 / (wp - 1)) - 1.0, torch.full_like(pix_u, _FAR))
    gy = torch.where(pok, pix_v * (2.0 / (hp - 1)) - 1.0, torch.full_like(pix_v, _FAR))
    warp = torch.stack([gx, gy], -1)[None]
    return _Factor(c, a, b, n_c, n_a, n_b, dz, m, n_pos, front, au, ab, bv, bb, a0, du, b0, dv, hi, wi, hp, wp,
                   unit, step_world, eye, s, pix_u, pix_v, pok, warp, matrix)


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


# -- rays: their segments in the box and their end samples ----------------------------------------
def _axis_range(fac: _Factor, axis: str, pix: torch.Tensor):
    """Where rays at intermediate coordinate ``pix`` (columns for ``axis`` "a", rows for "b"; any
    shape) lie inside the slices along that axis, all shaped like ``pix``: the plane-unit range
    ``(lo, hi)`` (float64), the first and last plane ``(first, last)`` (int64) whose interval
    ``[j - 1/2, j + 1/2] ∩ [0, L]`` lies within it, and the ray's slice coordinate at plane 0
    and per plane (``pos(j) = p0 + slope·j``)."""
    sc, sh, n = (fac.au, fac.ab, fac.n_a) if axis == "a" else (fac.bv, fac.bb, fac.n_b)
    last = fac.last
    p0 = sc[0] * pix + sh[0]
    slope = (sc[last] * pix + sh[last] - p0) / last
    flat = slope.abs() < 1e-12
    safe = torch.where(flat, torch.ones_like(slope), slope)
    t1, t2 = (0 - p0) / safe, (n - 1 - p0) / safe
    inside = (p0 >= -_TOL) & (p0 <= n - 1 + _TOL)
    big = torch.full_like(p0, float(last + 2))
    lo = torch.where(flat, torch.where(inside, -big, big), torch.minimum(t1, t2)).clamp_(-1.0, last + 1.0)
    hi = torch.where(flat, torch.where(inside, big, -big), torch.maximum(t1, t2)).clamp_(-1.0, last + 1.0)
    # the end planes' intervals are halves ([0, 1/2] and [L - 1/2, L])
    first = torch.where(lo <= 0, 0.0, torch.ceil(lo + 0.5)).to(torch.int64)
    final = torch.where(hi >= last, float(last), torch.floor(hi - 0.5)).to(torch.int64)
    return lo, hi, first, final, p0, slope


@dataclass
class _End:
    """The first (or last) samples of a batch's rays, for the rays that have one: ``ray (N,)`` flat
    index into the batch layout ``(B, h, w)``, weight ``w (N,)`` in plane steps, the fields
    ``vals (C, N)``, nearest ``labels (N,)`` and index coordinates ``index (N, 3)`` (x, y, z) (None
    unless the TF reads them) at the point where the ray enters (leaves) the box, on a face."""
    ray: torch.Tensor
    w: torch.Tensor
    vals: torch.Tensor
    labels: torch.Tensor | None
    index: torch.Tensor | None


@dataclass
class _Rays:
    """A batch of rays, shape ``S = (B, h, w)``: intermediate coordinates ``iu``, ``iv`` (broadcasting
    to ``S``: ``(T, 1, t)`` / ``(T, t, 1)`` for T tiles, ``(R, 1, 1)`` for R single rays), the planes
    each samples along the slice axes ``first_a``, ``last_a`` (shaped like ``iu``) and ``first_b``,
    ``last_b`` (like ``iv``), and (perspective) ``step_world (S)`` and ``to_eye (3, *S)``; for the
    whole batch also its segment ``[s_in, s_out]`` in plane units, the planes it samples ``first``
    .. ``last`` (``(S)`` each) and its two :class:`_End` samples at ``s_in`` and ``s_out`` (None in
    the parts that :meth:`take` returns)."""
    iu: torch.Tensor
    iv: torch.Tensor
    first_a: torch.Tensor
    last_a: torch.Tensor
    first_b: torch.Tensor
    last_b: torch.Tensor
    step_world: torch.Tensor | None
    to_eye: torch.Tensor | None
    s_in: torch.Tensor | None = None
    s_out: torch.Tensor | None = None
    first: torch.Tensor | None = None
    last: torch.Tensor | None = None
    ends: tuple | None = None

    def take(self, idx) -> "_Rays":
        """The geometry of batch entries ``idx (N,)`` (tiles, or single rays)."""
        return _Rays(self.iu[idx], self.iv[idx], self.first_a[idx], self.last_a[idx], self.first_b[idx],
                     self.last_b[idx], None if self.step_world is None else self.step_world[idx],
                     None if self.to_eye is None else self.to_eye[:, idx])


def _plane_weight(j: int, last: int) -> float:
    """The weight (plane steps) of plane ``j`` where it is sampled: its interval ``[j - 1/2,
    j + 1/2] ∩ [0, L]``, 1/2 for the end planes (the trapezoid rule), else 1."""
    return 0.5 if j in (0, last) else 1.0


def _picker(flat: torch.Tensor, shape):
    """A function taking the entries ``flat (N,)`` (flat indices into ``shape = (B, h, w)``) of a
    tensor broadcastable to ``shape`` (per ray, per column ``(B, 1, w)`` or per row ``(B, h, 1)``),
    without expanding it: one 1-D gather each."""
    B, h, w = shape
    b, y, x = flat // (h * w), (flat // w) % h, flat % w
    index = {(B, h, w): flat, (B, 1, w): b * w + x, (B, h, 1): b * h + y}

    def pick(t: torch.Tensor) -> torch.Tensor:
        return t.reshape(-1)[index[tuple(t.shape)]]
    return pick


def _make_rays(fac: _Factor, src, iu: torch.Tensor, iv: torch.Tensor, dtype, device) -> _Rays:
    """Rays at intermediate coordinates ``iu``, ``iv`` (float64, broadcasting to ``S``) with their
    segments and end samples.

    A ray samples the planes whose interval lies inside its segment ``[s_in, s_out]`` (the same
    planes for the rays of a column along ``a`` and of a row along ``b``: a separable test). The
    rest of the segment, a piece shorter than a plane step at each end, is one sample with that
    piece's length as weight, taken where the ray enters (leaves) the box: a point on a face,
    reconstructed bilinearly on the face's own grid. A ray that samples no plane (it clips an
    edge or corner between two planes) has its length split between those two samples. The
    weights add up to ``s_out - s_in`` exactly."""
    lo_a, hi_a, first_a, last_a, pa0, sa = _axis_range(fac, "a", iu)
    lo_b, hi_b, first_b, last_b, pb0, sb = _axis_range(fac, "b", iv)
    last = fac.last
    s_in = torch.maximum(lo_a, lo_b).clamp_(min=0.0)
    s_out = torch.minimum(hi_a, hi_b).clamp_(max=float(last))
    shape = s_in.shape
    length = (s_out - s_in).clamp_(min=0.0)
    j0 = torch.maximum(first_a, first_b)
    j1 = torch.minimum(last_a, last_b)
    some = j0 <= j1
    w_in = torch.where(some, (j0 - 0.5).clamp(min=0.0) - s_in, 0.5 * length).clamp_(min=0.0)
    w_out = torch.where(some, s_out - (j1 + 0.5).clamp(max=float(last)), 0.5 * length).clamp_(min=0.0)
    ends = []
    for entering, s, w_ in ((True, s_in, w_in), (False, s_out, w_out)):
        idx = (w_ > 0).reshape(-1).nonzero()[:, 0]
        pick = _picker(idx, shape)
        z, slope_a, slope_b = pick(s), pick(sa), pick(sb)
        pa = (pick(pa0) + slope_a * z).clamp_(0, fac.n_a - 1)
        pb = (pick(pb0) + slope_b * z).clamp_(0, fac.n_b - 1)
        # the face the point lies on: the bound of the segment (an end slice, or a side face)
        la, lb = (pick(lo_a), pick(lo_b)) if entering else (pick(hi_a), pick(hi_b))
        on_c = (z <= 0) if entering else (z >= last)
        on_a = ~on_c & ((la >= lb) if entering else (la <= lb))
        on_b = ~on_c & ~on_a
        pa = torch.where(on_a, torch.where((slope_a > 0) == entering, 0.0, fac.n_a - 1.0), pa)
        pb = torch.where(on_b, torch.where((slope_b > 0) == entering, 0.0, fac.n_b - 1.0), pb)
        zs = (z * fac.dz).clamp_(0, fac.n_c - 1)                      # slice coordinate
        # the point on its face's own grid, placed in the atlas of faces (see _face_atlas)
        face = torch.where(on_c, 4 + int(not entering), torch.where(on_a, (pa > 0).long(), 2 + (pb > 0).long()))
        x = torch.where(on_a, pb, pa)
        y = torch.where(on_c, pb, zs)
        atlas, ox, aw, ah = src.faces
        g = torch.stack([(x + ox.to(device)[face]) * (2.0 / (aw - 1)) - 1, y * (2.0 / (ah - 1)) - 1], -1)
        g = g.to(dtype).reshape(1, 1, -1, 2)
        vals = F.grid_sample(atlas, g, mode="bilinear", padding_mode="border", align_corners=True)[0, :, 0]
        labels = None
        if src.labels is not None:
            labels = F.grid_sample(src.label_faces[0], g, mode="nearest", padding_mode="border",
                                   align_corners=True)[0, 0, 0]
        index = None
        if "position" in src.tf_needs:
            index = torch.zeros(len(idx), 3, dtype=dtype, device=device)
            index[:, fac.a], index[:, fac.b], index[:, fac.c] = pa.to(dtype), pb.to(dtype), zs.to(dtype)
        ends.append(_End(idx, pick(w_).to(dtype), vals, labels, index))
    steps = _ray_steps(fac, iu, iv)
    step_world, to_eye = (None, None) if steps is None else (steps[0].expand(shape).to(dtype),
                                                              steps[1].expand(3, *shape).to(dtype))
    return _Rays(iu, iv, first_a, last_a, first_b, last_b, step_world, to_eye, s_in, s_out, j0, j1, tuple(ends))


# -- view-independent stacks, cached on the volume ---------------------------------------------------
def _to_slices(fields: torch.Tensor, c: int, a: int, b: int) -> torch.Tensor:
    """``(C, D, H, W)`` fields -> slice stack ``(n_c, C, n_b, n_a)`` (index axis i is data dim 2 - i)."""
    return fields.permute(3 - c, 0, 3 - b, 3 - a).contiguous()


def _lut_bins(scene, opts) -> int:
    """Bins of the lookup table: ``opts.lut_bins``, or 4096 across the TF's domain."""
    if opts.lut_bins is not None:
        return opts.lut_bins
    lo, hi = scene.volume.value_range
    domain = getattr(scene.transfer, "domain", (lo, hi))
    width = domain[1] - domain[0]
    if not (hi > lo and width > 0):
        return 4096
    return int(min(max(math.ceil(4096 * (hi - lo) / width), 4096), 65536))


def _lut_map(vol, bins: int) -> tuple[float, float]:
    """``(lo, scale)``: value v -> LUT coordinate ``(v - lo)·scale + 1.5``; truncation gives the
    nearest of ``bins`` bins over the data range, offset by 1 (index 0 is the transparent sentinel)."""
    lo, hi = vol.value_range
    return lo, ((bins - 1) / (hi - lo) if hi > lo else 0.0)


@dataclass
class _Source:
    """What the planes are resampled from. ``kind``: "lut" (LUT coordinates, see :func:`_lut_map`),
    "value" (raw values), "rgba" (pre-classified) or "fields" (raw value, then the gradient and
    Hessian channels the TF or shading needs); ``ch``: channel of "gradient" (3) and "hessian" (6:
    xx, xy, xz, yy, yz, zz) where present. ``stack (n_c, C, n_b, n_a)``; ``planes (n_pos, C, n_b,
    n_a)`` (the stack, the stack with in-between planes, or None: interpolated per chunk);
    ``faces``: the stack on the box's six faces, as an atlas (see :func:`_face_atlas`);
    ``labels (n_c, 1, n_b, n_a)`` and their ``label_faces`` atlas when the TF reads labels."""
    kind: str
    channels: int
    ch: dict
    stack: torch.Tensor
    planes: torch.Tensor | None
    faces: tuple
    labels: torch.Tensor | None
    label_faces: tuple | None
    tf_needs: frozenset


def _face_atlas(stack: torch.Tensor):
    """The box's six faces of a slice stack ``(n_c, C, n_b, n_a)`` side by side in one 2-D image, so
    that one ``grid_sample`` reconstructs points on any face: ``(atlas (1, C, H, W), ox (6,), W, H)``.
    Face ``f`` starts at column ``ox[f]`` (a 1-pixel gap between faces keeps bilinear taps apart):
    0, 1 the faces a = 0, n_a - 1 (rows: slice, columns: b), 2, 3 the faces b = 0, n_b - 1 (slice,
    a), 4, 5 the end slices (b, a)."""
    faces = [stack[:, :, :, 0].permute(1, 0, 2), stack[:, :, :, -1].permute(1, 0, 2),
             stack[:, :, 0, :].permute(1, 0, 2), stack[:, :, -1, :].permute(1, 0, 2), stack[0], stack[-1]]
    h = max(f.shape[1] for f in faces)
    widths = [f.shape[2] for f in faces]
    ox = torch.tensor([sum(widths[:i]) + i for i in range(6)], dtype=torch.float64)
    atlas = torch.zeros(1, stack.shape[1], h, sum(widths) + 5, dtype=stack.dtype, device=stack.device)
    for f, x0 in zip(faces, ox.tolist()):
        atlas[0, :, :f.shape[1], int(x0):int(x0) + f.shape[2]] = f
    return atlas, ox, atlas.shape[-1], h


def _source(scene, opts, pl, fac, kind: str, stats, dtype) -> _Source:
    vol, tf = scene.volume, scene.transfer
    shaded = pl.shading and kind in ("lut", "rgba")
    with_grad = shaded or (kind == "fields" and pl.gradient)
    with_hess = kind == "fields" and pl.hessian
    ch = {}
    n = 4 if kind == "rgba" else 1
    if with_grad:
        ch["gradient"] = n
        n += 3
    if with_hess:
        ch["hessian"] = n
        n += 6
    key = ("shearwarp", kind, fac.c, with_grad, with_hess, dtype,
           _lut_bins(scene, opts) if kind == "lut" else None, tf.key if kind == "rgba" else None)

    def build():
        parts = []
        if kind == "lut":
            lo, sc = _lut_map(vol, _lut_bins(scene, opts))
            parts.append(vol.data.to(dtype).sub(lo).mul_(sc).add_(1.5)[None])
        elif kind in ("value", "fields"):
            parts.append(vol.data.to(dtype)[None])
        else:
            parts.append(_classify_grid(vol, tf, dtype))
        if with_grad:
            parts.append(stats.cached(vol, ("gradient", "central", vol.data.dtype),
                                      lambda: rec.grid_gradient(vol)).to(dtype))
        if with_hess:
            hs = stats.cached(vol, ("hessian", "central", vol.data.dtype), lambda: rec.grid_hessian(vol))
            parts.append(torch.stack([hs[0, 0], hs[0, 1], hs[0, 2], hs[1, 1], hs[1, 2], hs[2, 2]]).to(dtype))
        stack = _to_slices(torch.cat(parts, 0), fac.c, fac.a, fac.b)
        return stack, _face_atlas(stack)

    stack, faces = stats.cached(vol, key, build)
    planes = _planes(stack, fac, stats, vol, key)
    labels = label_faces = None
    if "labels" in tf.needs and kind == "fields":
        def build_labels():
            lab = _to_slices(vol.labels.to(dtype)[None], fac.c, fac.a, fac.b)
            return lab, _face_atlas(lab)
        labels, label_faces = stats.cached(vol, ("shearwarp", "labels", fac.c, dtype), build_labels)
    return _Source(kind, n, ch, stack, planes, faces, labels, label_faces, tf.needs)


def _planes(stack, fac, stats, vol, key):
    """The sample planes ``(n_pos, C, n_b, n_a)``: the stack (one plane per slice), the cached stack
    with ``m - 1`` interpolated planes between slices, or None (interpolated per chunk: planes
    between slices, or more than ``_PLANES_MAX`` elements)."""
    m = fac.m
    if m == 1:
        return stack
    if m is None or stack.numel() * m > _PLANES_MAX:
        return None

    def planes():
        out = torch.empty((fac.n_pos,) + tuple(stack.shape[1:]), dtype=stack.dtype, device=stack.device)
        out[::m] = stack
        for r in range(1, m):
            torch.lerp(stack[:-1], stack[1:], r / m, out=out[r::m])
        return out

    return stats.cached(vol, key + ("planes", m), planes)


def _classify_grid(vol, tf, dtype) -> torch.Tensor:
    """Pre-classification: RGBA at every grid point, ``(4, D, H, W)`` (:func:`toolkit.classify.classify_grid`)."""
    return classify_grid(vol, tf).movedim(-1, 0).to(dtype).contiguous()


def _lut_table(scene, opts, dtype) -> torch.Tensor:
    """``(bins + 2, 4)`` float64: r, g, b, ln(1 - α) per opacity unit distance at the bin centres;
    row 0 is the transparent sentinel, the last row repeats the top bin (rounding guard)."""
    vol, tf = scene.volume, scene.transfer

    def build():
        lo, sc = _lut_map(vol, bins)
        j = torch.arange(bins, dtype=torch.float64)
        values = lo + j / sc if sc > 0 else torch.full_like(j, lo)
        rgba = tf.classify(values)
        rows = torch.cat([rgba[:, :3], log_transmittance(rgba[:, 3:])], 1)
        return torch.cat([torch.zeros(1, 4, dtype=torch.float64), rows, rows[-1:]], 0)

    bins = _lut_bins(scene, opts)
    return vol.cached(("shearwarp", "lut_table", tf.key, bins), build)


def _frame_table(base: torch.Tensor, ratio: float, dtype) -> torch.Tensor:
    """Per-frame table ``(L, 4)``: opacity-weighted colour α'·(r, g, b) and transmittance 1 - α' for
    a step of ``ratio`` opacity unit distances (the sentinel row: 0, 0, 0, 1)."""
    trans = torch.exp(base[:, 3] * ratio)
    alpha = corrected_opacity_from_log(base[:, 3], ratio)
    return torch.cat([base[:, :3] * alpha[:, None], trans[:, None]], 1).to(dtype).contiguous()


# -- empty-space skipping ------------------------------------------------------------------------------
def _occupancy(scene, opts, fac, src, chunks, stats):
    """Summed-area tables ``(n_chunks, n_b, n_a)`` int32 of the chunks' non-transparent cells.

    A cell (the square between four neighbouring samples of a slice; between two slices, the cube
    of eight) is non-transparent when the TF is non-zero anywhere in its value range (post, via the
    LUT) or any corner's α > 0 (pre); bilinear and trilinear interpolation never leave that range.
    A chunk's table ORs the cells of every slice and slice pair that its planes can read."""
    vol, tf, kind, stack = scene.volume, scene.transfer, src.kind, src.stack
    key = ("shearwarp", "occupancy", kind, fac.c, tuple(chunks), fac.n_pos, _lut_bins(scene, opts), tf.key,
           stack.dtype)

    def build():
        n_c, dev = stack.shape[0], stack.device
        if kind == "lut":
            base = _lut_table(scene, opts, torch.float64)
            opaque = (base[:, 3] < 0).to(torch.int32)
            prefix = torch.cat([torch.zeros(1, dtype=torch.int32),
                                torch.cumsum(opaque, 0, dtype=torch.int32)]).to(dev)
            top = len(prefix) - 2

            def occupied(lo, hi):           # any opaque LUT row in [row(lo), row(hi)]
                i0 = lo.to(torch.int64).clamp_(0, top)
                i1 = hi.to(torch.int64).clamp_(0, top)
                return (prefix[i1 + 1] - prefix[i0]) > 0
        else:
            def occupied(lo, hi):
                return hi > 0
        # per slice: cell ranges (2-D), and between neighbouring slices (3-D)
        occ2, occ3 = [], []
        prev = None
        for k0 in range(0, n_c, 32):
            v = stack[k0:k0 + 32, 3:4] if kind == "rgba" else stack[k0:k0 + 32, :1]
            hi = F.max_pool2d(v, 2, stride=1)[:, 0]
            lo = -F.max_pool2d(-v, 2, stride=1)[:, 0] if kind == "lut" else hi
            occ2.append(occupied(lo, hi))
            if prev is not None:
                lo = torch.cat([prev[0], lo])
                hi = torch.cat([prev[1], hi])
            occ3.append(occupied(torch.minimum(lo[:-1], lo[1:]), torch.maximum(hi[:-1], hi[1:])))
            prev = (lo[-1:], hi[-1:])
        occ2 = torch.cat(occ2)
        occ3 = torch.cat(occ3)
        sums = []
        for j0, j1 in chunks:
            k0 = int(math.floor(j0 * fac.dz + 1e-9))
            k1 = min(int(math.ceil(j1 * fac.dz - 1e-9)), n_c - 1)
            occ = occ2[k0:k1 + 1].any(0)
            if k1 > k0:
                occ |= occ3[k0:k1].any(0)
            sat = torch.zeros(occ.shape[0] + 1, occ.shape[1] + 1, dtype=torch.int32, device=dev)
            sat[1:, 1:] = occ.to(torch.int32).cumsum(0).cumsum(1)
            sums.append(sat)
        return torch.stack(sums, 0)

    return stats.cached(vol, key, build)


class _Tiles:
    """The intermediate image in tiles: ``n = nty·ntx`` tiles of ``t × t`` pixels."""

    def __init__(self, fac: _Factor, t: int, device):
        self.t = t
        self.ntx, self.nty = fac.wp // t, fac.hp // t
        self.n = self.ntx * self.nty
        ids = torch.arange(self.n, device=device)
        self.tx, self.ty = ids % self.ntx, ids // self.ntx

    def to_image(self, x: torch.Tensor) -> torch.Tensor:
        """``(C, n, t, t)`` tile layout -> ``(C, Hp, Wp)``."""
        ch = x.shape[0]
        return x.reshape(ch, self.nty, self.ntx, self.t, self.t).permute(0, 1, 3, 2, 4).reshape(
            ch, self.nty * self.t, self.ntx * self.t)

    def from_image(self, x: torch.Tensor) -> torch.Tensor:
        """``(C, Hp, Wp)`` -> ``(C, n, t, t)``."""
        ch = x.shape[0]
        return x.reshape(ch, self.nty, self.t, self.ntx, self.t).permute(0, 1, 3, 2, 4).reshape(
            ch, self.n, self.t, self.t)

    def coords(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Intermediate pixel coordinates of every tile's columns ``(n, 1, t)`` and rows ``(n, t, 1)``."""
        ar = torch.arange(self.t, dtype=torch.float64, device=self.tx.device)
        iu = (self.tx * self.t).to(torch.float64)[:, None] + ar
        iv = (self.ty * self.t).to(torch.float64)[:, None] + ar
        return iu[:, None, :], iv[:, :, None]


def _tile_ranges(fac: _Factor, tiles: _Tiles, j0, j1, ids=None):
    """Slice-coordinate ranges ``(a_lo, a_hi, b_lo, b_hi)`` that tiles ``ids`` (all by default)
    cover on any plane ``j0 .. j1`` (the maps are affine in j: the extremes lie on the end planes).
    ``j0``, ``j1``: ints -> ranges ``(n,)``; ``(M,)`` tensors (M chunks) -> ``(M, n)``."""
    t = tiles.t
    tx, ty = (tiles.tx, tiles.ty) if ids is None else (tiles.tx[ids], tiles.ty[ids])
    u = torch.stack([tx * t, tx * t + (t - 1)]).to(torch.float64)          # (2, n) first/last column
    v = torch.stack([ty * t, ty * t + (t - 1)]).to(torch.float64)
    js = torch.stack([torch.as_tensor(j0), torch.as_tensor(j1)]).to(fac.au.device)  # (2,) or (2, M)
    a = fac.au[js][..., None, None] * u + fac.ab[js][..., None, None]          # (2, [M,] 2, n)
    b = fac.bv[js][..., None, None] * v + fac.bb[js][..., None, None]
    dims = (0, -2)
    return a.amin(dims), a.amax(dims), b.amin(dims), b.amax(dims)


def _chunk_tiles(fac, tiles, chunks, sat):
    """Per chunk of planes, the tiles to resample ``(n_chunks, n)`` bool: those the chunk's planes
    project onto and, with ``sat``, that see a non-transparent cell."""
    tol = 1e-9
    dev = tiles.tx.device
    j0 = torch.tensor([c[0] for c in chunks], device=dev)
    j1 = torch.tensor([c[1] for c in chunks], device=dev)
    a_lo, a_hi, b_lo, b_hi = _tile_ranges(fac, tiles, j0, j1)                 # (M, n) each
    inside = (a_hi >= -tol) & (a_lo <= fac.n_a - 1 + tol) & (b_hi >= -tol) & (b_lo <= fac.n_b - 1 + tol)
    if sat is not None:
        i0 = a_lo.floor().clamp(0, fac.n_a - 2).long()
        i1 = a_hi.floor().clamp(0, fac.n_a - 2).long()
        k0 = b_lo.floor().clamp(0, fac.n_b - 2).long()
        k1 = b_hi.floor().clamp(0, fac.n_b - 2).long()
        m = torch.arange(len(chunks), device=sat.device)[:, None]
        count = sat[m, k1 + 1, i1 + 1] - sat[m, k0, i1 + 1] - sat[m, k1 + 1, i0] + sat[m, k0, i0]
        inside = inside & (count > 0)
    return inside


# -- resampling one chunk ------------------------------------------------------------------------------
def _slab(stack, fac, j0: int, j1: int, rect):
    """Sample planes ``j0 .. j1`` ``(K, C, rows, cols)`` interpolated linearly between their
    neighbouring slices, restricted to ``rect = (r0, r1, c0, c1)`` (when they are not cached)."""
    r0, r1, c0, c1 = rect
    j = torch.arange(j0, j1 + 1, dtype=torch.float64)
    z = (j / fac.m if fac.m is not None else j * fac.dz).clamp(max=fac.n_c - 1)
    k = z.floor().clamp(max=fac.n_c - 2)
    f = (z - k).to(stack.dtype).to(stack.device)
    k = k.long().to(stack.device)
    sub = stack[:, :, r0:r1 + 1, c0:c1 + 1]
    lo = sub.index_select(0, k)
    return lo.lerp_(sub.index_select(0, k + 1), f[:, None, None, None])


@dataclass
class _Samples:
    """One chunk's samples: ``out (K, C, *S)``, nearest ``labels (K, *S)`` and index coordinates
    ``index (K, *S, 3)`` (None unless the TF needs them), and for per-sample classification the
    samples that lie on the rays' segments ``valid (K, *S)`` (elsewhere the LUT and pre-classified
    paths read their transparent sentinel; a general TF may map value 0 to colour)."""
    out: torch.Tensor
    labels: torch.Tensor | None
    index: torch.Tensor | None
    valid: torch.Tensor | None = None


def _resample(src: _Source, fac: _Factor, rays: _Rays, j0: int, j1: int, dtype) -> _Samples:
    """Resample planes ``j0 .. j1`` along ``rays``. A plane is sampled where its interval lies
    inside the ray's range in the slice along both slice axes (tested per column and per row, so
    the test costs nothing per sample), at the ray's position (clamped into the slice against
    rounding); elsewhere the far sentinel reads 0."""
    K = j1 - j0 + 1
    dev = rays.iu.device
    js = torch.arange(j0, j1 + 1, device=dev)
    jf = js.to(torch.float64).reshape(K, 1, 1, 1)
    ji = js.reshape(K, 1, 1, 1)
    view = (K, 1, 1, 1)
    pa = fac.au[js].reshape(view) * rays.iu[None] + fac.ab[js].reshape(view)     # (K, B, 1|h, w)
    pb = fac.bv[js].reshape(view) * rays.iv[None] + fac.bb[js].reshape(view)
    va = (ji >= rays.first_a[None]) & (ji <= rays.last_a[None])
    vb = (ji >= rays.first_b[None]) & (ji <= rays.last_b[None])
    pa = pa.clamp_(0, fac.n_a - 1)
    pb = pb.clamp_(0, fac.n_b - 1)
    if src.planes is not None:
        rect = (0, fac.n_b - 1, 0, fac.n_a - 1)
    else:  # interpolate only the part of the slices that these rays read
        sa, sb = pa[va], pb[vb]
        c0 = min(int(math.floor(float(sa.min()))), fac.n_a - 2) if sa.numel() else 0
        c1 = max(int(math.ceil(float(sa.max()))), c0 + 1) if sa.numel() else 1
        r0 = min(int(math.floor(float(sb.min()))), fac.n_b - 2) if sb.numel() else 0
        r1 = max(int(math.ceil(float(sb.max()))), r0 + 1) if sb.numel() else 1
        rect = (r0, r1, c0, c1)
    r0, r1, c0, c1 = rect
    # normalized for grid_sample over the rect; the far sentinel off the rays' segments
    ga = pa.sub_(c0).mul_(2.0 / (c1 - c0)).sub_(1.0).to(dtype).masked_fill_(~va, _FAR)
    gb = pb.sub_(r0).mul_(2.0 / (r1 - r0)).sub_(1.0).to(dtype).masked_fill_(~vb, _FAR)
    B, h, w = ga.shape[1], max(ga.shape[2], gb.shape[2]), max(ga.shape[3], gb.shape[3])
    shape = (K, B, h, w)
    grid = torch.empty(*shape, 2, dtype=dtype, device=dev)
    grid[..., 0].copy_(ga.expand(shape))
    grid[..., 1].copy_(gb.expand(shape))
    # single rays go in one row: grid_sample vectorizes along the output's rows
    g2 = grid.reshape(K, 1, B, 2) if h == w == 1 else grid.reshape(K, B * h, w, 2)
    slab = src.planes[j0:j1 + 1] if src.planes is not None else _slab(src.stack, fac, j0, j1, rect)
    out = F.grid_sample(slab, g2, mode="bilinear", padding_mode="zeros", align_corners=True)
    out = out.reshape(K, src.channels, B, h, w)
    labels = index = None
    if src.labels is not None:
        z = (js.to(torch.float64) * fac.dz).clamp(max=fac.n_c - 1)
        ks = torch.round(z).long()                 # nearest slice (as the reference's nearest filter)
        lab = src.labels.index_select(0, ks)[:, :, r0:r1 + 1, c0:c1 + 1]
        labels = F.grid_sample(lab, g2, mode="nearest", padding_mode="border",
                               align_corners=True).reshape(K, B, h, w)
    if "position" in src.tf_needs:   # back from the normalized coordinates
        index = torch.zeros(*shape, 3, dtype=dtype, device=dev)
        index[..., fac.a] = ((ga + 1) * ((c1 - c0) / 2) + c0).expand(shape)
        index[..., fac.b] = ((gb + 1) * ((r1 - r0) / 2) + r0).expand(shape)
        index[..., fac.c] = (jf * fac.dz).clamp(max=fac.n_c - 1).to(dtype).expand(shape)
    valid = (va & vb).expand(shape) if src.kind == "fields" else None
    return _Samples(out, labels, index, valid)


# -- classification ---------------------------------------------------------------------------------
class _Classifier:
    """Per-sample premultiplied colour, channels first ``(3, ...)``, and transmittance ``(...)`` of
    one frame: ``full`` for a chunk of planes (the planes' default weights), ``weighted`` for the
    rays' end samples (``w`` plane steps each). Channels-first keeps the compositing loop's inner
    dimension contiguous (4x faster than RGBA rows, whose size-4 inner dimension does not vectorize)."""

    def __init__(self, scene, opts, pl, fac, src, dtype, device):
        self.scene, self.tf, self.src, self.fac = scene, scene.transfer, src, fac
        self.shading = scene.shading if pl.shading else None
        self.dtype = dtype
        self.ortho = fac.eye is None
        self.fast = None
        if src.kind == "lut":
            lut = _lut_table(scene, opts, torch.float64)
            self.base = lut.T.to(device=device, dtype=dtype).contiguous()            # (4, L)
            if self.ortho:    # the frame's step folded in: α'·rgb and 1 - α' per LUT row
                ratio = fac.step_world / fac.unit
                self.fast = _frame_table(lut, ratio, dtype).T.contiguous().to(device)
                self.half = _frame_table(lut, 0.5 * ratio, dtype).T.contiguous().to(device)
        if self.ortho:
            self.to_eye = -torch.tensor(scene.camera.forward, dtype=dtype, device=device)

    def _ratio(self, step_world):
        return self.fac.step_world / self.fac.unit if step_world is None else step_world / self.fac.unit

    def _rgb_log_t(self, x: torch.Tensor, labels, index):
        """Fields ``x (C, ...)`` -> RGB ``(3, ...)`` and ``ln(1 - α)`` per opacity unit distance ``(...)``."""
        kind = self.src.kind
        if kind == "lut":
            rows = _rows(self.base, x[0])
            return rows[:3], rows[3]
        if kind == "rgba":
            return x[:3], log_transmittance(x[3])
        rgba = self.tf.classify(x[0], **self._extra_fields(x, labels, index)).to(self.dtype)
        return rgba.movedim(-1, 0)[:3], log_transmittance(rgba[..., 3])

    def _extra_fields(self, x, labels, index) -> dict:
        """The TF inputs beyond the value, from the resampled channels (as the ray caster's)."""
        ch = self.src.ch
        grad = x[ch["gradient"]:ch["gradient"] + 3] if "gradient" in ch else None
        return tf_inputs(self.tf.needs, gradient=grad, labels=labels, camera=self.scene.camera,
                         hessian=lambda: hessian_from_planes(x[ch["hessian"]:ch["hessian"] + 6]),
                         position=lambda: self.scene.volume.index_to_world(index))

    def _cos(self, x, to_eye):
        g = self.src.ch["gradient"]
        return headlight_cos(x[g:g + 3], self.to_eye if to_eye is None else to_eye)

    def full(self, smp: _Samples, rays: _Rays, j0: int):
        """Premultiplied colour ``(3, K, *S)`` and transmittance ``(K, *S)`` of a chunk's samples
        (planes ``j0 ..``), with the planes' default weights (:func:`_plane_weight`)."""
        x = smp.out.movedim(1, 0)                                                 # (C, K, *S)
        K = x.shape[1]
        to_eye = None if rays.to_eye is None else rays.to_eye[:, None]
        ends = [p for p in range(K) if _plane_weight(j0 + p, self.fac.last) != 1.0]
        if self.fast is not None:   # orthographic LUT: one gather per sample
            g = _rows(self.fast, x[0])
            for p in ends:
                g[:, p] = _rows(self.half, x[0, p])
            prem, tr = g[:3], g[3]
            if self.shading is not None:
                prem = self.shading.shade_premultiplied(prem, tr, self._cos(x, to_eye))
            return prem, tr
        rgb, log_t = self._rgb_log_t(x, smp.labels, smp.index)
        ratio = self._ratio(rays.step_world)
        log_t = log_t * (ratio if self.ortho else ratio[None])
        for p in ends:
            log_t[p] *= 0.5
        prem, tr = self._finish(rgb, log_t, x, to_eye)
        if smp.valid is not None:       # off the rays' segments: transparent
            prem = prem.masked_fill_(~smp.valid[None], 0.0)
            tr = tr.masked_fill_(~smp.valid, 1.0)
        return prem, tr

    def weighted(self, vals, labels, index, w, step_world, to_eye):
        """End samples: fields ``vals (C, N)``, weights ``w (N)`` in plane steps -> ``(3, N)``, ``(N,)``."""
        rgb, log_t = self._rgb_log_t(vals, labels, index)
        return self._finish(rgb, log_t * (w * self._ratio(step_world)), vals, to_eye)

    def _finish(self, rgb, log_t, x, to_eye):
        if self.shading is not None:
            rgb = self.shading.shade_planes(rgb, self._cos(x, to_eye))
        return rgb * (-torch.expm1(log_t))[None], torch.exp(log_t)


def _rows(table: torch.Tensor, coord: torch.Tensor) -> torch.Tensor:
    """Columns of a ``(4, L)`` table at the LUT coordinates ``coord (...)`` (truncated: the nearest
    bin, see :func:`_lut_map`) -> ``(4, ...)``; int32 indices and ``index_select`` are the fastest
    gather here."""
    return table.index_select(1, coord.reshape(-1).to(torch.int32)).reshape(4, *coord.shape)


# -- the frame -------------------------------------------------------------------------------------
def render(scene, opts: ShearWarpOptions, stats):
    """One frame: ``image (H, W, 3)``, ``alpha (H, W)``, no depth.

    ``stats.samples``: resampled plane samples (grid_sample outputs, tile padding included) and
    face samples. ``stats.counters``: ``principal_axis`` ("x", "y", "z"), ``slices`` (along it),
    ``sample_planes``, ``plane_spacing`` (slices between planes), ``sample_distance`` (along the
    central ray, smallest-spacing units), ``intermediate_height`` / ``_width``, ``tiles``,
    ``edge_rays`` (silhouette pixels cast as exact rays), ``face_samples`` (end samples between
    planes), and per (chunk of planes, tile) pair: ``tile_chunks_sampled``, ``tile_chunks_empty``
    (nothing non-transparent, or outside the chunk's footprint: not resampled) and
    ``tile_chunks_terminated`` (all pixels opaque: early ray termination).

    ``stats.extras`` (the method interface returns only images; ``render`` moves it into
    ``RenderResult.extras``): ``intermediate_image (hi, wi, 3)`` premultiplied colour and
    ``intermediate_alpha (hi, wi)``, and the factorization: ``principal_axis``, ``front_slice``,
    ``sample_planes``, ``plane_spacing``, ``shear`` (slice-coordinate shift per slice along the
    intermediate image's columns and rows; orthographic) or ``slice_scale (n_pos,)`` (perspective),
    ``slice_maps (n_pos, 4)`` (au, ab, bv, bb: plane j samples column ``au·iu + ab``, row
    ``bv·iv + bb``), ``base_plane`` (a0, du, b0, dv: pixel (iv, iu) is the ray through slice
    coordinates (a0 + iu·du, b0 + iv·dv) on the front slice) and ``warp_matrix (3, 3)`` (final
    pixel (col, row, 1) -> intermediate pixel (iu, iv, 1), up to scale).
    """
    vol, op = scene.volume, scene.compositing
    dtype = vol.data.dtype
    device = vol.data.device
    pl = make_plan(scene)
    if _principal(scene.camera, vol) is None:        # the volume lies behind the camera
        h, w = scene.camera.height, scene.camera.width
        alpha = torch.zeros(h, w, dtype=dtype, device=device)
        stats.counters.update({"slices": 0, "sample_planes": 0})
        image = on_background(torch.zeros(h, w, 3, dtype=dtype, device=device), alpha, scene.background)
        return image, alpha, None
    fac = factorize(scene, opts)
    for stage, on in (("gradient", pl.gradient), ("hessian", pl.hessian), ("shading", pl.shading)):
        if on:
            stats.ran(stage)
    alpha_op = isinstance(op, Alpha)
    if alpha_op:
        kind = "rgba" if opts.classification == "pre" else ("lut" if scene.transfer.is_1d else "fields")
    else:
        kind = "lut" if isinstance(op, (MIP, MinIP)) else "value"
    src = _source(scene, opts, pl, fac, kind, stats, dtype)
    tiles = _Tiles(fac, opts.tile, device)
    fac.au, fac.ab, fac.bv, fac.bb, fac.pix_u, fac.pix_v, fac.pix_ok, fac.spacing = (
        x.to(device) for x in (fac.au, fac.ab, fac.bv, fac.bb, fac.pix_u, fac.pix_v, fac.pix_ok, fac.spacing))
    if fac.eye is not None:
        fac.eye = fac.eye.to(device)
    iu, iv = tiles.coords()
    rays = _make_rays(fac, src, iu, iv, dtype, device)
    covered = tiles.to_image((rays.s_out > rays.s_in)[None].to(dtype))[0]        # (hp, wp)
    hit, edge, edges = _silhouette(fac, opts, src, covered, dtype, device)
    K = opts.chunk_slices
    chunks = [(j0, min(j0 + K, fac.n_pos) - 1) for j0 in range(0, fac.n_pos, K)]
    d_centre = _principal(scene.camera, vol)[1]
    counters = {"principal_axis": _AXES[fac.c], "slices": fac.n_c, "sample_planes": fac.n_pos,
                "plane_spacing": fac.dz,
                "sample_distance": float(torch.linalg.vector_norm(d_centre * fac.spacing) / abs(float(d_centre[fac.c])))
                * fac.dz / vol.min_spacing,
                "intermediate_height": fac.hi, "intermediate_width": fac.wi, "tiles": tiles.n,
                "edge_rays": 0 if edges is None else int(edges.s_in.shape[0]),
                "face_samples": sum(len(e.ray) for e in rays.ends) +
                (0 if edges is None else sum(len(e.ray) for e in edges.ends)),
                "tile_chunks_sampled": 0, "tile_chunks_empty": 0, "tile_chunks_terminated": 0}
    run = _render_alpha if alpha_op else _render_profile
    colour, alpha, e_colour, e_alpha, samples = run(scene, opts, pl, fac, src, tiles, rays, edges, chunks,
                                                    counters, stats, dtype, device)
    stats.samples = int(samples)
    stats.counters.update(counters)
    # the warp: premultiplied colour and opacity, one grid_sample
    inter = torch.cat([tiles.to_image(colour), tiles.to_image(alpha[None])], 0)
    final = F.grid_sample(inter[None], fac.warp.to(device=device, dtype=dtype), mode=opts.warp,
                          padding_mode="zeros", align_corners=True)[0]
    c_img, a_img = final[:3].clamp_(min=0), final[3].clamp_(0, 1)
    if edges is not None:     # silhouette pixels: their exact rays
        c_img[:, edge] = e_colour
        a_img[edge] = e_alpha
    a_img = torch.where(hit, a_img, torch.zeros_like(a_img))
    c_img = torch.where(hit, c_img, torch.zeros_like(c_img))
    image = on_background(c_img.permute(1, 2, 0), a_img, scene.background)
    stats.extras = _extras(fac, inter)
    return image, a_img, None


def _shifted(x: torch.Tensor, op, axis: int) -> torch.Tensor:
    """``op`` (min or max) of ``x (H, W)`` and its neighbours along ``axis``, outside counting 0."""
    pad = [0, 0, 0, 0]
    pad[2 * (1 - axis)] = pad[2 * (1 - axis) + 1] = 1
    p = F.pad(x, pad)
    n = x.shape[axis]
    return op(op(p.narrow(axis, 0, n), p.narrow(axis, 1, n)), p.narrow(axis, 2, n))


def _silhouette(fac, opts, src, covered, dtype, device):
    """Which final pixels' rays meet the box (``hit (H, W)``), which of them the warp would blend with
    uncovered intermediate pixels (``edge (H, W)``: a tap of its stencil with a non-zero weight, 2x2
    bilinear or 4x4 bicubic, is a ray that misses the box) and those edge pixels as exact rays
    (``(R, 1, 1)``, or None).

    ``covered (hp, wp)``: 1 where an intermediate ray meets the box. The rays that meet a convex
    box form a convex set, so a pixel inside a covered stencil hits; only pixels in the band where
    covered and uncovered stencils meet are tested exactly."""
    cubic = opts.warp == "bicubic"
    cov = covered
    every, some = cov, cov
    if cubic:   # one more tap on each side
        every = _shifted(_shifted(cov, torch.minimum, 0), torch.minimum, 1)
        some = _shifted(_shifted(cov, torch.maximum, 0), torch.maximum, 1)
    warp = fac.warp.to(device=device, dtype=dtype)
    both = F.grid_sample(torch.stack([every, some])[None], warp, mode="bilinear", padding_mode="zeros",
                         align_corners=True)[0]
    inside = fac.pix_ok & (both[0] >= 1 - 1e-6)
    band = fac.pix_ok & ~inside & (both[1] > 0)
    hit = inside.clone()
    edge = torch.zeros_like(inside)
    cand = band.nonzero(as_tuple=True)
    if len(cand[0]) == 0:
        return hit, edge, None
    u, v = fac.pix_u[cand], fac.pix_v[cand]
    lo_a, hi_a = _axis_range(fac, "a", u)[:2]
    lo_b, hi_b = _axis_range(fac, "b", v)[:2]
    meets = torch.minimum(hi_a, hi_b).clamp_(max=float(fac.last)) > torch.maximum(lo_a, lo_b).clamp_(min=0.0)
    # the stencil's taps with non-zero weight: 1 along an axis where the coordinate is whole,
    # else 2 (bilinear) or 4 (bicubic); any uncovered one makes the pixel an edge pixel
    offsets = torch.arange(-1, 3, device=device) if cubic else torch.arange(0, 2, device=device)
    hp, wp = cov.shape
    blended = torch.zeros_like(meets)
    whole_u, whole_v = (u - u.round()).abs() < 1e-6, (v - v.round()).abs() < 1e-6
    u0, v0 = torch.where(whole_u, u.round(), u.floor()), torch.where(whole_v, v.round(), v.floor())
    for dv in offsets.tolist():
        for du in offsets.tolist():
            if (dv, du) != (0, 0):
                used = (~whole_u | (du == 0)) & (~whole_v | (dv == 0))
            else:
                used = torch.ones_like(meets)
            uu, vv = (u0 + du).long(), (v0 + dv).long()
            ok = (uu >= 0) & (uu < wp) & (vv >= 0) & (vv < hp)
            tap = cov[vv.clamp(0, hp - 1), uu.clamp(0, wp - 1)] > 0
            blended |= used & ~(ok & tap)
    hit[cand] = meets
    edge[cand] = meets & blended
    if not bool(edge.any()):
        return hit, edge, None
    iu = fac.pix_u[edge].reshape(-1, 1, 1)
    iv = fac.pix_v[edge].reshape(-1, 1, 1)
    return hit, edge, _make_rays(fac, src, iu, iv, dtype, device)


def _extras(fac: _Factor, inter: torch.Tensor) -> dict:
    """The intermediate image and the factorization (see :func:`render`)."""
    ortho = fac.eye is None
    last = fac.last
    shear = None
    if ortho:   # slice-coordinate shift per slice (the maps are translations)
        shear = (float(fac.ab[last] - fac.ab[0]) / (fac.n_c - 1), float(fac.bb[last] - fac.bb[0]) / (fac.n_c - 1))
    return {"intermediate_image": inter[:3, :fac.hi, :fac.wi].permute(1, 2, 0).contiguous(),
            "intermediate_alpha": inter[3, :fac.hi, :fac.wi].contiguous(),
            "principal_axis": _AXES[fac.c], "front_slice": fac.front, "sample_planes": fac.n_pos,
            "plane_spacing": fac.dz, "shear": shear,
            "slice_scale": None if ortho else (fac.au / fac.du).cpu(),
            "slice_maps": torch.stack([fac.au, fac.ab, fac.bv, fac.bb], -1).cpu(),
            "base_plane": {"a0": fac.a0, "du": fac.du, "b0": fac.b0, "dv": fac.dv},
            "warp_matrix": fac.warp_matrix.clone()}


def _groups(act: torch.Tensor, planes: int, tile: int):
    """Split the active tiles of a chunk into groups of about ``_GROUP_SAMPLES`` samples, which
    bounds the working set (and keeps it in cache) whatever the image size."""
    size = max(1, _GROUP_SAMPLES // (planes * tile * tile))
    return [act[i:i + size] for i in range(0, len(act), size)]


def _edge_windows(fac, opts, count: int) -> list[tuple[int, int]]:
    """Windows of planes for the ``count`` edge rays: 4 chunks wide (a few calls per frame)."""
    if count == 0:
        return []
    k = 4 * opts.chunk_slices
    return [(j0, min(j0 + k, fac.n_pos) - 1) for j0 in range(0, fac.n_pos, k)]


def _edge_batch(edges: _Rays, j0: int, j1: int, alive=None):
    """Indices ``(N,)`` of the single rays whose samples reach planes ``j0 .. j1``."""
    sel = (edges.first[:, 0, 0] <= j1) & (edges.last[:, 0, 0] >= j0)
    if alive is not None:
        sel &= alive
    return sel.nonzero()[:, 0]


def _render_alpha(scene, opts, pl, fac, src, tiles, rays, edges, chunks, counters, stats, dtype, device):
    """Front-to-back alpha compositing: premultiplied colour ``(3, n, t, t)`` and opacity
    ``(n, t, t)`` of the intermediate image, the same ``(3, R)``, ``(R,)`` of the edge rays, and the
    number of samples."""
    cls = _Classifier(scene, opts, pl, fac, src, dtype, device)
    sat = None
    if opts.skip_empty and src.kind in ("lut", "rgba"):
        sat = _occupancy(scene, opts, fac, src, chunks, stats)
        stats.ran("skipping")
    todo = _chunk_tiles(fac, tiles, chunks, sat).to(device)
    n, t = tiles.n, tiles.t
    trans = torch.ones(n, t, t, dtype=dtype, device=device)
    colour = torch.zeros(3, n, t, t, dtype=dtype, device=device)          # channels first
    R = 0 if edges is None else edges.s_in.shape[0]
    e_trans = torch.ones(R, 1, 1, dtype=dtype, device=device)
    e_colour = torch.zeros(3, R, 1, 1, dtype=dtype, device=device)
    thr = opts.early_termination
    t_alive = None if thr is None or thr >= 1 else 1.0 - float(thr)
    order = range(len(chunks)) if fac.front == 0 else range(len(chunks) - 1, -1, -1)
    near, far = (0, 1) if fac.front == 0 else (1, 0)        # the ends' order along the view
    samples = _composite_ends(cls, rays, rays.ends[near], trans, colour, True)
    if R:
        samples += _composite_ends(cls, edges, edges.ends[near], e_trans, e_colour, True)
    for i in order:
        j0, j1 = chunks[i]
        active = todo[i]
        counters["tile_chunks_empty"] += int(n - int(active.sum()))
        if t_alive is not None:
            alive = trans.reshape(n, -1).amax(1) > t_alive
            counters["tile_chunks_terminated"] += int((active & ~alive).sum())
            active = active & alive
        act_all = active.nonzero()[:, 0]
        counters["tile_chunks_sampled"] += len(act_all)
        for act in _groups(act_all, j1 - j0 + 1, t):
            tr_a, c_a = trans[act], colour[:, act]
            samples += _composite_chunk(src, cls, fac, rays, act, j0, j1, tr_a, c_a, dtype)
            trans[act], colour[:, act] = tr_a, c_a
    # the silhouette's exact rays: few, with short segments; wider windows of planes save calls
    windows = _edge_windows(fac, opts, R)
    for j0, j1 in (windows if fac.front == 0 else windows[::-1]):
        idx = _edge_batch(edges, j0, j1, None if t_alive is None else e_trans[:, 0, 0] > t_alive)
        if len(idx):
            tr_e, c_e = e_trans[idx], e_colour[:, idx]
            samples += _composite_chunk(src, cls, fac, edges, idx, j0, j1, tr_e, c_e, dtype)
            e_trans[idx], e_colour[:, idx] = tr_e, c_e
    samples += _composite_ends(cls, rays, rays.ends[far], trans, colour, False)
    if R:
        samples += _composite_ends(cls, edges, edges.ends[far], e_trans, e_colour, False)
    return colour, 1.0 - trans, e_colour.reshape(3, R), 1.0 - e_trans.reshape(R), samples


def _composite_chunk(src, cls, fac, rays: _Rays, group, j0, j1, trans, colour, dtype) -> int:
    """Composite planes ``j0 .. j1`` of the batch entries ``group (G,)`` of ``rays`` front to back into
    ``trans (G, h, w)`` and ``colour (3, G, h, w)`` (in place): ``C += T·α'c, T *= 1 - α'``.
    Returns the samples taken."""
    part = rays.take(group)
    smp = _resample(src, fac, part, j0, j1, dtype)
    prem, tr = cls.full(smp, part, j0)                              # (3, K, G, h, w), (K, G, h, w)
    K = j1 - j0 + 1
    for p in (range(K) if fac.front == 0 else range(K - 1, -1, -1)):
        colour.addcmul_(trans[None], prem[:, p])
        trans.mul_(tr[p])
    trans.masked_fill_(trans < T_FLOOR, 0.0)  # the shared floor: no denormals
    return smp.out.shape[0] * smp.out[0, 0].numel()


def _composite_ends(cls, rays: _Rays, end: _End, trans, colour, first: bool) -> int:
    """Composite the rays' first (``first``: into empty ``trans``, ``colour``) or last samples, all
    at once; ``trans (*S)`` and ``colour (3, *S)`` are updated in place. Returns the samples."""
    if len(end.ray) == 0:
        return 0
    flat = end.ray
    step = None if rays.step_world is None else rays.step_world.reshape(-1)[flat]
    to_eye = None if rays.to_eye is None else rays.to_eye.reshape(3, -1)[:, flat]
    prem, tr = cls.weighted(end.vals, end.labels, end.index, end.w, step, to_eye)
    t_flat, c_flat = trans.view(-1), colour.view(3, -1)
    if first:
        t_flat[flat] = tr.to(trans.dtype)
        c_flat[:, flat] = prem.to(colour.dtype)
    else:
        c_flat[:, flat] += t_flat[flat][None] * prem.to(colour.dtype)
        t_flat[flat] *= tr.to(trans.dtype)
    return len(flat)


def _render_profile(scene, opts, pl, fac, src, tiles, rays, edges, chunks, counters, stats, dtype, device):
    """mip / minip / average / xray: order-independent reductions over the planes; returns what
    :func:`_render_alpha` does."""
    op, tf = scene.compositing, scene.transfer
    extremum = isinstance(op, (MIP, MinIP))
    todo = _chunk_tiles(fac, tiles, chunks, None).to(device)
    n, t = tiles.n, tiles.t
    R = 0 if edges is None else edges.s_in.shape[0]
    empty = 0.0 if isinstance(op, MIP) else (math.inf if extremum else 0.0)
    acc = torch.full((n, t, t), empty, dtype=dtype, device=device)     # max / min / sum per ray
    e_acc = torch.full((R, 1, 1), empty, dtype=dtype, device=device)
    samples = 0
    for batch, a_ in ((rays, acc), (edges, e_acc)):
        for end in () if batch is None else batch.ends:     # the rays' first and last samples
            samples += _reduce_ends(end, op, a_)
    for i, (j0, j1) in enumerate(chunks):
        active = todo[i]
        counters["tile_chunks_empty"] += int(n - int(active.sum()))
        act_all = active.nonzero()[:, 0]
        counters["tile_chunks_sampled"] += len(act_all)
        for act in _groups(act_all, j1 - j0 + 1, t):
            a_ = acc[act]
            samples += _reduce_chunk(src, fac, rays, act, j0, j1, op, a_, dtype)
            acc[act] = a_
    for j0, j1 in _edge_windows(fac, opts, R):
        idx = _edge_batch(edges, j0, j1)
        if len(idx):
            a_ = e_acc[idx]
            samples += _reduce_chunk(src, fac, edges, idx, j0, j1, op, a_, dtype)
            e_acc[idx] = a_

    def finish(acc, rays):
        length = rays.s_out - rays.s_in                              # plane steps inside the box
        if extremum:
            lo, sc = _lut_map(scene.volume, _lut_bins(scene, opts))
            hit = (acc > 0) & torch.isfinite(acc)
            value = lo + (acc - 1.5) / sc if sc > 0 else torch.full_like(acc, lo)
            value = torch.where(hit, value, torch.zeros_like(value))
        else:
            hit = length > 0
            if isinstance(op, Average):
                value = acc / torch.where(hit, length, torch.ones_like(length)).to(dtype)
            else:
                step = fac.step_world if rays.step_world is None else rays.step_world
                value = acc * step
        if isinstance(op, XRay):
            c, a_ = op.finish({"integral": value.reshape(-1)})
        else:
            c, a_ = classify_profile(value.reshape(-1), hit.reshape(-1), tf)
        return c.to(dtype).T, a_.to(dtype)

    c, a_ = finish(acc, rays)
    colour, alpha = c.reshape(3, n, t, t), a_.reshape(n, t, t)
    if R:
        e_c, e_a = finish(e_acc, edges)
    else:
        e_c, e_a = torch.zeros(3, 0, dtype=dtype, device=device), torch.zeros(0, dtype=dtype, device=device)
    return colour, alpha, e_c, e_a, samples


def _reduce_chunk(src, fac, rays: _Rays, group, j0, j1, op, acc, dtype) -> int:
    """Reduce planes ``j0 .. j1`` of the batch entries ``group`` of ``rays`` into ``acc (G, h, w)``
    (in place): max / min of the LUT coordinate (0: no sample) or the sum of values weighted by
    their plane steps."""
    smp = _resample(src, fac, rays.take(group), j0, j1, dtype)
    v = smp.out[:, 0]                                                  # (K, G, h, w)
    if isinstance(op, MIP):
        acc.copy_(torch.maximum(acc, v.amax(0)))
    elif isinstance(op, MinIP):
        acc.copy_(torch.minimum(acc, v.masked_fill(v == 0, math.inf).amin(0)))
    else:
        for p in range(v.shape[0]):
            if _plane_weight(j0 + p, fac.last) != 1.0:
                v[p] *= 0.5
        acc.add_(v.sum(0))
    return v.numel()


def _reduce_ends(end: _End, op, acc) -> int:
    """Fold the rays' first or last samples into ``acc (*S)``: their values, or weight · value."""
    if len(end.ray) == 0:
        return 0
    a_flat, v = acc.view(-1), end.vals[0].to(acc.dtype)
    if isinstance(op, MIP):
        a_flat[end.ray] = torch.maximum(a_flat[end.ray], v)
    elif isinstance(op, MinIP):
        a_flat[end.ray] = torch.minimum(a_flat[end.ray], v)
    else:
        a_flat[end.ray] += end.w.to(acc.dtype) * v
    return len(end.ray)


register(MethodSpec("shearwarp", ShearWarpOptions, render, supports, "hybrid",
                    "shear-warp factorization: sheared slices composited in an intermediate image, "
                    "then one 2-D warp",
    sweeps={"intermediate_scale": (0.5, 1.5, 2.0), "classification": ("post", "pre"),
            "early_termination": (None, 0.95, 0.999), "skip_empty": (False, True),
            "slice_oversampling": (2, 4), "lut_bins": (256, 4096)},
    combos=({"intermediate_scale": 2.0, "slice_oversampling": 2},),
    quick_sweeps={"intermediate_scale": (0.5, 2.0), "classification": ("post", "pre"),
                  "early_termination": (None,), "slice_oversampling": (2,)},
))
