"""A bounded property-based test over the whole rendering surface (the fuzzing issue's rule):

every combination of volume, spacing, camera, transfer function, operator, method and options
ends either in a ``ValueError`` whose message says something, or in a finite image in [0, 1] with
opacity in [0, 1]. Small volumes (<= 8³) and images (<= 12²), a fixed derandomized seed, no
deadline; a few hundred examples in all.
"""
from __future__ import annotations

import math

import pytest
import torch
from hypothesis import HealthCheck, given, settings, strategies as st

import toolkit
from toolkit import Camera, Scene, TransferFunction1D, Volume

pytestmark = pytest.mark.filterwarnings("ignore")

SETTINGS = dict(derandomize=True, deadline=None, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


@st.composite
def volumes(draw):
    dims = tuple(draw(st.integers(1, 8)) for _ in range(3))             # D, H, W (one-slice included)
    kind = draw(st.sampled_from(["random", "constant", "huge", "tiny", "ramp", "negative"]))
    g = torch.Generator().manual_seed(draw(st.integers(0, 2 ** 16)))
    data = torch.rand(*dims, generator=g)
    if kind == "constant":
        data = torch.full(dims, draw(st.sampled_from([0.0, 0.5, 1.0, 7.0])))
    elif kind == "huge":
        data = data * 1e20
    elif kind == "tiny":
        data = data * 1e-20
    elif kind == "ramp":
        data = torch.linspace(0, 1, dims[2]).expand(*dims).clone()
    elif kind == "negative":
        data = data * -1e3
    spacing = tuple(draw(st.sampled_from([1.0, 0.5, 2.0, 0.1, 7.0, 100.0])) for _ in range(3))
    return Volume(data, spacing=spacing)


@st.composite
def transfer_functions(draw, vol):
    lo, hi = float(vol.data.min()), float(vol.data.max())
    n = draw(st.integers(1, 4))
    kind = draw(st.sampled_from(["span", "span", "far", "narrow"]))
    if kind == "far":
        xs = [1e20 * (i + 1) for i in range(n)]
    elif kind == "narrow" or hi <= lo:
        c = (lo + hi) / 2
        xs = [c + (i - n / 2) * max(abs(c), 1.0) * 1e-3 for i in range(n)]
    else:
        xs = [lo + (hi - lo) * i / max(n - 1, 1) for i in range(n)]
    xs = sorted(set(xs))
    unit = st.floats(0.0, 1.0)
    pts = [(x, draw(unit), draw(unit), draw(unit), draw(unit)) for x in xs]
    return TransferFunction1D(pts)


@st.composite
def cameras(draw, vol):
    w, h = draw(st.integers(1, 12)), draw(st.integers(1, 12))
    fov = draw(st.sampled_from([None, None, 30.0, 60.0]))
    if draw(st.integers(0, 5)) == 0:                                # inside the volume
        c = vol.center.tolist()
        lo, hi = vol.bounds
        eye = [c[i] + 0.25 * float(hi[i] - lo[i]) * draw(st.sampled_from([-1, 0, 1])) for i in range(3)]
        target = [e + d for e, d in zip(eye, draw(st.sampled_from([(0, 0, 1), (1, 0.2, 0), (0.3, 0.4, -1)])))]
        return Camera.look_at(eye, target, width=w, height=h, fov=fov or 60.0,
                              view_height=float(vol.diagonal) if hasattr(vol, "diagonal") else 2.0)
    az = draw(st.sampled_from([0.0, 30.0, 45.0, 90.0, 135.0, 200.0, 313.0]))
    el = draw(st.sampled_from([0.0, 20.0, -45.0, 89.0]))
    return Camera.orbit(vol, azimuth=az, elevation=el, width=w, height=h, fov=fov)


OPTIONS = {
    "raycast": st.fixed_dictionaries({}, optional={
        "step": st.sampled_from([0.25, 0.5, 1.0, 3.0]),
        "classification": st.sampled_from(["post", "pre", "pre_weighted"]),
        "skipping": st.sampled_from([None, "octree", "distance"]),
        "early_termination": st.sampled_from([None, 0.9]),
        "filter": st.sampled_from(["nearest", "trilinear", "cubic_bspline"])}),
    "parc": st.fixed_dictionaries({}, optional={
        "step": st.sampled_from([0.5, 1.0]), "block": st.sampled_from([1, 2, 4])}),
    "splat": st.fixed_dictionaries({}, optional={
        "sheet_mode": st.sampled_from(["axis_aligned", "image_aligned"]),
        "classification": st.sampled_from(["post", "pre"]),
        "kernel": st.sampled_from(["gaussian", "tent"])}),
    "shearwarp": st.fixed_dictionaries({}, optional={
        "step": st.sampled_from([0.5, 0.7, 2.0]), "warp": st.sampled_from(["bilinear", "bicubic"]),
        "classification": st.sampled_from(["post", "pre"])}),
    "reference": st.fixed_dictionaries({"step": st.sampled_from([0.5, 1.0, None])}),
}


def _check(scene, method, options):
    options = {k: v for k, v in options.items() if v is not None or k != "step"}
    try:
        res = toolkit.render(scene, method, **options)
    except ValueError as exc:
        assert str(exc).strip(), f"{method} raised an empty ValueError"
        return
    img, alpha = res.image, res.alpha
    assert img.shape == (scene.camera.height, scene.camera.width, 3)
    assert torch.isfinite(img).all(), f"{method} {options}: non-finite pixels"
    assert torch.isfinite(alpha).all(), f"{method} {options}: non-finite opacity"
    assert float(img.min()) >= 0 and float(img.max()) <= 1
    assert float(alpha.min()) >= 0 and float(alpha.max()) <= 1


@st.composite
def cases(draw, methods):
    vol = draw(volumes())
    tf = draw(transfer_functions(vol))
    cam = draw(cameras(vol))
    op = draw(st.sampled_from(["alpha", "alpha", "mip", "minip", "average", "xray", "first_hit"]))
    if op == "first_hit":
        lo, hi = float(vol.data.min()), float(vol.data.max())
        op = toolkit.FirstHit(threshold=(lo + hi) / 2)
    shading = draw(st.sampled_from([None, None, True]))
    bg = draw(st.sampled_from([(0.0, 0.0, 0.0), (1.0, 1.0, 1.0), (0.2, 0.5, 0.9)]))
    method = draw(st.sampled_from(methods))
    options = draw(OPTIONS[method])
    return Scene(volume=vol, transfer=tf, camera=cam, compositing=op, shading=shading, background=bg), method, options


@settings(max_examples=150, **SETTINGS)
@given(cases(["raycast", "parc", "splat", "shearwarp"]))
def test_fast_methods_give_an_error_or_a_finite_image(case):
    _check(*case)


@settings(max_examples=60, **SETTINGS)
@given(cases(["reference"]))
def test_reference_gives_an_error_or_a_finite_image(case):
    _check(*case)


@settings(max_examples=60, **SETTINGS)
@given(volumes(), st.sampled_from(["raycast", "parc", "splat", "shearwarp", "reference"]),
       st.sampled_from([1e-300, 1e-20, 1e-9, 1e300, math.inf, math.nan, -1.0, 0.0]))
def test_extreme_steps_and_spacings_are_refused_or_rendered(vol, method, step):
    tf = TransferFunction1D([(float(vol.data.min()), 1.0, 1.0, 1.0, 0.0), (float(vol.data.max()) + 1.0, 1.0, 0.5, 0.2, 0.8)])
    cam = Camera.orbit(vol, azimuth=30, elevation=20, width=4, height=3)
    scene = Scene(volume=vol, transfer=tf, camera=cam)
    options = {} if method == "splat" else {"step": step}
    _check(scene, method, options)



#: hostile values for any option: wrong types, non-finite, out of every range, absurd sizes
HOSTILE_VALUES = [None, "abc", [1], {}, math.inf, -math.inf, math.nan, -1, 0, 0.5, 2 ** 31, 2 ** 62, 1e300,
                  -1e300, 1e-300, True]
FAST_METHODS = ["raycast", "parc", "splat", "shearwarp", "reference"]


def _option_names(method):
    import dataclasses
    from toolkit.methods import get
    return sorted(f.name for f in dataclasses.fields(get(method).options))


def _tiny_scene():
    vol = Volume(torch.rand(4, 4, 4, generator=torch.Generator().manual_seed(1)), spacing=(1.0, 2.0, 0.5))
    tf = TransferFunction1D([(0.0, 1.0, 1.0, 1.0, 0.0), (1.0, 1.0, 0.5, 0.2, 0.8)])
    return Scene(volume=vol, transfer=tf, camera=Camera.orbit(vol, azimuth=30, elevation=20, width=5, height=4))


@pytest.mark.parametrize("method, name", [(m, n) for m in FAST_METHODS for n in _option_names(m)])
def test_a_hostile_option_value_is_refused_by_name_or_rendered(method, name):
    """Every documented option × every hostile value (a grid, not a sample: each pair once)."""
    scene = _tiny_scene()
    for value in HOSTILE_VALUES:
        try:
            res = toolkit.render(scene, method, **{name: value})
        except ValueError as exc:
            assert name in str(exc), f"{method} {name}={value!r}: the message does not name {name}: {exc}"
            continue
        assert torch.isfinite(res.image).all() and torch.isfinite(res.alpha).all(), f"{method} {name}={value!r}"
        assert float(res.image.min()) >= 0 and float(res.image.max()) <= 1, f"{method} {name}={value!r}"
