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
# # 10 — Curvature-based transfer functions
#
# Slides covered:
# - **31–32** — *Görbület alapú átviteli függvények* (curvature-based transfer functions): the
#   Hessian matrix H holds the second partial derivatives; colours are assigned from the
#   principal curvatures derived from it: κ1, κ2, the mean curvature (κ1 + κ2)/2 and the
#   Gaussian curvature κ1·κ2 (Kindlmann et al. 2003).
#
# Run: `python lectures/10_curvature.py --out out/lectures/10_curvature [--quick]`

# %%
import argparse

parser = argparse.ArgumentParser(description="Lecture 10: curvature from the Hessian, curvature TFs")
parser.add_argument("--out", default="out/lectures/10_curvature", help="folder for the figures")
parser.add_argument("--quick", action="store_true", help="tiny volumes and images (a few seconds)")
args, _ = parser.parse_known_args()

import math

import numpy as np
import torch

import toolkit
import _lecture
from _lecture import plt

L = _lecture.Lecture("10_curvature", out=args.out, quick=args.quick)
SIZE = L.size(64, 24)
WIDTH = L.width(160, 40)
RING, SIGMA = 0.55, 0.18                 # torus: ring radius, Gaussian tube width


# %% [markdown]
# ## A torus: every kind of curvature on one surface
#
# The value is a Gaussian of the distance to a ring, so the iso-surface f = 0.5 is a torus with
# tube radius r = σ·√(2 ln 2). Its outer half is convex (κ1, κ2 > 0: positive Gaussian curvature),
# its inner half saddle-shaped (κ1 > 0 > κ2: negative Gaussian curvature).

# %%
def torus(p):
    x, y, z = p.unbind(-1)
    d2 = (torch.sqrt(x * x + z * z) - RING) ** 2 + y * y
    return torch.exp(-d2 / (2 * SIGMA ** 2))


vol = toolkit.scenes.cube_volume(torus, SIZE, "torus")
tube = SIGMA * math.sqrt(2 * math.log(2))
tf = toolkit.TransferFunction1D([(0.0, 0.9, 0.8, 0.6, 0.0), (1.0, 0.9, 0.8, 0.6, 0.3)])
cam = toolkit.Camera.orbit(vol, azimuth=20, elevation=40, width=WIDTH, height=WIDTH, zoom=1.3)
scene = toolkit.Scene(volume=vol, transfer=tf, camera=cam, compositing=toolkit.FirstHit(0.5),
                      shading=toolkit.BlinnPhong())

# %% [markdown]
# ## κ1, κ2, mean and Gaussian curvature on the surface (slide 31)
#
# The ray caster finds the first-hit points (`res.depth` along `Camera.rays`);
# `toolkit.reconstruction.principal_curvatures` evaluates the gradient and the Hessian there
# (cubic B-spline derivatives) and returns κ1 ≥ κ2. The colour scale is symmetric about zero.

# %%
hit = toolkit.render(scene, "raycast")
origins, dirs = cam.rays(torch.float64)
ok = torch.isfinite(hit.depth)
points = origins[ok] + dirs[ok] * hit.depth[ok].to(torch.float64)[:, None]
k1, k2 = toolkit.reconstruction.principal_curvatures(vol, points.to(torch.float32))
maps = {"κ1": k1, "κ2": k2, "mean (κ1+κ2)/2": (k1 + k2) / 2, "Gaussian κ1·κ2": k1 * k2}
fig, axes = plt.subplots(1, 5, figsize=(13, 2.9))
_lecture.show(axes[0], hit.image, "first-hit iso-surface f = 0.5")
for ax, (name, val) in zip(axes[1:], maps.items()):
    img = torch.full(ok.shape, float("nan"))
    img[ok] = val.to(torch.float32)
    lim = float(np.nanpercentile(img.abs().numpy(), 98)) or 1.0
    im = ax.imshow(img.numpy(), cmap="coolwarm", vmin=-lim, vmax=lim, interpolation="nearest")
    ax.set_title(name, fontsize=9)
    ax.axis("off")
    fig.colorbar(im, ax=ax, fraction=0.046)
_lecture.layout(fig, f"principal curvatures of a torus (tube radius {tube:.3f}: κ1 ≈ 1/r = {1 / tube:.2f})")
L.savefig(fig, "curvature_maps")

# the Hessian at one surface point (the matrix of slide 31) and the curvatures derived from it
p0 = points[len(points) // 2:len(points) // 2 + 1].to(torch.float32)
H = toolkit.reconstruction.hessian(vol, p0)[0]
g = toolkit.reconstruction.gradient(vol, p0, filter="cubic_bspline", estimator="filter")[0]
a, b = toolkit.reconstruction.principal_curvatures(vol, p0)
L.note(f"point {np.round(p0[0].numpy(), 3).tolist()}\ngradient {np.round(g.numpy(), 3).tolist()}\n"
       f"Hessian H =\n{np.array2string(H.numpy(), precision=3)}\n"
       f"k1 = {float(a[0]):.3f}, k2 = {float(b[0]):.3f}, mean = {float(a[0] + b[0]) / 2:.3f}, "
       f"Gaussian = {float(a[0] * b[0]):.3f}   (1/r = {1 / tube:.3f})", "hessian_at_a_point")

fig, ax = plt.subplots(figsize=(4.6, 3.3))
ax.hist(k1.numpy(), bins=40, alpha=0.6, label="κ1")
ax.hist(k2.numpy(), bins=40, alpha=0.6, label="κ2")
ax.axvline(1 / tube, color="k", ls="--", lw=1, label="1/r (around the tube)")
ax.set_xlabel("curvature (1 / world units)")
ax.legend(fontsize=7)
ax.set_title("κ1 sits at 1/r; κ2 spans the saddle (<0) to the convex (>0) side", fontsize=8)
fig.tight_layout()
L.savefig(fig, "curvature_histogram")

# %% [markdown]
# ## A curvature transfer function in the ray caster (slide 32)
#
# `CurvatureTransferFunction` colours every sample by its shape index
# S = (2/π)·atan((κ1 + κ2)/(κ1 − κ2)) (blue: cup/valley, white: saddle, red: cap/ridge) and takes
# opacity from a 1-D TF; `emphasis` fades flat regions by the curvedness. The plan runs the
# "hessian" stage only for this TF.

# %%
thin = toolkit.TransferFunction1D([(0.0, 1, 1, 1, 0.0), (0.4, 1, 1, 1, 0.0), (0.5, 1, 1, 1, 0.8), (0.6, 1, 1, 1, 0.0),
                                   (1.0, 1, 1, 1, 0.0)])
variants = [("torus, shape index", scene.replace(compositing="alpha", transfer=toolkit.CurvatureTransferFunction(
                thin, scale=1 / tube))),
            ("Marschner–Lobb, shape index", toolkit.scenes.load("marschner_lobb", size=L.size(41, 16), width=WIDTH,
                                                                shading=toolkit.BlinnPhong())),
            ]
ml = variants[1][1]
variants[1] = (variants[1][0], ml.replace(transfer=toolkit.CurvatureTransferFunction(thin, scale=5.0)))
variants.append(("Marschner–Lobb, + curvedness emphasis",
                 ml.replace(transfer=toolkit.CurvatureTransferFunction(thin, scale=5.0, emphasis=1.0))))
images, titles = [], []
for title, sc in variants:
    res = toolkit.render(sc, "raycast")
    images.append(res.image)
    titles.append(f"{title}\nstages {res.stats.stages}")
fig, _ = _lecture.image_row(images, titles, size=3.0, suptitle="curvature transfer functions (slide 32)")
L.savefig(fig, "curvature_tf")

# %%
L.done()
