"""What the explorer's workers pass around: a :class:`Job` (one request for frames), the one-slot
mailbox :class:`_Latest` that keeps only the newest job, the panel ids, and the reference's work
estimate for its progress line."""
from __future__ import annotations

import dataclasses
import re
import threading

from ..methods import get as get_method
from ..scene import Scene

PEER = "vtk"                        #: panel id of VTK's fixed-point ray caster
REFERENCE = "reference"


def panel_key(name: str) -> str:
    """A page-state key fragment for a panel (method names are identifiers already)."""
    return re.sub(r"\W", "_", name)


@dataclasses.dataclass
class Job:
    """One request: the scene to show, the panels' raw knobs, and whether it is a full frame."""
    scene: Scene
    panels: list
    raw: dict                           # panel -> its knobs as the page holds them
    full: bool
    key: str                            # the view: everything but the methods' options
    ref_options: dict
    rid: int = 0                        # the request's number
    gen: int = 0                        # the mailbox's number
    t_request: float = 0.0


class _Latest:
    """A one-slot mailbox: ``put`` replaces what is waiting; ``stale(gen)`` tells a running job
    that a newer one came."""

    def __init__(self):
        self.cv = threading.Condition()
        self.job = None
        self.gen = 0
        self.closed = False

    def put(self, job) -> int:
        with self.cv:
            self.gen += 1
            job.gen = self.gen
            self.job = job
            self.cv.notify_all()
            return self.gen

    def take(self):
        with self.cv:
            while self.job is None and not self.closed:
                self.cv.wait()
            job, self.job = self.job, None
            return job

    def stale(self, gen: int) -> bool:
        return self.gen != gen

    def close(self):
        with self.cv:
            self.closed = True
            self.cv.notify_all()


def _reference_work(scene: Scene, ref_options: dict) -> float:
    """Rays times samples along the volume's diagonal at the reference's step: what its time scales
    with, to turn the last reference's pace into a progress estimate for the next."""
    step = ref_options.get("step", getattr(get_method(REFERENCE).options(), "step", None))
    if step is None:  # the reference's adaptive default: at least its first step and one halving
        from ..methods.reference import ADAPTIVE_START
        step = ADAPTIVE_START / 3.0  # 1/0.2 + 1/0.1 samples per unit length = 1/(0.2/3)
    step = float(step)
    diag = 2.0 * scene.volume.radius / (scene.volume.min_spacing * step)
    return scene.camera.width * scene.camera.height * max(diag, 1.0)


def _fmt_time(s: float) -> str:
    return f"{s * 1e3:.0f} ms" if s < 1 else f"{s:.2f} s"


def _fmt_count(n: int) -> str:
    return f"{n / 1e6:.2f} M" if n >= 1e5 else f"{n:,}"
