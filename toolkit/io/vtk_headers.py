"""VTK XML, legacy VTK and MetaImage headers checked against the voxel cap and the file's size
before VTK's readers see them (VTK would allocate what a header declares, or read past the end)."""
from __future__ import annotations

import math
import re
import zlib
from pathlib import Path

from .checks import VolumeFileNotFoundError, _check_bytes, _check_voxels, _int_fields

_VTK_TYPES = {"bit": 1, "unsigned_char": 1, "char": 1, "signed_char": 1, "short": 2, "unsigned_short": 2,
              "int": 4, "unsigned_int": 4, "long": 8, "unsigned_long": 8, "vtktypeint64": 8,
              "vtktypeuint64": 8, "float": 4, "double": 8}
_XML_TYPES = {"Int8": 1, "UInt8": 1, "Int16": 2, "UInt16": 2, "Int32": 4, "UInt32": 4, "Int64": 8,
              "UInt64": 8, "Float32": 4, "Float64": 8}
_MET_TYPES = {"MET_CHAR": 1, "MET_UCHAR": 1, "MET_SHORT": 2, "MET_USHORT": 2, "MET_INT": 4, "MET_UINT": 4,
              "MET_LONG": 4, "MET_ULONG": 4, "MET_LONG_LONG": 8, "MET_ULONG_LONG": 8, "MET_FLOAT": 4,
              "MET_DOUBLE": 8}


def _check_vtk_header(p: Path, ending: str, max_voxels: int) -> None:
    """Check a VTK or MetaImage header against ``max_voxels`` and the file's size before VTK reads it."""
    if ending in (".mha", ".mhd"):
        _check_metaimage(p, max_voxels)
    elif ending == ".vti":
        _check_vti(p, max_voxels)
    else:
        _check_legacy_vtk(p, max_voxels)


#: the longest MetaImage header read (its ``key = value`` lines, a long comment included)
_MAX_META_HEADER = 64 << 20


def _check_metaimage(p: Path, max_voxels: int) -> None:
    size = p.stat().st_size
    fields: dict[str, str] = {}
    header_end = None
    pos = 0
    with p.open("rb") as f:
        while pos < _MAX_META_HEADER:
            raw_line = f.readline(_MAX_META_HEADER - pos)
            if not raw_line:
                break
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
    _check_real_fields(p, fields, ("elementspacing", "ElementSpacing", True), ("offset", "Offset", False), ("origin", "Origin", False), ("position", "Position", False))
    declared = None
    if compressed and "compresseddatasize" in fields:
        declared = _int_fields(p, fields["compresseddatasize"], "CompressedDataSize", 1)[0]
        _check_bytes(p, have, declared, False, "compressed data")
    _check_bytes(p, have, need, compressed)
    if compressed and target.upper() == "LOCAL":
        _check_inflated(p, header_end or 0, have if declared is None else declared, need)


def _check_inflated(p: Path, start: int, length: int, need: int) -> None:
    """Inflate the ``length`` compressed bytes at ``start`` (streamed, nothing kept) and refuse a
    payload that does not expand to exactly the ``need`` bytes the header declares: VTK fills a short
    stream with zeros or leftover memory and reads a type or size mismatch as other values."""
    inflater = zlib.decompressobj()
    got = 0
    with p.open("rb") as f:
        f.seek(start)
        left = length
        try:
            while left > 0 and got <= need:
                chunk = f.read(min(left, 1 << 20))
                if not chunk:
                    break
                left -= len(chunk)
                got += len(inflater.decompress(chunk, need + 1 - got))
                while inflater.unconsumed_tail and got <= need:
                    got += len(inflater.decompress(inflater.unconsumed_tail, need + 1 - got))
            if got <= need:
                got += len(inflater.flush())
        except zlib.error as exc:
            raise ValueError(f"{str(p)!r}: its compressed data is corrupt ({exc})") from None
    if got != need:
        amount = f"more than {need}" if got > need else f"{got}"
        raise ValueError(f"{str(p)!r}: its compressed data inflates to {amount} bytes, the header declares "
                         f"{need} (DimSize × ElementType × channels)")


def _check_real_fields(p: Path, fields: dict[str, str], *specs: tuple[str, str, bool]) -> None:
    """Each ``(key, field, nonzero)`` present in ``fields`` must hold finite numbers (nonzero ones
    where ``nonzero``; a negative spacing flips its axis): VTK's readers replace what they cannot
    parse with defaults, silently."""
    for key, field, nonzero in specs:
        text = fields.get(key)
        if text is None:
            continue
        try:
            values = [float(v) for v in text.split()]
        except ValueError:
            values = []
        if not values or not all(math.isfinite(v) and (v != 0 or not nonzero) for v in values):
            raise ValueError(f"{str(p)!r}: header field {field} must hold finite "
                             f"{'nonzero ' if nonzero else ''}numbers, got {text.strip()!r}")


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
    image_tag = re.search(r"<ImageData[^>]*>", head).group(0)
    attrs = dict(re.findall(r'(\w+)="([^"]*)"', image_tag))
    _check_real_fields(p, {k.lower(): v for k, v in attrs.items()}, ("spacing", "Spacing", True),
                       ("origin", "Origin", False))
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
