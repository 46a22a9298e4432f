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
    from ..allocator import allocator_info

    return {"cpu": cpu, "cores": os.cpu_count(), "threads": torch.get_num_threads(),
            "torch": torch.__version__, "python": platform.python_version(),
            "platform": platform.platform(), "allocator": allocator_info()}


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


def paired_runs(fn, base_fn, repeats: int, slow_seconds: float, slow_repeats: int):
    """:func:`timed_runs` of ``fn`` interleaved with a baseline ``base_fn``: both warm up, then
    each round times both, the baseline first in even rounds and second in odd ones, so that a
    machine whose speed drifts over minutes slows both alike. Returns ``(last result of fn, timing
    dict)``: ``fn``'s own median / min / max as :func:`timed_runs` gives them, plus
    ``paired_seconds`` (the baseline's median in the same rounds) and ``paired_ratio`` /
    ``paired_ratio_min`` / ``paired_ratio_max`` (median and spread of the rounds' ``fn ÷ baseline``).
    The slow rule looks at both warm-ups; with no timed round left, the two warm-ups' frames are the
    one round and the timing says ``warmup_only``."""
    t0 = time.perf_counter()
    first = fn()
    warm = time.perf_counter() - t0
    base_first = base_fn()
    slow = max(first.stats.seconds, base_first.stats.seconds) > slow_seconds
    n = min(repeats, slow_repeats) if slow else repeats
    res, times, base_times, extra = first, [], [], {}
    if n == 0:
        times, base_times, extra = [first.stats.seconds], [base_first.stats.seconds], {"warmup_only": True}
    for i in range(n):
        if i % 2 == 0:
            base_times.append(base_fn().stats.seconds)
        res = fn()
        times.append(res.stats.seconds)
        if i % 2 == 1:
            base_times.append(base_fn().stats.seconds)
    ratios = [t / b for t, b in zip(times, base_times) if b > 0]
    timing = {"seconds": statistics.median(times), "min": min(times), "max": max(times), "runs": len(times),
              "precompute_seconds": first.stats.precompute_seconds, "warmup_seconds": warm,
              "paired_seconds": statistics.median(base_times), **extra}
    if ratios:
        timing.update(paired_ratio=statistics.median(ratios), paired_ratio_min=min(ratios),
                      paired_ratio_max=max(ratios))
    return res, timing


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
