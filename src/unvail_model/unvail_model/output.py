"""Run outputs: ``frames.csv`` written row by row (flushed, so an interrupted run keeps every
finished frame) and files written atomically (``summary.json``, a rewritten ``frames.csv``).

``write_atomic`` is the one atomic write of the project: a temporary file in the same folder,
fsynced, renamed over the target, then the folder fsynced, so a reader sees the old file or
the new one, never a part, even after a crash.
"""

from __future__ import annotations

import csv
import io
import json
import os
import tempfile
from collections.abc import Iterable
from pathlib import Path
from typing import IO, Any

from .metrics import FRAME_COLUMNS, FrameMetrics

__all__ = ["FramesWriter", "write_atomic", "write_json_atomic", "read_frames_csv",
           "frames_csv_text", "frame_from_row"]


def write_atomic(path: str | Path, data: bytes | str) -> None:
    """Write ``data`` to ``path`` atomically (see the module docstring); mode 0644."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    raw = data.encode("utf-8") if isinstance(data, str) else data
    fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", suffix=".tmp", dir=p.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(raw)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o644)  # mkstemp makes 0600; outputs are meant to be shared
        os.replace(tmp, p)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    try:
        dir_fd = os.open(p.parent, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(dir_fd)
    except OSError:
        pass
    finally:
        os.close(dir_fd)


def write_json_atomic(path: str | Path, obj: Any) -> None:
    """Write ``obj`` as indented JSON (and a final newline) to ``path`` atomically."""
    write_atomic(path, json.dumps(obj, indent=2, sort_keys=False, default=str) + "\n")


def frames_csv_text(rows: Iterable[FrameMetrics]) -> str:
    """``frames.csv`` with ``rows``: exactly the bytes ``FramesWriter`` writes for them."""
    buf = io.StringIO(newline="")
    w = csv.writer(buf)
    w.writerow(FRAME_COLUMNS)
    for row in rows:
        w.writerow([_fmt(getattr(row, c)) for c in FRAME_COLUMNS])
    return buf.getvalue()


class FramesWriter:
    """Appends ``FrameMetrics`` rows to ``frames.csv``; usable as a context manager.

    ``rows`` given: the file starts with them (written atomically, e.g. the finished runs kept
    by a resumed BS); ``rewrite`` later replaces the whole file atomically (a run that is
    re-run drops the rows of its aborted attempt), then appending goes on.
    """

    def __init__(self, path: str | Path, rows: Iterable[FrameMetrics] | None = None) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.rows = 0
        if rows is None:
            self._file: IO[str] = open(self.path, "w", newline="",  # noqa: SIM115
                                       encoding="utf-8")
            self._writer = csv.writer(self._file)
            self._writer.writerow(FRAME_COLUMNS)
            self._file.flush()
        else:
            self._open_with(list(rows))

    def _open_with(self, rows: list[FrameMetrics]) -> None:
        write_atomic(self.path, frames_csv_text(rows))
        self._file = open(self.path, "a", newline="", encoding="utf-8")  # noqa: SIM115
        self._writer = csv.writer(self._file)
        self.rows = len(rows)

    def write(self, row: FrameMetrics) -> None:
        self._writer.writerow([_fmt(getattr(row, c)) for c in FRAME_COLUMNS])
        self._file.flush()
        self.rows += 1

    def rewrite(self, rows: Iterable[FrameMetrics]) -> None:
        """Replace the file's rows by ``rows``, atomically; later ``write`` calls append."""
        if not self._file.closed:
            self._file.close()
        self._open_with(list(rows))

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


def frame_from_row(row: dict[str, float]) -> FrameMetrics:
    """A ``read_frames_csv`` row as ``FrameMetrics`` (``repr`` of floats round-trips, so
    ``frames_csv_text`` gives the same bytes back)."""
    types = {name: f.type for name, f in FrameMetrics.__dataclass_fields__.items()}
    values: dict[str, Any] = {}
    for name in FRAME_COLUMNS:
        v = row[name]
        values[name] = float(v) if types[name] in (float, "float") else int(v)
    return FrameMetrics(**values)
