import pytest
import torch

import toolkit


def test_worked_example_from_docstring():
    vol = toolkit.Volume(torch.zeros(3, 4, 5), spacing=(1, 2, 4), origin=(10, 0, 0))
    assert vol.dims == (5, 4, 3)
    lo, hi = vol.bounds
    assert lo.tolist() == [10, 0, 0] and hi.tolist() == [14, 6, 8]
    assert vol.index_to_world(torch.tensor([0.0, 1.0, 2.0])).tolist() == [10.0, 2.0, 8.0]
    assert vol.world_to_index(torch.tensor([12.0, 3.0, 4.0])).tolist() == [2.0, 1.5, 1.0]
    pts = vol.grid_points()
    assert pts[2, 1, 0].tolist() == [10.0, 2.0, 8.0]


@pytest.mark.parametrize("data, match", [
    (torch.tensor([[[float("nan")]]]), "NaN"),
    (torch.tensor([[[float("inf")]]]), "NaN or inf"),
    (torch.zeros(0, 3, 3), "empty"),
    (torch.zeros(3, 3), "3-D"),
])
def test_bad_data(data, match):
    with pytest.raises(ValueError, match=match):
        toolkit.Volume(data)


@pytest.mark.parametrize("spacing", [(0, 1, 1), (1, -1, 1), (1, 1)])
def test_bad_spacing(spacing):
    with pytest.raises(ValueError, match="spacing"):
        toolkit.Volume(torch.zeros(2, 2, 2), spacing=spacing)


def test_labels_shape_checked():
    with pytest.raises(ValueError, match="labels"):
        toolkit.Volume(torch.zeros(2, 2, 2), labels=torch.zeros(2, 2, 3, dtype=torch.int64))


def test_cache_reused_and_never_stale():
    vol = toolkit.Volume(torch.rand(4, 4, 4))
    calls = []
    build = lambda: calls.append(1) or float(vol.data.sum())  # noqa: E731
    a = vol.cached(("sum",), build)
    b = vol.cached(("sum",), build)
    assert a == b and len(calls) == 1
    vol.data += 1  # in-place change: the cache must drop
    c = vol.cached(("sum",), build)
    assert len(calls) == 2 and c == pytest.approx(a + 64, rel=1e-5)


def _blob_scene(vol):
    tf = toolkit.TransferFunction1D([(0.0, 1, 1, 1, 0.0), (1.0, 1, 1, 1, 0.9)])
    cam = toolkit.Camera.orbit(vol, width=8, height=8)
    return toolkit.Scene(volume=vol, transfer=tf, camera=cam)


def test_numpy_input_is_copied_so_caches_cannot_go_stale():
    import numpy as np

    arr = np.ones((6, 6, 6), dtype=np.float32)
    vol = toolkit.Volume(arr)
    scene = _blob_scene(vol)
    assert toolkit.render(scene, "raycast", step=1.0).alpha.max() > 0.9
    arr[:] = 0  # the caller's array is theirs: the volume keeps its own samples
    assert float(vol.data.min()) == 1.0
    assert toolkit.render(scene, "raycast", step=1.0).alpha.max() > 0.9


def test_writes_through_a_numpy_view_drop_the_cache():
    vol = toolkit.Volume(torch.ones(6, 6, 6))
    scene = _blob_scene(vol)
    assert toolkit.render(scene, "raycast", step=1.0).alpha.max() > 0.9
    assert vol.value_range == (1.0, 1.0)
    vol.data.numpy()[:] = 0  # bypasses torch's version counter
    res = toolkit.render(scene, "raycast", step=1.0)
    assert float(res.alpha.max()) == 0.0
    assert vol.value_range == (0.0, 0.0)


def test_in_place_tensor_edits_of_the_callers_tensor_drop_the_cache():
    data = torch.ones(6, 6, 6)
    vol = toolkit.Volume(data)
    scene = _blob_scene(vol)
    assert toolkit.render(scene, "raycast", step=1.0).alpha.max() > 0.9
    data.zero_()
    assert float(toolkit.render(scene, "raycast", step=1.0).alpha.max()) == 0.0


@pytest.mark.parametrize("method", ["raycast", "parc", "shearwarp", "splat", "reference"])
@pytest.mark.parametrize("how", ["tensor", "numpy"])
def test_nan_written_after_construction_is_refused_at_render(method, how):
    vol = toolkit.Volume(torch.rand(6, 6, 6, generator=torch.Generator().manual_seed(0)))
    scene = _blob_scene(vol)
    toolkit.render(scene, method)
    if how == "tensor":
        vol.data[2, 3, 1] = float("nan")
    else:
        vol.data.numpy()[2, 3, 1] = float("inf")
    with pytest.raises(ValueError, match="volume data .* NaN or inf"):
        toolkit.render(scene, method)
    with pytest.raises(ValueError, match="NaN or inf"):
        toolkit.render(scene, "raycast", classification="pre")


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("shape", [(5, 7, 9), (32, 32, 32), (40, 64, 64)])
def test_numpy_writes_that_move_values_are_detected(dtype, shape):
    # flips and swaps keep the multiset of values: a plain sum of the words would miss them
    import numpy as np

    vol = toolkit.Volume(torch.rand(*shape, dtype=dtype, generator=torch.Generator().manual_seed(1)))
    arr = vol.data.numpy()
    before = arr.copy()
    far = min(1024, arr.size - 1)
    edits = [lambda: arr.__setitem__(slice(None), arr[:, :, ::-1].copy()),
             lambda: arr.__setitem__(slice(None), arr[::-1].copy()),
             lambda: arr.__setitem__(slice(None), arr[:, ::-1].copy()),
             lambda: arr.flat.__setitem__([3, far], arr.flat[[far, 3]]),
             lambda: arr.flat.__setitem__(-1, np.nextafter(arr.flat[-1], 2))]
    for edit in edits:
        version = vol._version()
        edit()
        vol.check_data()
        assert vol._version() != version
        arr[:] = before
        vol.check_data()


def test_all_finite_finds_a_nan_or_inf_in_any_chunk_and_any_layout():
    from toolkit.volume import all_finite

    data = torch.rand(6, 7, 5)
    assert all_finite(data, chunk=4) and all_finite(data.permute(2, 0, 1), chunk=4) and all_finite(data[:0])
    for index, bad in (((0, 0, 0), float("nan")), ((5, 6, 4), float("inf")), ((3, 2, 1), -float("inf"))):
        broken = data.clone()
        broken[index] = bad
        assert not all_finite(broken, chunk=4) and not all_finite(broken.permute(2, 0, 1), chunk=3)
