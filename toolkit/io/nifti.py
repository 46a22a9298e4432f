"""NIfTI-1 (``.nii``, ``.nii.gz``) through nibabel, else VTK's reader and writer."""
from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from ..volume import Volume
from .checks import MAX_VOXELS, _check_bytes, _check_voxels, _ending
from .vtk_images import _captured_output, _reader_error, to_pyvista

def _read_nifti(p: Path, *, max_voxels: int = MAX_VOXELS) -> tuple[np.ndarray, np.ndarray]:
    """``(data indexed [x, y, z], affine (4, 4))``."""
    try:
        import nibabel
    except ImportError:
        nibabel = None
    if nibabel is not None:
        quiet = logging.getLogger("nibabel")  # it logs a bad header's findings beside the error we raise
        level = quiet.level
        quiet.setLevel(logging.CRITICAL)
        try:
            img = nibabel.load(str(p))  # reads the header only
        finally:
            quiet.setLevel(level)
        count = _check_voxels(p, [int(n) for n in img.shape], max_voxels, "dim")
        if _ending(p) == ".nii":
            offset = int(img.header.get("vox_offset", 352))
            _check_bytes(p, p.stat().st_size - offset, count * img.get_data_dtype().itemsize, False)
        else:
            _check_bytes(p, p.stat().st_size, count * img.get_data_dtype().itemsize, True)
        data = np.asanyarray(img.dataobj)  # applies the header's scl_slope / scl_inter
        if data.dtype.kind not in "fiub":
            raise ValueError(f"{str(p)!r}: unsupported NIfTI data type {data.dtype}")
        return _squeeze_3d(data, p), np.asarray(img.affine, dtype=np.float64)
    # VTK's reader: image spacing = pixdim, origin 0; the q/s-form matrix maps (i*sx, j*sy, k*sz).
    from vtkmodules.vtkIOImage import vtkNIFTIImageReader
    from vtkmodules.util.numpy_support import vtk_to_numpy

    reader = vtkNIFTIImageReader()
    reader.SetFileName(str(p))
    with _captured_output() as captured:
        reader.Update()
    error = _reader_error("\n".join(captured))
    if error is not None:
        raise ValueError(f"cannot read {str(p)!r}: {error}")
    out = reader.GetOutput()
    dims = out.GetDimensions()
    scalars = out.GetPointData().GetScalars()
    if scalars is None:
        raise ValueError(f"{str(p)!r}: no image data")
    if scalars.GetNumberOfComponents() != 1:
        raise ValueError(f"{str(p)!r}: {scalars.GetNumberOfComponents()} components; only scalar "
                         f"volumes are supported")
    flat = vtk_to_numpy(scalars)
    data = flat.reshape(dims[2], dims[1], dims[0]).transpose(2, 1, 0)
    slope, inter = reader.GetRescaleSlope(), reader.GetRescaleIntercept()
    if slope not in (0.0, 1.0) or inter != 0.0:
        data = data.astype(np.float32) * np.float32(slope) + np.float32(inter)
    matrix = reader.GetSFormMatrix() or reader.GetQFormMatrix()
    m = np.eye(4)
    if matrix is not None:
        m = np.array([[matrix.GetElement(r, c) for c in range(4)] for r in range(4)])
    affine = m @ np.diag(list(out.GetSpacing()) + [1.0])
    return data, affine


def _squeeze_3d(data: np.ndarray, p: Path) -> np.ndarray:
    while data.ndim > 3 and data.shape[-1] == 1:
        data = data[..., 0]
    if data.ndim == 2:
        data = data[..., None]
    if data.ndim != 3:
        raise ValueError(f"{str(p)!r}: a {data.ndim}-D image of shape {data.shape}; only 3-D scalar "
                         f"volumes are supported")
    return data


def _write_nifti(volume: Volume, p: Path) -> None:
    data_xyz = volume.data.detach().cpu().numpy().transpose(2, 1, 0)
    affine = np.diag(list(volume.spacing) + [1.0])
    affine[:3, 3] = volume.origin
    try:
        import nibabel
    except ImportError:
        nibabel = None
    if nibabel is not None:
        img = nibabel.Nifti1Image(np.ascontiguousarray(data_xyz), affine)
        img.set_qform(affine, code=1)
        img.set_sform(affine, code=1)
        nibabel.save(img, str(p))
        return
    from vtkmodules.vtkCommonMath import vtkMatrix4x4
    from vtkmodules.vtkIOImage import vtkNIFTIImageWriter

    image = to_pyvista(volume.to(), include_labels=False)
    image.origin = (0.0, 0.0, 0.0)
    m = vtkMatrix4x4()
    for a in range(3):
        m.SetElement(a, 3, volume.origin[a])
    writer = vtkNIFTIImageWriter()
    writer.SetInputData(image)
    writer.SetQFormMatrix(m)
    writer.SetSFormMatrix(m)
    writer.SetFileName(str(p))
    writer.Write()
