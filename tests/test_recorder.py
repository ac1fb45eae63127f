"""The recorder node: in-process topic lists and discovery, and as its own process (Ctrl-C)."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import threading
import time
from collections import defaultdict
from pathlib import Path
from typing import Any

import pytest
from rosbags.highlevel import AnyReader

from unvail.runs.runner import run_scenario
from unvail_model import PAPER, ExpertPolicy

pytestmark = pytest.mark.ros

REPO = Path(__file__).resolve().parents[1]


def _counts(bag: Path) -> dict[str, list[int]]:
    out: dict[str, list[int]] = defaultdict(list)
    with AnyReader([bag]) as reader:
        for conn, ns, _ in reader.messages():
            out[conn.topic].append(ns)
    return dict(out)


def read_sequences(bag: Path) -> dict[str, list[tuple[int, bytes]]]:
    """Every topic's (log time, bytes) in file order, read with the mcap library."""
    from mcap.reader import make_reader

    out: dict[str, list[tuple[int, bytes]]] = defaultdict(list)
    (mcap,) = bag.glob("*.mcap")
    with open(mcap, "rb") as f:
        for _schema, channel, message in make_reader(f).iter_messages(log_time_order=False):
            out[channel.topic].append((message.log_time, bytes(message.data)))
    return dict(out)


def _spin_until(executor: Any, done: Any, timeout: float = 20.0) -> None:
    deadline = time.monotonic() + timeout
    while not done():
        if time.monotonic() > deadline:
            pytest.fail(f"condition not reached within {timeout} s")
        executor.spin_once(timeout_sec=0.05)


def test_recorder_records_a_topic_list_and_discovers_foreign_topics(
        tmp_path: Path, ros_domain_id: int) -> None:
    import rclpy
    from geometry_msgs.msg import PointStamped
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.parameter import Parameter
    from std_msgs.msg import String

    from unvail.bags.recorder_node import BagRecorderNode
    from unvail_ros.qos import RECORDER_QOS

    context = Context()
    rclpy.init(context=context)
    try:
        # GIVEN a recorder of /chatter (unknown to the graph) and /stamped, found by discovery
        recorder = BagRecorderNode(context=context, parameter_overrides=[
            Parameter("bag_path", value=str(tmp_path / "bag")),
            Parameter("topics", value=["/chatter", "/stamped"]),
            Parameter("discovery_period", value=0.02)])
        talker = Node("talker", context=context)
        chatter = talker.create_publisher(String, "/chatter", RECORDER_QOS)
        stamped = talker.create_publisher(PointStamped, "/stamped", RECORDER_QOS)
        other = talker.create_publisher(String, "/not_recorded", RECORDER_QOS)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(recorder)
        executor.add_node(talker)
        _spin_until(executor, lambda: chatter.get_subscription_count() == 1
                    and stamped.get_subscription_count() == 1)
        # WHEN messages are published
        for i in range(5):
            chatter.publish(String(data=f"hello {i}"))
            p = PointStamped()
            p.header.stamp.sec, p.header.stamp.nanosec = 100 + i, 7
            stamped.publish(p)
            other.publish(String(data="x"))
        _spin_until(executor, lambda: sum(recorder.bag.counts.values()) == 10)
        executor.shutdown()
        recorder.destroy_node()
        talker.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)
    # THEN the bag has exactly them; a stamped message is logged at its stamp
    counts = _counts(tmp_path / "bag")
    assert set(counts) == {"/chatter", "/stamped"}
    assert counts["/stamped"] == [(100 + i) * 10**9 + 7 for i in range(5)]
    assert len(counts["/chatter"]) == 5
    assert counts["/chatter"] == sorted(counts["/chatter"])  # receive time of the node clock


def test_recorder_all_topics_mode_records_what_appears(tmp_path: Path,
                                                        ros_domain_id: int) -> None:
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.parameter import Parameter
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from std_msgs.msg import String

    from unvail.bags.recorder_node import BagRecorderNode

    context = Context()
    rclpy.init(context=context)
    try:
        recorder = BagRecorderNode(context=context, parameter_overrides=[
            Parameter("bag_path", value=str(tmp_path / "bag")),
            Parameter("all_topics", value=True), Parameter("discovery_period", value=0.02)])
        talker = Node("talker", context=context)
        # a best-effort publisher: the recorder must adapt, or it would never match
        pub = talker.create_publisher(String, "/late", QoSProfile(
            depth=10, reliability=ReliabilityPolicy.BEST_EFFORT))
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(recorder)
        executor.add_node(talker)
        _spin_until(executor, lambda: pub.get_subscription_count() == 1)
        pub.publish(String(data="hi"))
        _spin_until(executor, lambda: recorder.bag.counts.get("/late") == 1)
        executor.shutdown()
        recorder.destroy_node()
        talker.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)
    assert len(_counts(tmp_path / "bag")["/late"]) == 1


def _graph_nodes(cfg: Any, context: Any) -> tuple[Any, list[Any]]:
    from rclpy.parameter import Parameter

    from unvail_bs.bs_node import BsNode
    from unvail_uav.uav_node import UavNode
    from unvail_ue.ue_node import UeNode

    def params(**extra: Any) -> list[Parameter]:
        return [Parameter(k, value=v) for k, v in {**cfg.to_parameters(), **extra}.items()]

    others = [UavNode(context=context, policy=ExpertPolicy(), parameter_overrides=params())]
    others += [UeNode(node_name=f"ue_{i}", context=context,
                      parameter_overrides=params(ue_id=i)) for i in range(cfg.ue_count)]
    bs = BsNode(context=context, parameter_overrides=params(extra_subscribers=1,
                                                             recorder=True))
    return bs, others


class _Lines:
    """Collects a process's stderr lines in a thread; waits for a line matching a pattern."""

    def __init__(self, proc: subprocess.Popen[str]) -> None:
        self.lines: list[str] = []
        self._cond = threading.Condition()
        self._thread = threading.Thread(target=self._read, args=(proc,), daemon=True)
        self._thread.start()

    def _read(self, proc: subprocess.Popen[str]) -> None:
        assert proc.stderr is not None
        for line in proc.stderr:
            with self._cond:
                self.lines.append(line)
                self._cond.notify_all()

    def seen(self, pattern: str) -> bool:
        rx = re.compile(pattern)
        with self._cond:
            return any(rx.search(line) for line in self.lines)

    def wait_for(self, pattern: str, timeout: float = 60.0) -> re.Match[str]:
        rx = re.compile(pattern)
        deadline = time.monotonic() + timeout
        with self._cond:
            while True:
                for line in self.lines:
                    m = rx.search(line)
                    if m:
                        return m
                left = deadline - time.monotonic()
                if left <= 0 or not self._thread.is_alive():
                    pytest.fail(f"no line matching {pattern!r}; stderr:\n{''.join(self.lines)}")
                self._cond.wait(left)


def test_recorder_beats_only_once_its_readers_matched_every_writer(
        tmp_path: Path, ros_domain_id: int) -> None:
    """The recorder's heartbeat, which a BS with recorder:=true waits for before the first
    event, begins only once each of its readers has matched its topic's writer: before the
    graph's nodes exist it is not alive; when it is, every reader has a writer."""
    import rclpy
    from rclpy.context import Context
    from rclpy.experimental import EventsExecutor

    from unvail.bags.recorder_node import BagRecorderNode
    from unvail_ros import topics

    cfg = PAPER.replace(events_per_frame=100, frames=1, runs=1)
    context = Context()
    rclpy.init(context=context)
    try:
        recorder = BagRecorderNode(tmp_path / "bag", scenario=cfg, context=context)
        executor = EventsExecutor(context=context)
        executor.add_node(recorder)
        end = time.monotonic() + 1.0
        while time.monotonic() < end:   # a second of spinning with no writer: never alive
            executor.spin_once(timeout_sec=0.05)
        assert recorder.count_publishers(topics.RECORDER_ALIVE) == 0
        assert recorder._alive is None
        # WHEN the graph's nodes (not started: the BS waits for its extra subscriber) appear
        bs, others = _graph_nodes(cfg, context)
        for node in (bs, *others):
            executor.add_node(node)
        _spin_until(executor, lambda: recorder._alive is not None, timeout=30.0)
        # THEN it beats, and each of its readers has its writer
        assert all(s.get_publisher_count() >= 1 for s in recorder._subs)
        executor.shutdown()
        recorder.close()
        for node in (*others, bs, recorder):
            node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_recorder_process_records_the_graph_and_closes_on_signal(
        tmp_path: Path, ros_domain_id: int, monkeypatch: pytest.MonkeyPatch, sig: int) -> None:
    import rclpy
    from rclpy.context import Context
    from rclpy.experimental import EventsExecutor

    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    cfg = PAPER.replace(events_per_frame=100, frames=2, runs=1, seed=2)
    bag = tmp_path / "bag"
    # GIVEN the recorder as its own process, like `ros2 run unvail recorder_node`
    cmd = [sys.executable, "-m", "unvail.bags.recorder_node", "--ros-args",
           "--params-file", str(REPO / "config/paper.yaml"),
           "-p", f"bag_path:={bag}", "-p", "status_period:=0.05",
           "-p", "events_per_frame:=100", "-p", "frames:=2", "-p", "runs:=1", "-p", "seed:=2"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    lines = _Lines(proc)
    try:
        from unvail_ros.topics import all_topics

        lines.wait_for(rf"recording {len(all_topics(cfg.ue_count))} topics")  # the graph's
        expected = run_scenario(cfg, engine="direct", policy=ExpertPolicy(),
                                bag=tmp_path / "direct")
        want_counts = _counts(tmp_path / "direct")
        total = sum(len(v) for v in want_counts.values())
        # WHEN the graph runs in this process (the BS waits for the recorder to match, to be
        # alive and to tell its progress: recorder:=true)
        context = Context()
        rclpy.init(context=context)
        try:
            bs, others = _graph_nodes(cfg, context)
            executor = EventsExecutor(context=context)
            for node in others:
                executor.add_node(node)
            # telemetry publishers are not among what the BS waits for: wait for them here
            pubs = [others[0].pose_pub, others[0].battery_pub,
                    *(ue.pose_pub for ue in others[1:])]
            _spin_until(executor, lambda: all(p.get_subscription_count() >= 1 for p in pubs))
            executor.add_node(bs)
            executor.spin_until_future_complete(bs.done, timeout_sec=120)
            assert bs.done.done() and bs.exit_code == 0
            # The BS ended each run once the recorder held its X2 and relay records; the
            # other topics' last messages may still be on their way (or resent until
            # acknowledged), so the writers stay until the recorder says it holds them all: a
            # writer destroyed earlier takes its unacknowledged messages with it
            try:
                _spin_until(executor, lambda: lines.seen(rf"recorded {total} messages"),
                            timeout=60.0)
                complete = True
            except pytest.fail.Exception:
                complete = False
            executor.shutdown()
            for node in (*others, bs):
                node.destroy_node()
        finally:
            rclpy.try_shutdown(context=context)
        if not complete:
            # say which topics came short: close the bag and count it
            proc.send_signal(signal.SIGINT)
            proc.wait(timeout=30)
            got_counts = _counts(bag) if (bag / "metadata.yaml").exists() else {}
            short = {t: (len(got_counts.get(t, [])), len(v)) for t, v in want_counts.items()
                     if len(got_counts.get(t, [])) != len(v)}
            pytest.fail(f"the recorder holds fewer messages than published; (got, want) per "
                        f"topic: {short}; its log:\n{''.join(lines.lines)}")
        # AND it gets the signal
        proc.send_signal(sig)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    # THEN it closed the bag: every message, with the direct engine's log times and bytes
    # (between processes, DDS pads a payload to a multiple of 4 bytes with up to 3 zeros)
    assert proc.returncode == 130, "".join(lines.lines)
    assert expected.completed
    got, want = read_sequences(bag), read_sequences(tmp_path / "direct")
    assert sorted(got) == sorted(want)
    for topic in want:
        assert len(got[topic]) == len(want[topic]), topic
        for (t_got, b_got), (t_want, b_want) in zip(got[topic], want[topic], strict=True):
            assert t_got == t_want, topic
            assert b_got[:len(b_want)] == b_want, topic
            assert b_got[len(b_want):] == bytes(len(b_got) - len(b_want)), topic
            assert len(b_got) - len(b_want) < 4 and len(b_got) % 4 == 0, topic
    assert (bag / "metadata.yaml").is_file()
    # AND it converts to the direct engine's data set
    from unvail.data.convert import samples_from_bags
    from unvail_model.samples import ARRAY_FIELDS

    a, b = samples_from_bags([bag]), samples_from_bags([tmp_path / "direct"])
    assert len(a) == 200 and all((getattr(a, f) == getattr(b, f)).all() for f in ARRAY_FIELDS)


def test_recorder_main_reports_an_existing_bag(tmp_path: Path, ros_domain_id: int) -> None:
    (tmp_path / "bag").mkdir()
    proc = subprocess.run(
        [sys.executable, "-m", "unvail.bags.recorder_node", "--ros-args", "-p",
         f"bag_path:={tmp_path / 'bag'}"], capture_output=True, text=True, timeout=60,
        env={**os.environ})
    assert proc.returncode == 2
    assert "exists already" in proc.stderr
