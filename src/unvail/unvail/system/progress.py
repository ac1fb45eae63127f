"""``unvail launch``'s progress: the rows of the BS's ``frames.csv`` as it grows, one line per
finished frame."""

from __future__ import annotations

import csv
import io
from pathlib import Path
from typing import IO

__all__ = ["FramesFollower", "frame_line"]


class FramesFollower:
    """New rows of a growing ``frames.csv`` (only complete lines). A file replaced or
    truncated (the BS rewrites it without an aborted attempt's rows when it re-runs a run) is
    read again from its start, and ``replaced`` says so until the next call."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._f: IO[str] | None = None
        self._header: list[str] | None = None
        self._partial = ""
        self._inode: int | None = None
        self.replaced = False

    def rows(self) -> list[dict[str, str]]:
        self.replaced = False
        try:
            st = self.path.stat()
        except OSError:
            return []
        if self._f is None or st.st_ino != self._inode or st.st_size < self._f.tell():
            self.replaced = self._f is not None
            self.close()
            self._f = self.path.open(encoding="utf-8", newline="")
            self._inode, self._header, self._partial = st.st_ino, None, ""
        text = self._partial + self._f.read()
        lines = text.split("\n")
        self._partial = lines.pop()
        out = []
        for values in csv.reader(io.StringIO("\n".join(lines))):
            if not values:
                continue
            if self._header is None:
                self._header = values
                continue
            out.append(dict(zip(self._header, values, strict=False)))
        return out

    def close(self) -> None:
        if self._f is not None:
            self._f.close()
            self._f = None


def frame_line(row: dict[str, str], done: int, total: int, elapsed: float) -> str:
    def g(key: str, fmt: str = "{}") -> str:
        value = row.get(key, "?")
        try:
            return fmt.format(float(value))
        except ValueError:
            return value

    return (f"run {row.get('run', '?')} frame {row.get('frame', '?')}: "
            f"{row.get('events', '?')} events, delivered {row.get('delivered', '?')}, "
            f"dropped {row.get('dropped', '?')}, EDT {g('edt', '{:.2f}')}, "
            f"battery {g('battery', '{:.0f}')}  [{done}/{total} frames, {elapsed:.1f} s]")
