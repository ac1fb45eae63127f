"""The fast MCAP index reader (``unvail.bags.mcap``) against the ``mcap`` library, message for
message, over the bag shapes it meets: chunked (several chunks), zstd, lz4, uncompressed, with
and without message indexes and statistics; unchunked files and a torn last chunk are refused
with an error that names the problem and the fix."""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
import pytest

from unvail.bags.errors import BagReadError
from unvail.bags.mcap import MESSAGE_HEADER_SIZE, chunk_messages, read_mcap_summary

_HEAD = struct.Struct("<BQHIQQ")


def _write(path: Path, *, compression: str = "zstd", index: str = "ALL",
           statistics: bool = True, chunking: bool = True, messages: int = 3000) -> list:
    """An MCAP file of ``messages`` messages on three channels, written by the mcap library;
    returns ``[(channel id, log time, data)]`` in write order."""
    from mcap.writer import CompressionType, IndexType, Writer

    rng = np.random.default_rng(3)
    sent = []
    with open(path, "wb") as f:
        w = Writer(f, compression=CompressionType[compression.upper()],
                   index_types=IndexType[index], use_statistics=statistics,
                   use_chunking=chunking, chunk_size=16 * 1024, enable_data_crcs=True)
        w.start(profile="ros2", library="test")
        sid = w.register_schema("std_msgs/msg/Float64MultiArray", "ros2msg", b"float64[] data")
        chans = [w.register_channel(f"/t{i}", "cdr", sid) for i in range(3)]
        w.add_metadata("rosbag2", {"serialized_metadata": "custom_data: {k: v}"})
        for j in range(messages):
            c = chans[int(rng.integers(0, 3))]
            data = rng.bytes(int(rng.integers(0, 90)))
            t = int(rng.integers(0, 10**12))
            w.add_message(c, log_time=t, data=data, publish_time=t, sequence=j)
            sent.append((c, t, data))
        w.finish()
    return sent


def _theirs(path: Path) -> list:
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        return sorted((ch.id, m.log_time, m.data) for _, ch, m in
                      make_reader(f).iter_messages(log_time_order=False))


def _ours(path: Path) -> list:
    summary = read_mcap_summary(path)
    out = []
    with open(path, "rb") as f:
        for chunk in summary.chunks:
            buf, offsets, _ = chunk_messages(f, chunk, tuple(summary.channels), str(path))
            raw = buf.tobytes()
            for cid, offs in offsets.items():
                for o in offs.tolist():
                    _, length, channel, _, log_time, _ = _HEAD.unpack_from(raw, o)
                    assert channel == cid
                    end = o + 9 + length
                    out.append((cid, log_time, raw[o + MESSAGE_HEADER_SIZE:end]))
    return sorted(out)


@pytest.mark.parametrize(("compression", "index", "statistics"), [
    ("zstd", "ALL", True),
    ("lz4", "ALL", True),
    ("none", "ALL", True),
    ("zstd", "CHUNK", False),     # no message indexes: chunks are walked; no statistics
    ("none", "CHUNK", True),
    ("lz4", "ALL", False),        # message indexes, no statistics: counted from them
])
def test_reader_matches_the_mcap_library(tmp_path: Path, compression: str, index: str,
                                         statistics: bool) -> None:
    path = tmp_path / "b.mcap"
    sent = _write(path, compression=compression, index=index, statistics=statistics)
    summary = read_mcap_summary(path)
    # THEN several chunks, the channels, counts and metadata of the file
    assert len(summary.chunks) > 3
    assert sorted(c.topic for c in summary.channels.values()) == ["/t0", "/t1", "/t2"]
    assert summary.has_statistics is statistics
    counts: dict[int, int] = {}
    for c, _, _ in sent:
        counts[c] = counts.get(c, 0) + 1
    assert summary.message_counts == counts
    assert summary.metadata["rosbag2"] == {"serialized_metadata": "custom_data: {k: v}"}
    # AND every message, byte for byte, as the mcap library reads it
    assert _ours(path) == _theirs(path) == sorted(sent)


def test_unchunked_file_is_refused_with_the_fix(tmp_path: Path) -> None:
    path = tmp_path / "flat.mcap"
    _write(path, chunking=False, messages=50)
    assert len(_theirs(path)) == 50
    with pytest.raises(BagReadError, match=r"no chunk index.*recover"):
        read_mcap_summary(path)


def test_torn_last_chunk_is_refused_with_the_fix(tmp_path: Path) -> None:
    path = tmp_path / "torn.mcap"
    _write(path)
    summary = read_mcap_summary(path)
    last = summary.chunks[-1]
    # GIVEN the file cut in the middle of its last chunk (a writer killed while writing)
    data = path.read_bytes()[:last.start + last.length // 2]
    torn = tmp_path / "cut.mcap"
    torn.write_bytes(data)
    # THEN the reader names the problem (no footer: not closed) and the fix
    with pytest.raises(BagReadError, match=r"truncated.*(recover|record it again)"):
        read_mcap_summary(torn)
