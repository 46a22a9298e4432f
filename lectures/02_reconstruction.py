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
# # 02 — Reconstruction, normals, ray traversal and the step size
#
# Slides covered:
# - **3** — *Képsorrendi megközelítés - térfogati sugárkövetés* (image order: volume ray casting):
#   there are no analytic objects, only samples of an implicit function; the continuous function
#   must be reconstructed, and the normals for shading must be estimated.
# - **18–20** — *2. lépés: Sugarak bejárása* / *Sugarak bejárása, interpoláció* /
#   *Interpoláció - Újramintavételezés* (ray traversal, interpolation, resampling): voxel- vs
#   cell-based traversal, trilinear vs bilinear (cell-face) interpolation, the trilinear cascade
#   (4 lerps along x, 2 along y, 1 along z), and unit vs varying step size, which needs opacity
#   correction.
#
# Run: `python lectures/02_reconstruction.py --out out/lectures/02_reconstruction [--quick]`

# %%
import argparse

parser = argparse.ArgumentParser(description="Lecture 02: reconstruction, normals, traversal, step size")
parser.add_argument("--out", default="out/lectures/02_reconstruction", help="folder for the figures")
parser.add_argument("--quick", action="store_true", help="tiny volumes and images (a few seconds)")
args, _ = parser.parse_known_args()

import torch

import toolkit
import _lecture
from _lecture import plt

L = _lecture.Lecture("02_reconstruction", out=args.out, quick=args.quick)
rec = toolkit.reconstruction
FILTERS = rec.FILTERS  # nearest, trilinear, cubic_bspline, catmull_rom and the prefiltered B-splines

# %% [markdown]
# ## Reconstructing the continuous field from samples (slide 3)
#
# A coarse sampling (`COARSE`³) of the Marschner–Lobb function is reconstructed with each of the
# toolkit's filters along a line and on a slice, and compared with the analytic function the
# samples came from. Nearest neighbour gives steps, trilinear a polyline, the cubic B-spline a
# smooth but blurred curve (it approximates), Catmull–Rom a smooth curve through the samples
# (it interpolates). The prefiltered B-splines run the same cubic B-spline over *coefficients*
# instead of the samples: `cubic_bspline_interp` (exact recursive prefilter: through the samples)
# and `cubic_bspline_quasi` (3-tap prefilter: not through them, but exact for cubic polynomials);
# `quintic_bspline_interp` interpolates with the degree-5 spline (6 taps per axis).

# %%
COARSE = L.pick(17, 12)
ml = toolkit.scenes.load("marschner_lobb", size=COARSE, width=16)
vol = ml.volume
n_line = L.pick(400, 120)
x = torch.linspace(-1, 1, n_line, dtype=torch.float64)
line = torch.stack([x, torch.full_like(x, 0.1), torch.full_like(x, -0.2)], -1)
exact = vol.field(line)

fig, ax = plt.subplots(figsize=(7.5, 3.2))
ax.plot(x, exact, "k", lw=2, label="analytic f")
for f in FILTERS:
    ax.plot(x, rec.sample(vol, line.to(torch.float32), filter=f), lw=1, label=f)
grid_x = torch.tensor([vol.index_to_world(torch.tensor([float(i), 0.0, 0.0]))[0].item() for i in range(COARSE)])
ax.plot(grid_x, rec.sample(vol, torch.stack([grid_x, torch.full_like(grid_x, 0.1), torch.full_like(grid_x, -0.2)],
                                            -1).to(torch.float32), filter="trilinear"), "o", color="0.3", ms=3,
        label="(trilinear at grid x)")
ax.set_xlabel("x (world)")
ax.set_ylabel("f")
ax.set_title(f"one line through a {COARSE}³ sampling: the filters' reconstructions", fontsize=9)
ax.legend(fontsize=7, ncol=3)
fig.tight_layout()
L.savefig(fig, "filters_on_a_line")

n = L.pick(160, 40)
u = torch.linspace(-1, 1, n, dtype=torch.float64)
vv, uu = torch.meshgrid(-u, u, indexing="ij")
plane = torch.stack([uu, torch.zeros_like(uu), vv], -1)          # the y = 0 plane
panels = [(vol.field(plane).numpy(), "analytic")]
for f in FILTERS:
    panels.append((rec.sample(vol, plane.to(torch.float32), filter=f).numpy(), f))
fig, axes = plt.subplots(1, len(panels), figsize=(2.3 * len(panels), 2.7))
for ax, (img, title) in zip(axes, panels):
    ax.imshow(img, cmap="magma", vmin=0, vmax=1, interpolation="nearest")
    ax.set_title(title, fontsize=7)
    ax.axis("off")
_lecture.layout(fig, f"the slice y = 0 reconstructed from {COARSE}³ samples")
L.savefig(fig, "filters_on_a_slice")

# %% [markdown]
# ## What each filter passes and what it lets alias: frequency response and Marschner–Lobb
#
# A separable filter is a 1-D kernel `k(x)` per axis; reconstruction multiplies the sampled
# signal's spectrum (the baseband repeated at every integer frequency) by `|H(f)|`, the Fourier
# transform of `k`. The ideal filter passes `|f| < 0.5` cycles/sample unchanged and nothing
# beyond: a drop inside the pass band is *blur*, anything left above 0.5 is *post-aliasing*
# (the spectral copies leaking through: staircases, ringing).
#
# The impulse response of each scheme is measured with the toolkit itself: a volume holding a
# single 1 is reconstructed along a line through it (`toolkit.reconstruction.sample`, which runs
# the prefilter for the prefiltered filters), so the interpolating B-spline's curve is the
# *cardinal* cubic spline (`β3` over the recursive prefilter: `B3 / sampled-B3` in frequency)
# and the quasi-interpolant's is `β3 * [-1/6, 4/3, -1/6]` (the quintic: `B5 / sampled-B5`).
# `|H(f)|` is its cosine transform over
# 0..3 cycles/sample. Beside it: the Marschner–Lobb slice `z = 0` (a 41³ sampling: its rings sit
# at up to 0.3 cycles/sample, near the pass band's edge) reconstructed with that filter, and the
# error against the analytic field (the slice is the reconstruction alone, free of classification
# and compositing); the next figure renders the same volume with each filter through the ray caster.

# %%
N_IMP, HALF, PER = 65, 12, L.pick(64, 16)   # impulse in the middle of 65 samples, window ±12, 64 points/sample
impulse = torch.zeros(1, 1, N_IMP, dtype=torch.float64)
impulse[0, 0, N_IMP // 2] = 1.0
ivol = toolkit.Volume(impulse)
xs = (torch.arange(2 * HALF * PER, dtype=torch.float64) + 0.5) / PER - HALF  # midpoints: no ties at ±0.5
line_pts = torch.stack([xs + N_IMP // 2, torch.zeros_like(xs), torch.zeros_like(xs)], -1)
freqs = torch.linspace(0, 3, L.pick(601, 151), dtype=torch.float64)
dx = 1.0 / PER
response = {}
for f in FILTERS:
    k = rec.sample(ivol, line_pts, filter=f)
    response[f] = (k[None] * torch.cos(2 * torch.pi * freqs[:, None] * xs[None])).sum(-1).abs() * dx

ML_SIZE = L.size(41, 16)
ml41 = toolkit.scenes.load("marschner_lobb", size=ML_SIZE, width=16).volume
n_px = L.pick(200, 48)
u = torch.linspace(-1, 1, n_px, dtype=torch.float64)
vv, uu = torch.meshgrid(-u, u, indexing="ij")
plane = torch.stack([uu, vv, torch.zeros_like(uu)], -1)   # z = 0: the ripples are rings around the z axis
truth = ml41.field(plane)
in_band = freqs <= 0.5
lines = [f"filter                 |H(0.25)|  |H(0.5)|  max|H| beyond 0.5  energy beyond 0.5  "
         f"slice error ({ML_SIZE}³ ML): RMS   max",
         "(energy beyond 0.5: the share of ∫|H|² over 0..3 cycles/sample that lies above 0.5)"]
fig, axes = plt.subplots(3, len(FILTERS), figsize=(2.5 * len(FILTERS), 7.4))
for c, f in enumerate(FILTERS):
    ax = axes[0, c]
    for g in FILTERS:
        if g != f:
            ax.plot(freqs, response[g], color="0.8", lw=0.7)
    ax.plot([0, 0.5, 0.5, 3], [1, 1, 0, 0], "k--", lw=0.8)
    ax.plot(freqs, response[f], color="C3", lw=1.5)
    ax.axvspan(0, 0.5, color="C0", alpha=0.08)
    ax.set_ylim(0, 1.15)
    ax.set_xlabel("cycles / sample", fontsize=7)
    ax.set_title(f, fontsize=8)
    ax.tick_params(labelsize=6)
    img = rec.sample(ml41, plane.to(torch.float32), filter=f).to(torch.float64)
    err = (img - truth).abs()
    _lecture.show(axes[1, c], img.numpy(), "Marschner–Lobb, z = 0", cmap="magma", vmin=0, vmax=1)
    axes[2, c].imshow(err.numpy(), cmap="inferno", vmin=0, vmax=0.1, interpolation="nearest")
    rms = float(err.pow(2).mean().sqrt())
    axes[2, c].set_title(f"|error|: RMS {rms:.3f}, max {float(err.max()):.2f}", fontsize=7)
    axes[2, c].axis("off")
    h = response[f]
    alias = float((h[~in_band] ** 2).sum() / (h ** 2).sum())
    h_at = lambda q: float(h[(freqs - q).abs().argmin()])  # noqa: E731
    lines.append(f"{f:22s} {h_at(0.25):9.3f} {h_at(0.5):9.3f} {float(h[~in_band].max()):17.3f} "
                 f"{alias:18.3f}  {rms:27.4f} {float(err.max()):5.3f}")
axes[0, 0].set_ylabel("|H(f)|  (dashed: ideal)", fontsize=7)
_lecture.layout(fig, "frequency response (pass band shaded); the Marschner–Lobb slice z = 0 from "
                f"{ML_SIZE}³ samples; its |error| (black 0, white ≥ 0.1)")
L.savefig(fig, "filters_frequency_response")
L.note("\n".join(lines), "filters_frequency_response")

# %% [markdown]
# ### The same filters in the ray caster
#
# The shaded Marschner–Lobb scene (its narrow opacity peak at 0.5 makes the rings a stack of thin
# shells), ray cast from the `ML_SIZE`³ samples with each filter (`toolkit.render(...,
# method="raycast", filter=f)`; the smooth filters shade with their own gradient,
# `gradient="filter"`), against the float64 reference over the analytic field, with the error map
# and SSIM. The prefiltered filters sample their cached coefficients; the blurring plain B-spline
# loses the rings' contrast that the interpolating ones keep.

# %%
ml_scene = toolkit.scenes.load("marschner_lobb", size=ML_SIZE, width=L.width(128, 40))
ml_truth = toolkit.render(ml_scene, method="reference", step=L.pick(0.1, 0.25))   # a fixed step: bounded work
STEP_ML = L.pick(0.25, 0.5)
fig, axes = plt.subplots(2, len(FILTERS) + 1, figsize=(2.3 * (len(FILTERS) + 1), 5.0))
_lecture.show(axes[0, 0], ml_truth.image, "reference\n(analytic field)")
axes[1, 0].axis("off")
render_lines = [f"ray caster, {ML_SIZE}³ -> {ml_scene.camera.width}², step {STEP_ML}: SSIM against the analytic "
                "reference, frame seconds (precompute apart)"]
for c, f in enumerate(FILTERS, start=1):
    est = "filter" if f in rec.CUBIC else "central"
    res = toolkit.render(ml_scene, method="raycast", filter=f, step=STEP_ML, gradient=est)
    score = toolkit.metrics.ssim(res.image, ml_truth.image)
    _lecture.show(axes[0, c], res.image, f"{f}\nSSIM {score:.3f}")
    err = (res.image - ml_truth.image).abs().amax(-1)
    axes[1, c].imshow(err.numpy(), cmap="inferno", vmin=0, vmax=0.2, interpolation="nearest")
    axes[1, c].set_title(f"|error| (max {float(err.max()):.2f})", fontsize=7)
    axes[1, c].axis("off")
    render_lines.append(f"  {f:22s} gradient={est:8s} SSIM {score:.4f}  {res.stats.seconds:.2f} s "
                        f"(+{res.stats.precompute_seconds:.2f} s precompute)")
_lecture.layout(fig, f"Marschner–Lobb {ML_SIZE}³ ray cast with each filter; |error| against the analytic "
                "reference (black 0, white ≥ 0.2)")
L.savefig(fig, "filters_rendered")
L.note("\n".join(render_lines), "filters_rendered")

# %% [markdown]
# ## Estimated normals (slide 3)
#
# The exact normals are lost with the sampling; shading uses the gradient estimated from the
# samples: `gradient="central"` interpolates central differences of the grid, `gradient="filter"`
# differentiates the reconstruction filter. At the first-hit points of the iso-surface the
# estimates are compared with the analytic gradient (by autograd of the analytic field); rays that
# stop on the box face where they enter (the field is already above the iso-value there) are left
# out of the error maps.

# %%
SIZE = L.size(41, 16)
WIDTH = L.width(192, 40)
scene = toolkit.scenes.load("marschner_lobb", size=SIZE, width=WIDTH, compositing=toolkit.FirstHit(0.5),
                            shading=toolkit.BlinnPhong())
vol = scene.volume
hit = toolkit.render(scene, "raycast")
origins, dirs = scene.camera.rays(torch.float64)
t_box, _ = toolkit.camera.ray_box(origins, dirs, *vol.bounds)
# leave out rays that "hit" where they enter the box (the field is above the iso-value on the face)
ok = torch.isfinite(hit.depth) & (hit.depth.to(torch.float64) > t_box + vol.min_spacing)
points = origins[ok] + dirs[ok] * hit.depth[ok].to(torch.float64)[:, None]
p = points.clone().requires_grad_(True)
vol.field(p).sum().backward()
true_n = torch.nn.functional.normalize(p.grad, dim=-1)

renders, titles, errors = [], [], []
for filt, est in (("trilinear", "central"), ("cubic_bspline", "filter")):
    g = rec.gradient(vol, points.to(torch.float32), filter=filt, estimator=est).to(torch.float64)
    cos = (torch.nn.functional.normalize(g, dim=-1) * true_n).sum(-1).abs().clamp(max=1)
    err = torch.full(ok.shape, float("nan"), dtype=torch.float64)
    err[ok] = torch.rad2deg(torch.acos(cos))
    errors.append((err.numpy(), f"{filt} / {est}: mean {float(err[ok].mean()):.1f}°"))
    res = toolkit.render(scene, "raycast", filter=filt, gradient=est)
    renders.append(res.image)
    titles.append(f"shaded with filter={filt}, gradient={est}")

# every filter's own derivative at the same hit points (the prefiltered B-splines differentiate
# the spline over their coefficients: the same kernels, other weights)
normal_lines = ["mean / 95th-percentile normal error (degrees) at the first-hit points, by gradient estimator:"]
for filt in FILTERS[1:]:
    for est in ("central", "filter"):
        g = rec.gradient(vol, points.to(torch.float32), filter=filt, estimator=est).to(torch.float64)
        cos = (torch.nn.functional.normalize(g, dim=-1) * true_n).sum(-1).abs().clamp(max=1)
        ang = torch.rad2deg(torch.acos(cos))
        normal_lines.append(f"  {filt:22s} {est:8s} {float(ang.mean()):6.2f}  {float(ang.quantile(0.95)):6.2f}")
L.note("\n".join(normal_lines), "normal_estimation")

fig, axes = plt.subplots(1, 4, figsize=(11, 3))
for i in range(2):
    _lecture.show(axes[i], renders[i], titles[i])
    im = axes[2 + i].imshow(errors[i][0], cmap="viridis", vmin=0, vmax=20, interpolation="nearest")
    axes[2 + i].set_title("normal error (deg)\n" + errors[i][1], fontsize=8)
    axes[2 + i].axis("off")
fig.colorbar(im, ax=axes[3], fraction=0.046)
fig.tight_layout()
L.savefig(fig, "normal_estimation")

# %% [markdown]
# ## The trilinear cascade: 4 + 2 + 1 interpolations (slide 19)
#
# Inside one cell, trilinear interpolation is linear along each axis in turn: four new samples on
# the x edges, two along y between them, one along z. Each intermediate value is itself a
# reconstructed value of the field (trilinear restricted to an edge or face is linear or
# bilinear), so the toolkit's `sample_index` at the intermediate points gives the cascade's numbers.

# %%
cell = torch.tensor([[[0.0, 1.0], [0.5, 0.2]], [[0.9, 0.1], [0.3, 0.7]]], dtype=torch.float64)  # [z, y, x]
px, py, pz = 0.3, 0.6, 0.8
q = lambda *xyz: float(rec.sample_index(cell, torch.tensor([xyz], dtype=torch.float64), filter="trilinear")[0])  # noqa: E731
lines = [f"corner values f[z][y][x] = {cell.tolist()}", f"point (x, y, z) = ({px}, {py}, {pz})",
         "step 1, four samples along x:"]
for yy in (0, 1):
    for zz in (0, 1):
        lines.append(f"  f({px}, {yy}, {zz}) = {q(px, yy, zz):.4f}")
lines.append("step 2, two samples along y:")
for zz in (0, 1):
    lines.append(f"  f({px}, {py}, {zz}) = {q(px, py, zz):.4f}")
lines.append(f"step 3, one sample along z:\n  f({px}, {py}, {pz}) = {q(px, py, pz):.4f}")
L.note("\n".join(lines), "trilinear_cascade")

# %% [markdown]
# ## Trilinear (inside the cell) vs bilinear (on the cell faces) (slide 19)
#
# A cell-based ray caster interpolates trilinearly anywhere inside the cells. Shear-warp
# (Lacroute & Levoy) samples only where rays cross the slices, i.e. on cell faces, with bilinear
# interpolation in the slice (`slice_oversampling=1`); inserting interpolated slices
# (`slice_oversampling=4`) brings it back to trilinear sampling.

# %%
scene_a = toolkit.scenes.load("marschner_lobb", size=SIZE, width=WIDTH)
ref = toolkit.render(scene_a, "raycast", step=0.25)
variants = [("raycast, trilinear, step 0.25", ref.image)]
for m in (1, 4):
    res = toolkit.render(scene_a, "shearwarp", slice_oversampling=m)
    variants.append((f"shear-warp, bilinear on slices\nslice_oversampling={m}: "
                     f"PSNR {toolkit.metrics.psnr(res.image, ref.image):.1f} dB", res.image))
fig, _ = _lecture.image_row([v[1] for v in variants], [v[0] for v in variants], size=3.0,
                            suptitle="cell-based trilinear vs bilinear on the cell faces")
L.savefig(fig, "trilinear_vs_bilinear")

# %% [markdown]
# ## Unit vs varying step: opacity correction (slide 19)
#
# A transfer function gives opacity per unit distance Δ0 (`opacity_unit_distance`, by default the
# voxel spacing). A step of Δ must use α' = 1 − (1 − α)^(Δ/Δ0). *Without* correction — simulated by
# setting `opacity_unit_distance` equal to each step, so every sample keeps the TF's α whatever the
# step — halving the step doubles the number of samples of the same opacity and the image gets
# denser; with correction the image stays put.

# %%
blob = toolkit.scenes.load("gaussian_blob", size=L.size(64, 16), width=L.width(128, 32))
steps = L.pick([0.25, 0.5, 1.0, 2.0, 4.0], [0.5, 1.0, 2.0])
h = blob.volume.min_spacing
base_tf = blob.transfer
rows = {"corrected": [], "not corrected": []}
for s in steps:
    rows["corrected"].append(toolkit.render(blob, "raycast", step=s))
    uncorrected = toolkit.TransferFunction1D(base_tf.points.tolist(), opacity_unit_distance=s * h)
    rows["not corrected"].append(toolkit.render(blob.replace(transfer=uncorrected), "raycast", step=s))

fig, axes = plt.subplots(2, len(steps) + 1, figsize=(2.3 * (len(steps) + 1), 4.8))
for r, (label, results) in enumerate(rows.items()):
    for c, (s, res) in enumerate(zip(steps, results)):
        _lecture.show(axes[r, c], res.image, f"{label}\nstep {s}")
    axes[r, -1].axis("off")
ax = fig.add_subplot(1, len(steps) + 1, len(steps) + 1)
for label, results in rows.items():
    ax.plot(steps, [float(res.alpha.mean()) for res in results], "o-", label=label)
ax.set_xscale("log", base=2)
ax.set_xlabel("step (voxels)")
ax.set_ylabel("mean opacity")
ax.legend(fontsize=7)
ax.set_title("brightness drift", fontsize=8)
fig.tight_layout()
L.savefig(fig, "opacity_correction")
for label, results in rows.items():
    L.note(f"{label:14s} " + "  ".join(f"step {s}: mean alpha {float(r.alpha.mean()):.4f}"
                                      for s, r in zip(steps, results)), "opacity_correction")

# %%
L.done()
