"""Tables and numbers as text, for the terminal and ``report.md`` (no extra dependency).

One rule for values that are not there: ``None``, NaN and anything that is not a number print
as ``MISSING`` ("–"), in every formatter and in table cells.
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Sequence
from typing import Any

__all__ = ["MISSING", "number", "pct", "rel", "fixed", "format_table", "markdown_table",
           "csv_text", "run_ranges", "run_stretches"]

#: How a missing value (None, NaN, not a number) prints.
MISSING = "–"


def number(v: Any) -> float:
    """``v`` as a float; NaN when it is ``None`` or not a number."""
    try:
        return float(v)
    except (TypeError, ValueError):
        return math.nan


def pct(v: Any, digits: int = 2) -> str:
    """A fraction as a percentage: ``0.9752`` -> ``"97.52 %"``."""
    x = number(v)
    return MISSING if math.isnan(x) else f"{100 * x:.{digits}f} %"


def rel(v: Any, digits: int = 2) -> str:
    """A relative difference as a signed percentage: ``-0.012`` -> ``"-1.20 %"``."""
    x = number(v)
    return MISSING if math.isnan(x) else f"{100 * x:+.{digits}f} %"


def fixed(v: Any, digits: int = 4) -> str:
    """A number with ``digits`` decimals."""
    x = number(v)
    return MISSING if math.isnan(x) else f"{x:.{digits}f}"


def _cell(v: Any, digits: int) -> str:
    if v is None:
        return MISSING
    if isinstance(v, float):
        return fixed(v, digits)
    return str(v)


def format_table(headers: Sequence[str], rows: Sequence[Sequence[Any]], digits: int = 2,
                 title: str | None = None) -> str:
    """A right-aligned plain-text table (floats with ``digits`` decimals)."""
    cells = [[_cell(v, digits) for v in row] for row in rows]
    widths = [max([len(h)] + [len(r[i]) for r in cells]) for i, h in enumerate(headers)]
    line = "  ".join(h.rjust(w) for h, w in zip(headers, widths, strict=True))
    out = [title] if title else []
    out += [line, "  ".join("-" * w for w in widths)]
    out += ["  ".join(c.rjust(w) for c, w in zip(r, widths, strict=True)) for r in cells]
    return "\n".join(out)


def markdown_table(headers: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    """A markdown table (cells as ``str``; format numbers with ``pct``/``rel``/``fixed``)."""
    lines = ["| " + " | ".join(headers) + " |", "|" + "---|" * len(headers)]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)


def csv_text(header: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    """A CSV file's text: floats as ``repr`` (every digit), ``None`` as an empty cell."""
    out = io.StringIO()
    w = csv.writer(out, lineterminator="\n")
    w.writerow(header)
    for row in rows:
        w.writerow(["" if v is None else (repr(v) if isinstance(v, float) else v) for v in row])
    return out.getvalue()


def run_stretches(runs: Sequence[int]) -> list[tuple[int, int]]:
    """``runs`` as ``(first, count)`` stretches of consecutive indices, in order."""
    out: list[tuple[int, int]] = []
    for r in runs:
        if out and out[-1][0] + out[-1][1] == r:
            out[-1] = (out[-1][0], out[-1][1] + 1)
        else:
            out.append((r, 1))
    return out


def run_ranges(runs: Sequence[int]) -> str:
    """Run indices as ranges: ``[0, 1, 2, 5, 100, ..., 149]`` -> ``"0-2, 5, 100-149"``."""
    return ", ".join(str(a) if n == 1 else f"{a}-{a + n - 1}" for a, n in run_stretches(runs))
