"""Torn bags (writer killed): `unvail bag recover` rewrites them into closed, indexed bags that
the mcap library (with its index), rosbags and `unvail dataset` read."""

from __future__ import annotations

import json
import struct
import subprocess
import sys
from collections import Counter
from pathlib import Path

import pytest
import yaml

from unvail.bags.errors import BagReadError
from unvail.bags.recover import RECOVERED_KEY, recover_bag, scan_mcap
from unvail.runs.runner import run_scenario
from unvail_model import PAPER, ExpertPolicy

Message = tuple[str, int, bytes]


def _closed_bag(tmp_path: Path) -> Path:
    cfg = PAPER.replace(events_per_frame=100, frames=8, runs=1, seed=3)
    run_scenario(cfg, engine="direct", policy=ExpertPolicy(), bag=tmp_path / "full")
    return tmp_path / "full"


def _messages_mcap(mcap: Path) -> list[Message]:
    """Every message in file order, through the mcap library's indexed reader."""
    from mcap.reader import make_reader

    with open(mcap, "rb") as f:
        reader = make_reader(f)
        assert reader.get_summary() is not None  # indexed: a summary section
        return [(c.topic, m.log_time, bytes(m.data))
                for _s, c, m in reader.iter_messages(log_time_order=False)]


def _messages_stream(mcap: Path) -> list[Message]:
    """Every whole message of a (torn) file, streamed without an index."""
    from mcap.exceptions import McapError
    from mcap.records import Channel
    from mcap.records import Message as McapMessage
    from mcap.stream_reader import StreamReader

    channels: dict[int, str] = {}
    out: list[Message] = []
    with open(mcap, "rb") as f:
        try:
            for rec in StreamReader(f, skip_magic=False).records:
                if isinstance(rec, Channel):
                    channels[rec.id] = rec.topic
                elif isinstance(rec, McapMessage):
                    out.append((channels[rec.channel_id], rec.log_time, bytes(rec.data)))
        except (McapError, EOFError, ValueError, KeyError, struct.error):
            pass  # the torn end
    return out


def _torn_copy(full: Path, tmp_path: Path, cut: int) -> Path:
    bag = tmp_path / f"torn_{cut}"
    bag.mkdir()
    data = (full / "full.mcap").read_bytes()[:cut]
    (bag / f"torn_{cut}.mcap").write_bytes(data)  # no metadata.yaml: the writer died
    return bag


@pytest.fixture(scope="module")
def full_bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _closed_bag(tmp_path_factory.mktemp("full"))


@pytest.fixture(scope="module")
def original(full_bag: Path) -> list[Message]:
    return _messages_mcap(full_bag / "full.mcap")


@pytest.mark.parametrize("fraction", [0.05, 0.41, 0.5, 0.77, 0.999])
def test_truncated_bag_is_recovered_in_place(full_bag: Path, original: list[Message],
                                             tmp_path: Path, fraction: float) -> None:
    # GIVEN a real bag cut at some byte (inside the first chunk, a later one, the summary)
    size = (full_bag / "full.mcap").stat().st_size
    bag = _torn_copy(full_bag, tmp_path, int(size * fraction))
    torn_file = bag / f"{bag.name}.mcap"
    torn_bytes = torn_file.read_bytes()
    streamed = _messages_stream(torn_file)
    # WHEN it is recovered in place
    report = recover_bag(bag, custom_data={"k": "v"})
    # THEN the torn original is kept aside, byte for byte
    assert report.torn_original == bag / f"{bag.name}.mcap.torn"
    assert report.torn_original.read_bytes() == torn_bytes
    # AND the recovered file opens with the index and holds a prefix of the original's
    # messages: at least every message a streaming reader gets from the torn file
    recovered = _messages_mcap(torn_file)
    assert recovered == original[:len(recovered)]
    assert len(recovered) >= len(streamed) and report.messages == len(recovered)
    if fraction > 0.99:  # only the summary was cut: everything is kept
        assert recovered == original and report.data_end
    # AND metadata.yaml agrees with the file: counts, per-topic counts, time range
    info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["message_count"] == len(recovered)
    assert info["relative_file_paths"] == [torn_file.name]
    per_topic = {t["topic_metadata"]["name"]: t["message_count"]
                 for t in info["topics_with_message_count"] if t["message_count"]}
    assert per_topic == dict(Counter(t for t, _, _ in recovered))
    times = [t for _, t, _ in recovered]
    assert info["starting_time"]["nanoseconds_since_epoch"] == min(times)
    assert info["duration"]["nanoseconds"] == max(times) - min(times)
    # AND the custom data says it was recovered (the original's own, when it had it)
    custom = info["custom_data"]
    assert RECOVERED_KEY in custom and json.loads(custom[RECOVERED_KEY])["lost_bytes"] >= 0
    assert ("unvail.scenario" in custom) if fraction > 0.99 else (custom.get("k") == "v")
    # AND rosbags reads it too
    from rosbags.highlevel import AnyReader

    with AnyReader([bag]) as reader:
        assert sum(1 for _ in reader.messages()) == len(recovered)


def test_recover_to_out_leaves_the_original(full_bag: Path, tmp_path: Path) -> None:
    size = (full_bag / "full.mcap").stat().st_size
    bag = _torn_copy(full_bag, tmp_path, size // 2)
    before = sorted(p.name for p in bag.iterdir())
    report = recover_bag(bag, tmp_path / "fixed")
    assert sorted(p.name for p in bag.iterdir()) == before
    assert report.messages == len(_messages_mcap(tmp_path / "fixed" / "fixed.mcap")) > 0
    assert (tmp_path / "fixed" / "metadata.yaml").is_file()


def test_closed_bag_is_left_alone(full_bag: Path, tmp_path: Path) -> None:
    scan = scan_mcap(full_bag / "full.mcap")
    assert scan.closed and scan.torn_at is None
    report = recover_bag(full_bag)
    assert report.already_closed and report.messages > 0


def test_not_an_mcap_is_refused(tmp_path: Path) -> None:
    (tmp_path / "b").mkdir()
    (tmp_path / "b" / "b.mcap").write_bytes(b"hello world, not a bag")
    with pytest.raises(BagReadError, match="not an MCAP file"):
        recover_bag(tmp_path / "b")


def test_dataset_on_torn_bag_suggests_recover_then_works(full_bag: Path,
                                                         tmp_path: Path) -> None:
    # GIVEN a torn bag (without its scenario: rosbag2 writes custom_data on closing)
    size = (full_bag / "full.mcap").stat().st_size
    bag = _torn_copy(full_bag, tmp_path, int(size * 0.6))
    cli = [sys.executable, "-m", "unvail.cli"]
    # WHEN `unvail dataset` reads it, THEN it refuses and names `unvail bag recover`
    refused = subprocess.run([*cli, "dataset", str(bag), "--out", str(tmp_path / "a.npz"),
                              "--quiet"], capture_output=True, text=True, timeout=120)
    assert refused.returncode == 2
    assert f"unvail bag recover {bag}" in refused.stderr, refused.stderr
    # WHEN it is recovered with the scenario it was recorded with
    config = tmp_path / "tiny.yaml"
    repo = Path(__file__).resolve().parents[1]
    config.write_text((repo / "config" / "paper.yaml").read_text().replace(
        "events_per_frame: 1000", "events_per_frame: 100"))
    done = subprocess.run([*cli, "bag", "recover", str(bag), "--config", str(config),
                           "--runs", "1", "--frames", "8", "--seed", "3"],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert "kept " in done.stdout and "lost" in done.stdout
    # THEN `unvail dataset` converts it
    ok = subprocess.run([*cli, "dataset", str(bag), "--out", str(tmp_path / "b.npz"),
                         "--quiet"], capture_output=True, text=True, timeout=120)
    assert ok.returncode == 0, ok.stderr
    assert (tmp_path / "b.npz").is_file()
