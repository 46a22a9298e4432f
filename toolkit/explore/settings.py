"""From the page's settings to toolkit objects, and from results back to pictures.

The transfer function of the editor (opacity control points over the value range, a colormap or
the scene's own colours), Levoy's and the curvature and label TFs built from it, the compositing
operator, a scene for a user's volume, the value histogram, the memory guard, and the PNG data
URLs the page shows. Public API only: these build toolkit objects, they compute no rendering.
"""
from __future__ import annotations

import base64
import io as _io
import math
import os

import numpy as np
import torch

from .. import metrics, scenes
from ..camera import Camera
from ..compositing import MIP, Alpha, Average, FirstHit, MinIP, XRay
from ..scene import Scene
from ..transfer import (CurvatureTransferFunction, LabelTransferFunction, TransferFunction,
                        TransferFunction1D, TransferFunction2D)

REFERENCE = "reference"
OPERATORS = ("alpha", "mip", "minip", "average", "xray", "first_hit")
COLORMAPS = ("scene", "viridis", "magma", "inferno", "plasma", "cividis", "gray", "bone", "hot",
             "coolwarm", "turbo")
PRESETS = ("scene", "ramp", "surface", "two_surfaces", "dense")
ERROR_SCALE = 0.25                  #: |Δ| shown white in the error maps
HIST_BINS = 64


def png_data_url(image: torch.Tensor) -> str:
    """``(H, W, 3)`` or ``(H, W)`` in [0, 1] -> a ``data:image/png`` URL."""
    from PIL import Image

    a = (image.detach().float().clamp(0, 1) * 255 + 0.5).to(torch.uint8).cpu().numpy()
    buf = _io.BytesIO()
    Image.fromarray(a).save(buf, format="PNG", compress_level=1)
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode()


def error_image(image: torch.Tensor, ref: torch.Tensor) -> torch.Tensor:
    """The per-pixel error against the reference as an ``inferno`` picture, 0..ERROR_SCALE."""
    import matplotlib

    e = (metrics.error_map(image, ref) / ERROR_SCALE).clamp(0, 1).numpy()
    return torch.as_tensor(matplotlib.colormaps["inferno"](e)[..., :3], dtype=torch.float32)


# -- memory guard --------------------------------------------------------------------------------
def memory_budget() -> int:
    """Bytes a render may use: half the memory available now (at least 1 GB)."""
    try:
        avail = os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        avail = 8 << 30
    return max(int(avail * 0.5), 1 << 30)


def estimate_bytes(scene: Scene, method: str) -> int:
    """A coarse upper estimate of a render's memory: the volume and its cached derived fields
    (value, gradients, classified RGBA, pyramids: about 16 floats a voxel, float64 for the
    reference) plus the per-pixel working set (a few hundred floats a pixel)."""
    voxels = math.prod(scene.volume.shape)
    pixels = scene.camera.width * scene.camera.height
    word = 8 if method == REFERENCE else 4
    return voxels * word * 16 + pixels * word * 256


def check_size(scene: Scene, method: str, budget: int | None = None) -> None:
    """A ValueError with the estimate when ``method`` would need more memory than the budget."""
    budget = memory_budget() if budget is None else budget
    need = estimate_bytes(scene, method)
    if need > budget:
        shape = "×".join(map(str, scene.volume.shape))
        raise ValueError(f"too large: {method} on a {shape} volume at {scene.camera.width}×"
                         f"{scene.camera.height} needs about {need / 1e9:.1f} GB (estimate), more than "
                         f"the {budget / 1e9:.1f} GB allowed here; choose a smaller size or image")


# -- transfer functions --------------------------------------------------------------------------
def simplify_points(xs: list[float], ys: list[float], tol: float = 1e-3) -> list[list[float]]:
    """Drop points that lie on the line through their neighbours (keeps the ends)."""
    pts = list(zip(xs, ys))
    keep = [pts[0]] if pts else []
    for i in range(1, len(pts) - 1):
        (x0, y0), (x1, y1), (x2, y2) = keep[-1], pts[i], pts[i + 1]
        t = (x1 - x0) / (x2 - x0) if x2 != x0 else 0.0
        if abs(y0 + t * (y2 - y0) - y1) > tol:
            keep.append(pts[i])
    if len(pts) > 1:
        keep.append(pts[-1])
    return [[float(x), float(y)] for x, y in keep]


def editor_points_of(tf: TransferFunction, lo: float, hi: float) -> list[list[float]] | None:
    """A 1-D TF's opacity as editor points ``[[x in 0..1, alpha], ...]`` over [lo, hi]."""
    base = tf.base if isinstance(tf, CurvatureTransferFunction) else tf
    if not isinstance(base, TransferFunction1D):
        return None
    p = base.points
    span = (hi - lo) or 1.0
    xs = ((p[:, 0] - lo) / span).clamp(0, 1).tolist()
    return simplify_points(xs, p[:, 4].tolist())


def preset_points(name: str) -> list[list[float]]:
    """Opacity control points ``[[x in 0..1, alpha], ...]`` of a preset."""
    return {"ramp": [[0.0, 0.0], [1.0, 0.8]],
            "surface": [[0.0, 0.0], [0.45, 0.0], [0.5, 0.9], [0.55, 0.0], [1.0, 0.0]],
            "two_surfaces": [[0.0, 0.0], [0.25, 0.0], [0.3, 0.3], [0.35, 0.0], [0.65, 0.0], [0.7, 0.9],
                             [0.75, 0.0], [1.0, 0.0]],
            "dense": [[0.0, 0.0], [0.1, 0.9], [1.0, 1.0]]}[name]


def clean_points(points) -> list[tuple[float, float]]:
    """Editor points clamped to [0, 1]², sorted, with strictly increasing x."""
    try:
        pts = sorted((min(max(float(x), 0.0), 1.0), min(max(float(a), 0.0), 1.0)) for x, a in points)
    except (TypeError, ValueError):
        raise ValueError("tf_points must be a list of [x, alpha] pairs") from None
    if not pts:
        raise ValueError("the transfer function needs at least one control point")
    out = [pts[0]]
    for x, a in pts[1:]:
        out.append((max(x, out[-1][0] + 1e-6), a))
    return out


def editor_tf(points, cmap: str, lo: float, hi: float, scene_tf: TransferFunction | None) -> TransferFunction1D:
    """The editor's 1-D TF: opacity through ``points`` over [lo, hi], colours from ``cmap`` (or, for
    "scene", from the scene's own 1-D TF evaluated at the points and at its own points)."""
    span = (hi - lo) or 1.0
    op = [(lo + x * span, a) for x, a in clean_points(points)]
    base = scene_tf.base if isinstance(scene_tf, CurvatureTransferFunction) else scene_tf
    if cmap != "scene" or not isinstance(base, TransferFunction1D):
        return TransferFunction1D.from_colormap("viridis" if cmap == "scene" else cmap, op, range=(lo, hi))
    vs = torch.unique(torch.cat([torch.tensor([v for v, _ in op], dtype=torch.float64),
                                 base.points[:, 0].clamp(min(lo, op[0][0]), max(hi, op[-1][0]))]))
    rgb = base.classify(vs)[..., :3].clamp(0, 1)
    ov = torch.tensor([v for v, _ in op], dtype=torch.float64)
    oa = torch.tensor([a for _, a in op], dtype=torch.float64)
    a = torch.from_numpy(np.interp(vs.numpy(), ov.numpy(), oa.numpy()))
    return TransferFunction1D(torch.cat([vs[:, None], rgb.to(torch.float64), a[:, None]], 1),
                              opacity_unit_distance=base.opacity_unit_distance)


def tf_kinds(base: Scene) -> list[str]:
    """The TF kinds the page offers for a scene: the editor's 1-D TF, the scene's own TF when it is
    another kind, Levoy's iso-contours over value × gradient magnitude at the editor's points,
    curvature colouring (any volume: gradient and Hessian come from the data) and label colours
    where the volume has labels."""
    kinds = ["editor"]
    if not isinstance(base.transfer, TransferFunction1D):
        kinds.append("scene")
    kinds += ["levoy_2d", "curvature"]
    if base.volume.labels is not None:
        kinds.append("labels")
    return kinds


def levoy_tf(tf: TransferFunction1D, volume) -> TransferFunction2D:
    """Levoy's iso-value contours at the editor's non-transparent points (their colour and
    opacity), two voxels thick."""
    p = tf.points
    keep = p[p[:, 4] > 0]
    if keep.shape[0] == 0:
        raise ValueError("the levoy_2d TF needs a control point with opacity above 0")
    return TransferFunction2D(keep.tolist(), width=2.0 * volume.min_spacing)


def label_tf(volume, cmap: str) -> LabelTransferFunction:
    """Each label of the volume a colour of ``cmap`` (label 0 transparent)."""
    import matplotlib

    ids = [int(v) for v in torch.unique(volume.labels).tolist() if int(v) != 0]
    cm = matplotlib.colormaps["tab10" if cmap == "scene" else cmap]
    colours = {i: (*cm((n % 10) / 9 if cmap == "scene" else (n + 1) / (len(ids) + 1))[:3], 0.3)
               for n, i in enumerate(ids)}
    return LabelTransferFunction(colours)


# -- scenes --------------------------------------------------------------------------------------
def default_tf(volume) -> TransferFunction1D:
    """A TF for a user's volume, from its value histogram: transparent up to the 60th percentile
    of the non-background values, rising to 0.6 at the maximum (``scenes.from_volume`` is used
    instead where it exists)."""
    lo, hi = volume.value_range
    d = volume.data.flatten()
    if d.numel() > 1 << 20:
        d = d[torch.randperm(d.numel())[: 1 << 20]]
    inside = d[d > lo + 1e-6 * (hi - lo)]
    start = float(torch.quantile(inside.double(), 0.6)) if inside.numel() else lo
    if not hi > start:
        start, hi = lo, (hi if hi > lo else lo + 1.0)
    return TransferFunction1D.from_colormap("viridis", [(start, 0.0), (hi, 0.6)], range=(lo, hi))


def volume_scene(volume, *, name: str, width: int, tf=None) -> Scene:
    """A Scene for a user's volume (the toolkit's ``scenes.from_volume`` when it exists)."""
    from_volume = getattr(scenes, "from_volume", None)
    if from_volume is not None:
        scene = from_volume(volume, width=width, **({"transfer": tf} if tf is not None else {}))
        return scene.replace(name=name)
    cam = Camera.orbit(volume, 30.0, 20.0, width=width, height=width)
    return Scene(volume=volume, transfer=tf if tf is not None else default_tf(volume), camera=cam, name=name)


def parse_transfer(tf, volume):
    """``tf`` as a TransferFunction: one already, or a spec for ``scenes.parse_tf`` where it exists."""
    if tf is None or isinstance(tf, TransferFunction):
        return tf
    parse_tf = getattr(scenes, "parse_tf", None)
    if parse_tf is None:
        raise ValueError(f"tf must be a toolkit TransferFunction, got {type(tf).__name__}")
    return parse_tf(tf, volume=volume)


def histogram(volume, bins: int = HIST_BINS) -> list[float]:
    """Normalized log-count histogram of the volume's values, ``bins`` bars in [0, 1]."""
    lo, hi = volume.value_range
    h = torch.histc(volume.data.float().flatten(), bins=bins, min=lo, max=hi if hi > lo else lo + 1)
    h = torch.log1p(h)
    return (h / h.max().clamp_min(1e-12)).tolist()


def operator(name: str, threshold: float, scale: float, base: Scene):
    """The compositing object for the page's operator choice."""
    if name == "two_level":
        return base.compositing
    if name not in OPERATORS:
        raise ValueError(f"op must be one of {', '.join(OPERATORS)}; got {name!r}")
    if name == "xray":
        return XRay(scale=float(scale))
    if name == "first_hit":
        return FirstHit(float(threshold))
    return {"alpha": Alpha, "mip": MIP, "minip": MinIP, "average": Average}[name]()
