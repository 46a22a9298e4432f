"""Shear-warp factorization (Lacroute & Levoy 1994): a hybrid of object and image order.

The viewing transform is factored into a *shear* of the volume's slices and a 2-D *warp*:

1. Principal axis ``c``: the volume axis most parallel to the view direction in index space
   (``argmax |forward / spacing|``), so consecutive slices perpendicular to it are crossed at most
   one voxel apart sideways. The slices' own axes ``a`` (columns) and ``b`` (rows) span the
   *intermediate image*, which lies on the front slice (the base plane).
2. Shear: every intermediate pixel is one viewing ray; it meets sample plane ``j`` at
   ``(a, b) = (column_scale[j]·iu + column_offset[j], row_scale[j]·iv + row_offset[j])`` (the
   fields of :class:`.factorization._Factor`) — a per-plane translation (orthographic) or a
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
reconstruction; or ``dz > 1`` for steps longer than a slice; with a smooth ``filter`` —
Catmull-Rom, the cubic, interpolating and quasi-interpolating B-splines — each sample at the same
sheared position is reconstructed through the filter's separable kernel instead, see
:class:`.options.ShearWarpOptions`), chosen from ``step`` so that the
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

Memory. A frame holds the volume, the slice stack (the LUT coordinate for value TFs: one volume),
its oversampled planes where they fit ``slices._PLANES_MAX`` elements, the per-chunk occupancy
tables (built a few slices at a time), the finished image and working sets bounded per chunk of
planes (``_GROUP_SAMPLES``), per piece of end samples (``rays._END_RAYS``) and per piece of final
pixels in the warp (``render._BAND_PIXELS``). A padded intermediate image over
``render._ONE_BAND_PIXELS`` pixels (a large final image) is composited in bands of whole tile rows
(``render._INTER_BAND_PIXELS``), each band warped to the final pixels whose warp stencil it holds
(it keeps the last rows of the band before it) before the next is composited: the intermediate
image and its rays' segments and end samples never exist whole. Smaller images are one band.

Work is organised in tiles of the intermediate image: per chunk of planes only the tiles that the
chunk's non-transparent cells project onto (empty-space skipping, the torch analogue of Lacroute's
run-length encoding: a summed-area table of non-transparent cells per chunk, cached per TF) and
whose pixels are not yet opaque (early ray termination) are resampled. The tiles are processed in
groups of about ``_GROUP_SAMPLES`` samples, which bounds memory whatever the image size; with
several torch threads, runs of tiles of about equal work are composited on worker threads of one
intra-op thread each (the tiles are independent: the same image). Alpha
compositing leaves out the end samples on faces the TF makes transparent everywhere (cached per
TF), and the warp resamples only the final pixels whose stencil reaches a non-zero intermediate
pixel; both skip exact zeros, so the image is the same.

Classification. Post-classification with a value-only TF (1-D, fuzzy) uses a lookup table over the
volume's value range (``lut_bins`` bins, nearest bin) of opacity-weighted colour and transmittance
that already includes the frame's opacity correction: one gather per sample. Any other TF (2-D
Levoy, label, curvature, region of interest, style) is evaluated per sample from the resampled
fields it needs (value, central-difference gradient, Hessian, nearest labels, position, eye-space
normal), as the ray caster does. Pre-classification resamples RGBA classified on the grid.

Shading (``scene.shading``): the central-difference gradient (``reconstruction.grid_gradient``)
is resampled with the slices and normalized per sample, as the ray caster does (where the slice
stack with its three gradient channels would exceed ``slices._STACK_MAX`` elements, a 512³
volume's, the gradient is differenced from the data for the slices each chunk reads instead of
cached: the same values); the headlight is
``-forward`` (orthographic) or the direction to the eye of each ray (perspective).

``RenderResult.extras``: the intermediate image and the factorization (see
:func:`render`).

The package, along the method's seams: :mod:`.options`, :mod:`.factorization`, :mod:`.rays`,
:mod:`.slices`, :mod:`.skipping`, :mod:`.resample`, :mod:`.samples`, :mod:`.composite`,
:mod:`.render`.
"""
from __future__ import annotations

from .. import MethodSpec, register
from .options import CLASSIFICATIONS, ShearWarpOptions, SUPPORTED_OPERATORS, supports, WARPS
from .factorization import factorize
from .render import render

__all__ = ["CLASSIFICATIONS", "factorize", "render", "ShearWarpOptions", "SUPPORTED_OPERATORS",
           "supports", "WARPS"]


register(MethodSpec("shearwarp", ShearWarpOptions, render, supports, "hybrid",
                    "shear-warp factorization: sheared slices composited in an intermediate image, "
                    "then one 2-D warp",
    sweeps={"intermediate_scale": (0.5, 1.5, 2.0), "classification": ("post", "pre"),
            "early_termination": (None, 0.99, 0.95), "skip_empty": (False, True),
            "slice_oversampling": (2, 4), "lut_bins": (256, 4096)},
    combos=({"intermediate_scale": 2.0, "slice_oversampling": 2},),
    quick_sweeps={"intermediate_scale": (0.5, 2.0), "classification": ("post", "pre"),
                  "early_termination": (None,), "slice_oversampling": (2,)},
))
