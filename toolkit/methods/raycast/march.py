"""The ray caster's march: each chunk of rays takes runs of samples along its lattice, classifies,
shades and composites them through the scene's operator (``toolkit.compositing``), leaps over
empty space between runs and drops finished rays (compaction); first-hit refinement."""
from __future__ import annotations

import math

import torch

from ...compositing import FirstHit, accumulate_premultiplied, accumulate_premultiplied_at
from ...shading import normal_dot_eye
from .samples import classify_run, classify_premultiplied


def march_chunk(frame, idx):
    """Render rays ``idx (R,)``: colour ``(R, 3)``, alpha ``(R,)``, depth, samples, #terminated,
    and a dict of work counters.

    Each live ray keeps a cursor on its lattice; a run of ``chunk_samples`` samples is taken
    from every live ray's cursor at once. Skipping moves cursors over empty space first; rays
    that finish or terminate early leave the working set (compaction)."""
    if frame.step_table is not None:
        return march_dense(frame, idx)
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
    samples = int((end - first).clamp(0, S).sum())
    g, length, t = frame.run(live, first, end, S, need_t=isinstance(op, FirstHit))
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


def march_dense(frame, idx):
    """The alpha fast path of :func:`march_chunk` (front-to-back alpha, a post-classified 1-D TF:
    ``frame.step_table``): each ray ``idx (R,)`` takes the samples ``k0 .. k1-1`` of its lattice
    densely, all of them (brute force) or the stretch between its first and last occupied sample
    (``frame.span``, from the skipper). Same outputs as :func:`march_chunk`.

    The rays are sorted by their number of samples (longest first), so that as the runs go on,
    the live rays are a prefix of the working set and those that end within a run a block at its
    end: no compaction and no masking beyond that block (early termination still compacts); that
    block is taken in narrower groups of rows where that saves more than a call costs
    (:func:`row_groups`). Interior samples are whole steps, read premultiplied from the step table."""
    opts, rays = frame.opts, frame.rays
    dev, dt = idx.device, frame.dtype
    take = torch.index_select
    count = take(rays.count, 0, idx)
    work = {"sample_runs": 0}
    if frame.span is not None:
        k0, k1 = take(frame.span[0], 0, idx), take(frame.span[1], 0, idx)
    else:
        k0, k1 = torch.zeros_like(count), count
    n, order = torch.sort((k1 - k0).clamp_min(0), descending=True, stable=True)
    r_all = len(idx)
    out_colour = torch.zeros(r_all, 3, dtype=dt, device=dev)
    out_log_t = torch.zeros(r_all, dtype=dt, device=dev)
    # the working set, in sorted order: home row, ray, lattice start, sample count, samples to take
    home = order
    ray = take(idx, 0, order)
    k0, count = take(k0, 0, order), take(count, 0, order)
    step_grid = take(frame.step_grid, 0, ray)
    first_grid = take(frame.first_sample_grid, 0, ray)
    colour, log_t_acc = out_colour.clone(), out_log_t.clone()
    live = int((n > 0).sum())
    S = opts.chunk_samples if opts.early_termination is None else min(opts.chunk_samples, 16)  # widest run
    ramp = torch.stack([torch.ones(S, dtype=dt, device=dev), torch.arange(S, device=dev).to(dt)])  # (2, S)
    cols = torch.arange(S, device=dev)
    threshold = None if opts.early_termination is None or opts.early_termination >= 1 else \
        math.log1p(-opts.early_termination)
    samples = torch.zeros((), dtype=torch.int64, device=dev)
    terminated = 0
    off = 0  # samples taken so far by every live ray
    while live > 0:
        L = live
        rem = n[:L] - off                                            # (L,) > 0, descending
        first = k0[:L] + off
        a = torch.addcmul(first_grid[:L], first[:, None].to(dt), step_grid[:L])
        nxt = int((rem > S).sum())       # rows [nxt, L) reach their end within the run
        for i0, i1, w in row_groups(rem, nxt, S):
            # rows [i0, i1) take samples off .. off+w-1 (rows [full, i1) end before that)
            g = torch.stack([a[i0:i1].T, step_grid[i0:i1].T], -1) @ ramp[:, :w]     # (3, i1-i0, w)
            grem = rem[i0:i1]
            full = i0 + int((grem >= w).sum())
            partial = []
            if off == 0:  # the rays' first samples: clamped to the entry, a partial cell
                starts = ((k0[i0:i1] == 0) & (count[i0:i1] > 1)).nonzero()[:, 0]
                if len(starts):
                    r_ = take(ray, 0, starts + i0)
                    g[:, starts, 0] = take(frame.entry_grid, 0, r_).T
                    partial.append((starts, torch.zeros_like(starts), take(frame.first_length, 0, r_) / rays.step))
            e0 = max(nxt, i0)
            if e0 < i1:
                # the rays' last samples, where the stretch reaches them: clamped to the exit
                ends = ((k0[e0:i1] + n[e0:i1]) == count[e0:i1]).nonzero()[:, 0] + (e0 - i0)
                if len(ends):
                    li = take(grem, 0, ends) - 1
                    r_ = take(ray, 0, ends + i0)
                    g[:, ends, li] = take(frame.exit_grid, 0, r_).T
                    partial.append((ends, li, take(frame.last_length, 0, r_) / rays.step))
            masked = (full - i0, cols[None, :w] >= rem[full:i1, None]) if full < i1 else None
            f = frame.fields_at(ray[i0:i1], g)
            # colours read (and shaded) at the visible samples only, where they are few
            prem, log_t, visible = classify_premultiplied(frame, f, ray[i0:i1], partial, masked)
            if visible is None:
                accumulate_premultiplied(colour[i0:i1], log_t_acc[i0:i1], prem, log_t)
            else:
                accumulate_premultiplied_at(colour[i0:i1], log_t_acc[i0:i1], prem, log_t, visible)
            work["sample_runs"] += 1
        samples += rem.clamp_max(S).sum()
        off += S
        live = nxt
        if threshold is not None:
            alive = log_t_acc[:live] > threshold
            if not bool(alive.all()):
                terminated += int((~alive).sum())
                keep = alive.nonzero()[:, 0]
                # rays that left the working set: their state goes home
                out_colour[home] = colour
                out_log_t[home] = log_t_acc
                home, ray, k0, count, n, step_grid, first_grid, colour, log_t_acc = (
                    take(x, 0, keep) for x in (home, ray, k0, count, n, step_grid, first_grid, colour, log_t_acc))
                live = len(keep)
    out_colour[home] = colour
    out_log_t[home] = log_t_acc
    out_d = torch.full((r_all,), math.inf, dtype=dt, device=dev)
    return out_colour, -torch.expm1(out_log_t), out_d, int(samples), terminated, work


#: a group's fixed cost in sample slots (≈ 40 small tensor ops per group of a run, against ≈ 50 ns
#: per sample slot on one CPU thread): what a narrower group must save in slots to be worth a call
GROUP_OVERHEAD = 6000


def row_groups(rem: torch.Tensor, nxt: int, widest: int, overhead: float = GROUP_OVERHEAD) -> list:
    """A dense run's rows as groups ``(i0, i1, w)`` of consecutive rows, each taking the samples
    ``off .. off+w-1`` of its rays: ``rem (L,)`` samples left per ray (sorted descending, > 0),
    rows ``[0, nxt)`` go on past this run (``rem > widest``).

    A run is a rectangle: rays ending inside it leave slots that cost but sample nothing. The
    first group is ``widest`` wide (``rem[0]`` if less); from it, the rows with at most half its
    width left form a narrower group (as wide as the first of them needs) where the slots that saves
    outweigh a group's ``overhead``, and so on. Every group starts at the run's start, so each
    sample's coordinates and value are those of one full-width run."""
    L = len(rem)
    i0, w0 = 0, min(widest, int(rem[0]))
    groups = []
    while w0 > 1:
        j = max(nxt, int((rem > w0 // 2).sum()))   # first row with at most half the width left
        if j >= L:
            break
        wj = int(rem[j])
        if (L - j) * (w0 - wj) <= overhead:
            break
        groups.append((i0, j, w0))
        i0, w0 = j, wj
    groups.append((i0, L, w0))
    return groups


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
