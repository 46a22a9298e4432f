"""The page's layout: the toolbar, the drawer's sections (scene, methods, camera, compositing and
shading, transfer function), a card per panel with its knobs, the transfer-function editor and the
time-versus-SSIM plot. Widgets only: every value is page state, set and read by :mod:`.app`."""
from __future__ import annotations

from html import escape

from . import UPLOAD_LIMIT
from . import session as S
from . import settings as P
from .app import PALETTE, PLOT_H, PLOT_PAD, PLOT_W, knob_key

TF_W, TF_H = 320, 120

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


def page(server, explorer: S.Explorer, all_panels: list[str]):
    """Lay out the page on ``server``: the drawer of settings and a card per panel of
    ``all_panels`` (shown when selected). Returns the layout."""
    from trame.ui.vuetify3 import SinglePageWithDrawerLayout
    from trame.widgets import html
    from trame.widgets import vuetify3 as v
    from trame_client.widgets.core import HtmlElement

    with SinglePageWithDrawerLayout(server, width=370) as layout:
        layout.title.set_text("dvr explore")
        with layout.toolbar:
            _toolbar(v, html)
        layout.footer.hide()
        with layout.drawer:
            with v.VExpansionPanels(multiple=True, v_model=("open_sections", [0, 1, 3, 4]), variant="accordion"):
                _scene_section(v, html, server.controller)
                _methods_section(v, html, all_panels)
                _camera_section(v, html)
                _compositing_section(v, html)
                _transfer_section(v, html, HtmlElement)
        with layout.content:
            _content(v, html, HtmlElement, explorer, all_panels)
    return layout


def _toolbar(v, html):
    v.VSpacer()
    html.Div("azimuth {{ azimuth }}°, elevation {{ elevation }}°, zoom {{ Number(zoom).toFixed(2) }}, "
             "{{ camera_from_scene ? 'the scene\\'s camera' : projection }}", classes="text-caption mx-4",
             id="camera_info")
    html.Div("{{ ref_status }}", classes="text-caption mx-2", id="ref_status")
    v.VProgressLinear(indeterminate=("ref_progress === null",), model_value=("ref_progress || 0",),
                      absolute=True, location="bottom", v_show=("ref_busy",), color="orange",
                      id="ref_progress")


def _scene_section(v, html, ctrl):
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


def _methods_section(v, html, all_panels: list[str]):
    with v.VExpansionPanel(title="Methods"):
        with v.VExpansionPanelText():
            for p in all_panels:
                label = "VTK fixed-point (peer)" if p == S.PEER else p
                v.VCheckbox(v_model=("selected",), value=p, label=label, density="compact",
                            hide_details=True, id=f"pick_{S.panel_key(p)}")
            v.VSelect(label="image size (px)", items=("[64, 96, 128, 192, 256, 384, 512, 768]",),
                      v_model=("width",), density="compact", hide_details=True)


def _camera_section(v, html):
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


def _compositing_section(v, html):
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


def _transfer_section(v, html, E):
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
            _tf_editor(E)


def _content(v, html, E, explorer: S.Explorer, all_panels: list[str]):
    with v.VContainer(fluid=True):
        v.VAlert(text=("status",), v_show=("status",), type="warning", density="compact")
        with v.VRow(dense=True):
            for p in all_panels:
                _panel(v, html, explorer, p)
        with v.VRow(dense=True):
            with v.VCol(cols="auto"):
                with v.VCard(title="time vs SSIM of the renders so far", density="compact"):
                    _plot(E)
                    with html.Div(classes="px-3 text-caption"):
                        for i, p in enumerate(all_panels):
                            html.Span(f"● {p}", style=f"color: {PALETTE[i % len(PALETTE)]}; margin-right: 8px")
                    with v.VCardActions():
                        v.VBtn("export CSV", id="export_csv",
                               click="utils.download('dvr-explore.csv', trigger('export_csv'), 'text/csv')")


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
