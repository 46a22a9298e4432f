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
# # 01 — Indirect vs direct visualization; the three method families
#
# Slides covered:
# - **2** — *Vizualizációs algoritmusok csoportosítása* (grouping of visualization algorithms):
#   indirect visualization builds an intermediate representation (a triangle mesh of an
#   iso-surface), direct visualization works on the samples themselves, in image order (pixel by
#   pixel), object order (voxel by voxel) or a hybrid of the two.
# - **4** — *Belső struktúrák megjelenítése* (showing inner structures): slicing with a colour
#   scale, iso-surfaces, and materials that absorb the light.
# - **5** — *Ray Tracing vs. Ray Casting*: for measured data only the primary (viewing) rays are
#   followed; estimated normals are too inaccurate for recursive reflections.
#
# Run: `python lectures/01_methods_overview.py --out out/lectures/01_methods_overview [--quick]`

# %%
import argparse

parser = argparse.ArgumentParser(description="Lecture 01: indirect vs direct, the method families")
parser.add_argument("--out", default="out/lectures/01_methods_overview", help="folder for the figures")
parser.add_argument("--quick", action="store_true", help="tiny volumes and images (a few seconds)")
args, _ = parser.parse_known_args()  # unknown arguments (a notebook kernel's) are ignored

import os
import time

os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")  # off-screen, no display

import numpy as np
import torch

import toolkit
import _lecture
from _lecture import plt

L = _lecture.Lecture("01_methods_overview", out=args.out, quick=args.quick)
SIZE = L.size(64, 24)
WIDTH = L.width(256, 48)
ISO = 0.5

# %% [markdown]
# ## Indirect: a marching-cubes mesh; direct: first-hit ray casting of the same iso-value (slide 2)
#
# The indirect path extracts the iso-surface f = 0.5 of the Marschner–Lobb test function as
# triangles once (scikit-image's marching cubes) and lets a polygon renderer (VTK through pyvista,
# off-screen) draw them. The direct path casts one ray per pixel and stops where the reconstructed
# field first reaches the iso-value (`FirstHit`), shading with the estimated gradient. Both use the
# same camera.

# %%
from skimage.measure import marching_cubes

scene = toolkit.scenes.load("marschner_lobb", size=SIZE, width=WIDTH, compositing=toolkit.FirstHit(ISO),
                            shading=toolkit.BlinnPhong())
vol, cam = scene.volume, scene.camera

t0 = time.perf_counter()
sx, sy, sz = vol.spacing
verts, faces, _, _ = marching_cubes(vol.data.numpy(), level=ISO, spacing=(sz, sy, sx))
verts_world = verts[:, ::-1] + np.asarray(vol.origin)          # (z, y, x) -> world (x, y, z)
t_mesh = time.perf_counter() - t0

import pyvista as pv

mesh = pv.PolyData(verts_world, np.hstack([np.full((len(faces), 1), 3), faces]).astype(np.int64))
plotter = pv.Plotter(off_screen=True, window_size=(cam.width, cam.height))
plotter.set_background("black")
plotter.add_mesh(mesh, color=(0.9, 0.8, 0.5), smooth_shading=True)
plotter.camera.position = cam.eye
plotter.camera.focal_point = tuple(np.asarray(cam.eye) + np.asarray(cam.forward))
plotter.camera.up = cam.up
plotter.camera.parallel_projection = True
plotter.camera.parallel_scale = cam.view_height / 2
t0 = time.perf_counter()
mesh_image = torch.as_tensor(plotter.screenshot(return_img=True)[..., :3] / 255.0, dtype=torch.float32)
t_draw = time.perf_counter() - t0
plotter.close()

direct = toolkit.render(scene, "raycast", step=0.5)

fig, axes = _lecture.image_row(
    [mesh_image, direct.image],
    [f"indirect: {len(faces)} triangles\n(mesh {t_mesh:.2f} s, draw {t_draw:.2f} s)",
     f"direct: first-hit ray casting\n({direct.stats.seconds:.2f} s, {direct.stats.samples} samples)"],
    size=3.2, suptitle=f"iso-surface f = {ISO} of Marschner–Lobb {SIZE}³ (slide 2)")
L.savefig(fig, "indirect_vs_direct")

# %% [markdown]
# ## One scene, three families (slide 2)
#
# Every registered method renders the same `Scene`; they differ only in traversal: `raycast` in
# image order, `splat` in object order (each voxel's footprint is spread over the pixels),
# `shearwarp` and `parc` are hybrids. The family is part of each method's registration.

# %%
scene_a = toolkit.scenes.load("marschner_lobb", size=SIZE, width=WIDTH)
images, titles = [], []
for name in ("raycast", "splat", "shearwarp", "parc"):
    spec = toolkit.methods.get(name)
    res = toolkit.render(scene_a, name)
    images.append(res.image)
    titles.append(f"{name} ({spec.family})\n{res.stats.seconds:.2f} s")
    L.note(f"{name:10s} {spec.family:13s} {res.stats.seconds:7.3f} s  samples={res.stats.samples}", "families")
fig, _ = _lecture.image_row(images, titles, size=2.6, suptitle="image order, object order, hybrid: one scene")
L.savefig(fig, "three_families")

# %% [markdown]
# ## Inner structures: slice, iso-surface, absorption (slide 4)
#
# A planar slice maps the reconstructed values on a plane through a colour scale (here an oblique
# plane sampled with `toolkit.reconstruction.sample`); the iso-surface is first hit; absorbing
# materials are alpha compositing (emission and absorption) and the X-ray (absorption only).

# %%
n = L.pick(128, 32)
u = torch.linspace(-1, 1, n, dtype=torch.float64)
vv, uu = torch.meshgrid(-u, u, indexing="ij")
plane = torch.stack([uu, vv, 0.3 * uu], -1)                       # an oblique plane through the centre
values = toolkit.reconstruction.sample(vol, plane.to(torch.float32))

blob = toolkit.scenes.load("gaussian_blob", size=SIZE, width=WIDTH)
xray = toolkit.render(blob.replace(compositing=toolkit.XRay(scale=2.0)), "raycast")
alpha = toolkit.render(blob, "raycast")
fig, axes = plt.subplots(1, 4, figsize=(10.4, 2.8))
im = axes[0].imshow(values.numpy(), cmap="viridis", extent=(-1, 1, -1, 1))
axes[0].set_title("oblique slice, colour scale", fontsize=8)
fig.colorbar(im, ax=axes[0], fraction=0.046)
_lecture.show(axes[1], direct.image, "iso-surface (first hit)")
_lecture.show(axes[2], alpha.image, "emission + absorption (alpha)")
_lecture.show(axes[3], xray.image, "absorption only (X-ray)")
_lecture.layout(fig, "three ways to show the inside (slide 4)")
L.savefig(fig, "inner_structures")

# %% [markdown]
# ## Primary rays only (slide 5)
#
# Ray *casting* follows one primary ray per pixel from the eye into the volume and never spawns
# reflected or shadow rays. The plot shows a perspective camera's primary rays (from
# `Camera.rays`) over the volume box seen from above, and where each stops at the first hit
# (`res.depth`).

# %%
persp = scene.replace(camera=toolkit.Camera.orbit(vol, azimuth=0, elevation=0, width=L.pick(64, 24),
                                                  height=L.pick(64, 24), fov=40))
hit = toolkit.render(persp, "raycast")
origins, dirs = persp.camera.rays(torch.float64)
row = persp.camera.height // 2
fig, ax = plt.subplots(figsize=(4.6, 4.2))
ax.add_patch(plt.Rectangle((-1, -1), 2, 2, fill=False, color="k", lw=1))
for c in range(0, persp.camera.width, max(1, persp.camera.width // 16)):
    o, d = origins[row, c], dirs[row, c]
    t = float(hit.depth[row, c])
    end = o + d * (t if np.isfinite(t) else 2 * float(torch.linalg.vector_norm(o)))
    ax.plot([o[0], end[0]], [o[2], end[2]], color="C0" if np.isfinite(t) else "0.7", lw=0.8)
    if np.isfinite(t):
        ax.plot(end[0], end[2], "o", color="C3", ms=3)
ax.set_xlabel("x")
ax.set_ylabel("z")
ax.set_aspect("equal")
ax.set_title("primary rays of the middle image row (top view);\nred: first hit, grey: miss", fontsize=8)
fig.tight_layout()
L.savefig(fig, "primary_rays")

# %%
L.done()
