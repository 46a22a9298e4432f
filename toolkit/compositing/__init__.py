"""Ray-profile operators, written to composite a segment (a run of samples) at a time.

Every operator keeps a small per-ray state and folds in runs of samples in ray order (front to
back); the result of a segment is a premultiplied colour and an opacity ``(C, A)``, and segment
results combine with :func:`over`. Ray casters feed chunks of samples; two-level rendering feeds the
samples of each labelled region to that region's operator and composites the region results.

Samples arrive as ``(R, S)`` tensors: ``value``, ``length`` (the world length each sample stands
for; 0 marks padding), and for alpha compositing ``rgb (3, R, S)`` (channel first, as the samplers
return it) and ``log_t (R, S)`` = the sample's ``ln(1 - α')`` after opacity correction (≤ 0).

Object-order methods composite whole planes of pixels at once (a splat's sheets, shear-warp's
slices): :func:`alpha_planes` (log transmittance, as the rays) and :func:`over_planes`
(transmittance and premultiplied colour, as a table gives them) are the alpha step for a stack of
planes ``(K, *P)``, and :func:`reduce_planes` folds planes into a mip / minip / average / xray
accumulator through the operators' own ``accumulate``.

Modules: :mod:`.operators` (the ray operators, :func:`over`, the transmittance floor),
:mod:`.planes` (the same steps for stacks of planes) and :mod:`.two_level` (:class:`TwoLevel`, an
operator per labelled region).
"""
from .operators import (LOG_T_FLOOR, OPERATORS, T_FLOOR, MIP, Alpha, Average, Compositing, FirstHit, MinIP, XRay,
                        accumulate_premultiplied, accumulate_premultiplied_at, as_compositing, classify_profile, floor_transmittance,
                        on_background, over)
from .planes import alpha_planes, over_planes, reduce_planes
from .two_level import TwoLevel

__all__ = ["Compositing", "Alpha", "MIP", "MinIP", "Average", "XRay", "FirstHit", "TwoLevel", "OPERATORS",
           "as_compositing", "classify_profile", "over", "on_background", "floor_transmittance", "LOG_T_FLOOR",
           "T_FLOOR", "accumulate_premultiplied", "accumulate_premultiplied_at", "alpha_planes", "over_planes", "reduce_planes"]
