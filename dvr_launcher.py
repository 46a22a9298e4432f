"""The ``dvr`` console script's entry point, kept outside the ``toolkit`` package.

Importing ``toolkit`` imports torch, which takes seconds on a cold start; a Ctrl-C in that time
would print a traceback, because :func:`toolkit.cli.main`'s handler is not running yet. This module
imports nothing heavy itself, so it catches that interrupt and ends with the CLI's one line and exit
status 130. (``python -m toolkit`` imports the package before any of its code runs, so it cannot.)
"""
from __future__ import annotations

import sys


def main(argv=None) -> int:
    """Import the CLI, then run it with ``argv`` (default ``sys.argv[1:]``); its exit status."""
    try:
        from toolkit.cli import main as cli_main
    except KeyboardInterrupt:
        print("dvr: interrupted", file=sys.stderr)
        return 130
    return cli_main(argv)


if __name__ == "__main__":
    sys.exit(main())
