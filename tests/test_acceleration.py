"""Skipping and PARC give brute force's image with far fewer samples, and count what they saved."""
import pytest
import torch

import toolkit
from toolkit import acceleration
from toolkit.metrics import max_abs_diff

SPARSE = ["nested_shells", "small_blobs"]


def _scene(name, compositing="alpha", fov=None, size=48):
    scene = toolkit.scenes.load(name, size=size, width=48, fov=fov)
    return scene.replace(compositing=compositing)


def test_pyramid_bounds_every_cell():
    vol = toolkit.scenes.load("marschner_lobb", size=21).volume
    pyr = acceleration.pyramid(vol, block=4)
    d = vol.data
    # block (1, 2, 0) in z, y, x covers grid points z 4..8, y 8..12, x 0..4
    cell = d[4:9, 8:13, 0:5]
    assert pyr.mins[0][1, 2, 0] == pytest.approx(float(cell.min()))
    assert pyr.maxs[0][1, 2, 0] == pytest.approx(float(cell.max()))
    assert pyr.levels >= 3 and tuple(pyr.mins[-1].shape) == (1, 1, 1)
    assert pyr.maxs[-1].item() == pytest.approx(float(d.max()))
    assert acceleration.pyramid(vol, block=4) is pyr  # cached per volume


@pytest.mark.parametrize("name", SPARSE)
@pytest.mark.parametrize("skipping", ["octree", "distance"])
@pytest.mark.parametrize("compositing", ["alpha", "first_hit"])
def test_skipping_keeps_the_image_with_3x_fewer_samples(name, skipping, compositing, monkeypatch):
    op = toolkit.FirstHit(0.5) if compositing == "first_hit" else "alpha"
    # 64³: a run of samples after a leap is a fixed count, so the saving grows with resolution
    # (distance leaping saves 2.7x at 48³, 3.3x at 64³ on the shells). The structures' own reach:
    # without the cost rule that ends a small frame's stretch walk early (tested below)
    from toolkit.methods import _skipping
    monkeypatch.setattr(_skipping.DistanceSkipper, "leap_cost", 0)
    scene = _scene(name, op, size=64)
    brute = toolkit.render(scene, "raycast")
    fast = toolkit.render(scene, "raycast", skipping=skipping)
    assert max_abs_diff(brute.image, fast.image) <= 1 / 255
    assert fast.stats.samples * 3 <= brute.stats.samples
    assert fast.stats.counters["samples_skipped"] > 0 and "skipping" in fast.stats.stages


@pytest.mark.parametrize("fov", [None, 40.0])
def test_parc_bounds_rays_without_changing_the_image(fov, monkeypatch):
    # the octree's leaps between the bounds, which PARC's cost rules leave out (tests/test_parc.py)
    from toolkit.methods import _skipping, parc
    monkeypatch.setattr(parc, "PARC_LEAP_GAIN", 0)
    for name, options in (("small_blobs", {}), ("nested_shells", {"skipping": "octree", "block": 2})):
        scene = _scene(name, fov=fov)
        brute = toolkit.render(scene, "raycast")
        parc = toolkit.render(scene, "parc", **options)
        assert max_abs_diff(brute.image, parc.image) <= 1 / 255
        assert parc.stats.samples * 3 <= brute.stats.samples, name
        assert parc.stats.counters["rays_bounded_out"] > 0


def test_parc_alone_on_shells_still_saves_and_matches():
    scene = _scene("nested_shells")
    brute = toolkit.render(scene, "raycast")
    parc = toolkit.render(scene, "parc")
    assert max_abs_diff(brute.image, parc.image) <= 1 / 255
    assert parc.stats.samples < brute.stats.samples  # only the first and last surfaces bound a ray


def test_skipping_with_shading_cubic_filter_and_perspective():
    scene = toolkit.scenes.load("marschner_lobb", size=32, width=40, fov=35)
    for filt in ("trilinear", "cubic_bspline"):
        brute = toolkit.render(scene, "raycast", filter=filt)
        fast = toolkit.render(scene, "raycast", filter=filt, skipping="octree")
        assert max_abs_diff(brute.image, fast.image) <= 1 / 255
        assert fast.stats.samples < brute.stats.samples


def test_skipping_refuses_order_independent_operators():
    scene = _scene("small_blobs", "mip")
    with pytest.raises(ValueError, match="alpha and first_hit"):
        toolkit.render(scene, "raycast", skipping="octree")
    with pytest.raises(ValueError, match="alpha and first_hit"):
        toolkit.render(scene, "parc")
    with pytest.raises(ValueError, match="skipping"):
        toolkit.render(_scene("small_blobs"), "raycast", skipping="bsp")


def test_distance_field_is_a_safe_bound():
    scene = _scene("small_blobs")
    dist = acceleration.distance_field(scene.volume, scene.transfer, scene.compositing)
    occ = acceleration.occupancy(scene.volume, scene.transfer, scene.compositing, 1)[0]
    assert (dist[occ] == 0).all() and (dist[~occ] >= 0).all()
    # brute-force check on a few empty cells: no occupied cell is closer than the bound
    h = scene.volume.spacing[0]
    occ_pts = occ.nonzero().double() * h
    for cell in (~occ).nonzero()[::997][:20]:
        nearest = torch.linalg.vector_norm(occ_pts - cell.double() * h, dim=1).min()
        assert dist[tuple(cell)] <= nearest + 1e-9


@pytest.mark.parametrize("skipping", ["octree", "distance", "auto"])
def test_skipping_falls_back_to_brute_force_over_mostly_visible_volumes(skipping):
    """Where half the cells or more are visible, a structure cannot pay: any skipping falls back."""
    vol = toolkit.Volume(torch.linspace(0.3, 0.7, 8 ** 3).reshape(8, 8, 8))
    tf = toolkit.TransferFunction1D([(0.0, 0, 0, 0, 0), (1.0, 1, 1, 1, 0.3)])
    dense = toolkit.Scene(vol, tf, toolkit.Camera.orbit(vol, 30, 20, width=16, height=16))
    brute = toolkit.render(dense, "raycast")
    fell = toolkit.render(dense, "raycast", skipping=skipping)
    assert torch.equal(brute.image, fell.image) and fell.stats.samples == brute.stats.samples
    assert "skipping" not in fell.stats.stages and fell.stats.counters["skipping_fallback"] == 1
    sparse = toolkit.render(_scene("small_blobs"), "raycast", skipping=skipping)
    assert "skipping" in sparse.stats.stages and "skipping_fallback" not in sparse.stats.counters


@pytest.mark.parametrize("kind", ["OctreeSkipper", "DistanceSkipper"])
def test_skipping_stretches_lie_within_the_lattice(kind):
    """Each ray's stretch ``[k0, k1)`` lies within its lattice, and a ray that sees nothing (it
    misses the occupied box, or leaps past its last sample) gets an empty one (``k1 == k0``), so
    it takes no sample at all; the counters add up to the lattice."""
    from toolkit import reconstruction as rec
    from toolkit.methods import _skipping
    from toolkit.methods._rays import cast_rays
    scene = _scene("small_blobs", size=32)
    rays = cast_rays(scene.camera, scene.volume, 0.5 * scene.volume.min_spacing, dtype=torch.float64)
    skipper = getattr(_skipping, kind)(scene, rays, rec.halo_of("trilinear"), 2)
    counters = {}
    k0, k1 = skipper.interval(torch.arange(len(rays)), rays.count, counters)
    assert ((k0 >= 0) & (k0 <= k1) & (k1 <= rays.count)).all()
    empty = k0 == rays.count
    assert 0 < int(empty.sum()) < len(rays) and (k1[empty] == k0[empty]).all()
    assert counters["samples_skipped"] == int((rays.count - (k1 - k0)).sum())


@pytest.mark.parametrize("skipping", ["octree", "distance"])
def test_skipping_stretches_do_not_depend_on_the_workers(skipping):
    """The alpha fast path finds the stretches in one part on the calling thread: they lie within
    the lattice, the counters add up, and frames marched by 1 or 3 workers take the same samples and
    agree to 1e-6 (and within 1/255 of brute force)."""
    from toolkit.methods._rays import cast_rays
    from toolkit.methods.raycast.frame import spans
    from toolkit.methods.raycast.sources import make_skipper
    from toolkit.methods.raycast.options import RaycastOptions
    from toolkit.scene import RenderStats
    scene = _scene("small_blobs", size=32).replace(camera=toolkit.Camera.orbit(
        toolkit.scenes.load("small_blobs", size=32).volume, 30, 20, width=160, height=160))
    rays = cast_rays(scene.camera, scene.volume, 0.5 * scene.volume.min_spacing, dtype=torch.float64)
    skipper = make_skipper(scene, RaycastOptions(skipping=skipping), rays, RenderStats(), skipping)
    whole = {}
    k0, k1 = spans(skipper, rays, whole)
    assert ((k0 >= 0) & (k0 <= k1) & (k1 <= rays.count)).all()
    assert whole["samples_skipped"] == int((rays.count - (k1 - k0)).sum()) > 0
    one = toolkit.render(scene, "raycast", skipping=skipping, workers=1)
    three = toolkit.render(scene, "raycast", skipping=skipping, workers=3)
    brute = toolkit.render(scene, "raycast", workers=1)
    assert one.stats.samples == three.stats.samples
    assert max_abs_diff(one.image, three.image) < 1e-6
    assert max_abs_diff(three.image, brute.image) < 1 / 255
    assert three.stats.samples < brute.stats.samples / 3


@pytest.mark.parametrize("skipping", ["distance"])
def test_stretch_walk_ends_where_a_leap_costs_more_than_it_saves(skipping, monkeypatch):
    """The distance field's cost rule of the stretch walk (``LEAP_COST_SAMPLES``; the octree has none)
    only ends rays' walks earlier: fewer
    leaps, more samples, and the same frame (the samples it adds lie in empty space and add nothing;
    the float32 coordinates of a stretch's samples round by where it starts: 1e-4, as in
    tests/test_raycast.py), within 1/255 of brute force."""
    from toolkit.methods import _skipping
    scene = _scene("nested_shells", size=32)
    ruled = toolkit.render(scene, "raycast", skipping=skipping)
    monkeypatch.setattr(_skipping.DistanceSkipper, "leap_cost", 0)
    free = toolkit.render(scene, "raycast", skipping=skipping)
    brute = toolkit.render(scene, "raycast")
    assert ruled.stats.counters["leaps"] < free.stats.counters["leaps"]
    assert free.stats.samples < ruled.stats.samples < brute.stats.samples
    assert ruled.stats.samples * 2 <= brute.stats.samples  # the rule keeps most of the saving (2.4x here)
    assert max_abs_diff(ruled.image, free.image) < 1e-4
    assert max_abs_diff(ruled.image, brute.image) <= 1 / 255
