"""NRRD (``.nrrd``, ``.nhdr``) with our own parser: raw, gzip or ascii encoding, detached headers.
VTK's reader is not used: it guesses that a fastest axis of 9 samples or fewer holds vector
components."""
from __future__ import annotations

import gzip
import math
import re
import sys
from pathlib import Path

import numpy as np

from ..volume import Volume
from .checks import MAX_VOXELS, VolumeFileNotFoundError, _check_bytes, _check_voxels, _int_fields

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
