"""Bags -> behavioural-cloning data sets: one sample per event, streamed, decoded with numpy.

A sample joins, by ``(run, frame, event)``, two protocol records of the event:

- ``/x2/scheduling`` (step 2, the observation): every UE's queue length and sector;
- ``/uav/relay`` (steps 3-6, the decision): the chosen UE, the move, the active UE and the UAV's
  sector before the move.

Reading skips everything else at the storage level: the MCAP summary gives every chunk's place
and its per-channel message indexes, so only those two channels' message offsets are looked at;
their values sit at a fixed byte offset of each record (``RecordCodec.data_offset``) and are
gathered for a whole chunk at once with numpy. Memory holds one chunk and one bag's columns,
never a list of messages; the output arrays are preallocated from the summary's message counts.

With ``label="expert"`` the action is not the recorded one but the expert's decision on the
recorded state (``expert_labels``: the expert rule of SPEC.md, vectorised, with the bag's
scenario thresholds; the move by the movement rule from the UAV's sector before the move).
That is how DAgger labels the states a learner visited; the provenance says so and counts how
often the recorded decision already was the expert's.

The scenario (UE count, queue limit, sectors, seed) comes from the bag's ``custom_data``
(``unvail.scenario``, see ``unvail.bag``), or from ``scenario=`` for a bag recorded by other tools.
"""

from __future__ import annotations

import hashlib
import struct
import zlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import numpy as np

from unvail_model import __version__
from unvail_model.config import ScenarioConfig
from unvail_model.samples import FORMAT_VERSION, DatasetError, Samples, save_samples
from unvail_ros import topics
from unvail_ros.codec import RecordCodec

from .bag import ENGINE_KEY, SCENARIO_KEY, VERSION_KEY, BagError, scenario_from_custom_data

__all__ = [
    "BagReadError",
    "BagContentError",
    "OutputExistsError",
    "McapChannel",
    "McapChunk",
    "McapSummary",
    "read_mcap_summary",
    "bag_files",
    "bag_custom_data_of",
    "samples_from_bags",
    "convert_bags",
    "FEATURE_LAYOUT",
    "LABELS",
    "expert_labels",
    "relabel_with_expert",
    "perturbed_states",
]

#: What a sample's action (``ue``, ``move``) can be: ``recorded``, the decision in the bag
#: (``/uav/relay``); ``expert``, the expert's decision on the recorded state (DAgger: the
#: states a learner visited, labelled by the demonstrator).
LABELS = ("recorded", "expert")

MAGIC = b"\x89MCAP0\r\n"
_FOOTER_SIZE = 1 + 8 + 20   # opcode, record length, (summary start, summary offset start, crc)
_MESSAGE_HEADER = 1 + 8 + 2 + 4 + 8 + 8  # opcode, length, channel, sequence, log/publish time

# MCAP opcodes used here
_OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE, _OP_CHUNK = 0x03, 0x04, 0x05, 0x06
_OP_MESSAGE_INDEX, _OP_CHUNK_INDEX, _OP_METADATA = 0x07, 0x08, 0x0C
_OP_METADATA_INDEX, _OP_STATISTICS, _OP_FOOTER = 0x0D, 0x0B, 0x02

#: Where each array of a converted data set comes from (stored in its provenance).
FEATURE_LAYOUT: dict[str, str] = {
    "queue_lengths": "int16[n, N]: /x2/scheduling queue_length_<i>, every UE's queue after "
                     "the event's arrivals (step 2 observation)",
    "ue_sectors": "int8[n, N]: /x2/scheduling sector_<i>",
    "active_ue": "int8[n]: /uav/relay active_ue, the UE served at the previous event, -1 at a "
                 "run's first event",
    "uav_sector": "int8[n]: /uav/relay uav_sector_before, the UAV's sector before the move",
    "ue": "int8[n]: /uav/relay ue, the chosen UE (the label)",
    "move": "int8[n]: /uav/relay move (0 ccw, 1 cw, 2 hover)",
    "run": "int32[n]", "frame": "int32[n]", "event": "int32[n]: event index within the run",
    "join": "/x2/scheduling and /uav/relay records joined on (run, frame, event)",
}


class BagReadError(BagError):
    """A bag file cannot be read: missing, truncated, corrupt, or not MCAP."""


class BagContentError(BagError):
    """A bag reads, but does not hold what a data set needs (topics, layout, scenario)."""


class OutputExistsError(DatasetError, FileExistsError):
    """The output data set exists and ``force`` was not given."""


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
        return struct.unpack_from("<H", self.buf, self._take(2))[0]

    def u32(self) -> int:
        return struct.unpack_from("<I", self.buf, self._take(4))[0]

    def u64(self) -> int:
        return struct.unpack_from("<Q", self.buf, self._take(8))[0]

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
                           "its writer did not close it (killed while recording?); record it "
                           "again, or try `mcap recover` on it")
    foot = _Cursor(_read_at(f, size - len(MAGIC) - _FOOTER_SIZE, _FOOTER_SIZE, where), where)
    if foot.u8() != _OP_FOOTER or foot.u64() != 20:
        raise BagReadError(f"{where} is corrupt: its footer record is damaged")
    summary_start = foot.u64()
    foot.u64()  # summary offset start
    summary_crc = foot.u32()
    end = size - len(MAGIC) - _FOOTER_SIZE
    if summary_start == 0:
        raise BagReadError(f"{where} has no summary section (no chunk index): it cannot be "
                           "read without scanning it whole; rewrite it with `mcap recover`")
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
                           "it with `mcap recover`")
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
            _, offsets, _ = _chunk_messages(f, chunk, tuple(summary.channels), where)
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
            return zstd.decompress(bytes(data))
        if compression == "lz4":
            import lz4.frame

            return lz4.frame.decompress(bytes(data))
    except ImportError as err:
        raise BagReadError(f"{where}: cannot decompress {compression} chunks ({err}); "
                           "install the module") from err
    except Exception as err:  # any decompressor failure means corrupt data
        raise BagReadError(f"{where} is corrupt: a {compression} chunk does not "
                           f"decompress ({err})") from err
    raise BagReadError(f"{where} uses chunk compression {compression!r}; supported: none, "
                       "zstd, lz4")


_INDEX_DTYPE = np.dtype([("log_time", "<u8"), ("offset", "<u8")])


def _chunk_messages(f: IO[bytes], chunk: McapChunk, wanted: Sequence[int],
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


class _Layout:
    """Where a record topic's values sit, and a check that messages have its layout."""

    def __init__(self, record: topics.Record, columns: int) -> None:
        codec = RecordCodec(record)
        self.topic = record.topic
        self.record_length = _MESSAGE_HEADER - 9 + codec.size  # the MCAP record's length field
        self.data_at = _MESSAGE_HEADER + codec.data_offset
        self.prefix = np.frombuffer(codec.encode([0.0] * codec.n)[:codec.data_offset],
                                    dtype=np.uint8)
        self.columns = columns
        self._cols = np.arange(8 * columns)
        self._prefix_cols = np.arange(len(self.prefix))

    def values(self, buf: np.ndarray, offsets: np.ndarray, where: str) -> np.ndarray:
        """``(m, columns)`` float64: the first ``columns`` values of every message."""
        if int(offsets.min()) < 0 or int(offsets.max()) + 9 > buf.size:
            raise BagReadError(f"{where} is corrupt: a {self.topic} message index points "
                               "outside its chunk")
        ops = buf[offsets]
        lengths = buf[offsets[:, None] + np.arange(1, 9)].view("<u8")[:, 0].astype(np.int64)
        # A payload that crossed DDS between processes may carry up to 3 padding bytes.
        extra = lengths - self.record_length
        bad = (ops != _OP_MESSAGE) | (extra < 0) | (extra > 3)
        if bad.any():
            i = int(np.argmax(bad))
            if ops[i] != _OP_MESSAGE:
                raise BagReadError(f"{where} is corrupt: a {self.topic} message index does "
                                   "not point at a message record")
            raise BagContentError(
                f"{where}: a {self.topic} message ({int(lengths[i]) - 22} bytes) does not "
                f"have the layout of this scenario's {self.topic} records "
                f"({self.record_length - 22} bytes): a different UE count, or not a record "
                "of this project")
        if int((offsets + lengths).max()) + 9 > buf.size:
            raise BagReadError(f"{where} is corrupt: a {self.topic} message runs past its "
                               "chunk")
        ends = offsets[[0, -1]]
        head = buf[ends[:, None] + (_MESSAGE_HEADER + self._prefix_cols)]
        if not np.array_equal(head, np.broadcast_to(self.prefix, head.shape)):
            raise BagContentError(f"{where}: {self.topic} messages do not have the field "
                                  f"layout {self.topic} records have here (their label or "
                                  "dimensions differ)")
        raw = buf[offsets[:, None] + (self.data_at + self._cols)]
        return raw.view("<f8")


# -- bags -----------------------------------------------------------------------------------------

def bag_files(bag: str | Path) -> list[Path]:
    """The ``.mcap`` files of a bag: a rosbag2 folder (``metadata.yaml`` lists them) or one
    ``.mcap`` file."""
    p = Path(bag)
    if not p.exists():
        raise BagReadError(f"bag {p} does not exist; give a bag folder (with metadata.yaml) "
                           "or an .mcap file")
    if p.is_file():
        return [p]
    meta = p / "metadata.yaml"
    if meta.is_file():
        info = _metadata_yaml(meta)
        storage = info.get("storage_identifier", "mcap")
        if storage != "mcap":
            raise BagReadError(f"bag {p} uses storage {storage!r}; only MCAP bags are read "
                               "(record with unvail, or `ros2 bag record -s mcap`)")
        names = info.get("relative_file_paths") or []
        files = [p / str(n) for n in names]
        missing = [f for f in files if not f.is_file()]
        if missing:
            raise BagReadError(f"bag {p}: metadata.yaml lists {missing[0].name}, which is "
                               "missing")
        if files:
            return files
    files = sorted(p.glob("*.mcap"))
    if not files:
        raise BagReadError(f"bag folder {p} has no .mcap file"
                           + ("" if meta.is_file() else " and no metadata.yaml"))
    return files


def _yaml_load(text: str) -> Any:
    """``yaml.safe_load`` with libyaml's parser when present (a bag's metadata.yaml takes
    ~0.5 s with the pure-Python one, longer than converting 200 000 messages)."""
    import yaml

    return yaml.load(text, Loader=getattr(yaml, "CSafeLoader", yaml.SafeLoader))


def _metadata_yaml(path: Path) -> dict[str, Any]:
    import yaml

    try:
        doc = _yaml_load(path.read_text(encoding="utf-8"))
        info = doc["rosbag2_bagfile_information"]
        if not isinstance(info, dict):
            raise TypeError("not a mapping")
        return info
    except (OSError, yaml.YAMLError, KeyError, TypeError) as err:
        raise BagReadError(f"{path} is not a rosbag2 metadata.yaml ({err})") from err


def bag_custom_data_of(bag: str | Path, summaries: Sequence[McapSummary] = ()) -> dict[str, str]:
    """A bag's ``custom_data``: from ``metadata.yaml``, else from the ``rosbag2`` metadata
    record inside its first ``.mcap`` (rosbag2 writes the same YAML there)."""
    import yaml

    p = Path(bag)
    meta = p / "metadata.yaml"
    if p.is_dir() and meta.is_file():
        return {str(k): str(v) for k, v in
                (_metadata_yaml(meta).get("custom_data") or {}).items()}
    for s in summaries:
        text = s.metadata.get("rosbag2", {}).get("serialized_metadata")
        if text:
            try:
                info = _yaml_load(text) or {}
                data = info.get("custom_data") or {}
            except (yaml.YAMLError, AttributeError) as err:
                raise BagReadError(f"{s.path}: its rosbag2 metadata record is not YAML "
                                   f"({err})") from err
            return {str(k): str(v) for k, v in data.items()}
    return {}


@dataclass
class _Bag:
    path: Path
    files: list[Path]
    summaries: list[McapSummary]
    scenario: ScenarioConfig
    custom_data: dict[str, str]
    x2_count: int
    relay_count: int

    @property
    def message_count(self) -> int:
        return sum(s.message_count for s in self.summaries)

    def provenance(self) -> dict[str, Any]:
        counts: dict[str, int] = {}
        for s in self.summaries:
            for t, n in s.topic_counts().items():
                counts[t] = counts.get(t, 0) + n
        meta = self.path / "metadata.yaml"
        return {
            "path": str(self.path.resolve()),
            "files": [{"name": f.name, "bytes": s.size}
                      for f, s in zip(self.files, self.summaries, strict=True)],
            "metadata_sha256": (hashlib.sha256(meta.read_bytes()).hexdigest()
                                if self.path.is_dir() and meta.is_file() else None),
            "message_count": self.message_count,
            "topic_message_counts": dict(sorted(counts.items())),
            "engine": self.custom_data.get(ENGINE_KEY),
            "recorded_by_version": self.custom_data.get(VERSION_KEY),
            "scenario_from": "bag" if SCENARIO_KEY in self.custom_data else "argument",
            "scenario": self.scenario.to_parameters(),
            "seed": self.scenario.seed,
        }


def _open_bag(bag: str | Path, scenario: ScenarioConfig | None) -> _Bag:
    p = Path(bag)
    files = bag_files(p)
    summaries = [read_mcap_summary(f) for f in files]
    custom = bag_custom_data_of(p, summaries)
    recorded = scenario_from_custom_data(custom, f"bag {p}")
    if recorded is None and scenario is None:
        raise BagContentError(f"bag {p} does not say which scenario it recorded (no "
                              f"custom_data '{SCENARIO_KEY}'); pass its parameter file "
                              "(unvail dataset --config FILE)")
    s = recorded if recorded is not None else scenario
    assert s is not None
    counts: dict[str, int] = {}
    types: dict[str, str] = {}
    for summary in summaries:
        for t, n in summary.topic_counts().items():
            counts[t] = counts.get(t, 0) + n
        for ch in summary.channels.values():
            types[ch.topic] = ch.schema
    for t in (topics.X2, topics.RELAY):
        if counts.get(t, 0) == 0:
            found = ", ".join(sorted(counts)) or "none"
            raise BagContentError(
                f"bag {p} has no {t} messages, which a data set needs (it has: {found}); "
                "record the graph's topics (unvail emulate --bag, or the recorder node)")
        if types.get(t) != topics.FLOAT64_MULTI_ARRAY:
            raise BagContentError(f"bag {p}: topic {t} has type {types.get(t)!r}, expected "
                                  f"{topics.FLOAT64_MULTI_ARRAY}")
    return _Bag(p, files, summaries, s, custom, counts[topics.X2], counts[topics.RELAY])


class _Columns:
    """Typed columns of one record topic, filled chunk by chunk (preallocated to the count
    the summary gives): ``key`` = run * 2**32 + event, then the fields a sample uses."""

    def __init__(self, count: int, spec: dict[str, tuple[Any, int, int]]) -> None:
        self.spec = spec  # name -> (dtype, first value column, width; 0 = a 1-D column)
        self.size = 0
        self.key = np.empty(count, np.int64)
        self.cols = {name: np.empty((count, w) if w else count, dtype)
                     for name, (dtype, _, w) in spec.items()}

    def add(self, values: np.ndarray, where: str, topic: str) -> None:
        i, m = self.size, len(values)
        if i + m > len(self.key):
            raise BagReadError(f"{where} is corrupt: it holds more {topic} messages than its "
                               "summary counts")
        self.key[i:i + m] = (values[:, 0].astype(np.int64) << 32) + values[:, 2].astype(np.int64)
        for name, (_, at, w) in self.spec.items():
            self.cols[name][i:i + m] = values[:, at:at + w] if w else values[:, at]
        self.size = i + m


def _stream_bag(bag: _Bag, on_chunk: Callable[[int], None]) -> dict[str, np.ndarray]:
    """One bag's joined columns (arrays of its sample count)."""
    n = bag.scenario.ue_count
    x2 = _Layout(topics.Record(topics.X2, topics.x2_fields(n)), 5 + 2 * n)
    relay = _Layout(topics.Record(topics.RELAY, topics.RELAY_FIELDS), 8)
    xc = _Columns(bag.x2_count, {
        "run": (np.int32, 0, 0), "frame": (np.int32, 1, 0), "event": (np.int32, 2, 0),
        "ue_count": (np.int16, 4, 0), "queue_lengths": (np.int16, 5, n),
        "ue_sectors": (np.int8, 5 + n, n)})
    rc = _Columns(bag.relay_count, {
        "frame": (np.int32, 1, 0), "ue": (np.int8, 4, 0), "move": (np.int8, 5, 0),
        "active_ue": (np.int8, 6, 0), "uav_sector": (np.int8, 7, 0)})
    for path, summary in zip(bag.files, bag.summaries, strict=True):
        where = f"MCAP file {path}"
        wanted = [(cid, x2, xc) for cid in summary.channel_ids(topics.X2)]
        wanted += [(cid, relay, rc) for cid in summary.channel_ids(topics.RELAY)]
        ids = tuple(cid for cid, _, _ in wanted)
        try:
            with open(path, "rb") as f:
                for chunk in summary.chunks:
                    buf, offs, total = _chunk_messages(f, chunk, ids, where)
                    for cid, layout, cols in wanted:
                        o = offs.get(cid)
                        if o is not None and o.size:
                            cols.add(layout.values(buf, o, where), where, layout.topic)
                    on_chunk(total)
        except OSError as err:
            raise BagReadError(f"cannot read {where}: {err.strerror}") from err
    if xc.size != len(xc.key) or rc.size != len(rc.key):
        raise BagReadError(f"bag {bag.path} is corrupt: its summary counts {len(xc.key)} "
                           f"{topics.X2} and {len(rc.key)} {topics.RELAY} messages, its chunks "
                           f"hold {xc.size} and {rc.size}")
    return _join(bag, xc, rc)


def _order(key: np.ndarray, where: str, topic: str) -> np.ndarray | None:
    """The permutation that sorts ``key`` (``None``: sorted already); duplicates are errors."""
    order = np.argsort(key, kind="stable") if np.any(key[1:] < key[:-1]) else None
    k = key if order is None else key[order]
    dup = k[1:] == k[:-1]
    if dup.any():
        i = int(np.argmax(dup))
        raise BagContentError(f"{where}: event {int(k[i] & 0xFFFFFFFF)} of run "
                              f"{int(k[i] >> 32)} has two {topic} records (one bag holds "
                              "each run once; was a run recorded twice?)")
    return order


def _join(bag: _Bag, xc: _Columns, rc: _Columns) -> dict[str, np.ndarray]:
    """X2 and relay columns joined on (run, event); the frame must agree too."""
    where = f"bag {bag.path}"
    n = bag.scenario.ue_count
    counts = xc.cols.pop("ue_count")
    if np.any(counts != n):
        bad = int(counts[np.argmax(counts != n)])
        raise BagContentError(f"{where}: /x2/scheduling says ue_count = {bad}, the bag's "
                              f"scenario has {n}")
    ox, orr = _order(xc.key, where, topics.X2), _order(rc.key, where, topics.RELAY)
    kx = xc.key if ox is None else xc.key[ox]
    kr = rc.key if orr is None else rc.key[orr]
    if len(kx) == len(kr) and np.array_equal(kx, kr):
        ix, ir = ox, orr
        matched = len(kx)
    else:  # e.g. an interrupted graph run: its last X2 may have no relay
        _, ax, ar = np.intersect1d(kx, kr, assume_unique=True, return_indices=True)
        ix = ax if ox is None else ox[ax]
        ir = ar if orr is None else orr[ar]
        matched = len(ax)
    out = {k: (v if ix is None else v[ix]) for k, v in xc.cols.items()}
    relay = {k: (v if ir is None else v[ir]) for k, v in rc.cols.items()}
    if not np.array_equal(out["frame"], relay.pop("frame")):
        raise BagContentError(f"{where}: /x2/scheduling and /uav/relay disagree on the frame "
                              "of an event")
    out.update(relay)
    out["_unmatched"] = np.array([len(kx) - matched, len(kr) - matched])
    return out


def _progress(total: int, enabled: bool) -> Any:
    from tqdm import tqdm

    return tqdm(total=total, unit="msg", unit_scale=True, desc="bags -> samples",
                dynamic_ncols=True, disable=not enabled, leave=True)


def samples_from_bags(bags: Sequence[str | Path], *, scenario: ScenarioConfig | None = None,
                      progress: bool = False, label: str = "recorded") -> Samples:
    """One data set from the events of ``bags`` (in the order given, each bag in its order).

    ``scenario`` is used for bags that do not record theirs. ``label`` (``LABELS``):
    ``recorded`` keeps the bag's decisions as the labels; ``expert`` replaces them by the
    expert's decisions on the recorded states (``relabel_with_expert``). Raises ``BagReadError`` or
    ``BagContentError`` naming the bag and the problem: missing/truncated/corrupt files, bags
    without the needed topics, bags of different UE counts (or queue limits, sector counts).
    """
    if label not in LABELS:
        raise BagContentError(f"label = {label!r}; choose one of {', '.join(LABELS)}")
    if not bags:
        raise BagContentError("no bag given; give one or more bag folders or .mcap files")
    opened = [_open_bag(b, scenario) for b in bags]
    first = opened[0]
    for b in opened[1:]:
        for what in ("ue_count", "queue_limit", "sector_count"):
            if getattr(b.scenario, what) != getattr(first.scenario, what):
                raise BagContentError(
                    f"bags of different scenarios cannot make one data set: {first.path} has "
                    f"{what} = {getattr(first.scenario, what)}, {b.path} has "
                    f"{getattr(b.scenario, what)}; convert them separately")
    n = first.scenario.ue_count
    total = sum(min(b.x2_count, b.relay_count) for b in opened)
    out = {"queue_lengths": np.empty((total, n), np.int16),
           "ue_sectors": np.empty((total, n), np.int8)}
    for name in ("active_ue", "uav_sector", "ue", "move"):
        out[name] = np.empty(total, np.int8)
    for name in ("run", "frame", "event"):
        out[name] = np.empty(total, np.int32)
    sources = []
    at = 0
    bar = _progress(sum(b.message_count for b in opened), progress)
    try:
        for b in opened:
            cols = _stream_bag(b, bar.update)
            unmatched = cols.pop("_unmatched")
            m = len(cols["run"])
            for name, arr in cols.items():
                out[name][at:at + m] = arr
            at += m
            src = b.provenance()
            src.update(samples=m, runs=sorted(int(r) for r in np.unique(cols["run"])),
                       x2_without_relay=int(unmatched[0]), relay_without_x2=int(unmatched[1]))
            sources.append(src)
    finally:
        bar.close()
    # The scenario common to every bag; `runs` is per recording (the runs are listed below).
    scenarios = [{k: v for k, v in s["scenario"].items() if k != "runs"} for s in sources]
    provenance = {
        "source": "bags",
        "created_by": f"unvail {__version__} (unvail.dataset.samples_from_bags)",
        "format_version": FORMAT_VERSION,
        "sources": sources,
        "scenario": scenarios[0] if all(s == scenarios[0] for s in scenarios) else None,
        "seeds": sorted({int(s["seed"]) for s in sources}),
        "runs": [r for s in sources for r in s["runs"]],
        "layout": FEATURE_LAYOUT,
    }
    samples = Samples(**{k: v[:at] for k, v in out.items()},
                      queue_limit=first.scenario.queue_limit,
                      sector_count=first.scenario.sector_count, provenance=provenance)
    if label == "expert":
        return relabel_with_expert(samples, first.scenario)
    samples.provenance["label"] = {"source": "recorded", "what": "the decisions in the bags "
                                   "(/uav/relay ue, move)"}
    return samples


def convert_bags(bags: Sequence[str | Path], out: str | Path, *, force: bool = False,
                 scenario: ScenarioConfig | None = None, progress: bool = False,
                 label: str = "recorded") -> Samples:
    """``samples_from_bags`` written to ``out`` (atomically: never a partial file there).

    Refuses an existing ``out`` unless ``force`` (checked before any bag is read).
    """
    target = Path(out)
    if target.exists() and not force:
        raise OutputExistsError(f"output {target} exists; pass --force to overwrite it, or "
                                "choose another --out")
    if target.is_dir():
        raise OutputExistsError(f"output {target} is a folder; give a file name such as "
                                f"{target / 'train.npz'}")
    samples = samples_from_bags(bags, scenario=scenario, progress=progress, label=label)
    save_samples(target, samples)
    return samples


# -- expert labels --------------------------------------------------------------------------------

def expert_labels(queue_lengths: np.ndarray, active_ue: np.ndarray, *, queue_limit: int,
                  overflow_margin: int, service_threshold: int) -> np.ndarray:
    """``unvail_model.expert.expert_ue`` for arrays: the expert's UE (int8) for every row of
    ``queue_lengths`` ``(n, N)`` with the active UE ``active_ue`` ``(n,)`` (-1: first event).

    numpy's ``argmax`` returns the first maximum, which is the rule's tie-break (lowest id).
    """
    q = np.asarray(queue_lengths)
    p = np.asarray(active_ue).astype(np.intp)
    rows = np.arange(len(q))
    best = q.argmax(axis=1) if len(q) else np.zeros(0, np.intp)
    top = q[rows, best]
    first = p < 0
    stay = np.where(first, best, p)
    k = np.where(queue_limit - top < overflow_margin, best, stay)      # rule 1
    k = np.where(q[rows, k] < service_threshold, best, k)              # rule 2
    k = np.where(top < service_threshold, stay, k)                     # rule 3
    k = np.where(q[rows, k] == 0, best, k)                             # rule 4
    return np.where(first, best, k).astype(np.int8)


def relabel_with_expert(samples: Samples, scenario: ScenarioConfig) -> Samples:
    """``samples`` with ``ue`` and ``move`` replaced by the expert's decision on each state.

    The expert uses ``scenario``'s ``queue_limit``, ``overflow_margin`` and
    ``service_threshold``; the move is the movement rule toward the expert's UE from
    ``uav_sector`` (the sector before the move). The provenance's ``label`` entry records this
    and how many recorded decisions were the expert's already (``recorded_agreement``: the
    closed-loop agreement of the policy that made the bags, on the states it visited).
    """
    from unvail_model.orbit import movement_rule_batch

    if samples.queue_limit != scenario.queue_limit:
        raise BagContentError(f"the samples have queue_limit {samples.queue_limit}, the "
                              f"scenario {scenario.queue_limit}; relabel with their scenario")
    ue = expert_labels(samples.queue_lengths, samples.active_ue,
                       queue_limit=scenario.queue_limit,
                       overflow_margin=scenario.overflow_margin,
                       service_threshold=scenario.service_threshold)
    n = len(samples)
    move = movement_rule_batch(samples.uav_sector, samples.ue_sectors[np.arange(n), ue],
                               samples.sector_count)
    same_ue = int(np.count_nonzero(ue == samples.ue))
    prov = dict(samples.provenance)
    prov["label"] = {
        "source": "expert",
        "what": "the expert's decision on each recorded state (unvail.dataset.expert_labels: "
                "SPEC.md's rule with the scenario's queue_limit, overflow_margin and "
                "service_threshold; the move by the movement rule), not the recorded one",
        "thresholds": {"queue_limit": scenario.queue_limit,
                       "overflow_margin": scenario.overflow_margin,
                       "service_threshold": scenario.service_threshold},
        "samples": n,
        "recorded_agreement": same_ue / n if n else None,
        "relabelled": n - same_ue,
    }
    fields = {name: getattr(samples, name) for name in
              ("queue_lengths", "active_ue", "uav_sector", "ue_sectors", "run", "frame",
               "event")}
    return Samples(**fields, ue=ue, move=move, queue_limit=samples.queue_limit,
                   sector_count=samples.sector_count, provenance=prov)


def perturbed_states(samples: Samples, scenario: ScenarioConfig, *, copies: int,
                     rng: np.random.Generator, sigmas: tuple[float, ...] = (2.0, 15.0),
                     keep_active: float = 0.5, no_active: float = 0.5) -> Samples:
    """``copies`` perturbed copies of every state of ``samples``, labelled by the expert.

    DAgger's expert queries, widened: around each state the learner visited, states it may
    visit next. Each copy moves every queue length by a rounded normal step (standard deviation
    drawn per copy from ``sigmas``, in packets: 2 probes the thresholds and ties next to the
    state, 15 the neighbourhood), clipped to ``0 .. queue_limit``. It keeps the active UE with
    probability ``keep_active``; otherwise the active UE becomes "none" (a run's first event,
    when the expert serves the longest queue whatever the thresholds) with probability
    ``no_active``, else a UE drawn uniformly. The first event is one decision per run, so the
    learner's own runs show it rarely, but it sets the course of the whole first frame.
    Sectors, run, frame and event stay those of the original state; the UE and the move are
    the expert's (``relabel_with_expert``). Deterministic given ``rng``.
    """
    if copies < 0:
        raise ValueError(f"copies = {copies}; need a count >= 0")
    n, ue_count = samples.queue_lengths.shape
    if copies == 0 or n == 0:
        return samples.select(np.zeros(0, dtype=np.intp))
    reps = np.tile(np.arange(n), copies)
    q0 = samples.queue_lengths[reps].astype(np.int64)
    sigma = np.asarray(sigmas, dtype=np.float64)[rng.integers(0, len(sigmas), len(reps))]
    q = np.clip(np.rint(q0 + rng.standard_normal(q0.shape) * sigma[:, None]), 0,
                samples.queue_limit).astype(samples.queue_lengths.dtype)
    active = samples.active_ue[reps].astype(np.int64)
    redraw = rng.random(len(reps)) >= keep_active
    drawn = rng.integers(0, ue_count, int(redraw.sum()))
    drawn[rng.random(len(drawn)) < no_active] = -1
    active[redraw] = drawn
    fields = {name: getattr(samples, name)[reps] for name in
              ("uav_sector", "ue_sectors", "ue", "move", "run", "frame", "event")}
    prov = {"source": "perturbed states", "of": samples.provenance.get("source"),
            "copies": copies, "sigmas": list(sigmas), "keep_active": keep_active,
            "no_active": no_active,
            "what": "unvail.dataset.perturbed_states: queue lengths + rounded normal steps, "
                    "active UE kept or redrawn, labelled by the expert"}
    perturbed = Samples(queue_lengths=q, active_ue=active.astype(samples.active_ue.dtype),
                        **fields, queue_limit=samples.queue_limit,
                        sector_count=samples.sector_count, provenance=prov)
    return relabel_with_expert(perturbed, scenario)
