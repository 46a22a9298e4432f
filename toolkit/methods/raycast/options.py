"""The ray caster's knobs (:class:`RaycastOptions`) and the scenes it renders (:func:`supports`)."""
from __future__ import annotations

from dataclasses import dataclass

from ... import reconstruction as rec
from ...compositing import Alpha
from ..._validate import DEFAULT_MAX_SAMPLES, budget, integer, one_of, opacity_threshold
from ...transfer import TransferFunction1D
from .._rays import check_step

CLASSIFICATIONS = ("post", "pre", "pre_weighted", "preintegrated")
ORDERS = ("front_to_back", "back_to_front")
SKIPPING = (None, "octree", "distance", "auto")


@dataclass(frozen=True)
class RaycastOptions:
    """Knobs of the ray caster.

    step: sample distance in units of the smallest voxel spacing.
    filter: reconstruction filter (``toolkit.reconstruction.FILTERS``): "nearest", "trilinear",
        "cubic_bspline", "catmull_rom", and the prefiltered B-splines "cubic_bspline_interp",
        "cubic_bspline_quasi", "quintic_bspline_interp" (they sample coefficients cached on the
        volume; pre-classified with them, colour and opacity are prefiltered too and clamped to
        [0, 1], and skipping is refused). The cubics sample by trilinear fetches (8 per value for
        the cubic B-splines, 27 for Catmull-Rom and the quintic).
    gradient: "central" (grid central differences, interpolated; for the prefiltered filters the
        differences' own coefficients) or "filter" (the filter's own derivative). Curvature TFs
        take the prefiltered filters' second kernel derivatives, the other filters' interpolated
        central-difference Hessian.
    classification: "post" (classify the reconstructed value), "pre" (classify the grid, interpolate
        colour and opacity), "pre_weighted" (interpolate opacity-weighted colours: no colour bleeding),
        "preintegrated" (Engel et al. 2001: each sample's cell is classified from the values at its
        two ends through a pre-integrated 2-D table; keeps thin TF features at large steps).
    order: "front_to_back" or "back_to_front" compositing (alpha only; same image).
    early_termination: stop a ray once its opacity reaches this (e.g. 0.99), or None. Off by
        default: the ray caster is the image-order baseline the other methods are compared with,
        so its default image is the untruncated sum (shear-warp, whose tiles stop as a whole,
        defaults to 0.999).
    skipping: None, "octree" (leap over the coarsest empty block of the min/max pyramid),
        "distance" (leap by the distance field); alpha and first_hit only. Same image, fewer samples.
        "auto": the distance field where skipping applies, else none; any operator. Every
        structure falls back to brute force where half the cells or more are visible under the TF
        (there leaps cost more than the samples they remove; counter ``skipping_fallback``; see
        ``sources.skipping_kind``). With alpha
        compositing of a post-classified 1-D TF, each ray samples densely from its first to its
        last sample outside empty space (empty stretches in between are sampled): the box around
        the occupied blocks clips every ray first, then the rays leap inward from both ends (with
        the distance field each only while its last leap skipped at least
        ``_skipping.LEAP_COST_SAMPLES`` samples: a leap costs about that much march time, so small
        frames keep mostly the box clip), and only rays with samples left are set up and marched.
        PARC adds its own rule (``parc.leap_gain``).
    block: cells per block of the octree's finest level (the distance field always works on cells).
    chunk_rays, chunk_samples: working-set size (speed only, never the image); with skipping a
        run holds at most the skipper's ``run_samples`` (a sixth of the largest dimension, at least
        8 for the octree and 16 for the distance field), so rays get back to leaping soon after they
        leave matter, and with early termination at most 16.
    workers: chunks rendered concurrently, each on one thread (None: ``torch.get_num_threads()``).
        Whole chunks in parallel scale better than splitting each small tensor op over the
        threads; every chunk is computed the same way whatever the count, so the image is too.
    max_samples: the work budget: a frame whose rays would take more samples than this (counted
        from the rays' lattice before any work starts, skipping and early termination not
        discounted), or a ray more than ``max_samples // 4096``, is refused with the estimate in a
        ValueError (default 2^32, minutes of work; raise it for larger frames).
    """
    step: float = 0.5
    filter: str = "trilinear"
    gradient: str = "central"
    classification: str = "post"
    order: str = "front_to_back"
    early_termination: float | None = None
    skipping: str | None = None
    block: int = 2
    chunk_rays: int = 8192
    chunk_samples: int = 48
    workers: int | None = None
    max_samples: int = DEFAULT_MAX_SAMPLES

    def __post_init__(self):
        check_step(self.step)
        rec.check_filter(self.filter)
        one_of(self.gradient, rec.GRADIENTS, "gradient")
        one_of(self.classification, CLASSIFICATIONS, "classification")
        one_of(self.order, ORDERS, "order")
        opacity_threshold(self.early_termination)
        one_of(self.skipping, SKIPPING, "skipping")
        integer(self.workers, "workers", hi=1024, allow_none=True)
        # upper bounds: beyond them a working set (a chunk, a block) stops being a chunk
        integer(self.chunk_rays, "chunk_rays", hi=1 << 24)
        integer(self.chunk_samples, "chunk_samples", hi=1 << 16)
        integer(self.block, "block", hi=1 << 10)
        budget(self.max_samples)


def supports(scene, options: RaycastOptions) -> None:
    op = scene.compositing
    tf = scene.transfer
    if options.order == "back_to_front" and not isinstance(op, Alpha):
        raise ValueError("order='back_to_front' applies to alpha compositing only; "
                         "other operators are order-independent")
    if options.order == "back_to_front" and options.early_termination is not None:
        raise ValueError("early_termination needs order='front_to_back' (back to front cannot stop early)")
    if op.name == "two_level":
        if not isinstance(tf, TransferFunction1D):
            raise ValueError("two_level compositing maps region profiles through a 1-D value TF only")
        if options.order != "front_to_back" or options.skipping not in (None, "auto") or options.early_termination:
            raise ValueError("two_level compositing supports order='front_to_back' without skipping or "
                             "early termination only")
    if op.kind in ("profile", "surface") and not isinstance(tf, TransferFunction1D):
        raise ValueError(f"{op.name} compositing maps the profile through a 1-D value TF; "
                         f"{type(tf).__name__} is supported with alpha compositing only")
    if options.skipping not in (None, "auto"):
        if options.classification in ("pre", "pre_weighted") and rec.is_prefiltered(options.filter):
            # the prefiltered RGBA rings into empty blocks (the prefilter's support is the whole
            # grid), so leaping over them would change the image
            raise ValueError(f"skipping={options.skipping!r} with classification={options.classification!r} "
                             f"supports the filters over samples only (not {options.filter!r}); use "
                             f"classification='post' with {options.filter!r}")
        if op.name not in ("alpha", "first_hit"):
            raise ValueError(f"skipping={options.skipping!r} applies to alpha and first_hit compositing "
                             f"(every sample counts for {op.name})")
        if options.order != "front_to_back":
            raise ValueError("skipping needs order='front_to_back'")
    if options.classification == "preintegrated":
        if op.name != "alpha" or not isinstance(tf, TransferFunction1D):
            raise ValueError("classification='preintegrated' supports alpha compositing with a 1-D TF only")
        if scene.shading is not None:
            raise ValueError("classification='preintegrated' supports unshaded scenes only")
    if options.classification != "post" and op.kind != "per_sample":
        raise ValueError(f"classification={options.classification!r} applies to alpha compositing; "
                         f"{op.name} classifies the reduced profile")
