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
# # 13 — Hybrid acceleration and PARC
#
# Slides covered:
# - **42** — *Hibrid gyorsítás* (hybrid acceleration): object-order methods handle empty space
#   cheaply but carry a per-voxel overhead (projection, rasterization) and suit sparse data;
#   image-order methods struggle with empty space and their cost follows the number of pixels
#   rather than voxels; hybrids combine object- and image-order passes.
# - **43** — *Polygon-Assisted Ray Casting* (PARC): find the cells the surface crosses, render their
#   faces into a nearest and a farthest depth buffer, and start and end the rays there.
#
# Run: `python lectures/13_hybrid_and_parc.py --out out/lectures/13_hybrid_and_parc [--quick]`

# %%
import argparse

parser = argparse.ArgumentParser(description="Lecture 13: hybrid acceleration and PARC")
parser.add_argument("--out", default="out/lectures/13_hybrid_and_parc", help="folder for the figures")
parser.add_argument("--quick", action="store_true", help="tiny volumes and images (a few seconds)")
args, _ = parser.parse_known_args()

import numpy as np
import torch

import toolkit
import _lecture
from _lecture import plt
from toolkit.camera import ray_box
from toolkit.methods.parc import depth_bounds

L = _lecture.Lecture("13_hybrid_and_parc", out=args.out, quick=args.quick)
SIZE = L.size(64, 20)
WIDTH = L.width(192, 48)
BLOCK = L.pick(4, 2)

# %% [markdown]
# ## PARC's near and far depth buffers (slide 43)
#
# `toolkit.methods.parc.depth_bounds` projects the non-empty blocks of the occupancy pyramid (the
# cells an alpha-composited sample can see, at block granularity) into two depth buffers: per
# pixel the nearest and the farthest depth of any block covering it. Rays run only between them;
# pixels no block covers are not cast at all. Compared with the chord through the whole box, the
# part of each ray that is sampled shrinks to the blobs.

# %%
scene = toolkit.scenes.load("small_blobs", size=SIZE, width=WIDTH)
cam, vol = scene.camera, scene.volume
near, far, blocks = depth_bounds(scene, BLOCK, 0)
near = near.reshape(cam.height, cam.width)
far = far.reshape(cam.height, cam.width)
origins, dirs = cam.rays(torch.float64)
t0, t1 = ray_box(origins, dirs, *vol.bounds)
box_len = (t1 - t0).clamp_min(0)
bounded = torch.where(torch.isfinite(near), (far - near).clamp_min(0), torch.zeros_like(near)).clamp(max=box_len)

parc = toolkit.render(scene, "parc", block=BLOCK)
brute = toolkit.render(scene, "raycast")
fig, axes = plt.subplots(1, 5, figsize=(15, 3.2))
for ax, (img, title) in zip(axes[:2], ((near, "near depth buffer"), (far, "far depth buffer"))):
    m = np.ma.masked_invalid(img.numpy())
    im = ax.imshow(m, cmap="viridis", interpolation="nearest")
    ax.set_title(f"{title}\n({blocks} blocks projected; white: no block)", fontsize=8)
    ax.axis("off")
    fig.colorbar(im, ax=ax, fraction=0.046)
vmax = float(box_len.max())
for ax, (img, title) in zip(axes[2:4], ((box_len, "ray length in the box"), (bounded, "ray length between the buffers"))):
    im = ax.imshow(img.numpy(), cmap="magma", vmin=0, vmax=vmax, interpolation="nearest")
    ax.set_title(f"{title}\n(sum {float(img.sum()):.0f} world units)", fontsize=8)
    ax.axis("off")
    fig.colorbar(im, ax=ax, fraction=0.046)
_lecture.show(axes[4], parc.image, f"PARC image: {parc.stats.samples} samples\n(brute force {brute.stats.samples}), "
                                   f"max |Δ| {toolkit.metrics.max_abs_diff(parc.image, brute.image):.1e}")
_lecture.layout(fig, "PARC: projected non-empty blocks bound the rays (slide 43)")
L.savefig(fig, "parc_depth_buffers")
L.note(f"PARC counters: {parc.stats.counters}\nbrute force: {brute.stats.samples} samples in {brute.stats.seconds:.3f} s;"
       f" PARC: {parc.stats.samples} samples in {parc.stats.seconds:.3f} s", "parc")

# %% [markdown]
# ## Image order vs object order vs hybrids as the image grows (slide 42)
#
# On a sparse volume (small blobs) and a dense one (Marschner–Lobb), each method renders the
# same scene at growing image sizes; the frame time (best of two frames: this machine may be
# shared, so times are noisy) and the work count (samples taken; for splatting the voxels
# splatted) are plotted. Ray casting's cost grows with the pixels; splatting's with
# the (non-empty) voxels, nearly flat in the pixels; the hybrids (PARC, shear-warp, and ray casting
# with octree skipping) sit between — cheap on empty space, scaling with the pixels where there is
# matter.

# %%
widths = L.pick([48, 96, 192], [16, 32])
SCALE_SIZE = L.size(48, 12)
methods = [("raycast", {}), ("raycast + octree", {"skipping": "octree"}), ("parc", {}), ("shearwarp", {}),
           ("splat", {})]
scenes = {"sparse: small blobs": toolkit.scenes.load("small_blobs", size=SCALE_SIZE),
          "dense: Marschner–Lobb": toolkit.scenes.load("marschner_lobb", size=SCALE_SIZE, shading=None)}
fig, axes = plt.subplots(2, 2, figsize=(10, 6.8), sharex=True)
lines = []
for j, (sname, sc) in enumerate(scenes.items()):
    for label, opts in methods:
        method = "raycast" if label.startswith("raycast") else label
        times, samples = [], []
        for w in widths:
            cam_w = toolkit.Camera.orbit(sc.volume, 30, 20, width=w, height=w)
            # two frames; the first also builds the view-independent caches (not in stats.seconds)
            runs = [toolkit.render(sc.replace(camera=cam_w), method, **opts) for _ in range(L.pick(2, 1))]
            times.append(min(r.stats.seconds for r in runs))
            samples.append(runs[-1].stats.samples)
            lines.append(f"{sname:24s} {label:18s} {w:4d}² px: {times[-1]:.3f} s, {samples[-1]} samples")
        family = toolkit.methods.get(method).family
        axes[0, j].plot(np.square(widths), times, "o-", label=f"{label} ({family})")
        axes[1, j].plot(np.square(widths), samples, "o-", label=f"{label} ({family})")
    axes[0, j].set_title(sname, fontsize=9)
    for i in range(2):
        axes[i, j].set_xscale("log")
        axes[i, j].set_yscale("log")
        axes[i, j].grid(alpha=0.3, which="both")
        axes[i, j].set_xticks(np.square(widths), [f"{w}²" for w in widths])
        axes[i, j].minorticks_off()
    axes[1, j].set_xlabel("pixels")
axes[0, 0].set_ylabel(f"frame time (s, best of {L.pick(2, 1)})")
axes[1, 0].set_ylabel("samples (splat: voxels splatted)")
axes[0, 1].legend(fontsize=7)
_lecture.layout(fig, f"cost vs image size, {SCALE_SIZE}³ volumes (slide 42)")
L.savefig(fig, "hybrid_scaling")
L.note("\n".join(lines), "hybrid_scaling")

# %%
L.done()
