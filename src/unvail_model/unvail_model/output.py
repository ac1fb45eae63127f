"""Run outputs: ``frames.csv`` written row by row (flushed, so an interrupted run keeps every
finished frame) and ``summary.json`` written atomically."""

from __future__ import annotations

import csv
import json
import os
import tempfile
from pathlib import Path
from typing import IO, Any

from .metrics import FRAME_COLUMNS, FrameMetrics

__all__ = ["FramesWriter", "write_json_atomic", "read_frames_csv"]


def write_json_atomic(path: str | Path, obj: Any) -> None:
    """Write JSON to a temporary file in the same folder, then rename it over ``path``."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", suffix=".tmp", dir=p.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            json.dump(obj, f, indent=2, sort_keys=False, default=str)
            f.write("\n")
        os.chmod(tmp, 0o644)  # mkstemp makes 0600; outputs are meant to be shared
        os.replace(tmp, p)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


class FramesWriter:
    """Appends ``FrameMetrics`` rows to ``frames.csv``; usable as a context manager."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file: IO[str] = open(self.path, "w", newline="", encoding="utf-8")  # noqa: SIM115
        self._writer = csv.writer(self._file)
        self._writer.writerow(FRAME_COLUMNS)
        self._file.flush()
        self.rows = 0

    def write(self, row: FrameMetrics) -> None:
        self._writer.writerow([_fmt(getattr(row, c)) for c in FRAME_COLUMNS])
        self._file.flush()
        self.rows += 1

    def close(self) -> None:
        if not self._file.closed:
            self._file.close()

    def __enter__(self) -> FramesWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _fmt(v: Any) -> str:
    return repr(v) if isinstance(v, float) else str(v)


def read_frames_csv(path: str | Path) -> list[dict[str, float]]:
    """Read ``frames.csv`` back (numbers as int or float)."""
    out = []
    with open(path, newline="", encoding="utf-8") as f:
        for row in csv.DictReader(f):
            out.append({k: (int(v) if v.lstrip("-").isdigit() else float(v))
                        for k, v in row.items()})
    return out
