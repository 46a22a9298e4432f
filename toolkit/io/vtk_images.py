"""VTK image data: volumes to and from ``pyvista.ImageData``, and VTK's readers run with their
console output captured (what they report becomes the one-line error)."""
from __future__ import annotations

import contextlib
import os
import re
import sys
import warnings
from pathlib import Path

import numpy as np
import torch

from ..volume import Volume
from .orientation import _volume_from_axes

#: point-data array names that :func:`to_pyvista` writes and :func:`from_pyvista` reads back
VALUES_ARRAY = "values"
LABELS_ARRAY = "labels"
NAME_FIELD = "volume_name"


_ANSI = re.compile(r"\x1b\[[0-9;]*m")


@contextlib.contextmanager
def _captured_output():
    """Capture what C++ code writes to the process's stdout/stderr (VTK's logger, MetaIO's
    messages) and what pyvista echoes through Python logging and warnings while a reader runs.
    Yields a list that holds the captured text once the block ends."""
    import logging
    import tempfile

    captured: list[str] = []
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):
            stream.flush()
    saved = [os.dup(1), os.dup(2)]
    previous = logging.root.manager.disable
    with tempfile.TemporaryFile() as tmp:
        os.dup2(tmp.fileno(), 1)
        os.dup2(tmp.fileno(), 2)
        logging.disable(logging.CRITICAL)
        try:
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always")
                yield captured
        finally:
            for stream in (sys.stdout, sys.stderr):
                with contextlib.suppress(Exception):
                    stream.flush()
            os.dup2(saved[0], 1)
            os.dup2(saved[1], 2)
            for fd in saved:
                os.close(fd)
            logging.disable(previous)
            tmp.seek(0)
            captured.append(tmp.read().decode("utf-8", "replace"))
            captured.extend(str(w.message) for w in caught)


def _reader_error(text: str) -> str | None:
    """The first error a VTK / MetaIO reader reported in its captured output, or None."""
    for line in _ANSI.sub("", text).splitlines():
        line = line.strip()
        if "ERR|" in line:
            return line.split("ERR|", 1)[1].split("): ", 1)[-1].strip()
        low = line.lower()
        if line and ("error" in low or "cannot" in low or "failed" in low or "not read" in low):
            return line
    return None


def _read_with_vtk(p: Path):
    """``pyvista.read(p)`` with the readers' console output captured; a reported error raises."""
    import pyvista

    with _captured_output() as out:
        try:
            image = pyvista.read(str(p))
        except Exception as exc:
            image, failure = None, exc
        else:
            failure = None
    error = _reader_error("\n".join(out))
    if failure is not None or error is not None:
        reason = error or f"{type(failure).__name__}: {failure}"
        raise ValueError(f"cannot read {str(p)!r}: {reason}")
    return image


def from_pyvista(image, *, array: str | None = None, name: str | None = None,
                 _source: str = "image", _default_name: str = "volume") -> Volume:
    """A :class:`~toolkit.Volume` from a ``pyvista.ImageData`` (or a ``vtkImageData``).

    Point data is used as is (samples are grid points); an image with cell data only is read as
    samples at the cell centres (``dims - 1`` samples, origin moved by half a spacing).
    """
    import pyvista

    if not isinstance(image, pyvista.ImageData):
        try:
            image = pyvista.wrap(image)
        except Exception:
            pass
    if not isinstance(image, pyvista.ImageData):
        raise ValueError(f"{_source}: expected image data (a regular grid), got {type(image).__name__}")
    dims = tuple(int(n) for n in image.dimensions)
    spacing = tuple(float(s) for s in image.spacing)
    origin = np.asarray(image.origin, dtype=np.float64)
    arrays, where = image.point_data, "point"
    if len(arrays.keys()) == 0 and len(image.cell_data.keys()) > 0:
        arrays, where = image.cell_data, "cell"
        dims = tuple(max(n - 1, 1) for n in dims)
        origin = origin + 0.5 * np.asarray(spacing) * (np.asarray(image.dimensions) > 1)
    keys = list(arrays.keys())
    if not keys:
        raise ValueError(f"{_source}: the image holds no scalar arrays")
    if array is None:
        active = image.active_scalars_name
        candidates = [k for k in keys if k != LABELS_ARRAY] or keys
        array = active if active in keys and active != LABELS_ARRAY else candidates[0]
    elif array not in keys:
        raise ValueError(f"{_source}: no {where} array {array!r}; arrays: {', '.join(keys)}")
    values = np.asarray(arrays[array])
    if values.ndim > 1 and values.shape[1] != 1:
        raise ValueError(f"{_source}: array {array!r} has {values.shape[1]} components; "
                         f"only scalar volumes are supported")
    w, h, d = dims
    data = values.reshape(d, h, w)  # x fastest: C order (z, y, x)
    labels = None
    if LABELS_ARRAY in keys and array != LABELS_ARRAY:
        lab = np.asarray(arrays[LABELS_ARRAY])
        if lab.size == data.size and not np.issubdtype(lab.dtype, np.floating):
            labels = lab.reshape(d, h, w).astype(np.int64)
    if name is None:
        stored = image.field_data.get(NAME_FIELD) if hasattr(image, "field_data") else None
        name = str(np.asarray(stored).ravel()[0]) if stored is not None and np.asarray(stored).size \
            else _default_name
    direction = np.asarray(getattr(image, "direction_matrix", np.eye(3)), dtype=np.float64)
    axes = direction * np.asarray(spacing)[None, :]  # columns: world step of one index along x, y, z
    return _volume_from_axes(data, None, origin, axes, _source, name, labels=labels)


def to_pyvista(volume: Volume, *, include_labels: bool = True):
    """The volume as a ``pyvista.ImageData``: dimensions ``(W, H, D)``, its spacing and origin, point
    array ``"values"`` (the data, x fastest, same dtype) set active, ``"labels"`` when the volume has
    labels, and the name in field data. ``from_pyvista(to_pyvista(v))`` reproduces ``v`` exactly."""
    import pyvista

    if not isinstance(volume, Volume):
        raise ValueError(f"volume must be a toolkit.Volume, got {type(volume).__name__}")
    image = pyvista.ImageData(dimensions=volume.dims, spacing=volume.spacing, origin=volume.origin)
    image.point_data[VALUES_ARRAY] = volume.data.detach().cpu().contiguous().numpy().ravel()
    if include_labels and volume.labels is not None:
        labels = volume.labels.detach().cpu().to(torch.int32).contiguous()
        image.point_data[LABELS_ARRAY] = labels.numpy().ravel()
    image.set_active_scalars(VALUES_ARRAY)
    image.field_data[NAME_FIELD] = np.array([volume.name])
    return image
