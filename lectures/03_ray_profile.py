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
# # 03 — The ray profile and its mappings
#
# Slides covered:
# - **6** — *A sugárprofil definíciója* (definition of the ray profile): the volume is a scalar
#   field f(x), a ray is r(t) = o + d·t, and the samples along the ray form the profile f(r(t)).
# - **7–11** — *Sugárprofilok leképezései* (mappings of ray profiles), *Első ütközés* (first hit),
#   *Röntgen-szimuláció* (X-ray simulation), *MIP*, *Akkumuláció - Alpha-blending*: each pixel's
#   colour is a function of its profile: the maximum (MIP), the first crossing of a threshold
#   (first hit), the line integral (X-ray) or the emission–absorption accumulation (alpha).
#
# Run: `python lectures/03_ray_profile.py --out out/lectures/03_ray_profile [--quick]`

# %%
import argparse

parser = argparse.ArgumentParser(description="Lecture 03: the ray profile and its mappings")
parser.add_argument("--out", default="out/lectures/03_ray_profile", help="folder for the figures")
parser.add_argument("--quick", action="store_true", help="tiny volumes and images (a few seconds)")
args, _ = parser.parse_known_args()

import math

import numpy as np
import torch

import toolkit
import _lecture
from _lecture import plt
from toolkit.camera import ray_box
from toolkit.transfer import log_transmittance

L = _lecture.Lecture("03_ray_profile", out=args.out, quick=args.quick)
SIZE = L.size(64, 20)
WIDTH = L.width(160, 40)
THRESHOLD = 0.5

# %% [markdown]
# ## One pixel's ray and its profile (slide 6)
#
# The scene is two thin concentric shells (`nested_shells`). We take the rays of the camera
# (`Camera.rays`), clip the chosen pixel's ray to the volume box and sample the reconstructed field
# along it with `toolkit.reconstruction.sample`.

# %%
scene = toolkit.scenes.load("nested_shells", size=SIZE, width=WIDTH, azimuth=20, elevation=10)
vol, cam, tf = scene.volume, scene.camera, scene.transfer
row, col = cam.height // 2, int(cam.width * 0.42)
origins, dirs = cam.rays(torch.float64)
o, d = origins[row, col], dirs[row, col]
t_near, t_far = (float(v) for v in ray_box(o[None], d[None], *vol.bounds))
dt = 0.25 * vol.min_spacing
t = torch.arange(math.ceil(t_near / dt), math.floor(t_far / dt) + 1, dtype=torch.float64) * dt
points = o + t[:, None] * d
profile = toolkit.reconstruction.sample(vol, points.to(torch.float32)).to(torch.float64)
length = torch.full_like(t, dt)

# %% [markdown]
# ## The mappings, applied to this one profile and to the whole image (slides 7–11)
#
# The same operator objects the renderers use fold the profile: `MIP` and `Average` reduce the
# values, the alpha operator accumulates classified samples front to back (we feed it one sample at
# a time to plot the accumulated opacity as it grows), and the first hit is where the profile
# crosses the threshold — the ray caster reports it in `res.depth`.

# %%
mip_op, avg_op, min_op = toolkit.MIP(), toolkit.Average(), toolkit.MinIP()
states = {}
for name, op in (("mip", mip_op), ("average", avg_op), ("minip", min_op)):
    st = op.start(1, torch.float64, None)
    op.accumulate(st, value=profile[None], length=length[None])
    states[name] = float(op.profile_value(st)[0][0])

alpha_op = toolkit.Alpha()
st = alpha_op.start(1, torch.float64, None)
rgba = tf.classify(profile)
unit = tf.unit_distance(vol)
acc_opacity, acc_colour = [], []
for i in range(len(t)):
    log_t = log_transmittance(rgba[i:i + 1, 3]) * (dt / unit)
    alpha_op.accumulate(st, rgb=rgba[i:i + 1, :3].T[:, None, :], log_t=log_t[None])
    c, a = alpha_op.finish(st)
    acc_opacity.append(float(a[0]))
    acc_colour.append(c[0].numpy().copy())

# MIP and average reduce the profile to one value, which is then mapped through a TF: an opaque grey
# ramp here (over [0, 1] for the maximum, over [0, 0.4] for the smaller average)
ramp = toolkit.TransferFunction1D.from_colormap("gray", [(0.0, 1.0), (1.0, 1.0)])
ramp_avg = toolkit.TransferFunction1D.from_colormap("gray", [(0.0, 1.0), (0.4, 1.0)])
renders = {}
for name, op, tf_ in (("MIP", "mip", ramp), ("average", "average", ramp_avg), ("X-ray", toolkit.XRay(scale=4.0), tf),
                      ("first hit", toolkit.FirstHit(THRESHOLD), tf), ("alpha", "alpha", tf)):
    renders[name] = toolkit.render(scene.replace(compositing=op, transfer=tf_, shading=toolkit.BlinnPhong()
                                                 if name == "first hit" else None), "raycast", step=0.25)
first_hit_t = float(renders["first hit"].depth[row, col])

lines = [f"pixel (row {row}, col {col}); ray enters at t = {t_near:.3f}, leaves at t = {t_far:.3f}",
         f"MIP value     {states['mip']:.4f}", f"MinIP value   {states['minip']:.4f}",
         f"average value {states['average']:.4f}", f"first hit     t = {first_hit_t:.4f} (threshold {THRESHOLD})",
         f"alpha         accumulated opacity {acc_opacity[-1]:.4f}, colour {np.round(acc_colour[-1], 4).tolist()}",
         f"renderer's alpha pixel: opacity {float(renders['alpha'].alpha[row, col]):.4f}, "
         f"colour {[round(float(v), 4) for v in renders['alpha'].image[row, col]]}"]
L.note("\n".join(lines), "profile_numbers")

# %%
fig = plt.figure(figsize=(10, 5.2))
gs = fig.add_gridspec(2, 3, width_ratios=[3, 3, 2], height_ratios=[3, 2])
ax = fig.add_subplot(gs[0, :2])
ax.plot(t, profile, "k", lw=1.5, label="profile f(r(t))")
ax.axhline(states["mip"], color="C3", ls="--", lw=1, label=f"MIP = {states['mip']:.3f}")
ax.axhline(states["average"], color="C2", ls="--", lw=1, label=f"average = {states['average']:.3f}")
ax.axhline(THRESHOLD, color="C0", ls=":", lw=1, label=f"threshold {THRESHOLD}")
if math.isfinite(first_hit_t):
    ax.axvline(first_hit_t, color="C0", lw=1.2, label=f"first hit t = {first_hit_t:.3f}")
ax.axvspan(t_near, t_far, color="0.93", zorder=0)
ax.set_ylabel("f")
ax.legend(fontsize=7, loc="upper right")
ax.set_title("ray profile of one pixel, with its mappings (slides 6–11)", fontsize=9)
ax2 = fig.add_subplot(gs[1, :2], sharex=ax)
ax2.plot(t, acc_opacity, color="C1", label="accumulated opacity (alpha, front to back)")
ax2.plot(t, rgba[:, 3], color="C4", lw=0.8, label="sample opacity α(t) from the TF")
ax2.axhline(0.99, color="0.5", ls=":", lw=0.8)
ax2.set_xlabel("t (world units along the ray)")
ax2.set_ylabel("opacity")
ax2.legend(fontsize=7, loc="center right")
ax3 = fig.add_subplot(gs[:, 2])
_lecture.show(ax3, renders["alpha"].image, "alpha-blended image;\nthe pixel is marked")
ax3.plot(col, row, "c+", ms=12, mew=1.5)
fig.tight_layout()
L.savefig(fig, "ray_profile")

# %% [markdown]
# ## The profile mappings side by side (slides 7–11)
#
# MIP shows the brightest structure anywhere on the ray (no depth cue at all); the average and the
# X-ray integrate (the X-ray is `1 − exp(−scale·∫f)`); first hit shows an opaque
# iso-surface, shaded with gradient normals; alpha blending accumulates emission and absorption.
# (MinIP, the minimum, is zero on every ray of this scene — each crosses empty space — so it is
# left out of the figure; its value for our pixel is printed above.)

# %%
names = list(renders)
fig, axes = _lecture.image_row([renders[n].image for n in names],
                               [f"{n}\n{renders[n].stats.seconds:.2f} s" for n in names], size=2.2,
                               suptitle="one scene, five profile mappings (raycast, step 0.25)")
for ax in axes[:len(names)]:
    ax.plot(col, row, "c+", ms=8)
L.savefig(fig, "mappings_side_by_side")

# %% [markdown]
# The four mappings of the slide title (MIP, alpha, X-ray, first hit), bigger:

# %%
four = ["MIP", "alpha", "X-ray", "first hit"]
L.save_grid([renders[n].image for n in four], "four_mappings", titles=four, columns=4)

# %%
L.done()
