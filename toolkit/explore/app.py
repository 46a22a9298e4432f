"""The page: trame (Kitware's Python web framework) with vuetify 3 widgets, served offline.

Everything the page shows is page state that the :class:`~toolkit.explore.session.Explorer`
publishes from its worker threads (marshalled onto the server's event loop here); everything the
user sets is page state that the change handlers forward to it. The only client-side code is a few
inline Vue expressions: the orbit drag and wheel zoom on the images and the control-point drag of
the transfer-function editor, so that dragging stays smooth and only settings cross the wire.
"""
from __future__ import annotations

import asyncio
import math
from html import escape

from .. import scenes
from . import UPLOAD_LIMIT
from . import session as S
from . import settings as P

PALETTE = ("#4e79a7", "#f28e2b", "#e15759", "#76b7b2", "#59a14f", "#edc948", "#b07aa1", "#ff9da7",
           "#9c755f", "#bab0ac")
PLOT_W, PLOT_H, PLOT_PAD = 420, 220, 36
TF_W, TF_H = 320, 120
# settings that ask for new frames (the TF editor's points render at reduced size while dragged)
RENDER_KEYS = ("width", "azimuth", "elevation", "zoom", "projection", "fov", "op", "op_threshold",
               "op_scale", "shading", "ambient", "diffuse", "specular", "shininess", "tf_kind", "tf_cmap",
               "tf_points", "camera_from_scene")

# orbit and zoom on any image, in the browser (only the angles cross the wire): horizontal drag
# turns the azimuth, vertical the elevation, half a degree a pixel; the wheel zooms by 10 %
ORBIT = [
    '@pointerdown="drag = {x: $event.clientX, y: $event.clientY, az: Number(azimuth), el: Number(elevation)}; '
    'dragging = true; $event.target.setPointerCapture($event.pointerId)"',
    '@pointermove="drag && (azimuth = (Math.round(drag.az - ($event.clientX - drag.x) * 0.5) % 360 + 540) % 360 - 180, '
    'elevation = Math.max(-89, Math.min(89, Math.round(drag.el + ($event.clientY - drag.y) * 0.5))), '
    'camera_from_scene = false)"',
    '@pointerup="drag = null; dragging = false"',
    '@pointercancel="drag = null; dragging = false"',
    '@wheel.prevent="zoom = Math.max(0.25, Math.min(8, Number(zoom) * ($event.deltaY < 0 ? 1.1 : 1 / 1.1))); '
    'camera_from_scene = false"',
]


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
    from trame.ui.vuetify3 import SinglePageWithDrawerLayout
    from trame.widgets import html
    from trame.widgets import vuetify3 as v
    from trame_client.widgets.core import HtmlElement

    state, ctrl = server.state, server.controller
    all_panels = explorer.available_panels()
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

    # -- state ---------------------------------------------------------------------------------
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

    def adopt(changes: dict):
        state.update({k: v for k, v in changes.items()})
        state.source_error = ""

    # -- handlers ------------------------------------------------------------------------------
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

    # -- layout --------------------------------------------------------------------------------
    with SinglePageWithDrawerLayout(server, width=370) as layout:
        layout.title.set_text("dvr explore")
        with layout.toolbar:
            v.VSpacer()
            html.Div("azimuth {{ azimuth }}°, elevation {{ elevation }}°, zoom {{ Number(zoom).toFixed(2) }}, "
                     "{{ camera_from_scene ? 'the scene\\'s camera' : projection }}", classes="text-caption mx-4",
                     id="camera_info")
            html.Div("{{ ref_status }}", classes="text-caption mx-2", id="ref_status")
            v.VProgressLinear(indeterminate=("ref_progress === null",), model_value=("ref_progress || 0",),
                              absolute=True, location="bottom", v_show=("ref_busy",), color="orange",
                              id="ref_progress")
        layout.footer.hide()
        with layout.drawer:
            with v.VExpansionPanels(multiple=True, v_model=("open_sections", [0, 1, 3, 4]), variant="accordion"):
                with v.VExpansionPanel(title="Scene"):
                    with v.VExpansionPanelText():
                        v.VSelect(label="scene", items=("scene_items",), v_model=("scene_name",), density="compact",
                                  hide_details=True, id="scene_select")
                        v.VTextField(label="samples per axis (empty: scene default)", v_model=("scene_size",),
                                     density="compact", hide_details=True, classes="mt-2")
                        with html.Div(classes="d-flex mt-2"):
                            v.VTextField(label="or a file: .vti .nrrd .nii(.gz) .mha", v_model=("volume_path",),
                                         density="compact", hide_details=True, id="volume_path")
                            v.VBtn("open", click=ctrl.open_path, classes="ml-1", id="open_path")
                        v.VFileInput(label=f"or upload a volume (up to {UPLOAD_LIMIT >> 20} MB)", v_model=("upload",), density="compact",
                                     hide_details=True, classes="mt-2", id="upload",
                                     accept=".vti,.vtk,.nrrd,.nhdr,.nii,.gz,.mha,.mhd")
                        v.VAlert(text=("source_error",), v_show=("source_error",), type="error", density="compact",
                                 classes="mt-2", id="source_error")
                        html.Div("{{ vol_info }}", classes="text-caption mt-2", id="vol_info")
                with v.VExpansionPanel(title="Methods"):
                    with v.VExpansionPanelText():
                        for p in all_panels:
                            label = "VTK fixed-point (peer)" if p == S.PEER else p
                            v.VCheckbox(v_model=("selected",), value=p, label=label, density="compact",
                                        hide_details=True, id=f"pick_{S.panel_key(p)}")
                        v.VSelect(label="image size (px)", items=("[64, 96, 128, 192, 256, 384, 512, 768]",),
                                  v_model=("width",), density="compact", hide_details=True)
                with v.VExpansionPanel(title="Camera"):
                    with v.VExpansionPanelText():
                        html.Div("drag an image to orbit, wheel to zoom", classes="text-caption")
                        v.VSlider(label="azimuth", v_model=("azimuth",), min=-180, max=180, step=1,
                                  density="compact", hide_details=True, thumb_label=True,
                                  start="dragging = true", end="dragging = false",
                                  update_modelValue="camera_from_scene = false")
                        v.VSlider(label="elevation", v_model=("elevation",), min=-89, max=89, step=1,
                                  density="compact", hide_details=True, thumb_label=True,
                                  start="dragging = true", end="dragging = false",
                                  update_modelValue="camera_from_scene = false")
                        v.VSlider(label="zoom", v_model=("zoom",), min=0.25, max=8, step=0.05,
                                  density="compact", hide_details=True, start="dragging = true",
                                  end="dragging = false", update_modelValue="camera_from_scene = false")
                        v.VSelect(label="projection", items=("['orthographic', 'perspective']",),
                                  v_model=("projection",), density="compact", hide_details=True,
                                  update_modelValue="camera_from_scene = false")
                        v.VTextField(label="fov (degrees, perspective)", v_model=("fov",), density="compact",
                                     hide_details=True, v_show="projection === 'perspective'")
                with v.VExpansionPanel(title="Compositing and shading"):
                    with v.VExpansionPanelText():
                        v.VSelect(label="operator", items=("ops",), v_model=("op",), density="compact",
                                  hide_details=True, id="op_select")
                        v.VTextField(label="threshold (value)", v_model=("op_threshold",), density="compact",
                                     hide_details=True, v_show="op === 'first_hit'")
                        v.VTextField(label="scale (per world unit)", v_model=("op_scale",), density="compact",
                                     hide_details=True, v_show="op === 'xray'")
                        v.VSwitch(label="shading (Blinn-Phong headlight)", v_model=("shading",), density="compact",
                                  hide_details=True, color="primary")
                        with html.Div(v_show="shading", classes="d-flex"):
                            for c in ("ambient", "diffuse", "specular", "shininess"):
                                v.VTextField(label=c, v_model=(c,), density="compact", hide_details=True)
                with v.VExpansionPanel(title="Transfer function"):
                    with v.VExpansionPanelText():
                        v.VSelect(label="kind", items=("tf_kinds",), v_model=("tf_kind",), density="compact",
                                  hide_details=True)
                        with html.Div(classes="d-flex"):
                            v.VSelect(label="colormap", items=("colormaps",), v_model=("tf_cmap",),
                                      density="compact", hide_details=True)
                            v.VSelect(label="preset", items=("presets",), v_model=("tf_preset",),
                                      density="compact", hide_details=True)
                        html.Div("drag the points; double-click adds one, right-click removes one",
                                 classes="text-caption")
                        _tf_editor(HtmlElement)
        with layout.content:
            with v.VContainer(fluid=True):
                v.VAlert(text=("status",), v_show=("status",), type="warning", density="compact")
                with v.VRow(dense=True):
                    for p in all_panels:
                        _panel(v, html, explorer, p)
                with v.VRow(dense=True):
                    with v.VCol(cols="auto"):
                        with v.VCard(title="time vs SSIM of the renders so far", density="compact"):
                            _plot(HtmlElement)
                            with html.Div(classes="px-3 text-caption"):
                                for i, p in enumerate(all_panels):
                                    html.Span(f"● {p}", style=f"color: {PALETTE[i % len(PALETTE)]}; margin-right: 8px")
                            with v.VCardActions():
                                v.VBtn("export CSV", id="export_csv",
                                       click="utils.download('dvr-explore.csv', trigger('export_csv'), 'text/csv')")
    return layout


def _panel(v, html, explorer: S.Explorer, p: str):
    k = S.panel_key(p)
    title = "VTK (peer)" if p == S.PEER else p
    with v.VCol(cols="auto", v_if=f"selected.includes('{p}')"):
        with v.VCard(density="compact", width=("Math.max(Number(width), 200) + 24",), id=f"panel_{k}"):
            with v.VCardTitle(classes="d-flex align-center py-1 text-subtitle-1"):
                html.Span(title, classes="text-no-wrap")
                v.VSpacer()
                v.VProgressCircular(indeterminate=True, size=16, width=2, v_show=(f"busy_{k}",))
                v.VSwitch(label="error", v_model=(f"showerr_{k}",), density="compact", hide_details=True,
                          disabled=(f"!emap_{k}",), color="orange", classes="ml-2 flex-grow-0",
                          id=f"showerr_{k}")
            with html.Div(style="position: relative; line-height: 0;"):
                html.Img(src=(f"img_{k}",), v_show=(f"img_{k}",),
                         id=f"img_{k}", classes="orbit", draggable="false",
                         style=("{width: width + 'px', height: width + 'px', cursor: 'grab', touchAction: 'none',"
                                " imageRendering: 'auto', userSelect: 'none'}",),
                         raw_attrs=ORBIT)
                html.Img(src=(f"emap_{k}",), v_show=(f"showerr_{k} && emap_{k}",), id=f"emap_img_{k}",
                         draggable="false", title="error against the reference", raw_attrs=ORBIT,
                         style=("{width: width + 'px', height: width + 'px', marginTop: '2px', cursor: 'grab',"
                                " touchAction: 'none', userSelect: 'none'}",))
            html.Div(f"error |Δ| vs reference: black 0 … yellow ≥ {P.ERROR_SCALE:g}",
                     v_show=(f"showerr_{k} && emap_{k}",), classes="text-caption px-2")
            v.VAlert(text=(f"msg_{k}",), v_show=(f"msg_{k}",), type="error", density="compact",
                     classes="ma-1 text-caption", id=f"msg_{k}")
            html.Div(f"{{{{ cap_{k} }}}}", classes="text-caption px-2", id=f"cap_{k}")
            html.Div(f"{{{{ score_{k} }}}}", classes="text-caption px-2 pb-1", id=f"score_{k}")
            with v.VExpansionPanels(variant="accordion"):
                with v.VExpansionPanel(title="knobs"):
                    with v.VExpansionPanelText():
                        for kn in explorer.knobs[p]:
                            _knob(v, html, p, kn)


def _knob(v, html, p: str, kn):
    key = knob_key(p, kn.name)
    k = S.panel_key(p)
    err = (f"knob_errors_{k} && knob_errors_{k}['{kn.name}'] ? [knob_errors_{k}['{kn.name}']] : []",)
    # trame writes attribute values as they are: the docstring's quotes must be escaped
    common = dict(label=kn.name, density="compact", title=escape(kn.doc, quote=True), id=f"{k}__{kn.name}")
    if kn.kind == "bool":
        v.VCheckbox(v_model=(key,), error_messages=err, hide_details="auto", **common)
    elif kn.kind == "choice":
        v.VSelect(v_model=(key,), items=(repr([kn.text(c) for c in kn.choices]),), error_messages=err,
                  hide_details="auto", **common)
    else:
        v.VTextField(v_model=(key,), error_messages=err, hide_details="auto", **common)


def _tf_editor(E):
    w, h = TF_W, TF_H
    rect = "$event.currentTarget.getBoundingClientRect()"
    px = f"Math.min(1, Math.max(0, ($event.clientX - {rect}.left) / {rect}.width))"
    py = f"Math.min(1, Math.max(0, 1 - ($event.clientY - {rect}.top) / {rect}.height))"
    with E("svg", id="tf_editor", raw_attrs=[
            f'viewBox="0 0 {w} {h}"', f'width="{w}"', f'height="{h}"',
            'style="background: #1e1e1e; touch-action: none; user-select: none; margin: 8px; overflow: visible"',
            f'@pointermove="tf_drag >= 0 && (tf_points = tf_points.map((p, i) => i === tf_drag ? [{px}, {py}] : p))"',
            '@pointerup="tf_drag >= 0 && (tf_drag = -1, dragging = false)"',
            '@pointerleave="tf_drag >= 0 && (tf_drag = -1, dragging = false)"',
            f'@dblclick="tf_points = [...tf_points, [{px}, {py}]].sort((a, b) => a[0] - b[0])"']):
        E("rect", raw_attrs=['v-for="(c, i) in hist"', ':key="i"', f':x="i * {w} / hist.length"',
                             f':y="{h} - c * {h}"', f':width="{w} / hist.length + 0.5"', f':height="c * {h}"',
                             'fill="#555"'])
        E("polyline", raw_attrs=[f':points="tf_points.map(p => (p[0] * {w}) + \',\' + ((1 - p[1]) * {h})).join(\' \')"',
                                 'stroke="#fff"', 'stroke-width="1.5"', 'fill="none"'])
        E("circle", raw_attrs=['v-for="(p, i) in tf_points"', ':key="\'p\' + i"', f':cx="p[0] * {w}"',
                               f':cy="(1 - p[1]) * {h}"', 'r="6"', 'fill="orange"', 'stroke="#000"',
                               ':class="\'tf-point tf-point-\' + i"', 'style="cursor: move"',
                               '@pointerdown.stop="tf_drag = i; dragging = true"',
                               '@dblclick.stop=""',
                               '@contextmenu.prevent="tf_points.length > 1 && '
                               '(tf_points = tf_points.filter((q, j) => j !== i))"'])


def _plot(E):
    w, h, pad = PLOT_W, PLOT_H, PLOT_PAD
    with E("svg", id="plot", raw_attrs=[f'viewBox="0 0 {w} {h}"', f'width="{w}"', f'height="{h}"',
                                        'style="background: #1e1e1e"']):
        E("line", raw_attrs=[f'x1="{pad}"', f'y1="{h - pad}"', f'x2="{w}"', f'y2="{h - pad}"', 'stroke="#888"'])
        E("line", raw_attrs=[f'x1="{pad}"', 'y1="0"', f'x2="{pad}"', f'y2="{h - pad}"', 'stroke="#888"'])
        E("text", "{{ t.t }}", raw_attrs=['v-for="t in plot.xticks"', ':x="t.x"', f'y="{h - pad + 14}"',
                                          'fill="#aaa"', 'font-size="10"', 'text-anchor="middle"'])
        E("text", "{{ t.t }}", raw_attrs=['v-for="t in plot.yticks"', f'x="{pad - 3}"', ':y="t.y + 3"',
                                          'fill="#aaa"', 'font-size="10"', 'text-anchor="end"'])
        E("text", "frame time (log)", raw_attrs=[f'x="{w / 2}"', f'y="{h - 4}"', 'fill="#aaa"',
                                                 'font-size="10"', 'text-anchor="middle"'])
        E("text", "SSIM", raw_attrs=[f'x="{pad - 3}"', f'y="{h - pad + 26}"', 'fill="#aaa"', 'font-size="10"',
                                     'text-anchor="end"'])
        with E("circle", raw_attrs=['v-for="d in plot.dots"', ':cx="d.x"', ':cy="d.y"', 'r="4"', ':fill="d.c"',
                                    'class="plot-dot"']):
            E("title", "{{ d.t }}")
