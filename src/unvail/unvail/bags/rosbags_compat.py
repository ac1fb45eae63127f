"""Every use of rosbags' private API, behind one door, with a fallback on the public API.

The hook was written against rosbags 0.11.9 (pinned exactly in pyproject.toml and
requirements.txt). Its capability is checked once, at import, by writing a two-message bag
into a temporary folder both ways and comparing the files; if rosbags lacks the internals or
writes otherwise, the public fallback is used, with one warning. Bags are the same bytes either
way (a test forces the fallback and compares); only the speed differs.

================  ================================================  ==========================
capability        private hook (rosbags 0.11.9)                     public fallback
================  ================================================  ==========================
``fast_append``   append message records to the open MCAP chunk     ``Writer.write``
                  (``Writer.storage``: ``McapWriter.chunk`` (``bio``,
                  ``msgs``, ``message_start_time``,
                  ``message_end_time``), ``channel_stats``,
                  ``close_chunk``; ``Writer.counts``,
                  ``min_timestamp``, ``max_timestamp``)
================  ================================================  ==========================

Why the hook: rosbags' own path builds each record from a dozen small writes (~65 k
messages/s here); one ``struct.pack`` per message runs at ~200 k/s. ``UNVAIL_COMPAT_FALLBACK=1``
(or a list naming ``fast_append``) forces the fallback for a process, ``forced_fallback()``
for the writers opened in a block.
"""

from __future__ import annotations

import contextlib
import os
import struct
import tempfile
import warnings
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from rosbags.interfaces import Connection
    from rosbags.rosbag2 import Writer

__all__ = ["ROSBAGS_VERSION", "FALLBACK_ENV", "CAPABILITY", "available", "active",
           "forced_fallback", "MessageAppender", "message_appender", "rosbags_version"]

#: The rosbags version the hook was written and tested against.
ROSBAGS_VERSION = "0.11.9"
#: Shared with ``unvail_ros.compat``: one switch for every private hook.
FALLBACK_ENV = "UNVAIL_COMPAT_FALLBACK"
CAPABILITY = "fast_append"

_MESSAGE_HEAD = struct.Struct("<BQHIQQ").pack  # opcode, length, channel, sequence, 2 times
_CHUNK_SIZE = 2**20  # rosbags closes a chunk once it holds more than this many bytes


def rosbags_version() -> str:
    """The installed rosbags' version ('unknown' without distribution metadata)."""
    from importlib import metadata

    try:
        return metadata.version("rosbags")
    except metadata.PackageNotFoundError:
        return "unknown"


class MessageAppender:
    """``write(connection, log_time_ns, data)`` for one open rosbags ``Writer``; ``finish()``
    before the writer closes. The fallback is the writer's own ``write``."""

    def __init__(self, writer: Writer, storage: Any | None) -> None:
        self._writer = writer
        # rosbags' private MCAP storage (untyped to us); None only on the fallback path, which
        # never calls _append or _fold_times.
        self._storage: Any = storage
        self._counts = writer.counts
        self.fast = storage is not None
        if storage is None:
            self.write: Callable[[Connection, int, bytes], None] = writer.write
        else:
            self.write = self._append

    def _append(self, connection: Connection, log_time_ns: int, data: bytes) -> None:
        """The same bytes and bookkeeping as rosbags' ``Writer.write`` for an uncompressed
        MCAP bag, in one ``struct.pack``."""
        storage = self._storage
        chunk = storage.chunk
        bio = chunk.bio
        cid = connection.id
        chunk.msgs[cid].append((log_time_ns, bio.tell()))
        bio.write(_MESSAGE_HEAD(0x05, 22 + len(data), cid, 0, log_time_ns, log_time_ns))
        bio.write(data)
        self._counts[cid] += 1
        storage.channel_stats[cid] += 1
        if log_time_ns < chunk.message_start_time:
            chunk.message_start_time = log_time_ns
        if log_time_ns > chunk.message_end_time:
            chunk.message_end_time = log_time_ns
        if bio.tell() > _CHUNK_SIZE:
            self._fold_times()
            storage.close_chunk()

    def _fold_times(self) -> None:
        """Carry the open chunk's time range into the bag's (rosbags tracks both per
        message; the fast path only the chunk's, until the chunk closes)."""
        storage, writer = self._storage, self._writer
        chunk = storage.chunk
        storage.message_start_time = min(storage.message_start_time, chunk.message_start_time)
        storage.message_end_time = max(storage.message_end_time, chunk.message_end_time)
        if chunk.msgs:
            writer.min_timestamp = min(writer.min_timestamp, chunk.message_start_time)
            writer.max_timestamp = max(writer.max_timestamp, chunk.message_end_time)

    def flush(self) -> bool:
        """Close the open chunk (if it holds messages) and hand the file's buffer to the
        operating system, so that a process killed from now on leaves these messages in a
        chunk ``unvail.bags.recover`` recovers. ``False`` on the fallback path (rosbags'
        public writer has no such call)."""
        storage = self._storage
        if storage is None:
            return False
        if storage.chunk.msgs:
            self._fold_times()
            storage.close_chunk()
        storage.bio.flush()
        return True

    def finish(self) -> None:
        """Call before ``Writer.close()``."""
        if self._storage is not None:
            self._fold_times()


def _fast_storage(writer: Writer) -> Any | None:
    """rosbags' MCAP storage of ``writer`` if messages may be appended to it directly
    (uncompressed, the layout of rosbags 0.11), else ``None``."""
    from rosbags.rosbag2.enums import CompressionMode
    from rosbags.rosbag2.storage_mcap import McapWriter

    storage = getattr(writer, "storage", None)
    chunk = getattr(storage, "chunk", None)
    if type(storage) is not McapWriter or writer.compression_mode != CompressionMode.NONE or \
            getattr(storage, "compression", None) or not all(hasattr(chunk, a) for a in (
                "message_start_time", "message_end_time", "bio", "msgs")) or \
            not hasattr(storage, "channel_stats") or not hasattr(storage, "close_chunk") or \
            not all(hasattr(writer, a) for a in ("counts", "min_timestamp", "max_timestamp")):
        return None
    return storage


def _write_probe(path: Path, fast: bool) -> bytes:
    from rosbags.rosbag2 import StoragePlugin
    from rosbags.rosbag2 import Writer as RosbagsWriter
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    path.parent.mkdir()
    writer = RosbagsWriter(path, version=9, storage_plugin=StoragePlugin.MCAP)
    writer.open()
    conn = writer.add_connection("/probe", "std_msgs/msg/Float64MultiArray", typestore=store)
    appender = MessageAppender(writer, _fast_storage(writer) if fast else None)
    if fast and not appender.fast:
        writer.close()
        raise AttributeError("rosbags' Writer lacks the MCAP chunk internals")
    for t, data in ((20, b"\x00\x01\x00\x00ab"), (10, b"\x00\x01\x00\x00cdef")):
        appender.write(conn, t, data)
    appender.finish()
    writer.close()
    return b"".join(f.read_bytes() for f in sorted(path.iterdir()))


def _probe() -> bool:
    """Whether the hook writes exactly what rosbags' public ``Writer.write`` writes."""
    try:
        with tempfile.TemporaryDirectory(prefix="unvail-rosbags-probe-") as d:
            ok = (_write_probe(Path(d) / "fast" / "bag", True)
                  == _write_probe(Path(d) / "public" / "bag", False))
            if not ok:
                raise ValueError("the bag differs from rosbags' own")
    except Exception as err:  # any failure means: do not use the hook
        warnings.warn(f"unvail.bags.rosbags_compat: rosbags {rosbags_version()} does not take "
                      f"the private hook '{CAPABILITY}' ({err}); using Writer.write (slower, "
                      "same bags)", RuntimeWarning, stacklevel=2)
        return False
    return True


def _forced_by_env() -> bool:
    value = os.environ.get(FALLBACK_ENV, "").strip()
    if value in ("", "0"):
        return False
    return value in ("1", "all", "true") or CAPABILITY in {v.strip() for v in value.split(",")}


_AVAILABLE = _probe()
_forced = _forced_by_env()


def available() -> bool:
    """Whether this rosbags takes the hook (checked at import)."""
    return _AVAILABLE


def active() -> bool:
    """Whether writers opened now use the hook (available and not forced off)."""
    return _AVAILABLE and not _forced


@contextlib.contextmanager
def forced_fallback() -> Iterator[None]:
    """Writers opened in this block use rosbags' public ``Writer.write``."""
    global _forced
    old = _forced
    _forced = True
    try:
        yield
    finally:
        _forced = old


def message_appender(writer: Writer) -> MessageAppender:
    """How to write messages into the open ``writer``: the hook when active and the writer
    allows it (uncompressed MCAP), else rosbags' ``Writer.write``."""
    return MessageAppender(writer, _fast_storage(writer) if active() else None)
