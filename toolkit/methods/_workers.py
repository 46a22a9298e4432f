"""Whole pieces of a frame on worker threads: shared by the ray caster (chunks of rays) and
shear-warp (runs of tiles)."""
from __future__ import annotations

import torch


def map_on_workers(work, pieces: list, workers: int | None) -> list:
    """``work`` over ``pieces``, results in order; with several workers, pieces run concurrently on
    a thread pool with torch's intra-op threads set to one (restored after), so each worker thread
    keeps one core busy with whole pieces instead of all threads sharing every small op.
    ``workers``: None for ``torch.get_num_threads()``; never more than there are pieces."""
    workers = torch.get_num_threads() if workers is None else int(workers)
    workers = min(workers, len(pieces))
    if workers <= 1:
        return [work(p) for p in pieces]
    from concurrent.futures import ThreadPoolExecutor
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        with ThreadPoolExecutor(workers) as pool:
            return list(pool.map(work, pieces))
    finally:
        torch.set_num_threads(threads)
