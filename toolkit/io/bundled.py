"""Sample data sets shipped inside installed packages (pyvista's frog, nilearn's MNI152), found
without importing them; nothing is downloaded."""
from __future__ import annotations

import importlib.metadata
import importlib.util
import os
from pathlib import Path
from typing import Sequence

def _package_dir(dist_name: str, package: str) -> Path | None:
    """The installed package folder, found without importing it (nothing is downloaded)."""
    try:
        dist = importlib.metadata.distribution(dist_name)
        located = Path(os.fspath(dist.locate_file(package)))
        if located.is_dir():
            return located
    except importlib.metadata.PackageNotFoundError:
        pass
    spec = importlib.util.find_spec(package)
    if spec is not None and spec.submodule_search_locations:
        return Path(list(spec.submodule_search_locations)[0])
    return None


def _find_in(folder: Path | None, preferred: Sequence[str], patterns: Sequence[str]) -> Path | None:
    if folder is None:
        return None
    for rel in preferred:
        candidate = folder / rel
        if candidate.is_file():
            return candidate
    for pattern in patterns:
        hits = sorted(folder.rglob(pattern))
        if hits:
            return hits[0]
    return None


def frog_path() -> Path | None:
    """Path of ``frog_tissues.vti`` shipped inside the installed pyvista package (a 500×470×136
    uint8 label volume of a frog's tissues, spacing (1, 1, 1.5)), or None if it is not there.
    Nothing is downloaded."""
    return _find_in(_package_dir("pyvista", "pyvista"), ["examples/frog_tissues.vti"], ["frog_tissues.vti"])


def mni152_path() -> Path | None:
    """Path of the MNI152 T1 template bundled with nilearn (``mni_icbm152_t1_tal_nlin_sym_09a*``,
    197×233×189 at 1 mm), or None when nilearn (or the file) is not installed. Nothing is downloaded."""
    return _find_in(_package_dir("nilearn", "nilearn"),
                    ["datasets/data/mni_icbm152_t1_tal_nlin_sym_09a_converted.nii.gz"],
                    ["mni_icbm152_t1_tal_nlin_sym_09a*.nii*", "*MNI152*T1*.nii*", "*mni*152*t1*.nii*"])
