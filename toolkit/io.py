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
"""
from __future__ import annotations

import contextlib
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

#: the most voxels a file may declare (2³⁰, e.g. 1024³: 4 GiB as float32); ``load(max_voxels=...)``
MAX_VOXELS = 1 << 30
#: the largest expansion zlib can reach (about 1032:1); a compressed payload promising more is a lie
_MAX_ZLIB_RATIO = 1100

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


def _one_line(exc, p: Path | None = None) -> str:
    """``exc``'s message on one line, prefixed by the file unless it already names it."""
    text = " ".join(str(exc).split())
    if p is not None and str(p) not in text and p.name not in text:
        text = f"{str(p)!r}: {text}"
    return text


# -- VTK readers: quiet, and guarded by our own header checks ---------------------------------------
_ANSI = re.compile(r"\x1b\[[0-9;]*m")


@contextlib.contextmanager
def _captured_output():
    """Capture what C++ code writes to the process's stdout/stderr (VTK's logger, MetaIO's
    messages) and what pyvista echoes through Python logging and warnings while a reader runs.
    Yields a list that holds the captured text once the block ends."""
    import logging
    import tempfile

    captured: list[str] = []
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):
            stream.flush()
    saved = [os.dup(1), os.dup(2)]
    previous = logging.root.manager.disable
    with tempfile.TemporaryFile() as tmp:
        os.dup2(tmp.fileno(), 1)
        os.dup2(tmp.fileno(), 2)
        logging.disable(logging.CRITICAL)
        try:
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always")
                yield captured
        finally:
            for stream in (sys.stdout, sys.stderr):
                with contextlib.suppress(Exception):
                    stream.flush()
            os.dup2(saved[0], 1)
            os.dup2(saved[1], 2)
            for fd in saved:
                os.close(fd)
            logging.disable(previous)
            tmp.seek(0)
            captured.append(tmp.read().decode("utf-8", "replace"))
            captured.extend(str(w.message) for w in caught)


def _reader_error(text: str) -> str | None:
    """The first error a VTK / MetaIO reader reported in its captured output, or None."""
    for line in _ANSI.sub("", text).splitlines():
        line = line.strip()
        if "ERR|" in line:
            return line.split("ERR|", 1)[1].split("): ", 1)[-1].strip()
        low = line.lower()
        if line and ("error" in low or "cannot" in low or "failed" in low or "not read" in low):
            return line
    return None


def _read_with_vtk(p: Path):
    """``pyvista.read(p)`` with the readers' console output captured; a reported error raises."""
    import pyvista

    with _captured_output() as out:
        try:
            image = pyvista.read(str(p))
        except Exception as exc:
            image, failure = None, exc
        else:
            failure = None
    error = _reader_error("\n".join(out))
    if failure is not None or error is not None:
        reason = error or f"{type(failure).__name__}: {failure}"
        raise ValueError(f"cannot read {str(p)!r}: {reason}")
    return image


_VTK_TYPES = {"bit": 1, "unsigned_char": 1, "char": 1, "signed_char": 1, "short": 2, "unsigned_short": 2,
              "int": 4, "unsigned_int": 4, "long": 8, "unsigned_long": 8, "vtktypeint64": 8,
              "vtktypeuint64": 8, "float": 4, "double": 8}
_XML_TYPES = {"Int8": 1, "UInt8": 1, "Int16": 2, "UInt16": 2, "Int32": 4, "UInt32": 4, "Int64": 8,
              "UInt64": 8, "Float32": 4, "Float64": 8}
_MET_TYPES = {"MET_CHAR": 1, "MET_UCHAR": 1, "MET_SHORT": 2, "MET_USHORT": 2, "MET_INT": 4, "MET_UINT": 4,
              "MET_LONG": 4, "MET_ULONG": 4, "MET_LONG_LONG": 8, "MET_ULONG_LONG": 8, "MET_FLOAT": 4,
              "MET_DOUBLE": 8}


def _check_voxels(p: Path, dims: Sequence[int], max_voxels: int, field: str) -> int:
    """The voxel count of ``dims`` (from header ``field``), or a ValueError when it is not positive
    or exceeds ``max_voxels``."""
    if any(n < 1 for n in dims):
        raise ValueError(f"{str(p)!r}: header field {field} = {' '.join(map(str, dims))} has a size below 1")
    count = math.prod(dims)
    if count > max_voxels:
        raise ValueError(f"{str(p)!r}: header field {field} = {' '.join(map(str, dims))} declares {count:.3g} "
                         f"voxels, more than max_voxels = {max_voxels:.3g} (raise it with "
                         f"toolkit.io.load(path, max_voxels=...))")
    return count


def _check_bytes(p: Path, have: int, need: int, compressed: bool, what: str = "data") -> None:
    """Refuse a file holding fewer bytes than its header promises (truncated), or a compressed
    payload that could not expand to the promised size."""
    if compressed:
        if need > have * _MAX_ZLIB_RATIO:
            raise ValueError(f"{str(p)!r}: {have} compressed bytes of {what} cannot hold the {need} bytes its "
                             f"header declares")
    elif have < need:
        raise ValueError(f"{str(p)!r} is truncated: its header declares {need} bytes of {what}, the file holds {have}")


def _int_fields(p: Path, text: str, field: str, count: int | None = None) -> list[int]:
    try:
        values = [int(v) for v in text.split()]
    except ValueError:
        raise ValueError(f"{str(p)!r}: header field {field} must hold integers, got {text.strip()!r}") from None
    if count is not None and len(values) < count:
        raise ValueError(f"{str(p)!r}: header field {field} needs {count} integers, got {text.strip()!r}")
    return values


def _check_vtk_header(p: Path, ending: str, max_voxels: int) -> None:
    """Check a VTK or MetaImage header against ``max_voxels`` and the file's size before VTK reads it."""
    if ending in (".mha", ".mhd"):
        _check_metaimage(p, max_voxels)
    elif ending == ".vti":
        _check_vti(p, max_voxels)
    else:
        _check_legacy_vtk(p, max_voxels)


def _check_metaimage(p: Path, max_voxels: int) -> None:
    size = p.stat().st_size
    with p.open("rb") as f:
        head = f.read(1 << 16)
    fields: dict[str, str] = {}
    header_end = None
    pos = 0
    for raw_line in head.splitlines(keepends=True):
        pos += len(raw_line)
        line = raw_line.decode("latin-1").strip()
        key, sep, value = line.partition("=")
        if not sep:
            if line:
                break
            continue
        fields[key.strip().lower()] = value.strip()
        if key.strip().lower() == "elementdatafile":
            header_end = pos
            break
    if "ndims" not in fields or "dimsize" not in fields:
        raise ValueError(f"{str(p)!r} is not a MetaImage file (its header lacks NDims or DimSize)")
    ndims = _int_fields(p, fields["ndims"], "NDims", 1)[0]
    dims = _int_fields(p, fields["dimsize"], "DimSize", ndims)[:ndims]
    count = _check_voxels(p, dims, max_voxels, "DimSize")
    etype = fields.get("elementtype", "").upper()
    if etype not in _MET_TYPES:
        raise ValueError(f"{str(p)!r}: header field ElementType {etype or '(missing)'!r} is not one of "
                         f"{', '.join(_MET_TYPES)}")
    channels = _int_fields(p, fields.get("elementnumberofchannels", "1"), "ElementNumberOfChannels", 1)[0]
    need = count * max(channels, 1) * _MET_TYPES[etype]
    compressed = fields.get("compresseddata", "false").lower() == "true"
    target = fields.get("elementdatafile")
    if target is None:
        raise ValueError(f"{str(p)!r}: MetaImage header lacks ElementDataFile")
    if target.upper() == "LOCAL":
        have = size - (header_end or 0)
    elif target.upper().startswith("LIST") or "%" in target:
        return  # data split over several files: VTK checks those
    else:
        data_path = Path(target) if Path(target).is_absolute() else p.parent / target
        if not data_path.is_file():
            raise VolumeFileNotFoundError(f"{str(p)!r}: its data file {str(data_path)!r} does not exist")
        have = data_path.stat().st_size
    if compressed and "compresseddatasize" in fields:
        declared = _int_fields(p, fields["compresseddatasize"], "CompressedDataSize", 1)[0]
        _check_bytes(p, have, declared, False, "compressed data")
    _check_bytes(p, have, need, compressed)


def _check_vti(p: Path, max_voxels: int) -> None:
    size = p.stat().st_size
    with p.open("rb") as f:
        head = f.read(1 << 16).decode("latin-1")
        f.seek(max(size - 256, 0))
        tail = f.read().decode("latin-1")
    if "<VTKFile" not in head:
        raise ValueError(f"{str(p)!r} is not a VTK XML file (no <VTKFile> element)")
    m = re.search(r"<ImageData[^>]*WholeExtent=\"([^\"]*)\"", head)
    if m is None:
        raise ValueError(f"{str(p)!r}: no <ImageData WholeExtent=...> (not a VTK image data file)")
    ext = _int_fields(p, m.group(1), "WholeExtent", 6)
    dims = [ext[2 * a + 1] - ext[2 * a] + 1 for a in range(3)]
    count = _check_voxels(p, dims, max_voxels, "WholeExtent")
    if "</VTKFile>" not in tail:
        raise ValueError(f"{str(p)!r} is truncated: it ends before </VTKFile> ({size} bytes)")
    t = re.search(r"<DataArray[^>]*type=\"(\w+)\"", head)
    item = _XML_TYPES.get(t.group(1), 1) if t else 1
    compressed = "compressor=" in head[:1024]
    # base64 holds 3 bytes in 4 characters, ascii at least 2 characters a value
    _check_bytes(p, size, count * (1 if compressed else min(2, item * 3 // 4 or 1)), compressed)


def _check_legacy_vtk(p: Path, max_voxels: int) -> None:
    size = p.stat().st_size
    with p.open("rb") as f:
        head_bytes = f.read(1 << 16)
    if not head_bytes.startswith(b"# vtk DataFile"):
        raise ValueError(f"{str(p)!r} is not a legacy VTK file (no '# vtk DataFile' line)")
    head = head_bytes.decode("latin-1")
    m = re.search(r"^DIMENSIONS[ \t]+([^\r\n]*)", head, re.M)
    if m is None:
        return  # not image data: from_pyvista names what it is
    dims = _int_fields(p, m.group(1), "DIMENSIONS", 3)[:3]
    count = _check_voxels(p, dims, max_voxels, "DIMENSIONS")
    binary = re.search(r"^BINARY\s*$", head, re.M) is not None
    block = re.search(r"^(POINT_DATA|CELL_DATA)[ \t]+(\d+)", head, re.M)
    if block is None:
        return
    n = int(block.group(2))
    if n not in (count, math.prod(max(d - 1, 1) for d in dims)):
        raise ValueError(f"{str(p)!r}: {block.group(1)} {n} does not match DIMENSIONS {' '.join(map(str, dims))}")
    s = re.compile(r"^SCALARS[ \t]+\S+[ \t]+(\w+)(?:[ \t]+(\d+))?[ \t]*\r?\nLOOKUP_TABLE[ \t]+\S+[ \t]*\r?\n",
                   re.M).search(head, block.end())
    if s is None:
        return
    item = _VTK_TYPES.get(s.group(1).lower())
    values = n * int(s.group(2) or 1)
    start = len(head[: s.end()].encode("latin-1"))  # latin-1: one byte per character
    if binary and item is not None:
        _check_bytes(p, size - start, values * item, False, f"SCALARS {s.group(1)}")
    elif not binary:
        with p.open("rb") as f:  # ascii: at least two characters a value; count the tokens there
            f.seek(start)
            text = f.read(min(size - start, 64 * values + 64))
        tokens = len(text.split(maxsplit=values)[:values])
        if tokens < values:
            raise ValueError(f"{str(p)!r} is truncated: its header declares {values} values, the file holds {tokens}")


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
def _read_nifti(p: Path, *, max_voxels: int = MAX_VOXELS) -> tuple[np.ndarray, np.ndarray]:
    """``(data indexed [x, y, z], affine (4, 4))``."""
    try:
        import nibabel
    except ImportError:
        nibabel = None
    if nibabel is not None:
        img = nibabel.load(str(p))  # reads the header only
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


def _nrrd_vectors(text: str, p: Path, field: str) -> list[list[float] | None]:
    """``"(1,0,0) none (0,2,0)"`` -> ``[[1, 0, 0], None, [0, 2, 0]]``; a non-numeric entry names the field."""
    out = []
    for token in re.findall(r"\([^)]*\)|none", text):
        if token == "none":
            out.append(None)
            continue
        parts = [v.strip() for v in token[1:-1].split(",")]
        try:
            out.append([float(v) for v in parts])
        except ValueError:
            raise ValueError(f"{str(p)!r}: NRRD field {field!r} must hold numbers, got {token!r}") from None
    return out


def _nrrd_numbers(p: Path, fields: dict, field: str) -> list[float]:
    try:
        return [float(v) for v in fields[field].split()]
    except ValueError:
        raise ValueError(f"{str(p)!r}: NRRD field {field!r} must hold numbers, got {fields[field]!r}") from None


def _nrrd_header(raw: bytes, p: Path) -> tuple[dict[str, str], bytes]:
    """The header's ``field: value`` pairs (keys lower case) and the bytes after the blank line."""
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
    return fields, payload


def _nrrd_layout(fields: dict, p: Path):
    """``(dtype, sizes [x, y, z], space directions or None)`` of a 3-D scalar NRRD."""
    try:
        type_name, dim_text, size_text = fields["type"], fields["dimension"], fields["sizes"]
    except KeyError as exc:
        raise ValueError(f"{str(p)!r}: NRRD header lacks the {exc.args[0]!r} field") from None
    if type_name.lower() not in _NRRD_TYPES:
        raise ValueError(f"{str(p)!r}: NRRD field 'type' has an unknown value {type_name!r}")
    dtype = np.dtype(_NRRD_TYPES[type_name.lower()])
    ndim = _int_fields(p, dim_text, "'dimension'", 1)[0]
    sizes = _int_fields(p, size_text, "'sizes'")
    if dtype.itemsize > 1:
        endian = fields.get("endian", "little").lower()
        dtype = dtype.newbyteorder("<" if endian == "little" else ">")
    directions = (_nrrd_vectors(fields["space directions"], p, "space directions")
                  if "space directions" in fields else None)
    # a leading non-spatial axis of length 1 (e.g. a "scalar" kind) is harmless; others are vectors
    if ndim == 4 and sizes[:1] == [1]:
        sizes, ndim = sizes[1:], 3
        if directions is not None and len(directions) == 4:
            directions = directions[1:]
    if ndim == 2:
        sizes, ndim = sizes + [1], 3
    if ndim != 3 or len(sizes) != 3:
        raise ValueError(f"{str(p)!r}: a {ndim}-D NRRD with sizes {sizes}; only 3-D scalar volumes "
                         f"are supported")
    return dtype, sizes, directions


def _nrrd_payload(fields: dict, p: Path, payload: bytes, count: int, sizes, dtype) -> np.ndarray:
    """The ``count`` sample values (1-D, native byte order) from the attached or detached data."""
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
    nbytes = count * dtype.itemsize
    if encoding in ("gzip", "gz"):
        _check_bytes(p, len(payload), nbytes, True)
        payload = gzip.decompress(payload)
    elif encoding in ("ascii", "text", "txt"):
        try:
            values = np.array(payload.decode("latin-1").split()[:count], dtype=np.float64)
        except ValueError as exc:
            raise ValueError(f"{str(p)!r}: NRRD ascii data holds a non-number ({exc})") from None
        if values.size != count:
            raise ValueError(f"{str(p)!r}: NRRD data holds {values.size} values, sizes {sizes} need {count}")
        return values
    elif encoding != "raw":
        raise ValueError(f"{str(p)!r}: unsupported NRRD encoding {encoding!r} (raw, gzip, ascii)")
    skip = _int_fields(p, fields.get("byte skip", fields.get("byteskip", "0")), "'byte skip'", 1)[0]
    payload = payload[len(payload) - nbytes:] if skip == -1 else payload[skip:]
    if len(payload) < nbytes:
        raise ValueError(f"{str(p)!r} is truncated: NRRD data holds {len(payload)} bytes, sizes {sizes} need {nbytes}")
    return np.frombuffer(payload[:nbytes], dtype=dtype).astype(dtype.newbyteorder("="))


def _nrrd_geometry(fields: dict, p: Path, directions):
    """``(spacing, origin (3,), axes (3, 3) or None)`` from the space / axis fields."""
    origin = np.zeros(3)
    axes = None
    spacing = (1.0, 1.0, 1.0)
    if directions is not None:
        vecs = [v for v in directions if v is not None]
        if len(vecs) != 3 or any(len(v) != 3 for v in vecs):
            raise ValueError(f"{str(p)!r}: cannot use NRRD space directions {fields['space directions']!r}")
        axes = np.array(vecs, dtype=np.float64).T
    elif "spacings" in fields:
        sp = [v for v in _nrrd_numbers(p, fields, "spacings")]
        spacing = tuple(v if math.isfinite(v) and v > 0 else 1.0 for v in sp[-3:])
    if "space origin" in fields:
        vec = _nrrd_vectors(fields["space origin"], p, "space origin")
        if vec and vec[0] is not None and len(vec[0]) == 3:
            origin = np.asarray(vec[0], dtype=np.float64)
    elif "axis mins" in fields or "axismins" in fields:
        key = "axis mins" if "axis mins" in fields else "axismins"
        mins = _nrrd_numbers(p, fields, key)
        if len(mins) >= 3 and all(math.isfinite(v) for v in mins[-3:]):
            origin = np.asarray(mins[-3:], dtype=np.float64)
    return spacing, origin, axes


def _read_nrrd(p: Path, *, max_voxels: int = MAX_VOXELS):
    """``(data (D, H, W), spacing, origin (3,), axes (3, 3) or None)`` from a NRRD file."""
    fields, payload = _nrrd_header(p.read_bytes(), p)
    dtype, sizes, directions = _nrrd_layout(fields, p)
    count = _check_voxels(p, sizes, max_voxels, "sizes")
    values = _nrrd_payload(fields, p, payload, count, sizes, dtype)
    data = values.reshape(sizes[2], sizes[1], sizes[0])  # NRRD's first axis is the fastest
    spacing, origin, axes = _nrrd_geometry(fields, p, directions)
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
    arr = _image_uint8(image)
    _save_atomically(Image.fromarray(np.ascontiguousarray(arr), mode="RGBA" if arr.shape[-1] == 4 else "RGB"), p)
    return p


def _save_atomically(pil_image, p: Path) -> None:
    """Write a PIL image beside ``p`` and rename it into place: an interrupted save (Ctrl-C) leaves
    the earlier file, never half a PNG. Parent folders are created."""
    import tempfile

    p.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", suffix=".part", dir=p.parent)
    os.close(fd)
    try:
        pil_image.save(tmp, format="PNG")
        os.replace(tmp, p)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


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
    _save_atomically(canvas, Path(os.fspath(path)).expanduser())
    return Path(os.fspath(path)).expanduser()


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
