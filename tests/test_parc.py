"""PARC's object-order pass: only the shell blocks are projected, the depth buffers still bound
every ray, only covered pixels are cast, and the chunking never changes the image."""
import pytest
import torch

import toolkit
from toolkit.methods import parc
from toolkit.metrics import max_abs_diff


def _scene(name="small_blobs", fov=None, size=32, width=32, **camera):
    scene = toolkit.scenes.load(name, size=size, width=width, fov=fov)
    if camera:
        scene = scene.replace(camera=toolkit.Camera.look_at(width=width, height=width, **camera))
    return scene


def test_shell_blocks_drop_the_interior_of_a_solid_ball():
    z, y, x = torch.meshgrid(*(torch.arange(12.0) - 5.5,) * 3, indexing="ij")
    ball = z * z + y * y + x * x <= 25
    shell = parc.shell_blocks(ball)
    assert bool((shell <= ball).all()) and 0 < int(shell.sum()) < int(ball.sum()) // 2
    # exactly the occupied blocks with an empty (or outside) face neighbour
    p = torch.nn.functional.pad(ball, [1] * 6, value=False)
    exposed = torch.zeros_like(ball)
    for dim in range(3):
        for shift in (0, 2):
            exposed |= ~p.narrow(dim, shift, 12).narrow((dim + 1) % 3, 1, 12).narrow((dim + 2) % 3, 1, 12)
    assert torch.equal(shell, ball & exposed)
    full = torch.ones(2, 3, 5, dtype=torch.bool)   # every block touches the grid's border
    assert torch.equal(parc.shell_blocks(full), full)
    assert int(parc.shell_blocks(torch.ones(3, 4, 5, dtype=torch.bool)).sum()) == 3 * 4 * 5 - 1 * 2 * 3


@pytest.mark.parametrize("fov", [None, 40.0])
@pytest.mark.parametrize("name", ["small_blobs", "nested_shells", "gaussian_blob"])
def test_shell_bounds_equal_the_image_of_all_blocks(monkeypatch, name, fov):
    scene = _scene(name, fov)
    near, far, n_shell = parc.depth_bounds(scene, 4, 0)
    shell = toolkit.render(scene, "parc")
    monkeypatch.setattr(parc, "_in_front", lambda scene: False)   # project every occupied block
    near_all, far_all, n_all = parc.depth_bounds(scene, 4, 0)
    every = toolkit.render(scene, "parc")
    assert n_shell <= n_all
    covered = torch.isfinite(near_all)
    assert torch.equal(torch.isfinite(near), covered)
    # the shell's buffers are no looser than all blocks', and the image is the same bit for bit
    assert bool((near[covered] >= near_all[covered]).all()) and bool((far[covered] <= far_all[covered]).all())
    assert torch.equal(shell.image, every.image)
    assert shell.stats.samples <= every.stats.samples


def test_a_camera_inside_the_occupied_region_falls_back_to_every_block():
    scene = _scene("gaussian_blob", size=24, width=24)
    centre = scene.volume.center.tolist()
    inside = _scene("gaussian_blob", size=24, width=24, eye=centre, target=[c + 1.0 for c in centre], fov=70.0)
    assert not parc._in_front(inside) and parc._in_front(scene)
    brute = toolkit.render(inside, "raycast")
    fast = toolkit.render(inside, "parc")
    assert max_abs_diff(brute.image, fast.image) <= 1 / 255
    assert float(brute.alpha.max()) > 0.05   # the view from inside does see the blob


def test_only_covered_pixels_are_cast_and_chunking_keeps_the_image():
    scene = _scene("small_blobs", fov=30.0, width=40)
    one = toolkit.render(scene, "parc", workers=1)
    two = toolkit.render(scene, "parc", workers=2)
    tiny = toolkit.render(scene, "parc", workers=2, chunk_rays=7)
    assert torch.equal(one.image, two.image) and torch.equal(one.image, tiny.image)
    c = one.stats.counters
    assert c["rays"] + c["rays_bounded_out"] == 40 * 40
    assert c["rays"] <= c["pixels_covered"] < 40 * 40
    assert one.stats.samples == two.stats.samples == tiny.stats.samples


def test_balanced_chunks_give_each_worker_several():
    opts = parc.ParcOptions(workers=2)
    assert parc.balanced_chunk(20000, opts) == 5000                            # 2 chunks per worker
    assert parc.balanced_chunk(200000, opts) == opts.chunk_rays               # never above the option
    assert parc.balanced_chunk(20000, parc.ParcOptions(workers=1)) == opts.chunk_rays
    assert parc.balanced_chunk(3, opts) == 1
