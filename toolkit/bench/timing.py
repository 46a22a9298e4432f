"""The timing protocol: one warm-up render (it builds the view-independent caches, reported apart
as precomputation), then timed renders; the median and the spread (min, max) with the thread count.
"""
from __future__ import annotations

import os
import platform
import statistics
import time

import torch


def machine_info() -> dict:
    """What the numbers were measured on."""
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return {"cpu": cpu, "cores": os.cpu_count(), "threads": torch.get_num_threads(),
            "torch": torch.__version__, "python": platform.python_version(),
            "platform": platform.platform()}


def timed(fn, repeats: int = 3) -> tuple[object, dict]:
    """Run ``fn()`` once to warm up, then ``repeats`` times; ``(last result, timing dict)``.

    ``fn`` returns a RenderResult; its ``stats.seconds`` (frame time without precomputation) is used.
    """
    first = fn()
    pre = first.stats.precompute_seconds
    times = []
    res = first
    for _ in range(repeats):
        res = fn()
        times.append(res.stats.seconds)
    return res, {"seconds": statistics.median(times), "min": min(times), "max": max(times),
                 "runs": repeats, "precompute_seconds": pre}


def timed_runs(fn, repeats: int, slow_seconds: float, slow_repeats: int):
    """Warm-up, then ``repeats`` timed runs (``slow_repeats`` when the warm-up frame took longer
    than ``slow_seconds``); with no timed run left, the warm-up's frame time is the measurement and
    the timing says ``warmup_only``. Returns ``(last result, timing dict)``."""
    t0 = time.perf_counter()
    first = fn()
    warm = time.perf_counter() - t0
    n = repeats if first.stats.seconds <= slow_seconds else min(repeats, slow_repeats)
    res, times = first, []
    for _ in range(n):
        res = fn()
        times.append(res.stats.seconds)
    extra = {}
    if not times:
        times, extra = [first.stats.seconds], {"warmup_only": True}
    return res, {"seconds": statistics.median(times), "min": min(times), "max": max(times),
                 "runs": len(times), "precompute_seconds": first.stats.precompute_seconds,
                 "warmup_seconds": warm, **extra}


def clear_caches(scene) -> None:
    """Forget view-independent caches so each configuration's warm-up pays (and reports) its own
    precomputation."""
    scene.volume.clear_cache()
    try:
        from .. import footprint
        footprint.clear_cache()
    except ImportError:
        pass


class one_thread:
    """Score quality on one thread: the metrics' small convolutions gain nothing from threads and,
    on a loaded machine, lose a lot to thread wake-ups (they are not part of any timing)."""

    def __enter__(self):
        self.n = torch.get_num_threads()
        torch.set_num_threads(1)

    def __exit__(self, *exc):
        torch.set_num_threads(self.n)
