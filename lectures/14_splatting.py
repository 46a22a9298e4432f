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
# # 14 — Splatting: footprints, their tables, sheets and the low-pass
#
# Slides covered:
# - **44–45** — *Pacázás - Splatting* / *Pacázás: alapötlet*: object order — the voxels are
#   projected one after the other onto the image plane; empty regions cost nothing; but fine
#   details blur. Each voxel leaves a footprint over several pixels; a large pixel/voxel ratio
#   needs a larger footprint, which makes the image blurry.
# - **46** — *Pacázás - hatékonyság* (efficiency): the footprint is the integrated reconstruction
#   kernel; a spherically symmetric kernel gives a circular footprint, independent of the direction
#   of a parallel projection, so it can be tabulated once; under perspective the footprint is an
#   ellipse — also pre-integrable — whose orientation must be taken into account.
# - **47–48** — *Pacázás*: the kernel's support; each kernel weighted by its voxel's value; each
#   leaves a 2-D footprint (colour, opacity) in the image; the weighted footprints accumulate.
# - Beyond slide 48 (Westover 1991; Mueller & Crawfis 1998; Zwicker et al. 2001): sheet-buffer
#   compositing and the popping of axis-aligned sheets, image-aligned sheets, and the EWA low-pass
#   filter against aliasing.
#
# Run: `python lectures/14_splatting.py --out out/lectures/14_splatting [--quick]`

# %%
import argparse

parser = argparse.ArgumentParser(description="Lecture 14: splatting")
parser.add_argument("--out", default="out/lectures/14_splatting", help="folder for the figures")
parser.add_argument("--quick", action="store_true", help="tiny volumes and images (a few seconds)")
args, _ = parser.parse_known_args()

import math

import numpy as np
import torch

import toolkit
import _lecture
from _lecture import plt
from toolkit.footprint import footprint_table, kernel_profile
from toolkit.methods.splat import major_axis, project_footprints, screen_conic

L = _lecture.Lecture("14_splatting", out=args.out, quick=args.quick)
WIDTH = L.width(160, 40)

# %% [markdown]
# ## The footprint table (slide 46)
#
# A footprint is the kernel integrated along the viewing ray: F(r) = ∫ k(√(r² + t²)) dt. For a
# spherical kernel it depends only on the distance r from the centre, whatever the viewing
# direction, so one 1-D table serves every view (`toolkit.footprint.footprint_table`). For
# image-aligned sheets the table also holds the footprint slices C(r, ζ): the fraction of the line
# integral in front of depth ζ.

# %%
KERNELS = [("gaussian", 2.0, 0.6), ("bspline", 2.0, None), ("tent", 1.5, None)]
fig, axes = plt.subplots(1, 3, figsize=(12, 3.3))
for kernel, radius, sigma in KERNELS:
    table, _ = footprint_table(kernel, radius, sigma, 64)
    r = torch.linspace(0, radius, table.resolution + 1, dtype=torch.float64)
    k = kernel_profile(kernel, radius, sigma)(r) / table.kernel_integral
    line, = axes[0].plot(r, table.profile, label=f"{kernel}: footprint F(r)")
    axes[0].plot(r, k, ls="--", color=line.get_color(), lw=0.8, label=f"{kernel}: kernel k(r)")
    L.note(f"{kernel:8s} radius {radius}: table of {table.resolution + 1} values, per-axis variance "
           f"{table.variance:.3f} voxel², integral {table.integral():.6f}, built in {table.build_seconds * 1e3:.1f} ms",
           "footprint_tables")
axes[0].set_xlabel("r (voxels)")
axes[0].set_title("footprint tables and their kernels", fontsize=8)
axes[0].legend(fontsize=6)
gauss, _ = footprint_table("gaussian", 2.0, 0.6, 64)
im = axes[1].imshow(gauss.slices[0, 0].numpy(), origin="lower", aspect="auto", extent=(0, 2, -2, 2), cmap="viridis")
axes[1].set_xlabel("r (voxels)")
axes[1].set_ylabel("depth ζ (voxels)")
axes[1].set_title("footprint slices C(r, ζ) (gaussian)", fontsize=8)
fig.colorbar(im, ax=axes[1], fraction=0.046)
stamp = gauss.stamp((1 / 2.0 ** 2, 0.0, 1 / 2.0 ** 2), (8, 8))          # 2 pixels per voxel
axes[2].imshow(stamp.numpy(), cmap="magma", interpolation="nearest")
axes[2].set_title("the table as a stamp: 2 px per voxel\n(circular, sums to 1)", fontsize=8)
axes[2].axis("off")
_lecture.layout(fig, "precomputed footprints (slide 46)")
L.savefig(fig, "footprint_table")

# %% [markdown]
# ## Circular vs elliptical footprints (slide 46)
#
# `toolkit.methods.splat.project_footprints` gives each voxel's screen covariance Σ (the EWA
# Jacobian of the projection); `screen_conic` turns it into the footprint ellipse. For an
# orthographic camera and isotropic voxels every footprint is the same circle; anisotropic
# spacing stretches it; a wide perspective camera makes the footprints ellipses that grow towards
# the near side and turn radially. Top: the footprint stamps of a 5×5 sheet of isolated voxels,
# drawn at their projected centres; bottom: the same voxels splatted by the toolkit under the same
# camera.

# %%
def footprint_panel(ax, camera, spacing, pts, title):
    """Draw the footprint stamps of voxel centres ``pts (N, 3)`` at their projected positions
    (a display of `FootprintTable.stamp`, not a renderer)."""
    table, _ = footprint_table("gaussian", 2.0, 0.6, 64)
    geom = project_footprints(camera, spacing, pts)
    cov = geom.cov if geom.cov.shape[0] == len(pts) else geom.cov.expand(len(pts), 2, 2)
    conic, (hx, hy), _ = screen_conic(cov, table, 0.0)
    ax.set_facecolor("black")
    for i in range(len(pts)):
        half = (int(math.ceil(hx[i])), int(math.ceil(hy[i])))
        img = table.stamp((conic[0][i], conic[1][i], conic[2][i]), half).numpy()
        rgba = plt.cm.magma(img / img.max())
        rgba[..., 3] = img / img.max()
        cx, cy = geom.q[i].tolist()
        ax.imshow(rgba, extent=(cx - half[0] - 0.5, cx + half[0] + 0.5, cy + half[1] + 0.5, cy - half[1] - 0.5),
                  interpolation="nearest")
    ax.set_xlim(-0.5, camera.width - 0.5)
    ax.set_ylim(camera.height - 0.5, -0.5)
    ax.set_title(title, fontsize=8)
    ax.set_xticks([])
    ax.set_yticks([])


n = L.pick(17, 9)
step_ = (n - 1) // 4
layer = n - 1 - (n - 1) // 4                                # the sheet z = +0.5
sparse = torch.zeros(n, n, n)
sparse[layer, ::step_, ::step_] = 1.0                       # 5 x 5 isolated voxels in one sheet
idx = sparse.nonzero().flip(1).to(torch.float64)            # (x, y, z) index order
iso = toolkit.Volume(sparse, spacing=(2 / (n - 1),) * 3, origin=(-1.0,) * 3)
aniso = toolkit.Volume(sparse, spacing=(2 / (n - 1), 2 / (n - 1), 6 / (n - 1)), origin=(-1.0, -1.0, -3.0))
ramp = toolkit.TransferFunction1D.from_colormap("gray", [(0.0, 1.0), (1.0, 1.0)])
cams = [("orthographic, isotropic voxels:\ncircles, all alike", iso, toolkit.Camera.orbit(iso, 0, 0, width=WIDTH, height=WIDTH)),
        ("orthographic, voxels 3× longer in z, seen at 60°:\nellipses, all alike", aniso,
         toolkit.Camera.orbit(aniso, 60, 0, width=WIDTH, height=WIDTH)),
        ("perspective, fov 100°, close up:\nellipses, each its own", iso,
         toolkit.Camera.look_at((0.0, 0.0, 1.6), (0.0, 0.0, 0.0), width=WIDTH, height=WIDTH, fov=100.0))]
fig, axes = plt.subplots(2, 3, figsize=(9.5, 6.6))
for j, (title, vol_j, cam_j) in enumerate(cams):
    footprint_panel(axes[0, j], cam_j, vol_j.spacing, vol_j.index_to_world(idx), title)
    sc = toolkit.Scene(volume=vol_j, transfer=ramp, camera=cam_j, compositing=toolkit.XRay(scale=12.0))
    res = toolkit.render(sc, "splat", prefilter=False, cull=0.0)
    _lecture.show(axes[1, j], res.image, f"the toolkit's splat of these voxels (X-ray)\n"
                                         f"{res.stats.counters.get('voxels_splatted')} voxels splatted")
_lecture.layout(fig, "footprint shapes: orthographic vs perspective (slide 46)")
L.savefig(fig, "circular_vs_elliptical")

# %% [markdown]
# ## Weighted footprints accumulate (slides 47–48)
#
# Each voxel's kernel is weighted by its value; the footprints add up in the image. A row of
# voxels with values 1, ½, ¼ and two overlapping neighbours: the X-ray splat's line integral
# (−ln(1 − grey)/scale) along the image row is the sum of the footprints rendered one voxel at a
# time.

# %%
m = 15
row_data = torch.zeros(3, 3, m)
values = {2: 1.0, 5: 0.5, 8: 0.25, 11: 1.0, 12: 1.0}
for x, v in values.items():
    row_data[1, 1, x] = v
row_vol = toolkit.Volume(row_data, spacing=(1.0, 1.0, 1.0))
cam = toolkit.Camera.look_at(((m - 1) / 2, 1.0, 10.0), ((m - 1) / 2, 1.0, 0.0), width=L.pick(150, 60), height=20,
                             view_height=(m + 1) * 20 / L.pick(150, 60))
scale = 0.5
row_scene = toolkit.Scene(volume=row_vol, transfer=ramp, camera=cam, compositing=toolkit.XRay(scale=scale))
together = toolkit.render(row_scene, "splat", prefilter=False, cull=0.0)
integral = lambda img: -torch.log1p(-img[..., 0].clamp(max=1 - 1e-7)) / scale  # noqa: E731  (undo the X-ray's display map)
singles = []
for x, v in values.items():
    one = torch.zeros_like(row_data)
    one[1, 1, x] = v
    singles.append(integral(toolkit.render(row_scene.replace(volume=toolkit.Volume(one)), "splat", prefilter=False,
                                           cull=0.0).image)[cam.height // 2])
fig, axes = plt.subplots(2, 1, figsize=(8, 4.2), gridspec_kw={"height_ratios": [1, 2]})
_lecture.show(axes[0], together.image, "splatted row of voxels (values 1, ½, ¼, 1, 1)")
cols = np.arange(cam.width)
for s_ in singles:
    axes[1].plot(cols, s_, lw=0.8, ls="--")
axes[1].plot(cols, torch.stack(singles).sum(0), "k", lw=2, alpha=0.4, label="sum of the single-voxel footprints")
axes[1].plot(cols, integral(together.image)[cam.height // 2], "r", lw=1, label="all voxels splatted together")
axes[1].set_xlabel("pixel column")
axes[1].set_ylabel("∫ f along the ray")
axes[1].legend(fontsize=7)
_lecture.layout(fig, "each kernel is weighted by its voxel's value; footprints add up (slides 47–48)")
L.savefig(fig, "weighted_footprints")

# %% [markdown]
# ## Blur at a large pixel/voxel ratio (slides 44–45)
#
# A coarse volume rendered into growing images: with several pixels per voxel the footprints
# cover many pixels and the fine detail of the ray-cast image (trilinear, sampled per pixel) is
# smoothed away. Splatting the raw values (`prefilter=False`) blurs most; prefiltered
# coefficients (`prefilter=True`) make the kernel reconstruction interpolate the voxels and
# recover part of the sharpness.

# %%
COARSE = L.size(16, 10)
ml = toolkit.scenes.load("marschner_lobb", size=COARSE, shading=None)
widths = L.pick([16, 32, 64, 128], [10, 20, 40])
rows = {"raycast": [], "splat, prefilter=False": [], "splat, prefilter=True": []}
for w in widths:
    sc = ml.replace(camera=toolkit.Camera.orbit(ml.volume, 30, 20, width=w, height=w))
    rows["raycast"].append(toolkit.render(sc, "raycast").image)
    rows["splat, prefilter=False"].append(toolkit.render(sc, "splat", prefilter=False).image)
    rows["splat, prefilter=True"].append(toolkit.render(sc, "splat", prefilter=True).image)
ratio = [w / (COARSE * math.sqrt(3)) for w in widths]       # pixels per voxel across the framed volume
fig, axes = plt.subplots(3, len(widths) + 1, figsize=(2.3 * (len(widths) + 1), 7.2))
for i, (name, imgs) in enumerate(rows.items()):
    for j, img in enumerate(imgs):
        _lecture.show(axes[i, j], img, f"{name}\n{ratio[j]:.1f} px / voxel")
    axes[i, -1].axis("off")
ax = fig.add_subplot(1, len(widths) + 1, len(widths) + 1)
table, _ = footprint_table("gaussian", 2.0, 0.6, 64)
support = []
for w in widths:
    cam_w = toolkit.Camera.orbit(ml.volume, 30, 20, width=w, height=w)
    geom = project_footprints(cam_w, ml.volume.spacing, ml.volume.center[None].to(torch.float64))
    _, (hx, _), _ = screen_conic(geom.cov[:1], table, 0.0)
    support.append(float(hx[0]))
ax.plot(ratio, support, "o-")
ax.set_xlabel("pixels per voxel")
ax.set_ylabel("footprint half-width (pixels)")
ax.set_title("the footprint must grow\nwith the pixel/voxel ratio", fontsize=8)
ax.grid(alpha=0.3)
_lecture.layout(fig, f"a {COARSE}³ volume into growing images (slides 44–45)")
L.savefig(fig, "blur_vs_pixel_voxel_ratio")

# %% [markdown]
# ## Axis-aligned sheets pop; image-aligned sheets do not (beyond slide 48)
#
# Westover's sheet buffers are slices perpendicular to the volume axis most parallel to the view.
# When the camera turns past 45° the major axis switches and every voxel moves to another
# sheet: the image jumps ("popping"). Mueller & Crawfis' image-aligned sheets cut all kernels
# with slabs parallel to the image plane, so nothing changes at the switch.

# %%
SIZE = L.size(32, 12)
pop = toolkit.scenes.load("marschner_lobb", size=SIZE, width=L.width(96, 32), shading=None)
azimuths = L.pick(np.arange(36.0, 55.0, 1.5), np.array([40.0, 44.0, 46.0, 50.0]))
ray_ref, modes = {}, {"axis_aligned": {}, "image_aligned": {}}
for az in azimuths:
    sc = pop.replace(camera=toolkit.Camera.orbit(pop.volume, float(az), 0.0, width=pop.camera.width,
                                                 height=pop.camera.height))
    ray_ref[az] = toolkit.render(sc, "raycast").image
    for mode in modes:
        modes[mode][az] = toolkit.render(sc, "splat", sheet_mode=mode).image
fig, axes = plt.subplots(1, 3, figsize=(11, 3.3), gridspec_kw={"width_ratios": [1.4, 1, 1]})
for mode, imgs in modes.items():
    axes[0].plot(azimuths, [toolkit.metrics.psnr(imgs[a], ray_ref[a]) for a in azimuths], "o-", label=mode)
axes[0].axvline(45, color="0.5", ls=":", lw=1)
axes[0].set_xlabel("azimuth (degrees); major axis switches at 45°")
axes[0].set_ylabel("PSNR vs raycast (dB)")
axes[0].legend(fontsize=7)
axes[0].set_title("the jump at the switch", fontsize=8)
a0, a1 = 44.9, 45.1                       # the view barely moves; the major axis switches
near_switch = {a: pop.replace(camera=toolkit.Camera.orbit(pop.volume, a, 0.0, width=pop.camera.width,
                                                          height=pop.camera.height)) for a in (a0, a1)}
for ax, mode in zip(axes[1:], modes):
    d = (toolkit.render(near_switch[a1], "splat", sheet_mode=mode).image
         - toolkit.render(near_switch[a0], "splat", sheet_mode=mode).image).abs().amax(-1)
    im = ax.imshow(d.numpy(), cmap="magma", vmin=0, vmax=0.15, interpolation="nearest")
    ax.set_title(f"{mode}: |change| {a0:g}° → {a1:g}°\n(max {float(d.max()):.2f})", fontsize=8)
    ax.axis("off")
fig.colorbar(im, ax=axes[2], fraction=0.046)
_lecture.layout(fig, "popping of axis-aligned sheet buffers")
L.savefig(fig, "sheet_popping")
L.note(f"major axis at {a0:g}°: {major_axis(near_switch[a0].camera, pop.volume)}, at {a1:g}°: "
       f"{major_axis(near_switch[a1].camera, pop.volume)} (axis 0 = x, 2 = z; True: along +axis)", "sheet_popping")

# %% [markdown]
# ## Aliasing without the low-pass (EWA, beyond slide 48)
#
# When voxels project smaller than a pixel, footprints sampled at the pixel centres alias
# (`antialiasing=False`, footprints evaluated at the pixel centres with `rasterize="stamp"`); EWA
# splatting convolves each footprint with a pixel-sized Gaussian first (`antialiasing=True`; the
# toolkit widens only footprints smaller than a pixel, to a pixel's variance, so magnified views
# keep their sharpness). A
# zone plate (rings whose frequency grows outward) seen face on shows it best; the truth is the ray
# caster at 4× the resolution averaged down to the pixels. (A ray caster with one ray per pixel
# aliases too.)

# %%
def zone_plate(p):
    """cos(10·2π·r²) around the z axis: the frequency grows outward, up to the voxel spacing."""
    r2 = p[..., 0] ** 2 + p[..., 1] ** 2
    return 0.5 + 0.5 * torch.cos(2 * math.pi * 10 * r2)


FINE = L.size(64, 24)
zone = toolkit.scenes.cube_volume(zone_plate, FINE, "zone_plate")
w = L.width(24, 12)
xray = dict(transfer=ramp, compositing=toolkit.XRay(scale=0.5))
small = toolkit.Scene(volume=zone, camera=toolkit.Camera.orbit(zone, 0, 0, width=w, height=w, zoom=1.7), **xray)
big = small.replace(camera=toolkit.Camera.orbit(zone, 0, 0, width=4 * w, height=4 * w, zoom=1.7))
truth_big = toolkit.render(big, "raycast").image
truth = torch.nn.functional.avg_pool2d(truth_big.permute(2, 0, 1)[None], 4)[0].permute(1, 2, 0)  # box-filtered
no_aa = toolkit.render(small, "splat", antialiasing=False, rasterize="stamp").image
aa = toolkit.render(small, "splat", antialiasing=True, rasterize="stamp").image
ray = toolkit.render(small, "raycast").image
up = lambda img: img.repeat_interleave(4, 0).repeat_interleave(4, 1)  # noqa: E731  (bigger pixels to look at)
fig, _ = _lecture.image_row(
    [truth_big, up(truth), up(no_aa), up(aa), up(ray)],
    ["the zone plate (X-ray), 4× resolution", "its pixel averages: the truth",
     f"splat, antialiasing=False\nPSNR {toolkit.metrics.psnr(no_aa, truth):.1f} dB (moiré)",
     f"splat, antialiasing=True (EWA)\nPSNR {toolkit.metrics.psnr(aa, truth):.1f} dB",
     f"raycast, one ray per pixel\nPSNR {toolkit.metrics.psnr(ray, truth):.1f} dB"], size=2.5,
    suptitle=f"{FINE}³ voxels into {w}² pixels ({w / (FINE / 1.7):.2f} px per voxel): aliasing and the low-pass")
L.savefig(fig, "splat_aliasing")

# %%
L.done()
