"""Keep large freed buffers in the process instead of handing them back to the system each frame.

glibc's malloc serves requests above its mmap threshold (dynamic, at most 32 MiB by default) with
fresh pages from the kernel and returns them on ``free``; a frame that allocates and frees large
canvases, slabs or planes pays a page fault per 4 KiB page for them again the next time (splatting's
canvases are the case in point: its frames spent much of their time in the kernel that way).

:func:`tune_allocator` raises the two thresholds for the whole process, so it is opt-in: ``dvr``
(every subcommand) and the benchmark scripts call it, and the bench records whether it was on
(:func:`allocator_info`). A program that embeds the toolkit calls it once at start-up. Freed blocks
are reused rather than returned, so up to ``trim_mib`` of freed memory may stay resident after a
frame, and fragmentation can keep more (``benchmarks/memory.py`` measures peaks with it on, as
``dvr`` runs, or off with ``--default-allocator``).
"""
from __future__ import annotations

import ctypes
import ctypes.util
import sys

#: ``mallopt`` parameter numbers (glibc's malloc.h)
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3
_state: dict = {}


def tune_allocator(*, trim_mib: int = 256, mmap_mib: int = 64) -> bool:
    """Raise glibc malloc's trim threshold to ``trim_mib`` MiB and fix its mmap threshold at
    ``mmap_mib`` MiB (requests below it come from the heap and are reused after ``free``). Linux
    with glibc only; elsewhere nothing changes. Returns whether both settings took effect."""
    from ._validate import as_positive_int

    trim, mmap = as_positive_int(trim_mib, "trim_mib"), as_positive_int(mmap_mib, "mmap_mib")
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):  # not glibc (musl has no mallopt)
        return False
    mallopt.argtypes, mallopt.restype = (ctypes.c_int, ctypes.c_int), ctypes.c_int
    ok = bool(mallopt(_M_TRIM_THRESHOLD, trim << 20)) and bool(mallopt(_M_MMAP_THRESHOLD, mmap << 20))
    if ok:
        _state.update(trim_mib=trim, mmap_mib=mmap)
    return ok


def allocator_info() -> str:
    """What :func:`tune_allocator` set in this process, for benchmark records: ``"glibc malloc:
    trim 256 MiB, mmap 64 MiB"``, or ``"default"`` when it was not called or did not apply."""
    if not _state:
        return "default"
    return f"glibc malloc: trim {_state['trim_mib']} MiB, mmap {_state['mmap_mib']} MiB"
