"""A fast reader of MCAP files' index: the summary, then chunks as numpy buffers.

Reading skips everything a caller does not ask for at the storage level: the MCAP summary gives
every chunk's place and its per-channel message indexes, so only the wanted channels' message
offsets are looked at (``chunk_messages``). Memory holds one chunk at a time. It reads
uncompressed, zstd and lz4 chunks, chunks without message indexes (by walking their records) and
files without a statistics record or metadata index; every overrun or bad CRC is a
``BagReadError`` naming the file. Measured at several million messages per second, against about
150 k for the ``mcap`` library's reader (README, "Speed"); a conformance test compares the two.
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

import numpy as np

from .errors import BagReadError

__all__ = ["MAGIC", "MESSAGE_HEADER_SIZE", "OP_MESSAGE", "McapChannel", "McapChunk",
           "McapSummary", "read_mcap_summary", "chunk_messages"]

MAGIC = b"\x89MCAP0\r\n"
_FOOTER_SIZE = 1 + 8 + 20   # opcode, record length, (summary start, summary offset start, crc)
#: Bytes of a message record before its data: opcode, length, channel, sequence, two times.
MESSAGE_HEADER_SIZE = 1 + 8 + 2 + 4 + 8 + 8

# MCAP opcodes used here
_OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE, _OP_CHUNK = 0x03, 0x04, 0x05, 0x06
_OP_MESSAGE_INDEX, _OP_CHUNK_INDEX, _OP_METADATA = 0x07, 0x08, 0x0C
_OP_METADATA_INDEX, _OP_STATISTICS, _OP_FOOTER = 0x0D, 0x0B, 0x02
OP_MESSAGE = _OP_MESSAGE


# -- the MCAP summary -----------------------------------------------------------------------------

@dataclass(frozen=True)
class McapChannel:
    id: int
    topic: str
    schema: str
    message_encoding: str


@dataclass(frozen=True)
class McapChunk:
    """A chunk index entry: where the chunk and its message indexes are in the file."""

    start: int
    length: int
    message_index_offsets: dict[int, int]
    message_index_length: int
    compression: str


@dataclass
class McapSummary:
    path: Path
    size: int
    channels: dict[int, McapChannel] = field(default_factory=dict)
    message_counts: dict[int, int] = field(default_factory=dict)
    chunks: list[McapChunk] = field(default_factory=list)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    has_statistics: bool = False

    def channel_ids(self, topic: str) -> list[int]:
        return [c.id for c in self.channels.values() if c.topic == topic]

    def topic_counts(self) -> dict[str, int]:
        out: dict[str, int] = {}
        for cid, ch in self.channels.items():
            out[ch.topic] = out.get(ch.topic, 0) + self.message_counts.get(cid, 0)
        return out

    @property
    def message_count(self) -> int:
        return sum(self.message_counts.values())


class _Cursor:
    """Little-endian reads from a bytes-like object; every overrun is a ``BagReadError``."""

    __slots__ = ("buf", "pos", "end", "where")

    def __init__(self, buf: bytes | memoryview, where: str, pos: int = 0,
                 end: int | None = None) -> None:
        self.buf, self.pos, self.where = buf, pos, where
        self.end = len(buf) if end is None else end

    def _take(self, n: int) -> int:
        p = self.pos
        if n < 0 or p + n > self.end:
            raise BagReadError(f"{self.where} is corrupt: a record runs past its end "
                               f"(byte {p} + {n} > {self.end})")
        self.pos = p + n
        return p

    def u8(self) -> int:
        return self.buf[self._take(1)]

    def u16(self) -> int:
        v: int = struct.unpack_from("<H", self.buf, self._take(2))[0]
        return v

    def u32(self) -> int:
        v: int = struct.unpack_from("<I", self.buf, self._take(4))[0]
        return v

    def u64(self) -> int:
        v: int = struct.unpack_from("<Q", self.buf, self._take(8))[0]
        return v

    def raw(self, n: int) -> bytes | memoryview:
        p = self._take(n)
        return self.buf[p:p + n]

    def string(self) -> str:
        n = self.u32()
        try:
            return bytes(self.raw(n)).decode()
        except UnicodeDecodeError as err:
            raise BagReadError(f"{self.where} is corrupt: a string is not UTF-8") from err

    def string_map(self) -> dict[str, str]:
        n = self.u32()
        sub = _Cursor(self.buf, self.where, self.pos, self.pos + n)
        self._take(n)
        out = {}
        while sub.pos < sub.end:
            key = sub.string()
            out[key] = sub.string()
        return out

    def u16_u64_map(self) -> dict[int, int]:
        n = self.u32()
        p = self._take(n)
        if n % 10:
            raise BagReadError(f"{self.where} is corrupt: a map of {n} bytes")
        return {struct.unpack_from("<H", self.buf, p + i)[0]:
                struct.unpack_from("<Q", self.buf, p + i + 2)[0] for i in range(0, n, 10)}


def _read_at(f: IO[bytes], offset: int, n: int, where: str) -> bytes:
    f.seek(offset)
    data = f.read(n)
    if len(data) != n:
        raise BagReadError(f"{where} is truncated: {n} bytes expected at byte {offset}, "
                           f"{len(data)} found")
    return data


def _bag_of(mcap: Path) -> Path:
    """The rosbag2 folder of an ``.mcap`` file (rosbag2 names it after its folder), else the
    file: what to give ``unvail bag recover``."""
    return mcap.parent if mcap.stem == mcap.parent.name else mcap


def read_mcap_summary(path: str | Path, f: IO[bytes] | None = None) -> McapSummary:
    """The summary of an MCAP file: channels, message counts, chunk index, metadata records.

    Raises ``BagReadError`` naming the file if it is not MCAP, truncated (no footer: the
    writer did not close it), or has no summary/chunk index (a reader would have to scan it).
    """
    p = Path(path)
    where = f"MCAP file {p}"
    if f is None:
        try:
            with open(p, "rb") as fh:
                return read_mcap_summary(p, fh)
        except OSError as err:
            raise BagReadError(f"cannot read {where}: {err.strerror}") from err
    f.seek(0, 2)
    size = f.tell()
    head = _read_at(f, 0, min(size, 8), where)
    if head != MAGIC:
        raise BagReadError(f"{p} is not an MCAP file (it starts with {head[:8]!r}, not the "
                           "MCAP magic); give a rosbag2 folder with MCAP storage or its .mcap")
    if size < 2 * len(MAGIC) + _FOOTER_SIZE or \
            _read_at(f, size - len(MAGIC), len(MAGIC), where) != MAGIC:
        raise BagReadError(f"{where} is truncated: it does not end with an MCAP footer, so "
                           "its writer did not close it (killed while recording?); recover "
                           f"it with `unvail bag recover {_bag_of(p)}`")
    foot = _Cursor(_read_at(f, size - len(MAGIC) - _FOOTER_SIZE, _FOOTER_SIZE, where), where)
    if foot.u8() != _OP_FOOTER or foot.u64() != 20:
        raise BagReadError(f"{where} is corrupt: its footer record is damaged")
    summary_start = foot.u64()
    foot.u64()  # summary offset start
    summary_crc = foot.u32()
    end = size - len(MAGIC) - _FOOTER_SIZE
    if summary_start == 0:
        raise BagReadError(f"{where} has no summary section (no chunk index): it cannot be "
                           "read without scanning it whole; rewrite it with `unvail bag "
                           f"recover {_bag_of(p)}`")
    if not len(MAGIC) <= summary_start <= end:
        raise BagReadError(f"{where} is corrupt: summary offset {summary_start} is outside "
                           f"the file ({size} bytes)")
    block = _read_at(f, summary_start, end - summary_start, where)
    if summary_crc:
        tail = _read_at(f, end, 1 + 8 + 16, where)  # footer up to (not incl.) the crc
        if zlib.crc32(tail, zlib.crc32(block)) != summary_crc:
            raise BagReadError(f"{where} is corrupt: the summary section fails its CRC")
    out = McapSummary(path=p, size=size)
    schemas: dict[int, str] = {}
    pending_channels: list[tuple[int, int, str, str]] = []
    cur = _Cursor(block, where)
    seen: set[int] = set()
    while cur.pos < cur.end:
        op = cur.u8()
        seen.add(op)
        length = cur.u64()
        rec = _Cursor(block, f"{where} (summary record at byte {summary_start + cur.pos})",
                      cur.pos, cur.pos + length)
        cur._take(length)
        if op == _OP_SCHEMA:
            sid = rec.u16()
            schemas[sid] = rec.string()
        elif op == _OP_CHANNEL:
            cid, sid = rec.u16(), rec.u16()
            pending_channels.append((cid, sid, rec.string(), rec.string()))
        elif op == _OP_STATISTICS:
            rec.u64()
            rec.u16()
            for _ in range(4):
                rec.u32()
            rec.u64()
            rec.u64()
            out.message_counts = rec.u16_u64_map()
            out.has_statistics = True
        elif op == _OP_CHUNK_INDEX:
            rec.u64()
            rec.u64()
            start, length_ = rec.u64(), rec.u64()
            offsets = rec.u16_u64_map()
            mi_length = rec.u64()
            compression = rec.string()
            out.chunks.append(McapChunk(start, length_, offsets, mi_length, compression))
        elif op == _OP_METADATA_INDEX:
            offset, length_ = rec.u64(), rec.u64()
            name = rec.string()
            out.metadata[name] = _read_metadata_record(f, offset, length_, where)
    for cid, sid, topic, encoding in pending_channels:
        out.channels[cid] = McapChannel(cid, topic, schemas.get(sid, ""), encoding)
    if not out.chunks and out.message_count:
        raise BagReadError(f"{where} has messages but no chunk index in its summary; rewrite "
                           f"it with `unvail bag recover {_bag_of(p)}`")
    out.chunks.sort(key=lambda c: c.start)
    if not any(op == _OP_METADATA_INDEX for op in seen):
        out.metadata = _scan_metadata(f, summary_start, where)
    if not out.has_statistics:
        out.message_counts = _count_messages(f, out, where)
    return out


def _count_messages(f: IO[bytes], summary: McapSummary, where: str) -> dict[int, int]:
    """Per-channel message counts without a statistics record: from the chunks' message
    indexes, or by walking a chunk's records where it has none."""
    counts: dict[int, int] = {}
    for chunk in summary.chunks:
        if not chunk.message_index_offsets:
            _, offsets, _ = chunk_messages(f, chunk, tuple(summary.channels), where)
            for cid, o in offsets.items():
                counts[cid] = counts.get(cid, 0) + len(o)
            continue
        for cid, off in chunk.message_index_offsets.items():
            cur = _Cursor(_read_at(f, off, 1 + 8 + 2 + 4, where), where)
            if cur.u8() != _OP_MESSAGE_INDEX:
                raise BagReadError(f"{where} is corrupt: no message index at byte {off}")
            cur.u64()
            cur.u16()
            counts[cid] = counts.get(cid, 0) + cur.u32() // 16
    return counts


def _scan_metadata(f: IO[bytes], end: int, where: str) -> dict[str, dict[str, str]]:
    """Metadata records found by walking the data section's record headers (a file whose
    summary has no metadata index); chunks are skipped by their length, not read."""
    out: dict[str, dict[str, str]] = {}
    pos = len(MAGIC)
    while pos + 9 <= end:
        op, length = struct.unpack("<BQ", _read_at(f, pos, 9, where))
        if op == _OP_METADATA:
            cur = _Cursor(_read_at(f, pos + 9, length, where), where)
            name = cur.string()
            out[name] = cur.string_map()
        elif op == _OP_FOOTER or op == 0x0F:  # footer, or data end: the data section is over
            break
        pos += 9 + length
    return out


def _read_metadata_record(f: IO[bytes], offset: int, length: int,
                          where: str) -> dict[str, str]:
    cur = _Cursor(_read_at(f, offset, length, where), where)
    if cur.u8() != _OP_METADATA:
        raise BagReadError(f"{where} is corrupt: no metadata record at byte {offset}")
    cur.u64()
    cur.string()
    return cur.string_map()


# -- chunks ---------------------------------------------------------------------------------------

def _decompress(data: bytes | memoryview, compression: str, size: int, where: str) -> bytes:
    try:
        if compression == "zstd":
            try:
                from compression import zstd  # type: ignore[import-not-found]
            except ImportError:
                from backports import zstd
            out: bytes = zstd.decompress(bytes(data))
            return out
        if compression == "lz4":
            import lz4.frame

            out = lz4.frame.decompress(bytes(data))
            return out
    except ImportError as err:
        raise BagReadError(f"{where}: cannot decompress {compression} chunks ({err}); "
                           "install the module") from err
    except Exception as err:  # any decompressor failure means corrupt data
        raise BagReadError(f"{where} is corrupt: a {compression} chunk does not "
                           f"decompress ({err})") from err
    raise BagReadError(f"{where} uses chunk compression {compression!r}; supported: none, "
                       "zstd, lz4")


_INDEX_DTYPE = np.dtype([("log_time", "<u8"), ("offset", "<u8")])


def chunk_messages(f: IO[bytes], chunk: McapChunk, wanted: Sequence[int],
                    where: str) -> tuple[np.ndarray, dict[int, np.ndarray], int]:
    """One chunk: ``(records as uint8 array, {channel: offsets of its messages}, number of
    messages of all channels)``. Offsets are those of message records within ``records``,
    in file order."""
    chunk_end = chunk.start + chunk.length
    mi_start = min(chunk.message_index_offsets.values(), default=chunk_end)
    if mi_start == chunk_end:  # the usual layout: the message indexes follow the chunk
        view = memoryview(_read_at(f, chunk.start, chunk.length + chunk.message_index_length,
                                   where))
        mi_view, mi_base = view, chunk.start
    else:
        view = memoryview(_read_at(f, chunk.start, chunk.length, where))
        mi_view = memoryview(_read_at(f, mi_start, chunk.message_index_length, where))
        mi_base = mi_start
    cur = _Cursor(view, where, 0, chunk.length)
    if cur.u8() != _OP_CHUNK:
        raise BagReadError(f"{where} is corrupt: no chunk record at byte {chunk.start}")
    cur.u64()
    cur.u64()
    cur.u64()
    uncompressed_size = cur.u64()
    crc = cur.u32()
    compression = cur.string()
    records_length = cur.u64()
    records: bytes | memoryview = cur.raw(records_length)
    if compression:
        records = _decompress(records, compression, uncompressed_size, where)
    if len(records) != uncompressed_size:
        raise BagReadError(f"{where} is corrupt: chunk at byte {chunk.start} holds "
                           f"{len(records)} bytes, its header says {uncompressed_size}")
    if crc and zlib.crc32(records) != crc:
        raise BagReadError(f"{where} is corrupt: chunk at byte {chunk.start} fails its CRC")
    buf = np.frombuffer(records, dtype=np.uint8)
    offsets: dict[int, np.ndarray] = {}
    total = 0
    if chunk.message_index_offsets:
        for cid, off in chunk.message_index_offsets.items():
            mi = _Cursor(mi_view, where, off - mi_base)
            if mi.u8() != _OP_MESSAGE_INDEX:
                raise BagReadError(f"{where} is corrupt: no message index at byte {off}")
            mi.u64()
            if mi.u16() != cid:
                raise BagReadError(f"{where} is corrupt: message index at byte {off} is "
                                   "not for the channel the chunk index says")
            n = mi.u32()
            if n % 16:
                raise BagReadError(f"{where} is corrupt: message index at byte {off}")
            total += n // 16
            if cid in wanted:
                p = mi._take(n)
                entries = np.frombuffer(mi_view[p:p + n], dtype=_INDEX_DTYPE)
                o = entries["offset"].astype(np.int64)
                if o.size > 1 and np.any(o[1:] < o[:-1]):
                    o = np.sort(o)
                offsets[cid] = o
    else:  # no message index: walk the chunk's records (slower, still correct)
        found: dict[int, list[int]] = {cid: [] for cid in wanted}
        pos, end = 0, len(records)
        unpack = struct.unpack_from
        while pos < end:
            if pos + 9 > end:
                raise BagReadError(f"{where} is corrupt: a record in the chunk at byte "
                                   f"{chunk.start} is cut short")
            op, length = unpack("<BQ", records, pos)
            if op == _OP_MESSAGE:
                total += 1
                cid = unpack("<H", records, pos + 9)[0]
                if cid in found:
                    found[cid].append(pos)
            pos += 9 + length
        offsets = {cid: np.array(v, dtype=np.int64) for cid, v in found.items() if v}
    return buf, offsets, total
