"""A file's voxel grid as an axis-aligned :class:`~toolkit.Volume`: flipped axes are flipped back
(every sample keeps its world position), a rotation is dropped with a warning."""
from __future__ import annotations

import warnings

import numpy as np
import torch

from ..volume import Volume

def _volume_from_affine(data_xyz: np.ndarray, affine: np.ndarray, source: str, name: str) -> Volume:
    """NIfTI-style data indexed ``[x, y, z]`` and a 4x4 index -> world affine."""
    w, h, d = data_xyz.shape
    data = np.ascontiguousarray(np.transpose(data_xyz, (2, 1, 0)))
    return _volume_from_axes(data, None, affine[:3, 3], affine[:3, :3], source, name)


def _volume_from_axes(data: np.ndarray, spacing, origin, axes, source: str, name: str,
                      labels: np.ndarray | None = None) -> Volume:
    """``data (D, H, W)``; ``axes (3, 3)`` whose column ``a`` is the world step of index axis ``a``
    (x, y, z), or None for the axis-aligned ``spacing``. Negative axes are flipped, rotations
    dropped with a warning."""
    origin = np.asarray(origin, dtype=np.float64).copy()
    if axes is None:
        axes = np.diag(np.asarray(spacing, dtype=np.float64))
    axes = np.asarray(axes, dtype=np.float64)
    norms = np.linalg.norm(axes, axis=0)
    if np.any(norms <= 0) or not np.all(np.isfinite(norms)):
        raise ValueError(f"{source}: degenerate voxel axes {axes.tolist()}")
    off = axes - np.diag(np.diag(axes))
    dims = (data.shape[2], data.shape[1], data.shape[0])
    if np.abs(off).max() > 1e-6 * norms.max():
        warnings.warn(f"{source}: the voxel grid is rotated relative to the world axes; the rotation "
                      f"is dropped (origin and spacings kept)", stacklevel=3)
        spacing = tuple(float(n) for n in norms)
    else:
        diag = np.diag(axes)
        flip = [a for a in range(3) if diag[a] < 0]
        for a in flip:  # index axis a (x=0, y=1, z=2) is data dimension 2 - a
            origin[a] += diag[a] * (dims[a] - 1)
            data = np.flip(data, axis=2 - a)
            if labels is not None:
                labels = np.flip(labels, axis=2 - a)
        spacing = tuple(float(abs(v)) for v in diag)
    data = np.ascontiguousarray(data)
    if data.dtype == np.float64:
        tensor = torch.from_numpy(data.copy())
    else:
        tensor = torch.from_numpy(data.astype(np.float32, copy=True))
    lab = None if labels is None else torch.from_numpy(np.ascontiguousarray(labels).astype(np.int64))
    return Volume(tensor, spacing=spacing, origin=tuple(float(v) for v in origin), labels=lab, name=name)
