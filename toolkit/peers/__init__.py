"""The same scene rendered by VTK's volume ray casters, off screen, matched setting by setting.

:func:`render_vtk` is the outside reference the benchmarks compare against: it hands VTK exactly
what the scene says (grid, spacing and origin; the TF's points; the camera; the operator; the
shading; the background; the step) and returns a :class:`~toolkit.RenderResult` like ``render``.

What is matched, and how:

- **Camera**: orthographic -> parallel projection with parallel scale ``view_height / 2``;
  perspective -> view angle ``fov`` (vertical); the same eye, view direction and up, the same
  image size. VTK maps the viewport to NDC edge to edge, so its pixel centres are ours. The
  clipping range is set from the volume's box so nothing is clipped; for orthographic cameras the
  near plane is put on our sample lattice (see below).
- **Volume**: the grid as VTK image data (:func:`toolkit.io.to_pyvista`), trilinear interpolation,
  no automatic sample-distance adjustment, sample distance ``sample_distance * min(spacing)``
  world units (our ``step``), image sample distance 1 (one ray per pixel).
- **Transfer function**: a ``vtkColorTransferFunction`` and ``vtkPiecewiseFunction`` through
  exactly the TF's points, clamped outside, ``ScalarOpacityUnitDistance = tf.unit_distance(vol)``.
- **Compositing**: alpha -> composite, mip -> maximum, minip -> minimum, average -> average
  intensity (the GPU mapper only; VTK's fixed-point caster has no average mode). VTK's average
  mode shows the ray's mean scalar, normalized over the data range, as an opaque grey without the
  TF; we read that mean back and map it through the TF as our ``Average`` does (8-bit mean).
- **Shading**: ``None`` -> ShadeOff; ``BlinnPhong`` -> ShadeOn with its ambient, diffuse, specular
  and shininess, one white headlight of intensity 1 (ambient colour white too: the CPU caster
  scales the ambient term by the light's ambient colour, black by default), two-sided lighting,
  no other lights.

How closely the two agree, scene by scene, is measured in ``benchmarks/`` (see its README,
"Agreement with the VTK peer").

What still differs, and why:

1. *Display stretch* (fixed-point, ``readback="screen"``): the mapper casts one ray per pixel
   centre over the box's screen footprint (plus 2 pixels), then draws that N-pixel ray image as a
   texture whose coordinates run from the first to the last texel *centre* across the whole quad,
   so the frame is the ray image magnified by ``N / (N - 1)`` about the footprint's middle: up to
   half a pixel of shift at its edges (a blob in a corner moves by ~0.2 px; the main loss on the
   thin shells). ``readback="ray_image"`` reads the mapper's ray image itself and has no shift.
2. *Sample placement*: the fixed-point caster steps every ray from where it leaves the near
   clipping plane, in steps of the sample distance, starting at the first step inside the box;
   each sample counts a full step and there is no partial first or last step. We sample the
   lattice ``t = kΔ`` from the eye plane and weight the end samples by their clipped length. For
   orthographic cameras the near plane is put at a multiple of Δ from the eye, so both take the
   same samples inside the volume (without that, MIP of the shells drops from 1.0 to 0.986); for
   perspective the lattices differ by ``near / cos θ``, and the GPU mapper starts at the box's
   front faces. Only the ends differ then: a homogeneous box differs by up to one step's opacity.
3. *Fixed-point arithmetic*: positions and trilinear weights are 15-bit fixed point; float scalars
   are mapped to a table of about 2¹⁵ entries over the data range; colours and opacities are
   15-bit. The opacity correction is the same ``1 - (1 - α)^(Δ / unit)`` as ours.
4. *Early termination*: the fixed-point caster stops a ray once its remaining transparency drops
   below 255/32767 (opacity > 0.992); we do not by default (visible only behind opaque matter).
5. *Shading* (the largest remaining difference): the fixed-point caster computes central-difference
   normals on the grid, quantizes their directions (spherical encoding) and interpolates the
   *shaded* intensities of the 8 cell corners (Gouraud-like), where we shade with the normalized,
   interpolated gradient per sample; the GPU mapper estimates normals in its shader. Both light
   ``c·(ka + kd·max(n·l, 0)) + ks·(n·h)^p`` with the normal flipped toward the viewer, i.e. our
   ``|n·l|``; ambient-only shading agrees to SSIM 0.998, so the gap is the normals' estimation
   (high-frequency Marschner-Lobb shows it most).
6. *Quantization of the frame*: ``readback="screen"`` reads the 8-bit framebuffer (±1/510);
   ``"ray_image"`` reads the 15-bit ray image.

The frame time (``stats.seconds``) is one ``Render()`` call after a warm-up render inside this
function (data upload, table and gradient building, shader compilation go to
``stats.precompute_seconds``); reading the image back is not timed.

Modules: :mod:`.render` (:func:`render_vtk`, its checks), :mod:`.pipeline` (the scene as VTK
objects: mapper, volume property, headlight, camera; the timed frames) and :mod:`.readback` (the
frame back as the toolkit's image and opacity).
"""
import os
import sys

if sys.platform.startswith("linux"):
    # off-screen rendering without a display server; must be set before VTK makes a window
    os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")

from .pipeline import BLEND_MODES  # noqa: E402
from .render import MAPPERS, READBACKS, available, check_supported, render_vtk  # noqa: E402

__all__ = ["render_vtk", "check_supported", "available", "MAPPERS", "READBACKS", "BLEND_MODES"]
