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
# # 15 — Shear-warp factorization (beyond slide 48)
#
# The deck's hybrid methods continue past slide 48; the classic one is Lacroute & Levoy's (1994)
# shear-warp factorization: the viewing transform is factored into a *shear* of the volume's
# slices — perpendicular to the principal axis, the axis most parallel to the view — and a 2-D
# *warp*. The sheared slices are composited front to back into an *intermediate image* on the
# base plane (object order, slice by slice, with only bilinear resampling inside each slice:
# slide 19's interpolation on the cell faces), and one 2-D warp maps the intermediate image to
# the final image.
#
# `toolkit.methods.shearwarp.factorize` exposes the factorization (principal axis, the per-slice
# shear, the intermediate image's size, the warp grid); a shear-warp render also leaves the
# intermediate image and the warp matrix in `res.extras`. This lecture shows the factorization's
# geometry and the final images at several angles.
#
# Run: `python lectures/15_shear_warp.py --out out/lectures/15_shear_warp [--quick]`

# %%
import argparse

parser = argparse.ArgumentParser(description="Lecture 15: shear-warp factorization")
parser.add_argument("--out", default="out/lectures/15_shear_warp", help="folder for the figures")
parser.add_argument("--quick", action="store_true", help="tiny volumes and images (a few seconds)")
args, _ = parser.parse_known_args()

import numpy as np

import toolkit
import _lecture
from _lecture import plt
from toolkit.methods.shearwarp import ShearWarpOptions, factorize

L = _lecture.Lecture("15_shear_warp", out=args.out, quick=args.quick)
SIZE = L.size(48, 16)
WIDTH = L.width(160, 40)
base = toolkit.scenes.load("marschner_lobb", size=SIZE, width=WIDTH, shading=toolkit.BlinnPhong())
AXES = "xyz"

# %% [markdown]
# ## The final images as the view turns
#
# The principal axis switches at 45° (from z to x here); the counters report it with the
# intermediate image's size. Shear-warp against the ray caster at each angle: the PSNR and the
# time.

# %%
azimuths = L.pick([0, 20, 40, 50, 70, 90], [0, 40, 50])
shear, ray, facs = [], [], []
for az in azimuths:
    sc = base.replace(camera=toolkit.Camera.orbit(base.volume, az, 15, width=WIDTH, height=WIDTH))
    shear.append(toolkit.render(sc, "shearwarp"))
    ray.append(toolkit.render(sc, "raycast"))
    facs.append(factorize(sc, ShearWarpOptions()))
fig, axes = plt.subplots(2, len(azimuths), figsize=(2.3 * len(azimuths), 6.0))
for j, az in enumerate(azimuths):
    c = shear[j].stats.counters
    _lecture.show(axes[0, j], shear[j].image,
                  f"shear-warp, azimuth {az}°\nprincipal axis {c['principal_axis']}, intermediate "
                  f"{c['intermediate_height']}×{c['intermediate_width']}\n{shear[j].stats.seconds:.2f} s, "
                  f"PSNR {toolkit.metrics.psnr(shear[j].image, ray[j].image):.1f} dB")
    _lecture.show(axes[1, j], ray[j].image, f"raycast, {ray[j].stats.seconds:.2f} s")
_lecture.layout(fig, "shear-warp vs ray casting at several angles")
L.savefig(fig, "angles")

# %% [markdown]
# ## The shear: each slice is translated on the base plane
#
# For an orthographic view, slice k is sampled at (a, b) = (au·u + ab[k], bv·v + bb[k]) for
# intermediate pixel (v, u): a pure per-slice translation, growing linearly with the distance from
# the front slice. Steeper views shear more; past 45° the principal axis changes and the shear
# drops back.

# %%
fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
for az, fac in zip(azimuths, facs):
    k = np.arange(len(fac.column_offset)) / fac.planes_per_slice
    label = f"{az}° (axis {AXES[fac.slice_axis]})"
    axes[0].plot(k, fac.column_offset.numpy() - fac.column_offset.numpy()[fac.front_slice], label=label)
    axes[1].plot(k, fac.row_offset.numpy() - fac.row_offset.numpy()[fac.front_slice], label=label)
for ax, name in zip(axes, ("column shift (voxels along a)", "row shift (voxels along b)")):
    ax.set_xlabel("slice index along the principal axis")
    ax.set_ylabel(name)
    ax.grid(alpha=0.3)
axes[0].legend(fontsize=7)
_lecture.layout(fig, "the shear: per-slice offsets relative to the front slice")
L.savefig(fig, "shear_offsets")

# %% [markdown]
# ## The warp: where the final pixels land in the intermediate image
#
# The warp is one 2-D resampling; `fac.warp_grid` holds, for every final pixel, its position in the
# (padded) intermediate image. Drawn as the final image's pixel grid (every few rows and
# columns) over the intermediate image's rectangle: an affine map (a rotation, scale and shear
# for orthographic views; projective for perspective ones).

# %%
fig, axes = plt.subplots(1, len(azimuths), figsize=(2.6 * len(azimuths), 2.9))
for ax, az, fac in zip(axes, azimuths, facs):
    g = fac.warp_grid[0]
    u = (g[..., 0] + 1) / 2 * (fac.padded_width - 1)
    v = (g[..., 1] + 1) / 2 * (fac.padded_height - 1)
    ax.add_patch(plt.Rectangle((0, 0), fac.intermediate_width - 1, fac.intermediate_height - 1, fill=False,
                               color="k", lw=1))
    every = max(1, WIDTH // 10)
    for r in range(0, WIDTH, every):
        ax.plot(u[r], v[r], color="C0", lw=0.6)
    for c_ in range(0, WIDTH, every):
        ax.plot(u[:, c_], v[:, c_], color="C3", lw=0.6)
    ax.set_aspect("equal")
    ax.invert_yaxis()
    ax.set_title(f"{az}°: intermediate {fac.intermediate_height}×{fac.intermediate_width}", fontsize=8)
    ax.tick_params(labelsize=6)
_lecture.layout(fig, "the warp: final image rows (blue) and columns (red) in intermediate-image pixels")
L.savefig(fig, "warp_grids")

# %% [markdown]
# ## The knobs: intermediate resolution and slice oversampling
#
# `intermediate_scale` sets the intermediate pixels per final pixel (sharper, more work);
# `slice_oversampling` inserts interpolated slices (trilinear instead of bilinear sampling along
# the ray, for thin features).

# %%
sc = base.replace(camera=toolkit.Camera.orbit(base.volume, 30, 15, width=WIDTH, height=WIDTH))
ref = toolkit.render(sc, "raycast", step=0.25)
knobs = [{"intermediate_scale": 0.5}, {}, {"intermediate_scale": 2.0}, {"slice_oversampling": 2}]
images, titles = [ref.image], ["raycast, step 0.25"]
for opts in knobs:
    res = toolkit.render(sc, "shearwarp", **opts)
    images.append(res.image)
    titles.append(f"{opts or 'defaults'}\n{res.stats.seconds:.2f} s, PSNR {toolkit.metrics.psnr(res.image, ref.image):.1f} dB")
fig, _ = _lecture.image_row(images, titles, size=2.6, suptitle="shear-warp's accuracy knobs")
L.savefig(fig, "knobs")

# %%
L.done()
