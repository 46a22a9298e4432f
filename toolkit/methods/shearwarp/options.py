"""The shear-warp renderer's knobs (:class:`ShearWarpOptions`), its working constants, the scenes it
renders (:func:`supports`) and the principal axis."""
from __future__ import annotations

from dataclasses import dataclass

import torch

from ... import reconstruction as rec
from ..._validate import (DEFAULT_MAX_SAMPLES, boolean, budget, integer, number, one_of, opacity_threshold,
                          step_voxels)
from ...compositing import Alpha, Average, MinIP, MIP, XRay
from ...transfer import TransferFunction1D


CLASSIFICATIONS = ("post", "pre")
WARPS = ("bilinear", "bicubic")
SUPPORTED_OPERATORS = ("alpha", "mip", "minip", "average", "xray")
# the reconstructions of the plane samples: trilinear (bilinear slices, linear between them) and
# the smooth separable filters through their samplers
FILTERS = ("trilinear",) + rec.CUBIC
_OPERATOR_TYPES = (Alpha, MIP, MinIP, Average, XRay)
# a normalized grid coordinate far outside [-1, 1]: with zero padding every tap reads 0 (the
# sentinel of "no sample here": LUT index 0 is transparent, pre-classified RGBA 0 is transparent)
_FAR = -16.0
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
        this opacity (lecture slide 39), or None to composite every plane. On by default, unlike
        the ray caster: a tile stops only when all its pixels are opaque, so the threshold costs
        at most 1e-3 of a pixel's value and saves the planes behind opaque regions, which is what
        the method is for (Lacroute & Levoy's early termination); the ray caster stays the
        untruncated image-order baseline.
    skip_empty: resample only tiles onto which non-transparent cells of the chunk project (alpha,
        with a value-only TF or pre-classification).
    chunk_slices: planes resampled by one batched ``grid_sample`` (memory and the granularity of
        skipping and termination; never the image).
    tile: side of the intermediate-image tiles, in pixels (granularity of skipping; not the image).
    lut_bins: bins of the post-classification lookup table (nearest bin; value-only TFs) over the
        volume's value range; None: 4096 bins across the TF's domain (4096 to 65536 in all). A
        small table stays in cache: the lookup is a large part of the frame.
    max_samples: the work budget: a frame whose planes would resample more intermediate pixels
        (planes × padded intermediate image, or × slice size for the planes' cache) than this, or
        with more than ``max_samples // 4096`` planes, is refused with the estimate in a ValueError
        before any plane is resampled (default 2^32; raise it for larger frames).
    filter: the reconstruction. "trilinear" (default): the slices are resampled bilinearly and the
        planes between them interpolated linearly (the classic method). The smooth filters
        (:data:`FILTERS`: Catmull-Rom and the cubic, interpolating, quasi-interpolating and quintic
        B-splines) reconstruct each sample of a plane, at the same sheared position, through the
        filter's separable kernel over its taps in the neighbouring slices (over the data, or the
        B-spline coefficients of the prefiltered filters): per plane the z taps are combined once,
        then each tile is filtered along its columns and rows (single rays and end samples through
        ``toolkit.reconstruction.make_sampler``), and shading's gradient is the central-difference gradient through the
        same filter (as the ray caster's ``gradient="central"``). With them the slice stack, its
        empty-space skipping and the transparent-face test are not used (a cubic kernel reaches a
        cell beyond, and Catmull-Rom and the prefiltered splines overshoot the samples' range);
        post-classification only, TFs without Hessians. "nearest" is refused.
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
    max_samples: int = DEFAULT_MAX_SAMPLES
    filter: str = "trilinear"

    def __post_init__(self):
        step_voxels(self.step)
        number(self.intermediate_scale, "intermediate_scale", lo=0.05, hi=8)
        one_of(self.warp, WARPS, "warp")
        one_of(self.classification, CLASSIFICATIONS, "classification")
        opacity_threshold(self.early_termination)
        boolean(self.skip_empty, "skip_empty")
        # upper bounds: a chunk, a tile or a table beyond them is no longer a working set
        integer(self.chunk_slices, "chunk_slices", hi=4096)
        integer(self.tile, "tile", lo=2, hi=1024)
        integer(self.lut_bins, "lut_bins", lo=2, hi=1 << 24, allow_none=True)
        integer(self.slice_oversampling, "slice_oversampling", hi=256, allow_none=True)
        budget(self.max_samples)
        rec.check_filter(self.filter)
        if self.filter not in FILTERS:
            raise ValueError(f"shearwarp supports filter in {', '.join(FILTERS)}, got {self.filter!r} "
                             f"(trilinear is the classic bilinear slices, linear between them); raycast, "
                             f"parc and reference take it")


# -- what is supported ------------------------------------------------------------------------------
def supports(scene, options: ShearWarpOptions) -> None:
    op, tf, vol = scene.compositing, scene.transfer, scene.volume
    if type(op) not in _OPERATOR_TYPES:
        raise ValueError(f"shearwarp supports compositing {', '.join(SUPPORTED_OPERATORS)}; got {op.name!r}")
    if options.filter != "trilinear":
        if options.classification != "post":
            raise ValueError(f"filter={options.filter!r} takes classification='post' (a smooth filter of "
                             f"pre-classified RGBA rings into empty space); use filter='trilinear' for 'pre'")
        if "labels" in tf.needs:
            raise ValueError(f"filter={options.filter!r}: label TFs read the nearest label, with "
                             f"filter='trilinear' in shearwarp; raycast takes them with any filter")
        if "curvature" in tf.needs:
            raise ValueError(f"filter={options.filter!r}: shearwarp resamples no Hessian through the smooth "
                             f"filters ({type(tf).__name__} needs curvatures); use filter='trilinear' or raycast")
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
