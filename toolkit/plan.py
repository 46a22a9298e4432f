"""The stages a scene needs, derived backwards from its compositing operator and TF.

A MIP with a 1-D TF needs only the scalar; a TF over gradient magnitude needs gradients; shading
needs gradients; a curvature TF needs the Hessian; a label TF needs labels. Methods run exactly the
stages of the plan and report them in ``stats.stages``.
"""
from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Plan:
    fields: frozenset          # sample fields: "value", "gradient", "gradient_magnitude", "labels", "hessian"
    gradient: bool             # the "gradient" stage
    hessian: bool              # the "hessian" stage
    shading: bool              # the "shading" stage
    labels: bool

    @property
    def stages(self) -> tuple[str, ...]:
        return tuple(s for s, on in (("gradient", self.gradient), ("hessian", self.hessian),
                                     ("shading", self.shading)) if on)


def plan(scene) -> Plan:
    """Derive the :class:`Plan` of ``scene``."""
    op = scene.compositing
    needs = set(scene.transfer.needs)
    shaded = scene.shading is not None and op.kind in ("per_sample", "surface")
    if op.kind == "profile":
        # the reduced profile value is classified once: only the scalar is sampled along the ray
        needs = {"value"}
    if op.kind == "surface":
        needs |= {"value"}
    fields = set(needs) | {"value"} if op.kind != "per_sample" or "labels" not in needs else set(needs)
    if op.name == "two_level":
        fields |= {"value", "labels"}
        needs |= {"labels"}
    if shaded:
        fields.add("gradient")
    gradient = shaded or bool({"gradient_magnitude", "curvature", "normal_eye"} & needs)
    hessian = "curvature" in needs
    return Plan(frozenset(fields), gradient, hessian, shaded, "labels" in needs)
