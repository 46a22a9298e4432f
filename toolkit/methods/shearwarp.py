"""Shear-warp factorization (Lacroute & Levoy 1994): a hybrid of object and image order.

The viewing transform is factored into a *shear* of the volume's slices and a 2-D *warp*:

1. Principal axis ``c``: the volume axis most parallel to the view direction in index space
   (``argmax |forward / spacing|``), so consecutive slices perpendicular to it are crossed at most
   one voxel apart sideways. The slices' own axes ``a`` (columns) and ``b`` (rows) span the
   *intermediate image*, which lies on the front slice (the base plane).
2. Shear: every intermediate pixel is one viewing ray; it meets slice ``k`` at
   ``(a, b) = (au[k]·iu + ab[k], bv[k]·iv + bb[k])`` — a per-slice translation (orthographic) or a
   translation and scale (perspective). All slices of a chunk are resampled by ONE batched bilinear
   2-D ``grid_sample`` (input ``(K, C, n_b, n_a)``, grid ``(K, rows, cols, 2)``): the vectorized,
   threaded fast path in torch.
3. Classification and compositing in the intermediate image, slice by slice front to back
   (alpha), or as order-independent reductions (mip, minip, average, xray).
4. Warp: one bilinear ``grid_sample`` maps the intermediate image (premultiplied colour and
   opacity) to the final image; affine for orthographic cameras, projective for perspective ones.

Work is organised in tiles of the intermediate image: per chunk of slices only the tiles that the
chunk's non-transparent cells project onto (empty-space skipping, the torch analogue of Lacroute's
run-length encoding: a summed-area table of non-transparent cells per chunk, cached per TF) and
whose pixels are not yet opaque (early ray termination) are resampled. The resampling grid for a
chunk lists just those tiles, so skipped work costs nothing; the tiles are processed in groups of
about ``_GROUP_SAMPLES`` samples, which bounds memory whatever the image size.

Shading (``scene.shading``): the central-difference gradient (``reconstruction.grid_gradient``)
is resampled with the slices and normalized per sample, as the ray caster does; the headlight is
``-forward`` (orthographic) or the direction to the eye of each intermediate ray (perspective).

Sampling along a ray is one sample per slice (``slice_oversampling`` m: m per slice spacing, the
in-between planes interpolated linearly from their two slices): the world distance between samples
is ``spacing_c / (m·|cos θ|)`` (θ between the ray and the principal axis); opacities are corrected
for it. The first and last plane stand for half a step (the trapezoid rule: a ray through both end
faces integrates exactly its length); a ray that enters through a side face gets its first sample
at the first plane inside the box (up to one step of difference from a ray caster's exact
clipping). The intermediate grid is phased so that the central final pixel's ray is an intermediate
ray: for axis-parallel views the warp is a pure translation by whole pixels and blurs nothing.

Post-classification uses a lookup table over the volume's value range (``lut_bins`` bins, nearest
bin; 4096 across the TF's domain by default): the resampled value indexes a table of
opacity-weighted colour and transmittance that already includes the frame's opacity correction,
so classification costs one gather per sample.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F

from .. import reconstruction as rec
from ..compositing import MIP, Alpha, Average, MinIP, XRay, classify_profile, on_background
from ..plan import plan as make_plan
from ..transfer import TransferFunction1D, log_transmittance
from . import MethodSpec, register

CLASSIFICATIONS = ("post", "pre")
SUPPORTED_OPERATORS = ("alpha", "mip", "minip", "average", "xray")
_OPERATOR_TYPES = (Alpha, MIP, MinIP, Average, XRay)
# a normalized grid coordinate far outside [-1, 1]: with zero padding every tap reads 0 (the
# sentinel of "no sample here": LUT index 0 is transparent, pre-classified RGBA 0 is transparent)
_FAR = -16.0
# samples resampled per batched grid_sample call (the working set; never changes the image)
_GROUP_SAMPLES = 1 << 21
# cache the oversampled sample planes up to this many elements (1 GiB of float32)
_PLANES_MAX = 1 << 28
# transmittance below this is set to 0 (denormal arithmetic is ~100x slower on x86)
_T_FLOOR = 1e-30
_AXES = "xyz"


@dataclass(frozen=True)
class ShearWarpOptions:
    """Knobs of the shear-warp renderer.

    intermediate_scale: intermediate-image pixels per final pixel along each image axis (the
        intermediate pixel's projection is ``1 / intermediate_scale`` final pixels). 1.0 keeps the
        final image as sharp as a ray caster's up to the bilinear warp; 2.0 is sharper and ~4x the
        work; below 1 is faster and blurrier.
    classification: "post" (resample the value, classify through the TF's lookup table; needs a
        1-D TF) or "pre" (classify the grid once, resample RGBA; any TF, alpha compositing only).
    early_termination: stop compositing a tile of the intermediate image once all its pixels reach
        this opacity (lecture slide 39), or None to composite every slice.
    skip_empty: resample only tiles onto which non-transparent cells of the chunk project (alpha).
    chunk_slices: slices resampled by one batched ``grid_sample`` (memory and the granularity of
        skipping and termination; never the image).
    tile: side of the intermediate-image tiles, in pixels (granularity of skipping; not the image).
    lut_bins: bins of the post-classification lookup table (nearest bin) over the volume's value
        range; None: 4096 bins across the TF's domain (4096 to 65536 in all). A small table stays
        in cache: the lookup is a large part of the frame.
    slice_oversampling: samples per slice spacing along the rays. 1 is classic shear-warp (one
        bilinear sample per slice); m > 1 inserts m - 1 slices linearly interpolated between
        neighbours (trilinear reconstruction), for thin features; m times the work.
    """
    intermediate_scale: float = 1.0
    classification: str = "post"
    early_termination: float | None = 0.999
    skip_empty: bool = True
    chunk_slices: int = 16
    tile: int = 16
    lut_bins: int | None = None
    slice_oversampling: int = 1

    def __post_init__(self):
        s = float(self.intermediate_scale)
        if not (math.isfinite(s) and 0.05 <= s <= 8):
            raise ValueError(f"intermediate_scale must lie in [0.05, 8], got {self.intermediate_scale}")
        if self.classification not in CLASSIFICATIONS:
            raise ValueError(f"classification must be one of {', '.join(CLASSIFICATIONS)}; "
                             f"got {self.classification!r}")
        if self.early_termination is not None and not (0 < float(self.early_termination) <= 1):
            raise ValueError(f"early_termination must lie in (0, 1] or be None, got {self.early_termination}")
        if not isinstance(self.skip_empty, bool):
            raise ValueError(f"skip_empty must be True or False, got {self.skip_empty!r}")
        for name, lo in (("chunk_slices", 1), ("tile", 2), ("lut_bins", 2), ("slice_oversampling", 1)):
            v = getattr(self, name)
            if name == "lut_bins" and v is None:
                continue
            if isinstance(v, bool) or not isinstance(v, int) or v < lo:
                raise ValueError(f"{name} must be an integer >= {lo}, got {v!r}")


# -- what is supported ------------------------------------------------------------------------------
def supports(scene, options: ShearWarpOptions) -> None:
    op, tf, vol = scene.compositing, scene.transfer, scene.volume
    if type(op) not in _OPERATOR_TYPES:
        raise ValueError(f"shearwarp supports compositing {', '.join(SUPPORTED_OPERATORS)}; got {op.name!r}")
    if isinstance(op, Alpha):
        if options.classification == "post" and not isinstance(tf, TransferFunction1D):
            raise ValueError(f"shearwarp classification='post' needs a 1-D value transfer function "
                             f"(TransferFunction1D); got {type(tf).__name__}: use classification='pre'")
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

    Sample planes sit at ``z_j = j / m`` along the principal axis ``c`` (``m`` = slice
    oversampling, ``j = 0 .. n_pos - 1``; integer ``z`` are the volume's slices; ``front`` is the
    slice nearest the eye, the base plane). Plane ``j`` is sampled at column ``a = au[j]·iu + ab[j]``
    and row ``b = bv[j]·iv + bb[j]`` for intermediate pixel ``(iv, iu)``, all ``(n_pos,)``.
    The intermediate image is ``hi × wi`` pixels, padded to ``hp × wp`` (whole tiles).
    ``step_world``: the world distance between sample planes along each intermediate ray, and
    ``ratio`` the same in opacity unit distances: floats (orthographic) or ``(hp, wp)``
    (perspective); ``to_eye`` ``(3,)`` or ``(3, hp, wp)``: the unit direction to the eye (the
    headlight). ``warp`` ``(1, H, W, 2)``: the final pixel centres in the padded intermediate image,
    in ``grid_sample``'s normalized coordinates (align_corners=True).
    """
    c: int
    a: int
    b: int
    n_c: int
    n_a: int
    n_b: int
    m: int
    n_pos: int
    front: int
    au: torch.Tensor
    ab: torch.Tensor
    bv: torch.Tensor
    bb: torch.Tensor
    hi: int
    wi: int
    hp: int
    wp: int
    ratio: object
    step_world: object
    to_eye: torch.Tensor
    warp: torch.Tensor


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


def factorize(scene, opts: ShearWarpOptions) -> _Factor:
    """The shear (per-slice maps), the intermediate image's extent and resolution, and the warp."""
    cam, vol = scene.camera, scene.volume
    c, d, eye = _principal(cam, vol)
    a, b = _slice_axes(c)
    dims = vol.dims
    n_c, n_a, n_b = dims[c], dims[a], dims[b]
    s = torch.tensor(vol.spacing, dtype=torch.float64)
    o = torch.tensor(vol.origin, dtype=torch.float64)
    m = opts.slice_oversampling
    n_pos = (n_c - 1) * m + 1
    k = torch.arange(n_pos, dtype=torch.float64) / m      # plane positions along c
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
    # is a translation (axis-parallel views) resample nothing in the warp
    mid_a, mid_b, mid_ok = base_of(*_pixel_rays(cam, torch.tensor(float(w // 2), dtype=torch.float64),
                                                torch.tensor(float(h // 2), dtype=torch.float64)))
    if bool(mid_ok):
        a0 = float(mid_a) - math.ceil((float(mid_a) - a_lo) / du - 1e-9) * du
        b0 = float(mid_b) - math.ceil((float(mid_b) - b_lo) / dv - 1e-9) * dv
    else:
        a0, b0 = a_lo, b_lo
    wi = int(math.floor((a_hi - a0) / du + 1e-9)) + 2
    hi = int(math.floor((b_hi - b0) / dv + 1e-9)) + 2
    if wi * hi > (1 << 26):
        raise ValueError(f"shearwarp supports intermediate images up to 2^26 pixels; this view needs "
                         f"{hi}x{wi}: lower intermediate_scale (now {scale}) or frame the volume")
    t = opts.tile
    wp, hp = -(-wi // t) * t, -(-hi // t) * t

    # per-slice maps from intermediate pixels to slice coordinates
    au, ab = p * du, p * a0 + qa
    bv, bb = p * dv, p * b0 + qb

    # per-intermediate-pixel ray geometry: step between slices, ratio, headlight
    unit = scene.transfer.unit_distance(vol)
    if eye is None:
        dw = d * s                                   # world step per unit index along the ray
        step_world = float(torch.linalg.vector_norm(dw) / abs(float(d[c]))) / m
        to_eye = -torch.tensor(cam.forward, dtype=torch.float64)
        ratio = step_world / unit
    else:
        iu = torch.arange(wp, dtype=torch.float64)
        iv = torch.arange(hp, dtype=torch.float64)
        dirn = torch.zeros(hp, wp, 3, dtype=torch.float64)
        dirn[..., a] = (a0 + iu * du)[None, :] - eye[a]
        dirn[..., b] = (b0 + iv * dv)[:, None] - eye[b]
        dirn[..., c] = front - eye[c]
        dw = dirn * s
        norm = torch.linalg.vector_norm(dw, dim=-1)
        step_world = norm / abs(float(front - eye[c])) / m
        to_eye = (-dw / norm[..., None]).permute(2, 0, 1).contiguous()
        ratio = step_world / unit

    # the warp: final pixel centres -> intermediate pixel coordinates, normalized
    cols = torch.arange(w, dtype=torch.float64)
    rows = torch.arange(h, dtype=torch.float64)
    if eye is None:    # orthographic: the map is affine, from three pixels
        pa, pb, _ = base_of(*_pixel_rays(cam, torch.tensor([0.0, 1.0, 0.0], dtype=torch.float64),
                                         torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64)))
        pa = pa[0] + (pa[1] - pa[0]) * cols[None, :] + (pa[2] - pa[0]) * rows[:, None]
        pb = pb[0] + (pb[1] - pb[0]) * cols[None, :] + (pb[2] - pb[0]) * rows[:, None]
        pok = torch.ones(h, w, dtype=torch.bool)
    else:              # perspective: projective, per pixel
        pa, pb, pok = base_of(*_pixel_rays(cam, cols[None, :].expand(h, w), rows[:, None].expand(h, w)))
    gx = (pa - a0) / du * (2.0 / (wp - 1)) - 1.0
    gy = (pb - b0) / dv * (2.0 / (hp - 1)) - 1.0
    gx = torch.where(pok, gx, torch.full_like(gx, _FAR))
    gy = torch.where(pok, gy, torch.full_like(gy, _FAR))
    warp = torch.stack([gx, gy], -1)[None]
    return _Factor(c, a, b, n_c, n_a, n_b, m, n_pos, front, au, ab, bv, bb, hi, wi, hp, wp, ratio, step_world,
                   to_eye, warp)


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


def _stack(scene, opts, fac, kind: str, shaded: bool, stats, dtype):
    """The slice stack ``(n_c, C, n_b, n_a)`` for this frame's principal axis, and the sample
    planes ``(n_pos, C, n_b, n_a)``: the stack itself, or with the in-between planes of slice
    oversampling (None where those would exceed ``_PLANES_MAX`` elements: then they are
    interpolated per chunk). ``kind``: "lut" (LUT coordinates, see :func:`_lut_map`), "value"
    (raw values), "rgba" (pre-classified). Both are cached on the volume."""
    vol, tf = scene.volume, scene.transfer
    key = ("shearwarp", kind, fac.c, shaded, dtype,
           _lut_bins(scene, opts) if kind == "lut" else None, tf.key if kind == "rgba" else None)

    def build():
        parts = []
        if kind == "lut":
            lo, sc = _lut_map(vol, _lut_bins(scene, opts))
            parts.append(vol.data.to(dtype).sub(lo).mul_(sc).add_(1.5)[None])
        elif kind == "value":
            parts.append(vol.data.to(dtype)[None])
        else:
            parts.append(_classify_grid(vol, tf, dtype))
        if shaded:
            parts.append(rec.grid_gradient(vol).to(dtype))
        return _to_slices(torch.cat(parts, 0), fac.c, fac.a, fac.b)

    stack = stats.cached(vol, key, build)
    m = fac.m
    if m == 1:
        return stack, stack
    if stack.numel() * m > _PLANES_MAX:
        return stack, None

    def planes():
        out = torch.empty((fac.n_pos,) + tuple(stack.shape[1:]), dtype=stack.dtype, device=stack.device)
        out[::m] = stack
        for r in range(1, m):
            torch.lerp(stack[:-1], stack[1:], r / m, out=out[r::m])
        return out

    return stack, stats.cached(vol, key + ("planes", m), planes)


def _classify_grid(vol, tf, dtype) -> torch.Tensor:
    """Pre-classification: RGBA at every grid point, ``(4, D, H, W)``."""
    fields = {}
    if "gradient_magnitude" in tf.needs:
        fields["gradient_magnitude"] = torch.linalg.vector_norm(rec.grid_gradient(vol), dim=0)
    if "labels" in tf.needs:
        fields["labels"] = vol.labels
    rgba = tf.classify(vol.data.to(torch.float64), **fields)
    return rgba.movedim(-1, 0).to(dtype)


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
    alpha = -torch.expm1(base[:, 3] * ratio)
    return torch.cat([base[:, :3] * alpha[:, None], trans[:, None]], 1).to(dtype).contiguous()


def _gather4(table: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """Rows of a ``(L, 4)`` table at ``idx (...)`` -> ``(..., 4)``. For float32, the 4 channels are
    gathered as one complex128 element (one 16-byte load per sample: ~3x faster than indexing)."""
    if table.dtype == torch.float32:
        flat = table.view(torch.complex128).reshape(-1)
        return torch.view_as_real(flat.take(idx)).view(torch.float32)
    return table[idx]


# -- empty-space skipping ------------------------------------------------------------------------------
def _occupancy(scene, opts, fac, stack, kind, chunks, stats):
    """Summed-area tables ``(n_chunks, n_b, n_a)`` int32 of the chunks' non-transparent cells.

    A cell (the square between four neighbouring samples of a slice; between two slices, the cube
    of eight) is non-transparent when the TF is non-zero anywhere in its value range (post, via the
    LUT) or any corner's α > 0 (pre); bilinear and trilinear interpolation never leave that range.
    A chunk's table ORs the cells of all its sample planes."""
    vol, tf = scene.volume, scene.transfer
    m = fac.m
    key = ("shearwarp", "occupancy", kind, fac.c, tuple(chunks), m, _lut_bins(scene, opts), tf.key,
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
        # per slice: cell ranges (2-D), and between slices (3-D) when planes lie in between
        occ2, occ3 = [], []
        prev = None
        for k0 in range(0, n_c, 32):
            v = stack[k0:k0 + 32, 3:4] if kind == "rgba" else stack[k0:k0 + 32, :1]
            hi = F.max_pool2d(v, 2, stride=1)[:, 0]
            lo = -F.max_pool2d(-v, 2, stride=1)[:, 0] if kind == "lut" else hi
            occ2.append(occupied(lo, hi))
            if m > 1:
                if prev is not None:
                    lo = torch.cat([prev[0], lo]); hi = torch.cat([prev[1], hi])
                occ3.append(occupied(torch.minimum(lo[:-1], lo[1:]), torch.maximum(hi[:-1], hi[1:])))
                prev = (lo[-1:], hi[-1:])
        occ2 = torch.cat(occ2)
        occ3 = torch.cat(occ3) if m > 1 else None
        sums = []
        for j0, j1 in chunks:
            ks = [j // m for j in range(j0, j1 + 1) if j % m == 0]
            ks3 = sorted({j // m for j in range(j0, j1 + 1) if j % m != 0})
            occ = torch.zeros(occ2.shape[1:], dtype=torch.bool, device=dev)
            if ks:
                occ |= occ2[ks[0]:ks[-1] + 1].any(0)
            if ks3:
                occ |= occ3[ks3[0]:ks3[-1] + 1].any(0)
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
    project onto (footprint) and, with ``sat``, that see a non-transparent cell."""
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
    m = fac.m
    r0, r1, c0, c1 = rect
    z = torch.arange(j0, j1 + 1, dtype=torch.float64) / m
    k = z.floor().clamp(max=fac.n_c - 2)
    f = (z - k).to(stack.dtype).to(stack.device)
    k = k.long().to(stack.device)
    sub = stack[:, :, r0:r1 + 1, c0:c1 + 1]
    lo = sub.index_select(0, k)
    return lo.lerp_(sub.index_select(0, k + 1), f[:, None, None, None])


def _axis_coords(scale_j, shift_j, pix, n: int, offset: int, size: int, dtype):
    """Normalized coordinates ``(K, T, t)`` of slice positions ``scale_j·pix + shift_j`` in a
    sub-range ``offset .. offset+size-1`` of a slice axis of ``n`` samples, and whether they lie
    inside the slice; positions outside get the far sentinel (zero padding reads 0 there)."""
    pos = scale_j[:, None, None] * pix[None] + shift_j[:, None, None]
    tol = 1e-6
    inside = (pos >= -tol) & (pos <= n - 1 + tol)
    pos = pos.clamp(0, n - 1) - offset
    g = pos * (2.0 / (size - 1)) - 1.0 if size > 1 else torch.zeros_like(pos)
    g = torch.where(inside, g, torch.full_like(g, _FAR))
    return g.to(dtype), inside


def _resample(stack, planes, fac, tiles, j0: int, j1: int, act: torch.Tensor, dtype):
    """Resample planes ``j0 .. j1`` at the active tiles ``act (T,)``: ``(K, C, T, t, t)`` plus the
    in-slice masks of columns and rows, ``(K, T, t)`` each. ``planes``: the cached sample planes,
    or None to interpolate them from ``stack`` here."""
    t = tiles.t
    K = j1 - j0 + 1
    T = len(act)
    dev = act.device
    js = torch.arange(j0, j1 + 1, device=dev)
    if planes is not None:
        rect = (0, fac.n_b - 1, 0, fac.n_a - 1)
    else:  # interpolate only the part of the slices that the active tiles read
        a_lo, a_hi, b_lo, b_hi = _tile_ranges(fac, tiles, j0, j1, act)
        r0 = min(max(int(math.floor(float(b_lo.min()))), 0), fac.n_b - 2)
        c0 = min(max(int(math.floor(float(a_lo.min()))), 0), fac.n_a - 2)
        r1 = min(max(int(math.ceil(float(b_hi.max()))), r0 + 1), fac.n_b - 1)
        c1 = min(max(int(math.ceil(float(a_hi.max()))), c0 + 1), fac.n_a - 1)
        rect = (r0, r1, c0, c1)
    r0, r1, c0, c1 = rect
    ar = torch.arange(t, dtype=torch.float64, device=dev)
    iu = (tiles.tx[act] * t).to(torch.float64)[:, None] + ar      # (T, t)
    iv = (tiles.ty[act] * t).to(torch.float64)[:, None] + ar
    gx, colin = _axis_coords(fac.au[js], fac.ab[js], iu, fac.n_a, c0, c1 - c0 + 1, dtype)
    gy, rowin = _axis_coords(fac.bv[js], fac.bb[js], iv, fac.n_b, r0, r1 - r0 + 1, dtype)
    grid = torch.empty(K, T, t, t, 2, dtype=dtype, device=dev)
    grid[..., 0].copy_(gx[:, :, None, :])                   # x varies along the tile's columns
    grid[..., 1].copy_(gy[:, :, :, None])                   # y along its rows
    slab = planes[j0:j1 + 1] if planes is not None else _slab(stack, fac, j0, j1, rect)
    out = F.grid_sample(slab, grid.reshape(K, T * t, t, 2), mode="bilinear",
                        padding_mode="zeros", align_corners=True)
    return out.reshape(K, stack.shape[1], T, t, t), colin, rowin


def _cos_headlight(grad: torch.Tensor, to_eye) -> torch.Tensor:
    """``|n·l|`` for gradients ``(K, 3, ...)`` and the headlight ``to_eye`` ``(3,)`` or
    ``(3, ...)``; 0 where the gradient vanishes (as :func:`toolkit.shading.normal_dot_eye`)."""
    g0, g1, g2 = grad[:, 0], grad[:, 1], grad[:, 2]
    if to_eye.dim() == 1:
        lx, ly, lz = (float(v) for v in to_eye)
        dot = g0 * lx
        dot.add_(g1, alpha=ly).add_(g2, alpha=lz)
    else:
        dot = g0 * to_eye[0]
        dot.addcmul_(g1, to_eye[1]).addcmul_(g2, to_eye[2])
    norm2 = g0 * g0
    norm2.addcmul_(g1, g1).addcmul_(g2, g2)
    # |dot| <= |g|: a vanishing gradient gives 0 · 1e12 = 0, never NaN
    return dot.abs_().mul_(norm2.clamp_min_(1e-24).rsqrt_()).clamp_(max=1.0)


def _end_weights(fac, j0: int, j1: int) -> list[float]:
    """Trapezoid weights of planes ``j0 .. j1``: the first and last plane stand for half a step."""
    return [0.5 if j in (0, fac.n_pos - 1) else 1.0 for j in range(j0, j1 + 1)]


# -- the frame -------------------------------------------------------------------------------------
def render(scene, opts: ShearWarpOptions, stats):
    """One frame: ``image (H, W, 3)``, ``alpha (H, W)``, no depth.

    ``stats.samples``: resampled slice samples (grid_sample outputs, tile padding included).
    ``stats.counters``: ``principal_axis`` ("x", "y", "z"), ``slices`` (along it),
    ``sample_planes`` (with oversampling), ``intermediate_height`` / ``_width``, ``tiles``, and per
    (chunk of planes, tile) pair: ``tile_chunks_sampled``, ``tile_chunks_empty`` (nothing
    non-transparent, or outside the chunk's footprint: not resampled) and
    ``tile_chunks_terminated`` (all pixels opaque: early ray termination).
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
    if pl.gradient:
        stats.ran("gradient")
    if pl.shading:
        stats.ran("shading")
    tiles = _Tiles(fac, opts.tile, device)
    fac.au, fac.ab, fac.bv, fac.bb = (x.to(device) for x in (fac.au, fac.ab, fac.bv, fac.bb))
    # sample planes in chunks of ascending position, visited front to back
    K = opts.chunk_slices
    chunks = [(j0, min(j0 + K, fac.n_pos) - 1) for j0 in range(0, fac.n_pos, K)]
    counters = {"principal_axis": _AXES[fac.c], "slices": fac.n_c, "sample_planes": fac.n_pos,
                "intermediate_height": fac.hi, "intermediate_width": fac.wi, "tiles": tiles.n,
                "tile_chunks_sampled": 0, "tile_chunks_empty": 0, "tile_chunks_terminated": 0}
    if isinstance(op, Alpha):
        colour, alpha, samples = _render_alpha(scene, opts, pl, fac, tiles, chunks, counters, stats,
                                               dtype, device)
    else:
        colour, alpha, samples = _render_profile(scene, opts, fac, tiles, chunks, counters, stats,
                                                 dtype, device)
    stats.samples = int(samples)
    stats.counters.update(counters)
    # the warp: premultiplied colour and opacity, one bilinear grid_sample
    inter = torch.cat([tiles.to_image(colour), tiles.to_image(alpha[None])], 0)[None]
    final = F.grid_sample(inter, fac.warp.to(device=device, dtype=dtype), mode="bilinear",
                          padding_mode="zeros", align_corners=True)[0]
    a_img = final[3].clamp(0, 1)
    image = on_background(final[:3].permute(1, 2, 0), a_img, scene.background)
    return image, a_img, None


def _groups(act: torch.Tensor, planes: int, tile: int):
    """Split the active tiles of a chunk into groups of about ``_GROUP_SAMPLES`` samples, which
    bounds the working set (and keeps it in cache) whatever the image size."""
    size = max(1, _GROUP_SAMPLES // (planes * tile * tile))
    return [act[i:i + size] for i in range(0, len(act), size)]


def _render_alpha(scene, opts, pl, fac, tiles, chunks, counters, stats, dtype, device):
    post = opts.classification == "post"
    shaded = pl.shading
    kind = "lut" if post else "rgba"
    stack, planes = _stack(scene, opts, fac, kind, shaded, stats, dtype)
    sat = _occupancy(scene, opts, fac, stack, kind, chunks, stats) if opts.skip_empty else None
    if sat is not None:
        stats.ran("skipping")
    todo = _chunk_tiles(fac, tiles, chunks, sat).to(device)
    n, t = tiles.n, tiles.t
    trans = torch.ones(n, t, t, dtype=dtype, device=device)
    colour = torch.zeros(n, t, t, 3, dtype=dtype, device=device)
    thr = opts.early_termination
    t_alive = None if thr is None or thr >= 1 else 1.0 - float(thr)
    ortho = not torch.is_tensor(fac.ratio)
    if ortho:
        to_eye = fac.to_eye
    else:
        ratio_t = tiles.from_image(fac.ratio[None].to(device=device, dtype=dtype))[0]
        eye_t = tiles.from_image(fac.to_eye.to(device=device, dtype=dtype))
    lut = _lut_table(scene, opts, torch.float64) if post else None
    fast = post and ortho   # the frame's step is folded into the table
    if fast:
        full = _frame_table(lut, fac.ratio, dtype).to(device)
        half = _frame_table(lut, fac.ratio * 0.5, dtype).to(device)
    elif post:
        base = lut.to(device=device, dtype=dtype)
    shading = scene.shading
    order = range(len(chunks)) if fac.front == 0 else range(len(chunks) - 1, -1, -1)
    samples = 0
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
        ends = _end_weights(fac, j0, j1)
        if not fast:
            w_end = torch.tensor(ends, dtype=dtype, device=device)[:, None, None, None]
        for act in _groups(act_all, len(ends), t):
            out, _, _ = _resample(stack, planes, fac, tiles, j0, j1, act, dtype)   # (K, C, T, t, t)
            samples += out.shape[0] * out.shape[2] * t * t
            if fast:
                idx = out[:, 0].to(torch.int64)
                g = _gather4(full, idx)                                       # (K, T, t, t, 4)
                for p, w in enumerate(ends):
                    if w != 1.0:
                        g[p] = _gather4(half, idx[p])
                prem, tr = g[..., :3], g[..., 3]
                if shaded:
                    prem = _shade_premultiplied(shading, prem, tr, _cos_headlight(out[:, 1:4], to_eye))
            else:
                if post:
                    v = _gather4(base, out[:, 0].to(torch.int64))
                    rgb, log_t = v[..., :3], v[..., 3]
                else:
                    rgb, log_t = out[:, :3].movedim(1, -1), log_transmittance(out[:, 3])
                log_t = log_t * (w_end * fac.ratio if ortho else w_end * ratio_t[act][None])
                tr = torch.exp(log_t)
                if shaded:
                    cos = _cos_headlight(out[:, -3:], to_eye.to(device=device, dtype=dtype) if ortho
                                         else eye_t[:, act])
                    rgb = shading.shade_cos(rgb, cos)
                prem = rgb * (-torch.expm1(log_t))[..., None]
            # front to back through the chunk: C += T·α'c, T *= 1 - α'
            tr_act = trans[act]
            c_act = colour[act]
            for p in (range(len(ends)) if fac.front == 0 else range(len(ends) - 1, -1, -1)):
                c_act.addcmul_(tr_act[..., None], prem[p])
                tr_act.mul_(tr[p])
            tr_act.masked_fill_(tr_act < _T_FLOOR, 0.0)
            trans[act] = tr_act
            colour[act] = c_act
    return colour.permute(3, 0, 1, 2), 1.0 - trans, samples


def _shade_premultiplied(shading, prem, tr, cos):
    """Blinn-Phong on opacity-weighted colours: α'·(c·(ka + kd·cos) + ks·cos^n), α' = 1 - tr.

    ``prem (..., 3)`` = α'·c, ``tr (...)``, ``cos (...)`` (overwritten)."""
    lit_factor = cos.mul(shading.diffuse).add_(shading.ambient)
    if shading.specular <= 0:
        return prem * lit_factor[..., None]
    spec = _pow_(cos, shading.shininess).mul_(torch.sub(shading.specular, tr, alpha=shading.specular))
    return torch.addcmul(spec[..., None], prem, lit_factor[..., None])


def _pow_(x: torch.Tensor, n: float) -> torch.Tensor:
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


def _render_profile(scene, opts, fac, tiles, chunks, counters, stats, dtype, device):
    """mip / minip / average / xray: order-independent reductions over the planes."""
    op, vol, tf = scene.compositing, scene.volume, scene.transfer
    extremum = isinstance(op, (MIP, MinIP))
    # extrema read LUT coordinates (>= 1.5 inside the slice, 0 outside); sums read raw values
    stack, planes = _stack(scene, opts, fac, "lut" if extremum else "value", False, stats, dtype)
    todo = _chunk_tiles(fac, tiles, chunks, None).to(device)
    n, t = tiles.n, tiles.t
    if extremum:
        best = torch.full((n, t, t), 0.0 if isinstance(op, MIP) else math.inf, dtype=dtype, device=device)
    else:
        total = torch.zeros(n, t, t, dtype=dtype, device=device)
        weight = torch.zeros(n, t, t, dtype=dtype, device=device)
    samples = 0
    for i, (j0, j1) in enumerate(chunks):
        active = todo[i]
        counters["tile_chunks_empty"] += int(n - int(active.sum()))
        act_all = active.nonzero()[:, 0]
        counters["tile_chunks_sampled"] += len(act_all)
        w = torch.tensor(_end_weights(fac, j0, j1), dtype=dtype, device=device)
        for act in _groups(act_all, j1 - j0 + 1, t):
            out, colin, rowin = _resample(stack, planes, fac, tiles, j0, j1, act, dtype)
            v = out[:, 0]                                                     # (K, T, t, t)
            samples += v.numel()
            if isinstance(op, MIP):
                best[act] = torch.maximum(best[act], v.amax(0))
            elif isinstance(op, MinIP):
                best[act] = torch.minimum(best[act], v.masked_fill(v == 0, math.inf).amin(0))
            else:
                total[act] += torch.einsum("k,ktij->tij", w, v)
                weight[act] += torch.einsum("k,kti,ktj->tij", w, rowin.to(dtype), colin.to(dtype))
    if extremum:
        lo, sc = _lut_map(vol, _lut_bins(scene, opts))
        hit = (best > 0) & torch.isfinite(best)
        value = lo + (best - 1.5) / sc if sc > 0 else torch.full_like(best, lo)
        value = torch.where(hit, value, torch.zeros_like(value))
    else:
        hit = weight > 0
        if isinstance(op, Average):
            value = total / torch.where(hit, weight, torch.ones_like(weight))
        else:
            step = fac.step_world if not torch.is_tensor(fac.step_world) else \
                tiles.from_image(fac.step_world[None].to(device=device, dtype=dtype))[0]
            value = total * step
    if isinstance(op, XRay):
        c, a_ = op.finish({"integral": value.reshape(-1)})
    else:
        c, a_ = classify_profile(value.reshape(-1), hit.reshape(-1), tf)
    colour = c.to(dtype).T.reshape(3, n, t, t)
    return colour, a_.to(dtype).reshape(n, t, t), samples


register(MethodSpec("shearwarp", ShearWarpOptions, render, supports, "hybrid",
                    "shear-warp factorization: sheared slices composited in an intermediate image, "
                    "then one 2-D warp"))
