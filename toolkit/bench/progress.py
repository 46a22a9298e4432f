"""Progress of long work (reference renders, ``dvr compare``, ``dvr bench``) on stderr.

On a terminal it is a tqdm bar; otherwise (a log file, a CI job, a pipe) it is one plain line per
step as the step starts, ``[3/40] frog: raycast step=0.25``, and a closing line with the total
time, so that a log shows what is running without carriage-return spam.
"""
from __future__ import annotations

import sys
import time
from contextlib import contextmanager


class Progress:
    """``total`` steps of work named ``desc``; ``enabled=False`` shows nothing (messages given to
    :meth:`log` still reach stderr). ``tty`` forces the bar (True) or the lines (False); None asks
    the stream."""

    def __init__(self, total: int, *, desc: str = "", enabled: bool = True, file=None, tty: bool | None = None,
                 unit: str = "step"):
        self.file = file if file is not None else sys.stderr
        self.total = int(total)
        self.desc = desc
        self.enabled = bool(enabled)
        self.count = 0
        self.t0 = time.perf_counter()
        self._bar = None
        self._closed = False
        if tty is None:
            isatty = getattr(self.file, "isatty", None)
            tty = bool(isatty and isatty())
        if self.enabled and tty:
            from tqdm.auto import tqdm

            self._bar = tqdm(total=self.total, desc=desc, unit=unit, file=self.file, dynamic_ncols=True,
                             mininterval=0.5)

    @contextmanager
    def step(self, label: str):
        """One step of the work: announced as it starts, counted when it ends (also on error)."""
        self.count += 1
        if self._bar is not None:
            self._bar.set_postfix_str(label[:50], refresh=True)
        elif self.enabled:
            head = f"{self.desc}: " if self.desc else ""
            print(f"[{self.count}/{self.total}] {head}{label}", file=self.file, flush=True)
        try:
            yield
        finally:
            if self._bar is not None:
                self._bar.update(1)

    def skip(self, n: int = 1) -> None:
        """Count ``n`` planned steps that will not run."""
        self.total -= n
        if self._bar is not None:
            self._bar.total = self.total
            self._bar.refresh()

    def log(self, msg: str) -> None:
        """A message on stderr that does not break the bar."""
        if self._bar is not None:
            self._bar.write(msg, file=self.file)
        else:
            print(msg, file=self.file, flush=True)

    def close(self) -> None:
        """End the bar, or print the closing line (once)."""
        if self._closed:
            return
        self._closed = True
        if self._bar is not None:
            self._bar.close()
            self._bar = None
        elif self.enabled and self.total:
            head = f"{self.desc}: " if self.desc else ""
            print(f"{head}{self.count} of {self.total} steps in {time.perf_counter() - self.t0:.1f} s",
                  file=self.file, flush=True)

    def __enter__(self) -> "Progress":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
