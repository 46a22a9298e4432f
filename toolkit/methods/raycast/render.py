"""A ray-casting frame: cast the camera's rays, march them in chunks, composite on the background."""
from __future__ import annotations

import math

import torch

from ...compositing import FirstHit, on_background
from ...plan import plan as make_plan
from .._rays import RaySet, cast_rays, check_ray_work
from .frame import Frame
from .march import march_chunk
from .options import RaycastOptions


def render(scene, opts: RaycastOptions, stats):
    vol = scene.volume
    rays = cast_rays(scene.camera, vol, opts.step * vol.min_spacing, dtype=torch.float64, device=vol.data.device)
    return render_rays(scene, opts, stats, rays)


def render_rays(scene, opts: RaycastOptions, stats, rays: RaySet):
    """Ray cast the given rays (hybrid methods pass rays already clipped by an object-order pass)."""
    vol, cam, op = scene.volume, scene.camera, scene.compositing
    dtype, device = vol.data.dtype, vol.data.device
    check_ray_work(rays, opts.max_samples, stats.method or "raycast")   # before any table or sampler
    frame = Frame.build(scene, opts, make_plan(scene), stats, rays)
    n_pix = cam.height * cam.width
    colour = torch.zeros(n_pix, 3, dtype=dtype, device=device)
    alpha = torch.zeros(n_pix, dtype=dtype, device=device)
    depth = torch.full((n_pix,), math.inf, dtype=dtype, device=device) if isinstance(op, FirstHit) else None
    counters = {"rays": len(rays), "rays_terminated_early": 0, **(frame.span_work or {})}
    samples = 0
    size = _chunk_size(len(rays), opts.chunk_rays, opts.workers)
    chunks = [torch.arange(start, min(start + size, len(rays)), device=device)
              for start in range(0, len(rays), size)]
    for idx, (c, a_, d_, n, terminated, work) in zip(chunks, _map_chunks(lambda idx: march_chunk(frame, idx), chunks, opts.workers)):
        colour[rays.pixel[idx]] = c
        alpha[rays.pixel[idx]] = a_
        if depth is not None:
            depth[rays.pixel[idx]] = d_
        samples += n
        counters["rays_terminated_early"] += terminated
        for k, v in work.items():
            counters[k] = counters.get(k, 0) + v
    stats.samples = int(samples)
    stats.counters.update(counters)
    image = on_background(colour, alpha, scene.background).reshape(cam.height, cam.width, 3)
    return image, alpha.reshape(cam.height, cam.width), None if depth is None else depth.reshape(cam.height, cam.width)


def _chunk_size(n_rays: int, chunk_rays: int, workers: int | None) -> int:
    """Rays per chunk: at most ``chunk_rays``, as many chunks as a multiple of the workers and all
    of about one size, so that no worker is left with a short last chunk while another works (a
    small frame's two chunks of 8192 and 620 rays would keep one core of two busy)."""
    workers = max(1, torch.get_num_threads() if workers is None else int(workers))
    n_chunks = -(-max(n_rays, 1) // chunk_rays)
    n_chunks = -(-n_chunks // workers) * workers
    return max(1, -(-n_rays // n_chunks))


def _map_chunks(render_chunk, chunks: list, workers: int | None):
    """``render_chunk`` over ``chunks``, in order; with several workers, chunks run concurrently on
    a thread pool with torch's intra-op threads set to one (restored after), so each worker thread
    keeps one core busy with whole chunks instead of all threads sharing every small op."""
    workers = torch.get_num_threads() if workers is None else int(workers)
    workers = min(workers, len(chunks))
    if workers <= 1:
        return [render_chunk(c) for c in chunks]
    from concurrent.futures import ThreadPoolExecutor
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        with ThreadPoolExecutor(workers) as pool:
            return list(pool.map(render_chunk, chunks))
    finally:
        torch.set_num_threads(threads)
