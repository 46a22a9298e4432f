"""Transfer functions: sample fields -> colour and opacity.

Every transfer function declares the fields it ``needs`` ("value", "gradient_magnitude",
"labels", ...), so the plan computes exactly those. ``classify`` is the exact evaluation (any dtype,
used by the reference method and pre-classification); 1-D functions also give a lookup table for the
fast paths. Opacities are per ``opacity_unit_distance`` world units (None: the volume's smallest
spacing) and are corrected for the actual step with :func:`correct_opacity`.

The package: :mod:`.opacity` (opacity correction, the value table), :mod:`.functions` (1-D, 2-D,
label TFs), :mod:`.preintegration`, :mod:`.zoo` (curvature, fuzzy, region of interest, styles).
"""
from __future__ import annotations

from .opacity import (correct_opacity, corrected_opacity_from_log, log_transmittance,
                      MIN_LOG_TRANSMITTANCE, ValueTable)
from .functions import (LabelTransferFunction, TransferFunction, TransferFunction1D,
                        TransferFunction2D)
from .preintegration import preintegration_table
from .zoo import (CurvatureTransferFunction, FuzzyTransferFunction, matcap, RegionOfInterest,
                  StyleTransferFunction)

__all__ = ["correct_opacity", "corrected_opacity_from_log", "CurvatureTransferFunction",
           "FuzzyTransferFunction", "LabelTransferFunction", "log_transmittance", "matcap",
           "MIN_LOG_TRANSMITTANCE", "preintegration_table", "RegionOfInterest",
           "StyleTransferFunction", "TransferFunction", "TransferFunction1D", "TransferFunction2D",
           "ValueTable"]


