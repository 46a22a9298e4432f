"""``dvr explore``: the knob generator and the engine directly, then the page in a real browser.

The browser test starts the server in a subprocess on a free loopback port, drives Debian's
chromium through Playwright, and checks that a knob change, an operator change, an orbit drag and
a TF point drag change the images (pixels and captions), that a refusing method shows its
message, that an invalid knob value is shown at its field, and that a bad file leaves the server
working. It skips only where the browser or the framework is not installed.
"""
from __future__ import annotations

import base64
import csv
import dataclasses
import io
import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Literal

import pytest
import torch

import toolkit


@pytest.fixture()
def K():
    # imported when a test runs, not at collection: other tests swap ``toolkit.explore`` in
    # sys.modules for a fake and must not find the real module bound on the package already
    from toolkit.explore import knobs
    return knobs


@pytest.fixture()
def S():
    from toolkit.explore import session
    return session

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync"]


# -- knobs from an options dataclass -------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class _Opts:
    """Knobs of a made-up method.

    step: sample distance.
    mode: "fast" or "slow" (from the docstring).
    kind: a Literal.
    """
    step: float = 0.5
    mode: str = "fast"
    kind: Literal["a", "b"] = "a"
    count: int | None = None
    flag: bool = True
    picked: str = dataclasses.field(default="x", metadata={"choices": ("x", "y")})

    def __post_init__(self):
        if not float(self.step) > 0:
            raise ValueError(f"step must be positive, got {self.step}")


def test_knobs_follow_the_dataclass(K):
    ks = {k.name: k for k in K.knobs(_Opts)}
    assert list(ks) == ["step", "mode", "kind", "count", "flag", "picked"]
    assert (ks["step"].kind, ks["step"].default, ks["step"].doc) == ("float", 0.5, "sample distance.")
    assert ks["mode"].choices == ("fast", "slow")
    assert ks["kind"].choices == ("a", "b")
    assert ks["count"].kind == "int" and ks["count"].optional
    assert ks["flag"].kind == "bool"
    assert ks["picked"].choices == ("x", "y")
    values, errors = K.parse_all(list(ks.values()), {"step": "0.25", "count": "None", "mode": "slow",
                                                    "flag": False})
    assert values == {"step": 0.25, "mode": "slow", "flag": False} and errors == {}
    values, errors = K.parse_all(list(ks.values()), {"step": "abc", "count": "1.5", "mode": "medium"})
    assert set(errors) == {"step", "count", "mode"} and "step must be a number" in errors["step"]


def test_every_registered_method_gets_its_knobs(S):
    ex = S.Explorer(lambda changes: None, width=32)
    try:
        for m in toolkit.methods():
            names = [f.name for f in dataclasses.fields(toolkit.methods.get(m).options)]
            assert [k.name for k in ex.knobs[m]] == names
        filt = {k.name: k for k in ex.knobs["raycast"]}["filter"]
        assert "trilinear" in filt.choices and "nearest" in filt.choices   # read from the method's check
    finally:
        ex.close()


# -- the engine without a browser ----------------------------------------------------------------
def _wait(pred, timeout=60.0):
    t0 = time.time()
    while time.time() - t0 < timeout:
        if pred():
            return True
        time.sleep(0.05)
    return False


def test_engine_renders_scores_refuses_and_guards(S):
    log: list[dict] = []
    lock = threading.Lock()

    def publish(changes):
        with lock:
            log.append(changes)

    def seen(key):
        with lock:
            return [c[key] for c in log if key in c]

    ex = S.Explorer(publish, width=32)
    try:
        ex.load_catalogue("gaussian_blob", 12)
        ex.request({"op": "mip"}, ["raycast", "parc"], {"raycast": {"step": "abc"}})
        assert _wait(lambda: seen("msg_parc") and seen("knob_errors_raycast"))
        assert "alpha and first_hit" in seen("msg_parc")[-1]               # parc refuses mip
        assert "step must be a number" in seen("knob_errors_raycast")[-1]["step"]
        log.clear()
        ex.request({"op": "alpha"}, ["raycast"], {})
        assert _wait(lambda: any(s.startswith("SSIM 0.") or s.startswith("SSIM 1") for s in seen("score_raycast")))
        assert _wait(lambda: any(s.startswith("reference ready") for s in seen("ref_status")))
        row = ex.history[-1]
        assert row["method"] == "raycast" and 0.5 < row["ssim"] <= 1.0
        assert ex.csv().splitlines()[0].startswith("render,method,scene")
        # superseding: of many requests queued at once, the worker renders only the newest one
        log.clear()
        gens = [ex.request({"azimuth": 10.0 * i, "camera_from_scene": False}, ["raycast"], {}, full=False)
                for i in range(6)]
        assert _wait(lambda: seen("gen_raycast") and seen("gen_raycast")[-1] == gens[-1])
        assert len(seen("gen_raycast")) < len(gens)
        # a volume too large for the budget: a clear message with the estimate, not a crash
        with pytest.raises(ValueError, match=r"too large: .*needs about"):
            S.check_size(ex.scene(), "raycast", budget=1 << 16)
        small = S.Explorer(lambda c: None, width=32, budget=1 << 20)
        try:
            with pytest.raises(ValueError, match=r"too large: gaussian_blob at size 40 .*needs about"):
                small.load_catalogue("gaussian_blob", 40)
        finally:
            small.close()
    finally:
        ex.close()


def test_bad_files_are_refused_with_their_reason(S, tmp_path):
    ex = S.Explorer(lambda c: None, width=32)
    try:
        bad = tmp_path / "broken.vti"
        bad.write_bytes(b"not a volume")
        with pytest.raises(Exception):
            ex.load_file(bad)
        with pytest.raises(ValueError, match="supported endings"):
            ex.load_upload("notes.txt", b"hello")
        vol = toolkit.Volume(torch.rand(6, 7, 8))
        good = tmp_path / "v.nrrd"
        toolkit.io.save(vol, good)
        info = ex.load_file(good)
        assert "6×7×8" in info["vol_info"]
        assert "6×7×8" in ex.load_upload("mine.nrrd", good.read_bytes())["vol_info"]
        assert ex.scene().volume.shape == (6, 7, 8)
    finally:
        ex.close()


# -- the page in a real browser ------------------------------------------------------------------
def _pixels(src: str):
    from PIL import Image
    import numpy as np

    assert src.startswith("data:image/png;base64,"), src[:40]
    return np.asarray(Image.open(io.BytesIO(base64.b64decode(src.split(",", 1)[1]))).convert("RGB"), dtype=float)


@pytest.fixture()
def server():
    pytest.importorskip("trame")
    pytest.importorskip("trame_vuetify")
    pytest.importorskip("playwright.sync_api")
    if not Path(CHROMIUM).exists():
        pytest.skip(f"{CHROMIUM} is not installed (apt-get install chromium)")
    code = ("from toolkit.explore import serve; serve(scene='marschner_lobb', size=20, width=96, port=0, "
            "open_browser=False, methods=['raycast', 'parc', 'splat'])")
    env = dict(os.environ, VTK_DEFAULT_OPENGL_WINDOW="vtkEGLRenderWindow", MPLBACKEND="Agg",
               PYTHONUNBUFFERED="1")
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True, env=env)
    url, lines = None, []
    t0 = time.time()
    while time.time() - t0 < 90:
        line = proc.stdout.readline()
        if not line:
            break
        lines.append(line)
        m = re.search(r"dvr explore: (http://127\.0\.0\.1:\d+/)", line)
        if m:
            url = m.group(1)
            break
    if url is None:
        proc.kill()
        pytest.fail("the server did not start:\n" + "".join(lines))
    threading.Thread(target=lambda: [lines.append(x) for x in proc.stdout], daemon=True).start()
    yield url, proc, lines
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)       # Ctrl-C stops it cleanly
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
            pytest.fail("the server did not stop on Ctrl-C")
        time.sleep(0.2)
        assert proc.returncode == 0 and "terminate called" not in "".join(lines), "".join(lines)


def test_page_in_chromium(server, tmp_path):
    from playwright.sync_api import sync_playwright

    url, proc, lines = server
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        page = browser.new_page(viewport={"width": 1500, "height": 1000})
        errors = []
        page.on("pageerror", lambda e: errors.append(str(e)))
        page.goto(url)

        def src(panel):
            return page.eval_on_selector(f"#img_{panel}", "e => e.getAttribute('src') || ''")

        def text(sel):
            return page.inner_text(sel)

        def wait_new_image(panel, old, full=True):
            page.wait_for_function(
                "([id, old, full]) => { const e = document.getElementById(id); const s = e && e.getAttribute('src');"
                " return s && s.startsWith('data:image/png') && s !== old && (!full || e.naturalWidth === 96); }",
                arg=[f"img_{panel}", old, full], timeout=30000)
            return src(panel)

        try:
            first = wait_new_image("raycast", "")
            page.wait_for_function("() => document.getElementById('cap_raycast').textContent.includes('samples')")
            cap0 = text("#cap_raycast")
            assert "frame" in cap0 and "stages" in cap0

            # a knob: the ray caster's step (generated from RaycastOptions)
            page.click("#panel_raycast .v-expansion-panel-title")
            page.fill("#raycast__step", "0.2")
            after_knob = wait_new_image("raycast", first)
            page.wait_for_function("(old) => document.getElementById('cap_raycast').textContent !== old", arg=cap0)
            assert text("#cap_raycast") != cap0
            assert abs(_pixels(after_knob) - _pixels(first)).max() > 0

            # an invalid knob value: the field says why, the server goes on
            page.fill("#raycast__step", "abc")
            page.wait_for_selector("#panel_raycast .v-messages__message:has-text('step must be a number')")
            page.fill("#raycast__step", "0.5")
            page.wait_for_function("() => !document.querySelector('#panel_raycast .v-messages__message')")

            # the operator: MIP; parc refuses it and its panel shows why
            current = src("raycast")
            page.click("#op_select", force=True)
            page.locator(".v-overlay .v-list-item", has_text=re.compile(r"^\s*mip\s*$")).click()
            page.wait_for_selector("#msg_parc:has-text('alpha and first_hit')")
            after_op = wait_new_image("raycast", current)
            assert abs(_pixels(after_op) - _pixels(current)).max() > 0.02 * 255

            # orbit: drag on an image; every view follows, the angles are shown
            cam0 = text("#camera_info")
            page.locator("#img_raycast").scroll_into_view_if_needed()
            box = page.locator("#img_raycast").bounding_box()
            cx, cy = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2
            page.mouse.move(cx, cy)
            page.mouse.down()
            for i in range(1, 9):
                page.mouse.move(cx + 8 * i, cy + 3 * i)
                time.sleep(0.03)
            page.mouse.up()
            after_drag = wait_new_image("raycast", after_op)
            splat_after_drag = src("splat")
            assert text("#camera_info") != cam0 and "azimuth -2°" in text("#camera_info")
            assert abs(_pixels(after_drag) - _pixels(after_op)).max() > 0.02 * 255
            page.mouse.move(cx, cy)
            page.mouse.wheel(0, -120)                                 # zoom in by 10 %
            page.wait_for_selector("#camera_info:has-text('zoom 1.10')")
            after_drag = wait_new_image("raycast", after_drag)

            # the TF editor: drag a control point up (more opacity)
            page.click("#op_select", force=True)
            page.locator(".v-overlay .v-list-item", has_text=re.compile(r"^\s*alpha\s*$")).click()
            with_alpha = wait_new_image("raycast", after_drag)
            page.wait_for_function("() => document.querySelectorAll('#tf_editor circle').length >= 2")
            page.locator("#tf_editor circle").nth(1).scroll_into_view_if_needed()
            pt = page.locator("#tf_editor circle").nth(1).bounding_box()
            page.mouse.move(pt["x"] + pt["width"] / 2, pt["y"] + pt["height"] / 2)
            page.mouse.down()
            page.mouse.move(pt["x"] + pt["width"] / 2 - 20, pt["y"] - 40, steps=6)
            page.mouse.up()
            after_tf = wait_new_image("raycast", with_alpha)
            assert abs(_pixels(after_tf) - _pixels(with_alpha)).max() > 0.02 * 255
            wait_new_image("splat", splat_after_drag)

            # the error map of an image, once the reference is in; the renders so far as CSV
            # the adaptive reference refines ML 20³ down to step 0.0125 (~7.5 s a view alone), and the
            # references of views a drag left behind finish first: give it time under a loaded suite
            page.wait_for_function("() => document.getElementById('score_raycast').textContent.includes('PSNR')",
                                   timeout=120000)
            page.click("#showerr_raycast")
            page.wait_for_function("() => { const e = document.getElementById('emap_img_raycast');"
                                   " return e && e.offsetParent !== null && e.naturalWidth === 96; }")
            with page.expect_download() as dl:
                page.click("#export_csv")
            rows = list(csv.DictReader(io.StringIO(Path(dl.value.path()).read_text())))
            assert len(rows) >= 3 and {"method", "seconds", "ssim", "psnr", "options"} <= set(rows[0])
            assert any(r["method"] == "raycast" and 0 < float(r["ssim"] or 0) <= 1 for r in rows)

            # a bad file: the page says so and the server keeps rendering
            bad = tmp_path / "broken.vti"
            bad.write_bytes(b"\x00garbage, not VTK XML")
            page.locator("#volume_path").scroll_into_view_if_needed()
            page.fill("#volume_path", str(bad))
            page.click("#open_path")
            page.wait_for_selector("#source_error:has-text('cannot open')")
            page.set_input_files("#upload", files=[{"name": "junk.nii", "mimeType": "application/octet-stream",
                                                   "buffer": b"short"}])
            page.wait_for_selector("#source_error:has-text('junk.nii')")
            before = src("raycast")
            page.fill("#raycast__step", "0.3")
            wait_new_image("raycast", before)
            # ... and opens a good upload after the bad ones
            good = tmp_path / "mine.nrrd"
            toolkit.io.save(toolkit.Volume(torch.rand(6, 7, 8)), good)
            before = src("raycast")
            page.set_input_files("#upload", files=[{"name": "mine.nrrd", "mimeType": "application/octet-stream",
                                                   "buffer": good.read_bytes()}])
            page.wait_for_selector("#vol_info:has-text('6×7×8')")
            wait_new_image("raycast", before)
        except Exception:
            page.screenshot(path=str(tmp_path / "failure.png"), full_page=True)
            keys = ["op", "status", "source_error", "msg_raycast", "msg_parc", "cap_raycast", "busy_raycast",
                    "knob_errors_raycast", "kn_raycast__step", "azimuth", "dragging"]
            seen = {k: page.evaluate(f"() => window.trame.state.get('{k}')") for k in keys}
            print("page state:", seen, "\nserver output:", "".join(lines), "\nscreenshot:", tmp_path / "failure.png")
            raise
        assert proc.poll() is None, "".join(lines)
        assert not errors, errors
        browser.close()
