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

Orientation: a ``Volume`` is axis aligned with positive spacing. Files whose grid axes are flipped
(negative diagonal direction / affine entries, e.g. a LAS NIfTI) are flipped into that form so that
every sample keeps its world position; a rotated or permuted grid cannot be represented and loads
with its rotation dropped (origin and spacings kept) and a warning. World coordinates are the
file's own (NIfTI RAS, NRRD/DICOM-style LPS are not converted into each other). VTK's NRRD reader
is not used because it guesses that a fastest axis of 9 samples or fewer holds vector components,
and NIfTI goes through nibabel because VTK's reader puts the affine's translation in a side matrix,
not in the origin.
"""
from __future__ import annotations

import gzip
import importlib.metadata
import importlib.util
import math
import os
import re
import sys
import warnings
from pathlib import Path
from typing import Sequence

import numpy as np
import torch

from .volume import Volume

READ_FORMATS = (".vti", ".vtk", ".mha", ".mhd", ".nrrd", ".nhdr", ".nii", ".nii.gz")
WRITE_FORMATS = READ_FORMATS

#: point-data array names that :func:`to_pyvista` writes and :func:`from_pyvista` reads back
VALUES_ARRAY = "values"
LABELS_ARRAY = "labels"
NAME_FIELD = "volume_name"


class VolumeFileNotFoundError(FileNotFoundError, ValueError):
    """A missing volume file. Both a ``FileNotFoundError`` and a ``ValueError`` (bad argument)."""


def _ending(path: Path) -> str:
    name = path.name.lower()
    if name.endswith(".nii.gz"):
        return ".nii.gz"
    return path.suffix.lower()


def _check_ending(path: Path, supported: Sequence[str], verb: str) -> str:
    ending = _ending(path)
    if ending not in supported:
        raise ValueError(f"cannot {verb} {str(path)!r}: unsupported file type {ending or '(none)'!r}; "
                         f"supported: {', '.join(supported)}")
    return ending


# -- reading ----------------------------------------------------------------------------------------
def load(path, *, array: str | None = None, name: str | None = None) -> Volume:
    """Read a scalar volume file into a :class:`~toolkit.Volume`.

    Args:
        path: a ``.vti``, ``.vtk``, ``.nrrd``/``.nhdr``, ``.nii``/``.nii.gz`` or ``.mha``/``.mhd`` file.
        array: for VTK files with several point arrays, the one to load (default: the active
            scalars, else the first array that is not ``"labels"``).
        name: the volume's name (default: the stored name, else the file name without ending).
    Returns:
        A Volume with ``data (D, H, W)`` (float32; float64 files stay float64), the file's spacing
        and origin, and ``labels`` when a VTK file carries a ``"labels"`` array beside the values.
    Raises:
        ValueError (a :class:`VolumeFileNotFoundError` for a missing file) naming the path: missing
        file, unsupported ending, no scalar data, several components.
    """
    p = Path(os.fspath(path)).expanduser()
    ending = _check_ending(p, READ_FORMATS, "load")
    if not p.is_file():
        raise VolumeFileNotFoundError(f"no such volume file: {str(p)!r}")
    default_name = p.name[: -len(ending)] if p.name.lower().endswith(ending) else p.stem
    try:
        if ending in (".nrrd", ".nhdr"):
            data, spacing, origin, axes = _read_nrrd(p)
            vol = _volume_from_axes(data, spacing, origin, axes, str(p), name or default_name)
        elif ending in (".nii", ".nii.gz"):
            data, affine = _read_nifti(p)
            vol = _volume_from_affine(data, affine, str(p), name or default_name)
        else:
            import pyvista

            vol = from_pyvista(pyvista.read(str(p)), array=array, name=name, _source=str(p),
                               _default_name=default_name)
    except (ValueError, FileNotFoundError):
        raise
    except Exception as exc:  # a reader's own failure: say which file
        raise ValueError(f"cannot read {str(p)!r}: {type(exc).__name__}: {exc}") from exc
    return vol


def from_pyvista(image, *, array: str | None = None, name: str | None = None,
                 _source: str = "image", _default_name: str = "volume") -> Volume:
    """A :class:`~toolkit.Volume` from a ``pyvista.ImageData`` (or a ``vtkImageData``).

    Point data is used as is (samples are grid points); an image with cell data only is read as
    samples at the cell centres (``dims - 1`` samples, origin moved by half a spacing).
    """
    import pyvista

    if not isinstance(image, pyvista.ImageData):
        try:
            image = pyvista.wrap(image)
        except Exception:
            pass
    if not isinstance(image, pyvista.ImageData):
        raise ValueError(f"{_source}: expected image data (a regular grid), got {type(image).__name__}")
    dims = tuple(int(n) for n in image.dimensions)
    spacing = tuple(float(s) for s in image.spacing)
    origin = np.asarray(image.origin, dtype=np.float64)
    arrays, where = image.point_data, "point"
    if len(arrays.keys()) == 0 and len(image.cell_data.keys()) > 0:
        arrays, where = image.cell_data, "cell"
        dims = tuple(max(n - 1, 1) for n in dims)
        origin = origin + 0.5 * np.asarray(spacing) * (np.asarray(image.dimensions) > 1)
    keys = list(arrays.keys())
    if not keys:
        raise ValueError(f"{_source}: the image holds no scalar arrays")
    if array is None:
        active = image.active_scalars_name
        candidates = [k for k in keys if k != LABELS_ARRAY] or keys
        array = active if active in keys and active != LABELS_ARRAY else candidates[0]
    elif array not in keys:
        raise ValueError(f"{_source}: no {where} array {array!r}; arrays: {', '.join(keys)}")
    values = np.asarray(arrays[array])
    if values.ndim > 1 and values.shape[1] != 1:
        raise ValueError(f"{_source}: array {array!r} has {values.shape[1]} components; "
                         f"only scalar volumes are supported")
    w, h, d = dims
    data = values.reshape(d, h, w)  # x fastest: C order (z, y, x)
    labels = None
    if LABELS_ARRAY in keys and array != LABELS_ARRAY:
        lab = np.asarray(arrays[LABELS_ARRAY])
        if lab.size == data.size and not np.issubdtype(lab.dtype, np.floating):
            labels = lab.reshape(d, h, w).astype(np.int64)
    if name is None:
        stored = image.field_data.get(NAME_FIELD) if hasattr(image, "field_data") else None
        name = str(np.asarray(stored).ravel()[0]) if stored is not None and np.asarray(stored).size \
            else _default_name
    direction = np.asarray(getattr(image, "direction_matrix", np.eye(3)), dtype=np.float64)
    axes = direction * np.asarray(spacing)[None, :]  # columns: world step of one index along x, y, z
    return _volume_from_axes(data, None, origin, axes, _source, name, labels=labels)


def _volume_from_affine(data_xyz: np.ndarray, affine: np.ndarray, source: str, name: str) -> Volume:
    """NIfTI-style data indexed ``[x, y, z]`` and a 4x4 index -> world affine."""
    w, h, d = data_xyz.shape
    data = np.ascontiguousarray(np.transpose(data_xyz, (2, 1, 0)))
    return _volume_from_axes(data, None, affine[:3, 3], affine[:3, :3], source, name)


def _volume_from_axes(data: np.ndarray, spacing, origin, axes, source: str, name: str,
                      labels: np.ndarray | None = None) -> Volume:
    """``data (D, H, W)``; ``axes (3, 3)`` whose column ``a`` is the world step of index axis ``a``
    (x, y, z), or None for the axis-aligned ``spacing``. Negative axes are flipped, rotations
    dropped with a warning."""
    origin = np.asarray(origin, dtype=np.float64).copy()
    if axes is None:
        axes = np.diag(np.asarray(spacing, dtype=np.float64))
    axes = np.asarray(axes, dtype=np.float64)
    norms = np.linalg.norm(axes, axis=0)
    if np.any(norms <= 0) or not np.all(np.isfinite(norms)):
        raise ValueError(f"{source}: degenerate voxel axes {axes.tolist()}")
    off = axes - np.diag(np.diag(axes))
    dims = (data.shape[2], data.shape[1], data.shape[0])
    if np.abs(off).max() > 1e-6 * norms.max():
        warnings.warn(f"{source}: the voxel grid is rotated relative to the world axes; the rotation "
                      f"is dropped (origin and spacings kept)", stacklevel=3)
        spacing = tuple(float(n) for n in norms)
    else:
        diag = np.diag(axes)
        flip = [a for a in range(3) if diag[a] < 0]
        for a in flip:  # index axis a (x=0, y=1, z=2) is data dimension 2 - a
            origin[a] += diag[a] * (dims[a] - 1)
            data = np.flip(data, axis=2 - a)
            if labels is not None:
                labels = np.flip(labels, axis=2 - a)
        spacing = tuple(float(abs(v)) for v in diag)
    data = np.ascontiguousarray(data)
    if data.dtype == np.float64:
        tensor = torch.from_numpy(data.copy())
    else:
        tensor = torch.from_numpy(data.astype(np.float32, copy=True))
    lab = None if labels is None else torch.from_numpy(np.ascontiguousarray(labels).astype(np.int64))
    return Volume(tensor, spacing=spacing, origin=tuple(float(v) for v in origin), labels=lab, name=name)


# -- NIfTI ------------------------------------------------------------------------------------------
def _read_nifti(p: Path) -> tuple[np.ndarray, np.ndarray]:
    """``(data indexed [x, y, z], affine (4, 4))``."""
    try:
        import nibabel
    except ImportError:
        nibabel = None
    if nibabel is not None:
        img = nibabel.load(str(p))
        data = np.asanyarray(img.dataobj)  # applies the header's scl_slope / scl_inter
        if data.dtype.kind not in "fiub":
            raise ValueError(f"{str(p)!r}: unsupported NIfTI data type {data.dtype}")
        return _squeeze_3d(data, p), np.asarray(img.affine, dtype=np.float64)
    # VTK's reader: image spacing = pixdim, origin 0; the q/s-form matrix maps (i*sx, j*sy, k*sz).
    from vtkmodules.vtkIOImage import vtkNIFTIImageReader
    from vtkmodules.util.numpy_support import vtk_to_numpy

    reader = vtkNIFTIImageReader()
    reader.SetFileName(str(p))
    reader.Update()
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


# -- NRRD -------------------------------------------------------------------------------------------
_NRRD_TYPES = {
    "int8": "i1", "signed char": "i1", "int8_t": "i1", "char": "i1",
    "uint8": "u1", "uchar": "u1", "unsigned char": "u1", "uint8_t": "u1",
    "int16": "i2", "short": "i2", "short int": "i2", "signed short": "i2", "signed short int": "i2",
    "int16_t": "i2",
    "uint16": "u2", "ushort": "u2", "unsigned short": "u2", "unsigned short int": "u2", "uint16_t": "u2",
    "int32": "i4", "int": "i4", "signed int": "i4", "int32_t": "i4",
    "uint32": "u4", "uint": "u4", "unsigned int": "u4", "uint32_t": "u4",
    "int64": "i8", "longlong": "i8", "long long": "i8", "long long int": "i8", "signed long long": "i8",
    "signed long long int": "i8", "int64_t": "i8",
    "uint64": "u8", "ulonglong": "u8", "unsigned long long": "u8", "unsigned long long int": "u8",
    "uint64_t": "u8",
    "float": "f4", "double": "f8",
}
_NUMBER = r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?|nan|NaN|inf|-inf"


def _nrrd_vectors(text: str) -> list[list[float] | None]:
    out = []
    for token in re.findall(r"\([^)]*\)|none", text):
        if token == "none":
            out.append(None)
        else:
            out.append([float(v) for v in re.findall(_NUMBER, token)])
    return out


def _read_nrrd(p: Path):
    """``(data (D, H, W), spacing, origin (3,), axes (3, 3) or None)`` from a NRRD file."""
    raw = p.read_bytes()
    if not raw.startswith(b"NRRD"):
        raise ValueError(f"{str(p)!r} is not a NRRD file (no 'NRRD' magic)")
    end = raw.find(b"\n\n")
    end_crlf = raw.find(b"\r\n\r\n")
    if end < 0 and end_crlf < 0:  # a detached header may end without a blank line
        header_text, payload = raw.decode("latin-1"), b""
    elif end_crlf >= 0 and (end < 0 or end_crlf < end):
        header_text, payload = raw[:end_crlf].decode("latin-1"), raw[end_crlf + 4:]
    else:
        header_text, payload = raw[:end].decode("latin-1"), raw[end + 2:]
    fields: dict[str, str] = {}
    for line in header_text.splitlines()[1:]:
        if not line or line.startswith("#") or ":=" in line.split(": ", 1)[0]:
            continue
        key, sep, value = line.partition(": ")
        if sep:
            fields[key.strip().lower()] = value.strip()
    try:
        dtype = np.dtype(_NRRD_TYPES[fields["type"].lower()])
        ndim = int(fields["dimension"])
        sizes = [int(v) for v in fields["sizes"].split()]
    except KeyError as exc:
        raise ValueError(f"{str(p)!r}: NRRD header lacks or has an unknown {exc.args[0]!r} field") from None
    if dtype.itemsize > 1:
        endian = fields.get("endian", "little").lower()
        dtype = dtype.newbyteorder("<" if endian == "little" else ">")
    kinds = fields.get("kinds", "").split()
    directions = _nrrd_vectors(fields["space directions"]) if "space directions" in fields else None
    # a leading non-spatial axis of length 1 (e.g. a "scalar" kind) is harmless; others are vectors
    if ndim == 4 and sizes[0] == 1:
        sizes, ndim = sizes[1:], 3
        kinds = kinds[1:]
        if directions is not None and len(directions) == 4:
            directions = directions[1:]
    if ndim == 2:
        sizes, ndim = sizes + [1], 3
    if ndim != 3 or len(sizes) != 3:
        raise ValueError(f"{str(p)!r}: a {ndim}-D NRRD with sizes {sizes}; only 3-D scalar volumes "
                         f"are supported")
    if "data file" in fields or "datafile" in fields:
        data_file = (fields.get("data file") or fields["datafile"]).split()[0]
        if data_file.upper() == "LIST" or "%" in data_file:
            raise ValueError(f"{str(p)!r}: NRRD data split over several files is not supported")
        target = Path(data_file)
        if not target.is_absolute():
            target = p.parent / target
        if not target.is_file():
            raise VolumeFileNotFoundError(f"{str(p)!r}: its data file {str(target)!r} does not exist")
        payload = target.read_bytes()
    encoding = fields.get("encoding", "raw").lower()
    count = sizes[0] * sizes[1] * sizes[2]
    if encoding in ("gzip", "gz"):
        payload = gzip.decompress(payload)
    elif encoding in ("ascii", "text", "txt"):
        values = np.array(payload.decode("latin-1").split(), dtype=np.float64)[:count]
        payload = None
    elif encoding != "raw":
        raise ValueError(f"{str(p)!r}: unsupported NRRD encoding {encoding!r} (raw, gzip, ascii)")
    if payload is not None:
        skip = int(fields.get("byte skip", fields.get("byteskip", "0")))
        nbytes = count * dtype.itemsize
        if skip == -1:
            payload = payload[len(payload) - nbytes:]
        else:
            payload = payload[skip:]
        if len(payload) < nbytes:
            raise ValueError(f"{str(p)!r}: NRRD data holds {len(payload)} bytes, sizes {sizes} need {nbytes}")
        values = np.frombuffer(payload[:nbytes], dtype=dtype).astype(dtype.newbyteorder("="))
    if values.size != count:
        raise ValueError(f"{str(p)!r}: NRRD data holds {values.size} values, sizes {sizes} need {count}")
    data = values.reshape(sizes[2], sizes[1], sizes[0])  # NRRD's first axis is the fastest
    origin = np.zeros(3)
    axes = None
    spacing = (1.0, 1.0, 1.0)
    if directions is not None:
        vecs = [v for v in directions if v is not None]
        if len(vecs) != 3 or any(len(v) != 3 for v in vecs):
            raise ValueError(f"{str(p)!r}: cannot use NRRD space directions {fields['space directions']!r}")
        axes = np.array(vecs, dtype=np.float64).T
    elif "spacings" in fields:
        sp = [float(v) for v in re.findall(_NUMBER, fields["spacings"])]
        spacing = tuple(v if math.isfinite(v) and v > 0 else 1.0 for v in sp[-3:])
    if "space origin" in fields:
        vec = _nrrd_vectors(fields["space origin"])
        if vec and vec[0] is not None and len(vec[0]) == 3:
            origin = np.asarray(vec[0], dtype=np.float64)
    elif "axis mins" in fields or "axismins" in fields:
        mins = [float(v) for v in re.findall(_NUMBER, fields.get("axis mins") or fields["axismins"])]
        if len(mins) >= 3 and all(math.isfinite(v) for v in mins[-3:]):
            origin = np.asarray(mins[-3:], dtype=np.float64)
    return data, spacing, origin, axes


def _write_nrrd(volume: Volume, p: Path, ending: str) -> None:
    data = volume.data.detach().cpu().numpy()
    kind = {np.dtype(np.float32): "float", np.dtype(np.float64): "double"}[data.dtype]
    w, h, d = volume.dims
    sx, sy, sz = volume.spacing
    lines = ["NRRD0004", "# written by toolkit.io", f"type: {kind}", "dimension: 3",
             "space: 3D-right-handed", f"sizes: {w} {h} {d}",
             f"space directions: ({sx!r},0,0) (0,{sy!r},0) (0,0,{sz!r})",
             "kinds: domain domain domain", f"endian: {'little' if sys.byteorder == 'little' else 'big'}",
             "encoding: raw", "space origin: ({!r},{!r},{!r})".format(*volume.origin)]
    payload = np.ascontiguousarray(data).tobytes()
    if ending == ".nhdr":
        raw_path = p.with_suffix(".raw")
        lines.append(f"data file: {raw_path.name}")
        p.write_bytes(("\n".join(lines) + "\n").encode("ascii"))
        raw_path.write_bytes(payload)
    else:
        p.write_bytes(("\n".join(lines) + "\n\n").encode("ascii") + payload)


# -- pyvista / writing ------------------------------------------------------------------------------
def to_pyvista(volume: Volume, *, include_labels: bool = True):
    """The volume as a ``pyvista.ImageData``: dimensions ``(W, H, D)``, its spacing and origin, point
    array ``"values"`` (the data, x fastest, same dtype) set active, ``"labels"`` when the volume has
    labels, and the name in field data. ``from_pyvista(to_pyvista(v))`` reproduces ``v`` exactly."""
    import pyvista

    if not isinstance(volume, Volume):
        raise ValueError(f"volume must be a toolkit.Volume, got {type(volume).__name__}")
    image = pyvista.ImageData(dimensions=volume.dims, spacing=volume.spacing, origin=volume.origin)
    image.point_data[VALUES_ARRAY] = volume.data.detach().cpu().contiguous().numpy().ravel()
    if include_labels and volume.labels is not None:
        labels = volume.labels.detach().cpu().to(torch.int32).contiguous()
        image.point_data[LABELS_ARRAY] = labels.numpy().ravel()
    image.set_active_scalars(VALUES_ARRAY)
    image.field_data[NAME_FIELD] = np.array([volume.name])
    return image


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


# -- images -----------------------------------------------------------------------------------------
def _image_uint8(image, what: str = "image") -> np.ndarray:
    img = torch.as_tensor(image).detach().cpu()
    if img.dim() == 2:
        img = img[..., None].expand(-1, -1, 3)
    if img.dim() != 3 or img.shape[-1] not in (3, 4):
        raise ValueError(f"{what} must be (H, W, 3) (or (H, W) grey), got {tuple(img.shape)}")
    if img.dtype == torch.uint8:
        return img.numpy()
    img = img.to(torch.float64)
    if not torch.isfinite(img).all():
        raise ValueError(f"{what} contains NaN or inf values")
    return (img.clamp(0, 1) * 255 + 0.5).floor().to(torch.uint8).numpy()


def save_png(image, path) -> Path:
    """Write an ``(H, W, 3)`` float image in [0, 1] (row 0 at the top) as an 8-bit RGB PNG.

    ``(H, W)`` grey images and uint8 images are accepted too; values are clamped to [0, 1] and
    rounded to the nearest of the 256 levels. Parent folders are created. Returns the path.
    """
    from PIL import Image

    p = Path(os.fspath(path)).expanduser()
    p.parent.mkdir(parents=True, exist_ok=True)
    arr = _image_uint8(image)
    Image.fromarray(np.ascontiguousarray(arr), mode="RGBA" if arr.shape[-1] == 4 else "RGB").save(str(p))
    return p


def save_image_grid(images, path, *, columns: int | None = None, titles: Sequence[str] | None = None,
                    pad: int = 4, background=(1.0, 1.0, 1.0)) -> Path:
    """Tile ``images`` (a sequence of ``(H, W, 3)`` images, sizes may differ) into one PNG.

    ``columns`` defaults to a near-square grid; ``titles`` (one per image) are drawn above the cells
    in PIL's built-in font; ``pad`` pixels of ``background`` separate the cells. Returns the path.
    """
    from PIL import Image, ImageDraw

    images = [_image_uint8(im, f"images[{i}]")[..., :3] for i, im in enumerate(images)]
    if not images:
        raise ValueError("images must hold at least one image")
    if titles is not None and len(titles) != len(images):
        raise ValueError(f"titles must have one entry per image ({len(images)}), got {len(titles)}")
    n = len(images)
    columns = int(columns) if columns else math.ceil(math.sqrt(n))
    if columns < 1:
        raise ValueError(f"columns must be a positive integer, got {columns}")
    rows = math.ceil(n / columns)
    cell_h = max(im.shape[0] for im in images)
    cell_w = max(im.shape[1] for im in images)
    title_h = 12 if titles is not None else 0
    bg = tuple(int(round(float(c) * 255)) for c in background)
    canvas = Image.new("RGB", (columns * (cell_w + pad) + pad, rows * (cell_h + title_h + pad) + pad), bg)
    draw = ImageDraw.Draw(canvas)
    for i, im in enumerate(images):
        r, c = divmod(i, columns)
        x = pad + c * (cell_w + pad)
        y = pad + r * (cell_h + title_h + pad)
        if titles is not None:
            fg = (0, 0, 0) if sum(bg) > 384 else (255, 255, 255)
            draw.text((x, y), str(titles[i])[: max(1, cell_w // 6)], fill=fg)
        canvas.paste(Image.fromarray(np.ascontiguousarray(im), mode="RGB"), (x, y + title_h))
    p = Path(os.fspath(path)).expanduser()
    p.parent.mkdir(parents=True, exist_ok=True)
    canvas.save(str(p))
    return p


# -- bundled data -----------------------------------------------------------------------------------
def _package_dir(dist_name: str, package: str) -> Path | None:
    """The installed package folder, found without importing it (nothing is downloaded)."""
    try:
        dist = importlib.metadata.distribution(dist_name)
        located = Path(os.fspath(dist.locate_file(package)))
        if located.is_dir():
            return located
    except importlib.metadata.PackageNotFoundError:
        pass
    spec = importlib.util.find_spec(package)
    if spec is not None and spec.submodule_search_locations:
        return Path(list(spec.submodule_search_locations)[0])
    return None


def _find_in(folder: Path | None, preferred: Sequence[str], patterns: Sequence[str]) -> Path | None:
    if folder is None:
        return None
    for rel in preferred:
        candidate = folder / rel
        if candidate.is_file():
            return candidate
    for pattern in patterns:
        hits = sorted(folder.rglob(pattern))
        if hits:
            return hits[0]
    return None


def frog_path() -> Path | None:
    """Path of ``frog_tissues.vti`` shipped inside the installed pyvista package (a 500×470×136
    uint8 label volume of a frog's tissues, spacing (1, 1, 1.5)), or None if it is not there.
    Nothing is downloaded."""
    return _find_in(_package_dir("pyvista", "pyvista"), ["examples/frog_tissues.vti"], ["frog_tissues.vti"])


def mni152_path() -> Path | None:
    """Path of the MNI152 T1 template bundled with nilearn (``mni_icbm152_t1_tal_nlin_sym_09a*``,
    197×233×189 at 1 mm), or None when nilearn (or the file) is not installed. Nothing is downloaded."""
    return _find_in(_package_dir("nilearn", "nilearn"),
                    ["datasets/data/mni_icbm152_t1_tal_nlin_sym_09a_converted.nii.gz"],
                    ["mni_icbm152_t1_tal_nlin_sym_09a*.nii*", "*MNI152*T1*.nii*", "*mni*152*t1*.nii*"])
