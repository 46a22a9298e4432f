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
# # 09 — Transfer functions: their inputs, and fuzzy material mixtures
#
# Slides covered:
# - **27–28** — *Átviteli függvények – Transfer functions*: the inputs are density, gradient (first
#   derivatives), curvature (second derivatives) and position (a segmentation mask); the outputs
#   are colour (e.g. RGB) and opacity.
# - **29** — *Fuzzy átviteli függvények* (fuzzy transfer functions): every cell holds a mixture of
#   at most two materials; the TF is a linear combination of basis functions.
#
# Run: `python lectures/09_transfer_functions.py --out out/lectures/09_transfer_functions [--quick]`

# %%
import argparse

parser = argparse.ArgumentParser(description="Lecture 09: transfer-function inputs and fuzzy TFs")
parser.add_argument("--out", default="out/lectures/09_transfer_functions", help="folder for the figures")
parser.add_argument("--quick", action="store_true", help="tiny volumes and images (a few seconds)")
args, _ = parser.parse_known_args()

import torch

import toolkit
import _lecture
from _lecture import plt

L = _lecture.Lecture("09_transfer_functions", out=args.out, quick=args.quick)
SIZE = L.size(48, 16)
WIDTH = L.width(160, 40)
scene = toolkit.scenes.load("marschner_lobb", size=SIZE, width=WIDTH, shading=toolkit.BlinnPhong())
vol = scene.volume
h = vol.min_spacing

# %% [markdown]
# ## One volume, a TF over each input (slides 27–28)
#
# Every TF declares the fields it needs (`tf.needs`); the plan computes exactly those, and
# `res.stats.stages` shows what ran: the value alone, the gradient for a gradient-magnitude TF,
# the Hessian for a curvature TF. Position enters through `RegionOfInterest` (here: a ball that
# keeps the TF inside and fades it to 10 % outside); a segmentation mask through
# `LabelTransferFunction`.

# %%
density = toolkit.TransferFunction1D.from_colormap("viridis", [(0.0, 0.0), (0.45, 0.0), (0.5, 0.6), (0.55, 0.0),
                                                               (1.0, 0.0)], range=(0.0, 1.0))
gmag = float(torch.linalg.vector_norm(toolkit.reconstruction.grid_gradient(vol), dim=0).max())
gradient = toolkit.TransferFunction2D([(0.5, 0.3, 0.8, 0.5, 0.8)], width=2 * h, gradient_scale=0.7 * gmag)
curvature = toolkit.CurvatureTransferFunction(density, scale=3.0)
position = toolkit.RegionOfInterest(density, sphere=((0.0, 0.0, 0.3), 0.55), outside=0.1, falloff=0.1)
tfs = [("density (1-D)", density), ("gradient magnitude (Levoy 2-D)", gradient),
       ("curvature (shape index colours)", curvature), ("position (region of interest)", position)]
images, titles = [], []
for name, tf in tfs:
    res = toolkit.render(scene.replace(transfer=tf), "raycast")
    images.append(res.image)
    titles.append(f"{name}\nneeds {sorted(tf.needs)}\nstages {res.stats.stages}")

# the segmentation mask: the frog's tissue labels (full mode) or a labelled test volume (quick)
if L.quick:
    ball = toolkit.scenes.cube_volume(toolkit.scenes.nested_shells_field, SIZE, "shells")
    r = torch.linalg.vector_norm(ball.grid_points(), dim=-1)
    lab = (r < 0.55).long() + (r < 0.9).long()
    labelled = toolkit.Scene(volume=toolkit.Volume(ball.data, spacing=ball.spacing, origin=ball.origin, labels=lab),
                             transfer=toolkit.LabelTransferFunction({1: (0.3, 0.5, 1.0, 0.05), 2: (1.0, 0.6, 0.2, 0.3)}),
                             camera=scene.camera)
    label_name = "labels (test volume)"
else:
    labelled = toolkit.scenes.load("frog", size=128, width=WIDTH, azimuth=0, elevation=90, background=(0.0, 0.0, 0.0))
    label_name = "labels (frog tissues)"
res = toolkit.render(labelled, "raycast")
images.append(res.image)
titles.append(f"{label_name}\nneeds {sorted(labelled.transfer.needs)}\nstages {res.stats.stages or '-'}")
fig, _ = _lecture.image_row(images, titles, size=2.7, suptitle="transfer-function inputs (slides 27–28)")
L.savefig(fig, "tf_inputs")

# %% [markdown]
# ## Fuzzy transfer functions (slide 29)
#
# `FuzzyTransferFunction` describes each material by a tent-shaped basis function over the value
# (centre, width, RGBA); a sample keeps the two materials with the largest memberships and mixes
# them: opacity m1·a1 + m2·a2, colour the opacity-weighted mean. On a radially decreasing Gaussian
# blob the three materials become nested shells, their boundaries blended.

# %%
materials = [(0.25, 0.15, (0.2, 0.4, 1.0, 0.15)), (0.5, 0.15, (1.0, 0.6, 0.1, 0.3)), (0.8, 0.2, (1.0, 1.0, 0.9, 0.6))]
fuzzy = toolkit.FuzzyTransferFunction(materials)
v = torch.linspace(0, 1, 400, dtype=torch.float64)
rgba = fuzzy.classify(v)
blob = toolkit.scenes.load("gaussian_blob", size=SIZE, width=WIDTH, transfer=fuzzy)
blob = blob.replace(camera=toolkit.Camera.orbit(blob.volume, 30, 20, width=WIDTH, height=WIDTH, zoom=2.5))
res = toolkit.render(blob, "raycast")
cut = toolkit.render(blob.replace(transfer=toolkit.RegionOfInterest(fuzzy, box=((-1.0, -1.0, -1.0), (1.0, 1.0, 0.0)))),
                     "raycast")
fig, axes = plt.subplots(1, 3, figsize=(10, 3.2), gridspec_kw={"width_ratios": [1.6, 1, 1]})
for c, w, col in materials:
    tent = (1 - (v - c).abs() / w).clamp_min(0)
    axes[0].plot(v, tent * col[3], color=col[:3], lw=1, ls="--")
axes[0].plot(v, rgba[:, 3], "k", lw=1.5, label="mixed opacity")
axes[0].scatter(v[::8], rgba[::8, 3], c=rgba[::8, :3].clamp(0, 1).numpy(), s=12, zorder=3, label="mixed colour")
axes[0].set_xlabel("value")
axes[0].set_ylabel("opacity")
axes[0].legend(fontsize=7)
axes[0].set_title("basis functions (dashed: membership × a) and their mixture", fontsize=8)
_lecture.show(axes[1], res.image, "fuzzy TF on a Gaussian blob")
_lecture.show(axes[2], cut.image, "the same, front half cut away\n(RegionOfInterest box)")
_lecture.layout(fig, "fuzzy transfer functions: at most two materials per sample (slide 29)")
L.savefig(fig, "fuzzy_tf")

# %%
L.done()
