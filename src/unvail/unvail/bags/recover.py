"""Torn bags: rewrite a bag whose writer was killed into a closed, indexed rosbag2/MCAP bag.

A writer killed mid-run (``kill -9`` of a recorder, a crash) leaves an ``.mcap`` without its
summary, index and footer, and no ``metadata.yaml``: readers that need the index refuse it.
What it does hold is every chunk the writer had flushed (rosbags writes a chunk of ~1 MiB at
a time, schemas and channels inside the first chunks), then possibly a torn last record.

``recover_bag`` walks the data section record by record, from the start:

- every complete chunk is kept (decompressed if it is, its CRC checked when it has one);
- a torn last chunk: when it is uncompressed, the message records that lie whole inside the
  part on disk are kept too (they are the bytes the writer wrote; a cut record is dropped);
  a compressed torn chunk cannot be decoded and is dropped whole. Either way the chunk's
  header, when it is on disk, tells which log times the chunk covered, so the report gives
  the time range lost with it;
- messages the writer still held in memory (its open chunk) were never written: nothing can
  count them; the report says so.

The messages are written again, in file order with their log times, by ``BagWriter`` (the
same writer as every bag of this project: rosbag2 version 9, message definitions inside, a
summary with chunk and message indexes, statistics and ``metadata.yaml``). The bag's
``custom_data`` (the scenario) is written by rosbag2 only when a bag is closed, so a torn bag
normally has none: it is taken from a ``rosbag2`` metadata record if the file has one (a
writer killed while closing), else from ``metadata.yaml`` if present, else from the caller
(``custom_data=``: ``unvail bag recover --config``, or ``unvail launch``, which knows it).
``unvail.recovered`` in ``custom_data`` says the bag was recovered and what was lost.

In place (the default) the recovered ``.mcap`` replaces the torn one by one atomic rename,
the torn original is kept beside it as ``<name>.mcap.torn``, and ``metadata.yaml`` is
written; ``out=`` writes a new bag folder and leaves the original alone.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import struct
import zlib
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

from .errors import BagError, BagExistsError, BagReadError
from .mcap import MAGIC

__all__ = ["RecoveryReport", "recover_bag", "scan_mcap", "TornScan", "RECOVERED_KEY",
           "torn_mcap_file"]

#: ``custom_data`` key of a recovered bag: JSON of what was kept and lost.
RECOVERED_KEY = "unvail.recovered"

_OP_HEADER, _OP_FOOTER, _OP_SCHEMA, _OP_CHANNEL = 0x01, 0x02, 0x03, 0x04
_OP_MESSAGE, _OP_CHUNK, _OP_METADATA, _OP_DATA_END = 0x05, 0x06, 0x0C, 0x0F
_MAX_OP = 0x10
_U16, _U32, _U64 = struct.Struct("<H"), struct.Struct("<I"), struct.Struct("<Q")
_REC = struct.Struct("<BQ")
_MSG = struct.Struct("<HIQQ")
_CHUNK_HEAD = struct.Struct("<QQQI")  # start time, end time, uncompressed size, crc
_READ_BLOCK = 1 << 24


class _Short(Exception):
    """A record's fields run past the bytes available."""


def _string(buf: bytes | memoryview, pos: int, end: int) -> tuple[str, int]:
    if pos + 4 > end:
        raise _Short
    n = _U32.unpack_from(buf, pos)[0]
    pos += 4
    if pos + n > end:
        raise _Short
    return bytes(buf[pos:pos + n]).decode("utf-8", errors="replace"), pos + n


def _string_map(buf: bytes | memoryview, pos: int, end: int) -> tuple[dict[str, str], int]:
    if pos + 4 > end:
        raise _Short
    n = _U32.unpack_from(buf, pos)[0]
    pos += 4
    stop = pos + n
    if stop > end:
        raise _Short
    out = {}
    while pos < stop:
        key, pos = _string(buf, pos, stop)
        out[key], pos = _string(buf, pos, stop)
    return out, stop


@dataclass
class _Schema:
    name: str
    encoding: str
    data: bytes


@dataclass
class _Channel:
    id: int
    schema_id: int
    topic: str
    message_encoding: str
    metadata: dict[str, str]


@dataclass
class TornScan:
    """What the data section of an MCAP file holds, read record by record."""

    path: Path
    size: int
    closed: bool = False           # a footer with the magic after it: nothing is torn
    schemas: dict[int, _Schema] = field(default_factory=dict)
    channels: dict[int, _Channel] = field(default_factory=dict)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    complete_chunks: int = 0
    bad_chunks: int = 0            # complete on disk, but failing CRC or decoding
    torn_at: int | None = None     # byte where the readable data section ends
    torn_chunk: bool = False       # the tail is a chunk cut short
    torn_chunk_compression: str = ""
    torn_chunk_times: tuple[int, int] | None = None  # log times the torn chunk covered
    salvaged: int = 0              # whole messages taken from the torn chunk
    salvaged_bytes: int = 0        # bytes of the torn chunk's records that were whole
    unknown_channel: int = 0       # messages of a channel whose record was lost
    data_end: bool = False         # the data section ended properly (killed while closing)

    @property
    def lost_bytes(self) -> int:
        """Bytes on disk after the last whole record kept."""
        if self.torn_at is None:
            return 0
        return max(0, self.size - self.torn_at - self.salvaged_bytes)


def _records(buf: bytes | memoryview, end: int) -> Iterator[tuple[int, int, int, bool]]:
    """``(op, body start, body end, whole)`` of the records in ``buf[:end]``; the last one
    may be cut (``whole`` false, body end = ``end``)."""
    pos = 0
    while pos < end:
        if pos + 9 > end:
            yield 0, pos, end, False
            return
        op, length = _REC.unpack_from(buf, pos)
        body = pos + 9
        if body + length > end:
            yield op, body, end, False
            return
        yield op, body, body + length, True
        pos = body + length


def _read_schema(buf: bytes | memoryview, pos: int, end: int) -> tuple[int, _Schema]:
    if pos + 2 > end:
        raise _Short
    sid = _U16.unpack_from(buf, pos)[0]
    name, pos = _string(buf, pos + 2, end)
    encoding, pos = _string(buf, pos, end)
    if pos + 4 > end:
        raise _Short
    n = _U32.unpack_from(buf, pos)[0]
    if pos + 4 + n > end:
        raise _Short
    return sid, _Schema(name, encoding, bytes(buf[pos + 4:pos + 4 + n]))


def _read_channel(buf: bytes | memoryview, pos: int, end: int) -> _Channel:
    if pos + 4 > end:
        raise _Short
    cid, sid = struct.unpack_from("<HH", buf, pos)
    topic, pos = _string(buf, pos + 4, end)
    encoding, pos = _string(buf, pos, end)
    meta, pos = _string_map(buf, pos, end)
    return _Channel(cid, sid, topic, encoding, meta)


Message = tuple[int, int, bytes | memoryview]  # channel id, log time, data


def _inner(scan: TornScan, buf: bytes | memoryview, end: int, torn: bool) -> list[Message]:
    """The schemas, channels and messages of a chunk's records (``torn``: the records are
    cut at ``end``; whole records before the cut are taken, the cut one is not)."""
    out: list[Message] = []
    for op, pos, stop, whole in _records(buf, end):
        if not whole:
            if not torn:
                raise _Short
            break
        if torn:
            scan.salvaged_bytes = stop
        if op == _OP_SCHEMA:
            sid, schema = _read_schema(buf, pos, stop)
            scan.schemas[sid] = schema
        elif op == _OP_CHANNEL:
            ch = _read_channel(buf, pos, stop)
            scan.channels[ch.id] = ch
        elif op == _OP_MESSAGE:
            if pos + _MSG.size > stop:
                raise _Short
            cid, _seq, log_time, _pub = _MSG.unpack_from(buf, pos)
            out.append((cid, log_time, buf[pos + _MSG.size:stop]))
    return out


def _chunk(scan: TornScan, buf: bytes | memoryview, pos: int, end: int,
           whole: bool) -> list[Message] | None:
    """A chunk record's messages; ``None`` if it cannot be decoded (bad CRC, compression,
    or too short to tell)."""
    if pos + _CHUNK_HEAD.size > end:
        return None
    start_t, end_t, size, crc = _CHUNK_HEAD.unpack_from(buf, pos)
    try:
        compression, p = _string(buf, pos + _CHUNK_HEAD.size, end)
    except _Short:
        return None
    if not whole:
        scan.torn_chunk_times = (start_t, end_t)
        scan.torn_chunk_compression = compression
    if p + 8 > end:
        return None
    n = _U64.unpack_from(buf, p)[0]
    data = buf[p + 8:min(p + 8 + n, end)]
    if whole:
        if len(data) != n or p + 8 + n != end:
            return None
        try:
            records = _decompress(bytes(data), compression) if compression else data
        except BagError:
            return None
        if len(records) != size or (crc and zlib.crc32(records) != crc):
            return None
        try:
            return _inner(scan, records, len(records), torn=False)
        except (_Short, UnicodeDecodeError):
            return None
    if compression:
        return None
    try:
        messages = _inner(scan, data, len(data), torn=True)
    except _Short:
        return None
    if scan.salvaged_bytes:
        scan.salvaged_bytes += 9 + p + 8  # the chunk's record and header fields before them
    return messages


def _decompress(data: bytes, compression: str) -> bytes:
    try:
        if compression == "zstd":
            try:
                from compression import zstd  # type: ignore[import-not-found]
            except ImportError:
                from backports import zstd
            return bytes(zstd.decompress(data))
        if compression == "lz4":
            import lz4.frame

            return bytes(lz4.frame.decompress(data))
    except Exception as err:
        raise BagError(f"a {compression} chunk does not decompress: {err}") from err
    raise BagError(f"unknown chunk compression {compression!r}")


def scan_mcap(path: Path, on_messages: Any = None, *, skim: bool = False) -> TornScan:
    """Read ``path``'s data section up to its end or its first unreadable byte, one record
    at a time; hand each chunk's messages to ``on_messages(scan, messages)`` in file order.
    ``skim``: complete chunks are counted by their headers, not read (the torn tail still
    is): what was lost, and the metadata records, without decoding the whole file."""
    size = path.stat().st_size
    scan = TornScan(path=path, size=size)
    with path.open("rb") as f:
        head = f.read(len(MAGIC))
        if head != MAGIC and size < len(MAGIC) and MAGIC.startswith(head):
            # killed before even its magic reached the file: a bag that holds nothing
            scan.torn_at = 0   # (lost_bytes: the size)
            return scan
        if head != MAGIC:
            raise BagReadError(f"{path} is not an MCAP file (no MCAP magic at its start)")
        if size >= 2 * len(MAGIC) + 9:
            f.seek(size - len(MAGIC))
            scan.closed = f.read(len(MAGIC)) == MAGIC
        pos = len(MAGIC)
        while True:
            f.seek(pos)
            head = f.read(9)
            if len(head) < 9:
                if head or not scan.closed:
                    scan.torn_at = pos if pos < size else None
                break
            op, length = _REC.unpack_from(head, 0)
            if op == 0 or op > _MAX_OP:
                scan.torn_at = pos  # not a record: garbage or zeros after a crash
                break
            if op in (_OP_DATA_END, _OP_FOOTER):
                scan.data_end = True
                break
            whole = pos + 9 + length <= size
            if skim and whole and op == _OP_CHUNK:
                scan.complete_chunks += 1
            elif op in (_OP_CHUNK, _OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE, _OP_METADATA):
                body = _read_body(f, pos + 9, length, size)
                messages = _top_record(scan, op, body, whole)
                if messages and on_messages is not None:
                    on_messages(scan, messages)
            if not whole:
                scan.torn_at = pos
                break
            pos += 9 + length
    return scan


def _read_body(f: IO[bytes], at: int, length: int, size: int) -> bytes:
    f.seek(at)
    return f.read(min(length, size - at))


def _top_record(scan: TornScan, op: int, body: bytes, whole: bool) -> list[Message]:
    end = len(body)
    try:
        if op == _OP_CHUNK:
            messages = _chunk(scan, body, 0, end, whole)
            if whole:
                if messages is None:
                    scan.bad_chunks += 1
                    return []
                scan.complete_chunks += 1
                return messages
            scan.torn_chunk = True
            scan.salvaged = len(messages or [])
            return messages or []
        if not whole:
            return []
        if op == _OP_SCHEMA:
            sid, schema = _read_schema(body, 0, end)
            scan.schemas[sid] = schema
        elif op == _OP_CHANNEL:
            ch = _read_channel(body, 0, end)
            scan.channels[ch.id] = ch
        elif op == _OP_MESSAGE:
            cid, _seq, log_time, _pub = _MSG.unpack_from(body, 0)
            return [(cid, log_time, body[_MSG.size:])]
        elif op == _OP_METADATA:
            name, p = _string(body, 0, end)
            scan.metadata[name], _ = _string_map(body, p, end)
    except (_Short, struct.error):
        pass
    return []


# -- the report -----------------------------------------------------------------------------------

def _seconds(ns: int) -> str:
    return f"{ns / 1e9:.3f} s"


@dataclass
class RecoveryReport:
    """What a recovery kept and lost."""

    bag: Path
    source: Path
    torn_original: Path | None
    messages: int
    per_topic: dict[str, int]
    first_ns: int | None
    last_ns: int | None
    complete_chunks: int
    salvaged: int
    lost_bytes: int
    lost_range: tuple[int, int] | None
    bad_chunks: int
    unknown_channel: int
    custom_data_source: str
    data_end: bool = False
    already_closed: bool = False

    def summary_line(self) -> str:
        kept = (f"kept {self.messages} messages on {len(self.per_topic)} topics"
                + (f", log times {_seconds(self.first_ns)} .. {_seconds(self.last_ns)}"
                   if self.first_ns is not None and self.last_ns is not None else ""))
        parts = [kept, f"{self.complete_chunks} complete chunks"]
        if self.salvaged:
            parts.append(f"{self.salvaged} whole messages from the torn last chunk")
        if self.data_end:
            parts.append("nothing lost (the writer died while closing the bag)")
        else:
            lost = f"lost: {self.lost_bytes} bytes of torn tail"
            if self.lost_range is not None:
                lo = max(self.lost_range[0], (self.last_ns or 0))
                lost += f" (the torn chunk's messages after {_seconds(lo)}, up to " \
                        f"{_seconds(self.lost_range[1])})"
            parts.append(lost + ", and the messages the writer still held in memory (after "
                         "the last kept log time; never written, so not countable)")
        if self.bad_chunks:
            parts.append(f"{self.bad_chunks} corrupt chunks skipped")
        if self.unknown_channel:
            parts.append(f"{self.unknown_channel} messages of channels whose definition was "
                         "lost")
        return "; ".join(parts)

    def as_dict(self) -> dict[str, Any]:
        return {"messages": self.messages, "first_log_time_ns": self.first_ns,
                "last_log_time_ns": self.last_ns, "complete_chunks": self.complete_chunks,
                "salvaged_from_torn_chunk": self.salvaged, "lost_bytes": self.lost_bytes,
                "lost_log_time_range_ns": list(self.lost_range) if self.lost_range else None,
                "corrupt_chunks": self.bad_chunks,
                "messages_without_channel": self.unknown_channel}


# -- recovery -------------------------------------------------------------------------------------

def torn_mcap_file(bag: Path) -> Path:
    """The one ``.mcap`` file of a bag folder (or ``bag`` itself if it is a file)."""
    if bag.is_file():
        return bag
    if not bag.is_dir():
        raise BagReadError(f"bag {bag} does not exist; give a bag folder or an .mcap file")
    files = sorted(p for p in bag.glob("*.mcap") if p.is_file())
    if not files:
        raise BagReadError(f"bag folder {bag} has no .mcap file to recover")
    if len(files) > 1:
        raise BagReadError(f"bag folder {bag} has {len(files)} .mcap files; recover one at a "
                           f"time: `unvail bag recover {files[0]} --out DIR`")
    return files[0]


def _custom_data_from(scan: TornScan, bag: Path) -> tuple[dict[str, str], str]:
    text = scan.metadata.get("rosbag2", {}).get("serialized_metadata")
    if text:
        import yaml

        with contextlib.suppress(yaml.YAMLError, AttributeError):
            info = yaml.safe_load(text) or {}
            data = info.get("custom_data") or {}
            if data:
                return {str(k): str(v) for k, v in data.items()}, "the bag's rosbag2 record"
    meta = bag / "metadata.yaml" if bag.is_dir() else None
    if meta is not None and meta.is_file():
        import yaml

        with contextlib.suppress(yaml.YAMLError, AttributeError, KeyError, TypeError, OSError):
            info = yaml.safe_load(meta.read_text())["rosbag2_bagfile_information"]
            data = info.get("custom_data") or {}
            if data:
                return {str(k): str(v) for k, v in data.items()}, "metadata.yaml"
    return {}, ""


def _qos_of(channel: _Channel) -> list[Any]:
    text = channel.metadata.get("offered_qos_profiles", "")
    if not text:
        return []
    try:
        from rosbags.rosbag2.metadata import parse_qos

        return list(parse_qos(text))
    except Exception:  # a QoS text rosbags cannot parse: record the topic without it
        return []


def recover_bag(bag: str | Path, out: str | Path | None = None, *,
                custom_data: Mapping[str, str] | None = None) -> RecoveryReport:
    """Rewrite the torn bag ``bag`` (a rosbag2 folder or its ``.mcap``) as a closed bag.

    ``out`` None: in place (the torn file kept as ``<name>.mcap.torn``); else a new bag folder
    ``out``. ``custom_data`` is used when the bag does not carry its own (see the module
    docstring). A bag that is closed already is left as it is (``already_closed``).
    """
    from .writer import BagWriter

    src_bag = Path(bag)
    mcap = torn_mcap_file(src_bag)
    folder = mcap.parent if src_bag.is_file() else src_bag
    pre = scan_mcap(mcap, skim=True)  # what was lost, metadata records
    if pre.closed and pre.torn_at is None and out is None:
        from .mcap import read_mcap_summary

        with contextlib.suppress(BagReadError):
            s = read_mcap_summary(mcap)
            return RecoveryReport(src_bag, mcap, None, s.message_count, s.topic_counts(),
                                  None, None, len(s.chunks), 0, 0, None, 0, 0, "",
                                  already_closed=True)
    data, data_source = _custom_data_from(pre, folder)
    if not data and custom_data:
        data, data_source = dict(custom_data), "the caller"
    if out is not None:
        target = Path(out)
        if target.exists():
            raise BagExistsError(f"--out {target} exists; bags are never overwritten: remove "
                                 "it or choose another path")
        work = target
    else:
        work = folder.parent / f".{folder.name}.recovering"
        if work.exists():
            shutil.rmtree(work)
        work = work / mcap.stem  # rosbags names the file <folder name>.mcap
    report_topics: dict[str, int] = {}
    writer = None
    try:
        note = {"chunks": pre.complete_chunks, "salvaged_from_torn_chunk": pre.salvaged,
                "lost_bytes": pre.lost_bytes,
                "lost_log_time_range_ns": list(pre.torn_chunk_times or ()) or None,
                "source": mcap.name}
        writer = BagWriter(work, custom_data={**data, RECOVERED_KEY: json.dumps(
            note, sort_keys=True)})
        conns: dict[int, Any] = {}
        first_last = [None, None]  # type: list[int | None]
        unknown = [0]

        def on_messages(scan: TornScan, messages: list[Message]) -> None:
            write = writer.write
            for cid, log_time, payload in messages:
                conn = conns.get(cid)
                if conn is None:
                    ch = scan.channels.get(cid)
                    if ch is None:
                        unknown[0] += 1
                        continue
                    schema = scan.schemas.get(ch.schema_id)
                    msgtype = schema.name if schema is not None else ""
                    conn = conns[cid] = writer.add_topic(ch.topic, msgtype, _qos_of(ch))
                    report_topics.setdefault(ch.topic, 0)
                write(conn, log_time, bytes(payload))
                report_topics[conn.topic] += 1
                if first_last[0] is None or log_time < first_last[0]:
                    first_last[0] = log_time
                if first_last[1] is None or log_time > first_last[1]:
                    first_last[1] = log_time

        scan = scan_mcap(mcap, on_messages)
        scan.unknown_channel = unknown[0]
        for cid, ch in sorted(scan.channels.items()):  # topics without a message kept
            if cid not in conns and ch.topic not in writer.connections:
                schema = scan.schemas.get(ch.schema_id)
                conns[cid] = writer.add_topic(ch.topic, schema.name if schema else "",
                                              _qos_of(ch))
        report = RecoveryReport(
            bag=Path(out) if out is not None else src_bag, source=mcap, torn_original=None,
            messages=sum(report_topics.values()), per_topic=report_topics,
            first_ns=first_last[0], last_ns=first_last[1],
            complete_chunks=scan.complete_chunks, salvaged=scan.salvaged,
            lost_bytes=scan.lost_bytes, lost_range=scan.torn_chunk_times,
            bad_chunks=scan.bad_chunks, unknown_channel=scan.unknown_channel,
            custom_data_source=data_source, data_end=scan.data_end)
        writer.close()
    except BaseException:
        if writer is not None:
            writer.close()
        shutil.rmtree(work if out is not None else work.parent, ignore_errors=True)
        raise
    if out is None:
        torn = mcap.with_name(mcap.name + ".torn")
        if torn.exists():
            raise BagExistsError(f"{torn} exists (an earlier recovery's original); move it "
                                 "away first")
        os.link(mcap, torn)                       # the original stays, under a new name
        new_mcap = work / f"{work.name}.mcap"
        os.replace(new_mcap, mcap)                # one atomic step: torn -> recovered
        if src_bag.is_dir() or mcap.stem == folder.name:  # a rosbag2 folder
            os.replace(work / "metadata.yaml", folder / "metadata.yaml")
        shutil.rmtree(work.parent, ignore_errors=True)
        report.torn_original = torn
        _fsync_dir(folder)
    return report


def _fsync_dir(path: Path) -> None:
    with contextlib.suppress(OSError):
        fd = os.open(path, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
