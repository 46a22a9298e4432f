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
# # 16 — Artifact gallery: each artifact next to its fix
#
# Six classic artifacts of direct volume rendering, each rendered by the toolkit next to the
# setting that removes it:
#
# | artifact | cause | fix | slides |
# |---|---|---|---|
# | wood grain | coarse steps sample thin shells at a fixed lattice | small steps (or pre-integration) | 18–20 |
# | staircase | nearest-neighbour reconstruction | trilinear (or cubic) filtering | 3, 19 |
# | popping | axis-aligned sheet buffers switch axis at 45° | image-aligned sheets | beyond 48 |
# | colour bleeding | pre-classified colours interpolated without opacity weighting | opacity-weighted interpolation | 23 |
# | brightness drift | opacity not corrected for the step | α' = 1 − (1 − α)^(Δ/Δ0) | 19 |
# | splat aliasing | footprints sampled at pixel centres when voxels are sub-pixel | the EWA low-pass | 44–48 |
#
# Run: `python lectures/16_artifact_gallery.py --out out/lectures/16_artifact_gallery [--quick]`

# %%
import argparse

parser = argparse.ArgumentParser(description="Lecture 16: artifact gallery")
parser.add_argument("--out", default="out/lectures/16_artifact_gallery", help="folder for the figures")
parser.add_argument("--quick", action="store_true", help="tiny volumes and images (a few seconds)")
args, _ = parser.parse_known_args()

import math

import torch

import toolkit
import _lecture
from _lecture import plt

L = _lecture.Lecture("16_artifact_gallery", out=args.out, quick=args.quick)
SIZE = L.size(48, 16)
WIDTH = L.width(160, 40)
rows = []          # (artifact name, artifact image, caption, fix image, caption)


def colour_map(err, vmax):
    """An error map as an RGB image (display only)."""
    return torch.as_tensor(plt.cm.magma((err / vmax).clamp(0, 1).numpy())[..., :3], dtype=torch.float32)


def side_by_side(*images):
    gap = torch.ones(images[0].shape[0], 2, 3)
    out = [images[0]]
    for img in images[1:]:
        out += [gap, img]
    return torch.cat(out, 1)


# %% [markdown]
# ## Wood grain from coarse steps
# Thin shells (`nested_shells`) sampled every 3 voxels: the fixed sample lattice cuts the shells
# at varying depths, so concentric "grain" rings appear; at step 0.5 they are gone.

# %%
shells = toolkit.scenes.load("nested_shells", size=SIZE, width=WIDTH)
shells = shells.replace(camera=toolkit.Camera.orbit(shells.volume, 30, 20, width=WIDTH, height=WIDTH, zoom=1.5))
rows.append(("wood grain", toolkit.render(shells, "raycast", step=3.0).image, "raycast step 3",
             toolkit.render(shells, "raycast", step=0.5).image, "raycast step 0.5"))

# %% [markdown]
# ## Staircase from nearest-neighbour filtering
# A coarse ball shown as a shaded first-hit iso-surface: nearest neighbour reconstructs a
# piecewise-constant field, whose iso-surface (and normals) are voxel steps.

# %%
ball = toolkit.scenes.load("sphere", size=L.size(16, 10), width=WIDTH, compositing=toolkit.FirstHit(0.5),
                           shading=toolkit.BlinnPhong())
ball = ball.replace(camera=toolkit.Camera.orbit(ball.volume, 30, 20, width=WIDTH, height=WIDTH, zoom=2.2))
rows.append(("staircase", toolkit.render(ball, "raycast", filter="nearest").image, "filter=nearest",
             toolkit.render(ball, "raycast", filter="trilinear").image, "filter=trilinear"))

# %% [markdown]
# ## Popping at the sheet switch
# Splatting with sheet buffers, a tenth of a degree either side of 45°, where the major axis
# switches: the view hardly moves, but every voxel changes sheet with axis-aligned sheets — the
# frame-to-frame change (magma, 0 → 0.15) is large; image-aligned sheets do not notice.

# %%
pop = toolkit.scenes.load("marschner_lobb", size=L.size(32, 12), width=WIDTH, shading=None)
frames = {}
for az in (44.9, 45.1):
    sc = pop.replace(camera=toolkit.Camera.orbit(pop.volume, az, 0.0, width=WIDTH, height=WIDTH))
    frames[az] = {m: toolkit.render(sc, "splat", sheet_mode=m).image for m in ("axis_aligned", "image_aligned")}
change = {m: (frames[45.1][m] - frames[44.9][m]).abs().amax(-1) for m in ("axis_aligned", "image_aligned")}
rows.append(("popping", colour_map(change["axis_aligned"], 0.15),
             f"axis-aligned: |change| 44.9°→45.1°, max {float(change['axis_aligned'].max()):.2f}",
             colour_map(change["image_aligned"], 0.15),
             f"image-aligned: |change|, max {float(change['image_aligned'].max()):.2f}"))

# %% [markdown]
# ## Colour bleeding without opacity weighting
# Pre-classified colours interpolated plainly carry the (invisible) red of transparent voxels into
# the white ball; interpolating opacity-weighted colours keeps it white (lecture 07).

# %%
bleed_tf = toolkit.TransferFunction1D([(0.0, 1.0, 0.0, 0.0, 0.0), (0.49, 1.0, 0.0, 0.0, 0.0),
                                       (0.51, 1.0, 1.0, 1.0, 0.6), (1.0, 1.0, 1.0, 1.0, 0.6)])
bleed = toolkit.scenes.load("sphere", size=L.size(20, 12), width=WIDTH, transfer=bleed_tf,
                            background=(0.1, 0.1, 0.15))
bleed = bleed.replace(camera=toolkit.Camera.orbit(bleed.volume, 30, 20, width=WIDTH, height=WIDTH, zoom=2.2))
rows.append(("colour bleeding", toolkit.render(bleed, "raycast", classification="pre").image, "classification=pre",
             toolkit.render(bleed, "raycast", classification="pre_weighted").image, "classification=pre_weighted"))

# %% [markdown]
# ## Brightness drift without opacity correction
# The same blob at step 0.5 and step 2 (left and right half of each panel). Without correction
# (the TF's α used per sample whatever the step: `opacity_unit_distance` set to the step) the
# image darkens as the step grows; with correction the two halves match.

# %%
blob = toolkit.scenes.load("gaussian_blob", size=SIZE, width=WIDTH // 2 * 2)
blob = blob.replace(camera=toolkit.Camera.orbit(blob.volume, 30, 20, width=WIDTH // 2, height=WIDTH, zoom=2.0))
h = blob.volume.min_spacing
wrong = [toolkit.render(blob.replace(transfer=toolkit.TransferFunction1D(blob.transfer.points.tolist(),
                                                                         opacity_unit_distance=s * h)),
                        "raycast", step=s).image for s in (0.5, 2.0)]
right = [toolkit.render(blob, "raycast", step=s).image for s in (0.5, 2.0)]
rows.append(("brightness drift", side_by_side(*wrong), "not corrected: step 0.5 | step 2",
             side_by_side(*right), "corrected: step 0.5 | step 2"))

# %% [markdown]
# ## Aliasing of splats without the low-pass
# A zone plate (rings of growing frequency) of sub-pixel voxels splatted with footprints sampled
# at the pixel centres: moiré; the EWA low-pass (a pixel-sized Gaussian convolved into every
# footprint) removes it (lecture 14).

# %%
def zone_plate(p):
    r2 = p[..., 0] ** 2 + p[..., 1] ** 2
    return 0.5 + 0.5 * torch.cos(2 * math.pi * 10 * r2)


zone = toolkit.scenes.cube_volume(zone_plate, L.size(64, 24), "zone_plate")
w = L.width(32, 12)
zsc = toolkit.Scene(volume=zone, transfer=toolkit.TransferFunction1D.from_colormap("gray", [(0.0, 1.0), (1.0, 1.0)]),
                    camera=toolkit.Camera.orbit(zone, 0, 0, width=w, height=w, zoom=1.7),
                    compositing=toolkit.XRay(scale=0.5))
big = lambda img: img.repeat_interleave(WIDTH // w, 0).repeat_interleave(WIDTH // w, 1)  # noqa: E731
rows.append(("splat aliasing", big(toolkit.render(zsc, "splat", antialiasing=False, rasterize="stamp").image),
             "antialiasing=False", big(toolkit.render(zsc, "splat", antialiasing=True, rasterize="stamp").image),
             "antialiasing=True (EWA)"))

# %% [markdown]
# ## The gallery

# %%
fig, axes = plt.subplots(len(rows), 2, figsize=(6.2, 2.9 * len(rows)))
for i, (name, bad, bad_cap, good, good_cap) in enumerate(rows):
    _lecture.show(axes[i, 0], bad, f"{name}: {bad_cap}")
    _lecture.show(axes[i, 1], good, f"fix: {good_cap}")
_lecture.layout(fig, "artifacts (left) and their fixes (right)")
L.savefig(fig, "gallery")
for name, bad, bad_cap, good, good_cap in rows:
    L.save_grid([bad, good], name.replace(" ", "_"), titles=[name, "fix"], columns=2)

# %%
L.done()
