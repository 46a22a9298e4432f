"""Plumbing shared by the lecture scripts: the output folder, sizes for quick mode, saving figures.

Nothing here renders or computes anything the lecture is about: every picture in a lecture comes
from a ``toolkit`` call made in the lecture script itself. This module only decides where figures
go and how they are drawn (matplotlib with the Agg backend outside notebooks).

Used from every ``lectures/NN_topic.py`` as::

    L = _lecture.Lecture("03_ray_profile", out=args.out, quick=args.quick)
    size = L.pick(full=64, quick=16)
    L.savefig(fig, "profile")           # -> OUT/profile.png
"""
from __future__ import annotations

import os
import sys
import time
from pathlib import Path

IN_NOTEBOOK = "ipykernel" in sys.modules
import matplotlib  # noqa: E402

if not IN_NOTEBOOK:
    matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402,F401  (re-exported for the lectures)
import numpy as np  # noqa: E402
import torch  # noqa: E402

# quick mode: at most 24³ volumes and 48² images, so every script finishes in seconds
QUICK_MAX_SIZE = 24
QUICK_MAX_WIDTH = 48
# figures stay projectable in both modes: quick mode is smaller in volume, not in pixels. Every
# saved figure gets at least DPI dots per inch and at least MIN_FIGURE_PX pixels along its longer
# side; image sheets enlarge their cells (nearest neighbour) to at least MIN_CELL_PX.
DPI = 110
MIN_FIGURE_PX = 720
MIN_CELL_PX = 200
# U+2212 for negative tick labels (DejaVu Sans has it); the ASCII hyphen fallback is easy to lose
matplotlib.rcParams["axes.unicode_minus"] = True


class Lecture:
    """One lecture run: where its figures go and whether it runs in quick mode.

    ``out``: the output folder (created); ``quick``: tiny volumes and images. ``figures`` lists the
    files written, in order.
    """

    def __init__(self, name: str, *, out: str | None = None, quick: bool = False):
        self.name = name
        self.quick = bool(quick or os.environ.get("LECTURE_QUICK") == "1")
        self.out = Path(out or Path("out") / "lectures" / name)
        self.out.mkdir(parents=True, exist_ok=True)
        self.figures: list[Path] = []
        self._notes: set[Path] = set()
        self.t0 = time.perf_counter()
        torch.manual_seed(0)
        print(f"[{name}] {'quick' if self.quick else 'full'} mode -> {self.out}")

    def pick(self, full, quick):
        """``quick`` in quick mode, else ``full``."""
        return quick if self.quick else full

    def size(self, full: int, quick: int = 16) -> int:
        """A volume size: ``full`` samples per axis, or ``quick`` (at most 24) in quick mode."""
        return min(quick, QUICK_MAX_SIZE) if self.quick else full

    def width(self, full: int, quick: int = 32) -> int:
        """An image width: ``full`` pixels, or ``quick`` (at most 48) in quick mode."""
        return min(quick, QUICK_MAX_WIDTH) if self.quick else full

    # -- writing figures ------------------------------------------------------------------------
    def _path(self, name: str) -> Path:
        return self.out / (name if name.endswith(".png") else name + ".png")

    def _record(self, path: Path, *, display: bool = False) -> Path:
        """Note a written figure; ``display``: show the PNG in a notebook (figures drawn by PIL,
        which matplotlib's inline backend never sees)."""
        self.figures.append(path)
        print(f"  wrote {path}")
        if display and IN_NOTEBOOK:
            from IPython.display import Image, display as show_inline
            show_inline(Image(filename=str(path)))
        return path

    def savefig(self, fig, name: str, *, dpi: int | None = None) -> Path:
        """Save a matplotlib figure as ``OUT/name.png`` (shown inline in a notebook).

        The resolution is at least :data:`DPI` and enough for :data:`MIN_FIGURE_PX` pixels along
        the longer side, in quick mode too; the bounding box is tightened around every label, so
        titles and tick labels are never cut at the edge."""
        path = self._path(name)
        w, h = fig.get_size_inches()
        dpi = max(dpi or DPI, DPI, MIN_FIGURE_PX / max(w, h, 1e-3))
        fig.savefig(path, dpi=min(dpi, 300), bbox_inches="tight", pad_inches=0.05)
        if IN_NOTEBOOK:
            plt.show()
        plt.close(fig)
        return self._record(path)

    def save_image(self, image, name: str) -> Path:
        """Save an ``(H, W, 3)`` image through :func:`toolkit.io.save_png` (shown in a notebook)."""
        from toolkit.io import save_png
        return self._record(save_png(image, self._path(name)), display=True)

    def save_grid(self, images, name: str, *, titles=None, columns=None) -> Path:
        """Tile images with :func:`toolkit.io.save_image_grid` (shown in a notebook); cells smaller
        than :data:`MIN_CELL_PX` (quick mode's thumbnails) are enlarged by whole pixels first."""
        from toolkit.io import save_image_grid
        images = [torch.as_tensor(im) for im in images]
        side = max(max(im.shape[0], im.shape[1]) for im in images) if images else MIN_CELL_PX
        factor = max(1, -(-MIN_CELL_PX // side))
        if factor > 1:
            images = [im.repeat_interleave(factor, 0).repeat_interleave(factor, 1) for im in images]
        return self._record(save_image_grid(images, self._path(name), titles=titles, columns=columns),
                            display=True)

    def note(self, text: str, name: str = "numbers") -> Path:
        """Write ``text`` to ``OUT/name.txt`` (the numbers a lecture prints, kept with its figures);
        later notes of the same name in one run are appended."""
        path = self.out / f"{name}.txt"
        mode = "a" if path in self._notes else "w"
        self._notes.add(path)
        with open(path, mode, encoding="utf-8") as fh:
            fh.write(text.rstrip() + "\n")
        print(text)
        return path

    def done(self) -> None:
        dt = time.perf_counter() - self.t0
        print(f"[{self.name}] {len(self.figures)} figures in {dt:.1f} s")


# -- drawing helpers (display only) -----------------------------------------------------------------
def np_image(image) -> np.ndarray:
    """A torch ``(H, W, 3)`` / ``(H, W)`` image as a numpy array clipped to [0, 1] for ``imshow``."""
    a = torch.as_tensor(image).detach().cpu().to(torch.float32).numpy()
    return np.clip(a, 0.0, 1.0) if a.ndim == 3 else a


def show(ax, image, title: str = "", **kw) -> None:
    """``imshow`` without axes ticks; a 2-D array gets ``kw`` (cmap, vmin, vmax)."""
    a = np_image(image)
    ax.imshow(a, interpolation="nearest", **({} if a.ndim == 3 else kw))
    ax.set_title(title, fontsize=8)
    ax.set_xticks([])
    ax.set_yticks([])


def image_row(images, titles, *, size: float = 2.4, suptitle: str | None = None, rows: int = 1):
    """A figure with the images in ``rows`` rows; returns ``(fig, axes)`` (axes flattened)."""
    n = len(images)
    cols = -(-n // rows)
    fig, axes = plt.subplots(rows, cols, figsize=(size * cols, size * rows + (0.35 if suptitle else 0.1)),
                             squeeze=False)
    axes = axes.ravel()
    for ax, img, t in zip(axes, images, titles):
        if isinstance(img, tuple):      # (array, imshow kwargs)
            show(ax, img[0], t, **img[1])
        else:
            show(ax, img, t)
    for ax in axes[n:]:
        ax.axis("off")
    layout(fig, suptitle)
    return fig, axes


def layout(fig, suptitle: str | None = None) -> None:
    """``tight_layout`` that leaves room for a figure title above the panels."""
    if suptitle:
        fig.suptitle(suptitle, fontsize=9)
        top = 1 - 0.42 / fig.get_figheight()
        fig.tight_layout(rect=(0, 0, 1, top))
    else:
        fig.tight_layout()


def crop(image, rows: slice, cols: slice, factor: int = 4) -> torch.Tensor:
    """A zoomed-in crop of an image (nearest-neighbour enlargement, for showing pixels)."""
    part = torch.as_tensor(image)[rows, cols]
    return part.repeat_interleave(factor, 0).repeat_interleave(factor, 1)


def mark_box(ax, rows: slice, cols: slice, colour: str = "yellow") -> None:
    """Outline the crop ``rows, cols`` on an ``imshow`` axis."""
    from matplotlib.patches import Rectangle
    ax.add_patch(Rectangle((cols.start - 0.5, rows.start - 0.5), cols.stop - cols.start, rows.stop - rows.start,
                           fill=False, edgecolor=colour, lw=1))
