"""A ray-casting frame: cast the camera's rays, march them in chunks, composite on the background.

A large image is cast one band of rows at a time (:data:`BAND_PIXELS`): each band's rays, lattice
and chunks are set up, marched and written into the frame's :class:`Canvas`, then dropped, so the
frame's working memory is bounded by the band (≈ 0.3 kB per ray of set-up), not the image."""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import torch

from ...compositing import FirstHit, on_background
from ...plan import plan as make_plan
from .._rays import RaySet, cast_rays, check_bands_work, check_ray_work, row_bands
from .._workers import map_on_workers
from .frame import Frame
from .march import march_chunk
from .options import RaycastOptions

#: an image of at most this many pixels (1024²) is one band, cast once (≈ 0.3 GB of set-up at
#: most); a larger one is cast in bands of :data:`BAND_PIXELS`, each twice (its lattice counts go
#: into the work budget before any band is marched): ≈ 10 MB of set-up per band. Bands cost time:
#: a 128³ → 1024² frame in 16 bands took 1.2–1.3× the one-band frame's wall time (2 threads, quiet)
ONE_BAND_PIXELS = 1 << 20
BAND_PIXELS = 1 << 15


def render(scene, opts: RaycastOptions, stats):
    vol, cam = scene.volume, scene.camera
    step = opts.step * vol.min_spacing
    device = vol.data.device
    if cam.height * cam.width <= ONE_BAND_PIXELS:
        return render_rays(scene, opts, stats, cast_rays(cam, vol, step, dtype=torch.float64, device=device))
    method = stats.method or "raycast"
    bands = row_bands(cam.height, cam.width, BAND_PIXELS)
    # the frame's work budget from every band's lattice, before any work starts
    check_bands_work((cast_rays(cam, vol, step, dtype=torch.float64, device=device, rows=rows) for rows in bands),
                     opts.max_samples, method)
    canvas = Canvas.empty(scene)
    pl = make_plan(scene)
    for rows in bands:
        canvas.march(scene, opts, stats, cast_rays(cam, vol, step, dtype=torch.float64, device=device, rows=rows), pl)
    return canvas.finish(scene, stats)


def render_rays(scene, opts: RaycastOptions, stats, rays: RaySet):
    """Ray cast the given rays (hybrid methods pass rays already clipped by an object-order pass):
    ``(image (H, W, 3), alpha (H, W), depth (H, W) or None)``."""
    check_ray_work(rays, opts.max_samples, stats.method or "raycast")   # before any table or sampler
    canvas = Canvas.empty(scene)
    canvas.march(scene, opts, stats, rays)
    return canvas.finish(scene, stats)


@dataclass
class Canvas:
    """A frame's outputs, written ray set by ray set: ``colour (H·W, 3)``, ``alpha (H·W,)`` and, for
    first hit, ``depth (H·W,)`` (else None), in the volume's dtype; the samples taken and the work
    counters so far."""
    colour: torch.Tensor
    alpha: torch.Tensor
    depth: torch.Tensor | None
    samples: int = 0
    counters: dict = field(default_factory=dict)

    @classmethod
    def empty(cls, scene) -> "Canvas":
        cam, data = scene.camera, scene.volume.data
        n_pix = cam.height * cam.width
        kw = dict(dtype=data.dtype, device=data.device)
        depth = torch.full((n_pix,), math.inf, **kw) if isinstance(scene.compositing, FirstHit) else None
        return cls(torch.zeros(n_pix, 3, **kw), torch.zeros(n_pix, **kw), depth)

    def march(self, scene, opts: RaycastOptions, stats, rays: RaySet, pl=None, *, bounded: bool = False) -> None:
        """March ``rays`` (work budget already checked) and write their pixels; ``pl``: the scene's
        plan (made here if None); ``bounded``: see :meth:`Frame.build`."""
        frame = Frame.build(scene, opts, make_plan(scene) if pl is None else pl, stats, rays, bounded=bounded)
        counters = self.counters
        for k, v in {"rays": len(rays), "rays_terminated_early": 0, **(frame.span_work or {})}.items():
            counters[k] = counters.get(k, 0) + v
        device = self.colour.device
        if frame.span is not None:
            # rays whose stretch is empty see nothing: their pixels stay clear (colour and alpha 0,
            # what marching them would give); the frame holds only rays that take samples
            chunk_rays = _span_chunk_rays(opts.chunk_rays, rays.count, frame.span)
        else:
            chunk_rays = opts.chunk_rays
        rays = frame.rays
        todo = torch.arange(len(rays), device=device)
        size = _chunk_size(len(todo), chunk_rays, opts.workers)
        chunks = [todo[start:start + size] for start in range(0, len(todo), size)]
        marched = map_on_workers(lambda idx: march_chunk(frame, idx), chunks, opts.workers)
        for idx, (c, a_, d_, n, terminated, work) in zip(chunks, marched):
            pixel = rays.pixel[idx]
            self.colour[pixel] = c
            self.alpha[pixel] = a_
            if self.depth is not None:
                self.depth[pixel] = d_
            self.samples += n
            counters["rays_terminated_early"] += terminated
            for k, v in work.items():
                counters[k] = counters.get(k, 0) + v

    def finish(self, scene, stats):
        """The frame: colour composited on the background (in place, band by band) as ``image (H, W, 3)``,
        ``alpha (H, W)``, ``depth (H, W)`` or None; the samples and counters go to ``stats``."""
        cam = scene.camera
        stats.samples = int(self.samples)
        stats.counters.update(self.counters)
        for r0, r1 in row_bands(cam.height, cam.width, BAND_PIXELS):
            p = slice(r0 * cam.width, r1 * cam.width)
            self.colour[p] = on_background(self.colour[p], self.alpha[p], scene.background)
        shape = (cam.height, cam.width)
        return (self.colour.reshape(*shape, 3), self.alpha.reshape(shape),
                None if self.depth is None else self.depth.reshape(shape))


#: how many times ``chunk_rays`` a chunk of rays that sample only their stretches may hold
SPAN_CHUNK_WIDENING = 4


def _span_chunk_rays(chunk_rays: int, count: torch.Tensor, span: tuple) -> int:
    """Rays per chunk where each ray samples only its stretch ``span = (k0, k1)`` ``(N,)`` of its
    ``count (N,)`` lattice samples: ``chunk_rays`` widened by the share of the lattice the
    stretches leave out (at most :data:`SPAN_CHUNK_WIDENING` times), so a chunk's groups hold about
    as many samples as brute force's and their fixed cost per call is spread over as many."""
    taken = float((span[1] - span[0]).clamp_min(0).sum())
    lattice = float(count.sum())
    widen = 1.0 if taken <= 0 else min(float(SPAN_CHUNK_WIDENING), max(1.0, lattice / taken))
    return max(1, int(chunk_rays * widen))


def _chunk_size(n_rays: int, chunk_rays: int, workers: int | None) -> int:
    """Rays per chunk: at most ``chunk_rays``, as many chunks as a multiple of the workers and all
    of about one size, so that no worker is left with a short last chunk while another works (a
    small frame's two chunks of 8192 and 620 rays would keep one core of two busy)."""
    workers = max(1, torch.get_num_threads() if workers is None else int(workers))
    n_chunks = -(-max(n_rays, 1) // chunk_rays)
    n_chunks = -(-n_chunks // workers) * workers
    return max(1, -(-n_rays // n_chunks))
