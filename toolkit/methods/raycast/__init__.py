"""Image-order ray casting (Levoy 1988), vectorized over chunks of rays and runs of samples.

Per chunk of rays, samples are taken in runs of ``chunk_samples`` along the ray lattice (see
``_rays``): reconstruction (one batched ``grid_sample`` over all fields the plan needs),
classification (post, pre, or pre with opacity-weighted colours), optional Blinn-Phong shading, and
compositing of the run by the scene's operator. Rays that finished or terminated early are dropped
from the working set after each run (compaction), so dead rays cost nothing. Front-to-back alpha
compositing of a post-classified 1-D TF takes a dense fast path (:func:`.march.march_dense`): rays
sorted by length, whole-step samples read premultiplied from a per-step table, and with skipping
one stretch per ray between its first and last sample outside empty space.

The package, along the caster's seams: :mod:`.options` (knobs and support check), :mod:`.sources`
(view-independent samplers and tables), :mod:`.frame` (what a frame's chunks share: the lattice),
:mod:`.samples` (classification and shading of a run), :mod:`.march` (the chunk loop, first hit),
:mod:`.render` (the frame).
"""
from __future__ import annotations

from ...shading import eye_normals
from ...transfer import ValueTable
from .. import MethodSpec, register
from .frame import Frame
from .options import CLASSIFICATIONS, ORDERS, SKIPPING, RaycastOptions, supports
from .render import render, render_rays
from .sources import make_skipper, needs_labels_only, shades_visible_only

__all__ = ["CLASSIFICATIONS", "ORDERS", "SKIPPING", "Frame", "RaycastOptions", "ValueTable", "eye_normals",
           "make_skipper", "needs_labels_only", "render", "render_rays", "shades_visible_only", "supports"]

register(MethodSpec("raycast", RaycastOptions, render, supports, "image-order",
                    "ray casting: chunks of rays, grid_sample reconstruction, post/pre classification",
    sweeps={"step": (1.0, 0.25, 0.125), "filter": ("nearest", "cubic_bspline", "catmull_rom", "cubic_bspline_interp",
                                                   "cubic_bspline_quasi", "quintic_bspline_interp"),
            "gradient": ("filter",), "classification": ("post", "pre", "pre_weighted"),
            "order": ("back_to_front",), "early_termination": (0.999, 0.99, 0.95),
            "skipping": ("octree", "distance", "auto"), "block": (4, 8)},
    combos=({"step": 1.0, "early_termination": 0.99, "skipping": "octree"},
            {"step": 0.25, "early_termination": 0.99, "skipping": "octree"},
            {"step": 0.25, "filter": "cubic_bspline"},
            # the accuracy frontier: interpolating splines with their own gradients
            {"step": 0.25, "filter": "cubic_bspline_interp", "gradient": "filter"},
            {"step": 0.125, "filter": "cubic_bspline_interp", "gradient": "filter"},
            {"step": 0.25, "filter": "quintic_bspline_interp", "gradient": "filter"},
            {"step": 0.125, "filter": "quintic_bspline_interp", "gradient": "filter"},
            {"step": 0.25, "filter": "cubic_bspline_interp", "gradient": "filter", "early_termination": 0.99,
             "skipping": "octree"},
            # the cheapest SSIM >= 0.98 candidates on Marschner-Lobb 64³ (benchmarks/filters.py)
            {"step": 0.375, "filter": "cubic_bspline_interp", "gradient": "filter", "early_termination": 0.99,
             "skipping": "distance"},
            {"step": 0.33, "filter": "cubic_bspline_interp", "gradient": "filter", "early_termination": 0.95,
             "skipping": "distance"},
            {"step": 0.35, "filter": "cubic_bspline_interp", "gradient": "filter", "early_termination": 0.97,
             "skipping": "distance"},
            {"step": 0.36, "filter": "cubic_bspline_interp", "gradient": "filter", "early_termination": 0.95,
             "skipping": "distance"}),
    quick_sweeps={"step": (1.0, 0.25), "filter": ("nearest", "cubic_bspline", "cubic_bspline_interp"),
                  "classification": ("post", "pre"), "early_termination": (0.99,),
                  "skipping": ("octree",)},
    quick_combos=({"step": 1.0, "early_termination": 0.99, "skipping": "octree"},),
))
