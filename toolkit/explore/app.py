"""The page: trame (Kitware's Python web framework) with vuetify 3 widgets, served offline.

Everything the page shows is page state that the :class:`~toolkit.explore.session.Explorer`
publishes from its worker threads (marshalled onto the server's event loop here); everything the
user sets is page state that the change handlers forward to it. The only client-side code is a few
inline Vue expressions: the orbit drag and wheel zoom on the images and the control-point drag of
the transfer-function editor, so that dragging stays smooth and only settings cross the wire.
This module connects the page state to the explorer; the widgets are laid out in :mod:`.layout`.
"""
from __future__ import annotations

import asyncio
import math

from .. import scenes
from . import session as S
from . import settings as P

PALETTE = ("#4e79a7", "#f28e2b", "#e15759", "#76b7b2", "#59a14f", "#edc948", "#b07aa1", "#ff9da7",
           "#9c755f", "#bab0ac")
PLOT_W, PLOT_H, PLOT_PAD = 420, 220, 36
# settings that ask for new frames (the TF editor's points render at reduced size while dragged)
RENDER_KEYS = ("width", "azimuth", "elevation", "zoom", "projection", "fov", "op", "op_threshold",
               "op_scale", "shading", "ambient", "diffuse", "specular", "shininess", "tf_kind", "tf_cmap",
               "tf_points", "camera_from_scene")


def knob_key(panel: str, name: str) -> str:
    return f"kn_{S.panel_key(panel)}__{name}"


def plot_layout(points: list[dict], methods: list[str]) -> dict:
    """Screen positions for the time-versus-SSIM plot: log time across, SSIM up."""
    if not points:
        return {"dots": [], "xticks": [], "yticks": []}
    ts = [max(p["seconds"], 1e-4) for p in points]
    ss = [p["ssim"] for p in points]
    lx0, lx1 = math.floor(math.log10(min(ts))), math.ceil(math.log10(max(ts)))
    if lx1 == lx0:
        lx1 += 1
    y0 = min(0.9, math.floor(min(ss) * 20) / 20)
    y1 = 1.0
    w, h, pad = PLOT_W, PLOT_H, PLOT_PAD

    def x(t):
        return pad + (math.log10(max(t, 1e-4)) - lx0) / (lx1 - lx0) * (w - pad - 24)

    def y(s):
        return 8 + (y1 - s) / (y1 - y0) * (h - pad - 8)

    dots = [{"x": round(x(p["seconds"]), 1), "y": round(y(p["ssim"]), 1),
             "c": PALETTE[methods.index(p["method"]) % len(PALETTE)] if p["method"] in methods else "#fff",
             "t": f"#{p['render']} {p['method']}: {p['seconds'] * 1e3:.0f} ms, SSIM {p['ssim']:.4f}"}
            for p in points]
    xticks = [{"x": round(x(10.0 ** e), 1), "t": (f"{10.0 ** e * 1e3:g} ms" if e < 0 else f"{10.0 ** e:g} s")}
              for e in range(lx0, lx1 + 1)]
    n = 4
    yticks = [{"y": round(y(y0 + (y1 - y0) * i / n), 1), "t": f"{y0 + (y1 - y0) * i / n:.3f}"} for i in range(n + 1)]
    return {"dots": dots, "xticks": xticks, "yticks": yticks}


def build(server, explorer: S.Explorer, *, panels: list[str], initial: dict | None = None):
    """Lay out the page on ``server`` and connect it to ``explorer``; ``initial``: the page-state
    changes of the scene loaded before (volume info, histogram, TF editor). Returns the layout."""
    from .layout import page

    all_panels = explorer.available_panels()
    request = _requester(server.state, explorer, all_panels)
    _forward_updates(server, explorer, all_panels, request)
    _initial_state(server.state, explorer, panels, all_panels, initial)
    _connect_handlers(server.state, server.controller, explorer, all_panels, request)
    return page(server, explorer, all_panels)


def _forward_updates(server, explorer: S.Explorer, all_panels: list[str], request) -> None:
    """Route the explorer's updates (published from its worker threads) onto the server's event
    loop, and ask for the first frames once the server is ready."""
    state, ctrl = server.state, server.controller
    loop_box: dict = {}

    def apply(changes: dict):
        if "plot" in changes:
            changes = dict(changes, plot=plot_layout(changes["plot"], all_panels))
        with state:
            state.update(changes)

    def publish(changes: dict):
        loop = loop_box.get("loop")
        if loop is None or loop.is_closed():
            return
        loop.call_soon_threadsafe(apply, changes)

    explorer.publish = publish

    @ctrl.add("on_server_ready")
    def _ready(**_):
        loop_box["loop"] = asyncio.get_event_loop()
        request(full=True)


def _initial_state(state, explorer: S.Explorer, panels: list[str], all_panels: list[str], initial: dict | None):
    """The page state before the first frame: the explorer's settings, the scene list and the
    loaded scene, every panel's slots and knobs, then ``initial`` (the loaded scene's changes)."""
    s0 = explorer.settings
    state.update({k: s0[k] for k in S.DEFAULTS})
    state.update({
        "scene_items": [{"title": n, "value": n} for n in scenes.names(hard=False)]
        + [{"title": f"hard case · {n}", "value": n} for n in scenes.names(hard=True)],
        "scene_name": explorer.base.name if explorer.source_key.split(":")[0] in scenes.names() else None,
        "scene_size": explorer.source_key.split(":")[1] if explorer.source_key.split(":")[0] in scenes.names()
        and explorer.source_key.split(":")[1] != "None" else "", "volume_path": "", "source_error": "", "status": "",
        "selected": panels, "dragging": False, "drag": None, "tf_drag": -1,
        "ref_busy": False, "ref_status": "", "ref_progress": None, "plot": plot_layout([], all_panels),
        "colormaps": list(P.COLORMAPS), "presets": list(P.PRESETS), "tf_preset": None,
        "upload": None, "camera_from_scene": s0.get("camera_from_scene", True),
        "ops": list(P.OPERATORS),
    })
    for p in all_panels:
        k = S.panel_key(p)
        state.update({f"img_{k}": "", f"emap_{k}": "", f"cap_{k}": "", f"score_{k}": "", f"msg_{k}": "",
                      f"busy_{k}": False, f"lowres_{k}": False, f"showerr_{k}": False, f"knob_errors_{k}": {}})
        for kn in explorer.knobs[p]:
            state[knob_key(p, kn.name)] = kn.default if kn.kind == "bool" else kn.text(kn.default)
    state.update(initial or {})
    state.client_only("drag", "tf_drag")


def _requester(state, explorer: S.Explorer, all_panels: list[str]):
    """``request(full)``: ask the explorer for frames of the page's settings, selected panels and
    knob values; a refusal shows in the status line."""
    def settings_from_state() -> dict:
        return {k: state[k] for k in S.DEFAULTS if k in state}

    def raw_options() -> dict:
        return {p: {kn.name: state[knob_key(p, kn.name)] for kn in explorer.knobs[p]} for p in all_panels}

    def request(full: bool):
        try:
            explorer.request(dict(settings_from_state(), camera_from_scene=bool(state.camera_from_scene)),
                             list(state.selected or []), raw_options(), full=full)
            state.status = ""
        except (ValueError, TypeError) as exc:
            state.status = str(exc)

    return request


def _connect_handlers(state, ctrl, explorer: S.Explorer, all_panels: list[str], request) -> None:
    """What the page's changes do: new settings, panels or knobs ask for frames; a new scene, file
    or upload is loaded; a preset fills the TF editor; the CSV export returns the history."""
    _request_on_changes(state, explorer, all_panels, request)
    _load_on_changes(state, ctrl, explorer, request)


def _request_on_changes(state, explorer: S.Explorer, all_panels: list[str], request) -> None:
    """New settings, panel choices or knob values ask for frames (reduced size while dragging)."""
    @state.change(*RENDER_KEYS)
    def _settings_changed(**_):
        request(full=not state.dragging)

    @state.change("selected")
    def _selected(**_):
        request(full=True)

    knob_keys = [knob_key(p, kn.name) for p in all_panels for kn in explorer.knobs[p]]

    @state.change(*knob_keys)
    def _knob_changed(**_):
        request(full=True)

    @state.change("dragging")
    def _drag_end(dragging, **_):
        if not dragging:
            request(full=True)


def _load_on_changes(state, ctrl, explorer: S.Explorer, request) -> None:
    """A catalogue scene, a file path or an upload is loaded (or its error shown), a TF preset fills
    the editor, and the CSV export returns the history."""
    def adopt(changes: dict):
        state.update({k: v for k, v in changes.items()})
        state.source_error = ""

    @state.change("scene_name", "scene_size")
    def _scene(scene_name, scene_size, **_):
        if not scene_name:
            return
        try:
            size = None if str(scene_size).strip() in ("", "None") else int(float(scene_size))
            if explorer.source_key == f"{scene_name}:{size}":
                return  # trame calls the change handlers once at start: nothing changed
            adopt(explorer.load_catalogue(scene_name, size))
        except (ValueError, TypeError, OSError) as exc:
            state.source_error = str(exc)
            return
        request(full=True)

    def open_volume(load, what: str):
        """Adopt the user's volume that ``load()`` reads, or show why it cannot be read."""
        try:
            adopt(load())
            state.scene_name = None
        except Exception as exc:  # noqa: BLE001 - any unreadable file is the user's message
            state.source_error = f"cannot open {what}: {exc}"
            return
        request(full=True)

    @ctrl.set("open_path")
    def _open_path():
        open_volume(lambda: explorer.load_file(state.volume_path), repr(state.volume_path))

    @state.change("upload")
    def _upload(upload, **_):
        if not upload:
            return
        f = upload[0] if isinstance(upload, list) else upload

        def load():
            content = f.get("content")
            if isinstance(content, list):
                content = b"".join(content)
            return explorer.load_upload(f.get("name", "upload"), bytes(content or b""))

        open_volume(load, f"the upload {f.get('name')!r}")

    @state.change("tf_preset")
    def _preset(tf_preset, **_):
        if not tf_preset:
            return
        if tf_preset == "scene":
            lo, hi = explorer.base.volume.value_range
            state.tf_points = P.editor_points_of(explorer.base.transfer, lo, hi) or S.DEFAULTS["tf_points"]
        else:
            state.tf_points = P.preset_points(tf_preset)
        state.tf_preset = None

    @ctrl.trigger("export_csv")
    def _csv():
        return explorer.csv()
