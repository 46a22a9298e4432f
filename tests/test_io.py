"""toolkit.io: volume files, pyvista conversion, PNG output, bundled data sets."""
from __future__ import annotations

import numpy as np
import pytest
import torch

import toolkit
from toolkit import io as tio

pv = pytest.importorskip("pyvista")

ALL_FORMATS = (".vti", ".vtk", ".mha", ".mhd", ".nrrd", ".nhdr", ".nii", ".nii.gz")


def small_volume(dtype=torch.float32) -> toolkit.Volume:
    """A non-cubic (D, H, W) = (3, 4, 5) volume whose values name their index, so that any axis
    order mistake shows: data[i, j, k] = 100 i + 10 j + k (+ a fraction to exercise floats)."""
    i, j, k = torch.meshgrid(torch.arange(3), torch.arange(4), torch.arange(5), indexing="ij")
    data = (100 * i + 10 * j + k).to(dtype) + 0.25
    labels = (i + j + k) % 3
    return toolkit.Volume(data, spacing=(1.0, 2.0, 4.0), origin=(10.0, -3.0, 0.5), labels=labels,
                          name="tiny")


def test_vti_round_trip_keeps_everything(tmp_path):
    vol = small_volume()
    path = tio.save(vol, tmp_path / "tiny.vti")
    back = tio.load(path)
    assert back.shape == (3, 4, 5) and back.dims == (5, 4, 3)
    assert torch.equal(back.data, vol.data)
    assert back.data.dtype == torch.float32
    assert back.spacing == vol.spacing and back.origin == vol.origin
    assert back.labels is not None and torch.equal(back.labels, vol.labels)
    assert back.name == "tiny"


@pytest.mark.parametrize("ending", ALL_FORMATS)
def test_round_trip_every_format(tmp_path, ending):
    # the fastest axis has 5 (<= 9) samples: VTK's own NRRD reader would take it for vector
    # components; ours must not
    vol = small_volume()
    back = tio.load(tio.save(vol, tmp_path / f"tiny{ending}"))
    assert back.shape == vol.shape
    assert torch.equal(back.data, vol.data)
    assert back.spacing == pytest.approx(vol.spacing)
    assert back.origin == pytest.approx(vol.origin)


@pytest.mark.parametrize("ending", [".vti", ".nrrd", ".nii.gz", ".mha"])
def test_float64_stays_float64(tmp_path, ending):
    vol = small_volume(torch.float64)
    back = tio.load(tio.save(vol, tmp_path / f"tiny{ending}"))
    assert back.data.dtype == torch.float64
    assert torch.equal(back.data, vol.data)


def test_to_pyvista_places_samples_at_their_world_points():
    vol = small_volume()
    image = tio.to_pyvista(vol)
    assert tuple(image.dimensions) == vol.dims
    points = np.asarray(image.points)
    values = np.asarray(image.point_data["values"])
    w, h, _ = vol.dims
    sx, sy, sz = vol.spacing
    for i, j, k in [(0, 0, 0), (2, 1, 0), (1, 3, 4), (2, 3, 4), (0, 2, 3)]:
        pid = k + j * w + i * w * h  # VTK: x fastest
        expected = np.array(vol.origin) + np.array([k * sx, j * sy, i * sz])
        np.testing.assert_allclose(points[pid], expected)
        assert values[pid] == float(vol.data[i, j, k])
    # and the whole grid agrees with Volume.grid_points
    np.testing.assert_allclose(points, vol.grid_points().reshape(-1, 3).numpy())
    # the docstring's worked example: data[2, 1, 0] sits at (10, 2, 8) for origin (10, 0, 0)
    ex = toolkit.Volume(torch.zeros(3, 4, 5), spacing=(1, 2, 4), origin=(10, 0, 0))
    np.testing.assert_allclose(tio.to_pyvista(ex).points[0 + 1 * 5 + 2 * 20], (10, 2, 8))


def test_from_pyvista_inverts_to_pyvista():
    vol = small_volume()
    back = tio.from_pyvista(tio.to_pyvista(vol))
    assert torch.equal(back.data, vol.data) and torch.equal(back.labels, vol.labels)
    assert back.spacing == vol.spacing and back.origin == vol.origin and back.name == vol.name


def test_from_pyvista_rejects_vectors_and_reads_cell_data():
    image = pv.ImageData(dimensions=(3, 3, 3))
    image.point_data["vec"] = np.zeros((27, 3), dtype=np.float32)
    with pytest.raises(ValueError, match="3 components"):
        tio.from_pyvista(image)
    cells = pv.ImageData(dimensions=(4, 3, 2), spacing=(1.0, 2.0, 3.0))
    cells.cell_data["c"] = np.arange(3 * 2 * 1, dtype=np.float32)
    vol = tio.from_pyvista(cells)
    assert vol.dims == (3, 2, 1)
    assert vol.origin == pytest.approx((0.5, 1.0, 1.5))


def test_flipped_nifti_keeps_world_positions(tmp_path):
    nib = pytest.importorskip("nibabel")
    rng = np.random.default_rng(0)
    data_xyz = rng.random((5, 4, 3)).astype(np.float32)
    affine = np.diag([-1.0, 2.0, 4.0, 1.0])
    affine[:3, 3] = (10.0, -3.0, 0.5)
    nib.save(nib.Nifti1Image(data_xyz, affine), str(tmp_path / "flip.nii.gz"))
    vol = tio.load(tmp_path / "flip.nii.gz")
    assert vol.spacing == (1.0, 2.0, 4.0)
    # voxel (x=1, y=2, z=0) lies at affine @ (1, 2, 0, 1) = (9, 1, 0.5)
    index = vol.world_to_index(torch.tensor([9.0, 1.0, 0.5], dtype=torch.float64))
    k, j, i = (int(round(float(v))) for v in index)
    assert float(vol.data[i, j, k]) == pytest.approx(float(data_xyz[1, 2, 0]))


def test_frog_path_loads_with_the_right_shape():
    path = tio.frog_path()
    assert path is not None and path.is_file() and path.name == "frog_tissues.vti"
    frog = tio.load(path)
    assert frog.dims == (500, 470, 136)
    assert frog.shape == (136, 470, 500)
    assert frog.spacing == (1.0, 1.0, 1.5)


def test_mni152_path_is_a_nifti_file_or_none():
    path = tio.mni152_path()
    if path is None:
        pytest.skip("nilearn (with its bundled MNI152 template) is not installed")
    assert path.is_file() and path.name.endswith((".nii.gz", ".nii"))
    assert "t1" in path.name.lower()


def test_missing_file_and_unsupported_types_raise_value_error(tmp_path):
    missing = tmp_path / "nope.vti"
    with pytest.raises(ValueError, match="nope.vti"):
        tio.load(missing)
    with pytest.raises(FileNotFoundError):
        tio.load(missing)
    (tmp_path / "a.txt").write_text("hello")
    with pytest.raises(ValueError, match=r"a\.txt.*supported"):
        tio.load(tmp_path / "a.txt")
    with pytest.raises(ValueError, match="supported"):
        tio.save(small_volume(), tmp_path / "out.png")
    (tmp_path / "bad.nrrd").write_bytes(b"not a nrrd file\n\n")
    with pytest.raises(ValueError, match="bad.nrrd"):
        tio.load(tmp_path / "bad.nrrd")


def test_save_png_writes_8bit_rgb_with_row_0_on_top(tmp_path):
    from PIL import Image

    img = torch.zeros(4, 6, 3)
    img[0, :, 0] = 1.0          # top row red
    img[3, 5] = 0.5             # bottom-right grey
    img[1, 1] = torch.tensor([2.0, -1.0, 0.25])  # clamped
    path = tio.save_png(img, tmp_path / "sub" / "x.png")
    back = np.asarray(Image.open(path))
    assert back.shape == (4, 6, 3) and back.dtype == np.uint8
    assert tuple(back[0, 2]) == (255, 0, 0)
    assert tuple(back[3, 5]) == (128, 128, 128)
    assert tuple(back[1, 1]) == (255, 0, 64)
    grey = tio.save_png(torch.full((2, 3), 1.0), tmp_path / "grey.png")
    assert np.asarray(Image.open(grey)).shape == (2, 3, 3)
    with pytest.raises(ValueError, match=r"\(H, W, 3\)"):
        tio.save_png(torch.zeros(2, 3, 5), tmp_path / "bad.png")


def test_save_image_grid_tiles_images(tmp_path):
    from PIL import Image

    images = [torch.rand(8, 10, 3) for _ in range(3)]
    path = tio.save_image_grid(images, tmp_path / "grid.png", columns=2, pad=2, titles=["a", "b", "c"])
    w, h = Image.open(path).size
    assert (w, h) == (2 * (10 + 2) + 2, 2 * (8 + 12 + 2) + 2)
    with pytest.raises(ValueError):
        tio.save_image_grid([], tmp_path / "none.png")
