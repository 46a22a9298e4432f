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
# # 04 — Two-level volume rendering and style transfer functions
#
# Slides covered:
# - **12** — *Többszintű térfogat-vizualizáció* (multi-level volume visualization): the volume is
#   segmented, and each region gets its own compositing operator; the regions' results are then
#   composited along the ray (Hauser et al. 2001).
# - **13** — *Stílus átviteli függvények* (style transfer functions): an illustrative approach that
#   assigns a rendering style — a lit-sphere image — to each region (Bruckner & Gröller 2007).
#
# Run: `python lectures/04_two_level_and_styles.py --out out/lectures/04_two_level_and_styles [--quick]`

# %%
import argparse

parser = argparse.ArgumentParser(description="Lecture 04: two-level rendering and style TFs")
parser.add_argument("--out", default="out/lectures/04_two_level_and_styles", help="folder for the figures")
parser.add_argument("--quick", action="store_true", help="tiny volumes and images (a few seconds)")
args, _ = parser.parse_known_args()

import torch

import toolkit
import _lecture
from _lecture import plt

L = _lecture.Lecture("04_two_level_and_styles", out=args.out, quick=args.quick)
SIZE = L.size(64, 20)
WIDTH = L.width(160, 40)

# %% [markdown]
# ## A segmented test volume
#
# A "skin" (a soft spherical shell at radius 0.8) around "vessels" (three Gaussian tubes inside).
# The segmentation labels the inside (r < 0.65) as 1 (vessels) and the rest as 2 (skin).

# %%
def skin_and_vessels(p):
    r = torch.linalg.vector_norm(p, dim=-1)
    skin = 0.6 * torch.exp(-((r - 0.8) ** 2) / (2 * 0.06 ** 2))
    x, y, z = p.unbind(-1)
    tubes = (torch.exp(-((x - 0.15) ** 2 + (z + 0.1) ** 2) / (2 * 0.05 ** 2))
             + torch.exp(-((y + 0.2) ** 2 + (z - 0.2) ** 2) / (2 * 0.04 ** 2))
             + torch.exp(-((x + 0.25) ** 2 + (y - 0.15) ** 2) / (2 * 0.05 ** 2)))
    return skin + tubes * (r < 0.65)


base = toolkit.scenes.cube_volume(skin_and_vessels, SIZE, "skin_and_vessels")
radius = torch.linalg.vector_norm(base.grid_points(), dim=-1)
labels = torch.where(radius < 0.65, 1, 2).to(torch.int64)
vol = toolkit.Volume(base.data, spacing=base.spacing, origin=base.origin, labels=labels, name="skin_and_vessels")
tf = toolkit.TransferFunction1D([(0.0, 0.9, 0.6, 0.5, 0.0), (0.15, 0.9, 0.6, 0.5, 0.0), (0.6, 0.95, 0.8, 0.65, 0.3),
                                 (0.7, 1.0, 0.3, 0.25, 0.5), (1.0, 1.0, 0.9, 0.8, 0.9)])
cam = toolkit.Camera.orbit(vol, azimuth=25, elevation=20, width=WIDTH, height=WIDTH)
scene = toolkit.Scene(volume=vol, transfer=tf, camera=cam)

# %% [markdown]
# ## One operator per region (slide 12)
#
# `TwoLevel(per_label={1: "mip", 2: "alpha"})`: along each ray, each run of samples in one region
# is one segment, composited by its region's operator; the segments' results are alpha-composited
# front to back. Plain alpha hides the vessels behind the dense skin; plain MIP loses all depth;
# two-level with the skin as one MIP layer keeps the skin as context without letting it pile up
# opacity, and the vessels keep their alpha-blended look.

# %%
variants = [("alpha everywhere", "alpha"), ("MIP everywhere", "mip"),
            ("two-level: vessels alpha, skin MIP", toolkit.TwoLevel(per_label={1: "alpha", 2: "mip"})),
            ("two-level: vessels MIP, skin alpha", toolkit.TwoLevel(per_label={1: "mip", 2: "alpha"})),
            ("two-level: vessels MIP, skin left out", toolkit.TwoLevel(per_label={1: "mip"}, default=None))]
images, titles = [], []
for title, op in variants:
    res = toolkit.render(scene.replace(compositing=op), "raycast")
    images.append(res.image)
    titles.append(f"{title}\n{res.stats.seconds:.2f} s")
n = L.pick(96, 32)
fig, axes = plt.subplots(1, 6, figsize=(14.5, 2.9))
axes[0].imshow(labels[SIZE // 2].numpy(), cmap="Set2", interpolation="nearest")
axes[0].contour(vol.data[SIZE // 2].numpy(), levels=[0.3], colors="k", linewidths=0.6)
axes[0].set_title("labels on the middle slice\n(1 vessels, 2 skin)", fontsize=8)
axes[0].axis("off")
for ax, img, title in zip(axes[1:], images, titles):
    _lecture.show(ax, img, title)
fig.tight_layout()
L.savefig(fig, "two_level")

# %% [markdown]
# ## Style transfer functions (slide 13)
#
# `StyleTransferFunction` takes its opacity from a 1-D TF and its colour from a lit-sphere (matcap)
# image, looked up by the eye-space normal; each label gets its own style. The lit spheres
# themselves come from `toolkit.transfer.matcap`.

# %%
from toolkit.transfer import matcap

opacity = toolkit.TransferFunction1D([(0.0, 1, 1, 1, 0.0), (0.3, 1, 1, 1, 0.0), (0.6, 1, 1, 1, 0.03),
                                      (0.8, 1, 1, 1, 0.6), (1.0, 1, 1, 1, 0.9)])
styles = [("vessels metal, skin contour", {1: "metal", 2: "contour"}),
          ("vessels toon, skin chalk", {1: "toon", 2: "chalk"})]
fig, axes = plt.subplots(1, 6, figsize=(13, 2.6))
for ax, name in zip(axes[:4], ("toon", "metal", "chalk", "contour")):
    _lecture.show(ax, matcap(name, size=L.pick(96, 33)), f"lit sphere '{name}'")
for ax, (title, mapping) in zip(axes[4:], styles):
    style_tf = toolkit.StyleTransferFunction(opacity, styles=mapping, default="chalk")
    res = toolkit.render(scene.replace(transfer=style_tf), "raycast")
    _lecture.show(ax, res.image, f"{title}\nstages {res.stats.stages}")
_lecture.layout(fig, "a rendering style per region (slide 13)")
L.savefig(fig, "style_transfer_functions")

# %%
L.done()
