"""``dvr`` / ``python -m toolkit``: render, list, compare, benchmark, explore.

Errors in what the user asked for (unknown scene, method or option, bad values, unreadable files,
an output path that cannot be written) print one line to stderr and exit with status 2, without a
traceback, before any rendering starts; Ctrl-C prints one line and exits with status 130.
"""
from __future__ import annotations

import argparse
import ast
import difflib
import os
import sys
from pathlib import Path


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors that name the (sub)command whose arguments were wrong."""

    def error(self, message):  # noqa: D102 (argparse's hook)
        hint = ""
        if message.startswith("unrecognized arguments:"):
            known = [o for a in self._actions for o in a.option_strings if o.startswith("--")]
            for word in message.split(":", 1)[1].split():
                close = difflib.get_close_matches(word.split("=")[0], known, n=1)
                if word.startswith("-") and close:
                    hint = f" (did you mean {close[0]}?)"
                    break
        self.exit(2, f"{self.prog}: error: {message}{hint}; see '{self.prog} --help'\n")


def _parse_options(pairs: list[str]) -> dict:
    """``["step=0.25", "filter=nearest"]`` -> ``{"step": 0.25, "filter": "nearest"}``.

    Values are Python literals where they parse as one, else strings; :func:`toolkit.render.make_options`
    converts them to the option's type (and names the option when that fails)."""
    out = {}
    for pair in pairs or []:
        if "=" not in pair:
            raise ValueError(f"--option must look like NAME=VALUE, got {pair!r}")
        k, v = pair.split("=", 1)
        k = k.strip()
        try:
            out[k] = ast.literal_eval(v)
        except (ValueError, SyntaxError, MemoryError, RecursionError):
            out[k] = v
    return out


def _options_help(method: str) -> str:
    """The options of ``method`` (types, defaults, what each does), read from its options dataclass."""
    import textwrap

    import toolkit
    from .render import describe_options

    spec = toolkit.methods.get(method)
    lines = [f"options of method {method!r} ({spec.family}; -o NAME=VALUE):"]
    for name, kind, default, doc in describe_options(spec):
        lines.append(f"  {name} ({kind}, default {default!r})")
        if doc:
            lines += textwrap.wrap(doc, 96, initial_indent="      ", subsequent_indent="      ")
    return "\n".join(lines)


def _describe_scene(name: str) -> str:
    import toolkit

    return toolkit.scenes.describe(name)


def _parser(render_epilog: str | None = None) -> argparse.ArgumentParser:
    from . import __version__

    p = _Parser(prog="dvr", description="Direct volume rendering toolkit")
    p.add_argument("--version", action="version", version=f"dvr (toolkit) {__version__}")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)
    tf_help = ("transfer function: a matplotlib colormap with an optional opacity ramp over the volume's "
               "value range, NAME[:LO-HI[:MAX_OPACITY]] (e.g. viridis, viridis:0.2-0.8, magma:0.3-1.0:0.6), "
               "or a JSON file of [value, r, g, b, a] points")

    r = sub.add_parser("render", help="render one scene with one method to a PNG",
                       epilog=render_epilog or "dvr methods NAME lists a method's options (or: dvr render "
                                                "--method NAME --help)",
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    r.add_argument("--scene", default=None, help="a catalogue scene (default marschner_lobb; see dvr scenes)")
    r.add_argument("--volume", default=None, metavar="FILE",
                   help="your own volume (.vti .vtk .nrrd .nhdr .nii .nii.gz .mha .mhd) instead of --scene")
    r.add_argument("--tf", default=None, metavar="SPEC", help=tf_help)
    r.add_argument("--method", default="raycast",
                   help="a registered method (dvr methods); its options (-o) are listed below")
    r.add_argument("--size", type=int, default=None,
                   help="volume samples per axis (a file volume is shrunk to at most this on its longest axis)")
    r.add_argument("--width", type=int, default=256, help="image width (and height)")
    r.add_argument("--compositing", default=None, help="alpha, mip, minip, average, xray or first_hit")
    r.add_argument("--azimuth", type=float, default=30.0, help="orbit angle about +y in degrees (0: from +z)")
    r.add_argument("--elevation", type=float, default=20.0, help="orbit angle above the horizon in degrees")
    r.add_argument("--fov", type=float, default=None,
                   help="perspective vertical field of view in degrees, 0 < fov < 180 (default orthographic)")
    r.add_argument("--option", "-o", action="append", help="method option NAME=VALUE (repeatable)")
    r.add_argument("--out", default="render.png",
                   help="PNG file to write; an existing folder gets render.png inside it")

    sub.add_parser("scenes", help="list the scene catalogue, one line each")
    m = sub.add_parser("methods", help="list the registered methods; with a NAME, its options")
    m.add_argument("name", nargs="?", default=None, help="a method whose options to list")

    c = sub.add_parser("compare", help="every method on one scene, side by side, with time and SSIM")
    c.add_argument("--scene", default=None, help="a catalogue scene (default marschner_lobb)")
    c.add_argument("--volume", default=None, metavar="FILE", help="your own volume file instead of --scene")
    c.add_argument("--tf", default=None, metavar="SPEC", help=tf_help)
    c.add_argument("--size", type=int, default=None)
    c.add_argument("--width", type=int, default=256)
    c.add_argument("--out", default="out/compare")
    c.add_argument("--no-vtk", action="store_true", help="leave out the VTK peer")

    lec = sub.add_parser("lectures", help="run every lecture demo (from a checkout) and write its figures")
    lec.add_argument("--out", default="out/lectures")
    lec.add_argument("--quick", action="store_true", help="small volumes and images")

    b = sub.add_parser("bench", help="the benchmark sweep and its report")
    b.add_argument("--quick", action="store_true", help="small settings: a few minutes")
    b.add_argument("--out", default="out/bench")
    b.add_argument("--volume", default=None, metavar="FILE",
                   help="benchmark this volume file alone (.vti .nrrd .nii .mha ...)")
    b.add_argument("--tf", default=None, metavar="SPEC", help=tf_help + " (for --volume)")
    b.add_argument("--size", type=int, default=None, help="samples on the longest axis the volume is resampled to")
    b.add_argument("--width", type=int, default=None, help="image width (and height)")

    e = sub.add_parser("explore", help="the interactive browser app (needs the explore extra)")
    e.add_argument("--scene", default=None, help="a catalogue scene to start with")
    e.add_argument("--volume", default=None, metavar="FILE", help="your own volume file instead of --scene")
    e.add_argument("--tf", default=None, metavar="SPEC", help=tf_help)
    e.add_argument("--port", type=int, default=8050)
    e.add_argument("--no-browser", action="store_true", help="do not open a browser window")
    p.subcommands = dict(sub.choices)
    return p


def _render_epilog(argv: list[str]) -> str | None:
    """For ``dvr render [--method M] --help``: the options of M (default raycast)."""
    if not argv or argv[0] != "render" or not ({"-h", "--help"} & set(argv)):
        return None
    method = "raycast"
    for i, a in enumerate(argv):
        if a == "--method" and i + 1 < len(argv):
            method = argv[i + 1]
        elif a.startswith("--method="):
            method = a.split("=", 1)[1]
    try:
        return _options_help(method) + "\n\nother methods' options: dvr methods NAME\n"
    except ValueError as exc:
        return str(exc)


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        parser = _parser(_render_epilog(argv))
        args, extra = parser.parse_known_args(argv)
        if extra:  # report them on the subcommand's parser, which knows its own options
            parser.subcommands[args.command].error(f"unrecognized arguments: {' '.join(extra)}")
        from .allocator import tune_allocator

        tune_allocator()  # large frame buffers stay in the process (see toolkit.allocator)
        return _run(args)
    except ValueError as exc:
        print(f"dvr: error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as exc:
        # the bench says where its finished rows are; a bare Ctrl-C has no text
        detail = " ".join(str(exc).split())
        print(f"dvr: {detail}" if detail else "dvr: interrupted", file=sys.stderr)
        return 130


# -- output paths: checked before any work starts ------------------------------------------------
def _first_existing(path: Path) -> Path:
    p = path
    while not p.exists() and p != p.parent:
        p = p.parent
    return p


def _check_writable_dir(path: str, arg: str = "--out") -> Path:
    """``path`` as a folder that exists or is created now and can be written (probed with a
    temporary file), else a ValueError naming ``arg``."""
    import tempfile

    p = Path(path).expanduser()
    if p.exists() and not p.is_dir():
        raise ValueError(f"{arg} {str(p)!r} is a file, not a folder")
    base = _first_existing(p.absolute())
    if not base.is_dir():
        raise ValueError(f"{arg} {str(p)!r}: {str(base)!r} is a file, so no folder can be made inside it")
    try:
        p.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=p):
            pass
    except OSError as exc:
        raise ValueError(f"{arg} {str(p)!r} is not writable ({exc.strerror or exc})") from None
    return p


def _render_target(path: str) -> Path:
    """The PNG that ``dvr render --out`` writes: the path itself (ending in .png), or
    ``render.png`` inside it when it is an existing folder."""
    p = Path(path).expanduser()
    if p.is_dir():
        p = p / "render.png"
    elif p.suffix.lower() != ".png":
        raise ValueError(f"--out {path!r} must be a .png file (or an existing folder)")
    try:
        _check_writable_dir(str(p.parent))
    except ValueError as exc:
        raise ValueError(f"--out {path!r}: its folder {str(exc).split(' ', 1)[1]}") from None
    if p.exists() and not os.access(p, os.W_OK):
        raise ValueError(f"--out {str(p)!r} is not writable")
    return p


# -- scenes from the arguments ----------------------------------------------------------------------
def _scene_from_args(args, *, width: int, camera: dict | None = None, compositing: str | None = None):
    """The scene that ``--scene`` / ``--volume`` / ``--tf`` (and the camera arguments) describe."""
    import toolkit

    if args.scene is not None and args.volume is not None:
        raise ValueError("give --scene or --volume, not both")
    camera = camera or {}
    if args.volume is not None:
        vol = _load_volume(args.volume, args.size)
        return toolkit.scenes.from_volume(vol, transfer=args.tf, width=width,
                                          compositing=compositing or "alpha", **camera)
    changes = {"compositing": compositing} if compositing else {}
    scene = toolkit.scenes.load(args.scene or "marschner_lobb", size=args.size, width=width, **camera, **changes)
    if args.tf is not None:
        scene = scene.replace(transfer=toolkit.scenes.parse_tf(args.tf, scene.volume))
    return scene


def _load_volume(path: str, size: int | None):
    import toolkit

    if size is not None and size < 1:
        raise ValueError(f"--size must be a positive integer, got {size}")
    try:
        vol = toolkit.io.load(path)
    except ValueError as exc:
        raise ValueError(f"--volume: {exc}") from None
    return toolkit.scenes.downsample(vol, size, labels=False)


def _cmd_scenes(args) -> int:
    import toolkit

    names = toolkit.scenes.names()
    pad = max(map(len, names))
    for name in names:
        print(f"{name:<{pad}}  {_describe_scene(name)}")
    return 0


def _cmd_methods(args) -> int:
    import toolkit

    if args.name is not None:
        print(_options_help(args.name))
        return 0
    names = toolkit.methods()
    pad = max(map(len, names))
    for name in names:
        spec = toolkit.methods.get(name)
        print(f"{name:<{pad}}  {spec.family}: {spec.summary}")
    return 0


def _cmd_render(args) -> int:
    import toolkit
    from .io import save_png

    target = _render_target(args.out)
    toolkit.methods.get(args.method)  # an unknown method fails before the scene is built
    camera = dict(azimuth=args.azimuth, elevation=args.elevation, fov=args.fov)
    scene = _scene_from_args(args, width=args.width, camera=camera, compositing=args.compositing)
    options = _parse_options(args.option)
    if args.method == "reference":  # the oracle takes long: say so once the arguments are known good
        from .render import make_options

        spec = toolkit.methods.get(args.method)
        spec.supports(scene, make_options(spec, options))
        print(f"dvr render: {scene.name} {'x'.join(map(str, scene.volume.dims))} -> {scene.camera.width}x"
              f"{scene.camera.height} with the float64 reference (slow: minutes for large images)...",
              file=sys.stderr, flush=True)
    res = toolkit.render(scene, args.method, **options)
    save_png(res.image, target)
    print(f"{scene.name} / {args.method}: {res.stats.seconds:.3f} s, {res.stats.samples} samples, "
          f"stages {res.stats.stages or '-'} -> {target}")
    return 0


def _cmd_compare(args) -> int:
    _check_writable_dir(args.out)
    from .bench import compare

    if args.volume is None and args.tf is None:
        compare(args.scene or "marschner_lobb", size=args.size, width=args.width, out=args.out,
                vtk=not args.no_vtk)
    else:
        scene = _scene_from_args(args, width=args.width)
        compare(scene, size=args.size, width=args.width, out=args.out, vtk=not args.no_vtk)
    return 0


def _cmd_lectures(args) -> int:
    import importlib.util

    _check_writable_dir(args.out)
    script = Path(__file__).resolve().parent.parent / "lectures" / "run_all.py"
    if not script.exists():
        raise ValueError("the lectures live in the repository checkout (lectures/), not in the installed package")
    spec = importlib.util.spec_from_file_location("lectures_run_all", script)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    try:
        mod.run_all(args.out, quick=args.quick)
    except mod.LectureFailed as exc:  # its message carries the logs' tails: keep the first line
        first = str(exc).splitlines()[0]
        raise ValueError(f"{first} (each script's output: {args.out}/NAME/log.txt)") from None
    return 0


def _cmd_bench(args) -> int:
    import toolkit

    _check_writable_dir(args.out)
    if args.volume is None and args.tf is not None:
        raise ValueError("--tf needs --volume (the catalogue scenes keep their own transfer functions)")
    for name in ("size", "width"):
        value = getattr(args, name)
        if value is not None and value < 1:
            raise ValueError(f"--{name} must be a positive integer, got {value}")
    if args.tf is not None:
        toolkit.scenes.parse_tf(args.tf)  # a malformed spec fails now, not after the catalogue
    if args.volume is not None:
        p = Path(args.volume).expanduser()
        if not p.is_file():
            raise ValueError(f"--volume: no such volume file: {args.volume!r}"
                             + (" (it is a folder)" if p.is_dir() else ""))
    from .bench import run_bench

    run_bench(quick=args.quick, out=args.out, volume=args.volume, size=args.size, width=args.width, tf=args.tf)
    return 0


def _cmd_explore(args) -> int:
    if args.scene is not None and args.volume is not None:
        raise ValueError("give --scene or --volume, not both")
    if not 0 <= args.port <= 65535:
        raise ValueError(f"--port must lie in 0..65535, got {args.port}")
    try:
        import toolkit.explore as explore
        # the web framework is imported inside serve(): a missing extra shows up there
        explore.serve(scene=args.scene, volume=args.volume, tf=args.tf, port=args.port,
                      open_browser=not args.no_browser)
    except ImportError:
        print('dvr: error: dvr explore needs the explore extra: pip install -e ".[explore]"', file=sys.stderr)
        return 2
    return 0


_COMMANDS = {"scenes": _cmd_scenes, "methods": _cmd_methods, "render": _cmd_render, "compare": _cmd_compare,
             "lectures": _cmd_lectures, "bench": _cmd_bench, "explore": _cmd_explore}


def _run(args) -> int:
    if args.command not in _COMMANDS:
        raise ValueError(f"unknown command {args.command!r}")
    return _COMMANDS[args.command](args)


if __name__ == "__main__":
    sys.exit(main())
