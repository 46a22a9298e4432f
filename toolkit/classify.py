"""The classification stage: gather the fields a transfer function needs, then classify.

Every transfer function declares the fields it ``needs`` beyond the value ("gradient_magnitude",
"curvature", "labels", "position", "normal_eye"); every method hands what it has sampled to
:func:`tf_inputs`, which derives exactly those fields the same way for all of them (so two methods'
images differ by their sampling, never by how a TF input was computed). :func:`classify_grid` is
pre-classification: the same at every grid point, in float64.

The fast post-classification path of a 1-D TF is :class:`toolkit.transfer.ValueTable` (a
nearest-bin table with a stated error bound); opacity correction for the step is
:func:`toolkit.transfer.correct_opacity` (or its log-form twin
:func:`toolkit.transfer.corrected_opacity_from_log`).
"""
from __future__ import annotations

import torch

from . import reconstruction as rec
from .shading import eye_normals, vector_length

#: the TF inputs derived from the gradient
GRADIENT_FIELDS = frozenset({"gradient_magnitude", "curvature", "normal_eye"})


def _get(x):
    return x() if callable(x) else x


def hessian_from_planes(h: torch.Tensor) -> torch.Tensor:
    """Symmetric Hessians from their six distinct entries (xx, xy, xz, yy, yz, zz) as sampled
    channels.

    Shape:
        h ``(6, *S)`` -> ``(*S, 3, 3)``.
    """
    return torch.stack([h[0], h[1], h[2], h[1], h[3], h[4], h[2], h[4], h[5]], -1).reshape(*h.shape[1:], 3, 3)


def tf_inputs(needs, *, gradient: torch.Tensor | None = None, hessian=None, curvature=None,
              labels=None, position=None, camera=None) -> dict:
    """The keyword fields of ``tf.classify`` for a TF that ``needs`` them, from sampled data.

    ``gradient``: channel first ``(3, *S)`` (as the samplers return it; world units);
    ``hessian`` ``(*S, 3, 3)`` (or a callable giving it), used for "curvature" unless
    ``curvature`` (a pair ``(k1, k2)``, each ``(*S)``) is given; ``labels`` ``(*S)``;
    ``position`` world points ``(*S, 3)``; ``camera`` for "normal_eye". ``labels``, ``position``
    and ``curvature`` may be callables: they are evaluated only when the TF needs them.

    Returns a dict with exactly the needed keys among "gradient_magnitude" ``(*S)``, "curvature"
    (a pair of ``(*S)``), "labels", "position" ``(*S, 3)``, "normal_eye" ``(*S, 3)``.
    """
    out = {}
    if "gradient_magnitude" in needs:
        out["gradient_magnitude"] = vector_length(gradient)
    if "curvature" in needs:
        if curvature is not None:
            out["curvature"] = _get(curvature)
        else:
            out["curvature"] = rec.curvatures_from_derivatives(gradient.movedim(0, -1), _get(hessian))
    if "normal_eye" in needs:
        out["normal_eye"] = eye_normals(gradient.movedim(0, -1), camera)
    if "labels" in needs:
        out["labels"] = _get(labels)
    if "position" in needs:
        out["position"] = _get(position)
    return out


def grid_inputs(volume, tf, *, camera=None) -> dict:
    """:func:`tf_inputs` at every grid point, in float64: central-difference gradients and
    Hessians of the grid, the labels, the grid points' world positions.

    Shape:
        fields ``(D, H, W)``, ``(D, H, W, 3)`` (position, eye normals), curvature a pair.
    """
    needs = tf.needs
    grad = rec.grid_gradient(volume).to(torch.float64) if needs & GRADIENT_FIELDS else None

    def hessian():
        return rec.grid_hessian(volume).to(torch.float64).movedim(0, -1).movedim(0, -1)

    return tf_inputs(needs, gradient=grad, hessian=hessian, labels=lambda: volume.labels,
                     position=lambda: volume.grid_points(torch.float64), camera=camera)


def classify_grid(volume, tf, *, camera=None) -> torch.Tensor:
    """Pre-classification: RGBA at every grid point, float64 ``(D, H, W, 4)`` (``camera`` for
    view-dependent TFs such as the lit-sphere styles)."""
    return tf.classify(volume.data.to(torch.float64), **grid_inputs(volume, tf, camera=camera))


def classify(tf, value: torch.Tensor, **sampled) -> torch.Tensor:
    """``tf.classify(value, **tf_inputs(tf.needs, **sampled))``: RGBA ``(*S, 4)``."""
    return tf.classify(value, **tf_inputs(tf.needs, **sampled))


