# ---
# jupyter:
#   jupytext:
#     formats: py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # 11 — Brute-force ray casting: the lecture's loops as the oracle
#
# Slides covered:
# - **33** — *Brute-force Ray Casting (B2F)*: march from the exit point back to the entry point,
#   `color_acc = color_acc * (1 - opacity) + color * opacity`.
# - **34** — *Brute-force Ray Casting (F2B)*: march from the entry point,
#   `color_acc += (1 - opacity_acc) * color * opacity; opacity_acc += (1 - opacity_acc) * opacity`.
# - **35** — *First-Hit Ray Casting*: march until the density exceeds the threshold, shade there
#   with the gradient, else return the background.
#
# In the slides' loops `OpacityFunction(density, gradient.Magnitude())` is a 2-D TF and
# `ColorFunction(density) * Shading(gradient)` a shaded 1-D colour. The toolkit's
# `method="reference"` is written as exactly these loops — one Python loop over the steps,
# vectorized over the rays only, in float64 — and is the oracle every fast method is scored
# against. `method="raycast"` computes the same sum in chunks of rays and runs of samples.
#
# Run: `python lectures/11_brute_force_ray_casting.py --out out/lectures/11_brute_force_ray_casting [--quick]`

# %%
import argparse

parser = argparse.ArgumentParser(description="Lecture 11: brute-force ray casting loops")
parser.add_argument("--out", default="out/lectures/11_brute_force_ray_casting", help="folder for the figures")
parser.add_argument("--quick", action="store_true", help="tiny volumes and images (a few seconds)")
args, _ = parser.parse_known_args()

import torch

import toolkit
import _lecture
from _lecture import plt

L = _lecture.Lecture("11_brute_force_ray_casting", out=args.out, quick=args.quick)
SIZE = L.size(41, 16)
WIDTH = L.width(64, 32)
STEP = L.pick(0.5, 1.0)
scene = toolkit.scenes.load("marschner_lobb", size=SIZE, width=WIDTH, shading=toolkit.BlinnPhong())
vol = scene.volume
# OpacityFunction(density, |gradient|) and ColorFunction(density), as in the slides
tf2 = toolkit.TransferFunction2D([(0.5, 0.9, 0.8, 0.5, 0.7)], width=2 * vol.min_spacing)
scene = scene.replace(transfer=tf2)

# %% [markdown]
# ## B2F and F2B loops (slides 33–34) against the vectorized ray caster
#
# Both loops sample the grid (`use_field=False`) at the same step as the ray caster, so all four
# images compute the same discrete sum; the differences are rounding (float64 loop vs float32
# chunks). Note the time: the brute-force loop is the slow, obviously correct version.

# %%
runs = {
    "reference, back to front (slide 33)": toolkit.render(scene, "reference", step=STEP, order="back_to_front",
                                                         use_field=False),
    "reference, front to back (slide 34)": toolkit.render(scene, "reference", step=STEP, use_field=False),
    "raycast, front to back": toolkit.render(scene, "raycast", step=STEP),
    "raycast, back to front": toolkit.render(scene, "raycast", step=STEP, order="back_to_front"),
}
base = runs["reference, front to back (slide 34)"].image
titles = [f"{k}\n{r.stats.seconds:.2f} s, max |Δ| {toolkit.metrics.max_abs_diff(r.image, base):.1e}"
          for k, r in runs.items()]
fig, _ = _lecture.image_row([r.image for r in runs.values()], titles, size=2.9,
                            suptitle=f"the lecture's loops and the vectorized ray caster (step {STEP})")
L.savefig(fig, "b2f_f2b_loops")
L.note("\n".join(f"{k:40s} {r.stats.seconds:8.3f} s   samples {r.stats.samples:9d}   max |diff| to F2B loop "
                 f"{toolkit.metrics.max_abs_diff(r.image, base):.2e}" for k, r in runs.items()), "loops")

# %% [markdown]
# ## First-hit ray casting (slide 35)
#
# The slide's loop stops at the first sample above the threshold; the reference then bisects the
# bracket to 1e-9, the ray caster refines it by bisection and a secant step. A plain "stop at the
# first sample" (no refinement) corresponds to a depth error of up to one step, which is what
# makes coarse first-hit images look terraced; the depth difference map shows how close the
# refined hits are.

# %%
fh = scene.replace(compositing=toolkit.FirstHit(0.5), transfer=toolkit.scenes.load("marschner_lobb", size=4).transfer)
ref_hit = toolkit.render(fh, "reference", step=STEP, use_field=False)
fast_hit = toolkit.render(fh, "raycast", step=STEP)
both = torch.isfinite(ref_hit.depth) & torch.isfinite(fast_hit.depth)
ddepth = torch.where(both, (ref_hit.depth - fast_hit.depth).abs(), torch.zeros_like(ref_hit.depth))
fig, axes = plt.subplots(1, 3, figsize=(9, 3))
_lecture.show(axes[0], ref_hit.image, f"reference first hit\n{ref_hit.stats.seconds:.2f} s")
_lecture.show(axes[1], fast_hit.image, f"raycast first hit\n{fast_hit.stats.seconds:.2f} s")
im = axes[2].imshow((ddepth / vol.min_spacing).numpy(), cmap="magma", interpolation="nearest")
axes[2].set_title(f"|depth difference| in voxels\nmax {float(ddepth.max() / vol.min_spacing):.1e}", fontsize=8)
axes[2].axis("off")
fig.colorbar(im, ax=axes[2], fraction=0.046)
_lecture.layout(fig, "first-hit ray casting (slide 35)")
L.savefig(fig, "first_hit_loop")

# %%
L.done()
