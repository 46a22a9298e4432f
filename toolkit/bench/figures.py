"""The figures of ``dvr compare`` and ``dvr bench``, sized to be projected in a lecture hall.

- The panel sheet (``compare.png``, ``<scene>_grid.png``): one column per method in the order asked
  for, the reference first (its image above its accumulated opacity), each method's image above its
  error map, one colour bar for every error map, and a method that refuses the scene in its place
  with the reason as text.
- The per-method contact sheets of a sweep, the time-against-SSIM plot with its Pareto front and the
  scaling plot.
"""
from __future__ import annotations

import math
import textwrap
from dataclasses import dataclass
from pathlib import Path

import torch

from .. import metrics
from .fmt import f2, safe, sig

#: the error maps' colour scale: magma from 0 (black) to this absolute channel error (yellow) and above
ERROR_SCALE = 0.1


def _pyplot():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def colour_error(err: torch.Tensor) -> torch.Tensor:
    """An ``(H, W)`` error map as an ``(H, W, 3)`` magma image over [0, ERROR_SCALE]."""
    import matplotlib

    rgb = matplotlib.colormaps["magma"]((err / ERROR_SCALE).clamp(0, 1).numpy())[..., :3]
    return torch.from_numpy(rgb).to(torch.float32)


def thumb(img: torch.Tensor, side: int) -> torch.Tensor:
    """Area-downscale an ``(H, W, 3)`` image to ``side`` pixels on the longer axis; small images are
    enlarged by a whole factor (nearest), so the titles above them stay legible."""
    h, w = img.shape[:2]
    if max(h, w) <= side:
        f = max(1, side // max(h, w))
        return img.repeat_interleave(f, 0).repeat_interleave(f, 1) if f > 1 else img
    s = side / max(h, w)
    x = torch.nn.functional.interpolate(img.permute(2, 0, 1)[None], size=(max(1, round(h * s)), max(1, round(w * s))),
                                        mode="area")
    return x[0].permute(1, 2, 0).contiguous()


# -- the panel sheet ---------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Panel:
    """One column of a panel sheet.

    Shape: ``image`` ``(H, W, 3)``; ``error`` and ``alpha`` ``(H, W)``.
    A refusal has no image and says why in ``reason``; the reference has ``alpha`` instead of an error.
    """
    method: str
    caption: str = ""
    image: torch.Tensor | None = None
    error: torch.Tensor | None = None
    alpha: torch.Tensor | None = None
    reason: str = ""

    @property
    def refused(self) -> bool:
        return self.image is None


def reference_panel(image: torch.Tensor, alpha: torch.Tensor, caption: str = "") -> Panel:
    return Panel("reference", caption, image=image, alpha=alpha)


def method_panel(method: str, image: torch.Tensor, reference: torch.Tensor, caption: str = "") -> Panel:
    """A method's image and its per-pixel largest channel error against ``reference`` ``(H, W, 3)``."""
    return Panel(method, caption, image=image, error=metrics.error_map(image, reference))


def refusal_panel(method: str, reason: str) -> Panel:
    return Panel(method, reason=str(reason) or "not supported")


def _wrap(text: str, width: int, lines: int) -> str:
    out = textwrap.wrap(text, width) or [""]
    if len(out) > lines:
        out = out[:lines - 1] + [out[lines - 1][: width - 1] + "…"]
    return "\n".join(out)


def _show(ax, img, **kw) -> object:
    ax.set_xticks([])
    ax.set_yticks([])
    for side in ax.spines.values():
        side.set_visible(False)
    return ax.imshow(img, interpolation="nearest", **kw)


def _refusal_axes(ax, panel: Panel) -> None:
    ax.set_facecolor("0.93")
    ax.set_xticks([])
    ax.set_yticks([])
    ax.set_title(panel.method, fontsize=11)
    ax.text(0.5, 0.5, "cannot render this scene:\n\n" + _wrap(panel.reason, 24, 12), ha="center", va="center",
            fontsize=9, transform=ax.transAxes, wrap=False)


def panel_figure(panels: list[Panel], *, title: str = ""):
    """The sheet as a matplotlib figure: a column per panel, a colour bar for the error maps."""
    if not panels:
        raise ValueError("panels must hold at least one panel")
    plt = _pyplot()
    n = len(panels)
    fig = plt.figure(figsize=(2.5 * n + 1.1, 6.4), layout="constrained")
    gs = fig.add_gridspec(2, n + 1, width_ratios=[1.0] * n + [0.07])
    mappable = None
    for i, p in enumerate(panels):
        if p.refused:
            _refusal_axes(fig.add_subplot(gs[:, i]), p)
            continue
        top, bottom = fig.add_subplot(gs[0, i]), fig.add_subplot(gs[1, i])
        _show(top, p.image.clamp(0, 1).numpy())
        top.set_title(p.method + ("\n" + p.caption if p.caption else ""), fontsize=10)
        if p.error is not None:
            mappable = _show(bottom, p.error.numpy(), cmap="magma", vmin=0.0, vmax=ERROR_SCALE)
            bottom.set_title("|error| against the reference", fontsize=9)
        elif p.alpha is not None:
            _show(bottom, p.alpha.clamp(0, 1).numpy(), cmap="gray", vmin=0.0, vmax=1.0)
            bottom.set_title("its opacity α\n(black 0, white 1)", fontsize=9)
        else:
            bottom.axis("off")
    fig.add_subplot(gs[0, n]).axis("off")
    cax = fig.add_subplot(gs[1, n])
    if mappable is not None:
        bar = fig.colorbar(mappable, cax=cax, extend="max")
        bar.set_ticks([ERROR_SCALE * k / 4 for k in range(5)])
        bar.ax.tick_params(labelsize=9)
        bar.set_label("largest channel error", fontsize=9)
    else:
        cax.axis("off")
    if title:
        fig.suptitle(title, fontsize=12)
    return fig


def save_panel_sheet(panels: list[Panel], path, *, title: str = "", dpi: int = 100) -> Path:
    """Write :func:`panel_figure` to ``path`` (PNG)."""
    plt = _pyplot()
    fig = panel_figure(panels, title=title)
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return Path(path)


def sweep_sheet(entries: list[tuple[dict, torch.Tensor]], ref_image: torch.Tensor, path, *, thumb_side: int) -> Path:
    """One method's sweep: each configuration's image then its error map, titled by row id."""
    from ..io import save_image_grid

    tiles, titles = [], []
    for r, img in entries:
        tiles += [thumb(img, thumb_side), thumb(colour_error(metrics.error_map(img, ref_image)), thumb_side)]
        titles += [r["id"], f"{r['id']} err"]
    return save_image_grid(tiles, path, columns=min(len(tiles), 8), titles=titles)


# -- plots ------------------------------------------------------------------------------------------------
def _log_ticks(axis, lo: float, hi: float) -> None:
    """Major ticks at 1-2-5 (fewer over many decades; evenly spaced values under a decade) with
    plain labels and no minor labels: matplotlib's default log labels crowd and overlap when a span
    is under a decade or over several."""
    from matplotlib.ticker import FixedLocator, FuncFormatter, MaxNLocator, NullFormatter

    decades = math.log10(hi / lo) if hi > lo > 0 else 0.0
    subs = (1, 2, 5) if decades < 2.2 else (1, 3) if decades < 3.5 else (1,)
    ticks = [m * 10.0 ** e for e in range(math.floor(math.log10(lo)) - 1, math.ceil(math.log10(hi)) + 1)
             for m in subs]
    ticks = [t for t in ticks if lo <= t <= hi]
    if len(ticks) < 3:  # under a decade: a few round values, evenly spaced in value
        ticks = [t for t in MaxNLocator(nbins=5).tick_values(lo, hi) if lo <= t <= hi]
    axis.set_major_locator(FixedLocator(ticks))
    axis.set_major_formatter(FuncFormatter(lambda x, _: sig(x)))
    axis.set_minor_formatter(NullFormatter())


def _padded(lo: float, hi: float, frac: float = 0.08) -> tuple[float, float]:
    """Log-axis limits a fraction of the span beyond the data, so no marker sits on the frame."""
    span = math.log10(hi / lo) if hi > lo else 0.3
    return lo / 10 ** (frac * span + 0.02), hi * 10 ** (frac * span + 0.02)


def _label_points(ax, pts: list[dict]) -> None:
    """Row ids beside the Pareto front's points, turned inwards near the right or top edge so no
    label leaves the axes."""
    for r in pts:
        fx, fy = ax.transAxes.inverted().transform(ax.transData.transform((r["seconds"], r["ssim"])))
        dx, ha = (-5, "right") if fx > 0.8 else (5, "left")
        dy, va = (-6, "top") if fy > 0.9 else (4, "bottom")
        ax.annotate(r["id"], (r["seconds"], r["ssim"]), xytext=(dx, dy), textcoords="offset points", ha=ha, va=va,
                    fontsize=7, color="0.25")


def pareto_plot(out_dir: Path, scene: str, rows: list[dict], methods: list[str], targets: tuple) -> str | None:
    """``<scene>_pareto.png``: every configuration's frame time against its SSIM, defaults circled,
    the Pareto front stepped and its points labelled by row id. Returns the file name."""
    from .derive import ok

    pts = [r for r in rows if r["kind"] == "sweep" and ok(r) and r.get("ssim") is not None and r["seconds"] > 0]
    if not pts:
        return None
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7.6, 4.6), layout="constrained")
    markers = "osD^vP*Xh<>"
    for i, m in enumerate(methods):
        mine = [r for r in pts if r["method"] == m]
        if not mine:
            continue
        colour = f"C{i % 10}"
        ax.scatter([r["seconds"] for r in mine], [r["ssim"] for r in mine], s=24, color=colour,
                   marker=markers[i % len(markers)], label=m, alpha=0.85)
        dft = [r for r in mine if r["knob"] == "default"]
        ax.scatter([r["seconds"] for r in dft], [r["ssim"] for r in dft], s=80, facecolors="none",
                   edgecolors=colour, linewidths=1.5)
    front = sorted((r for r in pts if r.get("pareto")), key=lambda r: r["seconds"])
    if front:
        ax.step([r["seconds"] for r in front], [r["ssim"] for r in front], where="post", color="k", lw=1,
                label="Pareto front", zorder=0)
    for t in targets:
        ax.axhline(t, color="0.6", lw=0.7, ls=":")
    ax.set_xscale("log")
    lo, hi = _padded(min(r["seconds"] for r in pts), max(r["seconds"] for r in pts))
    ax.set_xlim(lo, hi)
    _log_ticks(ax.xaxis, lo, hi)
    low = min(r["ssim"] for r in pts)
    ax.set_ylim(max(0.0, min(low, min(targets)) - 0.02), 1.004)
    ax.set_xlabel("frame time (s, median; log scale)", fontsize=10)
    ax.set_ylabel("SSIM against the reference", fontsize=10)
    ax.set_title(f"{scene}: every configuration (circled: defaults; labels: row ids of the front)", fontsize=10)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0)
    fig.canvas.draw()  # the layout fixes the axes' size, which the labels' placement reads
    _label_points(ax, front)
    name = f"{safe(scene)}_pareto.png"
    fig.savefig(out_dir / name, dpi=90)
    plt.close(fig)
    return name


def scaling_plot(out_dir: Path, scene: str, fits: list[dict], methods: list[str]) -> str | None:
    """``<scene>_scaling.png``: time against volume edge and image width, log-log, with the fitted
    power laws. Returns the file name."""
    if not fits:
        return None
    plt = _pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(9.6, 4.0), layout="constrained")
    for ax, axis, xlabel in ((axes[0], "volume", "volume edge n (n³ samples)"),
                             (axes[1], "image", "image width w (w² pixels)")):
        mine = [f for f in fits if f["axis"] == axis]
        for i, m in enumerate(methods):
            f = next((f for f in mine if f["method"] == m), None)
            if f is None:
                continue
            xs = [p[0] for p in f["points"]]
            ys = [p[1] for p in f["points"]]
            colour = f"C{i % 10}"
            ax.plot(xs, ys, "o", color=colour, ms=4)
            fx = [min(xs), max(xs)]
            ax.plot(fx, [math.exp(f["log_intercept"]) * x ** f["exponent"] for x in fx], "-", color=colour,
                    lw=1, label=f"{m}: exponent {f2(f['exponent'])}")
        ax.set_xscale("log")
        ax.set_yscale("log")
        xs_all = sorted({p[0] for f in mine for p in f["points"]})
        ys_all = [p[1] for f in mine for p in f["points"] if p[1] > 0]
        if xs_all:
            from matplotlib.ticker import FixedLocator, FuncFormatter, NullFormatter

            ax.set_xlim(*_padded(xs_all[0], xs_all[-1], 0.05))
            ax.xaxis.set_major_locator(FixedLocator(xs_all))
            ax.xaxis.set_major_formatter(FuncFormatter(lambda x, _: sig(x)))
            ax.xaxis.set_minor_formatter(NullFormatter())
        if ys_all:
            lo, hi = _padded(min(ys_all), max(ys_all), 0.05)
            ax.set_ylim(lo, hi)
            _log_ticks(ax.yaxis, lo, hi)
        ax.set_xlabel(xlabel, fontsize=10)
        ax.set_ylabel("frame time (s)", fontsize=10)
        ax.grid(alpha=0.3, which="both")
        if mine:
            ax.legend(fontsize=8)
    fig.suptitle(f"{scene}: time against size, default options (log-log least-squares fits)", fontsize=10)
    name = f"{safe(scene)}_scaling.png"
    fig.savefig(out_dir / name, dpi=90)
    plt.close(fig)
    return name
