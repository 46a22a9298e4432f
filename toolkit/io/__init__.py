"""Volumes from and to files and pyvista; images to PNG; the bundled sample data sets.

Axis order is the one thing to get right here. VTK image data stores its point scalars with x
varying fastest, then y, then z, and our ``Volume.data`` is ``(D, H, W)`` indexed ``[z, y, x]`` in C
order, so the flat VTK array *is* ``data.ravel()``: ``data = flat.reshape(dims[2], dims[1], dims[0])``
for VTK ``dimensions = (W, H, D)``, and sample ``[i, j, k]`` sits at ``origin + (k*sx, j*sy, i*sz)``
in both. Example: a ``(3, 4, 5)`` volume has VTK dimensions ``(5, 4, 3)``, and ``data[2, 1, 0]`` is
VTK point id ``0 + 1*5 + 2*5*4 = 45``.

Formats (by file name ending, case-insensitive):

- ``.vti``, ``.vtk``: VTK XML / legacy image data through pyvista; :func:`save` keeps the labels
  and the name too.
- ``.mha``, ``.mhd``: MetaImage through VTK's reader and writer.
- ``.nrrd``, ``.nhdr``: NRRD (raw, gzip or ascii encoding; detached headers) with our own parser;
  :func:`save` writes raw data (``.nhdr``: the header plus a ``.raw`` file beside it).
- ``.nii``, ``.nii.gz``: NIfTI-1 through nibabel, else VTK's reader and writer.

Before any reader allocates, the header is checked against the file: the voxel count must stay
within :data:`MAX_VOXELS` (``load(..., max_voxels=...)`` raises it) and the file must hold the bytes
its header promises (uncompressed data) or could plausibly expand to them (compressed data), so a
crafted or truncated file is refused by name instead of aborting the process or loading garbage.
VTK's and MetaIO's own console output is captured while they read; what they report becomes part of
the one-line error.

Orientation: a ``Volume`` is axis aligned with positive spacing. Files whose grid axes are flipped
(negative diagonal direction / affine entries, e.g. a LAS NIfTI) are flipped into that form so that
every sample keeps its world position; a rotated or permuted grid cannot be represented and loads
with its rotation dropped (origin and spacings kept) and a warning. World coordinates are the
file's own (NIfTI RAS, NRRD/DICOM-style LPS are not converted into each other). VTK's NRRD reader
is not used because it guesses that a fastest axis of 9 samples or fewer holds vector components,
and NIfTI goes through nibabel because VTK's reader puts the affine's translation in a side matrix,
not in the origin.

Modules: :mod:`.files` (:func:`load` and :func:`save`, by file ending), :mod:`.checks` (the voxel cap
and the byte counts every reader checks first), :mod:`.vtk_headers` (those checks for VTK and
MetaImage headers), :mod:`.vtk_images` (pyvista conversion, VTK's readers run quietly),
:mod:`.orientation` (a file's grid axes to an axis-aligned Volume), :mod:`.nrrd`, :mod:`.nifti`,
:mod:`.images` (PNG output) and :mod:`.bundled` (sample data shipped with installed packages).
"""
from .bundled import frog_path, mni152_path
from .checks import MAX_VOXELS, VolumeFileNotFoundError
from .files import READ_FORMATS, WRITE_FORMATS, load, save
from .images import save_image_grid, save_png
from .vtk_images import LABELS_ARRAY, NAME_FIELD, VALUES_ARRAY, from_pyvista, to_pyvista

__all__ = ["load", "save", "to_pyvista", "from_pyvista", "save_png", "save_image_grid", "frog_path",
           "mni152_path", "READ_FORMATS", "WRITE_FORMATS", "MAX_VOXELS", "VolumeFileNotFoundError",
           "VALUES_ARRAY", "LABELS_ARRAY", "NAME_FIELD"]
