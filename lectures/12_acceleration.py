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
# # 12 — Acceleration: coherence, early ray termination, min/max octree, distance field
#
# Slides covered:
# - **36** — *Gyorsító módszerek* (acceleration methods): SIMD, coherence (data, ray, frame),
#   hierarchical structures (pyramid, octree), empty-space skipping, potential fields, hybrid
#   methods (PARC, lecture 13), GPU. Here: vectorized tensor code over chunks of rays, and frame
#   coherence — view-independent structures are built once and cached on the volume.
# - **39** — *Early ray termination*: stop the front-to-back loop once the accumulated opacity
#   exceeds 0.999.
# - **40** — *Min/Max Octree*: store d_min and d_max at every level; find the largest block around
#   the sample that the iso-value t cannot cross (t < d_min or t > d_max) and step the ray to its
#   exit.
# - **41** — *Potenciálmező* (potential field): store in every cell the distance to the nearest
#   surface point and leap by it — no intersection is missed.
#
# Run: `python lectures/12_acceleration.py --out out/lectures/12_acceleration [--quick]`

# %%
import argparse

parser = argparse.ArgumentParser(description="Lecture 12: acceleration structures and the work they save")
parser.add_argument("--out", default="out/lectures/12_acceleration", help="folder for the figures")
parser.add_argument("--quick", action="store_true", help="tiny volumes and images (a few seconds)")
args, _ = parser.parse_known_args()

import numpy as np
from matplotlib.patches import Rectangle

import toolkit
import _lecture
from _lecture import plt
from toolkit import acceleration

L = _lecture.Lecture("12_acceleration", out=args.out, quick=args.quick)
SIZE = L.size(96, 24)
WIDTH = L.width(192, 48)

# %% [markdown]
# ## Frame coherence (slide 36)
#
# A shaded frame needs the gradient volume; it is built on the first frame (reported apart, in
# `stats.precompute_seconds`) and reused by every later frame, from any direction.

# %%
shaded = toolkit.scenes.load("marschner_lobb", size=L.size(64, 20), width=WIDTH, shading=toolkit.BlinnPhong())
lines = []
for i, az in enumerate((30, 30, 75)):
    res = toolkit.render(shaded.replace(camera=toolkit.Camera.orbit(shaded.volume, az, 20, width=WIDTH, height=WIDTH)),
                         "raycast")
    lines.append(f"frame {i + 1} (azimuth {az:3d}): {res.stats.seconds:.3f} s + precompute "
                 f"{res.stats.precompute_seconds:.3f} s, {res.stats.samples / max(res.stats.seconds, 1e-9) / 1e6:.1f} "
                 f"M samples/s, stages {res.stats.stages}")
L.note("\n".join(lines), "frame_coherence")

# %% [markdown]
# ## Early ray termination (slide 39)
#
# A dense, shaded scene: most rays become opaque soon after entering. `early_termination=0.999`
# stops them there; the counters give the work saved, the error map what it costs (at most the
# remaining 0.1 % of transmittance).

# %%
dense = toolkit.scenes.load("marschner_lobb", size=L.size(64, 20), width=WIDTH, shading=toolkit.BlinnPhong())
dense = dense.replace(transfer=toolkit.TransferFunction1D.from_colormap("copper", [(0.0, 0.0), (0.3, 0.0),
                                                                                  (0.5, 0.5), (1.0, 0.9)]))
thresholds = [None, 0.999, 0.99, 0.95, 0.8]
runs = [toolkit.render(dense, "raycast", early_termination=th) for th in thresholds]
full = runs[0]
fig, axes = plt.subplots(1, 4, figsize=(13, 3.6), gridspec_kw={"width_ratios": [1, 1, 1.15, 1.3]})
_lecture.show(axes[0], full.image, f"no termination\n{full.stats.samples} samples, {full.stats.seconds:.2f} s")
r999 = runs[1]
_lecture.show(axes[1], r999.image, f"early_termination=0.999\n{r999.stats.samples} samples, "
                                   f"{r999.stats.seconds:.2f} s")
err = toolkit.metrics.error_map(r999.image, full.image)
im = axes[2].imshow(err.numpy(), cmap="magma", interpolation="nearest")
axes[2].set_title(f"|difference| (max {float(err.max()):.1e})", fontsize=8)
axes[2].axis("off")
fig.colorbar(im, ax=axes[2], fraction=0.046)
labels = ["none" if th is None else str(th) for th in thresholds]
axes[3].bar(labels, [r.stats.samples / full.stats.samples for r in runs], color="C0")
for k, r in enumerate(runs):
    axes[3].text(k, r.stats.samples / full.stats.samples + 0.02, f"{r.stats.counters['rays_terminated_early']}\nrays",
                 ha="center", fontsize=6)
axes[3].set_ylim(0, 1.2)
axes[3].set_xlabel("early_termination threshold", fontsize=8)
axes[3].set_ylabel("fraction of the samples", fontsize=8)
axes[3].tick_params(labelsize=7)
axes[3].set_title("work saved (labels: rays terminated)", fontsize=8)
_lecture.layout(fig, "early ray termination at accumulated opacity > threshold (slide 39)")
L.savefig(fig, "early_termination")
L.note("\n".join(f"threshold {lab:6s}: samples {r.stats.samples:8d}, terminated rays "
                 f"{r.stats.counters['rays_terminated_early']:6d}, {r.stats.seconds:.3f} s, max |diff| "
                 f"{toolkit.metrics.max_abs_diff(r.image, full.image):.2e}"
                 for lab, r in zip(labels, runs)), "early_termination")

# %% [markdown]
# ## The min/max octree over a slice (slide 40)
#
# `toolkit.acceleration.occupancy` marks, on every level of the min/max block pyramid, the blocks
# that can contribute: for first hit with iso-value t, those whose maximum reaches t. Drawn over a
# slice of a sparse volume (four small blobs): each point of empty space lies in its coarsest empty
# block (outlined, colour by level); the ray leaps to that block's exit. Grey cells are occupied.

# %%
BLOCK = L.pick(4, 2)
ISO = 0.5
sparse = toolkit.scenes.load("small_blobs", size=SIZE, width=WIDTH, compositing=toolkit.FirstHit(ISO),
                             shading=toolkit.BlinnPhong())
vol = sparse.volume
occ = acceleration.occupancy(vol, sparse.transfer, sparse.compositing, BLOCK)
pyr = acceleration.pyramid(vol, BLOCK)
blob_z = int(round((-0.3 + 1) / 2 * (SIZE - 1)))        # a slice through the first blob (z = -0.3)
W, H = vol.dims[0], vol.dims[1]

def draw_octree(ax, levels, iz):
    """Outline the coarsest empty block around every point of slice ``iz`` (display only)."""
    top = len(levels) - 1
    colours = plt.cm.viridis(np.linspace(0.15, 0.95, len(levels)))
    for lev in range(top, -1, -1):
        s = BLOCK * 2 ** lev
        occ_l = levels[lev]
        bz = min(iz // s, occ_l.shape[0] - 1)
        for by in range(occ_l.shape[1]):
            for bx in range(occ_l.shape[2]):
                if bool(occ_l[bz, by, bx]):
                    continue
                parent_empty = lev < top and not bool(levels[lev + 1][min(bz // 2, levels[lev + 1].shape[0] - 1),
                                                                      by // 2, bx // 2])
                if parent_empty:
                    continue                      # a coarser empty block already covers it
                x0, y0 = bx * s, by * s
                ax.add_patch(Rectangle((x0, y0), min(s, W - 1 - x0), min(s, H - 1 - y0), fill=False,
                                       edgecolor=colours[lev], lw=0.6 + 0.5 * lev))
    bz = min(iz // BLOCK, levels[0].shape[0] - 1)
    for by in range(levels[0].shape[1]):
        for bx in range(levels[0].shape[2]):
            if bool(levels[0][bz, by, bx]):
                ax.add_patch(Rectangle((bx * BLOCK, by * BLOCK), BLOCK, BLOCK, color="0.6", alpha=0.5))
    return colours


fig, axes = plt.subplots(1, 3, figsize=(12, 4.0))
ax = axes[0]
ax.imshow(vol.data[blob_z].numpy(), cmap="gray", origin="lower", extent=(-0.5, W - 0.5, -0.5, H - 0.5))
ax.contour(vol.data[blob_z].numpy(), levels=[ISO], colors="r", linewidths=1, origin="lower")
colours = draw_octree(ax, occ, blob_z)
for lev, c in enumerate(colours):
    ax.plot([], [], color=c, lw=1 + 0.5 * lev, label=f"empty, level {lev} ({BLOCK * 2 ** lev} cells)")
ax.legend(fontsize=6, loc="upper center", bbox_to_anchor=(0.5, -0.06), ncol=2, frameon=False)
ax.set_title(f"slice z = {blob_z}: min/max octree for iso-value {ISO} (red)", fontsize=8)
ax.set_xlim(-0.5, W - 0.5)
ax.set_ylim(-0.5, H - 0.5)

# %% [markdown]
# ## The distance field over the same slice (slide 41)
#
# `toolkit.acceleration.distance_field` stores in every cell a lower bound on the distance (world
# units) to the nearest cell that can contribute; a ray can leap that far without missing a hit.

# %%
dist = acceleration.distance_field(vol, sparse.transfer, sparse.compositing)
dz = min(blob_z, dist.shape[0] - 1)
dslice = dist[dz].numpy()
im = axes[1].imshow(dslice, cmap="magma_r", origin="lower", interpolation="nearest")
axes[1].contour(dslice, levels=8, colors="w", linewidths=0.5, origin="lower")
axes[1].contour(vol.data[blob_z].numpy(), levels=[ISO], colors="c", linewidths=1, origin="lower")
axes[1].set_title("distance field (world units) to the nearest\ncontributing cell; cyan: the iso-line", fontsize=8)
fig.colorbar(im, ax=axes[1], fraction=0.046)

# %% [markdown]
# ## The work each structure saves (slides 39–41)
#
# The same first-hit frame with brute force, the octree, the distance field; counters from
# `res.stats.counters` (`samples_skipped`, `leaps`) and the samples actually taken. The images are
# identical: leaps land on the same sample lattice. (The structures were built for the drawings
# above and are cached on the volume, so these frames report no build time.)

# %%
modes = [("brute force", {}), ("octree", {"skipping": "octree", "block": BLOCK}),
         ("distance field", {"skipping": "distance"})]
results = [(name, toolkit.render(sparse, "raycast", **opts)) for name, opts in modes]
base = results[0][1]
axes[2].bar([n for n, _ in results], [r.stats.samples for _, r in results], color=["C0", "C1", "C2"])
for k, (name, r) in enumerate(results):
    axes[2].text(k, r.stats.samples * 1.15, f"{r.stats.seconds:.2f} s\nleaps {r.stats.counters.get('leaps', 0)}",
                 ha="center", fontsize=7)
axes[2].set_yscale("log")
axes[2].set_ylabel("samples taken (log scale)")
axes[2].set_title("first hit on the sparse volume: samples taken", fontsize=8)
axes[2].set_ylim(min(r.stats.samples for _, r in results) / 3, base.stats.samples * 4)
_lecture.layout(fig, "empty-space skipping: min/max octree and distance field (slides 40–41)")
L.savefig(fig, "octree_and_distance_field")
L.note("\n".join(f"{name:15s} samples {r.stats.samples:8d}  skipped {r.stats.counters.get('samples_skipped', 0):8d}  "
                 f"leaps {r.stats.counters.get('leaps', 0):6d}  {r.stats.seconds:.3f} s (+{r.stats.precompute_seconds:.3f} s "
                 f"build)  max |diff| {toolkit.metrics.max_abs_diff(r.image, base.image):.1e}"
                 for name, r in results), "skipping")
L.save_grid([r.image for _, r in results], "skipping_images", titles=[n for n, _ in results], columns=3)

# %%
L.done()
