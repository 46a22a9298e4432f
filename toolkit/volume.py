"""The sampled scalar field, its world coordinates, and a cache of derived fields."""
from __future__ import annotations

from typing import Callable, Hashable

import torch

from ._validate import as_world_lengths, as_world_point

Field = Callable[[torch.Tensor], torch.Tensor]


class Volume:
    """A scalar field sampled on a regular grid.

    ``data`` is a ``(D, H, W)`` tensor indexed ``[z, y, x]``. Samples are grid points, as in VTK image
    data (``dimensions = (W, H, D)``): sample ``[i, j, k]`` sits at world position
    ``origin + (k*sx, j*sy, i*sz)`` for ``spacing = (sx, sy, sz)``, so the bounding box runs from
    ``origin`` to ``origin + ((W-1)*sx, (H-1)*sy, (D-1)*sz)``.

    Worked example: ``Volume(torch.zeros(3, 4, 5), spacing=(1, 2, 4), origin=(10, 0, 0))`` has
    ``dims == (5, 4, 3)``; sample ``data[2, 1, 0]`` sits at world ``(10, 2, 8)``; the box is
    ``(10, 0, 0) .. (14, 6, 8)``; and ``world_to_index((12.0, 3.0, 4.0))`` is ``(2.0, 1.5, 1.0)`` in
    (x, y, z) index order, i.e. halfway between ``data[1, 1, 2]`` and ``data[1, 2, 2]``.

    Args:
        data: ``(D, H, W)`` real tensor or array; stored as float32 (float64 stays float64).
        spacing: world distance between samples along x, y, z; all > 0.
        origin: world position of ``data[0, 0, 0]``.
        field: optional analytic field, world points ``(..., 3)`` -> values ``(...)``; the reference
            method samples it instead of reconstructing from the grid.
        labels: optional ``(D, H, W)`` integer segmentation on the same grid (label 0 = background).
        name: a label for reports.

    Derived fields that do not depend on the view (gradients, classified volumes, pyramids) live in
    :meth:`cached`, keyed by what they depend on and dropped when ``data`` or ``labels`` change.

    Ownership and changes: a NumPy array (or any non-tensor) is copied, so later writes to the
    caller's array do not reach the volume; a tensor is used as is (no copy for a contiguous float32
    or float64 tensor), and in-place tensor edits (``vol.data += 1``, ``vol.data[0] = 0``, also on
    the caller's tensor) bump its version counter, which drops the cache at the next lookup. Writes
    through a NumPy view of a CPU tensor (``vol.data.numpy()[...] = ...``) bypass that counter:
    :meth:`check_data`, which :func:`toolkit.render` calls before every frame, compares a
    fingerprint of the bytes (:func:`fingerprint`: row and column sums of the words, outside the
    frame time) and drops the cache when they changed. It also refuses data that has turned NaN or
    inf since construction (checked once per data version).
    """

    def __init__(self, data, spacing=(1.0, 1.0, 1.0), origin=(0.0, 0.0, 0.0), *,
                 field: Field | None = None, labels=None, name: str = "volume"):
        if not isinstance(data, torch.Tensor):
            # own the samples: a float32 array would otherwise be shared, and NumPy writes to it
            # would leave the derived-field cache stale
            try:
                import numpy as np

                data = np.array(data, copy=True)
            except (ImportError, TypeError, ValueError):
                pass
            data = torch.as_tensor(data)
        if data.dim() != 3:
            raise ValueError(f"data must be a 3-D (D, H, W) tensor, got shape {tuple(data.shape)}")
        if data.numel() == 0:
            raise ValueError(f"data must not be empty, got shape {tuple(data.shape)}")
        if data.is_complex() or data.dtype == torch.bool:
            raise ValueError(f"data must be real-valued, got dtype {data.dtype}")
        if data.dtype != torch.float64:
            data = data.to(torch.float32)
        if not torch.isfinite(data).all():
            raise ValueError("data contains NaN or inf values")
        self.data = data.contiguous()
        self.spacing = as_world_lengths(spacing, "spacing")
        self.origin = as_world_point(origin, "origin")
        if field is not None and not callable(field):
            raise ValueError("field must be callable: world points (..., 3) -> values (...)")
        self.field = field
        if labels is not None:
            labels = labels if isinstance(labels, torch.Tensor) else torch.tensor(labels)
            if tuple(labels.shape) != tuple(self.data.shape):
                raise ValueError(f"labels must have the data's shape {tuple(self.data.shape)}, "
                                 f"got {tuple(labels.shape)}")
            if labels.is_floating_point() or labels.is_complex():
                raise ValueError("labels must be an integer tensor")
            labels = labels.to(torch.int64).contiguous()
        self.labels = labels
        self.name = name
        self._cache: dict[Hashable, object] = {}
        self._edits = 0  # changes found by check_data that the version counters missed
        self._cache_version = self._version()
        self._fingerprint = self._checksum()

    # -- geometry -----------------------------------------------------------------------------
    @property
    def shape(self) -> tuple[int, int, int]:
        """``(D, H, W)``."""
        return tuple(self.data.shape)

    @property
    def dims(self) -> tuple[int, int, int]:
        """``(W, H, D)``: the sample counts along x, y, z (VTK's dimensions)."""
        d, h, w = self.data.shape
        return (w, h, d)

    @property
    def min_spacing(self) -> float:
        return min(self.spacing)

    @property
    def bounds(self) -> tuple[torch.Tensor, torch.Tensor]:
        """World box ``(lo, hi)``, each ``(3,)`` float64, x/y/z order."""
        lo = torch.tensor(self.origin, dtype=torch.float64)
        ext = torch.tensor([(n - 1) * s for n, s in zip(self.dims, self.spacing)], dtype=torch.float64)
        return lo, lo + ext

    @property
    def center(self) -> torch.Tensor:
        lo, hi = self.bounds
        return (lo + hi) / 2

    @property
    def radius(self) -> float:
        """Half the box diagonal: the bounding sphere's radius in world units."""
        lo, hi = self.bounds
        return float(torch.linalg.vector_norm(hi - lo) / 2)

    def world_to_index(self, points) -> torch.Tensor:
        """World points ``(..., 3)`` -> continuous index coordinates ``(..., 3)`` in (x, y, z) = (k, j, i)."""
        points = torch.as_tensor(points)
        dtype = points.dtype if points.is_floating_point() else torch.float32
        o = torch.tensor(self.origin, dtype=dtype, device=points.device)
        s = torch.tensor(self.spacing, dtype=dtype, device=points.device)
        return (points.to(dtype) - o) / s

    def index_to_world(self, index) -> torch.Tensor:
        """Index coordinates ``(..., 3)`` in (x, y, z) order -> world points ``(..., 3)``."""
        index = torch.as_tensor(index)
        dtype = index.dtype if index.is_floating_point() else torch.float32
        o = torch.tensor(self.origin, dtype=dtype, device=index.device)
        s = torch.tensor(self.spacing, dtype=dtype, device=index.device)
        return index.to(dtype) * s + o

    def grid_points(self, dtype=torch.float64) -> torch.Tensor:
        """World positions of all samples, ``(D, H, W, 3)``."""
        axes = [torch.arange(n, dtype=dtype) * s + o
                for n, s, o in zip(self.dims, self.spacing, self.origin)]
        z, y, x = torch.meshgrid(axes[2], axes[1], axes[0], indexing="ij")
        return torch.stack([x, y, z], dim=-1)

    @property
    def value_range(self) -> tuple[float, float]:
        return self.cached(("value_range",), lambda: (float(self.data.min()), float(self.data.max())))

    # -- derived-field cache ------------------------------------------------------------------
    def _version(self) -> tuple:
        labels = self.labels
        lv = (id(labels), labels._version) if labels is not None else (0, -1)
        return (id(self.data), self.data._version, *lv, self._edits)

    def _checksum(self) -> tuple | None:
        """:func:`fingerprint` of the CPU bytes of ``data`` and ``labels`` (None for other devices,
        where no NumPy view can write behind the version counter)."""
        parts = tuple(fingerprint(t) for t in (self.data, self.labels)
                      if t is not None and t.device.type == "cpu" and t.is_contiguous())
        return parts or None

    def check_data(self) -> None:
        """Call before rendering: drop the cache if ``data``/``labels`` were changed behind torch's
        version counter (NumPy writes), and raise ValueError when ``data`` holds NaN or inf (the
        finiteness test is cached per data version, so repeated frames skip it)."""
        now = self._checksum()
        if not _same_fingerprint(now, self._fingerprint):
            self._fingerprint = now
            self._edits += 1
        if not self.cached(("finite",), lambda: all_finite(self.data)):
            raise ValueError(f"volume data of {self.name!r} contains NaN or inf values (written after the "
                             f"Volume was made); replace them (e.g. torch.nan_to_num_) before rendering")

    def cached(self, key: Hashable, build: Callable[[], object]):
        """Return the derived field stored under ``key``, building it with ``build()`` on first use.

        The key must name everything the field depends on besides this volume (a TF, a filter, a
        block size). The cache is cleared when ``data`` or ``labels`` change in place, so it is never
        stale. Build times are recorded in :attr:`build_seconds` under the same key.
        """
        version = self._version()
        if version != self._cache_version:
            self._cache.clear()
            self._cache_version = version
        if key not in self._cache:
            import time
            t0 = time.perf_counter()
            self._cache[key] = build()
            self.build_seconds[key] = time.perf_counter() - t0
        return self._cache[key]

    def is_cached(self, key: Hashable) -> bool:
        return self._version() == self._cache_version and key in self._cache

    @property
    def build_seconds(self) -> dict:
        if not hasattr(self, "_build_seconds"):
            self._build_seconds = {}
        return self._build_seconds

    def clear_cache(self) -> None:
        self._cache.clear()

    def to(self, dtype=None, device=None) -> "Volume":
        """A copy with ``data`` converted (the analytic field and labels are shared)."""
        return Volume(self.data.to(dtype=dtype or self.data.dtype, device=device), self.spacing,
                      self.origin, field=self.field, labels=self.labels, name=self.name)

    def __repr__(self) -> str:
        return (f"Volume(name={self.name!r}, shape={self.shape}, spacing={self.spacing}, "
                f"origin={self.origin}, field={'yes' if self.field else 'no'}, "
                f"labels={'yes' if self.labels is not None else 'no'})")


#: the layout :func:`fingerprint` sums: rows of 512 words, blocks of 64 rows (256 KiB of int64 words)
_ROW, _BLOCK = 512, 64


def all_finite(t: torch.Tensor, chunk: int = 1 << 22) -> bool:
    """Whether every element of ``t`` is finite, tested in flat chunks of ``chunk`` elements so the
    boolean mask costs ``chunk`` bytes, not one byte per voxel (128 MiB at 512³)."""
    if not t.is_contiguous() and t.dim() > 1:  # reshape(-1) would copy it: go slice by slice
        return all(all_finite(s, chunk) for s in t)
    flat = t.detach().reshape(-1)
    return all(bool(torch.isfinite(flat[i:i + chunk]).all()) for i in range(0, flat.numel(), chunk))


def fingerprint(t: torch.Tensor) -> tuple[torch.Tensor, ...]:
    """A fingerprint of the bytes of a contiguous tensor ``t``: its words (int64, or int32 where the
    size or alignment does not allow 8 bytes) in rows of 512, the sum of every row, the sums of
    every column within each block of 64 rows (wrapping integer sums), and a copy of the words after
    the last whole block (less than a block).

    A change of one word changes its row's sum; a word moved within a row changes its block's
    column sums, one moved within a column its row sums, one moved to another block both; so a write
    is missed only where it keeps every row and block-column sum (at least four words changed in
    equal and opposite pairs on the corners of a rectangle). Integer reductions at memory speed
    (threaded by torch): about half the single-core time of a CRC-32 of the same bytes. The sums take
    1/64 of the tensor's memory.
    """
    flat = t.detach().reshape(-1)
    if flat.dtype == torch.bool:
        flat = flat.view(torch.uint8)
    nbytes = flat.numel() * flat.element_size()
    wide = nbytes % 8 == 0 and flat.data_ptr() % 8 == 0
    if not wide and (nbytes % 4 or flat.data_ptr() % 4):       # odd byte counts: the bytes as they are
        words, acc = flat.view(torch.uint8), torch.int64
    else:
        words = flat.view(torch.int64 if wide else torch.int32)
        acc = words.dtype
    n = words.numel()
    whole = n // (_ROW * _BLOCK) * (_ROW * _BLOCK)
    rows = words[:whole].view(-1, _ROW).sum(1, dtype=acc)
    columns = words[:whole].view(-1, _BLOCK, _ROW).sum(1, dtype=acc)
    return rows, columns, words[whole:].clone()


def _same_fingerprint(a, b) -> bool:
    if a is None or b is None:
        return a is b
    return len(a) == len(b) and all(len(x) == len(y) and all(u.shape == v.shape and torch.equal(u, v)
                                                            for u, v in zip(x, y))
                                    for x, y in zip(a, b))
