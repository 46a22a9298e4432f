"""toolkit.tune_allocator: glibc malloc keeps large freed buffers in the process (opt-in; `dvr` calls
it), the bench records it, and it refuses bad values by name. (The thresholds it sets stay set for
the rest of the test process: glibc has no call that restores its dynamic defaults; harmless.)"""
import ctypes
import ctypes.util
import sys

import pytest

import toolkit
from toolkit import allocator
from toolkit.bench import machine_info


def _glibc() -> bool:
    try:
        return sys.platform.startswith("linux") and hasattr(ctypes.CDLL(ctypes.util.find_library("c")), "mallopt")
    except OSError:
        return False


@pytest.mark.skipif(not _glibc(), reason="glibc malloc thresholds (Linux with glibc only)")
def test_tune_allocator_sets_glibc_thresholds_and_the_bench_records_them(monkeypatch):
    monkeypatch.setattr(allocator, "_state", {})
    assert machine_info()["allocator"] == "default"
    assert toolkit.tune_allocator(trim_mib=128, mmap_mib=32) is True
    assert machine_info()["allocator"] == "glibc malloc: trim 128 MiB, mmap 32 MiB"
    assert toolkit.tune_allocator() is True     # the defaults, again: calling twice is fine
    assert allocator.allocator_info() == "glibc malloc: trim 256 MiB, mmap 64 MiB"


def test_tune_allocator_without_glibc_changes_nothing(monkeypatch):
    monkeypatch.setattr(allocator, "_state", {})

    def no_libc(*a, **k):
        raise OSError("no libc here")

    monkeypatch.setattr(ctypes, "CDLL", no_libc)
    assert toolkit.tune_allocator() is False
    assert allocator.allocator_info() == "default"


@pytest.mark.parametrize("kw", [{"trim_mib": 0}, {"mmap_mib": -1}, {"trim_mib": 1.5}])
def test_tune_allocator_refuses_bad_values_by_name(kw):
    with pytest.raises(ValueError, match=next(iter(kw))):
        toolkit.tune_allocator(**kw)
