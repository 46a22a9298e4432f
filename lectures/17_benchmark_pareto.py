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
# # 17 — What accuracy costs: the accuracy-vs-time Pareto plot
#
# Every method of the course renders the same scene with a few settings of its accuracy knob
# (the ray caster's and PARC's step, shear-warp's intermediate resolution and slice
# oversampling, splatting's kernel and sheets); each image is scored by SSIM against the float64
# reference (`method="reference"`), and timed (`toolkit.bench.timed`: a warm-up frame, then the
# median of repeated frames). The configurations that no other beats in both time and SSIM form
# the Pareto front. (On this coarse grid SSIM levels off below 1: the reference samples the analytic
# function, and no step size removes the trilinear reconstruction's error.) It ties the course together: slide 2's families (image order, object order,
# hybrid), slides 18–20's step size, slides 36–43's accelerations, slides 44–48's splatting.
#
# `dvr bench` runs the full benchmark suite (more scenes, the VTK peer, a report); this lecture is
# its small, self-contained version.
#
# Run: `python lectures/17_benchmark_pareto.py --out out/lectures/17_benchmark_pareto [--quick]`

# %%
import argparse

parser = argparse.ArgumentParser(description="Lecture 17: accuracy vs time, Pareto plot")
parser.add_argument("--out", default="out/lectures/17_benchmark_pareto", help="folder for the figures")
parser.add_argument("--quick", action="store_true", help="tiny volumes and images (a few seconds)")
args, _ = parser.parse_known_args()

import torch

import toolkit
import _lecture
from _lecture import plt
from toolkit.bench import timed

L = _lecture.Lecture("17_benchmark_pareto", out=args.out, quick=args.quick)
SIZE = L.size(41, 16)
WIDTH = L.width(128, 24)
REPEATS = L.pick(3, 1)
scene = toolkit.scenes.load("marschner_lobb", size=SIZE, width=WIDTH, shading=None)

# %% [markdown]
# ## The sweep

# %%
ref = toolkit.render(scene, "reference", step=L.pick(0.2, 0.5))
configs = [("raycast", {"step": s}) for s in L.pick([4.0, 2.0, 1.0, 0.5, 0.25], [2.0, 0.5])]
configs += [("raycast", {"step": 1.0, "classification": "preintegrated"})] if not L.quick else []
configs += [("parc", {"step": s}) for s in L.pick([1.0, 0.5], [1.0])]
configs += [("shearwarp", o) for o in L.pick([{"intermediate_scale": 0.5}, {}, {"intermediate_scale": 2.0},
                                              {"slice_oversampling": 2}], [{}])]
configs += [("splat", o) for o in L.pick([{}, {"kernel": "bspline"}, {"sheet_mode": "image_aligned"}], [{}])]
rows = []
for method, opts in configs:
    res, t = timed(lambda: toolkit.render(scene, method, **opts), repeats=REPEATS)
    rows.append({"method": method, "options": opts, "seconds": t["seconds"], "ssim": toolkit.metrics.ssim(res.image, ref.image),
                 "psnr": toolkit.metrics.psnr(res.image, ref.image), "image": res.image})
for r in rows:
    r["pareto"] = not any(o["seconds"] <= r["seconds"] and o["ssim"] >= r["ssim"] and
                          (o["seconds"] < r["seconds"] or o["ssim"] > r["ssim"]) for o in rows)
L.note("\n".join(f"{r['method']:10s} {str(r['options']):40s} {r['seconds']:8.4f} s  SSIM {r['ssim']:.4f}  "
                 f"PSNR {r['psnr']:6.2f} dB{'  (Pareto)' if r['pareto'] else ''}" for r in rows)
       + f"\n(threads {torch.get_num_threads()}, {REPEATS} timed runs each, reference step {L.pick(0.2, 0.5)})",
       "sweep")

# %% [markdown]
# ## The Pareto plot

# %%
fig, ax = plt.subplots(figsize=(7, 4.4))
methods = list(dict.fromkeys(r["method"] for r in rows))
markers = dict(zip(methods, "osD^v"))
for i, m in enumerate(methods):
    mine = [r for r in rows if r["method"] == m]
    ax.scatter([r["seconds"] for r in mine], [r["ssim"] for r in mine], marker=markers[m], s=36, color=f"C{i}",
               label=f"{m} ({toolkit.methods.get(m).family})")
    for r in mine:
        label = ", ".join(f"{k}={v}" for k, v in r["options"].items()) or "defaults"
        ax.annotate(label, (r["seconds"], r["ssim"]), fontsize=6, xytext=(3, 3), textcoords="offset points")
front = sorted((r for r in rows if r["pareto"]), key=lambda r: r["seconds"])
ax.step([r["seconds"] for r in front], [r["ssim"] for r in front], where="post", color="k", lw=1, label="Pareto front")
ax.set_xscale("log")
ax.set_xlabel("frame time (s, median; log scale)")
ax.set_ylabel("SSIM against the reference")
ax.set_title(f"Marschner–Lobb {SIZE}³ → {WIDTH}²: accuracy vs time", fontsize=9)
ax.grid(alpha=0.3, which="both")
ax.legend(fontsize=7, loc="best")
fig.tight_layout()
L.savefig(fig, "pareto")

# %% [markdown]
# ## The images behind the points

# %%
L.save_grid([ref.image] + [r["image"] for r in rows], "sweep_images",
            titles=["reference"] + [f"{r['method']} {r['ssim']:.3f}" for r in rows])

# %%
L.done()
