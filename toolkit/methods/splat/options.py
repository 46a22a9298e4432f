"""The splatter's knobs (:class:`SplatOptions`), its constants, and the scenes it renders
(:func:`supports`)."""
from __future__ import annotations

from dataclasses import dataclass

from ..._validate import DEFAULT_MAX_SAMPLES, boolean, budget, integer, number, one_of
from ...compositing import Alpha, Average, MIP, XRay
from ...footprint import DEFAULT_RADIUS, DEFAULT_SIGMA, KERNELS, prefilter
from ...transfer import TransferFunction1D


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
        "tent" (radial linear), spherically symmetric, normalized to unit integral in voxel units; or
        "tensor_bspline": the tensor-product cubic B-spline over the interpolating coefficients
        (interpolating splats: the field of the ray caster's ``filter="cubic_bspline_interp"``, with
        ``prefilter=False`` that of ``"cubic_bspline"``), stamped as in-slice ``B3(δ₁)B3(δ₂)`` on
        ``subsamples`` sample planes per slice, each weighted by ``B3`` of its distance to the slice
        (see :mod:`.bspline`: what is exact, what it refuses). The radial kernels' options
        (radius, sigma, table_resolution, the EWA low-pass, sheet options, classification="pre")
        do not apply to it.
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
    chunk_entries: voxel-pixel contributions evaluated per batch (memory only, never the image); a
        large image's regions take at most ``render.REGION_CHUNK_ENTRIES``.
    max_samples: the work budget: a frame whose sheets would hold more buffer cells (sheets ×
        window pixels) plus voxel pieces (voxels × the slabs each kernel is cut into) than this,
        or more than ``max_samples // 4096`` sheets, is refused with the estimate in a ValueError
        before anything is splatted (default 2^32; raise it for larger frames).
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
    max_samples: int = DEFAULT_MAX_SAMPLES

    def __post_init__(self):
        one_of(self.kernel, KERNELS + (TENSOR_BSPLINE,), "kernel")
        if self.kernel == TENSOR_BSPLINE:
            _check_tensor_bspline(self)
        number(self.radius, "radius", lo=0.5, hi=16, allow_none=True)
        number(self.sigma, "sigma", lo=0, open_lo=True, hi=16)
        if self.kernel == "gaussian" and float(self.sigma) > self.support:
            raise ValueError(f"sigma ({self.sigma}) must not exceed the radius ({self.support})")
        integer(self.table_resolution, "table_resolution", lo=4, hi=4096)
        one_of(self.classification, (None,) + CLASSIFICATIONS, "classification")
        one_of(self.sheet_mode, SHEET_MODES, "sheet_mode")
        # thicker than any volume: one sheet either way (a bound keeps slab arithmetic in range)
        number(self.sheet_thickness, "sheet_thickness", lo=0, open_lo=True, hi=1e6, allow_none=True)
        integer(self.subsamples, "subsamples", lo=1, hi=64)
        boolean(self.prefilter, "prefilter")
        boolean(self.antialiasing, "antialiasing")
        number(self.pixel_variance, "pixel_variance", lo=0, hi=1e6)
        one_of(self.rasterize, RASTERIZERS, "rasterize")
        if not number(self.cull, "cull", lo=0, hi=1) < 1:
            raise ValueError(f"cull must lie in [0, 1), got {self.cull}")
        integer(self.chunk_entries, "chunk_entries", lo=1024, hi=1 << 28)
        budget(self.max_samples)

    @property
    def support(self) -> float:
        """The kernel's support radius in voxel units (``radius`` or the kernel's default)."""
        if self.kernel == TENSOR_BSPLINE:
            return TENSOR_BSPLINE_SUPPORT
        return float(self.radius) if self.radius is not None else DEFAULT_RADIUS[self.kernel]


#: the tensor-product cubic B-spline kernel (interpolating splats; :mod:`.bspline`)
TENSOR_BSPLINE = "tensor_bspline"

#: its support radius in voxel units (per axis): the cubic B-spline's
TENSOR_BSPLINE_SUPPORT = 2.0


def _check_tensor_bspline(opts: SplatOptions) -> None:
    """The options the tensor-product B-spline kernel refuses (see :mod:`.bspline`)."""
    why = {"radius": (opts.radius is not None, "its support is fixed (2 voxels per axis); leave radius=None"),
           "classification": (opts.classification == "pre", "classification='pre' needs the kernel's line "
                              "integral, a 2-D table per view, which is not built; use 'post'"),
           "sheet_mode": (opts.sheet_mode != "axis_aligned", "its stamps are in-slice B-splines on "
                          "axis-aligned sheets; use sheet_mode='axis_aligned'"),
           "sheet_thickness": (opts.sheet_thickness is not None, "its sheets are single slices (B-spline "
                               "weights across them); leave sheet_thickness=None"),
           "rasterize": (opts.rasterize == "convolve", "its stamps depend on each voxel's sub-pixel phase, "
                         "no shared footprint; use 'auto' or 'stamp'")}
    for name, (bad, reason) in why.items():
        if bad:
            raise ValueError(f"{name}={getattr(opts, name)!r} is not available with kernel='{TENSOR_BSPLINE}': {reason}")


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
    if options.kernel == TENSOR_BSPLINE:
        _supports_tensor_bspline(scene, options)
    if options.rasterize == "convolve":
        if not scene.camera.orthographic:
            raise ValueError("rasterize='convolve' needs one shared footprint: an orthographic camera "
                             "(perspective footprints differ per voxel; use 'stamp' or 'auto')")


def _supports_tensor_bspline(scene, options: SplatOptions) -> None:
    """Scenes the tensor-product B-spline kernel refuses (see :mod:`.bspline`)."""
    from .axes import major_axis
    from .render import ONE_REGION_PIXELS
    cam, vol, tf = scene.camera, scene.volume, scene.transfer
    if isinstance(scene.compositing, Alpha) and classification(scene, options) == "pre":
        raise ValueError(f"kernel='{TENSOR_BSPLINE}' splats values (classification='post'); a transfer "
                         f"function over labels needs classification='pre' and a radial kernel")
    if "curvature" in tf.needs:
        raise ValueError(f"kernel='{TENSOR_BSPLINE}' does not splat curvatures (second derivatives); "
                         f"use a radial kernel or method='raycast'")
    if cam.width * cam.height > ONE_REGION_PIXELS:
        raise ValueError(f"kernel='{TENSOR_BSPLINE}' renders images up to {ONE_REGION_PIXELS:,} pixels at "
                         f"once (it is not rendered region by region); got {cam.width}x{cam.height}")
    if not cam.orthographic:
        axis, _ = major_axis(cam, vol)
        e = (cam.eye[axis] - vol.origin[axis]) / vol.spacing[axis]
        if -2.0 <= e <= vol.dims[axis] + 1.0:
            raise ValueError(f"kernel='{TENSOR_BSPLINE}' composites the slices along axis {'xyz'[axis]} "
                             f"front to back; a perspective eye among them (index {e:.3g}) is not supported")
