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
# # 05 — The volume rendering integral and its recursive evaluation
#
# Slides covered:
# - **14** — *Térfogat-vizualizációs integrál* (the volume rendering integral):
#   I = ∫ I(t) e^(−∫₀ᵗ μ(s) ds) dt and its discrete approximation
#   I ≈ Σᵢ c(tᵢ) α(tᵢ) Π_{j<i} (1 − α(tⱼ)).
# - **15** — *Rekurzív kiértékelés* (recursive evaluation): back to front
#   C_out = c·α + C_in·(1 − α); front to back with an accumulated-opacity buffer, which allows
#   stopping early (early ray termination, see lecture 12).
# - **21–22** — *3. lépés: kompozitálás* / *Összehasonlítás* (compositing, comparison): the B2F
#   and F2B formulas, and their equality worked out for two voxels.
#
# Run: `python lectures/05_volume_rendering_integral.py --out out/lectures/05_volume_rendering_integral [--quick]`

# %%
import argparse

parser = argparse.ArgumentParser(description="Lecture 05: the volume rendering integral, B2F and F2B")
parser.add_argument("--out", default="out/lectures/05_volume_rendering_integral", help="folder for the figures")
parser.add_argument("--quick", action="store_true", help="tiny volumes and images (a few seconds)")
args, _ = parser.parse_known_args()

import numpy as np
import torch

import toolkit
import _lecture
from _lecture import plt
from toolkit.compositing import on_background
from toolkit.transfer import log_transmittance

L = _lecture.Lecture("05_volume_rendering_integral", out=args.out, quick=args.quick)

# %% [markdown]
# ## The two-voxel example in numbers (slides 21–22)
#
# Slide 21: a red voxel with α = 30 % in front of a white background gives 70 % white + 30 % red.
# Slide 22: two voxels, voxel 0 at the back (next to the background In₀) and voxel 1 in front.
# Back to front visits voxel 0 first, front to back visits voxel 1 first; the toolkit's `Alpha`
# operator does both (`accumulate_back_to_front`, `accumulate`), one sample at a time here, and
# `on_background` adds the background with the remaining transmittance. The results agree.

# %%
def sample(colour, alpha):
    """One sample as the alpha operator takes it: rgb (3, rays=1, samples=1), log_t (1, 1)."""
    rgb = torch.tensor(colour, dtype=torch.float64).reshape(3, 1, 1)
    return {"rgb": rgb, "log_t": log_transmittance(torch.tensor([[alpha]], dtype=torch.float64))}


def fmt(v):
    return "(" + ", ".join(f"{float(x):.3f}" for x in torch.as_tensor(v).reshape(-1)) + ")"


op = toolkit.Alpha()
red, white = (1.0, 0.0, 0.0), (1.0, 1.0, 1.0)
st = op.start(1, torch.float64, None)
op.accumulate(st, **sample(red, 0.3))
c, a = op.finish(st)
lines = ["slide 21: red voxel, alpha 0.30, in front of white",
         f"  C = {fmt(c)}, A = {float(a[0]):.3f}; over white: {fmt(on_background(c, a, white))}"
         "  (= 0.7 * white + 0.3 * red)"]

In0 = (0.2, 0.4, 1.0)                    # background (blue)
C0, a0 = (1.0, 0.8, 0.0), 0.5            # voxel 0, at the back (yellow)
C1, a1 = (0.8, 0.0, 0.2), 0.4            # voxel 1, in front (crimson)
lines += ["", "slide 22: In0 = " + fmt(In0) + f", voxel 0 = {fmt(C0)} alpha {a0}, voxel 1 = {fmt(C1)} alpha {a1}",
          "back to front (start at the background, voxel 0, then voxel 1):"]
b2f = op.start(1, torch.float64, None)
steps_b2f = [("background In0", on_background(*op.finish(b2f), In0))]
for name, (col, al) in (("voxel 0", (C0, a0)), ("voxel 1", (C1, a1))):
    op.accumulate_back_to_front(b2f, **sample(col, al))
    steps_b2f.append((f"after {name}", on_background(*op.finish(b2f), In0)))
for name, v in steps_b2f:
    lines.append(f"  {name:16s} Out = {fmt(v)}")
lines.append("front to back (C_acc = 0, alpha_acc = 0; voxel 1, then voxel 0, then the background):")
f2b = op.start(1, torch.float64, None)
steps_f2b = []
for name, (col, al) in (("voxel 1", (C1, a1)), ("voxel 0", (C0, a0))):
    op.accumulate(f2b, **sample(col, al))
    c, a = (x.clone() for x in op.finish(f2b))      # the operator updates its state in place
    steps_f2b.append((name, c, a))
    lines.append(f"  after {name:9s} C_acc = {fmt(c)}, alpha_acc = {float(a[0]):.3f}")
final_f2b = on_background(c, a, In0)
lines.append(f"  + background    C = {fmt(final_f2b)}")
expected = [C1[k] * a1 + (1 - a1) * C0[k] * a0 + (1 - a1) * (1 - a0) * In0[k] for k in range(3)]
lines.append(f"closed form C1a1 + (1-a1)C0a0 + (1-a1)(1-a0)In0 = {fmt(expected)}")
lines.append(f"|B2F - F2B| = {float((steps_b2f[-1][1] - final_f2b).abs().max()):.2e}")
L.note("\n".join(lines), "two_voxels")

# %%
fig, axes = plt.subplots(2, 1, figsize=(8, 3.2))
for ax, title, swatches in (
        (axes[0], "back to front", [("In0", In0), ("voxel 0", C0), ("after voxel 0", steps_b2f[1][1]),
                                     ("voxel 1", C1), ("after voxel 1", steps_b2f[2][1])]),
        (axes[1], "front to back", [("voxel 1", C1), ("C_acc after 1\n(premultiplied)", steps_f2b[0][1]), ("voxel 0", C0),
                                     ("C_acc after 0\n(premultiplied)", steps_f2b[1][1]), ("+ In0", final_f2b)])):
    for i, (label, colour) in enumerate(swatches):
        ax.add_patch(plt.Rectangle((i * 1.2, 0), 1, 1, color=np.clip(np.asarray(torch.as_tensor(colour)
                                                                                .reshape(-1)), 0, 1)))
        ax.text(i * 1.2 + 0.5, -0.25, label, ha="center", va="top", fontsize=7)
    ax.set_xlim(-0.1, 6)
    ax.set_ylim(-0.7, 1.05)
    ax.axis("off")
    ax.set_title(title, fontsize=8, loc="left")
_lecture.layout(fig, "two voxels over a blue background: both orders give the same colour (slides 21–22)")
L.savefig(fig, "two_voxel_example")

# %% [markdown]
# ## Both orders on a whole image (slide 15)
#
# `order="back_to_front"` and `order="front_to_back"` give the same image up to rounding; only front
# to back can stop early (it knows the accumulated opacity).

# %%
SIZE = L.size(64, 16)
WIDTH = L.width(160, 32)
scene = toolkit.scenes.load("marschner_lobb", size=SIZE, width=WIDTH)
f2b_img = toolkit.render(scene, "raycast", order="front_to_back")
b2f_img = toolkit.render(scene, "raycast", order="back_to_front")
diff = toolkit.metrics.error_map(f2b_img.image, b2f_img.image)
fig, axes = plt.subplots(1, 3, figsize=(8.4, 3))
_lecture.show(axes[0], f2b_img.image, f"front to back ({f2b_img.stats.seconds:.2f} s)")
_lecture.show(axes[1], b2f_img.image, f"back to front ({b2f_img.stats.seconds:.2f} s)")
im = axes[2].imshow(diff.numpy(), cmap="magma", interpolation="nearest")
axes[2].set_title(f"|difference|, max {float(diff.max()):.1e}", fontsize=8)
axes[2].axis("off")
fig.colorbar(im, ax=axes[2], fraction=0.046)
fig.tight_layout()
L.savefig(fig, "b2f_equals_f2b")

# %% [markdown]
# ## The discrete sum converges to the integral (slide 14)
#
# For a homogeneous slab the integral has a closed form (Beer–Lambert): the opacity after a path of
# length ℓ is 1 − (1 − α)^(ℓ/Δ0). A constant volume rendered by the ray caster matches it at every
# step size (the toolkit corrects every sample's opacity for its length). For a varying field the
# Riemann sum converges as the step shrinks: PSNR against the float64 reference rises.

# %%
n = 16
slab = toolkit.Volume(torch.ones(n, 8, 8), spacing=(1.0, 1.0, 1.0))
alpha_tf = 0.05
tf_slab = toolkit.TransferFunction1D([(0.0, 1, 1, 1, alpha_tf), (2.0, 1, 1, 1, alpha_tf)])
cam = toolkit.Camera.look_at((3.5, 3.5, -5.0), (3.5, 3.5, 0.0), width=4, height=4, view_height=4.0)
slab_scene = toolkit.Scene(volume=slab, transfer=tf_slab, camera=cam)
exact = 1 - (1 - alpha_tf) ** (n - 1)
rows = []
for s in (0.1, 0.5, 1.0, 3.0, 7.0):
    res = toolkit.render(slab_scene, "raycast", step=s)
    rows.append(f"  step {s:4.1f}: opacity {float(res.alpha.mean()):.6f}")
L.note(f"Beer-Lambert slab, {n - 1} units deep, alpha {alpha_tf} per unit: exact opacity {exact:.6f}\n"
       + "\n".join(rows), "beer_lambert")

blob = toolkit.scenes.load("gaussian_blob", size=L.size(48, 16), width=L.width(64, 24))
# a thin shell in the TF (opacity only near f = 0.5) makes the sum sensitive to the step
blob = blob.replace(transfer=toolkit.TransferFunction1D.from_colormap(
    "inferno", [(0.0, 0.0), (0.4, 0.0), (0.5, 0.6), (0.6, 0.0), (1.0, 0.0)], range=(0.0, 1.0)))
ref = toolkit.render(blob, "reference", step=L.pick(0.25, 0.5))
steps = L.pick([8.0, 4.0, 2.0, 1.0, 0.5, 0.25], [8.0, 4.0, 2.0, 1.0])
psnrs = [toolkit.metrics.psnr(toolkit.render(blob, "raycast", step=s).image, ref.image) for s in steps]
fig, ax = plt.subplots(figsize=(4.6, 3.2))
ax.plot(steps, psnrs, "o-")
ax.set_xscale("log", base=2)
ax.invert_xaxis()
ax.set_xlabel("step (voxels)")
ax.set_ylabel("PSNR vs reference (dB)")
ax.set_title("the discrete sum converges as the step shrinks", fontsize=9)
ax.grid(alpha=0.3)
fig.tight_layout()
L.savefig(fig, "convergence")

# %%
L.done()
