"""Scenes on real data shipped with installed packages: pyvista's frog tissues (labels, two-level
rendering, style transfer functions) and nilearn's MNI152 brain template (plain and fuzzy TFs)."""
from __future__ import annotations

import functools

import torch

from ..compositing import TwoLevel
from ..shading import BlinnPhong
from ..transfer import FuzzyTransferFunction, LabelTransferFunction, StyleTransferFunction, TransferFunction1D
from ..volume import Volume
from .catalogue import register

def _downsample(volume: Volume, size: int | None, *, labels: bool) -> Volume:
    """Stride the volume so its largest axis has at most ``size`` samples (nearest for labels,
    block means otherwise); spacing grows accordingly, the world box stays put."""
    if size is None or max(volume.shape) <= size:
        return volume
    f = -(-max(volume.shape) // size)  # ceil
    data = volume.data
    if labels:
        small = data[::f, ::f, ::f]
    else:
        small = torch.nn.functional.avg_pool3d(data[None, None], f, f, ceil_mode=True)[0, 0]
    return Volume(small.contiguous(), spacing=tuple(s * f for s in volume.spacing), origin=volume.origin,
                  labels=small.to(torch.int64) if labels else None, name=volume.name)


downsample = _downsample

# Frog tissues (pyvista's bundled labels): 0 background; colours per tissue, skin kept faint
FROG_TISSUES = {0: (0.0, 0.0, 0.0, 0.0), 1: (0.85, 0.65, 0.55, 0.01), 2: (0.95, 0.95, 0.85, 0.25), 3: (0.8, 0.2, 0.2, 0.3),
                4: (0.9, 0.5, 0.3, 0.2), 5: (0.6, 0.3, 0.5, 0.3), 6: (0.3, 0.6, 0.3, 0.3),
                7: (0.9, 0.8, 0.3, 0.3), 8: (0.4, 0.4, 0.9, 0.3), 9: (0.7, 0.4, 0.2, 0.3),
                10: (0.5, 0.8, 0.8, 0.3), 11: (0.9, 0.3, 0.6, 0.3), 12: (0.6, 0.6, 0.2, 0.3),
                13: (0.3, 0.3, 0.6, 0.3), 14: (0.8, 0.6, 0.9, 0.3), 15: (0.5, 0.2, 0.2, 0.3),
                16: (0.2, 0.5, 0.7, 0.3), 17: (0.7, 0.7, 0.7, 0.3)}


@functools.lru_cache(maxsize=1)
def _frog_source() -> tuple[torch.Tensor, tuple, tuple]:
    """The full-resolution frog labels ``(136, 470, 500)`` uint8, spacing and origin, read once per
    process (reading and converting the file takes about a second; three scenes share it)."""
    from ..io import frog_path, load as load_volume

    path = frog_path()
    if path is None:
        raise ValueError("the frog scenes need pyvista's bundled frog_tissues.vti, which was not found")
    vol = load_volume(path, name="frog")
    return vol.data.round().to(torch.uint8), vol.spacing, vol.origin


def _frog_labels(size: int | None) -> Volume:
    """The frog's tissue labels strided (nearest) to at most ``size`` samples on the longest axis
    (128 by default): ``data`` holds the label numbers as float32, ``labels`` the same as int64."""
    labels, spacing, origin = _frog_source()
    vol = Volume(labels.to(torch.float32), spacing=spacing, origin=origin, labels=labels.to(torch.int64),
                 name="frog")
    return _downsample(vol, 128 if size is None else size, labels=True)


@register("frog")
def _frog(size):
    """pyvista's frog tissue labels (128 on the longest axis) with a colour per tissue (label TF)."""
    vol = _frog_labels(size)
    tf = LabelTransferFunction(FROG_TISSUES, default=(0.8, 0.8, 0.8, 0.2))
    return vol, tf, {"background": (1.0, 1.0, 1.0)}


# The tissue numbers follow VTK's frog table (VTK's Frog examples; rendering each label alone shows the
# vessels, brain, heart, liver, lungs, skeleton and stomach where these names put them).
FROG_NAMES = {1: "blood", 2: "brain", 3: "duodenum", 4: "eye_retina", 5: "eye_white", 6: "heart", 7: "ileum",
              8: "kidney", 9: "intestine", 10: "liver", 11: "lung", 12: "nerve", 13: "skeleton", 14: "spleen",
              15: "stomach"}
# A made-up CT-like density per tissue for the two-level frog (the file holds labels only): bone
# densest, contrast-filled vessels next (as in a CT angiogram, where MIP shows them), soft organs in
# between, the air-filled lungs faint.
FROG_DENSITY = {1: 0.75, 2: 0.42, 3: 0.36, 4: 0.45, 5: 0.4, 6: 0.6, 7: 0.33, 8: 0.5, 9: 0.3, 10: 0.52,
                11: 0.12, 12: 0.45, 13: 1.0, 14: 0.55, 15: 0.38}
# two-level operators per tissue (slide 12): MIP for the vessels and a few compact organs (their
# densest core shows through what lies in front), alpha for the skeleton (the tissues carry no skin
# label, so the skeleton is the shell), average for the large organs as dim context
FROG_OPERATORS = {1: "mip", 2: "mip", 6: "mip", 8: "mip", 14: "mip", 13: "alpha",
                  3: "average", 4: "average", 5: "average", 7: "average", 9: "average", 10: "average",
                  11: "average", 12: "average", 15: "average"}


def frog_density_volume(vol: Volume, *, core: float = 0.1) -> Volume:
    """The frog for two-level rendering: ``value = density·(1 - core + core·depth)`` per tissue
    (:data:`FROG_DENSITY`), ``depth`` in [0, 1] the distance to the tissue's boundary over its largest,
    so each region has a profile to reduce (MIP finds the dense core, average the mean).

    Background voxels take the value of the nearest tissue voxel: at a tissue's edge the reconstructed
    value then stays that tissue's instead of falling toward 0 (which would drag a thin region's
    average into another tissue's colour). The two-level operator leaves the background out (label 0
    has no operator), so the filled values are never shown by it; render this volume with plain
    compositing and they are. ``vol``: the labels on the grid; returns a Volume on the same grid.
    """
    from scipy import ndimage

    lab = vol.labels.numpy()
    sampling = tuple(reversed(vol.spacing))  # (sz, sy, sx) for the [z, y, x] grid
    value = torch.zeros(vol.shape, dtype=torch.float64)
    for t, rho in FROG_DENSITY.items():
        inside = lab == t
        if not inside.any():
            continue
        # the distance transform on the tissue's bounding box (one voxel of margin, so every outside
        # voxel nearest to a tissue voxel is in it) instead of the whole grid, most of which is other
        # tissue or background
        box = tuple(slice(max(int(i.min()) - 1, 0), int(i.max()) + 2) for i in inside.nonzero())
        d = torch.from_numpy(ndimage.distance_transform_edt(inside[box], sampling=sampling))
        region = value[box]
        value[box] = torch.where(torch.from_numpy(inside[box]), rho * (1 - core + core * d / d.max()), region)
    background = lab == 0  # (the few voxels of labels beyond 15 stay 0: they have no operator either)
    if background.any() and not background.all():
        # the index (per axis) of each background voxel's nearest tissue voxel, whose value it takes
        nearest = ndimage.distance_transform_edt(background, return_distances=False, return_indices=True)
        value = value[tuple(torch.from_numpy(i) for i in nearest)]
    return Volume(value.to(torch.float32), spacing=vol.spacing, origin=vol.origin, labels=vol.labels,
                  name="frog_density")


# the density TF: lungs faint pink, soft tissue orange to brown, vessels red, bone ivory; opacities are
# per unit distance for the alpha-composited skeleton and final opacities for MIP / average regions
FROG_DENSITY_TF = [(0.0, 0.9, 0.6, 0.6, 0.0), (0.08, 0.95, 0.7, 0.7, 0.0), (0.12, 0.95, 0.7, 0.75, 0.15),
                   (0.25, 0.95, 0.75, 0.5, 0.2), (0.4, 0.9, 0.55, 0.25, 0.4), (0.58, 0.6, 0.3, 0.15, 0.6),
                   (0.65, 0.8, 0.1, 0.1, 0.9), (0.8, 0.95, 0.15, 0.1, 0.95), (0.86, 0.95, 0.92, 0.85, 0.6),
                   (1.0, 1.0, 0.97, 0.9, 0.8)]


@register("frog_two_level")
def _frog_two_level(size):
    """Two-level volume rendering of the frog (Hauser et al. 2001; slide 12) on a CT-like density
    (:func:`frog_density_volume`): each tissue's run of samples along a ray is composited by its own
    operator (:data:`FROG_OPERATORS`: MIP for vessels and compact organs, alpha for the skeleton,
    average for context), and the runs' results are alpha-composited front to back. Shaded, so the
    alpha-composited skeleton reads as a surface (MIP and average regions are not shaded)."""
    vol = frog_density_volume(_frog_labels(size))
    op = TwoLevel(per_label=dict(FROG_OPERATORS), default=None)  # the background is left out
    return vol, TransferFunction1D(FROG_DENSITY_TF), {"compositing": op, "background": (1.0, 1.0, 1.0),
                                                      "shading": BlinnPhong()}


# lit-sphere style per tissue (slide 13): the skeleton as chalk, the heart and vessels as metal, the
# digestive organs as toon, the rest (brain, lungs, ...) outlined by the contour style
FROG_STYLES = {13: "chalk", 1: "metal", 6: "metal", 3: "toon", 7: "toon", 9: "toon", 10: "toon", 15: "toon"}


def frog_body_volume(vol: Volume, sigma: float = 1.0) -> Volume:
    """The frog for style rendering: ``value`` = the tissue mask (label > 0) blurred by a Gaussian of
    ``sigma`` voxels, in [0, 1], so its 0.5 level is a smooth surface around the tissues whose
    gradient gives the normals the lit sphere is looked up by; the labels pick the style. Same grid."""
    from scipy import ndimage

    mask = (vol.labels > 0).numpy().astype("float64")
    value = torch.from_numpy(ndimage.gaussian_filter(mask, sigma, mode="constant"))
    return Volume(value.to(torch.float32), spacing=vol.spacing, origin=vol.origin, labels=vol.labels,
                  name="frog_body")


@register("frog_styles")
def _frog_styles(size):
    """Style transfer functions (Bruckner & Gröller 2007; slide 13): the frog's tissues as a smooth
    surface, each shaded by the lit-sphere (matcap) style of its label (:data:`FROG_STYLES`), looked
    up by the eye-space normal."""
    vol = frog_body_volume(_frog_labels(size))
    opacity = TransferFunction1D([(0.0, 1, 1, 1, 0.0), (0.3, 1, 1, 1, 0.0), (0.5, 1, 1, 1, 0.8), (1.0, 1, 1, 1, 0.8)])
    tf = StyleTransferFunction(opacity, styles=FROG_STYLES, default="contour")
    return vol, tf, {"background": (1.0, 1.0, 1.0)}


@register("mni_brain")
def _mni_brain(size):
    """The MNI152 T1 brain template (nilearn, 128 on the longest axis), shaded bone ramp."""
    from ..io import load as load_volume, mni152_path

    path = mni152_path()
    if path is None:
        raise ValueError("the mni_brain scene needs the MNI152 template from nilearn: "
                         "pip install -e '.[data]'")
    vol = _downsample(load_volume(path, name="mni_brain"), 128 if size is None else size, labels=False)
    tf = TransferFunction1D.from_colormap("bone", [(0.0, 0.0), (40.0, 0.0), (90.0, 0.02), (160.0, 0.08),
                                                   (255.0, 0.3)], range=(0.0, 255.0))
    return vol, tf, {"shading": BlinnPhong()}


# Tissue classes of the MNI152 T1 template (skull-stripped, values 0..255): its histogram peaks near
# 170 (grey matter) and 215 (white matter); CSF is the dark 30..90 range. (centre, half width, RGBA)
MNI_MATERIALS = {"csf": (55.0, 35.0, (0.3, 0.5, 1.0, 0.02)),
                 "grey_matter": (165.0, 30.0, (0.9, 0.45, 0.35, 0.12)),
                 "white_matter": (215.0, 25.0, (1.0, 0.95, 0.8, 0.35))}


@register("mni_brain_fuzzy")
def _mni_brain_fuzzy(size):
    """A fuzzy (material-mixture) TF on the MNI152 template (slide 29): CSF, grey and white matter as
    tent basis functions over the T1 value (:data:`MNI_MATERIALS`); a sample mixes its two strongest
    materials. Grey matter is kept translucent so the white matter shows through the cortex."""
    from ..io import load as load_volume, mni152_path

    path = mni152_path()
    if path is None:
        raise ValueError("the mni_brain_fuzzy scene needs the MNI152 template from nilearn: "
                         "pip install -e '.[data]'")
    vol = _downsample(load_volume(path, name="mni_brain"), 96 if size is None else size, labels=False)
    tf = FuzzyTransferFunction(list(MNI_MATERIALS.values()))
    return vol, tf, {"shading": BlinnPhong()}
