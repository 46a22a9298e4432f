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
is then convolved once with the footprint (depthwise ``conv2d``, or an FFT for large stamps: magnified
views, anisotropic voxels); otherwise every voxel gets its own elliptical stamp, evaluated in batches.

**Large images** (more than ``render.ONE_REGION_PIXELS`` pixels) are rendered region by region:
square regions of the image, each compositing the sheets of the voxels whose footprints touch it
into the finished image's pixels, so the rays, sheet buffers, canvases and compositor planes are
those of one region (a fixed working set) and the finished image is the only image-sized array.
The regions shrink where the convolution's footprint is wide (its canvas carries the footprint's
width as margins on every side). Every pixel sees the same voxels through the same footprints as
in one piece: the image is the same up to the order of float sums.

The package, along the method's seams: :mod:`.options`, :mod:`.voxels`, :mod:`.ewa`, :mod:`.frame`,
:mod:`.raster`, :mod:`.sheets`, :mod:`.composite`, :mod:`.render`.
"""
from __future__ import annotations

from .. import MethodSpec, register
from .options import (classification, CLASSIFICATIONS, EXACT_DEPTH, PIXEL_VARIANCE, RASTERIZERS,
                      SHEET_MODES, SPLAT_VARIANCE, SplatOptions, SUPERSAMPLE, SUPPORTED_OPERATORS,
                      supports)
from .axes import major_axis
from .voxels import ghost_layers, mirror_index
from .ewa import Geometry, project_footprints, project_slice_footprints, screen_conic
from .render import render

__all__ = ["classification", "CLASSIFICATIONS", "EXACT_DEPTH", "Geometry", "ghost_layers",
           "major_axis", "mirror_index", "PIXEL_VARIANCE", "project_footprints",
           "project_slice_footprints", "RASTERIZERS", "render", "screen_conic", "SHEET_MODES",
           "SPLAT_VARIANCE", "SplatOptions", "SUPERSAMPLE", "SUPPORTED_OPERATORS", "supports"]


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
