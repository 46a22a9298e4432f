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
# # 08 — Pre-classification vs post-classification (and pre-integration)
#
# Slides covered:
# - **24–26** — *Preklasszifikáció vs. Posztklasszifikáció*: pre-classification assigns colour and
#   opacity to the voxels and interpolates them at the sample points (with opacity weighting);
#   post-classification interpolates the density (and the gradient), classifies each sample by the
#   transfer function and shades it with the interpolated gradient. Slides 25–26 compare the
#   images; here the comparison is made against the float64 reference with error maps.
# - Beyond the deck: pre-integrated classification (Engel, Kraus & Ertl 2001) classifies each ray
#   segment from its two end values through a 2-D table, which keeps thin TF features at large
#   steps.
#
# Run: `python lectures/08_pre_vs_post_classification.py --out out/lectures/08_pre_vs_post_classification [--quick]`

# %%
import argparse

parser = argparse.ArgumentParser(description="Lecture 08: pre- vs post-classification")
parser.add_argument("--out", default="out/lectures/08_pre_vs_post_classification", help="folder for the figures")
parser.add_argument("--quick", action="store_true", help="tiny volumes and images (a few seconds)")
args, _ = parser.parse_known_args()

import torch

import toolkit
import _lecture
from _lecture import plt

L = _lecture.Lecture("08_pre_vs_post_classification", out=args.out, quick=args.quick)
SIZE = L.size(41, 16)
WIDTH = L.width(128, 32)
scene = toolkit.scenes.load("marschner_lobb", size=SIZE, width=WIDTH, shading=None)
KINDS = ("post", "pre", "pre_weighted", "preintegrated")

# %% [markdown]
# ## The images and their errors (slides 24–26)
#
# The Marschner–Lobb TF has a narrow opacity peak around f = 0.5. Post-classification evaluates
# it on the reconstructed value, so the thin iso-layers stay crisp; pre-classification
# interpolates the classified voxels, which smears the peak over whole cells (blurrier, wrong
# opacities) — but it classifies only once per volume, not once per sample. The reference is the
# float64 oracle at a tiny step, reconstructing the same grid trilinearly (`use_field=False`), so
# the errors shown are those of classification and step, not of the reconstruction.

# %%
STEP = 1.0
ref = toolkit.render(scene, "reference", step=L.pick(0.125, 0.25), use_field=False)
results = {k: toolkit.render(scene, "raycast", classification=k, step=STEP) for k in KINDS}
errors = {k: toolkit.metrics.error_map(r.image, ref.image) for k, r in results.items()}
vmax = max(float(e.max()) for e in errors.values())
fig, axes = plt.subplots(2, len(KINDS) + 1, figsize=(2.6 * (len(KINDS) + 1), 5.6))
_lecture.show(axes[0, 0], ref.image, "reference (float64, tiny step)")
v = torch.linspace(0, 1, 400, dtype=torch.float64)
axes[1, 0].plot(v, scene.transfer.classify(v)[:, 3], "k")
axes[1, 0].set_title("TF opacity: a narrow peak", fontsize=8)
axes[1, 0].set_xlabel("value", fontsize=7)
for j, k in enumerate(KINDS, start=1):
    res = results[k]
    psnr = toolkit.metrics.psnr(res.image, ref.image)
    _lecture.show(axes[0, j], res.image, f"{k}, step {STEP}\nPSNR {psnr:.1f} dB, {res.stats.seconds:.2f} s")
    im = axes[1, j].imshow(errors[k].numpy(), cmap="magma", vmin=0, vmax=vmax, interpolation="nearest")
    axes[1, j].set_title(f"|error|: mean {float(errors[k].mean()):.3f}, max {float(errors[k].max()):.2f}",
                         fontsize=8)
    axes[1, j].axis("off")
fig.colorbar(im, ax=axes[1, -1], fraction=0.046)
_lecture.layout(fig, "pre- vs post-classification against the reference (slides 24–26)")
L.savefig(fig, "pre_vs_post")
L.note("\n".join(f"{k:14s} PSNR {toolkit.metrics.psnr(r.image, ref.image):6.2f} dB   mean |error| "
                 f"{float(errors[k].mean()):.4f}   {r.stats.seconds:.3f} s (+{r.stats.precompute_seconds:.3f} s "
                 f"precomputation)" for k, r in results.items()), "pre_vs_post")

# %% [markdown]
# ## The error as the step grows
#
# At small steps post-classification converges to the reference; pre-classification converges to
# something else (the interpolated classification is a different, blurrier model; opacity
# weighting removes its colour error but not the smeared opacity). Pre-integration
# stays close at large steps because each segment integrates the TF between its end values.

# %%
steps = L.pick([4.0, 2.0, 1.0, 0.5], [STEP])          # quick: one step (each step needs its own table)
fig, ax = plt.subplots(figsize=(5, 3.4))
for k in KINDS:
    ax.plot(steps, [toolkit.metrics.psnr(toolkit.render(scene, "raycast", classification=k, step=s).image, ref.image)
                    for s in steps], "o-", label=k)
ax.set_xscale("log", base=2)
ax.invert_xaxis()
ax.set_xlabel("step (voxels)")
ax.set_ylabel("PSNR vs reference (dB)")
ax.legend(fontsize=7)
ax.grid(alpha=0.3)
ax.set_title("classification schemes vs step size")
L.savefig(fig, "psnr_vs_step")

# %%
L.done()
