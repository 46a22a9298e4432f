"""Long rays and float32 denormals: the transmittance floor (``compositing.LOG_T_FLOOR``) on and off.

    python benchmarks/denormals.py [--runs 10]

A homogeneous slab 1024 voxels deep with an optical depth of about 110 at the back: on every ray
the transmittance passes through float32's denormal range (e^-87 .. e^-103) over the last ~15% of
the samples, where x86 arithmetic on denormals is many times slower. With the floor (the default,
e^-80) the transmittance is treated as zero below it; the image is the same either way. Times are
CPU seconds of one thread (``time.process_time``), medians after a warm-up, alternating the two
settings so that machine load hits both alike.
"""
from __future__ import annotations

import argparse
import math
import statistics
import time

import torch

import toolkit
import toolkit.compositing as compositing


def slab_scene() -> toolkit.Scene:
    vol = toolkit.Volume(torch.full((1024, 24, 24), 0.5))
    alpha = -math.expm1(-110 / 1023)  # optical depth 110 over the slab's 1023 unit lengths
    tf = toolkit.TransferFunction1D([(0.0, 0.9, 0.7, 0.4, alpha), (1.0, 0.9, 0.7, 0.4, alpha)])
    cam = toolkit.Camera.look_at((11.5, 11.5, 3000.0), (11.5, 11.5, 511.5), (0, 1, 0), width=24, height=24,
                                 view_height=22)
    return toolkit.Scene(vol, tf, cam)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--runs", type=int, default=10)
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    scene = slab_scene()
    floor = compositing.LOG_T_FLOOR
    settings = {"floor e^-80 (default)": floor, "no floor (denormals)": -1e30}
    seconds = {name: [] for name in settings}
    images = {}
    for run in range(args.runs + 1):
        for name, value in settings.items():
            compositing.LOG_T_FLOOR = value
            t0 = time.process_time()
            res = toolkit.render(scene, "raycast", step=0.5, workers=1)
            if run:  # the first round is the warm-up
                seconds[name].append(time.process_time() - t0)
            images[name] = res.image
    compositing.LOG_T_FLOOR = floor
    print(f"{res.stats.samples} samples a frame, 1 thread, median of {args.runs} after a warm-up")
    for name, ts in seconds.items():
        print(f"  {name:24s} {statistics.median(ts):.4f} s  (min {min(ts):.4f})")
    a, b = images.values()
    print(f"  max image difference: {float((a - b).abs().max()):.2e}")


if __name__ == "__main__":
    main()
