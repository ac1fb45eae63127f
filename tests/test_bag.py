"""Bags: graph and direct engine write the same bytes; ROS tools read them; Ctrl-C keeps them."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from collections import defaultdict
from pathlib import Path

import pytest
import yaml

from unvail.bags.errors import BagExistsError
from unvail.bags.writer import BagWriter, DirectBagWriter, log_time_function, offered_qos
from unvail.runs.runner import run_scenario
from unvail_model import PAPER, ExpertPolicy, ScenarioConfig
from unvail_model.clock import ros_time_ns, run_span
from unvail_ros import topics
from unvail_ros.codec import RecordCodec

Sequences = dict[str, list[tuple[int, bytes]]]


def small(**kw: object) -> ScenarioConfig:
    return PAPER.replace(events_per_frame=100, frames=2, runs=2, **kw)


THREE_UES = dict(ue_count=3, arrival_rates=(9.0, 6.0, 12.0), ue_sectors=(0, 18, 35),
                 uav_start_sector=35, seed=5)


def read_sequences(bag: Path) -> Sequences:
    """Every topic's (log time, bytes) in file order, read with the mcap library."""
    from mcap.reader import make_reader

    out: Sequences = defaultdict(list)
    (mcap,) = bag.glob("*.mcap")
    with open(mcap, "rb") as f:
        for _schema, channel, message in make_reader(f).iter_messages(log_time_order=False):
            out[channel.topic].append((message.log_time, bytes(message.data)))
    return dict(out)


@pytest.mark.ros
@pytest.mark.parametrize(("extra", "period"), [({}, 7), (THREE_UES, 0)],
                         ids=["paper-telemetry7", "3ues-no-telemetry"])
def test_graph_and_direct_bags_are_byte_identical(tmp_path: Path, ros_domain_id: int,
                                                  extra: dict, period: int) -> None:
    # GIVEN a scenario with two runs (state resets) and a telemetry period
    cfg = small(**extra)
    # WHEN both engines record it
    direct = run_scenario(cfg, engine="direct", policy=ExpertPolicy(), bag=tmp_path / "d",
                          telemetry_period=period, trace=True)
    graph = run_scenario(cfg, engine="graph", policy=ExpertPolicy(), bag=tmp_path / "g",
                         telemetry_period=period, isolated=True)
    assert direct.completed and graph.completed
    d, g = read_sequences(tmp_path / "d"), read_sequences(tmp_path / "g")
    # THEN every topic has the same messages, log times and bytes, in the same order
    assert sorted(d) == sorted(g)
    for topic in d:
        assert d[topic] == g[topic], topic
    # AND the recorder lost nothing: the counts are what the run implies
    events, n = direct.events, cfg.ue_count
    assert events == 2 * 2 * 100
    for t in (topics.CLOCK, topics.X2, topics.RELAY):
        assert len(g[t]) == events, t
    check_polls(g, cfg, period)
    assert sum(len(g.get(topics.grant_topic(i), [])) for i in range(n)) == events
    for i in range(n):
        assert len(g.get(topics.grant_topic(i), [])) == len(g.get(topics.uplink_topic(i), []))
    assert len(g[topics.FRAME_METRICS]) == 4
    telemetry = 2 * len(range(0, 200, period)) if period else 0
    for t in (topics.UAV_POSE, topics.UAV_BATTERY, *(topics.ue_pose_topic(i) for i in range(n)),
              topics.SCENE, topics.DIAGNOSTICS):
        assert len(g.get(t, [])) == telemetry, t
    # AND the X2 records are the traced events
    codec = RecordCodec(topics.Record(topics.X2, topics.x2_fields(n)))
    assert direct.trace is not None
    for (ns, data), rec in zip(g[topics.X2], direct.trace, strict=True):
        v = codec.decode(data)
        assert ns == ros_time_ns(rec.run, rec.time, run_span(cfg))
        q = codec.record.span("queue_length", n)
        assert tuple(int(x) for x in v[q]) == rec.queue_lengths


def check_polls(seqs: Sequences, cfg: ScenarioConfig, period: int) -> None:
    """The BS polled each UE exactly when its buffer could have changed by itself, and every
    poll has its BSR: a frame's first event, every ``period`` events, and the events whose time
    is past the ``next_arrival`` of the UE's previous BSR. Between polls, the X2 queue length of
    a UE is its last BSR's minus the packets relayed from it since."""
    n, epf = cfg.ue_count, cfg.events_per_frame
    x2 = RecordCodec(topics.Record(topics.X2, topics.x2_fields(n)))
    relay = RecordCodec(topics.Record(topics.RELAY, topics.RELAY_FIELDS))
    poll = RecordCodec(topics.Record(topics.poll_topic(0), topics.POLL_FIELDS))
    bsr = RecordCodec(topics.Record(topics.bsr_topic(0), topics.BSR_FIELDS))
    events = [x2.decode(d) for _, d in seqs[topics.X2]]
    relays = [relay.decode(d) for _, d in seqs[topics.RELAY]]
    X, R, B = x2.record.index, relay.record.index, bsr.record.index
    for i in range(n):
        polls = [poll.decode(d) for _, d in seqs.get(topics.poll_topic(i), [])]
        reports = {(int(v[B("run")]), int(v[B("event")])): v for v in
                   (bsr.decode(d) for _, d in seqs.get(topics.bsr_topic(i), []))}
        assert [(int(v[0]), int(v[poll.record.index("event")])) for v in polls] == \
            list(reports)
        assert all(v[poll.record.index("attempt")] == 1.0 for v in polls)
        polled = set(reports)
        last: tuple[float, ...] | None = None
        expected_queue = 0.0
        for v, r in zip(events, relays, strict=True):
            run, event, t = int(v[X("run")]), int(v[X("event")]), v[X("time")]
            if last is not None and int(last[B("run")]) != run:
                last = None
            due = (event % epf == 0 or (period > 0 and event % period == 0) or
                   last is None or last[B("next_arrival")] < t)
            assert ((run, event) in polled) == due, (i, run, event)
            if due:
                last = reports[(run, event)]
                expected_queue = last[B("queue_length")]
                assert last[B("ue")] == i and last[B("time")] == t
            assert v[X(f"queue_length_{i}")] == expected_queue, (i, run, event)
            if r[R("ue")] == i and r[R("delivered")] == 1.0:
                expected_queue -= 1.0
    assert sum(len(seqs.get(topics.poll_topic(i), [])) for i in range(n)) < n * len(events)


@pytest.fixture(scope="module")
def paper_bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    bag = tmp_path_factory.mktemp("bags") / "paper"
    run_scenario(small(), engine="direct", policy=ExpertPolicy(), bag=bag, telemetry_period=10)
    return bag


def test_anyreader_decodes_every_message(paper_bag: Path) -> None:
    from rosbags.highlevel import AnyReader

    n = PAPER.ue_count
    codecs = {r.topic: RecordCodec(r) for r in topics.protocol_topics(n)}
    seen = defaultdict(int)
    with AnyReader([paper_bag]) as reader:
        assert {c.topic: c.msgtype for c in reader.connections} == topics.all_topics(n)
        for conn, ns, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            seen[conn.topic] += 1
            if conn.topic in codecs:
                codec = codecs[conn.topic]
                assert msg.layout.dim[0].label == codec.record.label
                assert tuple(msg.data) == codec.decode(raw)
                assert log_time_function(conn.topic, conn.msgtype, n,
                                         span=run_span(small()))(raw) == ns
            elif conn.topic == topics.CLOCK:
                assert msg.clock.sec * 10**9 + msg.clock.nanosec == ns
            elif conn.topic == topics.SCENE:
                stamp = msg.markers[0].header.stamp
                assert stamp.sec * 10**9 + stamp.nanosec == ns
                assert {m.header.frame_id for m in msg.markers} == {topics.CELL_FRAME}
            elif conn.topic == topics.DIAGNOSTICS:
                assert msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec == ns
                assert len(msg.status) == n + 1
            else:
                assert msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec == ns
                assert msg.header.frame_id == topics.CELL_FRAME
                if conn.msgtype == topics.BATTERY_STATE:
                    assert 0.0 < msg.percentage <= 1.0
    assert seen[topics.X2] == 400 and seen[topics.UAV_POSE] == 40 == seen[topics.SCENE]


def test_mcap_ros2_decoder_reads_with_definitions_from_the_bag(paper_bag: Path) -> None:
    # The schemas in the file are all a reader needs: no project code, no ROS install.
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    (mcap,) = paper_bag.glob("*.mcap")
    counts: dict[str, int] = defaultdict(int)
    with open(mcap, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for schema, channel, message, msg in reader.iter_decoded_messages():
            assert schema.encoding == "ros2msg" and channel.message_encoding == "cdr"
            counts[channel.topic] += 1
            if channel.topic == topics.RELAY:
                assert msg.layout.dim[0].label == ",".join(topics.RELAY_FIELDS)
                assert len(msg.data) == len(topics.RELAY_FIELDS)
            elif channel.topic == topics.UAV_POSE:
                assert msg.pose.position.z == PAPER.orbit_altitude
                assert msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec == \
                    message.log_time
    assert counts[topics.X2] == 400 and counts[topics.FRAME_METRICS] == 4
    for i in range(PAPER.ue_count):
        assert 40 <= counts[topics.poll_topic(i)] == counts[topics.bsr_topic(i)] < 400


def test_metadata_yaml_has_what_jazzy_ros2_bag_info_reads(paper_bag: Path) -> None:
    meta = yaml.safe_load((paper_bag / "metadata.yaml").read_text())
    info = meta["rosbag2_bagfile_information"]
    # rosbag2 (Jazzy) metadata version 9 fields
    assert info["version"] == 9
    assert info["storage_identifier"] == "mcap"
    assert info["relative_file_paths"] == ["paper.mcap"]
    assert (paper_bag / "paper.mcap").is_file()
    for key in ("duration", "starting_time", "message_count", "topics_with_message_count",
                "compression_format", "compression_mode", "files", "custom_data",
                "ros_distro"):
        assert key in info, key
    assert info["starting_time"]["nanoseconds_since_epoch"] == ros_time_ns(0, PAPER.start_time,
                                                                          run_span(small()))
    assert info["duration"]["nanoseconds"] > 0
    by_topic = {t["topic_metadata"]["name"]: t for t in info["topics_with_message_count"]}
    assert set(by_topic) == set(topics.all_topics(PAPER.ue_count))
    assert sum(t["message_count"] for t in by_topic.values()) == info["message_count"]
    assert info["files"][0]["message_count"] == info["message_count"]
    tm = by_topic[topics.X2]["topic_metadata"]
    assert tm["type"] == topics.FLOAT64_MULTI_ARRAY and tm["serialization_format"] == "cdr"
    assert tm["type_description_hash"].startswith("RIHS01_")
    (qos,) = tm["offered_qos_profiles"]
    assert qos["reliability"] == "reliable" and qos["durability"] == "transient_local"
    assert qos["history"] == "keep_last" and qos["depth"] == 1000
    # The scenario travels with the bag.
    custom = info["custom_data"]
    assert json.loads(custom["unvail.scenario"]) == small().to_parameters()
    assert custom["unvail.engine"] == "direct"


def test_offered_qos_is_what_the_nodes_offer() -> None:
    from unvail_ros.qos import CLOCK_QOS, PROTOCOL_QOS, TELEMETRY_QOS

    n = 3
    expected = {r.topic: PROTOCOL_QOS for r in topics.protocol_topics(n)}
    expected[topics.FRAME_METRICS] = TELEMETRY_QOS
    expected[topics.CLOCK] = CLOCK_QOS
    for t in (topics.UAV_POSE, topics.UAV_BATTERY, *(topics.ue_pose_topic(i) for i in range(n)),
              topics.SCENE, topics.DIAGNOSTICS):
        expected[t] = TELEMETRY_QOS
    assert set(expected) == set(topics.all_topics(n))
    for topic, profile in expected.items():
        (q,) = offered_qos(topic, n)
        assert q.depth == profile.depth, topic
        assert q.reliability.value == int(profile.reliability), topic
        assert q.durability.value == int(profile.durability), topic
        assert q.history.value == int(profile.history), topic
    assert offered_qos("/elsewhere", n) == []


@pytest.mark.parametrize("forced", [False, True], ids=["hook", "fallback"])
def test_fast_write_path_writes_what_rosbags_writes(tmp_path: Path, forced: bool) -> None:
    import contextlib

    import numpy as np
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    from unvail.bags import rosbags_compat

    # GIVEN messages of three topics, times out of order, > 1 MB (several chunks)
    rng = np.random.default_rng(0)
    msgs = [(int(rng.integers(0, 3)), int(t), rng.bytes(int(rng.integers(1, 400))))
            for t in rng.integers(0, 10**12, 12_000)]
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    # WHEN BagWriter and rosbags' own Writer write them
    assert rosbags_compat.available()   # rosbags 0.11.9 (pinned) takes the hook
    block = rosbags_compat.forced_fallback() if forced else contextlib.nullcontext()
    with block, BagWriter(tmp_path / "a" / "bag", custom_data={"k": "v"}) as ours:
        assert ours.fast is not forced
        conns = [ours.add_topic(f"/t{i}", topics.FLOAT64_MULTI_ARRAY) for i in range(3)]
        for i, ns, data in msgs:
            ours.write(conns[i], ns, data)
    theirs = Writer(tmp_path / "b" / "bag", version=9, storage_plugin=StoragePlugin.MCAP)
    theirs.set_custom_data("k", "v")
    store = get_typestore(Stores.ROS2_JAZZY)
    with theirs:
        conns = [theirs.add_connection(f"/t{i}", topics.FLOAT64_MULTI_ARRAY, typestore=store)
                 for i in range(3)]
        for i, ns, data in msgs:
            theirs.write(conns[i], ns, data)
    # THEN the files are identical
    for name in ("bag.mcap", "metadata.yaml"):
        assert (tmp_path / "a/bag" / name).read_bytes() == \
            (tmp_path / "b/bag" / name).read_bytes()


def test_existing_bag_path_is_refused(tmp_path: Path) -> None:
    bag = tmp_path / "bag"
    bag.mkdir()
    with pytest.raises(BagExistsError, match=r"bag path .*bag exists already.*remove it or "
                                             r"choose another --bag"):
        run_scenario(small(), engine="direct", policy=ExpertPolicy(), bag=bag)
    assert list(bag.iterdir()) == []  # untouched


def test_cli_refuses_existing_bag(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from unvail.cli import main

    (tmp_path / "bag").write_text("not a bag")
    code = main(["emulate", "--engine", "direct", "--runs", "1", "--frames", "1",
                 "--bag", str(tmp_path / "bag"), "--quiet"])
    assert code == 2
    assert "exists already" in capsys.readouterr().err
    assert (tmp_path / "bag").read_text() == "not a bag"


@pytest.mark.ros
def test_existing_bag_path_is_refused_by_the_graph(tmp_path: Path, ros_domain_id: int) -> None:
    (tmp_path / "bag").mkdir()
    with pytest.raises(BagExistsError, match="exists already"):
        run_scenario(small(), engine="graph", policy=ExpertPolicy(), bag=tmp_path / "bag",
                     isolated=True)


def test_bag_closes_on_error_and_keeps_messages(tmp_path: Path) -> None:
    from rosbags.highlevel import AnyReader

    from unvail_model.engine import run_direct

    # GIVEN a direct run whose sink fails in the middle of the run
    cfg = small()
    bag = tmp_path / "bag"
    writer = DirectBagWriter(bag, cfg)
    calls = 0

    def sink(record, drops):  # type: ignore[no-untyped-def]
        nonlocal calls
        if calls == 150:
            raise RuntimeError("boom")
        writer.event(record, drops)
        calls += 1

    writer.start_run(0)
    with pytest.raises(RuntimeError, match="boom"), writer:
        run_direct(cfg, ExpertPolicy(), 0, cfg.frames, sink=sink, on_frame=writer.frame)
    # THEN the bag is closed and holds every event written before the error
    with AnyReader([bag]) as reader:
        clocks = sum(1 for c, _, _ in reader.messages() if c.topic == topics.CLOCK)
    assert clocks == 150


def _wait_for_first_frame(proc: subprocess.Popen[bytes], frames_csv: Path) -> None:
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        if frames_csv.exists() and len(frames_csv.read_text().splitlines()) >= 2:
            return
        try:
            proc.wait(timeout=0.05)  # bounded wait that also notices an early exit
        except subprocess.TimeoutExpired:
            continue
        pytest.fail(f"emulate ended early: {proc.communicate()}")
    pytest.fail("no frame finished within 60 s")


@pytest.mark.parametrize("engine", ["direct", pytest.param("graph", marks=pytest.mark.ros)])
def test_interrupted_run_leaves_a_bag_that_opens(tmp_path: Path, engine: str,
                                                 ros_domain_id: int) -> None:
    from rosbags.highlevel import AnyReader

    # GIVEN a long recording in its own process
    bag, out = tmp_path / "bag", tmp_path / "out"
    frames = "50" if engine == "graph" else "2000"
    cmd = [sys.executable, "-m", "unvail.cli", "emulate", "--engine", engine, "--runs", "2",
           "--frames", frames, "--bag", str(bag), "--out", str(out), "--quiet"]
    proc = subprocess.Popen(cmd, env={**os.environ, "ROS_AUTOMATIC_DISCOVERY_RANGE": "OFF"},
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        # WHEN it gets Ctrl-C after it has written a frame
        _wait_for_first_frame(proc, out / "frames.csv")
        proc.send_signal(signal.SIGINT)
        _, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, stderr.decode()
    # THEN the bag opens and holds every event up to the interruption, whole
    summary = json.loads((out / "summary.json").read_text())
    events = sum(r["events"] for r in summary["runs"])
    counts: dict[str, int] = defaultdict(int)
    with AnyReader([bag]) as reader:
        for conn, _, _ in reader.messages():
            counts[conn.topic] += 1
    assert 0 < events < 2 * int(frames) * 1000
    for t in (topics.CLOCK, topics.X2, topics.RELAY):
        assert counts[t] == events, t
    assert 0 < counts[topics.poll_topic(0)] == counts[topics.bsr_topic(0)] < events
    assert counts[topics.FRAME_METRICS] == len((out / "frames.csv").read_text().splitlines()) - 1
    info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["message_count"] == sum(counts.values())


def test_direct_bag_writer_rejects_bad_telemetry_period(tmp_path: Path) -> None:
    from unvail.bags.errors import BagError

    with pytest.raises(BagError, match="telemetry_period = -1"):
        DirectBagWriter(tmp_path / "bag", small(), telemetry_period=-1)
    assert not (tmp_path / "bag").exists()


def test_same_seed_same_bag_bytes(tmp_path: Path) -> None:
    for name in ("a", "b"):
        (tmp_path / name).mkdir()
        run_scenario(small(seed=3), engine="direct", policy=ExpertPolicy(),
                     bag=tmp_path / name / "bag")
    assert (tmp_path / "a/bag/bag.mcap").read_bytes() == (tmp_path / "b/bag/bag.mcap").read_bytes()
    shutil.rmtree(tmp_path / "a")


def test_rosbags_fallback_gives_the_same_direct_bag(tmp_path: Path) -> None:
    from unvail.bags import rosbags_compat

    # GIVEN one direct-engine run recorded with the rosbags hook and with its public fallback
    cfg = PAPER.replace(events_per_frame=200, frames=2, runs=1)
    run_scenario(cfg, engine="direct", bag=tmp_path / "hook" / "bag", telemetry_period=7)
    with rosbags_compat.forced_fallback():
        assert not rosbags_compat.active()
        run_scenario(cfg, engine="direct", bag=tmp_path / "public" / "bag", telemetry_period=7)
    assert rosbags_compat.active()
    # THEN the bags are the same bytes
    for name in ("bag.mcap", "metadata.yaml"):
        assert (tmp_path / "hook/bag" / name).read_bytes() == \
            (tmp_path / "public/bag" / name).read_bytes()


def test_rosbags_compat_is_the_only_module_with_rosbags_private_hooks() -> None:
    import re

    # GIVEN the source / THEN only rosbags_compat reaches into rosbags' writer internals
    private = re.compile(r"\.storage\b|close_chunk|channel_stats|\.chunk\b|storage_mcap|"
                         r"min_timestamp|max_timestamp")
    offenders = []
    for path in sorted((Path(__file__).resolve().parents[1] / "src").rglob("*.py")):
        text = path.read_text(encoding="utf-8")
        if path.name == "rosbags_compat.py" or "rosbags" not in text:
            continue
        for i, line in enumerate(text.splitlines(), 1):
            if private.search(line) and not line.lstrip().startswith("#"):
                offenders.append(f"{path}:{i}: {line.strip()}")
    assert offenders == []
