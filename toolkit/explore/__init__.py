"""``dvr explore``: every method side by side in the browser, live, with its knobs.

:func:`serve` starts a local web app (trame with vuetify 3 widgets, installed by the ``explore``
extra: ``pip install -e ".[explore]"``; everything it serves comes from the installed packages, so
it works offline) and blocks until Ctrl-C. The page uses the public API only: ``scenes``,
``render`` with each method's options dataclass, ``metrics``, ``peers`` and ``io``.

This module imports without the extra: the web framework is imported inside :func:`serve`.
"""
from __future__ import annotations

import os
import sys
import threading

__all__ = ["serve", "ExploreUnavailable"]

INSTALL_HINT = 'pip install -e ".[explore]"'
UPLOAD_LIMIT = 256 << 20          #: bytes of the largest upload (larger volumes: give their path)


class ExploreUnavailable(ImportError):
    """The web framework of the ``explore`` extra is not installed."""


def _import_trame():
    try:
        from trame.app import get_server
        import trame_vuetify  # noqa: F401
    except ImportError as exc:
        raise ExploreUnavailable(f"dvr explore needs the explore extra ({INSTALL_HINT}): {exc}") from exc
    return get_server


_SERVERS = [0]


def serve(*, scene: str | None = None, volume: str | None = None, tf=None, port: int | None = None,
          open_browser: bool = True, host: str = "127.0.0.1", width: int = 256, size: int | None = None,
          methods=None, ready: threading.Event | None = None) -> None:
    """Start the explorer on ``host:port`` (None or 0: a free port), print its address, block until
    Ctrl-C, then stop.

    Args:
        scene: a catalogue scene name (default "marschner_lobb"); exclusive with ``volume``.
        volume: a volume file (.vti .nrrd .nii(.gz) .mha ...).
        tf: the scene's transfer function: a ``toolkit.TransferFunction`` or a spec string for
            ``toolkit.scenes.parse_tf``.
        port, host: where to listen (loopback by default).
        open_browser: open the system browser on the page.
        width: image size in pixels (square); size: the catalogue scene's samples per axis.
        methods: the panels shown at first (default: raycast, shearwarp, parc, splat where
            registered, and VTK's peer where VTK is available).
        ready: set once the server listens (for tests and embedding).
    Raises:
        ValueError: unknown scene, unreadable volume, conflicting arguments (before anything starts).
        ExploreUnavailable: the explore extra is not installed.
    """
    if scene is not None and volume is not None:
        raise ValueError("give scene or volume, not both")
    if port is not None and not (0 <= int(port) <= 65535):
        raise ValueError(f"port must be between 0 and 65535, got {port}")
    # uploads travel as one websocket message: allow volume files up to UPLOAD_LIMIT (wslink reads
    # this when first imported; its default is 4 MB)
    os.environ.setdefault("WSLINK_MAX_MSG_SIZE", str(UPLOAD_LIMIT))
    get_server = _import_trame()
    os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")
    from . import app, session

    explorer = session.Explorer(lambda changes: None, width=width)
    try:
        if volume is not None:
            initial = explorer.load_file(volume, tf=tf)
        else:
            initial = explorer.load_catalogue(scene or "marschner_lobb", size)
            if tf is not None:
                initial = explorer.set_transfer(tf)
        available = explorer.available_panels()
        if methods is None:
            methods = [m for m in ("raycast", "shearwarp", "parc", "splat", session.PEER) if m in available]
        methods = list(methods)
        unknown = [m for m in methods if m not in available]
        if unknown:
            raise ValueError(f"unknown method {', '.join(unknown)}; available: {', '.join(available)}")

        _SERVERS[0] += 1
        server = get_server(f"dvr-explore-{_SERVERS[0]}", client_type="vue3")
        app.build(server, explorer, panels=methods, initial=initial)

        def announce(**_):
            print(f"dvr explore: http://{host}:{server.port}/", flush=True)
            if ready is not None:
                ready.set()

        server.controller.on_server_ready.add(announce)
        argv, sys.argv = sys.argv, sys.argv[:1]   # trame reads its own options from the command line
        try:
            server.start(port=0 if port is None else int(port), host=host, open_browser=open_browser,
                         show_connection_info=False, disable_logging=True, timeout=0,
                         thread=threading.current_thread() is not threading.main_thread())
        except KeyboardInterrupt:
            pass
        finally:
            sys.argv = argv
    finally:
        print("dvr explore: stopping", flush=True)
        explorer.close()
