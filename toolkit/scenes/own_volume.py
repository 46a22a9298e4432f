"""A scene for your own volume (:func:`from_volume`) and the transfer functions derived from a
volume: the histogram default (:func:`default_tf`), the ``--tf`` specs of the command line
(:func:`parse_tf`) and the ramp that suits the ray-profile operators (:func:`profile_tf`)."""
from __future__ import annotations

import json
import os
import re
from pathlib import Path

import torch

from ..camera import Camera
from ..compositing import MIP, Average, MinIP, as_compositing
from ..scene import Scene
from ..transfer import TransferFunction1D
from ..volume import Volume

def _is_profile(op) -> bool:
    return isinstance(op, (MIP, MinIP, Average))


def profile_tf(transfer: TransferFunction1D, volume: Volume, compositing="mip", *,
               samples: int = 32) -> TransferFunction1D:
    """A TF for the ray-profile operators (mip / minip / average) from an alpha-compositing TF.

    Those operators map one value per ray (its max, min or mean) through the TF as the pixel's final
    opacity, so a TF made for alpha compositing (small opacities per unit distance) shows almost
    nothing. This keeps ``transfer``'s colours and replaces its opacity by a linear ramp from 0 where
    ``transfer`` starts to show anything (its last fully transparent point before the first opaque
    one; the volume's minimum if it is opaque from the start) to 1 at the largest value the operator
    can return: the volume's maximum for mip and minip, so what the scene hid stays hidden. For
    average the ramp runs from the minimum to the largest mean along a grid axis (a ray's mean mixes
    in the empty space and stays far below the maximum). Above the ramp the opacity stays 1.
    """
    vmin, hi = volume.value_range
    average = isinstance(as_compositing(compositing), Average)
    if average:
        data = volume.data.detach().to(torch.float64)
        hi = max(float(data.mean(dim=d).max()) for d in range(3))
    pts = transfer.points.detach().cpu()
    shown = (pts[:, 4] > 0).nonzero()
    lo = vmin
    if not average and len(shown) and int(shown[0]) > 0:
        lo = max(vmin, float(pts[int(shown[0]) - 1, 0]))
    if not hi > lo:
        lo = vmin
    if not hi > lo:
        hi = lo + 1.0
    xs = torch.linspace(lo, hi, samples, dtype=torch.float64)
    rgb = transfer.classify(xs)[:, :3].clamp(0, 1)
    ramp = (xs - lo) / (hi - lo)
    pts = torch.cat([xs[:, None], rgb, ramp[:, None]], 1)
    return TransferFunction1D(pts.tolist(), opacity_unit_distance=transfer.opacity_unit_distance)


DEFAULT_COLORMAP = "viridis"


def _as_volume(volume) -> Volume:
    if isinstance(volume, Volume):
        return volume
    if isinstance(volume, (str, os.PathLike)):
        from ..io import load as load_volume

        return load_volume(volume)
    raise ValueError(f"volume must be a toolkit.Volume or a path to a volume file, got {type(volume).__name__}")


def _default_alpha(volume: Volume) -> float:
    """Opacity per unit distance for an auto TF: about ten fully weighted samples along the longest
    axis make a ray opaque, whatever the volume's size (capped at 0.8 for tiny volumes)."""
    return min(0.8, 10.0 / max(volume.shape))


def histogram_ramp(volume: Volume) -> tuple[float, float]:
    """``(lo, hi)``: the value range of the default opacity ramp of :func:`from_volume`.

    The background is taken to be the values at the volume's minimum (air, zero padding: usually
    the most common value); over the remaining voxels the ramp runs from their median to their
    99.5th percentile, so the densest half of the structure shows and the outliers do not set the
    scale. Falls back to the whole range when no such voxels exist (a constant volume).
    """
    data = volume.data.detach().reshape(-1)
    if data.numel() > 2_000_000:  # a strided subset gives the same quantiles to well below a bin
        data = data[:: data.numel() // 1_000_000]
    data = data.to(torch.float64)
    vmin, vmax = float(data.min()), float(data.max())
    if not vmax > vmin:
        return vmin, vmin + 1.0
    fg = data[data > vmin + 1e-6 * (vmax - vmin)]
    if fg.numel() < 2:
        return vmin, vmax
    lo, hi = (float(v) for v in torch.quantile(fg.cpu(), torch.tensor([0.5, 0.995], dtype=torch.float64)))
    if not hi > lo:
        lo, hi = vmin, vmax
    return lo, hi


def _ramp_tf(colormap: str, lo: float, hi: float, alpha: float) -> TransferFunction1D:
    """Colours of ``colormap`` over [lo, hi]; opacity 0 up to ``lo``, rising linearly to ``alpha``
    at ``hi`` and held there."""
    return TransferFunction1D.from_colormap(colormap, [(lo, 0.0), (hi, alpha)], range=(lo, hi))


def default_tf(volume: Volume, colormap: str = DEFAULT_COLORMAP) -> TransferFunction1D:
    """The histogram-based default TF of :func:`from_volume` (see :func:`histogram_ramp`)."""
    lo, hi = histogram_ramp(volume)
    return _ramp_tf(colormap, lo, hi, _default_alpha(volume))


_RAMP = re.compile(r"^\s*([0-9]*\.?[0-9]+(?:[eE][-+]?[0-9]+)?)\s*-\s*([0-9]*\.?[0-9]+(?:[eE][-+]?[0-9]+)?)\s*$")


def parse_tf(spec: str, volume: Volume | None = None) -> TransferFunction1D:
    """A 1-D transfer function from a ``--tf`` spec.

    Forms:
        ``"viridis"``: a matplotlib colormap with the default opacity ramp of :func:`default_tf`
            (from ``volume``'s histogram; over [0, 1] without a volume).
        ``"viridis:0.2-0.8"``: opacity 0 at 20 % of the volume's value range rising to the maximum
            at 80 % (fractions in [0, 1], lo < hi), colours over the same span.
        ``"magma:0.3-1.0:0.6"``: the same with the maximum opacity (0 < a <= 1; default about ten
            samples' worth per longest axis, see :func:`from_volume`).
        ``"tf.json"``: a path to a JSON file holding control points ``[[value, r, g, b, a], ...]``
            (values in the volume's units, increasing; colour and opacity in [0, 1]), or an object
            ``{"points": [...]}``.
    Opacities are per unit distance (the smallest spacing) for alpha compositing.
    Raises:
        ValueError naming ``--tf`` for an unknown colormap, a malformed ramp or a bad file.
    """
    if not isinstance(spec, str) or not spec.strip():
        raise ValueError(f"--tf must be a colormap name (e.g. 'viridis:0.2-0.8') or a JSON file, got {spec!r}")
    spec = spec.strip()
    if spec.lower().endswith(".json") or os.sep in spec or Path(spec).is_file():
        return _tf_from_json(Path(spec).expanduser())
    name, *rest = spec.split(":")
    import matplotlib

    if name not in matplotlib.colormaps:
        raise ValueError(f"--tf {spec!r}: unknown colormap {name!r} (any matplotlib colormap, e.g. viridis, "
                         f"magma, inferno, bone; or a .json file of [value, r, g, b, a] points)")
    if len(rest) > 2:
        raise ValueError(f"--tf {spec!r}: expected NAME[:LO-HI[:ALPHA]], e.g. 'magma:0.3-1.0:0.6'")
    if volume is not None:
        vmin, vmax = volume.value_range
    else:
        vmin, vmax = 0.0, 1.0
    if not vmax > vmin:
        vmax = vmin + 1.0
    alpha = _default_alpha(volume) if volume is not None else 0.5
    if len(rest) == 2:
        try:
            alpha = float(rest[1])
        except ValueError:
            raise ValueError(f"--tf {spec!r}: the maximum opacity must be a number in (0, 1], got {rest[1]!r}") from None
        if not 0 < alpha <= 1:
            raise ValueError(f"--tf {spec!r}: the maximum opacity must lie in (0, 1], got {alpha}")
    if rest:
        m = _RAMP.match(rest[0])
        if m is None:
            raise ValueError(f"--tf {spec!r}: the ramp must be LO-HI fractions of the value range, e.g. 0.2-0.8; "
                             f"got {rest[0]!r}")
        f_lo, f_hi = float(m.group(1)), float(m.group(2))
        if not (0 <= f_lo < f_hi <= 1):
            raise ValueError(f"--tf {spec!r}: the ramp needs 0 <= LO < HI <= 1, got {f_lo}-{f_hi}")
        lo, hi = vmin + f_lo * (vmax - vmin), vmin + f_hi * (vmax - vmin)
    elif volume is not None:
        lo, hi = histogram_ramp(volume)
    else:
        lo, hi = vmin, vmax
    return _ramp_tf(name, lo, hi, alpha)


def _tf_from_json(path: Path) -> TransferFunction1D:
    if not path.is_file():
        raise ValueError(f"--tf: no such file {str(path)!r} (give a colormap name or a JSON file of points)")
    try:
        points = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"--tf {str(path)!r}: not a readable JSON file ({exc})".replace("\n", " ")) from None
    if isinstance(points, dict):
        points = points.get("points")
    if not isinstance(points, list) or not points or not all(
            isinstance(p, list) and len(p) == 5 and all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                                        for v in p) for p in points):
        raise ValueError(f"--tf {str(path)!r}: expected a JSON list of [value, r, g, b, a] points")
    try:
        return TransferFunction1D(points)
    except ValueError as exc:
        raise ValueError(f"--tf {str(path)!r}: {exc}") from None


def from_volume(volume, *, transfer=None, width: int = 256, height: int | None = None, azimuth: float = 30.0,
                elevation: float = 20.0, fov: float | None = None, compositing="alpha", shading=None,
                background=(0.0, 0.0, 0.0)) -> Scene:
    """A scene for your own volume: a :class:`Volume`, or a path read by :func:`toolkit.io.load`.

    ``transfer``: a transfer function, a ``--tf`` spec string (:func:`parse_tf`), or None for the
    histogram default (:func:`default_tf`): the ``viridis`` colours over an opacity ramp from the
    median to the 99.5th percentile of the non-background values (the background: the voxels at the
    volume's minimum), with a maximum opacity of ``min(0.8, 10 / longest axis)`` per unit distance,
    so that a ray through the whole volume is just about opaque. For the profile operators (mip,
    minip, average) the default is a ramp over the whole value range reaching full opacity at the
    maximum (:func:`profile_tf`). The camera orbits the volume (:meth:`Camera.orbit`);
    ``height`` defaults to ``width``.
    """
    vol = _as_volume(volume)
    op = as_compositing(compositing)
    if transfer is None:
        transfer = default_tf(vol)
        if _is_profile(op):
            transfer = profile_tf(transfer, vol, op)
    elif isinstance(transfer, str):
        transfer = parse_tf(transfer, vol)
    height = width if height is None else height
    camera = Camera.orbit(vol, azimuth, elevation, width=width, height=height, fov=fov)
    return Scene(volume=vol, transfer=transfer, camera=camera, compositing=op, shading=shading,
                 background=background, name=vol.name)
