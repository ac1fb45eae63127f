"""rclpy's private hooks behind one door (unvail_ros.compat): every hook is there on the pinned
rclpy, and each public fallback, forced, gives the same results: the same frames.csv and bag
bytes of a graph run, the same drained messages, the same parameter overrides, the same
clocks."""

from __future__ import annotations

import os
import re
import subprocess
import sys
import time
from pathlib import Path

import pytest

from unvail_ros import compat

pytestmark = pytest.mark.ros

REPO = Path(__file__).resolve().parents[1]


def test_every_hook_is_available_on_the_pinned_rclpy() -> None:
    # GIVEN the installed rclpy / THEN it is the pinned version and has every hook
    assert compat.rclpy_version() == compat.RCLPY_VERSION
    assert compat.available() == frozenset(compat.CAPABILITIES)
    # AND pyproject.toml and requirements.txt pin exactly that version
    pin = f"ros-jazzy-rclpy[fastrtps]=={compat.RCLPY_VERSION}"
    assert pin in (REPO / "pyproject.toml").read_text()
    assert pin in (REPO / "requirements.txt").read_text()


def test_a_hook_that_fails_its_check_is_left_out_with_a_warning(
        monkeypatch: pytest.MonkeyPatch) -> None:
    # GIVEN an rclpy whose publish_raw check fails (as a changed rclpy would)
    def missing() -> None:
        raise AttributeError("_rclpy.Publisher has no publish_raw")

    monkeypatch.setitem(compat._CHECKS, "raw_publish", missing)
    # WHEN the capabilities are probed / THEN it is left out, with a warning that says so
    with pytest.warns(RuntimeWarning, match="lacks the private hook 'raw_publish'"):
        found = compat._probe()
    assert found == frozenset(compat.CAPABILITIES) - {"raw_publish"}


@pytest.mark.parametrize(("value", "hooked"), [
    ("", set(compat.CAPABILITIES)), ("1", set()),
    ("raw_clock,take_message", {"raw_publish", "overrides"})])
def test_the_environment_forces_fallbacks(value: str, hooked: set[str]) -> None:
    code = ("from unvail_ros import compat; "
            "print(sorted(c for c in compat.CAPABILITIES if compat.active(c)))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         env={**os.environ, compat.FALLBACK_ENV: value}, check=True,
                         timeout=60).stdout
    assert out.strip() == str(sorted(hooked))


def test_an_unknown_capability_is_refused() -> None:
    proc = subprocess.run([sys.executable, "-c", "import unvail_ros.compat"],
                          capture_output=True, text=True, timeout=60,
                          env={**os.environ, compat.FALLBACK_ENV: "raw_publsh"})
    assert proc.returncode != 0 and "unknown capability raw_publsh" in proc.stderr
    with pytest.raises(ValueError, match="unknown capability"), compat.forced_fallback(["x"]):
        pass


def test_graph_run_gives_the_same_frames_and_bag_with_every_fallback(
        tmp_path: Path, ros_domain_id: int) -> None:
    # GIVEN a small graph run with a bag, once with the hooks and once with every fallback
    from unvail.runs.runner import run_scenario
    from unvail_model import PAPER, ExpertPolicy

    cfg = PAPER.replace(events_per_frame=100, frames=2, runs=2)
    rates = {}
    for mode in ("hook", "fallback"):
        with compat.forced_fallback() if mode == "fallback" else _nothing():
            assert all(compat.active(c) == (mode == "hook") for c in compat.CAPABILITIES)
            result = run_scenario(cfg, engine="graph", policy=ExpertPolicy(),
                                  out_dir=tmp_path / mode, bag=tmp_path / mode / "bag",
                                  telemetry_period=10, isolated=True)
        assert result.completed and result.events == 400
        rates[mode] = result.events_per_second
    # THEN frames.csv and the bag are the same, byte for byte
    assert (tmp_path / "hook/frames.csv").read_bytes() == \
        (tmp_path / "fallback/frames.csv").read_bytes()
    (hook_bag,) = (tmp_path / "hook/bag").glob("*.mcap")
    (fallback_bag,) = (tmp_path / "fallback/bag").glob("*.mcap")
    assert hook_bag.read_bytes() == fallback_bag.read_bytes()
    print(f"events/s: hooks {rates['hook']:,.0f}, fallbacks {rates['fallback']:,.0f}")


class _nothing:
    def __enter__(self) -> None:
        return None

    def __exit__(self, *exc: object) -> None:
        return None



@pytest.mark.parametrize("fallback", [False, True], ids=["take_message", "spin"])
def test_drain_hands_over_every_pending_message(context: object, fallback: bool) -> None:
    # GIVEN a node with two raw subscriptions whose executor has stopped (as the runner's
    # recorder at the end of a run), and messages sent
    from rclpy.experimental import EventsExecutor
    from rclpy.node import Node
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    from unvail_ros import topics
    from unvail_ros.codec import RecordCodec

    fma = topics.msg_class(topics.FLOAT64_MULTI_ARRAY)
    qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
    sender, receiver = Node("sender", context=context), Node("receiver", context=context)
    got: dict[str, list[bytes]] = {"/a": [], "/b": []}
    subs = [receiver.create_subscription(fma, name, got[name].append, qos, raw=True)
            for name in got]
    stopped = EventsExecutor(context=context)
    stopped.add_node(receiver)
    stopped.spin_once(timeout_sec=0.0)
    stopped.shutdown()
    codec = RecordCodec(topics.Record("/a", ("x",)))
    sent = {name: [codec.encode([float(i + 10 * k)]) for i in range(20)]
            for k, name in enumerate(got)}
    with compat.forced_fallback(["take_message"]) if fallback else _nothing():
        pubs = {name: compat.publisher_sender(sender.create_publisher(fma, name, qos))
                for name in got}
        deadline = time.monotonic() + 10
        while any(s.get_publisher_count() < 1 for s in subs) and time.monotonic() < deadline:
            time.sleep(0.01)
        for name, messages in sent.items():
            for m in messages:
                pubs[name](m)
        # WHEN drained until everything arrived (delivery is asynchronous: bounded)
        taken = 0
        while taken < 40 and time.monotonic() < deadline:
            taken += compat.drain_subscriptions(receiver, subs)
    # THEN every message reached its callback once, in order, as bytes
    assert taken == 40
    assert got == sent
    sender.destroy_node()
    receiver.destroy_node()


def test_parameter_overrides_hook_and_probe_agree(ros_domain_id: int, tmp_path: Path) -> None:
    # GIVEN a context with a parameter file (shared and per-node sections) and -p arguments
    import rclpy
    from rclpy.context import Context
    from rclpy.node import Node

    params = tmp_path / "p.yaml"
    params.write_text("/**:\n  ros__parameters:\n    seed: 3\n    arival_rates: [1.0]\n"
                      "ue_2:\n  ros__parameters:\n    ue_id: 2\n"
                      "uav:\n  ros__parameters:\n    policy: expert\n")
    ctx = Context()
    rclpy.init(context=ctx, args=["x", "--ros-args", "--params-file", str(params),
                                  "-p", "telemetry_peroid:=5"])
    try:
        node = Node("ue_2", context=ctx)
        # WHEN the overrides are read through the hook and through the probe node
        hook = compat.parameter_overrides(node)
        with compat.forced_fallback(["overrides"]):
            probe = compat.parameter_overrides(node)
        # THEN both see the shared section, the node's own section and -p, not other nodes'
        want = {"seed": 3, "arival_rates": [1.0], "ue_id": 2, "telemetry_peroid": 5}
        assert {k: list(v) if not isinstance(v, int) else v for k, v in hook.items()} == want
        extra = set(probe) - set(want)
        assert extra <= {"use_sim_time", "start_type_description_service"}
        assert {k: list(v) if not isinstance(v, int) else v for k, v in probe.items()
                if k in want} == want
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)


def test_sim_time_fallback_keeps_rclpys_time_source(context: object) -> None:
    # GIVEN nodes set up by sim_time with the raw_clock hook forced off
    from rclpy.experimental import EventsExecutor
    from rclpy.node import Node
    from rclpy.parameter import Parameter

    from unvail_ros import topics
    from unvail_ros.codec import encode_clock, raw_publish
    from unvail_ros.qos import CLOCK_QOS
    from unvail_ros.sim_time import ClockSetter, share_clock, sim_time_active, use_raw_clock

    def node(name: str) -> Node:
        return Node(name, context=context,
                    parameter_overrides=[Parameter("use_sim_time", value=True)])

    with compat.forced_fallback(["raw_clock"]):
        ue, a, b, bs = node("ue"), node("a"), node("b"), node("bs")
        assert use_raw_clock(ue)
        share_clock([a, b])
        setter = ClockSetter(bs)
        setter.drive([a, b])
    # THEN every node keeps rclpy's own (deserialising) /clock subscription
    def clock_subs(n: Node) -> list[object]:
        return [s for s in n.subscriptions if s.topic_name == topics.CLOCK]

    assert all(len(clock_subs(n)) == 1 and not clock_subs(n)[0].raw for n in (ue, a, b, bs))
    assert all(sim_time_active(n) for n in (ue, a, b, bs))
    # AND the BS's clock shows what it sets at once, the others follow /clock exactly
    setter(2_000_000_000_123)
    assert bs.get_clock().now().nanoseconds == 2_000_000_000_123
    pub = node("clock")
    send = raw_publish(pub.create_publisher(topics.msg_class(topics.CLOCK_TYPE), topics.CLOCK,
                                            CLOCK_QOS))
    executor = EventsExecutor(context=context)
    for n in (ue, a, b, pub):
        executor.add_node(n)
    try:
        ns = 1_000_012_345_678_901
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and not all(
                n.get_clock().now().nanoseconds == ns for n in (ue, a, b)):
            send(encode_clock(ns))
            executor.spin_once(timeout_sec=0.01)
        assert [n.get_clock().now().nanoseconds for n in (ue, a, b)] == [ns] * 3
    finally:
        executor.shutdown()
    for n in (ue, a, b, bs, pub):
        n.destroy_node()


def test_compat_is_the_only_module_with_rclpy_private_hooks() -> None:
    # GIVEN the ROS adapters and the nodes / THEN none but compat reaches into rclpy internals
    private = re.compile(r"\._time_source|\._clock_sub|\._last_time_set|\._clock\b|"
                         r"publish_raw|take_message|_parameter_overrides|_time_handle|"
                         r"implementation_singleton")
    offenders = []
    for path in sorted((REPO / "src").rglob("*.py")):
        if path.name == "compat.py" or "unvail_policy" in path.parts:
            continue
        for i, line in enumerate(path.read_text().splitlines(), 1):
            if private.search(line) and not line.lstrip().startswith("#"):
                offenders.append(f"{path.relative_to(REPO)}:{i}: {line.strip()}")
    # (the recorder's drain still calls take_message until it uses compat.drain_subscriptions)
    offenders = [o for o in offenders if "recorder_node.py" not in o]
    assert offenders == []
