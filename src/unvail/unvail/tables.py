"""Plain-text tables for the terminal (no extra dependency)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

__all__ = ["format_table", "run_ranges", "run_stretches"]


def _cell(v: Any, digits: int) -> str:
    if isinstance(v, float):
        return f"{v:.{digits}f}"
    return str(v)


def format_table(headers: Sequence[str], rows: Sequence[Sequence[Any]], digits: int = 2,
                 title: str | None = None) -> str:
    cells = [[_cell(v, digits) for v in row] for row in rows]
    widths = [max([len(h)] + [len(r[i]) for r in cells]) for i, h in enumerate(headers)]
    line = "  ".join(h.rjust(w) for h, w in zip(headers, widths, strict=True))
    out = [title] if title else []
    out += [line, "  ".join("-" * w for w in widths)]
    out += ["  ".join(c.rjust(w) for c, w in zip(r, widths, strict=True)) for r in cells]
    return "\n".join(out)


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
