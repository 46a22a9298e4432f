"""Object-order splatting (Westover 1990/1991; EWA: Zwicker et al. 2001; image-aligned sheets:
Mueller & Crawfis 1998; post-classified sheets: Mueller, Möller & Crawfis 1999) — lecture slides 44–48.

The volume is modelled as a sum of finite, spherically symmetric kernels (``toolkit.footprint``),
one per voxel, scaled by the voxel spacing. Every voxel that can contribute is *projected*: its
kernel's integral along the viewing rays — its **footprint** — is read from a precomputed table and
spread over the pixels it covers. Nothing loops over voxels or pixels in Python; the loops run over
chunks of sheets and chunks of voxels, and every voxel-to-pixel contribution is a batched
``index_add_``.

**Footprint geometry.** With ``S = diag(spacing)`` and ``M`` the Jacobian of the map from world to
*ray space* ``(column, row, camera depth)`` (constant for orthographic cameras; the local affine
approximation of the projection at the voxel for perspective ones), the kernel in ray space is
``k(|B⁻¹ y|)`` with ``B = M S``. Its integral along a ray is the elliptical footprint
``F(√(δqᵀ Σ⁻¹ δq))``, ``Σ = [B Bᵀ]₂ₓ₂`` (the projected kernel's 2-D covariance up to the kernel's
variance): circular and the same for every view when the spacing is isotropic and the camera
orthographic, elliptical otherwise (EWA). Antialiasing is EWA's low-pass where it matters: a
footprint smaller than a pixel along some axis is widened to the pixel's variance there
(``v`` = 1/12 px², the second moment of the pixel's box: what supersampling averages over), as
if convolved with a pixel-sized Gaussian; larger footprints are left alone, so magnified views
are not blurred (the approximate EWA filter of Botsch et al. 2005).

The affine approximation fails where a kernel comes close to a perspective eye (it is not even
defined for a kernel the eye plane cuts): voxels nearer than :data:`EXACT_DEPTH` kernel depths get
**exact footprints** instead, ``F(r)`` of the index-space distance ``r`` between the voxel and each
pixel's ray.

**The box.** The volume ends at its outermost samples (``DESIGN.md``), the kernels do not: a kernel
near a face reaches out of the box and its neighbours beyond the face are missing, so near faces
the splatted field would fall to about half and spill out. Two things make the splat reconstruct
the same bounded field as the prefilter assumes (whole-sample mirrored boundaries):

- **ghost voxels**: the voxels are extended by their mirror images a few layers beyond every face
  (sheets of values: within the slice plane), so the reconstruction inside the box is complete and
  interpolates the data up to the faces;
- **clipping**: operators that accumulate along the ray (xray, average, pre-classified alpha) cut
  every kernel that reaches out of the box — or before the rays' start (the near plane, the eye) —
  to each ray's segment ``[t_near, t_far]`` with the footprint-slice table ``C(r, ζ)``. Kernels wholly
  inside are splatted whole (the common case, and the only one for volumes with empty borders).
  Sheets of values need no cut: the ray integration between the sheets is clipped to the box, and
  mip takes its maximum over the part of the profile inside the box.

**Opacity (classification="pre").** Each voxel is classified (and pre-shaded with its gradient
normal). Its opacity ``α`` (per opacity unit distance ``Δ0``) is an extinction ``τ = -ln(1 - α)/Δ0``;
the voxel adds ``τ`` times its footprint (its kernel's line integral in world units, clipped to the
box) to the optical depth of each pixel, so a homogeneous region has the ray caster's Beer–Lambert
optical depth. Colour accumulates premultiplied by the same weights.

**classification="post"** (the default, like the ray caster's) splats the *value* (and gradient)
instead: each sheet holds its reconstructed field — for axis-aligned sheets the 2-D reconstruction
of its slice where each ray crosses it (in-slice footprints: the voxel's disc in the slice plane
seen through the camera), for image-aligned slabs ``∫f ds / ℓ`` over the slab's path ``ℓ``; along
every ray the sheet values are interpolated linearly, classified, shaded and opacity-corrected for
the length of ray each sample stands for (clipped to the box) — the ray caster's post-classification
with samples taken from the sheets (Mueller, Möller & Crawfis 1999). Splatted values are
*prefiltered* so the kernel reconstruction interpolates the voxels instead of blurring them
(``toolkit.footprint.prefilter``: in 3-D, or within the slices for axis-aligned sheets, whose
whole-kernel sheets reconstruct the 2-D footprint of a slice). Voxels whose whole kernel
neighbourhood classifies to zero opacity are never splatted.

**Compositing.** ``alpha``: voxels are grouped into sheets — slices perpendicular to the volume axis
most parallel to the view (``sheet_mode="axis_aligned"``, Westover's sheet buffer) or slabs parallel
to the image plane that cut every kernel into footprint slices (``"image_aligned"``, Mueller &
Crawfis: no popping when the major axis switches). Within a sheet optical depth and premultiplied
colour add up; the sheets are composited front to back. ``xray`` and ``average`` accumulate the line
integral ``∫f ds`` order-independently in one buffer (the average divides by the ray's length in the
box). ``mip`` keeps the running maximum of the sheets' reconstructed values.

**Rasterization.** Where all voxels share one footprint (orthographic cameras) a sheet's voxel
centres are splatted into the sheet image (at half-pixel cells, quadratic B-spline weights), which
is then convolved once with the footprint (depthwise ``conv2d``); otherwise every voxel gets its own
elliptical stamp, evaluated in batches.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F

from .. import reconstruction as rec
from ..camera import ray_box
from ..classify import classify_grid, grid_inputs, tf_inputs
from ..compositing import LOG_T_FLOOR, MIP, Alpha, Average, XRay, classify_profile, on_background
from ..footprint import (DEFAULT_RADIUS, DEFAULT_SIGMA, KERNELS, FootprintTable, footprint_table, prefilter,
                         table_is_cached)
from ..plan import plan as make_plan
from ..shading import normal_dot_eye
from ..transfer import TransferFunction1D, log_transmittance
from . import MethodSpec, register

SHEET_MODES = ("axis_aligned", "image_aligned")
RASTERIZERS = ("auto", "stamp", "convolve")
CLASSIFICATIONS = ("post", "pre")
SUPPORTED_OPERATORS = ("alpha", "mip", "average", "xray")
_SUPPORTED_TF_FIELDS = frozenset({"value", "gradient_magnitude", "labels", "curvature", "normal_eye", "position"})
_PRE_ONLY_FIELDS = frozenset({"labels"})   # categorical, not interpolated: classified at the voxels
SUPERSAMPLE = 2                 # canvas cells per pixel (per axis) of the shared-footprint convolution
# per-axis variance (px²) the quadratic B-spline splat into those cells adds: 1/4 cell²
SPLAT_VARIANCE = 0.25 / SUPERSAMPLE ** 2
# the EWA low-pass: a Gaussian with the pixel box's second moment (1/12 px² per axis), which is what
# averaging over the pixel (supersampling) does to a footprint below a pixel
PIXEL_VARIANCE = 1.0 / 12.0
# perspective voxels nearer the eye than this many kernel depth extents get exact footprints (the
# local affine approximation errs by about (extent / depth)², 6 % at the limit)
EXACT_DEPTH = 4.0


@dataclass(frozen=True)
class SplatOptions:
    """Knobs of the splatter.

    kernel: reconstruction kernel: "gaussian" (truncated), "bspline" (radial cubic B-spline) or
        "tent" (radial linear); all spherically symmetric, normalized to unit integral in voxel units.
    radius: kernel support radius in voxel units (None: the kernel's default, 2 for gaussian and
        bspline, 1.5 for tent).
    sigma: the Gaussian's standard deviation in voxel units (gaussian only).
    table_resolution: footprint table samples over the radius (the slice table has twice as many
        depths); tables are built once per kernel and cached.
    classification: "post" (splat values and gradients, classify and shade along each ray from
        the sheets, like the ray caster's default), "pre" (classify and shade every voxel, splat
        colour and extinction: classic splatting), or None: "post", except "pre" for transfer
        functions over labels. Post-classified curvature TFs splat the principal curvatures taken
        at the voxels, like the gradients. mip, average and xray always reduce values.
    prefilter: where values are splatted (classification="post", mip, average, xray), splat
        coefficients prefiltered so that the kernel reconstruction interpolates the voxel values
        (exactly, in the DCT-I basis; cached per volume and kernel) instead of blurring them by the
        kernel; the pre-classified splat of colour and opacity is never prefiltered.
    sheet_mode: "axis_aligned" (sheet buffers perpendicular to the major viewing axis) or
        "image_aligned" (slabs parallel to the image plane, kernels cut into footprint slices).
    sheet_thickness: sheet thickness in units of the smallest voxel spacing; axis-aligned sheets
        hold ``round(thickness·min_spacing/spacing_axis) >= 1`` voxel slices. None: one slice for
        axis-aligned sheets, half a voxel for image-aligned slabs.
    subsamples: classification="post": samples per interval between consecutive sheets along each
        ray (values interpolated linearly between the sheets).
    antialiasing: the EWA low-pass where a footprint is smaller than a pixel: its screen
        variance raised to at least ``pixel_variance`` along every axis (the footprint convolved
        with a pixel-sized Gaussian there; larger footprints are left as they are, so magnified
        views are not blurred), each footprint normalized over the pixels it covers; False samples
        the footprint at pixel centres as is (aliasing where footprints shrink below a pixel). The
        convolution path's half-pixel canvas low-passes by its B-spline (1/16 px²) in any case.
    pixel_variance: the low-pass's variance in pixels² (default 1/12, the pixel box's: a footprint
        below a pixel is averaged over it as supersampling would; larger values blur).
    rasterize: "auto" (convolution where the footprint is shared: orthographic cameras, for
        image-aligned slabs when the Gaussian kernel slices separably; per-voxel stamps elsewhere),
        "stamp", or "convolve" (orthographic only; image-aligned slabs of non-Gaussian kernels then
        take the central line's slice fractions for the whole footprint, an approximation).
    cull: mip / average / xray skip voxels with ``|value| <= cull·max|value|`` (0: exact zeros only).
        Alpha compositing skips voxels whose classified opacity is zero (pre) or whose whole kernel
        neighbourhood classifies to zero opacity (post).
    chunk_entries: voxel-pixel contributions evaluated per batch (memory only, never the image).
    """
    kernel: str = "gaussian"
    radius: float | None = None
    sigma: float = DEFAULT_SIGMA
    table_resolution: int = 64
    classification: str | None = None
    prefilter: bool = True
    sheet_mode: str = "axis_aligned"
    sheet_thickness: float | None = None
    subsamples: int = 2
    antialiasing: bool = True
    pixel_variance: float = PIXEL_VARIANCE
    rasterize: str = "auto"
    cull: float = 1e-4
    chunk_entries: int = 1 << 21

    def __post_init__(self):
        if self.kernel not in KERNELS:
            raise ValueError(f"kernel must be one of {', '.join(KERNELS)}; got {self.kernel!r}")
        if self.radius is not None and not (math.isfinite(float(self.radius)) and 0.5 <= float(self.radius) <= 16):
            raise ValueError(f"radius must lie in [0.5, 16] voxels or be None, got {self.radius}")
        if not (math.isfinite(float(self.sigma)) and float(self.sigma) > 0):
            raise ValueError(f"sigma must be a positive number of voxels, got {self.sigma}")
        if self.kernel == "gaussian" and float(self.sigma) > self.support:
            raise ValueError(f"sigma ({self.sigma}) must not exceed the radius ({self.support})")
        if isinstance(self.table_resolution, bool) or int(self.table_resolution) != self.table_resolution \
                or not (4 <= int(self.table_resolution) <= 4096):
            raise ValueError(f"table_resolution must be an integer in [4, 4096], got {self.table_resolution}")
        if self.classification is not None and self.classification not in CLASSIFICATIONS:
            raise ValueError(f"classification must be one of {', '.join(CLASSIFICATIONS)}; "
                             f"got {self.classification!r}")
        if self.sheet_mode not in SHEET_MODES:
            raise ValueError(f"sheet_mode must be one of {', '.join(SHEET_MODES)}; got {self.sheet_mode!r}")
        if self.sheet_thickness is not None and not (math.isfinite(float(self.sheet_thickness))
                                                     and float(self.sheet_thickness) > 0):
            raise ValueError(f"sheet_thickness must be a positive number of voxels or None, "
                             f"got {self.sheet_thickness}")
        if isinstance(self.subsamples, bool) or int(self.subsamples) != self.subsamples \
                or not (1 <= int(self.subsamples) <= 64):
            raise ValueError(f"subsamples must be an integer in [1, 64], got {self.subsamples}")
        if not isinstance(self.prefilter, bool):
            raise ValueError(f"prefilter must be True or False, got {self.prefilter!r}")
        if not isinstance(self.antialiasing, bool):
            raise ValueError(f"antialiasing must be True or False, got {self.antialiasing!r}")
        if not (math.isfinite(float(self.pixel_variance)) and float(self.pixel_variance) >= 0):
            raise ValueError(f"pixel_variance must be a non-negative number of pixels², got {self.pixel_variance}")
        if self.rasterize not in RASTERIZERS:
            raise ValueError(f"rasterize must be one of {', '.join(RASTERIZERS)}; got {self.rasterize!r}")
        if not (math.isfinite(float(self.cull)) and 0 <= float(self.cull) < 1):
            raise ValueError(f"cull must lie in [0, 1), got {self.cull}")
        if int(self.chunk_entries) < 1024:
            raise ValueError(f"chunk_entries must be at least 1024, got {self.chunk_entries}")

    @property
    def support(self) -> float:
        """The kernel's support radius in voxel units (``radius`` or the kernel's default)."""
        return float(self.radius) if self.radius is not None else DEFAULT_RADIUS[self.kernel]


def classification(scene, options: SplatOptions) -> str:
    """The classification a scene gets: the option, or for None "post" ("pre" for transfer
    functions over labels, which are classified at the voxels)."""
    if options.classification is not None:
        return options.classification
    return "pre" if _PRE_ONLY_FIELDS & scene.transfer.needs else "post"


def supports(scene, options: SplatOptions) -> None:
    op, tf = scene.compositing, scene.transfer
    if not isinstance(op, (Alpha, MIP, Average, XRay)):
        raise ValueError(f"splat supports {', '.join(SUPPORTED_OPERATORS)} compositing, not {op.name!r} "
                         f"(a footprint cannot locate a first hit or a minimum; use method='raycast')")
    if op.kind == "profile" and not isinstance(tf, TransferFunction1D):
        raise ValueError(f"{op.name} compositing maps the profile through a 1-D value TF; "
                         f"{type(tf).__name__} is supported with alpha compositing only")
    extra = set(tf.needs) - _SUPPORTED_TF_FIELDS
    if extra:
        raise ValueError(f"splat classifies from {', '.join(sorted(_SUPPORTED_TF_FIELDS))}; "
                         f"this transfer function needs {', '.join(sorted(extra))}")
    if isinstance(op, Alpha) and classification(scene, options) == "post" and _PRE_ONLY_FIELDS & tf.needs:
        raise ValueError("classification='post' reconstructs values and gradients along the rays; a "
                         f"transfer function over {', '.join(sorted(_PRE_ONLY_FIELDS & tf.needs))} needs "
                         "classification='pre' (labels cannot be interpolated)")
    if options.rasterize == "convolve":
        if not scene.camera.orthographic:
            raise ValueError("rasterize='convolve' needs one shared footprint: an orthographic camera "
                             "(perspective footprints differ per voxel; use 'stamp' or 'auto')")


# -- view-independent precomputation (cached on the volume / per kernel) ----------------------------
def _table(opts: SplatOptions, stats) -> FootprintTable:
    args = (opts.kernel, opts.support, opts.sigma, int(opts.table_resolution))
    return stats.timed(not table_is_cached(*args), lambda: footprint_table(*args)[0])


@dataclass
class _Voxels:
    """The voxels a frame may splat, ``N`` of them: grid voxels and mirrored ghosts beyond the faces.

    ``ijk (N, 3)`` int64 lattice indices ``(i, j, k)`` = ``(z, y, x)``, outside ``[0, n)`` for ghosts;
    ``src (N,)`` int64 flat index (into ``data.reshape(-1)``) of the grid voxel whose value a voxel
    carries: itself, or a ghost's mirror image; ``sign (N, 3)`` ±1 per world axis (x, y, z): how the
    mirror flips a derivative; ``world (N, 3)`` float64 positions; ``inside (N,)`` bool: the kernel lies
    wholly inside the box; ``value (N,)``; pre-classified: ``rgb (N, 3)`` and ``log_t (N,)`` =
    ``ln(1 - α)`` per opacity unit distance; ``gradient (N, 3)`` where the plan needs it;
    ``curvature (N, 2)`` (κ1, κ2 at the voxels) for post-classified curvature TFs.
    """
    ijk: torch.Tensor
    src: torch.Tensor
    sign: torch.Tensor
    world: torch.Tensor
    inside: torch.Tensor
    value: torch.Tensor
    rgb: torch.Tensor | None = None
    log_t: torch.Tensor | None = None
    gradient: torch.Tensor | None = None
    curvature: torch.Tensor | None = None

    def __len__(self) -> int:
        return self.src.numel()


def mirror_index(n: int, pad: int, device=None) -> tuple[torch.Tensor, torch.Tensor]:
    """The whole-sample mirrored extension of an axis of ``n`` samples by ``pad`` samples each side
    (``… x2 x1 | x0 x1 … x(n-1) | x(n-2) …``, the boundary condition the prefilter assumes): the
    source index ``(n + 2·pad,)`` of every extended position and the sign ±1 a derivative takes."""
    src = torch.arange(-pad, n + pad, device=device)
    sign = torch.ones_like(src)
    if n == 1:
        return torch.zeros_like(src), sign
    while True:   # reflect across the faces until inside (more than once only for tiny volumes)
        low, high = src < 0, src > n - 1
        if not bool((low | high).any()):
            return src, sign
        src = torch.where(low, -src, torch.where(high, 2 * (n - 1) - src, src))
        sign = torch.where(low | high, -sign, sign)


def _make_voxels(volume, keep: torch.Tensor, dtype, radius: float, pads=(0, 0, 0),
                 values: torch.Tensor | None = None) -> _Voxels:
    """The voxels ``keep (D, H, W)`` selects, with ``pads = (z, y, x)`` layers of ghosts beyond each
    face; a ghost is kept where its mirror image is and carries its value (``values`` or the data)."""
    dev = keep.device
    d, h, w = volume.shape
    (sz, gz), (sy, gy), (sx, gx) = (mirror_index(n, p, dev) for n, p in zip(volume.shape, pads))
    padded = keep.index_select(0, sz).index_select(1, sy).index_select(2, sx)
    flat = padded.reshape(-1).nonzero()[:, 0]
    hp, wp = padded.shape[1:]
    ip, jp, kp = flat // (hp * wp), (flat // wp) % hp, flat % wp
    src = sz[ip] * (h * w) + sy[jp] * w + sx[kp]
    ijk = torch.stack([ip - pads[0], jp - pads[1], kp - pads[2]], 1)
    sign = torch.stack([gx[kp], gy[jp], gz[ip]], 1)
    sp = torch.tensor(volume.spacing, dtype=torch.float64, device=dev)
    org = torch.tensor(volume.origin, dtype=torch.float64, device=dev)
    world = org + ijk.flip(1).to(torch.float64) * sp
    n = torch.tensor(volume.shape, dtype=torch.float64, device=dev)
    inside = ((ijk >= radius) & (ijk <= n - 1 - radius)).all(1)
    value = (volume.data if values is None else values).reshape(-1)[src].to(dtype)
    return _Voxels(ijk, src, sign, world, inside, value)


def _pre_voxels(volume, tf, dtype, radius: float, pads, camera=None) -> _Voxels:
    """Pre-classified voxels with non-zero opacity, and their ghosts (which take their mirror
    image's classification); ``camera`` for view-dependent TFs."""
    rgba = classify_grid(volume, tf, camera=camera)                                    # (D, H, W, 4)
    vox = _make_voxels(volume, rgba[..., 3] > 0, dtype, radius, pads)
    flat_rgba = rgba.reshape(-1, 4)[vox.src]
    vox.rgb = flat_rgba[:, :3].to(dtype).contiguous()
    vox.log_t = log_transmittance(flat_rgba[:, 3]).to(dtype)
    return vox


def _neighbourhood_range(data: torch.Tensor, reach: int):
    """Min and max of ``data (D, H, W)`` over the ``(2·reach + 1)³`` box around every voxel."""
    x = data[None, None]
    hi, lo = x, -x
    for k in ((2 * reach + 1, 1, 1), (1, 2 * reach + 1, 1), (1, 1, 2 * reach + 1)):
        pad = tuple(s // 2 for s in k)
        hi = F.max_pool3d(hi, k, stride=1, padding=pad)
        lo = F.max_pool3d(lo, k, stride=1, padding=pad)
    return -lo[0, 0], hi[0, 0]


def _post_voxels(volume, tf, radius: float, dtype, coeffs: torch.Tensor, pads) -> _Voxels:
    """Voxels that can change a visible reconstructed value: their coefficient is non-zero and the
    coefficients within twice the kernel radius (everything reconstructed wherever their kernel
    reaches) span a range — widened to 0, which is what dropping voxels pulls towards — where the
    transfer function has non-zero opacity. What is culled only ever lands on points that classify
    to zero opacity (up to the kernel's partition-of-unity ripple). A ghost's neighbourhood mirrors
    its image's, so ghosts follow their images."""
    reach = int(math.ceil(2 * radius))
    lo, hi = _neighbourhood_range(coeffs, reach)
    lo, hi = lo.clamp_max(0), hi.clamp_min(0)
    visible = _visible_in_range(tf, lo, hi)
    zero = torch.zeros((), dtype=coeffs.dtype, device=coeffs.device)
    zero_visible = bool(_visible_in_range(tf, zero, zero))
    keep = visible & ((coeffs != 0) | zero_visible)
    return _make_voxels(volume, keep, dtype, radius, pads, coeffs)


def _visible_in_range(tf, lo: torch.Tensor, hi: torch.Tensor) -> torch.Tensor:
    """Whether the transfer function has non-zero opacity somewhere in ``[lo, hi]`` (same shape).

    A piecewise-linear 1-D TF is positive exactly on the segments next to its positive nodes (and
    beyond its ends if those are positive), so the test is a few interval overlaps; other TFs answer
    through their ``max_opacity_in_range``."""
    if not isinstance(tf, TransferFunction1D):
        out = tf.max_opacity_in_range(lo.reshape(-1).to(torch.float64), hi.reshape(-1).to(torch.float64))
        return out.reshape(lo.shape) > 0
    pts = tf.points.tolist()
    xs, alphas = [p[0] for p in pts], [p[4] for p in pts]
    segments = []
    if alphas[0] > 0:
        segments.append((-math.inf, xs[0]))
    if alphas[-1] > 0:
        segments.append((xs[-1], math.inf))
    for i in range(len(xs) - 1):            # the TF's nodes, not voxels
        if alphas[i] > 0 or alphas[i + 1] > 0:
            segments.append((xs[i], xs[i + 1]))
    for i, a in enumerate(alphas):
        if a > 0:
            segments.append((xs[i], xs[i]))
    out = torch.zeros(lo.shape, dtype=torch.bool, device=lo.device)
    for s_lo, s_hi in segments:
        out |= (lo <= s_hi) & (hi >= s_lo)
    return out


def _profile_voxels(volume, cull: float, dtype, coeffs: torch.Tensor, radius: float, pads) -> _Voxels:
    """Voxels whose coefficient is not negligible (``|c| > cull·max|c|``), and their ghosts."""
    mag = coeffs.abs()
    top = float(mag.max())
    keep = mag > cull * top if top > 0 else torch.zeros_like(mag, dtype=torch.bool)
    return _make_voxels(volume, keep, dtype, radius, pads, coeffs)



def _coefficients(volume, opts: SplatOptions, table: FootprintTable, dims, stats) -> torch.Tensor:
    """The values splatted: the data, or its prefiltered coefficients over ``dims`` (cached)."""
    if not opts.prefilter:
        return volume.data
    key = ("splat_prefilter", table.kernel, table.radius, table.sigma, tuple(dims), volume.data.dtype)
    return stats.cached(volume, key, lambda: prefilter(volume.data, table, tuple(dims)))


def ghost_layers(scene, opts: SplatOptions, accumulate: bool) -> tuple[int, int, int]:
    """Ghost layers ``(z, y, x)`` mirrored beyond each face of the box.

    Accumulating operators cut kernels to the box, so only ghosts whose kernels reach into it count:
    ``⌈R⌉ - 1`` layers. Sheets of values are read where rays cross them, which can lie outside the
    box by up to the lateral shift of a ray between two sheets (at most one sheet thickness per
    in-plane index axis, the sheet axis being the major one) — the ghosts cover that plus the kernel
    radius; axis-aligned sheets need them in the slice plane only.
    """
    radius = opts.support
    if accumulate:
        g = max(int(math.ceil(radius)) - 1, 0)
        return (g, g, g)
    vol = scene.volume
    if opts.sheet_mode == "axis_aligned":
        axis, _ = major_axis(scene.camera, vol)
        per = _slices_per_sheet(opts, vol, axis)
        g = int(math.ceil(radius + per))
        return tuple(0 if d == 2 - axis else g for d in range(3))
    thickness = 0.5 if opts.sheet_thickness is None else float(opts.sheet_thickness)
    g = int(math.ceil(radius + thickness))
    return (g, g, g)


# -- footprint geometry -----------------------------------------------------------------------------
@dataclass
class Geometry:
    """Per-voxel screen geometry of the footprints, float64; orthographic fields are shared by all
    voxels and stored once (leading dimension 1).

    ``q (N, 2)``: projected centre (column, row); ``z (N,)``: camera depth; ``cov (N, 2, 2)``: ``Σ``,
    the footprint's shape in pixels² per voxel unit² (points at index distance ``r`` from the line
    through the centre lie on ``δqᵀΣ⁻¹δq = r²``); ``shear (N, 2)``: camera depth of a footprint line's
    midpoint per pixel offset; ``depth_scale (N,)``: voxel units per unit of camera depth along a
    ray; ``depth_extent (N,)``: camera-depth half-extent of the kernel per voxel unit of radius;
    ``mass (N,)``: the cell's ray-space volume ``|det M|·det S / cos θ`` (pixels² × world length).
    """
    q: torch.Tensor
    z: torch.Tensor
    cov: torch.Tensor
    shear: torch.Tensor
    depth_scale: torch.Tensor
    depth_extent: torch.Tensor
    mass: torch.Tensor

    def rows(self, name: str, idx):
        t = getattr(self, name)
        return t if t.shape[0] == 1 and name not in ("q", "z") else t[idx]


def _ray_space(camera, world: torch.Tensor):
    """Ray space (pixel column, pixel row, camera depth) at world points ``world (N, 3)``: projected
    centres ``q (N, 2)``, camera depths ``z (N,)``, the Jacobian ``(N, 3, 3)`` (``(1, 3, 3)`` for
    orthographic cameras, where it is constant) of the map from world to ray space — for
    perspective its local affine approximation — and ``cos θ`` of the ray to the voxel against the
    view axis ``(N,)`` (``(1,)``)."""
    dev = world.device
    view = camera.view_matrix(torch.float64, dev)
    rot = view[:3, :3]
    cam = world @ rot.T + view[:3, 3]
    f = camera.height / (2 * camera.half_height)
    cx, cy = (camera.width - 1) / 2, (camera.height - 1) / 2
    x, y, z = cam.unbind(-1)
    if camera.orthographic:
        q = torch.stack([f * x + cx, -f * y + cy], -1)
        jac = torch.diag(torch.tensor([f, -f, 1.0], dtype=torch.float64, device=dev))[None]
        cos = torch.ones(1, dtype=torch.float64, device=dev)
    else:
        zs = z.clamp_min(1e-12)
        q = torch.stack([f * x / zs + cx, -f * y / zs + cy], -1)
        jac = torch.zeros(len(world), 3, 3, dtype=torch.float64, device=dev)
        jac[:, 0, 0] = f / zs
        jac[:, 0, 2] = -f * x / zs ** 2
        jac[:, 1, 1] = -f / zs
        jac[:, 1, 2] = f * y / zs ** 2
        jac[:, 2, 2] = 1.0
        cos = zs / torch.linalg.vector_norm(cam, dim=-1).clamp_min(1e-12)
    return q, z, jac @ rot, cos


def project_footprints(camera, spacing, world: torch.Tensor) -> Geometry:
    """The EWA geometry of voxel kernels at world points ``world (N, 3)`` (float64) for ``camera``.

    ``spacing`` ``(sx, sy, sz)`` scales the unit kernel. Ray space is (pixel column, pixel row,
    camera depth); its Jacobian ``M`` (with the camera axes, constant for orthographic cameras) maps
    the kernel's world covariance ``S²`` to ``P = M S² Mᵀ``, whose blocks give the rest.
    """
    q, z, jac, cos = _ray_space(camera, world)
    s2 = torch.tensor(spacing, dtype=torch.float64, device=world.device) ** 2
    p = (jac * s2) @ jac.transpose(1, 2)                 # (N, 3, 3) = B Bᵀ
    cov = p[:, :2, :2]
    det = cov[:, 0, 0] * cov[:, 1, 1] - cov[:, 0, 1] ** 2
    inv = torch.stack([torch.stack([cov[:, 1, 1], -cov[:, 0, 1]], -1),
                       torch.stack([-cov[:, 0, 1], cov[:, 0, 0]], -1)], -2) / det[:, None, None]
    pz = p[:, :2, 2]
    shear = (inv @ pz[:, :, None])[:, :, 0]
    schur = (p[:, 2, 2] - (pz * shear).sum(-1)).clamp_min(1e-300)
    mass = torch.sqrt(det * schur) / cos
    return Geometry(q, z, cov, shear, 1.0 / torch.sqrt(schur), torch.sqrt(p[:, 2, 2]), mass)


def project_slice_footprints(camera, spacing, world: torch.Tensor, axis: int) -> Geometry:
    """The geometry of in-slice footprints for axis-aligned sheets of values (slices normal to world
    axis ``axis``): a voxel's 2-D footprint ``F(|δ|)`` over the in-slice index offset ``δ`` from it,
    carried to the screen by the (local affine) map ``A (N, 2, 2)`` from the slice plane to pixels.
    The pixel ``q``'s ray crosses the slice at ``δ = A⁻¹(q - q_v)``, so a sheet of these footprints
    holds the slice's 2-D reconstruction (what the in-slice prefilter inverts) where each ray
    crosses it, for any view direction: ``Σ = A Aᵀ``, ``mass = |det A|`` (the footprint's area in
    pixels², its integral being 1 over the slice). Depth fields are those of the 3-D kernel
    (:func:`project_footprints`); such sheets are never cut in depth."""
    line = project_footprints(camera, spacing, world)
    _, _, jac, _ = _ray_space(camera, world)
    plane = [a for a in range(3) if a != axis]
    sp = torch.tensor(spacing, dtype=torch.float64, device=world.device)
    a = jac[:, :2, plane] * sp[plane]                              # (N, 2, 2) pixels per index unit
    cov = a @ a.transpose(1, 2)
    mass = (a[:, 0, 0] * a[:, 1, 1] - a[:, 0, 1] * a[:, 1, 0]).abs()
    return Geometry(line.q, line.z, cov, torch.zeros_like(line.shear), torch.ones_like(line.depth_scale),
                    line.depth_extent, mass)


def screen_conic(cov: torch.Tensor, table: FootprintTable, floor: float, shift: float = 0.0):
    """The footprint ellipse with the EWA low-pass: its screen covariance ``σ_k²Σ`` (plus ``shift``
    px² on both axes) with every principal variance below ``floor`` px² raised to ``floor`` — the
    footprint convolved with a pixel-sized Gaussian where it is smaller than a pixel, left as it
    is where it is larger (the approximate EWA filter of Botsch et al. 2005: a full convolution
    would also blur every magnified footprint, against what the prefilter restores).

    Returns the conic ``(a, b, c)`` of ``A' = σ_k² Σ'⁻¹`` (the filtered footprint is
    ``F(√(δqᵀA'δq))``, ``δqᵀA'δq = a·dx² + 2b·dx·dy + c·dy²``), the support's bounding half-widths
    ``(hx, hy)`` in pixels and ``√det A'`` (the footprint's continuous normalization), each ``(N,)``.
    """
    var = table.variance
    s00, s11, s01 = var * cov[:, 0, 0] + shift, var * cov[:, 1, 1] + shift, var * cov[:, 0, 1]
    if floor > 0:
        # Σ' = max(λ1, v)·P1 + max(λ2, v)·P2 over the eigenprojections P1 + P2 = I of Σ
        half_tr, half_gap = (s00 + s11) / 2, torch.sqrt(((s00 - s11) / 2) ** 2 + s01 ** 2)
        l1, l2 = half_tr + half_gap, half_tr - half_gap
        split = half_gap > 1e-12 * half_tr.clamp_min(1e-300)
        gap = torch.where(split, 2 * half_gap, torch.ones_like(half_gap))
        p00 = torch.where(split, (l1 - s00) / gap, torch.full_like(gap, 0.5))     # P2 = (λ1·I - Σ)/(λ1 - λ2)
        p11 = torch.where(split, (l1 - s11) / gap, torch.full_like(gap, 0.5))
        p01 = torch.where(split, -s01 / gap, torch.zeros_like(gap))
        m1, m2 = l1.clamp_min(floor), l2.clamp_min(floor)
        s00, s11, s01 = m1 * (1 - p00) + m2 * p00, m1 * (1 - p11) + m2 * p11, (m2 - m1) * p01
    det = s00 * s11 - s01 * s01
    a, b, c = var * s11 / det, -var * s01 / det, var * s00 / det
    rad = table.radius / math.sqrt(var)
    return (a, b, c), (rad * torch.sqrt(s00), rad * torch.sqrt(s11)), var / torch.sqrt(det)


# -- the frame --------------------------------------------------------------------------------------
class _Frame:
    """What one frame shares: the scene, options, footprint table, voxels and their geometry, the
    pixel window every footprint lies in, per-pixel ray data, counters.

    ``near (N,)``: voxels that get exact footprints (perspective, close to the eye); ``whole (N,)``:
    voxels whose kernel lies inside the box and beyond the rays' start, never clipped.
    """

    def __init__(self, scene, opts: SplatOptions, table: FootprintTable, vox: _Voxels, geom: Geometry,
                 dtype, device):
        self.scene, self.opts, self.table, self.vox, self.geom = scene, opts, table, vox, geom
        self.cam, self.vol = scene.camera, scene.volume
        self.h, self.w = scene.camera.height, scene.camera.width
        self.dtype, self.device = dtype, device
        self.entries = 0
        self.pairs = 0
        self.convolutions = 0
        self.n_sheets = 1
        self._rays = None
        self._window_rays = None
        ext = table.radius * _expand(geom.depth_extent, len(vox))           # kernel half-depth (camera)
        start = self.cam.near if self.cam.orthographic else 0.0
        self.ahead = geom.z + ext > start                                   # reaches past the rays' start
        self.near = (geom.z < EXACT_DEPTH * ext) if not self.cam.orthographic else \
            torch.zeros_like(self.ahead)
        self.whole = vox.inside & (geom.z - ext >= self.cam.near)
        self.window = (0, 0, 0, 0)
        self.slice_axis = None  # world axis of the slices when ``geom`` holds in-slice footprints

    def set_window(self, idx) -> None:
        """The pixels ``(r0, r1, c0, c1)`` the footprints of voxels ``idx`` can touch (every sheet
        shares it, so sheets chain up along the rays); the whole image for exact footprints."""
        if len(idx) == 0:
            self.window = (0, 0, 0, 0)
        elif bool(self.near[idx].any()):
            self.window = (0, self.h, 0, self.w)
        else:
            _, (hx, hy), _ = self.conic_for(idx, False)
            self.window = _window(self.geom.q[idx], hx, hy, self.h, self.w)

    @property
    def hw(self) -> int:
        r0, r1, c0, c1 = self.window
        return (r1 - r0) * (c1 - c0)

    @property
    def rays(self):
        """Per pixel ``origin, direction (H, W, 3)``, ``t_near, t_far (H, W)`` (box), float64."""
        if self._rays is None:
            origins, dirs = self.cam.rays(dtype=torch.float64, device=self.device)
            lo, hi = self.vol.bounds
            t0, t1 = ray_box(origins.reshape(-1, 3), dirs.reshape(-1, 3), lo, hi)
            t0 = t0.clamp_min(self.cam.near)
            self._rays = (origins, dirs, t0.reshape(self.h, self.w), t1.reshape(self.h, self.w))
        return self._rays

    def box_length(self) -> torch.Tensor:
        """Length ``(H, W)`` of every pixel's ray inside the volume box (float64)."""
        _, _, t0, t1 = self.rays
        return (t1 - t0).clamp_min(0)

    def hits(self) -> torch.Tensor:
        """``(H, W)`` 1 where the pixel's ray meets the box, else 0: the low-pass and the
        convolution's B-spline spread footprints by up to a pixel beyond the kernels, and a ray that
        misses the volume sees nothing of it."""
        return (self.box_length() > 0).to(self.dtype)

    def window_rays(self):
        """Directions ``(hw, 3)`` and the camera depths ``z_near, z_far (hw,)`` of the segment of
        every window pixel's ray inside the box (equal where the ray misses it), float64."""
        if self._window_rays is None or self._window_rays[0] != self.window:
            r0, r1, c0, c1 = self.window
            _, dirs, t0, t1 = (t[r0:r1, c0:c1] for t in self.rays)
            dirs = dirs.reshape(-1, 3)
            t0, t1 = t0.reshape(-1), t1.reshape(-1)
            hit = (t1 >= t0) & torch.isfinite(t0) & torch.isfinite(t1)
            t0 = torch.where(hit, t0, torch.zeros_like(t0))
            t1 = torch.where(hit, t1, t0)
            cos = dirs @ torch.tensor(self.cam.forward, dtype=torch.float64, device=self.device)
            self._window_rays = (self.window, dirs, t0 * cos, t1 * cos)
        return self._window_rays[1:]

    def use_convolution(self, ordered: bool) -> bool:
        """Whether footprints go through the shared-stamp convolution: orthographic cameras (one
        footprint for all voxels); for image-aligned slabs also a separable slicing (a Gaussian
        kernel whose footprint lines all have their midpoint at the voxel's depth: no shear)."""
        mode = self.opts.rasterize
        if mode == "stamp" or not self.cam.orthographic:
            return False
        if mode == "convolve" or not ordered or self.opts.sheet_mode == "axis_aligned":
            return True
        return self.opts.kernel == "gaussian" and float(self.geom.shear.abs().max()) < 1e-9

    def low_pass(self, convolve: bool, like_canvas: bool = False) -> tuple[float, float]:
        """The least variance (px²) a footprint gets — the low-pass — and a variance added to it
        first. The convolution path's half-pixel B-spline adds ``SPLAT_VARIANCE`` to every
        footprint: its stamp needs that much less low-pass, and per-voxel stamps that share a sheet
        with it (``like_canvas``) get as much blur (a Gaussian of that variance), lest a seam run
        where the two paths meet. (Narrowing the canvas stamp instead, to undo the blur, brings
        back the lattice ripple the canvas is there to smooth: ±0.4 % in a homogeneous cube.)"""
        v = float(self.opts.pixel_variance) if self.opts.antialiasing else 0.0
        if convolve:
            return max(v - SPLAT_VARIANCE, 0.0), 0.0
        if like_canvas:
            return max(v, SPLAT_VARIANCE), SPLAT_VARIANCE
        return v, 0.0

    def conic_for(self, idx, convolve: bool, like_canvas: bool = False):
        """Conic, integer half-widths and amplitude of the (filtered) footprints of voxels ``idx``."""
        cov = self.geom.rows("cov", idx)
        floor, shift = self.low_pass(convolve, like_canvas)
        conic, (hxw, hyw), amp = screen_conic(cov, self.table, floor, shift)
        cap = self.h + self.w
        hx = int(min(math.ceil(float(hxw.max())), cap)) if hxw.numel() else 0
        hy = int(min(math.ceil(float(hyw.max())), cap)) if hyw.numel() else 0
        return conic, (hx, hy), amp

    # -- voxel-pixel pairs ------------------------------------------------------------------------
    def stamps(self, q, conic, half, amp, geometry: bool = False):
        """Footprint weights of voxels centred at ``q (N, 2)`` on the pixels of the window,
        evaluated over a ``(2·hy + 1) × (2·hx + 1)`` box of ``K`` offsets per voxel.

        ``conic``: ``(a, b, c)`` each ``(N,)``; ``amp (N,)``: ``√det A'``, the continuous
        normalization used without antialiasing (with it, each footprint is normalized to sum 1 over
        its whole box, pixels outside the window included). Returns the ``E`` non-zero entries inside
        the window: voxel (row of ``q``) ``(E,)``, window pixel index ``(E,)``, weight ``(E,)``, and
        with ``geometry`` the offsets ``dx, dy (E,)`` from the centre and the squared index distance
        ``r2 (E,)``.

        The squared distance ``δqᵀA'δq`` of all ``N·K`` pairs is one matrix product: with the centre
        offset ``f = round(q) - q`` and the box offset ``o``, ``δq = f + o`` expands into per-voxel
        coefficients ``(N, 6)`` times per-offset monomials ``(6, K)``.
        """
        r0, r1, c0, c1 = self.window
        hx, hy = half
        dt, dev = self.dtype, self.device
        oyy, oxx = torch.meshgrid(torch.arange(-hy, hy + 1, device=dev), torch.arange(-hx, hx + 1, device=dev),
                                  indexing="ij")
        oxx, oyy = oxx.reshape(-1), oyy.reshape(-1)
        k = oxx.numel()
        ix, iy = torch.round(q[:, 0]), torch.round(q[:, 1])
        fx, fy = (ix - q[:, 0]).to(dt), (iy - q[:, 1]).to(dt)
        a, b, c = (t.to(dt) for t in conic)
        ox, oy = oxx.to(dt), oyy.to(dt)
        coef = torch.stack([a * fx * fx + 2 * b * fx * fy + c * fy * fy, 2 * (a * fx + b * fy),
                            2 * (b * fx + c * fy), a, 2 * b, c], 1)                      # (N, 6)
        mono = torch.stack([torch.ones_like(ox), ox, oy, ox * ox, ox * oy, oy * oy], 0)  # (6, K)
        r2 = coef @ mono                                                                  # (N, K)
        wgt = self.table.squared_lookup(r2)
        if self.opts.antialiasing:
            wgt = wgt / wgt.sum(1, keepdim=True).clamp_min(1e-30)
        else:
            wgt = wgt * amp.to(dt)[:, None]
        ixl, iyl = ix.to(torch.int64), iy.to(torch.int64)
        keep = wgt > 0
        clipped = (int(ixl.min()) - hx < c0 or int(ixl.max()) + hx >= c1 or
                   int(iyl.min()) - hy < r0 or int(iyl.max()) + hy >= r1) if len(q) else False
        if clipped:   # some boxes reach past the window: test the pixels themselves
            col = ixl[:, None] + oxx[None]
            row = iyl[:, None] + oyy[None]
            keep &= (col >= c0) & (col < c1) & (row >= r0) & (row < r1)
        ent = keep.reshape(-1).nonzero()[:, 0]
        vi = torch.div(ent, k, rounding_mode="floor")
        ki = ent - vi * k
        width = c1 - c0
        base = (iyl - r0) * width + (ixl - c0)
        pix = base.index_select(0, vi) + (oyy * width + oxx).index_select(0, ki)
        self.entries += ent.numel()
        out = (vi, pix, wgt.reshape(-1).index_select(0, ent))
        if geometry:
            out += (fx.index_select(0, vi) + ox.index_select(0, ki), fy.index_select(0, vi) + oy.index_select(0, ki),
                    r2.reshape(-1).index_select(0, ent))
        return out

    def ewa_pairs(self, idx, geometry: bool = False, like_canvas: bool = False):
        """Voxel-pixel pairs of the EWA stamps of voxels ``idx``, in batches of about
        ``chunk_entries``: yields ``(vi, pix, weight)`` — the row in ``idx``, the window pixel and the
        kernel's line integral (world units) along that pixel's ray, each ``(E,)`` — and with
        ``geometry`` the footprint line's index distance ``r``, its midpoint's camera depth ``zmid``
        and ``ds``, voxel units per camera depth along it (float64). ``like_canvas``: blurred as the
        convolution path's canvas blurs (:meth:`low_pass`)."""
        count = len(idx)
        if count == 0 or self.hw == 0:
            return
        dt, geom = self.dtype, self.geom
        q = geom.q[idx]
        conic, (hx, hy), amp = self.conic_for(idx, False, like_canvas)
        conic = tuple(_expand(t, count) for t in conic)
        amp = _expand(amp, count)
        mass = _expand(geom.rows("mass", idx), count).to(dt)
        if geometry:
            shear = _expand(geom.rows("shear", idx), count)
            dscale = _expand(geom.rows("depth_scale", idx), count)
            z = geom.z[idx]
        step = max(1, int(self.opts.chunk_entries) // ((2 * hx + 1) * (2 * hy + 1)))
        for s in range(0, count, step):
            e = min(s + step, count)
            out = self.stamps(q[s:e], tuple(t[s:e] for t in conic), (hx, hy), amp[s:e], geometry=geometry)
            vi = out[0] + s
            weight = out[2] * mass.index_select(0, vi)
            if not geometry:
                yield vi, out[1], weight
                continue
            dx, dy, r2 = (t.to(torch.float64) for t in out[3:])
            zmid = z.index_select(0, vi) + shear[:, 0].index_select(0, vi) * dx + shear[:, 1].index_select(0, vi) * dy
            yield vi, out[1], weight, torch.sqrt(r2.clamp_min(0)), zmid, dscale.index_select(0, vi)

    def exact_pairs(self, idx, geometry: bool = False):
        """The pairs of :meth:`ewa_pairs` (same outputs) without the affine approximation: the kernel's
        line integral ``F(r)/|S⁻¹d|`` along each window pixel's ray ``d``, ``r`` the index-space
        distance from the voxel to the (whole, infinite) ray line; for in-slice footprints
        (``slice_axis``) ``F`` of the in-slice index distance from the voxel to where the ray
        crosses its slice. For voxels close to a perspective eye, whose footprints may cover the
        whole window."""
        dirs, _, _ = self.window_rays()
        p = dirs.shape[0]
        count = len(idx)
        if count == 0 or p == 0:
            return
        sp = torch.tensor(self.vol.spacing, dtype=torch.float64, device=self.device)
        eye = torch.tensor(self.cam.eye, dtype=torch.float64, device=self.device)
        di = dirs / sp                                           # (P, 3) index units per world unit
        dn2 = (di * di).sum(-1)
        dn = torch.sqrt(dn2)
        cos = dirs @ torch.tensor(self.cam.forward, dtype=torch.float64, device=self.device)
        v = (self.vox.world[idx] - eye) / sp                     # (N, 3) voxel offsets from the eye
        vv = (v * v).sum(-1)
        radius2 = self.table.radius ** 2
        step = max(1, int(self.opts.chunk_entries) // p)
        for s in range(0, count, step):
            e = min(s + step, count)
            if self.slice_axis is not None:
                a = self.slice_axis
                da = di[:, a]
                t = v[s:e, a:a + 1] / torch.where(da.abs() > 1e-12, da, torch.full_like(da, 1e-12))
                r2 = sum((t * di[:, b] - v[s:e, b:b + 1]) ** 2 for b in range(3) if b != a)
                r2 = torch.where(da.abs() > 1e-12, r2, torch.full_like(r2, math.inf))
                ent = (r2 < radius2).reshape(-1).nonzero()[:, 0]
                vi = torch.div(ent, p, rounding_mode="floor")
                pix = ent - vi * p
                self.entries += ent.numel()
                yield vi + s, pix, self.table.squared_lookup(r2.reshape(-1).index_select(0, ent)).to(self.dtype)
                continue
            vd = v[s:e] @ di.T                                   # (n, P)
            r2 = (vv[s:e, None] - vd * vd / dn2).clamp_min(0)
            ent = (r2 < radius2).reshape(-1).nonzero()[:, 0]
            vi = torch.div(ent, p, rounding_mode="floor")
            pix = ent - vi * p
            r2e = r2.reshape(-1).index_select(0, ent)
            weight = (self.table.squared_lookup(r2e) / dn.index_select(0, pix)).to(self.dtype)
            self.entries += ent.numel()
            if not geometry:
                yield vi + s, pix, weight
                continue
            t_star = vd.reshape(-1).index_select(0, ent) / dn2.index_select(0, pix)   # closest approach
            c = cos.index_select(0, pix)
            yield vi + s, pix, weight, torch.sqrt(r2e), t_star * c, dn.index_select(0, pix) / c

    def clip_fraction(self, pix, r, zmid, ds) -> torch.Tensor:
        """The fraction ``(E,)`` of each footprint line (index distance ``r``, midpoint depth
        ``zmid``, ``ds`` voxel units per camera depth) inside its pixel's segment of the box."""
        _, z_near, z_far = self.window_rays()
        lo = ((z_near.index_select(0, pix) - zmid) * ds).to(self.dtype)
        hi = ((z_far.index_select(0, pix) - zmid) * ds).to(self.dtype)
        radius = self.table.radius
        frac = ((lo <= -radius) & (hi >= radius)).to(self.dtype)     # most lines: wholly inside
        cut = ((lo > -radius) | (hi < radius)) & (hi > -radius) & (lo < radius) & (hi > lo)
        sel = cut.nonzero()[:, 0]
        if sel.numel():
            rr, a, b = r.index_select(0, sel).to(self.dtype), lo.index_select(0, sel), hi.index_select(0, sel)
            frac[sel] = (self.table.cumulative(rr, b) - self.table.cumulative(rr, a)).clamp_min(0)
        self.pairs += sel.numel()
        return frac


def _window(q: torch.Tensor, hx: float, hy: float, h: int, w: int):
    """Pixel rows/columns ``(r0, r1, c0, c1)`` the footprints of voxels at ``q (N, 2)`` can touch."""
    if q.numel() == 0:
        return 0, 0, 0, 0
    c0 = max(int(math.floor(float(q[:, 0].min()) - hx)) - 1, 0)
    c1 = min(int(math.ceil(float(q[:, 0].max()) + hx)) + 2, w)
    r0 = max(int(math.floor(float(q[:, 1].min()) - hy)) - 1, 0)
    r1 = min(int(math.ceil(float(q[:, 1].max()) + hy)) + 2, h)
    return r0, max(r1, r0), c0, max(c1, c0)


def _expand(t: torch.Tensor, n: int) -> torch.Tensor:
    return t.expand(n, *t.shape[1:]) if t.shape[0] == 1 else t


# -- splatting into sheet buffers -------------------------------------------------------------------
def _splat(frame: _Frame, idx, local, n: int, vals, ordered: bool, clip: bool = False):
    """Splat voxels ``idx (N,)`` into ``n`` sheet buffers by their local sheet index ``local (N,)``:
    channel values ``vals (N, C)`` × the kernel's line integral along each pixel's ray. ``clip``:
    cut the kernels that reach out of the box or before the rays' start to the rays' segments
    (accumulating operators). Returns the buffers ``(C, n, h, w)`` over ``frame.window``.

    Voxels take the cheapest exact route: a shared footprint through the convolution where the
    camera allows and nothing is cut, per-voxel EWA stamps, exact footprints near a perspective eye.
    """
    r0, r1, c0, c1 = frame.window
    buf = torch.zeros(vals.shape[1], n, r1 - r0, c1 - c0, dtype=frame.dtype, device=frame.device)
    if len(idx) == 0 or frame.hw == 0:
        return buf
    near = frame.near[idx]
    cut = ~near & ~frame.whole[idx] if clip else torch.zeros_like(near)
    plain = ~near & ~cut
    convolve = frame.use_convolution(ordered)
    if bool(plain.any()):
        sel = plain.nonzero()[:, 0]
        if convolve:
            buf += _splat_convolve(frame, idx[sel], local[sel], n, vals[sel])
        else:
            buf += _splat_pairs(frame, frame.ewa_pairs(idx[sel]), local[sel], n, vals[sel], False)
    if bool(cut.any()):
        sel = cut.nonzero()[:, 0]
        pairs = frame.ewa_pairs(idx[sel], geometry=True, like_canvas=convolve)
        buf += _splat_pairs(frame, pairs, local[sel], n, vals[sel], True)
    if bool(near.any()):
        sel = near.nonzero()[:, 0]
        buf += _splat_pairs(frame, frame.exact_pairs(idx[sel], geometry=clip), local[sel], n, vals[sel], clip)
    return buf


def _splat_pairs(frame: _Frame, pairs, local, n, vals, clip: bool):
    """Accumulate voxel-pixel ``pairs`` (see :meth:`_Frame.ewa_pairs`) into ``n`` sheet buffers
    ``(C, n, h, w)``, weights cut to the box with ``clip``."""
    r0, r1, c0, c1 = frame.window
    hw = frame.hw
    chans = vals.shape[1]
    buf = torch.zeros(chans, n * hw, dtype=frame.dtype, device=frame.device)
    scaled = vals.T.contiguous()
    for vi, pix, weight, *geo in pairs:
        if clip:
            weight = weight * frame.clip_fraction(pix, *geo)
        flat = pix + local.index_select(0, vi) * hw
        for ch in range(chans):
            buf[ch].index_add_(0, flat, weight * scaled[ch].index_select(0, vi))
    return buf.reshape(chans, n, r1 - r0, c1 - c0)


def _quadratic_bspline(d: torch.Tensor):
    """Weights of the quadratic B-spline at offsets ``-1, 0, 1`` from the nearest cell, for
    positions ``d (N,)`` in ``[-1/2, 1/2]`` relative to it: three ``(N,)`` tensors summing to 1."""
    return (0.5 * (0.5 - d) ** 2, 0.75 - d * d, 0.5 * (0.5 + d) ** 2)


def _splat_convolve(frame: _Frame, idx, local, n, vals):
    """Shared footprint: splat the voxel centres into sheet canvases at half-pixel resolution with
    quadratic B-spline weights, then one depthwise ``conv2d`` (stride 2: evaluated at the pixel
    centres only) of every canvas with the footprint sampled at half-pixel offsets.

    Splatting bilinearly at the pixel resolution itself makes each footprint the linear
    interpolant of a pixel-sampled kernel, whose lattice sums ripple by ~4 % where voxels project
    about a pixel apart (homogeneous regions show moiré); half-pixel cells and the smoother
    B-spline bring that to ~0.2 %, adding ``(1/4)·(1/2)²`` px² of blur to every footprint
    (:meth:`_Frame.low_pass`: the low-pass needs that much less, stamps sharing a sheet that much
    more)."""
    dt = frame.dtype
    q = frame.geom.q[idx]
    conic, (px, py), _ = frame.conic_for(idx[:1], True)
    r0, r1, c0, c1 = frame.window
    chans = vals.shape[1]
    if r1 <= r0 or c1 <= c0 or len(idx) == 0:
        return torch.zeros(chans, n, r1 - r0, c1 - c0, dtype=dt, device=frame.device)
    sub = SUPERSAMPLE
    kx, ky = sub * px, sub * py                                        # kernel half-widths (canvas cells)
    a, b, c = (float(t[0]) / sub ** 2 for t in conic)
    kernel = frame.table.stamp((a, b, c), (kx, ky), normalize=True).to(dtype=dt, device=frame.device) * sub ** 2
    hc, wc = sub * (r1 - r0 - 1) + 1 + 2 * ky, sub * (c1 - c0 - 1) + 1 + 2 * kx
    size = hc * wc
    buf = torch.zeros(chans, n * size + 1, dtype=dt, device=frame.device)
    x = ((q[:, 0] - c0) * sub + kx).to(dt)
    y = ((q[:, 1] - r0) * sub + ky).to(dt)
    xi, yi = torch.round(x), torch.round(y)
    wx, wy = _quadratic_bspline(x - xi), _quadratic_bspline(y - yi)
    xi, yi = xi.to(torch.int64), yi.to(torch.int64)
    scaled = (vals * float(frame.geom.mass[0])).T.contiguous()
    base = local * size
    for ddy in (-1, 0, 1):
        yy = yi + ddy
        for ddx in (-1, 0, 1):
            xx = xi + ddx
            wb = wx[ddx + 1] * wy[ddy + 1]
            ok = (xx >= 0) & (xx < wc) & (yy >= 0) & (yy < hc)
            flat = torch.where(ok, base + yy * wc + xx, torch.full_like(xx, n * size))
            for ch in range(chans):
                buf[ch].index_add_(0, flat, wb * scaled[ch])
    frame.entries += 9 * len(idx)
    canvas = buf[:, :-1].reshape(1, chans * n, hc, wc)
    weight = kernel[None, None].expand(chans * n, 1, *kernel.shape).contiguous()
    out = F.conv2d(canvas, weight, stride=sub, groups=chans * n)
    frame.convolutions += n
    return out.reshape(chans, n, r1 - r0, c1 - c0)


# -- sheets -----------------------------------------------------------------------------------------
def major_axis(camera, volume) -> tuple[int, bool]:
    """The volume axis (0 = x, 1 = y, 2 = z) most parallel to the view in index space (the view
    direction divided by the spacing: the slices a ray crosses most often; for isotropic spacing
    Westover's world-space rule), and whether the view runs along it in the positive direction
    (perspective: the direction from the eye to the volume's centre)."""
    view = torch.tensor(camera.forward, dtype=torch.float64) if camera.orthographic \
        else volume.center - torch.tensor(camera.eye, dtype=torch.float64)
    axis = int((view / torch.tensor(volume.spacing, dtype=torch.float64)).abs().argmax())
    return axis, float(view[axis]) > 0


def _slices_per_sheet(opts: SplatOptions, volume, axis: int) -> int:
    """Voxel slices in one axis-aligned sheet: ``round(thickness·min_spacing/spacing_axis) >= 1``."""
    thickness = 1.0 if opts.sheet_thickness is None else float(opts.sheet_thickness)
    return max(1, int(round(thickness * volume.min_spacing / volume.spacing[axis])))


class _AxisSheets:
    """Westover's sheet buffers: voxel slices perpendicular to the major viewing axis, ``per``
    slices to a sheet, ranked front to back; every voxel's whole kernel goes to its sheet. Ghost
    slices beyond the box (accumulating operators) make sheets of their own."""

    def __init__(self, frame: _Frame, vox: _Voxels, idx):
        vol = frame.vol
        self.frame = frame
        self.axis, self.ascending = major_axis(frame.cam, vol)
        self.per = _slices_per_sheet(frame.opts, vol, self.axis)
        along = vox.ijk[idx, 2 - self.axis]
        self.lo = min(int(along.min()), 0) if len(idx) else 0
        self.hi = max(int(along.max()), vol.dims[self.axis] - 1) if len(idx) else vol.dims[self.axis] - 1
        self.count = (self.hi - self.lo) // self.per + 1
        sheet = (along - self.lo) // self.per
        rank = sheet if self.ascending else self.count - 1 - sheet
        self.rank, order = torch.sort(rank, stable=True)
        self.order = idx[order]

    def chunks(self, vals_all, chans: int, clip: bool = False):
        """Yield ``(buffers (C, n, h, w), s0, s1)`` for chunks of sheets ``s0 .. s1-1``, front to back."""
        frame = self.frame
        per_chunk = _sheets_per_chunk(frame, chans)
        for s0 in range(0, self.count, per_chunk):
            s1 = min(s0 + per_chunk, self.count)
            lo = int(torch.searchsorted(self.rank, torch.tensor(s0, device=self.rank.device)))
            hi = int(torch.searchsorted(self.rank, torch.tensor(s1, device=self.rank.device)))
            idx = self.order[lo:hi]
            buf = _splat(frame, idx, self.rank[lo:hi] - s0, s1 - s0, vals_all[idx], True, clip)
            yield buf, s0, s1

    def _slices(self, s0, s1):
        rank = torch.arange(s0, s1, dtype=torch.float64, device=self.frame.device)
        sheet = rank if self.ascending else self.count - 1 - rank
        i0 = self.lo + sheet * self.per
        i1 = torch.clamp(i0 + self.per, max=float(self.hi + 1)) - 1
        return i0, i1

    def path(self, s0: int, s1: int) -> torch.Tensor:
        """Each window pixel's path length ``(n, h, w)`` across sheets ``s0 .. s1-1`` (unclipped):
        what the sheet's kernels integrate to along the ray for a field of ones (with in-slice
        footprints: the number of slices)."""
        r0, r1, c0, c1 = self.frame.window
        i0, i1 = self._slices(s0, s1)
        if self.frame.slice_axis is not None:   # in-slice footprints: each slice adds its value
            return (i1 - i0 + 1)[:, None, None].expand(-1, r1 - r0, c1 - c0)
        d_a = self.frame.rays[1][r0:r1, c0:c1, self.axis].abs().clamp_min(1e-12)
        return ((i1 - i0 + 1) * self.frame.vol.spacing[self.axis])[:, None, None] / d_a[None]

    def crossings(self, s0: int, s1: int) -> torch.Tensor:
        """Ray parameter ``t (n, h, w)`` where each window pixel's ray crosses each sheet's centre plane."""
        r0, r1, c0, c1 = self.frame.window
        origins, dirs = (t[r0:r1, c0:c1, self.axis] for t in self.frame.rays[:2])
        i0, i1 = self._slices(s0, s1)
        plane = self.frame.vol.origin[self.axis] + (i0 + i1) / 2 * self.frame.vol.spacing[self.axis]
        safe = torch.where(dirs.abs() > 1e-12, dirs, torch.full_like(dirs, 1e-12))
        return (plane[:, None, None] - origins[None]) / safe[None]


class _ImageSheets:
    """Mueller & Crawfis's image-aligned sheets: slabs of camera depth ``Δ`` parallel to the image
    plane; a kernel is cut by the slab boundaries, and each slab receives the footprint slice
    ``F(r)·(C(r, ζ₁) - C(r, ζ₀))`` of every footprint line crossing it."""

    def __init__(self, frame: _Frame, vox: _Voxels, idx):
        self.frame = frame
        geom, table = frame.geom, frame.table
        thickness = 0.5 if frame.opts.sheet_thickness is None else float(frame.opts.sheet_thickness)
        self.delta = thickness * frame.vol.min_spacing
        z = geom.z[idx]
        ext = table.radius * geom.rows("depth_extent", idx)
        self.z0 = float((z - ext).min()) if len(z) else 0.0
        k_lo = torch.floor((z - ext - self.z0) / self.delta).to(torch.int64)
        k_hi = torch.floor((z + ext - self.z0) / self.delta).to(torch.int64)
        self.count = int(k_hi.max()) + 1 if len(z) else 0
        self.span = int((k_hi - k_lo).max()) + 1 if len(z) else 1
        self.k_lo, order = torch.sort(k_lo, stable=True)
        self.order = idx[order]

    def chunks(self, vals_all, chans: int, clip: bool = False):
        frame = self.frame
        per_chunk = _sheets_per_chunk(frame, chans)
        r0, r1, c0, c1 = frame.window
        for s0 in range(0, self.count, per_chunk):
            s1 = min(s0 + per_chunk, self.count)
            lo = int(torch.searchsorted(self.k_lo, torch.tensor(s0 - self.span + 1, device=self.k_lo.device)))
            hi = int(torch.searchsorted(self.k_lo, torch.tensor(s1, device=self.k_lo.device)))
            idx, k_lo, vals = self.order[lo:hi], self.k_lo[lo:hi], vals_all[self.order[lo:hi]]
            buf = torch.zeros(chans, s1 - s0, r1 - r0, c1 - c0, dtype=frame.dtype, device=frame.device)
            near = frame.near[idx]
            cut = ~near & ~frame.whole[idx] if clip else torch.zeros_like(near)
            plain = ~near & ~cut
            convolve = frame.use_convolution(True)
            if bool(plain.any()) and convolve:
                sel = plain.nonzero()[:, 0]
                buf += self._splat_separable(idx[sel], k_lo[sel], s0, s1, vals[sel])
                plain = torch.zeros_like(plain)
            for group, pairs in ((plain, frame.ewa_pairs), (cut, lambda i, geometry: frame.ewa_pairs(
                    i, geometry, like_canvas=convolve)), (near, frame.exact_pairs)):
                if bool(group.any()):
                    sel = group.nonzero()[:, 0]
                    buf += self._splat_pairs(pairs(idx[sel], geometry=True), s0, s1, vals[sel], clip)
            yield buf, s0, s1

    def _splat_separable(self, idx, k_lo, s0, s1, vals):
        """Orthographic slabs with a separable slicing: every slab a voxel overlaps receives its
        shared footprint scaled by the fraction of the kernel's central line inside the slab, so the
        slabs go through the splat-and-convolve path (exact for an untruncated Gaussian,
        whose footprint lines are all the same Gaussian in depth)."""
        frame, table, dt = self.frame, self.frame.table, self.frame.dtype
        geom = frame.geom
        j = torch.arange(self.span, device=frame.device)
        slab = k_lo[:, None] + j[None]                                              # (N, J)
        ds = float(geom.depth_scale[0])
        zrel = (geom.z[idx] - self.z0)[:, None]
        zeta = (slab.to(torch.float64) * self.delta - zrel) * ds
        zero = torch.zeros_like(zeta)
        frac = (table.cumulative(zero, zeta + self.delta * ds) - table.cumulative(zero, zeta)).to(dt)
        keep = ((slab >= s0) & (slab < s1) & (frac > 0)).reshape(-1).nonzero()[:, 0]
        row = torch.div(keep, self.span, rounding_mode="floor")
        local = slab.reshape(-1).index_select(0, keep) - s0
        weighted = vals.index_select(0, row) * frac.reshape(-1).index_select(0, keep)[:, None]
        frame.pairs += keep.numel()
        return _splat_convolve(frame, idx.index_select(0, row), local, s1 - s0, weighted)

    def _splat_pairs(self, pairs, s0, s1, vals, clip: bool):
        """Footprint slices of voxel-pixel ``pairs`` (with geometry) into slabs ``s0 .. s1-1``: every
        footprint line is cut at the slab boundaries it crosses (and, with ``clip``, at its pixel's
        segment of the box), each piece going to its slab."""
        frame, table = self.frame, self.frame.table
        r0, r1, c0, c1 = frame.window
        n, hw = s1 - s0, frame.hw
        chans = vals.shape[1]
        buf = torch.zeros(chans, n * hw + 1, dtype=frame.dtype, device=frame.device)
        scaled = vals.T.contiguous()
        radius2 = table.radius ** 2
        _, z_near, z_far = frame.window_rays()
        for vi, pix, weight, r, zmid, ds in pairs:
            zm = zmid - self.z0
            half_chord = torch.sqrt((radius2 - r * r).clamp_min(0)) / ds
            lo, hi = zm - half_chord, zm + half_chord
            if clip:
                lo = torch.maximum(lo, z_near.index_select(0, pix) - self.z0)
                hi = torch.minimum(hi, z_far.index_select(0, pix) - self.z0)
            first = torch.floor(lo / self.delta).clamp_min(s0)
            last = torch.floor(hi / self.delta).clamp_max(s1 - 1)
            crossed = int((last - first).max()) + 1 if len(vi) else 0
            if crossed <= 0:
                continue
            # the slab boundaries each line crosses, dense per line (the padding is masked)
            jj = torch.arange(crossed + 1, device=frame.device, dtype=torch.float64)
            slab = first[:, None] + jj[None]                                         # (L, J+1)
            bounds = torch.minimum(torch.maximum(slab * self.delta, lo[:, None]), hi[:, None])
            zeta = ((bounds - zm[:, None]) * ds[:, None]).to(frame.dtype)
            cum = table.cumulative(r.to(frame.dtype)[:, None].expand_as(zeta), zeta)
            frac = (cum[:, 1:] - cum[:, :-1]).clamp_min(0)                           # (L, J)
            slab = slab[:, :-1]
            ok = slab <= last[:, None]
            flat = torch.where(ok, pix[:, None] + (slab.to(torch.int64) - s0) * hw,
                               torch.full_like(pix, n * hw)[:, None]).reshape(-1)
            w3 = weight[:, None] * frac
            for ch in range(chans):
                buf[ch].index_add_(0, flat, (w3 * scaled[ch].index_select(0, vi)[:, None]).reshape(-1))
            frame.pairs += flat.numel()
        return buf[:, :-1].reshape(chans, n, r1 - r0, c1 - c0)

    def _cos(self):
        r0, r1, c0, c1 = self.frame.window
        fwd = torch.tensor(self.frame.cam.forward, dtype=torch.float64, device=self.frame.device)
        return (self.frame.rays[1][r0:r1, c0:c1] @ fwd).clamp_min(1e-12)   # camera depth per ray length

    def path(self, s0: int, s1: int) -> torch.Tensor:
        return (self.delta / self._cos())[None].expand(s1 - s0, -1, -1)

    def crossings(self, s0: int, s1: int) -> torch.Tensor:
        k = torch.arange(s0, s1, dtype=torch.float64, device=self.frame.device)
        return (self.z0 + (k + 0.5) * self.delta)[:, None, None] / self._cos()[None]


def _sheets_per_chunk(frame: _Frame, chans: int) -> int:
    """Sheets buffered at once: about ``4·chunk_entries`` buffer cells (a half-pixel canvas has
    ``SUPERSAMPLE²`` cells per pixel)."""
    cells = chans * max(frame.hw, 1) * (SUPERSAMPLE ** 2 if frame.use_convolution(True) else 1)
    return max(1, int(frame.opts.chunk_entries) * 4 // max(cells, 1))


def _make_sheets(frame: _Frame, vox: _Voxels, idx):
    sheets = _AxisSheets(frame, vox, idx) if frame.opts.sheet_mode == "axis_aligned" \
        else _ImageSheets(frame, vox, idx)
    frame.n_sheets = sheets.count
    return sheets


# -- the frame --------------------------------------------------------------------------------------
def _prefilter_dims(scene, opts: SplatOptions) -> tuple[int, ...]:
    """Data dims the prefilter deconvolves: within the slices of axis-aligned sheets (what they
    reconstruct is the 2-D footprint of a slice) for sheet-based value splatting, else all three."""
    if opts.sheet_mode == "axis_aligned" and isinstance(scene.compositing, (Alpha, MIP)):
        axis, _ = major_axis(scene.camera, scene.volume)
        return tuple(d for d in range(3) if d != 2 - axis)
    return (0, 1, 2)


def render(scene, opts: SplatOptions, stats):
    vol, cam, op, tf = scene.volume, scene.camera, scene.compositing, scene.transfer
    dtype, device = vol.data.dtype, vol.data.device
    pl = make_plan(scene)
    table = _table(opts, stats)
    stats.ran("footprint")
    pre = isinstance(op, Alpha) and classification(scene, opts) == "pre"
    accumulate = pre or isinstance(op, (Average, XRay))      # kernels cut to the box along the rays
    kernel = (opts.kernel, opts.support, opts.sigma if opts.kernel == "gaussian" else None)
    dims = _prefilter_dims(scene, opts)
    pads = ghost_layers(scene, opts, accumulate)
    radius = opts.support
    if pre and "normal_eye" in tf.needs:   # a view-dependent TF: classified in every frame
        vox = _pre_voxels(vol, tf, dtype, radius, pads, cam)
    elif pre:
        vox = stats.cached(vol, ("splat_voxels", "pre", tf.key, radius, pads, dtype),
                           lambda: _pre_voxels(vol, tf, dtype, radius, pads))
    elif isinstance(op, Alpha):
        key = ("splat_voxels", "post", tf.key, opts.prefilter and dims, kernel, pads, dtype)
        vox = stats.cached(vol, key, lambda: _post_voxels(vol, tf, radius, dtype,
                                                          _coefficients(vol, opts, table, dims, stats), pads))
    else:
        key = ("splat_voxels", "profile", float(opts.cull), opts.prefilter and dims, kernel, pads, dtype)
        vox = stats.cached(vol, key, lambda: _profile_voxels(vol, float(opts.cull), dtype,
                                                             _coefficients(vol, opts, table, dims, stats),
                                                             radius, pads))
    if pl.gradient and vox.gradient is None and isinstance(op, Alpha):
        # the voxels' gradients, kept with the cached voxel set (built once per volume and TF);
        # a ghost carries its image's gradient with the mirrored components negated
        def voxel_gradients():
            grad = rec.grid_gradient(vol)
            if not pre and opts.prefilter:   # splatted like the values: prefiltered to interpolate
                grad = torch.stack([prefilter(g, table, dims) for g in grad], 0)
            return (grad.reshape(3, -1)[:, vox.src].T * vox.sign).to(dtype).contiguous()
        vox.gradient = stats.timed(True, voxel_gradients)
    if not pre and isinstance(op, Alpha) and "curvature" in tf.needs and vox.curvature is None:
        # κ1, κ2 at the voxels, splatted like the values (a ghost's mirror image has the same)
        def voxel_curvatures():
            k = torch.stack(grid_inputs(vol, tf)["curvature"], 0).to(vol.data.dtype)
            if opts.prefilter:
                k = torch.stack([prefilter(c, table, dims) for c in k], 0)
            return k.reshape(2, -1)[:, vox.src].T.to(dtype).contiguous()
        vox.curvature = stats.timed(True, voxel_curvatures)
    if pl.gradient:
        stats.ran("gradient")
    if pl.hessian:
        stats.ran("hessian")
    if pl.shading:
        stats.ran("shading")

    slices = opts.sheet_mode == "axis_aligned" and (isinstance(op, MIP) or (isinstance(op, Alpha) and not pre))
    if slices:   # sheets of values reconstruct each slice where the rays cross it
        axis, _ = major_axis(cam, vol)
        geom = project_slice_footprints(cam, vol.spacing, vox.world, axis)
    else:
        geom = project_footprints(cam, vol.spacing, vox.world)
    frame = _Frame(scene, opts, table, vox, geom, dtype, device)
    frame.slice_axis = axis if slices else None
    idx = frame.ahead.nonzero()[:, 0]
    frame.set_window(idx)

    if isinstance(op, Alpha):
        colour, alpha = (_alpha_pre if pre else _alpha_post)(frame, vox, idx)
    elif isinstance(op, MIP):
        value = _mip(frame, vox, idx)
        colour, alpha = classify_profile(value.reshape(-1), frame.box_length().reshape(-1) > 0, tf)
    else:
        integral = _accumulate(frame, idx, vox.value[:, None])[0].reshape(-1)
        if isinstance(op, XRay):
            alpha = -torch.expm1(-op.scale * integral.clamp_min(0))
            colour = alpha[:, None].expand(-1, 3)
        else:
            length = frame.box_length().reshape(-1).to(dtype)
            hit = length > 0
            value = integral / torch.where(hit, length, torch.ones_like(length))
            colour, alpha = classify_profile(value, hit, tf)
    colour = colour.reshape(-1, 3).to(dtype)
    alpha = alpha.reshape(-1).to(dtype)
    image = on_background(colour, alpha, scene.background)

    stats.samples = int(idx.numel())
    ghosts = ((vox.ijk[idx] < 0) | (vox.ijk[idx] >= torch.tensor(vol.shape, device=device))).any(1)
    stats.counters.update({"voxels_splatted": int(idx.numel()), "ghost_voxels": int(ghosts.sum()),
                           "exact_voxels": int(frame.near[idx].sum()),
                           "clipped_voxels": int((~frame.whole[idx]).sum()) if accumulate else 0,
                           "sheets": int(frame.n_sheets), "footprint_entries": int(frame.entries),
                           "slice_entries": int(frame.pairs), "convolved_sheets": int(frame.convolutions)})
    return image.reshape(cam.height, cam.width, 3), alpha.reshape(cam.height, cam.width), None


def _to_image(frame: _Frame, window_tensor: torch.Tensor, fill: float = 0.0) -> torch.Tensor:
    """A ``(..., h, w)`` tensor over the frame's window placed into a ``(..., H, W)`` image."""
    r0, r1, c0, c1 = frame.window
    out = torch.full((*window_tensor.shape[:-2], frame.h, frame.w), fill, dtype=window_tensor.dtype,
                     device=window_tensor.device)
    out[..., r0:r1, c0:c1] = window_tensor
    return out


def _accumulate(frame: _Frame, idx, vals):
    """Order-independent accumulation of the line integrals ``Σ vals·∫k ds`` over voxels ``idx``,
    every kernel cut to the box -> ``(C, H, W)``."""
    local = torch.zeros(len(idx), dtype=torch.int64, device=frame.device)
    buf = _splat(frame, idx, local, 1, vals[idx], False, clip=True)
    return _to_image(frame, buf[:, 0]) * frame.hits()


def _alpha_pre(frame: _Frame, vox: _Voxels, idx):
    """Pre-classified sheets: extinction and premultiplied colour add up within a sheet (kernels cut
    to the box), sheets composite front to back. Returns colour ``(H·W, 3)`` and opacity ``(H·W,)``."""
    scene, dt, dev = frame.scene, frame.dtype, frame.device
    rgb = vox.rgb
    if scene.shading is not None:
        if frame.cam.orthographic:
            to_eye = -torch.tensor(frame.cam.forward, dtype=dt, device=dev)[None]
        else:
            d = torch.tensor(frame.cam.eye, dtype=torch.float64, device=dev) - vox.world
            to_eye = (d / torch.linalg.vector_norm(d, dim=-1, keepdim=True).clamp_min(1e-300)).to(dt)
        rgb = scene.shading.shade_cos(rgb, normal_dot_eye(vox.gradient, to_eye))
    tau = -vox.log_t / scene.transfer.unit_distance(frame.vol)          # extinction per world unit
    vals = torch.cat([tau[:, None], tau[:, None] * rgb], 1)
    r0, r1, c0, c1 = frame.window
    colour = torch.zeros(3, r1 - r0, c1 - c0, dtype=dt, device=dev)
    depth = torch.zeros(r1 - r0, c1 - c0, dtype=dt, device=dev)
    if len(idx) and frame.hw:
        for buf, s0, s1 in _make_sheets(frame, vox, idx).chunks(vals, 4, clip=True):
            e = buf[0]                                                # (n, h, w) sheet optical depths
            cum = e.cumsum(0)
            trans = torch.exp(-(depth[None] + cum - e))               # transmittance before each sheet
            small = e < 1e-6
            factor = torch.where(small, 1 - e / 2, -torch.expm1(-e) / torch.where(small, torch.ones_like(e), e))
            colour += (buf[1:4] * (trans * factor)).sum(1)
            depth += cum[-1]
    hits = frame.hits()
    colour, depth = _to_image(frame, colour) * hits, _to_image(frame, depth) * hits
    return colour.permute(1, 2, 0).reshape(-1, 3), -torch.expm1(-depth).reshape(-1)


def _alpha_post(frame: _Frame, vox: _Voxels, idx):
    """Post-classified sheets: every sheet holds its reconstructed value (and gradient, curvatures)
    where each ray crosses it; along each ray the values are interpolated linearly between consecutive
    sheets, classified at ``subsamples`` points per interval, shaded, opacity-corrected for the
    length of the ray each point stands for (clipped to the box) and composited front to back."""
    scene, dt, dev = frame.scene, frame.dtype, frame.device
    pl = make_plan(scene)
    # channels: the value, then (per the plan / TF) the gradient and the curvatures
    vals = torch.cat([vox.value[:, None]] + ([vox.gradient] if pl.gradient else []) +
                     ([vox.curvature] if vox.curvature is not None else []), 1)
    chans = vals.shape[1]
    if len(idx) == 0 or frame.hw == 0:
        return torch.zeros(frame.h * frame.w, 3, dtype=dt, device=dev), torch.zeros(frame.h * frame.w, dtype=dt,
                                                                                     device=dev)
    r0, r1, c0, c1 = frame.window
    t_near, t_far = (t[r0:r1, c0:c1].to(dt) for t in frame.rays[2:])
    to_eye = -frame.rays[1][r0:r1, c0:c1].to(dt) if pl.shading else None
    comp = _Compositor(frame, frame.window, to_eye, gradient=pl.gradient, curvature=vox.curvature is not None)
    m = int(frame.opts.subsamples)
    prev = None                                                       # (value, aux, t) of the last sheet
    sheets = _make_sheets(frame, vox, idx)
    for buf, s0, s1 in sheets.chunks(vals, chans):
        inv = (1.0 / sheets.path(s0, s1)).to(dt)
        value = buf[0] * inv
        grad = buf[1:] * inv[None] if chans > 1 else None             # the other channels
        t = sheets.crossings(s0, s1).to(dt)
        if prev is None:                                              # the ray before the first sheet
            comp.segment(value[:1], None if grad is None else grad[:, :1], t_near, t[0].clamp_min(t_near),
                         t_near, t_far)
        else:
            value = torch.cat([prev[0], value], 0)
            t = torch.cat([prev[2], t], 0)
            grad = None if grad is None else torch.cat([prev[1], grad], 1)
        if value.shape[0] > 1:
            comp.intervals(value, grad, t, m, t_near, t_far)
        prev = (value[-1:], None if grad is None else grad[:, -1:], t[-1:])
    if prev is not None:                                              # the ray after the last sheet
        comp.segment(prev[0], prev[1], prev[2][0].clamp_max(t_far), t_far, t_near, t_far)
    colour, log_t = _to_image(frame, comp.colour), _to_image(frame, comp.log_t)
    return colour.permute(1, 2, 0).reshape(-1, 3), -torch.expm1(log_t).reshape(-1)


class _Compositor:
    """Front-to-back emission–absorption over runs of classified samples on a window of pixels."""

    def __init__(self, frame: _Frame, window, to_eye, *, gradient: bool = False, curvature: bool = False):
        r0, r1, c0, c1 = window
        self.frame, self.to_eye = frame, to_eye
        self.has_gradient, self.has_curvature = gradient, curvature   # the layout of ``aux``
        self.tf, self.shading = frame.scene.transfer, frame.scene.shading
        self.ratio = 1.0 / self.tf.unit_distance(frame.vol)
        self.origins, self.dirs = (t[r0:r1, c0:c1].to(frame.dtype) for t in frame.rays[:2])
        self.colour = torch.zeros(3, r1 - r0, c1 - c0, dtype=frame.dtype, device=frame.device)
        self.log_t = torch.zeros(r1 - r0, c1 - c0, dtype=frame.dtype, device=frame.device)

    def segment(self, value, grad, t0, t1, t_near, t_far):
        """One constant sample ``value (1, h, w)`` (and ``aux (C, 1, h, w)``) over the ray
        parameters ``[t0, t1]``, clipped."""
        lo, hi = torch.maximum(t0, t_near), torch.minimum(t1, t_far)
        self.run(value, grad, (hi - lo).clamp_min(0)[None], ((lo + hi) / 2)[None])

    def intervals(self, value, grad, t, m: int, t_near, t_far):
        """Sheets ``value (S, h, w)`` at ray parameters ``t (S, h, w)``: ``m`` samples per interval
        between consecutive sheets, values interpolated linearly, lengths clipped to the box."""
        u = (torch.arange(m, dtype=value.dtype, device=value.device) + 0.5) / m          # (m,)
        lo_u = u - 0.5 / m
        a, b = value[:-1, None], value[1:, None]                                          # (S-1, 1, h, w)
        ta, tb = t[:-1, None], t[1:, None]
        v = torch.lerp(a, b, u[None, :, None, None]).flatten(0, 1)
        t0 = ta + (tb - ta) * lo_u[None, :, None, None]
        t1 = t0 + (tb - ta) / m
        lo = torch.maximum(torch.minimum(t0, t1), t_near)
        hi = torch.minimum(torch.maximum(t0, t1), t_far)
        length = (hi - lo).clamp_min(0).flatten(0, 1)
        g = None
        if grad is not None:
            g = torch.lerp(grad[:, :-1, None], grad[:, 1:, None], u[None, None, :, None, None]).flatten(1, 2)
        self.run(v, g, length, ((lo + hi) / 2).flatten(0, 1))

    def run(self, value, aux, length, t):
        """Classify, shade and composite samples ``value (S, h, w)`` at ray parameters ``t (S, h, w)``
        standing for ``length (S, h, w)`` of ray; ``aux (C, S, h, w)``: the gradient (3 channels) and
        the curvatures (2), those the compositor was made with, or None."""
        s, h, w = value.shape
        tf = self.tf
        grad = aux[:3] if self.has_gradient else None
        if isinstance(tf, TransferFunction1D):
            table = tf.lookup(value.reshape(-1))
            rgb, lt = table[:3], table[3]
        else:
            fields = tf_inputs(tf.needs, gradient=grad, camera=self.frame.cam,
                               curvature=(aux[-2], aux[-1]) if self.has_curvature else None,
                               position=lambda: self.origins[None] + t[..., None] * self.dirs[None])
            rgba = tf.classify(value, **fields).reshape(-1, 4)
            rgb, lt = rgba[:, :3].T, log_transmittance(rgba[:, 3])
        if self.shading is not None and grad is not None:
            gv = grad.permute(1, 2, 3, 0).reshape(s, h * w, 3)
            cos = normal_dot_eye(gv, self.to_eye.reshape(1, h * w, 3)).reshape(-1)
            rgb = self.shading.shade_cos(rgb.T, cos).T
        lt = lt.reshape(s, h, w) * (length * self.ratio)              # ln(1 - α') of each sample
        cum = lt.cumsum(0)
        before = (self.log_t[None] + cum - lt).clamp_min(LOG_T_FLOOR)
        weight = torch.exp(before) * -torch.expm1(lt)
        self.colour += (rgb.reshape(3, s, h, w) * weight).sum(1)   # (an einsum here is 10x slower on big runs)
        self.log_t = (self.log_t + cum[-1]).clamp_min(LOG_T_FLOOR)


def _mip(frame: _Frame, vox: _Voxels, idx):
    """The maximum of each ray's profile inside the box, the profile being the sheets'
    reconstructed values at their crossings, linear in between and held before the
    first and after the last (as :func:`_alpha_post` composites it): the largest crossing value
    within ``[t_near, t_far]`` or the profile at either end. Pixels no kept voxel reaches hold 0
    (what culled voxels are worth)."""
    r0, r1, c0, c1 = frame.window
    dt = frame.dtype
    best = torch.full((r1 - r0, c1 - c0), -math.inf, dtype=dt, device=frame.device)
    if len(idx) and frame.hw:
        t_near, t_far = (t[r0:r1, c0:c1].to(dt) for t in frame.rays[2:])
        sheets = _make_sheets(frame, vox, idx)
        prev = None                                                  # (value, t) of the last sheet
        for buf, s0, s1 in sheets.chunks(vox.value[:, None], 1):
            value = buf[0] / sheets.path(s0, s1).to(dt)
            t = sheets.crossings(s0, s1).to(dt)
            inside = (t >= t_near) & (t <= t_far)
            best = torch.maximum(best, torch.where(inside, value, torch.full_like(value, -math.inf)).amax(0))
            if prev is None:                                         # held before the first sheet
                best = torch.where(t_near < t[0], torch.maximum(best, value[0]), best)
            else:
                value, t = torch.cat([prev[0], value], 0), torch.cat([prev[1], t], 0)
            best = torch.maximum(best, _profile_at_ends(value, t, t_near, t_far))
            prev = (value[-1:], t[-1:])
        if prev is not None:                                         # held after the last sheet
            best = torch.where(t_far > prev[1][0], torch.maximum(best, prev[0][0]), best)
    return _to_image(frame, torch.where(torch.isfinite(best), best, torch.zeros_like(best)))


def _profile_at_ends(value, t, t_near, t_far):
    """The largest of the profile's values at ``t_near`` and ``t_far (h, w)`` where consecutive
    sheets ``value, t (S, h, w)`` bracket them (linear in between); -inf elsewhere."""
    out = torch.full_like(t_near, -math.inf)
    if value.shape[0] < 2:
        return out
    a, b, ta, tb = value[:-1], value[1:], t[:-1], t[1:]
    span = tb - ta
    for end in (t_near, t_far):
        u = (end[None] - ta) / torch.where(span.abs() > 0, span, torch.ones_like(span))
        inside = (u >= 0) & (u <= 1) & (span.abs() > 0)
        v = torch.where(inside, torch.lerp(a, b, u.clamp(0, 1)), torch.full_like(a, -math.inf))
        out = torch.maximum(out, v.amax(0))
    return out


register(MethodSpec("splat", SplatOptions, render, supports, "object-order",
                    "splatting: footprint tables, EWA elliptical footprints, sheet-buffer compositing",
    sweeps={"kernel": ("bspline", "tent"), "radius": (1.0, 1.5, 3.0),
            "table_resolution": (8, 16, 256), "classification": ("post", "pre"),
            "sheet_mode": ("image_aligned",), "sheet_thickness": (0.5, 2.0),
            "antialiasing": (False,)},
    combos=({"kernel": "bspline", "radius": 3.0},),
    quick_sweeps={"kernel": ("tent",), "radius": (1.5,), "table_resolution": (16,),
                  "classification": ("post", "pre"), "sheet_mode": ("image_aligned",)},
))
