"""Peak memory of one frame per method, each in a fresh process.

    python benchmarks/memory.py                                   # every method, 512³ -> 512²
    python benchmarks/memory.py --methods raycast splat --size 32 --width 4096
    python benchmarks/memory.py --methods raycast --shaded -o skipping=octree

The scene is ``frame_speed.py``'s Gaussian blob (30°/20°, its narrow opacity ramp). Each method runs
in a child process that builds the volume, resets the kernel's peak-RSS mark
(``/proc/self/clear_refs``, Linux), renders one frame and reads the peak back (``VmHWM``), so the
figure is the frame's own peak and not the volume's construction. The table gives that peak, the
resident size of the interpreter with torch and the toolkit imported and one 8³ frame of the method
rendered (lazy imports done; before the volume exists),
the peak above that, and the budget the toolkit aims for: ``3 × volume + image buffers + working set``
(image buffers: colour and alpha per pixel in the volume's dtype; working set: a fixed 64 MiB for what
a frame holds per band, chunk or slice, independent of the volume's and the image's size: those are
sized for speed, and a 16³ → 128² frame peaks 3–43 MiB above the interpreter where the strict formula
allows 0.3 MiB, so a budget without a constant term could not be met by small frames), so a frame
may hold the volume, two more volume-sized arrays and the finished image at once, and no more. The
table also gives the ratio to the strict ``3 × volume + image buffers`` without the working set.

Children run one at a time under an exclusive lock file (``--lock``; default
``$DVR_BIGMEM_LOCK`` or ``<tmp>/dvr_bigmem.lock``), so concurrent measurements on one machine do not
add their peaks together and run it out of memory.
"""
from __future__ import annotations

import argparse
import fcntl
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

METHODS = ["raycast", "parc", "shearwarp", "splat", "reference"]
WORKING_SET = 64 * 2**20  # bytes a frame may hold beyond the volume-sized and image-sized arrays


def _status_kib(field: str) -> int:
    """A ``/proc/self/status`` entry (``VmRSS``, ``VmHWM``) in KiB."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(field + ":"):
            return int(line.split()[1])
    raise RuntimeError(f"/proc/self/status has no {field}")


def child(args) -> dict:
    """Build the scene, render one frame, return the memory figures (bytes) and the frame time."""
    os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")
    here = Path(__file__).resolve().parent
    sys.path[:0] = [str(here), str(here.parent)]  # frame_speed, and this checkout's toolkit
    import torch
    import toolkit
    from frame_speed import blob_scene

    torch.set_num_threads(args.threads)
    if not args.default_allocator:
        toolkit.tune_allocator()  # as `dvr` and the benchmarks run
    from toolkit.cli import _parse_options  # the CLI's -o parsing: literals (False, 0.5) or strings

    options = _parse_options(args.option)
    toolkit.render(blob_scene(8, 8, args.shaded), args.method, **options)  # lazy imports and kernel set-up
    interpreter = _status_kib("VmRSS") * 1024
    scene = blob_scene(args.size, args.width, args.shaded)
    vol = scene.volume
    vol_bytes = vol.data.numel() * vol.data.element_size()
    image_bytes = args.width * args.width * 4 * vol.data.element_size()
    before = _status_kib("VmRSS") * 1024
    Path("/proc/self/clear_refs").write_text("5")  # reset VmHWM to the current RSS
    t0 = time.perf_counter()
    res = toolkit.render(scene, args.method, **options)
    seconds = time.perf_counter() - t0
    peak = _status_kib("VmHWM") * 1024
    return {"method": args.method, "size": args.size, "width": args.width, "shaded": args.shaded,
            "options": options, "peak": peak, "interpreter": interpreter, "before": before,
            "above_interpreter": peak - interpreter, "volume": vol_bytes, "image": image_bytes,
            "budget": 3 * vol_bytes + image_bytes + WORKING_SET, "strict_budget": 3 * vol_bytes + image_bytes,
            "seconds": seconds, "samples": res.stats.samples, "threads": args.threads}


def measure(method: str, args) -> dict:
    """One child process for ``method``, under the lock; its JSON line, or the error it printed."""
    cmd = [sys.executable, __file__, "--child", "--methods", method, "--size", str(args.size),
           "--width", str(args.width), "--threads", str(args.threads)]
    cmd += ["--shaded"] if args.shaded else []
    cmd += ["--default-allocator"] if args.default_allocator else []
    for kv in args.option:
        cmd += ["-o", kv]
    with open(args.lock, "a") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        tail = (proc.stderr or proc.stdout).strip().splitlines()[-1:] or [f"exit {proc.returncode}"]
        return {"method": method, "error": tail[0]}
    return json.loads(proc.stdout.strip().splitlines()[-1])


def _mib(n: int) -> str:
    return f"{n / 2**20:,.0f}"


def table(rows: list[dict]) -> str:
    lines = ["| method | peak MiB | interpreter MiB | peak above interpreter MiB | budget MiB | ÷ budget "
             "| ÷ strict budget | s |",
             "|---|---:|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        if "error" in r:
            lines.append(f"| {r['method']} | failed: {r['error']} | | | | | | |")
            continue
        lines.append(f"| {r['method']} | {_mib(r['peak'])} | {_mib(r['interpreter'])} | "
                     f"{_mib(r['above_interpreter'])} | {_mib(r['budget'])} | "
                     f"{r['above_interpreter'] / r['budget']:.2f} | "
                     f"{r['above_interpreter'] / r['strict_budget']:.2f} | {r['seconds']:.1f} |")
    return "\n".join(lines)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--methods", nargs="+", default=METHODS, help="methods to measure (default: all)")
    parser.add_argument("--size", type=int, default=512, help="volume side in voxels (default 512)")
    parser.add_argument("--width", type=int, default=512, help="image side in pixels (default 512)")
    parser.add_argument("--shaded", action="store_true", help="Blinn-Phong shading")
    parser.add_argument("-o", "--option", action="append", default=[], metavar="KEY=VALUE",
                        help="a method option, as `dvr render -o` takes it (repeatable)")
    parser.add_argument("--threads", type=int, default=2, help="torch threads (default 2)")
    parser.add_argument("--lock", default=os.environ.get("DVR_BIGMEM_LOCK",
                                                         os.path.join(tempfile.gettempdir(), "dvr_bigmem.lock")),
                        help="lock file serialising measurements on this machine")
    parser.add_argument("--json", action="store_true", help="print one JSON line per method instead of a table")
    parser.add_argument("--default-allocator", action="store_true",
                        help="leave glibc malloc's thresholds as they are (default: toolkit.tune_allocator(), "
                             "as `dvr` and the benchmarks run)")
    parser.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child:
        args.method = args.methods[0]
        print(json.dumps(child(args)))
        return
    print(f"{args.size}³ → {args.width}², {'shaded' if args.shaded else 'unshaded'}, options {args.option or 'defaults'}, "
          f"{args.threads} threads, allocator {'default' if args.default_allocator else 'tuned'}\n")
    rows = []
    for method in args.methods:
        rows.append(measure(method, args))
        if args.json:
            print(json.dumps(rows[-1]), flush=True)
    if not args.json:
        print(table(rows))


if __name__ == "__main__":
    main()
