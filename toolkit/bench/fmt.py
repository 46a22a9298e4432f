"""How numbers are written in the report and on the figures. Every number in ``report.md`` is one
of these formattings of a value in a row (tests/test_bench.py checks it)."""
from __future__ import annotations


def sig(x) -> str:
    """Times, ratios, sizes: three significant digits (whole numbers from 100 up)."""
    if x is None:
        return "–"
    x = float(x)
    if x == 0:
        return "0"
    return f"{x:.0f}" if abs(x) >= 100 else f"{x:.3g}"


def f4(x) -> str:
    return "–" if x is None else f"{float(x):.4f}"


def f1(x) -> str:
    return "–" if x is None else f"{float(x):.1f}"


def f2(x) -> str:
    return "–" if x is None else f"{float(x):.2f}"


def cell(text) -> str:
    """Markdown table cells cannot hold a bare pipe."""
    return str(text).replace("|", "/").replace("\n", " ")


def table(header: list[str], lines: list[list]) -> list[str]:
    """A Markdown table's lines."""
    out = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    out += ["| " + " | ".join(cell(c) for c in line) + " |" for line in lines]
    return out


def safe(name: str) -> str:
    """A scene or method name as part of a file name."""
    import re

    return re.sub(r"[^A-Za-z0-9_.-]+", "_", name)


def f4_change(x) -> str:
    """A change (e.g. of SSIM) to four decimals, without the sign of a change that rounds to zero."""
    return f4(x) if x is None or round(x, 4) != 0 else f4(abs(x))
