"""The explorer's worker threads: one per panel, each rendering the newest job of its mailbox, and
one for the reference, whose image scores the panels' frames (SSIM, PSNR, error maps) and the
history rows. Mixed into :class:`~toolkit.explore.session.Explorer`, whose state they share
(``publish``, ``validate``, ``knobs``, ``budget``, ``base``, ``history`` and the lock)."""
from __future__ import annotations

import dataclasses
import io as _io
import json
import threading
import time
import traceback

from .. import metrics, peers
from ..render import render
from . import knobs as K
from .jobs import PEER, REFERENCE, Job, _fmt_count, _fmt_time, _Latest, _reference_work, panel_key
from .settings import check_size, error_image, png_data_url


class _Workers:
    """The worker half of :class:`~toolkit.explore.session.Explorer`."""

    # -- workers -------------------------------------------------------------------------------
    def _mailbox(self, p: str) -> _Latest:
        """The panel's mailbox; its worker thread starts on first use. One worker per panel, so a
        slow method (seconds a frame) never holds up the fast ones' frames while dragging."""
        with self._lock:
            box = self._mail.get(p)
            if box is None:
                box = self._mail[p] = _Latest()
                t = threading.Thread(target=self._panel_loop, args=(p, box), name=f"dvr-explore-{p}",
                                     daemon=True)
                self._threads.append(t)
                t.start()
            return box

    def _panel_loop(self, p: str, box: _Latest):
        while True:
            job = box.take()
            if job is None:
                return
            try:
                self._render_panel(job, p)
                self._panel_done(job, p)
            except Exception:  # noqa: BLE001 - the worker must survive anything
                self.publish({"status": "internal error: " + traceback.format_exc(limit=3),
                              f"busy_{panel_key(p)}": False})

    def _panel_done(self, job: Job, p: str | None):
        """After a panel's frame: scores where the view's reference is in; once every panel of the
        latest full request is done, the reference for its view (in the background)."""
        with self._lock:
            have = job.key in self._refs
            left = self._outstanding.get(job.rid)
            last = left is not None and not (left - {p})
            if left is not None:
                left.discard(p)
        if not job.full:
            return
        if have:
            self._fill_scores(job.key, p)
            if last:
                self._publish_reference(job.key, job)
        elif last:
            self._ref_jobs.put(dataclasses.replace(job))

    def _render_panel(self, job: Job, p: str):
        k = panel_key(p)
        out = {f"busy_{k}": False, f"lowres_{k}": not job.full, f"knob_errors_{k}": {}}
        try:
            opts, errors, message = self.validate(p, job.raw.get(p, {}), job.scene)
            out[f"knob_errors_{k}"] = errors
            if errors:
                raise ValueError("invalid option: " + "; ".join(errors.values()))
            if message:
                raise ValueError(message)
            check_size(job.scene, p, self.budget)
            if p == PEER:
                res = peers.render_vtk(job.scene, **opts)
            else:
                res = render(job.scene, p, **opts)
        except (ValueError, RuntimeError, MemoryError, TypeError) as exc:
            text = str(exc) or type(exc).__name__
            who = K.blame(self.knobs[p], text)
            if who is not None and who in job.raw.get(p, {}) and who not in out[f"knob_errors_{k}"]:
                out[f"knob_errors_{k}"] = {**out[f"knob_errors_{k}"], who: text}
            if isinstance(exc, MemoryError) or "allocate" in text:
                text = f"out of memory: {text.splitlines()[0]}; choose a smaller size or image"
            out.update({f"msg_{k}": f"{p}: {text}", f"img_{k}": "", f"emap_{k}": "", f"cap_{k}": "",
                        f"score_{k}": ""})
            with self._lock:
                self._shown.pop(p, None)
            self.publish(out)
            return
        st = res.stats
        latency = time.perf_counter() - job.t_request
        cap = (f"frame {_fmt_time(st.seconds)}"
               + (f" (+{_fmt_time(st.precompute_seconds)} precompute)" if st.precompute_seconds > 5e-4 else "")
               + f" · {_fmt_count(st.samples)} samples · stages: {', '.join(st.stages) or 'none'}")
        row = None
        if job.full:
            with self._lock:
                row = len(self.history)
                self.history.append({
                    "render": row + 1, "method": p, "scene": self.base.name,
                    "options": json.dumps(opts, sort_keys=True, default=str),
                    "operator": job.scene.compositing.name, "shading": job.scene.shading is not None,
                    "width": job.scene.camera.width, "seconds": st.seconds,
                    "precompute_seconds": st.precompute_seconds, "samples": st.samples,
                    "stages": " ".join(st.stages), "ssim": None, "psnr": None, "_key": job.key,
                    "_image": res.image})
        with self._lock:
            self._shown[p] = (job.key if job.full else None, res.image, row, cap)
        out.update({f"msg_{k}": "", f"img_{k}": png_data_url(res.image), f"cap_{k}": cap,
                    f"score_{k}": "SSIM: dragging (scored at full resolution)" if not job.full
                    else "SSIM: waiting for the reference", f"emap_{k}": "",
                    f"latency_{k}": latency, f"gen_{k}": job.rid})
        self.publish(out)

    def _reference_loop(self):
        while True:
            job = self._ref_jobs.take()
            if job is None:
                return
            try:
                self._reference(job)
            except Exception:  # noqa: BLE001 - the worker must survive anything
                self.publish({"ref_busy": False, "status": "internal error: " + traceback.format_exc(limit=3)})

    def _reference(self, job: Job):
        """Render the reference of the job's view, then fill in the scores of its frames."""
        with self._lock:
            have = job.key in self._refs
        if have:
            self._fill_scores(job.key)
            return
        t0 = time.perf_counter()
        done = threading.Event()
        work = _reference_work(job.scene, job.ref_options)
        expected = None if self._ref_rate is None else self._ref_rate * work

        def tick():  # the progress line: elapsed time, and a fraction from the last reference's pace
            while not done.wait(0.5):
                if self._ref_jobs.stale(job.gen):
                    continue
                el = time.perf_counter() - t0
                msg = {"ref_busy": True, "ref_status": f"reference rendering … {el:.1f} s"}
                if expected:
                    msg["ref_status"] += f" of about {expected:.0f} s"
                    msg["ref_progress"] = min(99.0, 100.0 * el / expected)
                self.publish(msg)

        self.publish({"ref_busy": True, "ref_status": "reference rendering …", "ref_progress": None})
        ticker = threading.Thread(target=tick, daemon=True)
        ticker.start()
        try:
            check_size(job.scene, REFERENCE, self.budget)
            res = render(job.scene, REFERENCE, **job.ref_options)
        except (ValueError, RuntimeError, MemoryError, TypeError) as exc:
            self.publish({"ref_busy": False, "ref_status": f"reference: {exc}",
                          f"msg_{REFERENCE}": f"reference: {exc}"})
            return
        finally:
            done.set()
            ticker.join(timeout=2.0)
        self._ref_rate = (time.perf_counter() - t0) / max(work, 1.0)
        with self._lock:
            self._refs[job.key] = res.image
            while len(self._refs) > 8:
                self._refs.popitem(last=False)
        self._fill_scores(job.key)
        self.publish({"ref_busy": self._ref_jobs.job is not None,
                      "ref_status": f"reference ready ({_fmt_time(res.stats.seconds)}, "
                                    f"{_fmt_count(res.stats.samples)} samples)"})
        self._publish_reference(job.key, job, res)

    def _publish_reference(self, key: str, job: Job, res=None):
        if REFERENCE not in job.panels:
            return
        with self._lock:
            img = self._refs.get(key)
        if img is None:
            return
        cap = "the float64 oracle" if res is None else (
            f"frame {_fmt_time(res.stats.seconds)} · {_fmt_count(res.stats.samples)} samples · "
            f"stages: {', '.join(res.stats.stages) or 'none'}")
        self.publish({f"img_{REFERENCE}": png_data_url(img), f"cap_{REFERENCE}": cap,
                      f"msg_{REFERENCE}": "", f"score_{REFERENCE}": "SSIM 1 (the reference)",
                      f"busy_{REFERENCE}": False, f"lowres_{REFERENCE}": False})

    def _fill_scores(self, key: str, only: str | None = None):
        """SSIM/PSNR for the shown images (of panel ``only``, or all) and the history rows of view
        ``key``, once its reference is in."""
        with self._lock:
            ref = self._refs.get(key)
            if ref is None:
                return
            shown = [(p, v) for p, v in self._shown.items() if v[0] == key and only in (None, p)]
            # each row's image is taken under the lock, so concurrent fills score it once
            rows = [(r, r.pop("_image")) for r in self.history
                    if r["_key"] == key and r["ssim"] is None and "_image" in r]
        out = {}
        for r, img in rows:
            if img.shape == ref.shape:
                r["psnr"] = metrics.psnr(img, ref)
                r["ssim"] = metrics.ssim(img, ref)
        for p, (_, img, row, cap) in shown:
            if p == REFERENCE or img.shape != ref.shape:
                continue
            s, q = metrics.ssim(img, ref), metrics.psnr(img, ref)
            k = panel_key(p)
            out[f"score_{k}"] = f"SSIM {s:.4f} · PSNR {q:.1f} dB"
            out[f"emap_{k}"] = png_data_url(error_image(img, ref))
        with self._lock:  # rows of older views whose reference never came keep no image
            for r in self.history:
                if r["_key"] != key and "_image" in r and r["ssim"] is None and r["render"] < len(self.history) - 64:
                    r.pop("_image", None)
        out["plot"] = self.plot_points()
        self.publish(out)

    # -- history -------------------------------------------------------------------------------
    def plot_points(self) -> list[dict]:
        """The scored renders: ``[{"method", "seconds", "ssim", "render"}, ...]``."""
        with self._lock:
            return [{"method": r["method"], "seconds": r["seconds"], "ssim": r["ssim"], "render": r["render"]}
                    for r in self.history if r["ssim"] is not None]

    def csv(self) -> str:
        """The history as CSV (one row per full-resolution render)."""
        import csv

        cols = ["render", "method", "scene", "operator", "shading", "width", "options", "seconds",
                "precompute_seconds", "samples", "stages", "ssim", "psnr"]
        buf = _io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(cols)
        with self._lock:
            for r in self.history:
                w.writerow(["" if r[c] is None else r[c] for c in cols])
        return buf.getvalue()
