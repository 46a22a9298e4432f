"""The plane-level compositing steps (sheets, slices) against the ray operators they stand for."""
import math

import pytest
import torch

from toolkit.compositing import (LOG_T_FLOOR, T_FLOOR, Alpha, Average, MinIP, MIP, XRay, accumulate_premultiplied,
                                 alpha_planes, over_planes, reduce_planes)


def _stack(k=7, h=3, w=4, seed=0):
    g = torch.Generator().manual_seed(seed)
    rgb = torch.rand(3, k, h, w, generator=g, dtype=torch.float64)
    alpha = torch.rand(k, h, w, generator=g, dtype=torch.float64) * 0.6
    return rgb, alpha


def test_alpha_planes_is_the_alpha_operator_on_each_pixel():
    rgb, alpha = _stack()
    k, h, w = alpha.shape
    log_t = torch.log1p(-alpha)
    colour, lt = alpha_planes(torch.zeros(3, h, w, dtype=torch.float64), torch.zeros(h, w, dtype=torch.float64),
                              rgb, log_t)
    op = Alpha()
    state = op.start(h * w, torch.float64, "cpu")
    op.accumulate(state, rgb=rgb.reshape(3, k, -1).transpose(1, 2), log_t=log_t.reshape(k, -1).T)
    c_ref, a_ref = op.finish(state)
    torch.testing.assert_close(colour.reshape(3, -1).T, c_ref, rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(-torch.expm1(lt).reshape(-1), a_ref, rtol=1e-12, atol=1e-12)


def test_alpha_planes_in_two_parts_equals_one_pass():
    rgb, alpha = _stack(k=8)
    log_t = torch.log1p(-alpha)
    zc, zt = torch.zeros(3, 3, 4, dtype=torch.float64), torch.zeros(3, 4, dtype=torch.float64)
    whole = alpha_planes(zc, zt, rgb, log_t)
    half = alpha_planes(*alpha_planes(zc, zt, rgb[:, :3], log_t[:3]), rgb[:, 3:], log_t[3:])
    for a, b in zip(whole, half):
        torch.testing.assert_close(a, b, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("reverse", [False, True])
def test_over_planes_matches_alpha_planes(reverse):
    rgb, alpha = _stack()
    h, w = alpha.shape[1:]
    colour, trans = torch.zeros(3, h, w, dtype=torch.float64), torch.ones(h, w, dtype=torch.float64)
    prem, tau = rgb * alpha, 1 - alpha
    if reverse:     # the same stack stored back to front
        prem, tau = prem.flip(1), tau.flip(0)
    over_planes(colour, trans, prem, tau, reverse=reverse)
    c_ref, lt = alpha_planes(torch.zeros(3, h, w, dtype=torch.float64), torch.zeros(h, w, dtype=torch.float64),
                             rgb, torch.log1p(-alpha))
    torch.testing.assert_close(colour, c_ref, rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(trans, torch.exp(lt), rtol=1e-12, atol=1e-12)


def test_both_plane_steps_floor_the_transmittance():
    colour, trans = torch.zeros(3, 1, 1), torch.ones(1, 1)
    over_planes(colour, trans, torch.zeros(3, 2, 1, 1), torch.full((2, 1, 1), 1e-20))
    assert trans.item() == 0.0 and T_FLOOR > 0
    _, lt = alpha_planes(torch.zeros(3, 1, 1), torch.zeros(1, 1), torch.zeros(3, 2, 1, 1),
                         torch.full((2, 1, 1), -60.0))
    assert lt.item() == LOG_T_FLOOR and math.isfinite(lt.item())


def test_reduce_planes_closed_forms():
    g = torch.Generator().manual_seed(1)
    value = torch.rand(5, 2, 3, generator=g)
    weight = (torch.rand(5, 2, 3, generator=g) > 0.3).float() * 0.5
    mask = weight > 0
    acc = torch.zeros(2, 3)
    reduce_planes(MIP(), acc, value, weight)
    torch.testing.assert_close(acc, torch.where(mask, value, torch.zeros_like(value)).amax(0))
    acc = torch.full((2, 3), math.inf)
    reduce_planes(MinIP(), acc, value, weight)
    torch.testing.assert_close(acc, torch.where(mask, value, torch.full_like(value, math.inf)).amin(0))
    for op in (Average(), XRay()):
        acc = torch.ones(2, 3)
        reduce_planes(op, acc, value, weight)
        torch.testing.assert_close(acc, 1 + (value * weight).sum(0))


@pytest.mark.parametrize("saturated", [False, True])
def test_premultiplied_run_accumulation_is_the_alpha_operator(saturated):
    """The ray caster's premultiplied fast path (colour × opacity read from a table) folds two runs
    into the same state as Alpha.accumulate over the plain colours and opacities."""
    g = torch.Generator().manual_seed(3)
    rgb = torch.rand(3, 5, 2, 6, generator=g, dtype=torch.float64)
    alpha = torch.rand(5, 2, 6, generator=g, dtype=torch.float64) * 0.5
    if saturated:
        alpha[:, 0, :] = 1.0 - 1e-15   # transmittance below the floor within the first run
    log_t = torch.log1p(-alpha)
    op = Alpha()
    state = op.start(5, torch.float64, "cpu")
    colour, acc = torch.zeros(5, 3, dtype=torch.float64), torch.zeros(5, dtype=torch.float64)
    for run in range(2):
        sl = slice(3 * run, 3 * run + 3)
        op.accumulate(state, rgb=rgb[:, :, run, sl], log_t=log_t[:, run, sl])
        prem = rgb[:, :, run, sl] * -torch.expm1(log_t[:, run, sl])
        accumulate_premultiplied(colour, acc, prem.clone(), log_t[:, run, sl])
    torch.testing.assert_close(colour, state["colour"], rtol=1e-12, atol=1e-14)
    torch.testing.assert_close(acc, state["log_t"], rtol=1e-12, atol=1e-14)
