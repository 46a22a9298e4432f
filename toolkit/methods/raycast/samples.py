"""Classification and shading of a run of ray samples (through the shared stages:
:mod:`toolkit.classify`, :class:`toolkit.transfer.ValueTable`, :mod:`toolkit.shading`)."""
from __future__ import annotations

import torch

from ...classify import hessian_from_planes, tf_inputs
from ...reconstruction import CUBIC
from ...shading import headlight_cos
from ...transfer import TransferFunction1D, log_transmittance


def classify_run(frame, f, idx, length):
    """Per-sample RGB ``(3, R, S)`` and ``ln(1 - α')`` ``(R, S)`` after opacity correction."""
    tf, opts = frame.scene.transfer, frame.opts
    if frame.preintegration is not None:
        v = f["value"]
        lo, hi = tf.table_domain     # the pre-integration table's (never collapsed)
        k = 2.0 / (hi - lo)
        front, back = v[:, :-1], v[:, 1:]
        grid = torch.stack([(front - lo) * k - 1, (back - lo) * k - 1], -1).reshape(1, 1, -1, 2)
        out = torch.nn.functional.grid_sample(frame.preintegration, grid, mode="bilinear", padding_mode="border",
                                              align_corners=True).reshape(4, *front.shape)
        return out[:3], out[3] * length
    if opts.classification == "pre":
        rgb = torch.stack([f["r"], f["g"], f["b"]], 0)
        a = f["a"]
        if opts.filter in CUBIC:  # negative lobes or prefiltered coefficients overshoot [0, 1]
            rgb, a = rgb.clamp(0, 1), a.clamp(0, 1)
        sigma = log_transmittance(a)
    elif opts.classification == "pre_weighted":
        a = f["a"].clamp(0, 1) if opts.filter in CUBIC else f["a"]
        safe = torch.where(a > 1e-12, a, torch.ones_like(a))
        rgb = torch.stack([f["rw"], f["gw"], f["bw"]], 0) / safe
        rgb = torch.where(a > 1e-12, rgb, torch.zeros_like(rgb)).clamp(0, 1)
        sigma = log_transmittance(a)
    elif isinstance(tf, TransferFunction1D):
        table = frame.value_table.lookup(f["value"])
        log_t = table[3] * length  # ln(1 - α') per world length
        if frame.visible_only:
            return shade_visible(frame, table[:3], log_t, f["coords"], idx), log_t
        return shade(frame, table[:3], f, idx), log_t
    else:
        value = f.get("value", torch.zeros_like(length))
        rgba = tf.classify(value, **extra_fields(frame, f, idx))
        rgb, sigma = rgba.movedim(-1, 0)[:3], log_transmittance(rgba[..., 3])
    return shade(frame, rgb, f, idx), sigma * (length * frame.ratio)


def step_bins(frame, value, masked):
    """The step table's bins ``(R, S)`` int32 of the sampled ``value (R, S)`` (its nearest bin, as
    :meth:`ValueTable.lookup`); ``masked``: ``(i0, past)``, rows ``i0 ..`` have no sample where
    ``past (R - i0, S)`` is true (past a ray's end): they read the table's spare all-zero column (no
    colour, no opacity), cheaper than weighting four planes by a mask; or None."""
    table = frame.step_table
    i = table.bin_index(value)
    if masked is not None:
        i0, past = masked
        i[i0:].masked_fill_(past, table.bins)
    return i


def _partial_ratio(lt, rel):
    """``α'(rel·Δ) / α'(Δ)`` of samples with ``ln(1 - α'(Δ)) = lt``: its limit ``rel`` where a sample
    is transparent."""
    den = torch.expm1(lt)
    return torch.where(den < 0, torch.expm1(lt * rel) / torch.where(den < 0, den, torch.ones_like(den)), rel)


def classify_premultiplied(frame, f, idx, partial, masked):
    """The alpha fast path's classification of a run of the rays ``idx (R,)``: ``(prem, log_t,
    visible)`` with ``log_t (R, S)`` = ``ln(1 - α')`` of every sample and the premultiplied colours
    ``α'·c`` (shaded where ``frame.visible_only``: ``α'·shade(c)``) as ``prem``: where
    ``frame.compact_colours``, ``prem (3, M)`` of the visible samples only (``log_t < 0``; ``visible
    (M,)`` their flat indices: every other sample's colour is 0), else ``prem (3, R, S)`` of every
    slot and ``visible`` None. Composite with :func:`~toolkit.compositing.accumulate_premultiplied_at`
    (``visible`` given) or :func:`~toolkit.compositing.accumulate_premultiplied`.

    Read from the step table (:func:`.sources.step_table`) and corrected where a sample is not one
    whole step Δ. ``partial``: ``(rows, cols, rel)`` triples, samples of length ``rel·Δ`` (the rays'
    first and last samples, partial cells at the box faces); ``masked``: see :func:`step_bins`.
    Equal to :func:`classify_run`'s colours times the samples' opacities."""
    table = frame.step_table.table
    i = step_bins(frame, f["value"], masked)
    r, s_ = i.shape
    flat = i.reshape(-1)
    if not frame.compact_colours:
        out = table.index_select(1, flat).reshape(4, r, s_)                  # (4, R, S)
        prem, log_t = out[:3], out[3]
        for rows, cols, rel in partial:
            lt = log_t[rows, cols]
            prem[:, rows, cols] *= _partial_ratio(lt, rel)
            log_t[rows, cols] = lt * rel
        if frame.visible_only:
            prem = shade_visible_premultiplied(frame, prem, log_t, f["coords"], idx)
        return prem, log_t, None
    log_t = table[3].index_select(0, flat).reshape(r, s_)
    ratios = []
    for rows, cols, rel in partial:
        lt = log_t[rows, cols]
        ratios.append((rows * s_ + cols, _partial_ratio(lt, rel)))
        log_t[rows, cols] = lt * rel
    visible = (log_t.reshape(-1) < 0).nonzero()[:, 0]
    m = len(visible)
    prem = table[:3].index_select(1, flat.index_select(0, visible))                 # (3, M)
    for pos, ratio in ratios:  # the partial samples among the visible ones (both ascending)
        if m == 0:
            break
        at = torch.searchsorted(visible, pos).clamp_(max=m - 1)
        hit = (visible.index_select(0, at) == pos).nonzero()[:, 0]
        if len(hit):
            at = at.index_select(0, hit)
            prem[:, at] *= ratio.index_select(0, hit)
    if frame.visible_only and m:
        cos = _visible_cos(frame, f["coords"], idx, visible, s_)
        opacity = torch.expm1(log_t.reshape(-1).index_select(0, visible)).neg_()
        prem = frame.scene.shading.shade_premultiplied(prem, None, cos, opacity=opacity)
    return prem, log_t, visible


#: a brute-force frame (no skipping stretch) reads colours at its visible samples only where fewer
#: than this share of the volume's voxels are visible under the TF (:func:`.sources.visible_share`):
#: the others' colour is 0, and compacting (the visible samples' indices, a gather and a
#: scatter-add each) costs more per visible sample than reading every slot's colour does per slot,
#: so it pays only where most samples are transparent (at 64³ -> 128² it paid on the bench scenes
#: with 8-12% visible voxels and not on mni_brain's 21%, unshaded). Decided per frame, never per
#: run, so that the image does not depend on how rays are grouped
COMPACT_OCCUPANCY = 0.15


#: a run whose visible samples are at least this share of its samples is shaded whole (the
#: transparent samples' shaded colour is weighted by α' = 0): compacting the visible samples (their
#: indices, coordinates, eye directions and the write back) costs about 0.6 of a gradient sample
#: per visible sample, so below this share compacting is cheaper, above it sampling every slot is
DENSE_SHADING = 0.6


def shade_visible_premultiplied(frame, prem, log_t, coords, idx):
    """:func:`shade_visible` for premultiplied colours ``prem (3, R, S)``: the visible samples get
    ``α'·shade(c)`` from ``α'·c`` (:meth:`BlinnPhong.shade_premultiplied`); returns the shaded
    colours (``prem`` itself, written in place, where the visible samples are compacted)."""
    shading = frame.scene.shading
    visible, cos = _visible_headlight(frame, log_t, coords, idx)
    if visible is None:
        return prem
    if cos is None:  # every slot shaded: a transparent sample's α'·c and α' are 0, so it stays 0
        cos = _headlight_all(frame, coords, idx)
        return shading.shade_premultiplied(prem, None, cos, opacity=torch.expm1(log_t).neg_())
    flat = prem.reshape(3, -1)
    opacity = torch.expm1(log_t.reshape(-1).index_select(0, visible)).neg_()
    flat.index_copy_(1, visible, shading.shade_premultiplied(flat.index_select(1, visible), None, cos,
                                                             opacity=opacity))
    return prem


def _visible_headlight(frame, log_t, coords, idx):
    """The visible samples (``log_t (R, S) < 0``) as flat indices ``(M,)`` and their headlight
    cosines ``(M,)`` from gradients sampled at ``coords (3, R, S)`` there; ``(None, None)`` if none;
    ``(M, None)`` where they are at least :data:`DENSE_SHADING` of the run (shade every slot:
    :func:`_headlight_all`)."""
    s_ = log_t.shape[1]
    mask = log_t.reshape(-1) < 0
    m = int(torch.count_nonzero(mask))  # (a bool sum casts every element to int64 first)
    if m == 0:
        return None, None
    if m >= DENSE_SHADING * mask.numel():
        return m, None
    visible = mask.nonzero()[:, 0]
    return visible, _visible_cos(frame, coords, idx, visible, s_)


def _visible_cos(frame, coords, idx, visible, s_: int):
    """Headlight cosines ``(M,)`` at the samples ``visible (M,)`` (flat indices into ``(R, S)``,
    ``S = s_``) of the rays ``idx (R,)``, their gradients sampled at ``coords (3, R, S)`` there
    (``frame.joint_gradients``: ``coords`` are the gradients, sampled with the values)."""
    if frame.joint_gradients:
        grad = coords.reshape(3, -1).index_select(1, visible)
    else:
        pts = coords.reshape(3, -1).index_select(1, visible)[:, None, :]      # (3, 1, M)
        grad = _gradients(frame, pts)[:, 0]                                     # (3, M)
    to_eye = _parallel_to_eye(frame)
    if to_eye is None:
        ray = torch.div(visible, s_, rounding_mode="floor")
        to_eye = -frame.rays.direction.index_select(0, idx.index_select(0, ray)).to(frame.dtype).T  # (3, M)
    return headlight_cos(grad, to_eye)


def _headlight_all(frame, coords, idx):
    """Headlight cosines ``(R, S)`` at every sample ``coords (3, R, S)`` of the rays ``idx (R,)``
    (``frame.joint_gradients``: ``coords`` are the gradients)."""
    grad = coords if frame.joint_gradients else _gradients(frame, coords)      # (3, R, S)
    to_eye = _parallel_to_eye(frame)
    if to_eye is None:
        to_eye = -frame.rays.direction.index_select(0, idx).to(frame.dtype).T[:, :, None]   # (3, R, 1)
    return headlight_cos(grad, to_eye)


def _parallel_to_eye(frame):
    """The one direction ``(3,)`` to the eye of an orthographic camera's rays (all parallel), or
    None (perspective: one per ray)."""
    rays = frame.rays
    if not frame.scene.camera.orthographic or len(rays.direction) == 0:
        return None
    return -rays.direction[0].to(frame.dtype)


def _gradients(frame, pts):
    """Shading gradients ``(3, R, S)`` at sampler coordinates ``pts (3, R, S)``."""
    if frame.gradient_sampler is not None:
        out = frame.gradient_sampler.sample_planes(pts)
        return out[1:] if out.shape[0] == 4 else out     # (the value beside the gradient)
    return frame.filter_gradient(frame.sampler.to_index(pts.movedim(0, -1)))


def extra_fields(frame, f, idx) -> dict:
    """The TF inputs beyond the value, each ``(R, S)`` (curvature: a pair), from sampled fields."""
    hess = ("hxx", "hxy", "hxz", "hyy", "hyz", "hzz")
    return tf_inputs(frame.scene.transfer.needs, gradient=f.get("gradient"),
                     hessian=lambda: hessian_from_planes(torch.stack([f[h] for h in hess])),
                     labels=f.get("labels"), camera=frame.scene.camera,
                     position=lambda: frame.scene.volume.index_to_world(f["index"]))


def shade_visible(frame, rgb, log_t, coords, idx):
    """Shade ``rgb (3, R, S)`` at the samples with ``log_t (R, S) < 0`` only (in place where they
    are compacted; every slot where they are most of the run), their gradients sampled at
    ``coords (3, R, S)``; the others have α' = 0 and add nothing."""
    visible, cos = _visible_headlight(frame, log_t, coords, idx)
    if visible is None:
        return rgb
    if cos is None:
        return frame.scene.shading.shade_planes(rgb, _headlight_all(frame, coords, idx))
    flat = rgb.reshape(3, -1)
    flat.index_copy_(1, visible, frame.scene.shading.shade_planes(flat.index_select(1, visible), cos))
    return rgb


def shade(frame, rgb, f, idx):
    """Blinn-Phong headlight shading of ``rgb (3, R, S)`` with the sampled gradient."""
    if frame.plan.shading:
        to_eye = -frame.rays.direction[idx].to(frame.dtype)  # (R, 3)
        rgb = frame.scene.shading.shade_planes(rgb, headlight_cos(f["gradient"], to_eye.T[:, :, None]))
    return rgb
