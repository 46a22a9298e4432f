"""Where a benchmark's scenes come from: the catalogue by name, or a user's volume file resampled
to the run's size with a default transfer function from its histogram (or the user's)."""
from __future__ import annotations

import re
from pathlib import Path

import torch

#: the catalogue's orbit view, which own volumes and re-sized images use too
AZIMUTH, ELEVATION = 30.0, 20.0


def downsample(volume, size: int | None):
    """The catalogue's resampling to at most ``size`` samples on the largest axis (the world box
    stays put): block means, or nearest when the volume's values are its labels (the frog), where
    a mean would invent labels. Separate labels beside the values are not resampled (dropped)."""
    from .. import scenes as catalogue

    resample = getattr(catalogue, "downsample", None) or catalogue._downsample
    labels = volume.labels
    values_are_labels = labels is not None and torch.equal(labels.to(volume.data.dtype), volume.data)
    return resample(volume, size, labels=values_are_labels)


def shape_text(shape) -> str:
    return "×".join(map(str, shape))


class CatalogueScene:
    """A named scene of :mod:`toolkit.scenes`."""

    file_shape = None  # the catalogue's scenes are built at the size asked for

    def __init__(self, name: str):
        self.name = name

    def load(self, size: int | None, width: int):
        from .. import scenes as catalogue

        return catalogue.load(self.name, size=size, width=width)


class UserVolume:
    """A volume file benchmarked as its own scene: resampled to ``size`` samples on its largest
    axis, seen from the catalogue's orbit view, with ``transfer`` or a default from its histogram
    (``toolkit.scenes.from_volume`` where it exists, else a viridis ramp over its value range).

    ``file_shape`` is the file's ``(D, H, W)``; :func:`resampled_from` says whether a scene differs.
    """

    def __init__(self, path, transfer=None):
        from ..io import load as load_volume

        p = Path(path)
        self.name = re.sub(r"[^A-Za-z0-9_]+", "_", p.name.split(".")[0]) or "volume"
        self.volume = load_volume(p, name=self.name)
        self.file_shape = tuple(self.volume.shape)
        self.transfer = self._transfer(transfer)

    def _transfer(self, transfer):
        """``transfer`` (a transfer function or a ``--tf`` spec) or the histogram default, computed
        once on the file's volume so that every size of the run shows the same classification."""
        from .. import scenes as catalogue
        from ..transfer import TransferFunction1D

        from_volume = getattr(catalogue, "from_volume", None)
        if from_volume is not None:
            return from_volume(self.volume, transfer=transfer, width=8).transfer  # the TF only: the camera is ours
        if transfer is not None:
            return transfer
        lo, hi = self.volume.value_range
        span = (hi - lo) or 1.0
        return TransferFunction1D.from_colormap("viridis", [(lo, 0.0), (lo + 0.2 * span, 0.0), (lo + span, 0.3)],
                                                range=(lo, lo + span))

    def load(self, size: int | None, width: int):
        from ..camera import Camera
        from ..scene import Scene

        vol = downsample(self.volume, size)
        cam = Camera.orbit(vol, AZIMUTH, ELEVATION, width=width, height=width)
        return Scene(volume=vol, transfer=self.transfer, camera=cam, name=self.name)

    def describe(self, scene) -> str:
        """What the load did to the file, for the log: ``"frog: 136×470×500 resampled to 30×104×110"``."""
        shape = shape_text(scene.volume.shape)
        if resampled_from(self, scene) is None:
            return f"{self.name}: {shape} (the file's shape, not resampled)"
        return f"{self.name}: the file's {shape_text(self.file_shape)} resampled to {shape} (block means)"


def resampled_from(source, scene) -> tuple | None:
    """The file's shape when ``scene``'s volume is a resampling of it, else None."""
    shape = getattr(source, "file_shape", None)
    return shape if shape is not None and tuple(scene.volume.shape) != tuple(shape) else None


def scene_sources(config) -> list:
    """The sources of a run: the configured scene names (none by default when ``config.volume`` is
    set) and the volume file."""
    from .. import scenes as catalogue
    from .sweeps import default_scenes

    if config.scenes is not None:
        names = list(config.scenes)
    else:
        names = [] if config.volume else default_scenes()
    unknown = [n for n in names if n not in catalogue.names()]
    if unknown:
        raise ValueError(f"unknown scene(s) {', '.join(map(repr, unknown))}; available scenes: "
                         f"{', '.join(catalogue.names())}")
    sources = [CatalogueScene(n) for n in names]
    if config.volume:
        sources.append(UserVolume(config.volume, config.transfer))
    return sources


def with_width(scene, width: int):
    """``scene`` seen by the catalogue's orbit camera at ``width`` pixels."""
    from ..camera import Camera

    cam = scene.camera
    return scene.replace(camera=Camera.orbit(scene.volume, AZIMUTH, ELEVATION, width=width, height=width,
                                             fov=cam.fov))
