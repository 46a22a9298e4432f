"""PARC's object-order pass: only the shell blocks are projected, the depth buffers still bound
every ray, only covered pixels are cast, and the chunking never changes the image."""
import pytest
import torch

import toolkit
from toolkit.methods import _rays, parc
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


def _banded_matches_one_band(monkeypatch, scene, **options):
    """The frame cast in bands of a few rows is the one-band frame bit for bit, same counters."""
    one = toolkit.render(scene, "parc", **options)
    monkeypatch.setattr(parc, "ONE_BAND_PIXELS", 0)
    monkeypatch.setattr(parc, "BAND_PIXELS", 5 * scene.camera.width)   # bands of 5 rows (the last shorter)
    monkeypatch.setattr(parc, "SCATTER_PIXELS", 64)                     # many scatters per band too
    banded = toolkit.render(scene, "parc", **options)
    assert torch.equal(one.image, banded.image) and torch.equal(one.alpha, banded.alpha)
    assert (one.depth is None) == (banded.depth is None)
    if one.depth is not None:
        assert torch.equal(one.depth, banded.depth)
    assert one.stats.samples == banded.stats.samples > 0
    for k in ("rays", "pixels_covered", "rays_bounded_out", "blocks_projected"):
        assert one.stats.counters[k] == banded.stats.counters[k], k
    return one


@pytest.mark.parametrize("fov", [None, 40.0])
def test_bands_of_rows_give_the_one_band_frame(monkeypatch, fov):
    scene = _scene("small_blobs", fov, width=33)
    _banded_matches_one_band(monkeypatch, scene)
    # (at step 0.25 the distance leaps run between PARC's bounds: see test_skipping_in_parc_only_where_it_pays)
    _banded_matches_one_band(monkeypatch, scene.replace(shading=toolkit.BlinnPhong()), skipping="distance",
                             step=0.25)
    _banded_matches_one_band(monkeypatch, scene.replace(compositing="first_hit"))
    centre = scene.volume.center.tolist()
    inside = _scene("gaussian_blob", size=24, width=24, eye=centre, target=[c + 1.0 for c in centre], fov=70.0)
    _banded_matches_one_band(monkeypatch, inside)


def test_banded_depth_buffers_are_the_whole_images_rows(monkeypatch):
    scene = _scene("nested_shells", 40.0, width=29)
    near, far, n = parc.depth_bounds(scene, 4, 0)
    fp = parc.block_footprints(scene, 4, 0)
    monkeypatch.setattr(parc, "SCATTER_PIXELS", 50)   # scatters of a few blocks each
    for r0, r1 in ((0, 29), (0, 3), (7, 19), (28, 29)):
        n_, f_ = parc.depth_buffers(scene.camera, fp, (r0, r1))
        assert torch.equal(n_, near[r0 * 29:r1 * 29]) and torch.equal(f_, far[r0 * 29:r1 * 29])
        n_, f_, m = parc.depth_bounds(scene, 4, 0, rows=(r0, r1))
        assert m == n == len(fp.near) and torch.equal(n_, near[r0 * 29:r1 * 29])


def test_a_banded_frame_checks_the_whole_frames_work_first(monkeypatch):
    scene = _scene("small_blobs", 30.0, width=30)
    samples = toolkit.render(scene, "parc").stats.samples
    monkeypatch.setattr(parc, "ONE_BAND_PIXELS", 0)
    monkeypatch.setattr(parc, "BAND_PIXELS", 4 * 30)
    monkeypatch.setattr(_rays, "RAY_SHARE", 1)   # the frame's total binds, not one ray's share
    assert toolkit.render(scene, "parc", max_samples=samples).stats.samples == samples
    marched = []
    monkeypatch.setattr(parc.Canvas, "march", lambda *a, **k: marched.append(1))
    with pytest.raises(ValueError, match="max_samples"):
        toolkit.render(scene, "parc", max_samples=samples - 1)
    assert not marched   # refused before any band was marched


def test_skipping_in_parc_only_where_it_pays():
    """Within PARC's bounds the leaps can remove at most a block's diagonal of empty samples at each
    end of a ray (``leap_gain``): below ``PARC_LEAP_GAIN`` and for the octree (PARC's own blocks)
    PARC falls back to its bounds alone, same image and samples; above it the distance field
    leaps, fewer samples, image within 1/255."""
    from toolkit.methods import parc
    scene = _scene("small_blobs", width=40)
    assert parc.leap_gain(scene.volume, parc.ParcOptions()) < parc.PARC_LEAP_GAIN
    assert parc.leap_gain(scene.volume, parc.ParcOptions(step=0.25)) >= parc.PARC_LEAP_GAIN
    for options in ({"skipping": "distance"}, {"skipping": "auto"}, {"skipping": "octree", "step": 0.25}):
        step = options.get("step", 0.5)
        bare = toolkit.render(scene, "parc", step=step)
        fell = toolkit.render(scene, "parc", **options)
        assert fell.stats.counters["skipping_fallback"] == 1, options
        assert fell.stats.samples == bare.stats.samples and torch.equal(fell.image, bare.image), options
    bare = toolkit.render(scene, "parc", step=0.25)
    leapt = toolkit.render(scene, "parc", step=0.25, skipping="distance")
    assert "skipping_fallback" not in leapt.stats.counters
    assert leapt.stats.samples < bare.stats.samples and leapt.stats.counters["samples_skipped"] > 0
    assert (leapt.image - bare.image).abs().max() <= 1 / 255
