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
# # 06 — Levoy's classic ray casting: classification, shading, compositing
#
# Slides covered:
# - **16** — *Klasszikus Ray Casting* (classic ray casting, Marc Levoy 1988): (1) the transfer
#   function assigns C(i) and α(i) to the samples, (2) rays are cast and the samples interpolated,
#   (3) the samples are composited.
# - **17** — *1. lépés: osztályozás, árnyalás* (step 1: classification and shading): shading
#   f(i) → C(i) with a TF and the Phong model, normals from the estimated gradient;
#   classification f(i) → α(i), in Levoy's version modulated by the gradient magnitude, which
#   emphasizes well-defined transitions.
#
# Run: `python lectures/06_levoy_classification_shading.py --out out/lectures/06_levoy_classification_shading [--quick]`

# %%
import argparse

parser = argparse.ArgumentParser(description="Lecture 06: Levoy's classification and shading")
parser.add_argument("--out", default="out/lectures/06_levoy_classification_shading", help="folder for the figures")
parser.add_argument("--quick", action="store_true", help="tiny volumes and images (a few seconds)")
args, _ = parser.parse_known_args()

import numpy as np
import torch

import toolkit
import _lecture
from _lecture import plt
from matplotlib.colors import LogNorm

L = _lecture.Lecture("06_levoy_classification_shading", out=args.out, quick=args.quick)
SIZE = L.size(41, 16)
WIDTH = L.width(192, 40)
scene = toolkit.scenes.load("marschner_lobb", size=SIZE, width=WIDTH, shading=None)
vol, tf1 = scene.volume, scene.transfer
h = vol.min_spacing

# %% [markdown]
# ## Step 1 on a slice: the TF turns values into colour and opacity (slide 16)
#
# `tf.classify` maps every value of a slice to RGBA; the colour is shown over a checkerboard so
# that opacity is visible.

# %%
mid = vol.data[:, SIZE // 2, :]                     # the slice y = 0 ([z, x])
rgba = tf1.classify(mid.to(torch.float64))
yy, xx = np.mgrid[0:mid.shape[0], 0:mid.shape[1]]
checker = (((yy // 2 + xx // 2) % 2) * 0.15 + 0.1)[..., None] * np.ones(3)       # dark, so colour shows
a = rgba[..., 3:].numpy()
over = rgba[..., :3].numpy() * a + checker * (1 - a)
fig, axes = plt.subplots(1, 3, figsize=(9, 3))
axes[0].imshow(mid.numpy(), cmap="gray", interpolation="nearest", origin="lower")
axes[0].set_title("values f(i) on the slice y = 0 (x right, z up)", fontsize=8)
axes[1].imshow(over, interpolation="nearest", origin="lower")
axes[1].set_title("classified C(i), α(i) over a checkerboard", fontsize=8)
v = torch.linspace(0, 1, 256, dtype=torch.float64)
tf_rgba = tf1.classify(v).numpy()
axes[2].plot(v, tf_rgba[:, 3], "k", label="α")
for k, c in enumerate("rgb"):
    axes[2].plot(v, tf_rgba[:, k], color=c, lw=0.8, label=c.upper())
axes[2].set_xlabel("value")
axes[2].legend(fontsize=7)
axes[2].set_title("the 1-D transfer function", fontsize=8)
for ax in axes[:2]:
    ax.axis("off")
fig.tight_layout()
L.savefig(fig, "classification_on_a_slice")

# %% [markdown]
# ## Levoy's 2-D transfer function over (value, gradient magnitude) (slide 17)
#
# `TransferFunction2D` gives each iso-value f_v an opacity that falls off with the distance to the
# iso-surface estimated as |f_v − f| / |∇f|, so the contour has the same thickness (`width`, world
# units) wherever the surface is; `gradient_scale` additionally scales opacity by |∇f|: well-defined
# transitions (strong gradients) stand out, flat regions fade. The plot shows the opacity over the
# (value, |∇f|) plane on top of the volume's 2-D histogram.

# %%
iso = [(0.5, 0.9, 0.8, 0.5, 0.8)]
tf2 = toolkit.TransferFunction2D(iso, width=2 * h)
gmax = float(torch.linalg.vector_norm(toolkit.reconstruction.grid_gradient(vol), dim=0).max())
tf2_mod = toolkit.TransferFunction2D(iso, width=2 * h, gradient_scale=0.8 * gmax)

gm = torch.linalg.vector_norm(toolkit.reconstruction.grid_gradient(vol), dim=0)
V, G = torch.meshgrid(torch.linspace(0, 1, 200, dtype=torch.float64),
                      torch.linspace(0, gmax, 160, dtype=torch.float64), indexing="xy")
fig, axes = plt.subplots(1, 2, figsize=(9, 3.4))
for ax, (name, t) in zip(axes, (("iso-value contour", tf2), ("contour × gradient magnitude", tf2_mod))):
    ax.hist2d(vol.data.reshape(-1).numpy(), gm.reshape(-1).numpy(), bins=(60, 40), cmap="Greys",
              range=[[0, 1], [0, gmax]], norm=LogNorm())
    alpha = t.classify(V, gradient_magnitude=G)[..., 3].numpy()
    cs = ax.contourf(V.numpy(), G.numpy(), alpha, levels=np.linspace(0.05, 1, 8), cmap="autumn_r", alpha=0.6)
    ax.set_xlabel("value f")
    ax.set_ylabel("|∇f|")
    ax.set_title(name, fontsize=8)
fig.colorbar(cs, ax=axes[1], label="opacity")
_lecture.layout(fig, "2-D TF opacity (colours) over the value × gradient-magnitude histogram (grey)")
L.savefig(fig, "levoy_2d_tf")

# %% [markdown]
# ## The renders: Phong shading and gradient-modulated opacity (slides 16–17)
#
# Shading multiplies the TF colour by the Blinn-Phong term with the normalized gradient as normal
# (`shading=toolkit.BlinnPhong()`); `res.stats.stages` lists the stages the plan ran.

# %%
phong = toolkit.BlinnPhong()
variants = [("1-D TF, no shading", scene),
            ("1-D TF + Blinn-Phong", scene.replace(shading=phong)),
            ("Levoy 2-D TF + Blinn-Phong", scene.replace(transfer=tf2, shading=phong)),
            ("2-D TF × |∇f| + Blinn-Phong", scene.replace(transfer=tf2_mod, shading=phong))]
images, titles = [], []
for title, sc in variants:
    res = toolkit.render(sc, "raycast")
    images.append(res.image)
    titles.append(f"{title}\nstages {res.stats.stages or '-'}, {res.stats.seconds:.2f} s")
fig, _ = _lecture.image_row(images, titles, size=2.8, suptitle="Levoy 1988: classification, shading, compositing")
L.savefig(fig, "levoy_renders")

# %%
L.done()
