"""A shear-warp frame: factorize, composite the planes in the intermediate image, warp; silhouette
rays."""
from __future__ import annotations

import torch
import torch.nn.functional as F

from ...compositing import Alpha, MinIP, MIP, on_background
from ...plan import plan as make_plan
from .options import _AXES, _principal, ShearWarpOptions
from .factorization import _Factor, factorize
from .rays import _axis_range, _make_rays
from .slices import _source
from .skipping import _Tiles, _transparent_faces
from .composite import _render_alpha, _render_profile


# final pixels per band of rows in the warp and the silhouette test (their per-pixel maps are
# float64: a 4096² image's would be 0.5 GiB at once)
_BAND_PIXELS = 1 << 20


def render(scene, opts: ShearWarpOptions, stats):
    """One frame: ``image (H, W, 3)``, ``alpha (H, W)``, no depth.

    ``stats.samples``: resampled plane samples (grid_sample outputs, tile padding included) and
    face samples. ``stats.counters``: ``principal_axis`` ("x", "y", "z"), ``slices`` (along it),
    ``sample_planes``, ``plane_spacing`` (slices between planes), ``sample_distance`` (along the
    central ray, smallest-spacing units), ``intermediate_height`` / ``_width``, ``tiles``,
    ``edge_rays`` (silhouette pixels cast as exact rays), ``face_samples`` (end samples between
    planes), and per (chunk of planes, tile) pair: ``tile_chunks_sampled``, ``tile_chunks_empty``
    (nothing non-transparent, or outside the chunk's footprint: not resampled) and
    ``tile_chunks_terminated`` (all pixels opaque: early ray termination).

    ``stats.extras`` (the method interface returns only images; ``render`` moves it into
    ``RenderResult.extras``): ``intermediate_image (hi, wi, 3)`` premultiplied colour and
    ``intermediate_alpha (hi, wi)``, and the factorization: ``principal_axis``, ``front_slice``,
    ``sample_planes``, ``plane_spacing``, ``shear`` (slice-coordinate shift per slice along the
    intermediate image's columns and rows; orthographic) or ``slice_scale (n_pos,)`` (perspective),
    ``slice_maps (n_pos, 4)`` (au, ab, bv, bb: plane j samples column ``au·iu + ab``, row
    ``bv·iv + bb``), ``base_plane`` (a0, du, b0, dv: pixel (iv, iu) is the ray through slice
    coordinates (a0 + iu·du, b0 + iv·dv) on the front slice) and ``warp_matrix (3, 3)`` (final
    pixel (col, row, 1) -> intermediate pixel (iu, iv, 1), up to scale).
    """
    vol, op = scene.volume, scene.compositing
    dtype = vol.data.dtype
    device = vol.data.device
    pl = make_plan(scene)
    if _principal(scene.camera, vol) is None:        # the volume lies behind the camera
        h, w = scene.camera.height, scene.camera.width
        alpha = torch.zeros(h, w, dtype=dtype, device=device)
        stats.counters.update({"slices": 0, "sample_planes": 0})
        image = on_background(torch.zeros(h, w, 3, dtype=dtype, device=device), alpha, scene.background)
        return image, alpha, None
    fac = factorize(scene, opts).to(device)
    for stage, on in (("gradient", pl.gradient), ("hessian", pl.hessian), ("shading", pl.shading)):
        if on:
            stats.ran(stage)
    alpha_op = isinstance(op, Alpha)
    if alpha_op:
        kind = "rgba" if opts.classification == "pre" else ("lut" if scene.transfer.is_1d else "fields")
    else:
        kind = "lut" if isinstance(op, (MIP, MinIP)) else "value"
    src = _source(scene, opts, pl, fac, kind, stats, dtype)
    tiles = _Tiles(fac, opts.tile, device)
    iu, iv = tiles.coords()
    # alpha compositing: end samples on transparent faces add nothing (profiles fold every sample)
    clear = _transparent_faces(scene, opts, fac, src, stats) if alpha_op else None
    rays = _make_rays(fac, src, iu, iv, dtype, device, clear)
    covered = tiles.to_image((rays.s_out > rays.s_in)[None].to(dtype))[0]        # (hp, wp)
    hit, edge, edges = _silhouette(fac, opts, src, covered, dtype, device, clear)
    del covered
    K = opts.chunk_slices
    chunks = [(j0, min(j0 + K, fac.planes) - 1) for j0 in range(0, fac.planes, K)]
    counters = _counters(scene, fac, tiles, rays, edges)
    run = _render_alpha if alpha_op else _render_profile
    colour, alpha, e_colour, e_alpha, samples = run(scene, opts, pl, fac, src, tiles, rays, edges, chunks,
                                                    counters, stats, dtype, device)
    stats.samples = int(samples)
    stats.counters.update(counters)
    # the rays' per-pixel segments and end samples are done with: a 4096² frame's take more
    # memory than its intermediate image
    del rays, edges
    inter = colour.new_empty(4, fac.padded_height, fac.padded_width)
    tiles.to_image(colour, inter[:3])
    tiles.to_image(alpha[None], inter[3:])
    del colour, alpha
    image, a_img = _warp(fac, opts, inter, hit, edge, e_colour, e_alpha, scene.background)
    stats.extras = _extras(fac, inter)
    return image, a_img, None


def _counters(scene, fac, tiles, rays, edges) -> dict:
    """The frame's work counters (see :func:`render`), the per-chunk ones at 0."""
    d_centre = _principal(scene.camera, scene.volume)[1]
    return {"principal_axis": _AXES[fac.slice_axis], "slices": fac.slices, "sample_planes": fac.planes,
            "plane_spacing": fac.plane_spacing,
            "sample_distance": float(torch.linalg.vector_norm(d_centre * fac.spacing)
                                     / abs(float(d_centre[fac.slice_axis]))) * fac.plane_spacing
            / scene.volume.min_spacing,
            "intermediate_height": fac.intermediate_height, "intermediate_width": fac.intermediate_width,
            "tiles": tiles.n,
            "edge_rays": 0 if edges is None else int(edges.s_in.shape[0]),
            "face_samples": sum(len(e.ray) for e in rays.ends) +
            (0 if edges is None else sum(len(e.ray) for e in edges.ends)),
            "tile_chunks_sampled": 0, "tile_chunks_empty": 0, "tile_chunks_terminated": 0}


def _bands(fac: _Factor):
    """Bands of final image rows ``(y0, y1)`` (half-open) of about ``_BAND_PIXELS`` pixels: the
    warp and the silhouette hold the per-pixel maps of one band at a time."""
    h, w = fac.camera.height, fac.camera.width
    rows = max(1, _BAND_PIXELS // max(w, 1))
    return [(y0, min(y0 + rows, h)) for y0 in range(0, h, rows)]


def _warp(fac, opts, inter, hit, edge, e_colour, e_alpha, background):
    """The warp of the intermediate image ``inter (4, hp, wp)`` (premultiplied colour and opacity)
    to the final ``image (H, W, 3)`` over ``background`` and ``alpha (H, W)``, band by band of
    rows (one grid_sample each); the silhouette pixels ``edge`` take their exact rays'
    ``e_colour (3, R)``, ``e_alpha (R,)`` (None: no edge rays, in row-major order), pixels whose
    rays miss the box (``~hit``) are empty. Only the final pixels whose stencil reaches a non-zero
    intermediate pixel are resampled (the rest read zeros: 0 exactly)."""
    h, w = fac.camera.height, fac.camera.width
    image = inter.new_empty(h, w, 3)
    alpha = inter.new_empty(h, w)
    box = _nonzero_box(inter)
    reach = 2 if opts.warp == "bicubic" else 1
    done = 0                                    # edge rays written so far
    for y0, y1 in _bands(fac):
        iu, iv, meets, grid = fac.final_rows(y0, y1)
        final = inter.new_zeros(4, y1 - y0, w)
        rect = None if box is None else _warp_rect(iu, iv, meets, box, reach)
        if rect is not None:
            r0, r1, x0, x1 = rect
            g = grid[:, r0:r1, x0:x1].to(device=inter.device, dtype=inter.dtype)
            final[:, r0:r1, x0:x1] = F.grid_sample(inter[None], g, mode=opts.warp, padding_mode="zeros",
                                                   align_corners=True)[0]
        c_img, a_img = final[:3].clamp_(min=0), final[3].clamp_(0, 1)
        band_edge = edge[y0:y1]
        if e_alpha is not None and e_alpha.numel():     # silhouette pixels: their exact rays
            count = int(band_edge.sum())
            if count:
                c_img[:, band_edge] = e_colour[:, done:done + count]
                a_img[band_edge] = e_alpha[done:done + count]
                done += count
        band_hit = hit[y0:y1]
        a_img = torch.where(band_hit, a_img, torch.zeros_like(a_img))
        c_img = torch.where(band_hit, c_img, torch.zeros_like(c_img))
        image[y0:y1] = on_background(c_img.permute(1, 2, 0), a_img, background)
        alpha[y0:y1] = a_img
    return image, alpha


def _nonzero_box(inter: torch.Tensor):
    """``(r0, r1, c0, c1)`` (inclusive): the rows and columns of ``inter (4, hp, wp)`` holding a
    non-zero pixel; None if none."""
    rows = inter.ne(0).any(0)                                   # (hp, wp)
    r_any, c_any = rows.any(1).nonzero()[:, 0], rows.any(0).nonzero()[:, 0]
    if len(r_any) == 0:
        return None
    return int(r_any[0]), int(r_any[-1]), int(c_any[0]), int(c_any[-1])


def _warp_rect(u, v, meets, box, reach: int):
    """The final pixels ``(y0, y1, x0, x1)`` (half-open, within the band of ``u``, ``v``, ``meets``
    ``(rows, W)``) whose warp stencil (``reach`` taps each side: 1 bilinear, 2 bicubic) can read a
    pixel of the intermediate image's non-zero ``box`` (:func:`_nonzero_box`); None if none."""
    r0, r1, c0, c1 = box
    m = reach + 0.01             # and a margin for the grid's float32 rounding
    near = meets & (u >= c0 - m) & (u <= c1 + m) & (v >= r0 - m) & (v <= r1 + m)
    ys, xs = near.any(1).nonzero()[:, 0], near.any(0).nonzero()[:, 0]
    if len(ys) == 0:
        return None
    return int(ys[0]), int(ys[-1]) + 1, int(xs[0]), int(xs[-1]) + 1


def _shifted(x: torch.Tensor, op, axis: int) -> torch.Tensor:
    """``op`` (min or max) of ``x (H, W)`` and its neighbours along ``axis``, outside counting 0."""
    pad = [0, 0, 0, 0]
    pad[2 * (1 - axis)] = pad[2 * (1 - axis) + 1] = 1
    p = F.pad(x, pad)
    n = x.shape[axis]
    return op(op(p.narrow(axis, 0, n), p.narrow(axis, 1, n)), p.narrow(axis, 2, n))


def _silhouette(fac, opts, src, covered, dtype, device, transparent=None):
    """Which final pixels' rays meet the box (``hit (H, W)``), which of them the warp would blend with
    uncovered intermediate pixels (``edge (H, W)``: a tap of its stencil with a non-zero weight, 2x2
    bilinear or 4x4 bicubic, is a ray that misses the box) and those edge pixels as exact rays
    (``(R, 1, 1)``, or None).

    ``covered (hp, wp)``: 1 where an intermediate ray meets the box. The rays that meet a convex
    box form a convex set, so a pixel inside a covered stencil hits; only pixels in the band where
    covered and uncovered stencils meet are tested exactly. ``transparent``: see :func:`._make_rays`."""
    cubic = opts.warp == "bicubic"
    cov = covered
    every, some = cov, cov
    if cubic:   # one more tap on each side
        every = _shifted(_shifted(cov, torch.minimum, 0), torch.minimum, 1)
        some = _shifted(_shifted(cov, torch.maximum, 0), torch.maximum, 1)
    both_in = torch.stack([every, some])[None]
    h, w = fac.camera.height, fac.camera.width
    hit = torch.zeros(h, w, dtype=torch.bool, device=device)
    edge = torch.zeros_like(hit)
    edge_u, edge_v = [], []
    for y0, y1 in _bands(fac):
        iu, iv, meets_base, grid = fac.final_rows(y0, y1)
        both = F.grid_sample(both_in, grid.to(device=device, dtype=dtype), mode="bilinear", padding_mode="zeros",
                             align_corners=True)[0]
        inside = meets_base & (both[0] >= 1 - 1e-6)
        band = meets_base & ~inside & (both[1] > 0)
        b_hit, b_edge = hit[y0:y1], edge[y0:y1]
        b_hit.copy_(inside)
        cand = band.nonzero(as_tuple=True)
        if len(cand[0]) == 0:
            continue
        u, v = iu[cand], iv[cand]
        meets, blended = _edge_test(fac, cov, u, v, cubic, device)
        b_hit[cand] = meets
        b_edge[cand] = meets & blended
        edge_u.append(iu[b_edge])
        edge_v.append(iv[b_edge])
    if not edge_u or not bool(edge.any()):
        return hit, edge, None
    iu = torch.cat(edge_u).reshape(-1, 1, 1)
    iv = torch.cat(edge_v).reshape(-1, 1, 1)
    return hit, edge, _make_rays(fac, src, iu, iv, dtype, device, transparent)


def _edge_test(fac, cov, u, v, cubic: bool, device):
    """For candidate final pixels at intermediate coordinates ``u``, ``v`` ``(N,)``: whether their
    rays meet the box and whether the warp's stencil there has a tap with non-zero weight on an
    intermediate ray that misses it (``cov (hp, wp)`` 0), each ``(N,)`` bool."""
    lo_a, hi_a = _axis_range(fac, "a", u)[:2]
    lo_b, hi_b = _axis_range(fac, "b", v)[:2]
    meets = torch.minimum(hi_a, hi_b).clamp_(max=float(fac.last_plane)) > torch.maximum(lo_a, lo_b).clamp_(min=0.0)
    # the stencil's taps with non-zero weight: 1 along an axis where the coordinate is whole,
    # else 2 (bilinear) or 4 (bicubic); any uncovered one makes the pixel an edge pixel
    offsets = torch.arange(-1, 3, device=device) if cubic else torch.arange(0, 2, device=device)
    hp, wp = cov.shape
    whole_u, whole_v = (u - u.round()).abs() < 1e-6, (v - v.round()).abs() < 1e-6
    u0, v0 = torch.where(whole_u, u.round(), u.floor()), torch.where(whole_v, v.round(), v.floor())
    # every tap of every candidate at once: (N, taps_v, taps_u)
    du, dv = offsets[None, None, :], offsets[None, :, None]
    used = (~whole_u[:, None, None] | (du == 0)) & (~whole_v[:, None, None] | (dv == 0))
    uu, vv = u0.long()[:, None, None] + du, v0.long()[:, None, None] + dv
    ok = (uu >= 0) & (uu < wp) & (vv >= 0) & (vv < hp)
    tap = cov[vv.clamp(0, hp - 1), uu.clamp(0, wp - 1)] > 0
    return meets, (used & ~(ok & tap)).flatten(1).any(1)


def _extras(fac: _Factor, inter: torch.Tensor) -> dict:
    """The intermediate image and the factorization (see :func:`render`)."""
    ortho = fac.eye_index is None
    last = fac.last_plane
    shear = None
    if ortho:   # slice-coordinate shift per slice (the maps are translations)
        shear = (float(fac.column_offset[last] - fac.column_offset[0]) / (fac.slices - 1),
                 float(fac.row_offset[last] - fac.row_offset[0]) / (fac.slices - 1))
    hi, wi = fac.intermediate_height, fac.intermediate_width
    # views of the image the warp read (a copy would be one more intermediate image)
    return {"intermediate_image": inter[:3, :hi, :wi].permute(1, 2, 0),
            "intermediate_alpha": inter[3, :hi, :wi],
            "principal_axis": _AXES[fac.slice_axis], "front_slice": fac.front_slice, "sample_planes": fac.planes,
            "plane_spacing": fac.plane_spacing, "shear": shear,
            "slice_scale": None if ortho else (fac.column_scale / fac.column_step).cpu(),
            "slice_maps": torch.stack([fac.column_scale, fac.column_offset, fac.row_scale, fac.row_offset], -1).cpu(),
            "base_plane": {"a0": fac.base_column0, "du": fac.column_step, "b0": fac.base_row0, "dv": fac.row_step},
            "warp_matrix": fac.warp_matrix.clone()}
