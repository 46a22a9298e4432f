"""The sheets' axis: the volume axis most parallel to the view, and the slices per sheet."""
from __future__ import annotations

import torch

from .options import SplatOptions


def major_axis(camera, volume) -> tuple[int, bool]:
    """The volume axis (0 = x, 1 = y, 2 = z) most parallel to the view in index space (the view
    direction divided by the spacing: the slices a ray crosses most often; for isotropic spacing
    Westover's world-space rule), and whether the view runs along it in the positive direction
    (perspective: the direction from the eye to the volume's centre)."""
    view = torch.tensor(camera.forward, dtype=torch.float64) if camera.orthographic \
        else volume.center - torch.tensor(camera.eye, dtype=torch.float64)
    axis = int((view / torch.tensor(volume.spacing, dtype=torch.float64)).abs().argmax())
    return axis, float(view[axis]) > 0


def _slices_per_sheet(opts: SplatOptions, volume, axis: int) -> int:
    """Voxel slices in one axis-aligned sheet: ``round(thickness·min_spacing/spacing_axis) >= 1``."""
    thickness = 1.0 if opts.sheet_thickness is None else float(opts.sheet_thickness)
    return max(1, int(round(thickness * volume.min_spacing / volume.spacing[axis])))
