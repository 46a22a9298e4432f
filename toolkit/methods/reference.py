"""The oracle: brute-force ray casting in float64, written as the lecture's loops (slides 33–35).

One Python loop steps along all rays at once (vectorized over rays only); every sample is
reconstructed exactly (the analytic ``field`` when the volume has one, else the exact tensor-product
filter of :func:`toolkit.reconstruction.sample_index`), classified by the TF's exact evaluation,
opacity-corrected, shaded, and composited with the textbook recursion:

- front to back:  ``C += (1 - A)·α·c;  A += (1 - A)·α``
- back to front:  ``C = α·c + (1 - α)·C``
- first hit: march until the value reaches the threshold, then bisect the bracket to 1e-9.

No early termination, no skipping, tiny steps. Slow on purpose: compare against it, do not ship it.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from .. import reconstruction as rec
from .._validate import boolean, budget, integer, number, one_of
from ..classify import classify
from ..compositing import Alpha, Average, FirstHit, MinIP, MIP, XRay, on_background
from ..plan import plan as make_plan
from ..shading import normal_dot_eye
from ..transfer import TransferFunction1D, correct_opacity
from . import MethodSpec, register
from ._rays import cast_rays, check_bands_work, check_step, lattice_samples, row_bands


#: the adaptive mode's first step (units of the smallest spacing); each refinement halves it
ADAPTIVE_START = 0.2
#: the reference's default work budget: its samples are float64 and exact, a few minutes' worth
REFERENCE_MAX_SAMPLES = 1 << 28
#: the default bound on the float64 arrays a frame builds beside the volume (``max_bytes``)
REFERENCE_MAX_BYTES = 1 << 31
#: an image of more pixels is marched one band of rows at a time: each band's rays and float64
#: per-ray state (≈ 0.3 kB a ray with the step's temporaries) exist only while it is marched
BAND_PIXELS = 1 << 14
#: taps a gather holds at once (points × taps³): ≈ 28 bytes each for indices, weights and values,
#: so a gather's temporaries stay a few MiB beside the float64 coefficients of a 512³ volume
GATHER_TAPS = 1 << 16


@dataclass(frozen=True)
class ReferenceOptions:
    """step: sample distance in units of the smallest spacing, used exactly as given (no
    refinement). None (the default): adaptive: the frame is rendered at step 0.2, then at half
    the step, and so on until two successive images agree to ``tolerance`` (max abs difference
    of any pixel's colour or opacity) or ``max_refinements`` halvings are done; the image is the
    finest one. A narrow TF peak needs fine steps where a smooth scene stops at the first halving
    (0.1). ``stats.counters`` then holds "step" (the step of the image), "error_estimate" (the
    last halving's difference: the sum converges to first order in the step, so it estimates the
    image's own error), "refinements" and "converged" (1 or 0); with a fixed step, "step" only.
    tolerance: the adaptive mode's agreement, max abs pixel difference (default 1e-3).
    max_refinements: halvings at most in the adaptive mode (default 5: step 0.2 down to 0.00625).
    filter: reconstruction filter when the grid is sampled. use_field: sample the volume's analytic
    field when it has one (True or False). gradient: "central" or "filter" (as in raycast); with an
    analytic field the gradient is the field's central difference at 1e-4 of a voxel. order: alpha
    recursion.
    max_samples: the work budget: the samples of all the renders of a frame together (default
    2^28), estimated from the rays' lattice before each; one ray may take ``max_samples // 4096``.
    A fixed step or the adaptive mode's first two steps beyond it is refused with the estimate in
    a ValueError; a later refinement beyond it is not taken (the image stays at the last step,
    "converged" 0).
    max_bytes: the memory budget for the float64 arrays the frame builds beside the volume
    (default 2^31): the prefiltered filters' float64 coefficients (8 bytes a voxel), and with
    ``gradient="central"`` where the frame needs gradients (shading, gradient TFs) the float64
    coefficients of the three central-difference components and their build (48 more). A frame
    beyond it is refused before any work with the estimate in a ValueError. The filters over
    samples build nothing: their taps (and central differences at the taps) are gathered from the
    volume's own data and summed in float64."""
    step: float | None = None
    tolerance: float = 1e-3
    max_refinements: int = 5
    filter: str = "trilinear"
    use_field: bool = True
    gradient: str = "central"
    order: str = "front_to_back"
    max_samples: int = REFERENCE_MAX_SAMPLES
    max_bytes: int = REFERENCE_MAX_BYTES

    def __post_init__(self):
        if self.step is not None:
            check_step(self.step)
        number(self.tolerance, "tolerance", lo=0, open_lo=True, hi=1)
        integer(self.max_refinements, "max_refinements", lo=1, hi=12)
        rec.check_filter(self.filter)
        boolean(self.use_field, "use_field")
        one_of(self.gradient, rec.GRADIENTS, "gradient")
        one_of(self.order, ("front_to_back", "back_to_front"), "order")
        budget(self.max_samples)
        budget(self.max_bytes, "max_bytes")


def supports(scene, options: ReferenceOptions) -> None:
    op = scene.compositing
    if op.kind in ("profile", "surface") and not isinstance(scene.transfer, TransferFunction1D):
        raise ValueError(f"{op.name} compositing maps the profile through a 1-D value TF; "
                         f"{type(scene.transfer).__name__} is supported with alpha compositing only")
    if not isinstance(op, (Alpha, MIP, MinIP, Average, XRay, FirstHit)):
        raise ValueError(f"reference supports alpha, mip, minip, average, xray, first_hit; got {op.name}")


class _Field:
    """Exact float64 value / gradient / labels at world points ``(N, 3)``.

    The grid is the reconstruction module's, with ``dtype=float64`` (:func:`toolkit.reconstruction.sample`,
    ``gradient``, ``hessian``): never copied to float64: the filters over samples gather their taps
    from the volume's data (a float32 tap cast to float64 is exact) and sum them with float64
    weights, and the central-difference gradient and Hessian are differenced at the gathered taps
    (:func:`~toolkit.reconstruction.central_gradient_at`), with the grid functions' boundary rule.
    The prefiltered filters sample float64 coefficients, built in slabs and cached on the volume
    (:func:`~toolkit.reconstruction.bspline_coefficients`,
    :func:`~toolkit.reconstruction.central_gradient_source` with ``dtype``)."""

    def __init__(self, volume, opts):
        self.volume = volume
        self.opts = opts
        self.analytic = volume.field is not None and opts.use_field
        self.filter = opts.filter
        self.chunk = max(1, GATHER_TAPS // rec.taps_of(opts.filter)[1] ** 3)

    def value(self, p):
        if self.analytic:
            return self.volume.field(p).to(torch.float64)
        return rec.sample(self.volume, p, filter=self.filter, dtype=torch.float64, chunk=self.chunk)

    def gradient(self, p):
        if self.analytic:
            h = 1e-4 * self.volume.min_spacing
            parts = []
            for a in range(3):
                e = torch.zeros(3, dtype=torch.float64)
                e[a] = h
                parts.append((self.volume.field(p + e) - self.volume.field(p - e)).to(torch.float64) / (2 * h))
            return torch.stack(parts, -1)
        return rec.gradient(self.volume, p, filter=self.filter, estimator=self.opts.gradient, dtype=torch.float64,
                            chunk=self.chunk)

    def hessian(self, p):
        """``(N, 3, 3)``: the analytic field's by central differences, else the grid's (interpolated)."""
        if self.analytic:
            h = 1e-3 * self.volume.min_spacing
            eye = torch.eye(3, dtype=torch.float64) * h
            rows = [(self.gradient(p + eye[a]) - self.gradient(p - eye[a])) / (2 * h) for a in range(3)]
            out = torch.stack(rows, -2)
            return (out + out.transpose(-1, -2)) / 2
        return rec.hessian(self.volume, p, filter=self.filter, dtype=torch.float64, chunk=self.chunk)

    def labels(self, p):
        return rec.sample_index(self.volume.labels, self.volume.world_to_index(p), filter="nearest",
                                dtype=torch.float64)


def _size(n: float) -> str:
    return f"{n / 2**30:.2f} GiB" if n >= 2**30 else f"{n / 2**20:.1f} MiB"


def check_memory(scene, opts: ReferenceOptions, *, gradient: bool) -> None:
    """Refuse, before any work, a frame whose float64 arrays beside the volume would exceed
    ``opts.max_bytes`` (see :class:`ReferenceOptions`), with the estimate in the ValueError."""
    vol = scene.volume
    if (vol.field is not None and opts.use_field) or opts.filter not in rec.PREFILTERED \
            or vol.data.dtype == torch.float64:
        return
    voxels = vol.data.numel()
    need = 8 * voxels        # the value's float64 coefficients
    what = "float64 B-spline coefficients (8 bytes a voxel)"
    if gradient and opts.gradient == "central":
        need += 48 * voxels  # the three components' coefficients, and the differences they are built from
        what = ("float64 B-spline coefficients of the value and of its 3 central-difference gradient "
                "components, and their build (56 bytes a voxel)")
    if need > opts.max_bytes:
        alt = (f"; gradient='filter' differentiates the value's coefficients ({_size(8 * voxels)})"
               if gradient and opts.gradient == "central" else "")
        raise ValueError(f"reference: filter={opts.filter!r} on {tuple(vol.data.shape)} voxels needs about "
                         f"{_size(need)} of {what} beyond max_bytes (here {opts.max_bytes:,} bytes: "
                         f"the memory budget){alt}; a filter over samples (trilinear, catmull_rom, "
                         f"cubic_bspline) needs none, or raise max_bytes")


def _classify(scene, field, p, v, need):
    """RGBA ``(N, 4)`` of samples at ``p (N, 3)`` with values ``v (N,)``, and the gradient (or None)."""
    grad = field.gradient(p) if "gradient" in need else None
    rgba = classify(scene.transfer, v, gradient=None if grad is None else grad.T,
                    hessian=lambda: field.hessian(p), labels=lambda: field.labels(p), position=p,
                    camera=scene.camera)
    return rgba, grad


def render(scene, opts: ReferenceOptions, stats):
    """The frame at ``opts.step``, or (step None) refined by halving until two successive images
    agree (see :class:`ReferenceOptions`); ``stats.samples`` counts every render's samples.

    The image is held in the volume's dtype (float32 for a float32 volume: what ``render``
    returns), written band by band; a refinement overwrites the previous image band by band,
    measuring the difference as it goes, so the adaptive mode holds one image, not two."""
    check_memory(scene, opts, gradient=make_plan(scene).gradient)
    if opts.step is not None:
        canvas, _ = _render_at(scene, opts, stats, float(opts.step))
        stats.counters["step"] = float(opts.step)
        return canvas.result()
    step = ADAPTIVE_START
    canvas, _ = _render_at(scene, opts, stats, step)
    error, done = math.inf, 0
    while done < opts.max_refinements:
        try:
            _, error = _render_at(scene, opts, stats, step / 2, canvas)
        except _OverBudget:
            if done == 0:       # not even one halving: no error estimate, so no oracle
                raise
            break
        step, done = step / 2, done + 1
        if error <= opts.tolerance:
            break
    stats.counters.update({"step": step, "error_estimate": error, "refinements": done,
                           "converged": int(error <= opts.tolerance)})
    return canvas.result()


class _OverBudget(ValueError):
    """A render of the reference that would exceed what is left of its work budget."""


class _Canvas:
    """The frame's image ``(H·W, 3)``, alpha ``(H·W,)`` and (first hit) depth, in ``dtype``."""

    def __init__(self, cam, dtype, first_hit: bool):
        n = cam.height * cam.width
        self.height, self.width = cam.height, cam.width
        self.image = torch.zeros(n, 3, dtype=dtype)
        self.alpha = torch.zeros(n, dtype=dtype)
        self.depth = torch.full((n,), math.inf, dtype=dtype) if first_hit else None

    def write(self, rows, image, alpha, depth, compare: bool) -> float:
        """Band ``rows`` ``(r0, r1)`` gets float64 ``image (n, 3)``, ``alpha (n,)``, ``depth``;
        with ``compare`` returns the max abs change of the stored image or alpha (else 0)."""
        sl = slice(rows[0] * self.width, rows[1] * self.width)
        image, alpha = image.to(self.image.dtype), alpha.to(self.alpha.dtype)
        change = 0.0
        if compare and len(alpha):
            change = max(float((image - self.image[sl]).abs().max()), float((alpha - self.alpha[sl]).abs().max()))
        self.image[sl] = image
        self.alpha[sl] = alpha
        if self.depth is not None:
            self.depth[sl] = depth
        return change

    def result(self):
        h, w = self.height, self.width
        return (self.image.reshape(h, w, 3), self.alpha.reshape(h, w),
                None if self.depth is None else self.depth.reshape(h, w))


def _render_at(scene, opts: ReferenceOptions, stats, step_voxels: float, canvas: _Canvas | None = None):
    """One brute-force render at ``step_voxels``, refused (:class:`_OverBudget`) where it would take
    the frame's samples (``stats.samples`` so far, to which it adds its own) beyond
    ``opts.max_samples``. Images over :data:`BAND_PIXELS` are marched one band of rows at a time.
    Returns ``(canvas, change)``: the image written into ``canvas`` (a new one if None), and the
    max abs difference from what ``canvas`` held before (0 for a new one)."""
    vol, cam, op = scene.volume, scene.camera, scene.compositing
    pl = make_plan(scene)
    for stage in pl.stages:
        stats.ran(stage)
    field = _Field(vol, opts)
    step = step_voxels * vol.min_spacing
    bands = row_bands(cam.height, cam.width, BAND_PIXELS)

    def rays_of(rows):
        return cast_rays(cam, vol, step, dtype=torch.float64, rows=None if len(bands) == 1 else rows)
    one = []  # one band: its rays, kept from the work check, are marched as they are

    def every_band():
        for rows in bands:
            rays = rays_of(rows)
            if len(bands) == 1:
                one.append(rays)
            yield rays
    try:  # the frame's work from every band's lattice, before any sample is taken
        check_bands_work(every_band(), opts.max_samples, "reference", used=stats.samples)
    except ValueError as exc:
        raise _OverBudget(str(exc)) from None
    compare = canvas is not None
    if canvas is None:
        dtype = torch.float64 if vol.data.dtype == torch.float64 else torch.float32
        canvas = _Canvas(cam, dtype, isinstance(op, FirstHit))
    change = 0.0
    for rows in bands:
        rays = one[0] if one else rays_of(rows)
        state = _march(scene, opts, pl, field, rays, step, stats)
        image, alpha, depth = _finish(scene, pl, field, rays, rows, *state)
        change = max(change, canvas.write(rows, image, alpha, depth, compare))
    return canvas, change


def _march(scene, opts, pl, field, rays, step, stats):
    """March ``rays`` (one band) along their lattice: the textbook loops. Returns the per-ray
    state ``(colour, acc, depth, found, profile, integral, total_length)``, float64."""
    vol, op = scene.volume, scene.compositing
    n = len(rays)
    unit = scene.transfer.unit_distance(vol)
    need = set()
    if pl.gradient:
        need.add("gradient")
    colour = torch.zeros(n, 3, dtype=torch.float64)
    acc = torch.zeros(n, dtype=torch.float64)  # A: accumulated opacity
    depth = torch.full((n,), math.inf, dtype=torch.float64)
    to_eye = -rays.direction
    count = rays.count
    n_steps = int(count.max()) if n else 0
    order = range(n_steps)
    if isinstance(op, Alpha) and opts.order == "back_to_front":
        order = range(n_steps - 1, -1, -1)
    profile = torch.full((n,), -math.inf if isinstance(op, MIP) else math.inf, dtype=torch.float64)
    integral = torch.zeros(n, dtype=torch.float64)
    total_length = torch.zeros(n, dtype=torch.float64)
    found = torch.zeros(n, dtype=torch.bool)
    # the bracket of a hit starts at the previous sample (the first sample's own position at entry)
    prev_t = torch.minimum(torch.maximum(rays.k_first.to(torch.float64) * step, rays.t_near), rays.t_far)
    samples = 0
    for j in order:
        live = (count > j).nonzero()[:, 0]
        if isinstance(op, FirstHit):
            live = live[~found[live]]
        if len(live) == 0:
            continue
        k = (rays.k_first[live] + j)[:, None]
        t, length = lattice_samples(k, rays.t_near[live], rays.t_far[live], step)
        t, length = t[:, 0], length[:, 0]
        p = rays.origin[live] + t[:, None] * rays.direction[live]
        v = field.value(p)
        samples += len(live)
        if isinstance(op, Alpha):
            rgba, grad = _classify(scene, field, p, v, need)
            c, a = rgba[:, :3], correct_opacity(rgba[:, 3], length / unit)
            if pl.shading:
                c = scene.shading.shade(c, grad, to_eye[live])
            if opts.order == "front_to_back":
                colour[live] += (1 - acc[live])[:, None] * a[:, None] * c
                acc[live] += (1 - acc[live]) * a
            else:
                colour[live] = a[:, None] * c + (1 - a)[:, None] * colour[live]
                acc[live] = a + (1 - a) * acc[live]
        elif isinstance(op, (MIP, MinIP)):
            v = torch.where(length > 0, v, profile[live])
            profile[live] = torch.maximum(profile[live], v) if isinstance(op, MIP) else torch.minimum(profile[live], v)
        elif isinstance(op, (Average, XRay)):
            integral[live] += v * length
            total_length[live] += length
        elif isinstance(op, FirstHit):
            hit = v >= op.reach  # every lattice sample counts, even a zero-length one at a corner
            if bool(hit.any()):
                h = live[hit]
                lo, hi = prev_t[h], t[hit]
                t_hit = _bisect(field, rays, h, lo, hi, op.reach)
                depth[h] = t_hit
                found[h] = True
            prev_t[live] = t
    stats.samples += samples
    return colour, acc, depth, found, profile, integral, total_length


def _finish(scene, pl, field, rays, rows, colour, acc, depth, found, profile, integral, total_length):
    """A band's rays' results ``(N, ...)`` -> its pixels (rows ``rows`` of the image, flat):
    ``image (n, 3)`` on the background, ``alpha (n,)``, depth ``(n,)`` (first hit) or None, float64.
    The profile operators map their reduced value through the TF, first hit shades the hit."""
    cam, op = scene.camera, scene.compositing
    to_eye = -rays.direction
    if isinstance(op, (MIP, MinIP)):
        hit = torch.isfinite(profile)
        colour, acc = _through_tf(scene, profile, hit)
    elif isinstance(op, Average):
        hit = total_length > 0
        colour, acc = _through_tf(scene, integral / torch.where(hit, total_length, torch.ones_like(total_length)), hit)
    elif isinstance(op, XRay):
        grey = -torch.expm1(-op.scale * integral.clamp_min(0))
        colour, acc = grey[:, None].expand(-1, 3).clone(), grey
    elif isinstance(op, FirstHit):
        h = found.nonzero()[:, 0]
        p = rays.origin[h] + depth[h, None] * rays.direction[h]
        base = scene.transfer.classify(torch.full((len(h),), float(op.threshold), dtype=torch.float64))[:, :3]
        if pl.shading:
            base = scene.shading.shade_cos(base, normal_dot_eye(field.gradient(p), to_eye[h]))
        colour[h] = base
        acc[h] = 1.0
    n = (rows[1] - rows[0]) * cam.width
    pixel = rays.pixel - rows[0] * cam.width
    img_c = torch.zeros(n, 3, dtype=torch.float64)
    img_a = torch.zeros(n, dtype=torch.float64)
    img_c[pixel] = colour
    img_a[pixel] = acc
    image = on_background(img_c, img_a, scene.background)
    dmap = None
    if isinstance(op, FirstHit):
        dmap = torch.full((n,), math.inf, dtype=torch.float64)
        dmap[pixel] = depth
    return image, img_a, dmap


def _through_tf(scene, value, hit):
    rgba = scene.transfer.classify(torch.where(hit, value, torch.zeros_like(value)))
    a = torch.where(hit, rgba[:, 3], torch.zeros_like(value))
    return rgba[:, :3] * a[:, None], a


def _bisect(field, rays, h, lo, hi, thr, tol=1e-9):
    """Bisection of ``value(t) = thr`` on ``[lo, hi]`` for rays ``h``; a bracket whose near end is
    already at or above the threshold (the ray starts inside) returns its near end."""
    o, d = rays.origin[h], rays.direction[h]
    v_lo = field.value(o + lo[:, None] * d)
    inside = v_lo >= thr
    lo, hi = lo.clone(), hi.clone()
    entry = lo.clone()
    iterations = int(max(1, math.ceil(math.log2(max(float((hi - lo).max()), tol) / tol))))
    for _ in range(min(iterations, 60)):
        mid = (lo + hi) / 2
        up = field.value(o + mid[:, None] * d) >= thr
        hi = torch.where(up, mid, hi)
        lo = torch.where(up, lo, mid)
    # inside: the ray's first sample is already above the threshold, so the hit is its entry point
    return torch.where(inside, entry, (lo + hi) / 2)


register(MethodSpec("reference", ReferenceOptions, render, supports, "oracle",
                    "brute-force float64 ray casting with the analytic field: the oracle"))
