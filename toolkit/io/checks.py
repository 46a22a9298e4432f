"""The checks every volume reader runs before it allocates: file endings, the voxel cap, and the
bytes a file must hold for what its header declares (a crafted or truncated file is refused by name)."""
from __future__ import annotations

import math
from pathlib import Path
from typing import Sequence

#: the most voxels a file may declare (2³⁰, e.g. 1024³: 4 GiB as float32); ``load(max_voxels=...)``
MAX_VOXELS = 1 << 30
#: the largest expansion zlib can reach (about 1032:1); a compressed payload promising more is a lie
_MAX_ZLIB_RATIO = 1100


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


def _one_line(exc, p: Path | None = None) -> str:
    """``exc``'s message on one line, prefixed by the file unless it already names it."""
    text = " ".join(str(exc).split())
    if p is not None and str(p) not in text and p.name not in text:
        text = f"{str(p)!r}: {text}"
    return text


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
