"""The explorer's engine, free of any web framework: what the page shows, built from its settings.

``Explorer`` turns the page's settings (a plain dict, see :data:`DEFAULTS`) into a
:class:`~toolkit.Scene` through the public API only (the pieces come from ``settings.py``),
renders the chosen methods on worker threads (one per panel) and the reference on another, and
hands every update to ``publish(changes)`` as a dict of page-state keys. The web layer (``app.py``)
only forwards settings in and updates out. This module holds the scene half (settings, loaders,
options, requests); the worker threads are in :mod:`.workers`, the requests and mailboxes they
pass in :mod:`.jobs`.

Responsiveness:

- each panel has its own render worker that takes the *latest* request only (a newer one replaces a
  waiting stale one), so drags never build a queue of outdated frames and a slow method never holds
  up a fast one;
- ``full=False`` requests (while dragging) render at a reduced resolution, ``full=True`` at the
  page's width; only full frames go into the history and get SSIM/PSNR;
- the reference renders on its own thread after the full frames, and the SSIMs fill in when it
  is done; it is kept per view so the scores of later frames of the same view come at once;
- the scene's :class:`~toolkit.Volume` is kept between frames, so the caches on it (gradients,
  classified volumes, pyramids, footprint tables) are built once and reused.
"""
from __future__ import annotations

import dataclasses
import json
import math
import tempfile
import threading
import time
from collections import OrderedDict
from pathlib import Path
from typing import Callable

from .. import io as tio
from .. import peers, scenes
from ..camera import Camera
from ..compositing import FirstHit, XRay
from ..methods import get as get_method
from ..methods import names as method_names
from ..scene import Scene
from ..shading import BlinnPhong
from ..transfer import CurvatureTransferFunction, TransferFunction1D
from . import knobs as K
from .jobs import PEER, REFERENCE, Job, _Latest, panel_key
from .settings import (OPERATORS, check_size, editor_points_of, editor_tf, histogram, label_tf, levoy_tf,
                       memory_budget, operator, parse_transfer, tf_kinds, volume_scene)
from .workers import _Workers

__all__ = ["Explorer", "DEFAULTS", "PEER", "REFERENCE", "MAX_WIDTH", "panel_key", "check_size"]

MAX_WIDTH = 2048

DEFAULTS = {
    "width": 256, "drag_factor": 0.5,
    "azimuth": 30.0, "elevation": 20.0, "zoom": 1.0, "projection": "orthographic", "fov": 30.0,
    "op": "alpha", "op_threshold": 0.5, "op_scale": 1.0,
    "shading": False, "ambient": 0.3, "diffuse": 0.7, "specular": 0.2, "shininess": 16.0,
    "tf_kind": "editor", "tf_cmap": "scene", "tf_points": [[0.2, 0.0], [1.0, 0.6]],
    "background": "black",
}


class Explorer(_Workers):
    """The page's engine: settings in, state updates out through ``publish(dict)``.

    ``publish`` is called from worker threads; the web layer marshals it onto its event loop.
    """

    def __init__(self, publish: Callable[[dict], None], *, width: int = 256, budget: int | None = None):
        self.publish = publish
        self.budget = budget
        self.base: Scene | None = None
        self.source_key = ""
        self.settings = dict(DEFAULTS, width=int(width))
        self.panels: list[str] = []
        self.raw_options: dict[str, dict] = {}
        self.knobs = self._all_knobs()
        self.history: list[dict] = []
        self._refs: OrderedDict = OrderedDict()       # view key -> reference image (H, W, 3)
        self._shown: dict[str, tuple] = {}            # panel -> (view key, image, row index or None)
        self._lock = threading.RLock()
        self._mail: dict[str, _Latest] = {}           # panel -> its worker's one-slot mailbox
        self._outstanding: dict[int, set] = {}        # the latest request -> panels still on it
        self._request_id = 0
        self._ref_jobs = _Latest()
        self._ref_rate: float | None = None           # seconds per unit of _reference_work, last seen
        self._threads = [threading.Thread(target=self._reference_loop, name="dvr-explore-reference",
                                          daemon=True)]
        self._threads[0].start()

    # -- what there is to choose ---------------------------------------------------------------
    @staticmethod
    def available_panels() -> list[str]:
        """The registered methods (the reference last), then VTK's peer where VTK can be imported."""
        ms = [m for m in method_names() if m != REFERENCE] + [REFERENCE]
        return ms + ([PEER] if peers.available() else [])

    def _all_knobs(self) -> dict[str, list[K.Knob]]:
        probe = scenes.load("gaussian_blob", size=4, width=4)
        out = {}
        for m in self.available_panels():
            if m == PEER:
                out[m] = K.signature_knobs(peers.render_vtk, skip=("scene",))
            else:
                spec = get_method(m)
                out[m] = K.knobs(spec.options, check=lambda o, spec=spec: spec.supports(probe, o))
        return out

    # -- the scene -----------------------------------------------------------------------------
    def load_catalogue(self, name: str, size: int | None = None) -> dict:
        """Switch to a catalogue scene; returns the page-state changes (volume info, TF editor)."""
        if name not in scenes.names():
            raise ValueError(f"unknown scene {name!r}; available scenes: {', '.join(scenes.names())}")
        size = None if size in (None, "", 0) else int(size)
        if size is not None and not 2 <= size <= 1024:
            raise ValueError(f"size must be between 2 and 1024 samples per axis, got {size}")
        if size is not None:   # analytic scenes sample float64 world points and their field: ~100 B a voxel
            need, limit = size ** 3 * 100, self.budget if self.budget is not None else memory_budget()
            if need > limit:
                raise ValueError(f"too large: {name} at size {size} ({size}³ voxels) needs about "
                                 f"{need / 1e9:.1f} GB to build (estimate), more than the {limit / 1e9:.1f} GB "
                                 f"allowed here; choose a smaller size")
        w = int(self.settings["width"])
        base = scenes.load(name, size=size, width=w)
        return self._set_base(base, f"{name}:{size}")

    def load_file(self, path, *, tf=None, display_name: str | None = None) -> dict:
        """Switch to a user's volume file (.vti .nrrd .nii(.gz) .mha ...)."""
        path = Path(str(path)).expanduser()
        vol = tio.load(path)
        voxels = math.prod(vol.shape)
        limit = self.budget if self.budget is not None else memory_budget()
        if voxels * 4 * 16 > limit:
            raise ValueError(f"too large: {path.name} has {'×'.join(map(str, vol.shape))} voxels, about "
                             f"{voxels * 64 / 1e9:.1f} GB with its derived fields (estimate), more than the "
                             f"{limit / 1e9:.1f} GB allowed here")
        base = volume_scene(vol, name=display_name or path.name, width=int(self.settings["width"]),
                            tf=parse_transfer(tf, vol))
        return self._set_base(base, f"file:{path.resolve()}:{path.stat().st_mtime_ns}")

    def load_upload(self, filename: str, content: bytes) -> dict:
        """Switch to an uploaded volume file: written to a temporary file with its ending, read."""
        name = Path(filename).name
        low = name.lower()
        suffix = ".nii.gz" if low.endswith(".nii.gz") else Path(low).suffix
        if suffix not in tio.READ_FORMATS:
            raise ValueError(f"cannot read {name!r}: supported endings {', '.join(tio.READ_FORMATS)}")
        folder = Path(tempfile.mkdtemp(prefix="dvr-explore-"))
        target = folder / f"upload{suffix}"
        target.write_bytes(content)
        try:
            return self.load_file(target, display_name=name)
        finally:  # a .nhdr's detached data would not be there anyway; the volume is in memory now
            for f in folder.iterdir():
                f.unlink()
            folder.rmdir()

    def set_transfer(self, tf) -> dict:
        """Use ``tf`` (a TransferFunction or a spec) as the scene's own TF; returns the page-state
        changes, as the loaders do."""
        tf = parse_transfer(tf, self.base.volume)
        return self._set_base(self.base.replace(transfer=tf), self.source_key)

    def _set_base(self, base: Scene, key: str) -> dict:
        with self._lock:
            self.base, self.source_key = base, key
            self._refs.clear()
            self._shown.clear()
        vol = base.volume
        lo, hi = vol.value_range
        pts = editor_points_of(base.transfer, lo, hi) or DEFAULTS["tf_points"]
        op = base.compositing.name
        sh = base.shading
        cam = base.camera
        changes = {
            "vol_info": (f"{base.name}: {'×'.join(map(str, vol.shape))} samples (D×H×W), spacing "
                         f"{tuple(round(s, 4) for s in vol.spacing)}, values {lo:.3g} … {hi:.3g}"
                         + (", labels" if vol.labels is not None else "")
                         + (", analytic field" if vol.field is not None else "")),
            "hist": histogram(vol), "tf_range": [lo, hi], "tf_points": pts,
            "tf_kinds": tf_kinds(base), "tf_kind": "scene" if not isinstance(base.transfer, TransferFunction1D)
            else "editor", "tf_cmap": "scene",
            "ops": list(OPERATORS) + (["two_level"] if op == "two_level" else []),
            "op": op, "op_threshold": round(lo + 0.5 * (hi - lo), 6),
            "shading": sh is not None,
            "projection": "orthographic" if cam.fov is None else "perspective",
            "camera_from_scene": True,
        }
        if isinstance(base.compositing, FirstHit):
            changes["op_threshold"] = base.compositing.threshold
        if isinstance(base.compositing, XRay):
            changes["op_scale"] = base.compositing.scale
        if sh is not None:
            changes.update(ambient=sh.ambient, diffuse=sh.diffuse, specular=sh.specular, shininess=sh.shininess)
        if cam.fov is not None:
            changes["fov"] = cam.fov
        self.settings.update({k: v for k, v in changes.items() if k in DEFAULTS or k == "camera_from_scene"})
        return changes

    def scene(self, settings: dict | None = None, *, width: int | None = None) -> Scene:
        """The Scene the settings describe (``width`` overrides the image width)."""
        s = dict(self.settings, **(settings or {}))
        base = self.base
        if base is None:
            raise ValueError("no scene loaded")
        w = int(float(s["width"])) if width is None else int(width)
        if not 8 <= w <= MAX_WIDTH:
            raise ValueError(f"width must be between 8 and {MAX_WIDTH} pixels, got {w}")
        vol = base.volume
        if s.get("camera_from_scene"):
            cam = dataclasses.replace(base.camera, width=w, height=w)
        else:
            fov = float(s["fov"]) if s["projection"] == "perspective" else None
            cam = Camera.orbit(vol, float(s["azimuth"]), float(s["elevation"]), width=w, height=w, fov=fov,
                               zoom=float(s["zoom"]))
        lo, hi = vol.value_range
        kind = s["tf_kind"]
        if kind == "scene":
            tf = base.transfer
        elif kind == "labels":
            if vol.labels is None:
                raise ValueError("tf_kind 'labels' needs a labelled volume")
            tf = label_tf(vol, s["tf_cmap"])
        else:
            tf = editor_tf(s["tf_points"], s["tf_cmap"], lo, hi, base.transfer)
            if kind == "levoy_2d":
                tf = levoy_tf(tf, vol)
            elif kind == "curvature":
                tf = CurvatureTransferFunction(tf, scale=4.0 / max(vol.radius, 1e-12))
        shading = BlinnPhong(float(s["ambient"]), float(s["diffuse"]), float(s["specular"]),
                             float(s["shininess"])) if s["shading"] else None
        op = operator(s["op"], float(s["op_threshold"]), float(s["op_scale"]), base)
        return base.replace(transfer=tf, camera=cam, compositing=op, shading=shading)

    def view_key(self, settings: dict | None = None) -> str:
        s = dict(self.settings, **(settings or {}))
        keep = {k: s[k] for k in sorted(DEFAULTS) if k not in ("drag_factor",)}
        keep["camera_from_scene"] = bool(s.get("camera_from_scene"))
        return self.source_key + json.dumps(keep, sort_keys=True, default=str)

    # -- options -------------------------------------------------------------------------------
    def options_of(self, panel: str, raw: dict | None = None) -> tuple[dict, dict]:
        """``(options, field errors)`` of a panel from the page's raw knob values."""
        raw = self.raw_options.get(panel, {}) if raw is None else raw
        return K.parse_all(self.knobs[panel], raw)

    def validate(self, panel: str, raw: dict, scene: Scene | None = None) -> tuple[dict, dict, str]:
        """``(options, field errors, panel message)``: parsed values, then the method's own checks."""
        opts, errors = self.options_of(panel, raw)
        if errors or panel == PEER:
            return opts, errors, ""
        spec = get_method(panel)
        try:
            o = spec.options(**opts)
            if scene is not None:
                spec.supports(scene, o)
        except (ValueError, TypeError) as exc:
            who = K.blame(self.knobs[panel], str(exc))
            if who is not None and (who in opts or scene is None):
                errors[who] = str(exc)
                return opts, errors, ""
            return opts, errors, str(exc)
        return opts, errors, ""

    # -- requests ------------------------------------------------------------------------------
    def request(self, settings: dict, panels: list[str], raw_options: dict, *, full: bool = True) -> int:
        """Ask for new frames (the latest request wins); returns the request's number. Bad settings
        raise ValueError at once."""
        self.settings.update(settings)
        self.panels = [p for p in panels if p in self.knobs]
        self.raw_options = {p: dict(raw_options.get(p, {})) for p in self.knobs}
        w = int(float(self.settings["width"]))
        if not full:
            w = max(8, int(w * float(self.settings["drag_factor"])))
        scene = self.scene(width=w)
        ref_options = self.options_of(REFERENCE)[0]
        key = self.view_key() + json.dumps(ref_options, sort_keys=True, default=str)
        renders = [p for p in self.panels if p != REFERENCE]
        with self._lock:
            self._request_id += 1
            rid = self._request_id
            self._outstanding = {rid: set(renders)}       # older requests no longer count
        job = Job(scene=scene, panels=list(self.panels), raw={p: self.raw_options[p] for p in renders},
                  full=full, key=key, ref_options=ref_options, rid=rid, t_request=time.perf_counter())
        self.publish({f"busy_{panel_key(p)}": True for p in renders})
        for p in renders:
            self._mailbox(p).put(dataclasses.replace(job))
        if not renders:
            self._panel_done(job, None)
        return rid

    def close(self, timeout: float = 60.0) -> None:
        """Stop the workers: nothing new starts, the renders in progress finish (a thread still
        inside a torch or VTK call when the interpreter exits aborts the process)."""
        with self._lock:
            boxes = list(self._mail.values())
            threads = list(self._threads)
        for box in boxes + [self._ref_jobs]:
            box.close()
        deadline = time.monotonic() + timeout
        for t in threads:
            t.join(timeout=max(0.0, deadline - time.monotonic()))
