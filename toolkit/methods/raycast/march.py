"""The ray caster's march: each chunk of rays takes runs of samples along its lattice, classifies,
shades and composites them through the scene's operator (``toolkit.compositing``), leaps over
empty space between runs and drops finished rays (compaction); first-hit refinement."""
from __future__ import annotations

import math

import torch

from ...compositing import FirstHit
from ...shading import normal_dot_eye
from .samples import classify_run


def march_chunk(frame, idx):
    """Render rays ``idx (R,)``: colour ``(R, 3)``, alpha ``(R,)``, depth, samples, #terminated,
    and a dict of work counters.

    Each live ray keeps a cursor on its lattice; a run of ``chunk_samples`` samples is taken
    from every live ray's cursor at once. Skipping moves cursors over empty space first; rays
    that finish or terminate early leave the working set (compaction)."""
    op, opts = frame.scene.compositing, frame.opts
    dev = idx.device
    count = frame.rays.count[idx]
    state = op.start(len(idx), frame.dtype, dev)
    pos = torch.arange(len(idx), device=dev)  # positions of the live rays within this chunk
    live = idx
    live_count = count
    S = frame.run_length()
    b2f = opts.order == "back_to_front"
    cursor = count.clone() if b2f else torch.zeros_like(count)  # B2F: exclusive end of what is left
    samples = terminated = 0
    work = {"sample_runs": 0}  # this chunk's work counters (chunks may run on several threads)
    finished = []
    take = torch.index_select

    def compact(mask):
        nonlocal state, pos, live, cursor, live_count
        gone, kept = (~mask).nonzero()[:, 0], mask.nonzero()[:, 0]
        finished.append((take(pos, 0, gone), op.select(state, gone)))
        state = op.select(state, kept)
        pos, live, cursor, live_count = (take(x, 0, kept) for x in (pos, live, cursor, live_count))

    while len(pos):
        if frame.skipper is not None:
            cursor = frame.skipper.leap(live, cursor, work)
        keep = cursor > 0 if b2f else cursor < live_count
        if not bool(keep.all()):
            compact(keep)
            if len(pos) == 0:
                break
        if b2f:  # runs start at multiples of S, as front to back: the same samples, bit for bit
            first, end = torch.div(cursor - 1, S, rounding_mode="floor") * S, cursor
        else:
            first, end = cursor, live_count
        samples += _composite_run(frame, state, live, first, end, S, b2f)
        work["sample_runs"] += 1
        cursor = first if b2f else first + S
        alive = op.alive(state, opts.early_termination if op.kind == "per_sample" else 0.0)
        if alive is not None and not bool(alive.all()):
            if op.kind == "per_sample":
                terminated += int(((cursor < live_count) & ~alive).sum())
            compact(alive)
    finished.append((pos, state))
    out_c, out_a, out_d = _finish(frame, idx, finished)
    return out_c, out_a, out_d, samples, terminated, work


def _composite_run(frame, state, live, first, end, S: int, b2f: bool) -> int:
    """Take the run of samples ``first .. end`` (at most ``S``) of the rays ``live (R,)``, classify
    and shade it and fold it into the operator's ``state`` (back to front: ``b2f``). Returns the
    samples taken."""
    op = frame.scene.compositing
    g, length, t = frame.run(live, first, end, S, need_t=isinstance(op, FirstHit))
    samples = int((end - first).clamp(0, S).sum())
    if frame.preintegration is not None:  # the cells' end points instead of their centres
        g = frame.cell_ends(live, first)
        samples += int((end - first).clamp(0, S).sum()) + len(live)
    f = frame.fields_at(live, g)
    if op.kind == "per_sample":
        rgb, log_t = classify_run(frame, f, live, length)
        if b2f:
            op.accumulate_back_to_front(state, rgb=rgb, log_t=log_t)
        else:
            op.accumulate(state, rgb=rgb, log_t=log_t, value=f.get("value"), length=length,
                          labels=f.get("labels"), transfer=frame.scene.transfer)
    else:
        valid = torch.arange(S, device=live.device)[None, :] < (end - first)[:, None]
        op.accumulate(state, value=f["value"], length=length, t=t[0], t_prev=t[1], valid=valid)
    return samples


def _finish(frame, idx, finished):
    """Colour ``(R, 3)``, alpha and depth ``(R,)`` of the rays ``idx`` from the states of the
    groups ``finished`` (positions within ``idx``, operator state) the march left."""
    op, dt, dev = frame.scene.compositing, frame.dtype, idx.device
    out_c = torch.zeros(len(idx), 3, dtype=dt, device=dev)
    out_a = torch.zeros(len(idx), dtype=dt, device=dev)
    out_d = torch.full((len(idx),), math.inf, dtype=dt, device=dev)
    for where, st in finished:
        if len(where) == 0:
            continue
        if isinstance(op, FirstHit):
            c, a_, d_ = finish_first_hit(frame, st, idx[where])
            out_d[where] = d_
        else:
            c, a_ = op.finish(st, frame.scene.transfer)
        out_c[where] = c.to(dt)
        out_a[where] = a_.to(dt)
    return out_c, out_a, out_d


def finish_first_hit(frame, state, idx, iterations: int = 12):
    """Bisection on the bracket ``[t_lo, t_hi]``, then linear (secant) interpolation inside the
    final bracket; shading with the gradient at the hit."""
    op = frame.scene.compositing
    thr = op.reach
    hit = ~torch.isnan(state["t_hi"])
    r = len(idx)
    colour = torch.zeros(r, 3, dtype=frame.dtype, device=idx.device)
    alpha = torch.zeros(r, dtype=frame.dtype, device=idx.device)
    depth = torch.full((r,), math.inf, dtype=frame.dtype, device=idx.device)
    if not bool(hit.any()):
        return colour, alpha, depth
    h_idx = idx[hit]
    lo = state["t_lo"][hit].to(frame.dtype)
    hi = state["t_hi"][hit].to(frame.dtype)

    def value_at(t):
        return frame.sampler(frame.grid(h_idx, t[:, None]))[frame.channels["value"], :, 0]

    v_lo = value_at(lo)
    v_hi = value_at(hi)
    # a bracket that starts above the threshold (entry sample) is a hit at its entry
    entry = v_lo >= thr
    for _ in range(iterations):
        mid = (lo + hi) / 2
        vm = value_at(mid)
        up = vm >= thr
        hi = torch.where(up & ~entry, mid, hi)
        v_hi = torch.where(up & ~entry, vm, v_hi)
        lo = torch.where(~up & ~entry, mid, lo)
        v_lo = torch.where(~up & ~entry, vm, v_lo)
    denom = v_hi - v_lo
    frac = torch.where(denom.abs() > 1e-12, (thr - v_lo) / torch.where(denom.abs() > 1e-12, denom, torch.ones_like(denom)),
                       torch.zeros_like(denom)).clamp(0, 1)
    t_hit = torch.where(entry, lo, lo + frac * (hi - lo))
    tf = frame.scene.transfer
    base = tf.classify(torch.full_like(t_hit, float(op.threshold)))[..., :3]
    if frame.plan.shading:
        f = frame.fields(h_idx, t_hit[:, None])
        grad = f["gradient"][:, :, 0].T  # (N, 3)
        to_eye = -frame.rays.direction[h_idx].to(frame.dtype)
        base = frame.scene.shading.shade_cos(base, normal_dot_eye(grad, to_eye))
    colour[hit] = base
    alpha[hit] = 1.0
    depth[hit] = t_hit
    return colour, alpha, depth
