"""Volume files by ending: :func:`load` reads any supported format into a Volume, :func:`save`
writes one (see the package docstring for the formats)."""
from __future__ import annotations

import os
from pathlib import Path

from ..volume import Volume
from .checks import MAX_VOXELS, VolumeFileNotFoundError, _check_ending, _one_line
from .nifti import _read_nifti, _write_nifti
from .nrrd import _read_nrrd, _write_nrrd
from .orientation import _volume_from_affine, _volume_from_axes
from .vtk_headers import _check_vtk_header
from .vtk_images import _read_with_vtk, from_pyvista, to_pyvista

READ_FORMATS = (".vti", ".vtk", ".mha", ".mhd", ".nrrd", ".nhdr", ".nii", ".nii.gz")
WRITE_FORMATS = READ_FORMATS


def load(path, *, array: str | None = None, name: str | None = None, max_voxels: int = MAX_VOXELS) -> Volume:
    """Read a scalar volume file into a :class:`~toolkit.Volume`.

    Args:
        path: a ``.vti``, ``.vtk``, ``.nrrd``/``.nhdr``, ``.nii``/``.nii.gz`` or ``.mha``/``.mhd`` file.
        array: for VTK files with several point arrays, the one to load (default: the active
            scalars, else the first array that is not ``"labels"``).
        name: the volume's name (default: the stored name, else the file name without ending).
        max_voxels: refuse files whose header declares more voxels (default :data:`MAX_VOXELS`).
    Returns:
        A Volume with ``data (D, H, W)`` (float32; float64 files stay float64), the file's spacing
        and origin, and ``labels`` when a VTK file carries a ``"labels"`` array beside the values.
    Raises:
        ValueError (a :class:`VolumeFileNotFoundError` for a missing file), one line naming the path:
        missing file or a folder, unsupported ending, empty or truncated file, a header declaring
        more voxels than ``max_voxels`` or than the file holds, no scalar data, several components,
        NaN or inf samples.
    """
    p = Path(os.fspath(path)).expanduser()
    if p.is_dir():
        raise ValueError(f"{str(p)!r} is a folder, not a volume file")
    ending = _check_ending(p, READ_FORMATS, "load")
    if not p.is_file():
        raise VolumeFileNotFoundError(f"no such volume file: {str(p)!r}")
    if p.stat().st_size == 0:
        raise ValueError(f"{str(p)!r} is empty (0 bytes)")
    default_name = p.name[: -len(ending)] if p.name.lower().endswith(ending) else p.stem
    try:
        if ending in (".nrrd", ".nhdr"):
            data, spacing, origin, axes = _read_nrrd(p, max_voxels=max_voxels)
            vol = _volume_from_axes(data, spacing, origin, axes, str(p), name or default_name)
        elif ending in (".nii", ".nii.gz"):
            data, affine = _read_nifti(p, max_voxels=max_voxels)
            vol = _volume_from_affine(data, affine, str(p), name or default_name)
        else:
            _check_vtk_header(p, ending, max_voxels)
            vol = from_pyvista(_read_with_vtk(p), array=array, name=name, _source=str(p),
                               _default_name=default_name)
    except VolumeFileNotFoundError:
        raise
    except (ValueError, FileNotFoundError) as exc:
        raise ValueError(_one_line(exc, p)) from None
    except MemoryError:
        raise ValueError(f"cannot read {str(p)!r}: not enough memory for its data") from None
    except Exception as exc:  # a reader's own failure: say which file
        raise ValueError(f"cannot read {str(p)!r}: {type(exc).__name__}: {_one_line(exc)}") from exc
    return vol


def save(volume: Volume, path) -> Path:
    """Write ``volume`` to ``path``; the ending picks the format (see the module docstring).

    ``.vti``/``.vtk`` keep everything (data, spacing, origin, labels, name); the other formats keep
    data, spacing and origin. Parent folders are created. Returns the path written.
    """
    if not isinstance(volume, Volume):
        raise ValueError(f"volume must be a toolkit.Volume, got {type(volume).__name__}")
    p = Path(os.fspath(path)).expanduser()
    ending = _check_ending(p, WRITE_FORMATS, "save")
    p.parent.mkdir(parents=True, exist_ok=True)
    if ending in (".vti", ".vtk"):
        to_pyvista(volume).save(str(p))
    elif ending in (".mha", ".mhd"):
        from vtkmodules.vtkIOImage import vtkMetaImageWriter

        writer = vtkMetaImageWriter()
        writer.SetInputData(to_pyvista(volume, include_labels=False))
        writer.SetFileName(str(p))
        if ending == ".mhd":
            writer.SetRAWFileName(str(p.with_suffix(".raw")))
        writer.SetCompression(ending == ".mha")
        writer.Write()
    elif ending in (".nrrd", ".nhdr"):
        _write_nrrd(volume, p, ending)
    else:
        _write_nifti(volume, p)
    return p
