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
# # 07 — Interpolation with and without opacity weighting (colour bleeding)
#
# Slide covered:
# - **23** — *Opacitással modulált interpoláció* (opacity-weighted interpolation):
#   *Interpoláció opacitás-moduláció nélkül* / *Interpoláció opacitás-modulációval*. When colours
#   and opacities are assigned to the voxels first (pre-classification) and then interpolated,
#   the colour of a fully transparent voxel must not leak into its neighbours: interpolate the
#   opacity-weighted (associated) colour c·α and α, not c and α (Wittenbrink et al. 1998).
#
# Run: `python lectures/07_opacity_weighted_interpolation.py --out out/lectures/07_opacity_weighted_interpolation [--quick]`

# %%
import argparse

parser = argparse.ArgumentParser(description="Lecture 07: opacity-weighted interpolation")
parser.add_argument("--out", default="out/lectures/07_opacity_weighted_interpolation", help="folder for the figures")
parser.add_argument("--quick", action="store_true", help="tiny volumes and images (a few seconds)")
args, _ = parser.parse_known_args()

import torch

import toolkit
import _lecture
from _lecture import plt

L = _lecture.Lecture("07_opacity_weighted_interpolation", out=args.out, quick=args.quick)

# the transfer function: transparent material is RED (its colour should never be seen),
# the visible material is WHITE
tf = toolkit.TransferFunction1D([(0.0, 1.0, 0.0, 0.0, 0.0), (0.49, 1.0, 0.0, 0.0, 0.0),
                                 (0.51, 1.0, 1.0, 1.0, 0.6), (1.0, 1.0, 1.0, 1.0, 0.6)])
CLASSIFICATIONS = (("pre", "pre-classified, plain interpolation"),
                   ("pre_weighted", "pre-classified, opacity-weighted"),
                   ("post", "post-classified"))

# %% [markdown]
# ## Two voxels (slide 23)
#
# A volume whose value is 0 on the left voxel column (red, α = 0) and 1 on the right one (white,
# α = 0.6), seen from the front through a row of pixels. Between the two voxels, plain
# interpolation mixes the invisible red into the visible white; the opacity-weighted one keeps the
# colour white and lets only the opacity ramp.

# %%
two = toolkit.Volume(torch.tensor([[[0.0, 1.0], [0.0, 1.0]], [[0.0, 1.0], [0.0, 1.0]]]))   # value = x
npx = L.pick(96, 32)
cam = toolkit.Camera.look_at((0.5, 0.5, 5.0), (0.5, 0.5, 0.0), width=npx, height=1, view_height=1.1 / npx)
row_scene = toolkit.Scene(volume=two, transfer=tf, camera=cam)
x = ((torch.arange(npx) + 0.5) / npx - 0.5) * 1.1 + 0.5
fig, axes = plt.subplots(1, 3, figsize=(11, 3), sharey=True)
for ax, (cls, title) in zip(axes, CLASSIFICATIONS):
    res = toolkit.render(row_scene, "raycast", classification=cls, step=0.1)
    a = res.alpha[0]
    colour = res.image[0] / a.clamp_min(1e-6)[:, None]          # un-premultiplied pixel colour
    for k, c in enumerate("rgb"):
        ax.plot(x, torch.where(a > 1e-6, colour[:, k], torch.nan), color=c, lw=1.5, label=f"colour {c.upper()}")
    ax.plot(x, a, "k--", lw=1, label="opacity")
    ax.set_title(title, fontsize=8)
    ax.set_xlabel("x (left voxel: red, α 0;  right voxel: white, α 0.6)", fontsize=7)
axes[0].legend(fontsize=7)
_lecture.layout(fig, "colour across the cell between a transparent red and an opaque white voxel")
L.savefig(fig, "two_voxels")

# %% [markdown]
# ## The colour bleeding on a sphere, zoomed in (slide 23)
#
# A coarsely sampled ball (`sphere` scene, value 1 inside) with the same TF. Without weighting the
# ball turns pink: on every ray the samples in the boundary cell, between an outside and an inside
# voxel, carry the outside's red with much of the inside's opacity. With weighting the red is gone,
# as with post-classification. The yellow box marks the zoomed crop at the silhouette.

# %%
SIZE = L.size(20, 12)
WIDTH = L.width(192, 48)
scene = toolkit.scenes.load("sphere", size=SIZE, width=WIDTH, transfer=tf, background=(0.1, 0.1, 0.15))
results = {cls: toolkit.render(scene, "raycast", classification=cls, step=0.25) for cls, _ in CLASSIFICATIONS}
k = max(8, WIDTH // 6)
r0, c0 = WIDTH // 2 - k // 2, int(WIDTH * (0.5 - 0.6 / 3 ** 0.5 / 2)) - k // 2   # on the ball's left edge
rows, cols = slice(r0, r0 + k), slice(c0, c0 + k)
fig, axes = plt.subplots(2, 3, figsize=(9, 6.2))
for j, (cls, title) in enumerate(CLASSIFICATIONS):
    img = results[cls].image
    _lecture.show(axes[0, j], img, title)
    _lecture.mark_box(axes[0, j], rows, cols)
    _lecture.show(axes[1, j], _lecture.crop(img, rows, cols, factor=1), "zoom on the silhouette")
_lecture.layout(fig, "colour bleeding without opacity weighting (red tint) and its fix")
L.savefig(fig, "colour_bleeding_zoom")

err = {cls: toolkit.metrics.error_map(results[cls].image, results["post"].image) for cls in ("pre", "pre_weighted")}
fig, axes = plt.subplots(1, 2, figsize=(6.4, 3))
for ax, (cls, e) in zip(axes, err.items()):
    im = ax.imshow(e.numpy(), cmap="magma", vmin=0, vmax=max(float(err["pre"].max()), 1e-6))
    ax.set_title(f"|{cls} − post|, max {float(e.max()):.2f}", fontsize=8)
    ax.axis("off")
fig.colorbar(im, ax=axes, fraction=0.046)
L.savefig(fig, "error_vs_post")
L.note("\n".join(f"{cls:13s} max |difference to post| {float(e.max()):.3f}, mean {float(e.mean()):.4f}"
                 for cls, e in err.items()), "colour_bleeding")

# %%
L.done()
