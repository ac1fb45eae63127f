"""The live scene and diagnostics: markers, levels, bytes, and what the bags hold."""

from __future__ import annotations

import math
import random
from collections import defaultdict
from pathlib import Path
from typing import Any

import pytest

from unvail.runs.runner import run_scenario
from unvail_model import PAPER, ExpertPolicy, ScenarioConfig
from unvail_model.clock import EventClock, ros_time_ns, run_of_ros_time, run_span
from unvail_model.scene import (
    ERROR,
    OK,
    WARN,
    SceneState,
    column_height,
    dynamic_shapes,
    static_shapes,
    ue_level,
)
from unvail_ros import topics
from unvail_ros.scene import (
    SceneTracker,
    encode_diagnostic_array,
    marker_array_time,
    scene_messages,
    stalled_node_status,
    ue_statuses,
)

THREE = PAPER.replace(ue_count=3, arrival_rates=(9.0, 6.0, 12.0), ue_sectors=(0, 18, 35),
                      uav_start_sector=35, seed=5)


def state(scenario: ScenarioConfig = PAPER, **kw: Any) -> SceneState:
    n = scenario.ue_count
    values: dict[str, Any] = dict(
        run=1, frame=2, event=2010, time=401.25, queue_lengths=tuple(range(10, 10 + n)),
        positions=tuple((10.0 + i, -20.0 + 2 * i) for i in range(n)), uav_sector=7,
        served_ue=n - 1, delivered=True, frame_dropped=12, ue_dropped=(0,) * n,
        battery=41_000.0, battery_fraction=0.85)
    values.update(kw)
    return SceneState(**values)


def random_states(scenario: ScenarioConfig, count: int, seed: int = 0) -> list[SceneState]:
    """States from a SceneTracker fed random (but valid) event data."""
    rnd = random.Random(seed)
    tracker = SceneTracker(scenario)
    n = scenario.ue_count
    cum = [0] * n
    out = []
    for k in range(count):
        for i in range(n):
            cum[i] += rnd.choice((0, 0, 0, rnd.randrange(1, 300)))
        out.append(tracker.state(
            k // 50, k % 50, 10 * (k % 50), 5.0 + 1.7 * (k % 50),
            [float(rnd.randrange(0, scenario.queue_limit + 1)) for _ in range(n)],
            scenario.ue_sectors, cum, rnd.randrange(0, 100_000), rnd.randrange(36),
            rnd.randrange(n), rnd.random() < 0.7, rnd.uniform(0.0, 50_000.0)))
    return out


def rclpy_scene(stamp_ns: int, scenario: ScenarioConfig, st: SceneState) -> Any:
    """The scene as rclpy message objects, built from the shapes field by field."""
    from geometry_msgs.msg import Point
    from visualization_msgs.msg import Marker, MarkerArray

    msg = MarkerArray()
    stamped = [(s, True) for s in dynamic_shapes(scenario, st)]
    for shape, has_stamp in stamped + [(s, False) for s in static_shapes(scenario)]:
        m = Marker()
        m.header.frame_id = topics.CELL_FRAME
        if has_stamp:
            m.header.stamp.sec, m.header.stamp.nanosec = divmod(stamp_ns, 10**9)
        m.ns, m.id, m.type, m.action = shape.ns, shape.id, shape.kind, Marker.ADD
        m.pose.position.x, m.pose.position.y, m.pose.position.z = shape.position
        m.pose.orientation.z = math.sin(shape.yaw / 2)
        m.pose.orientation.w = math.cos(shape.yaw / 2)
        m.scale.x, m.scale.y, m.scale.z = shape.scale
        m.color.r, m.color.g, m.color.b, m.color.a = shape.color
        m.points = [Point(x=p[0], y=p[1], z=p[2]) for p in shape.points]
        m.text = shape.text
        msg.markers.append(m)
    return msg


# -- bytes ---------------------------------------------------------------------------------------

def same_as_ros(data: bytes, expected: Any) -> None:
    """``data`` is the CDR of the rclpy message ``expected``, byte for byte but for padding:
    Fast CDR (``serialize_message``) leaves padding bytes uninitialised, this project and
    rosbags write zeros. So both are compared after a rosbags round trip (which reads the
    values and writes zero padding), and ``data`` must survive that round trip unchanged."""
    from rclpy.serialization import serialize_message
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    name = {"MarkerArray": topics.MARKER_ARRAY,
            "DiagnosticArray": topics.DIAGNOSTIC_ARRAY}[type(expected).__name__]

    def canonical(raw: bytes) -> bytes:
        return bytes(store.serialize_cdr(store.deserialize_cdr(raw, name), name))

    ros = serialize_message(expected)
    assert len(ros) == len(data)
    assert canonical(data) == data == canonical(ros)


@pytest.mark.parametrize("scenario", [PAPER, THREE], ids=["paper", "3ues"])
def test_scene_bytes_are_what_ros_serializes(scenario: ScenarioConfig) -> None:
    span = run_span(scenario)
    tracker = SceneTracker(scenario)
    for st in random_states(scenario, 15):
        scene, diagnostics = tracker.messages(st)
        ns = ros_time_ns(st.run, st.time, span)
        # THEN the fast path and the obvious encoder give the same bytes, those of ROS
        assert (scene, diagnostics) == scene_messages(scenario, st)
        same_as_ros(scene, rclpy_scene(ns, scenario, st))
        same_as_ros(diagnostics, _diag(ue_statuses(scenario, st), ns))
        assert marker_array_time(scene) == ns


def test_texts_of_every_length_encode_like_ros() -> None:
    # Texts of every length mod 8 shift the markers after them: every alignment is exercised.
    for k in range(9):
        st = state(run=k, time=1.0 + k / 7, frame_dropped=10**k, battery_fraction=k / 9)
        same_as_ros(scene_messages(PAPER, st)[0],
                    rclpy_scene(ros_time_ns(st.run, st.time, run_span(PAPER)), PAPER, st))
    statuses = [(WARN, "ü: q", "é" * k, "x" * k, (("k" * k, "v"),)) for k in range(6)]
    same_as_ros(encode_diagnostic_array(5, statuses), _diag(statuses, 5))


def _diag(statuses: list[Any], ns: int) -> Any:
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

    out = DiagnosticArray()
    out.header.stamp.sec, out.header.stamp.nanosec = divmod(ns, 10**9)
    out.status = [DiagnosticStatus(level=bytes((lv,)), name=n, message=m, hardware_id=h,
                                   values=[KeyValue(key=k, value=v) for k, v in vals])
                  for lv, n, m, h, vals in statuses]
    return out


def test_stalled_node_status_decodes() -> None:
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
    from rclpy.serialization import deserialize_message

    ns = ros_time_ns(2, 77.5, run_span(PAPER))
    msg = deserialize_message(stalled_node_status("ue_3", 2, 1, 1400, stamp_ns=ns,
                                                  detail="no BSR for 5.0 s"), DiagnosticArray)
    (status,) = msg.status
    assert status.level == DiagnosticStatus.ERROR
    assert status.name == "ue_3: liveness" and status.hardware_id == "ue_3"
    assert "run 2, frame 1, event 1400" in status.message and "no BSR" in status.message
    assert msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec == ns
    back = deserialize_message(stalled_node_status("ue_3", 2, 1, 1400, answering=True),
                               DiagnosticArray)
    assert back.status[0].level == DiagnosticStatus.OK


# -- markers ---------------------------------------------------------------------------------

def test_marker_ids_are_stable_and_counted() -> None:
    n = PAPER.ue_count
    a, b = dynamic_shapes(PAPER, state()), dynamic_shapes(PAPER, state(
        queue_lengths=(0, 200, 161, 75, 3), served_ue=0, delivered=False, uav_sector=30,
        frame_dropped=0, run=0, event=0, frame=0))
    ids = [(s.ns, s.id) for s in a]
    # THEN the same (ns, id) in the same order, no duplicates, for any state
    assert ids == [(s.ns, s.id) for s in b]
    assert len(set(ids)) == len(ids) == 4 * n + 3
    assert [s.kind for s in a] == [s.kind for s in b]
    static = [(s.ns, s.id) for s in static_shapes(PAPER)]
    assert not set(static) & set(ids)
    assert {ns for ns, _ in ids} == {"queue", "service_threshold", "overflow_threshold", "uav",
                                     "link", "label", "summary"}
    ticks = next(s for s in static_shapes(PAPER) if s.ns == "orbit" and s.id == 1)
    assert len(ticks.points) == 2 * PAPER.sector_count


def test_columns_and_thresholds_show_the_queue_fill() -> None:
    q = (0, 74, 75, 160, 200)
    shapes = {(s.ns, s.id): s for s in dynamic_shapes(PAPER, state(queue_lengths=q))}
    full = column_height(PAPER, PAPER.queue_limit)
    assert full == pytest.approx(0.4 * PAPER.cell_radius)
    for i, length in enumerate(q):
        column = shapes[("queue", i)]
        assert column.scale[2] == pytest.approx(max(0.2, full * length / PAPER.queue_limit))
        assert column.position[2] == pytest.approx(column.scale[2] / 2)  # stands on the ground
        assert str(length) in shapes[("label", i)].text
    # The thresholds are visible: squares at the heights of 75 and 160 packets, at each UE.
    for ns, level in (("service_threshold", 75), ("overflow_threshold", 160)):
        assert level in (PAPER.service_threshold, PAPER.queue_limit - PAPER.overflow_margin)
        for i in range(PAPER.ue_count):
            mark = shapes[(ns, i)]
            assert mark.position[:2] == shapes[("queue", i)].position[:2]
            assert [p[2] for p in mark.points] == pytest.approx([full * level / 200] * 8)
    # The colours differ: below 75, from 75, near overflow, full
    colors = [shapes[("queue", i)].color for i in range(5)]
    assert colors[0] == colors[1] != colors[2]
    assert len({colors[2], colors[3], colors[4]}) == 2  # 75 and 160 amber (160 is not > 160)
    assert "dropped this frame: 12" in shapes[("summary", 0)].text
    assert "battery 85.0 %" in shapes[("summary", 0)].text


def test_link_ends_at_the_served_ue() -> None:
    st = state(served_ue=2, uav_sector=9)
    shapes = {(s.ns, s.id): s for s in dynamic_shapes(PAPER, st)}
    link, uav = shapes[("link", 0)], shapes[("uav", 0)]
    assert link.points[0] == uav.position
    assert link.points[1] == (*st.positions[2], 0.0)
    assert link.points[1][:2] == shapes[("queue", 2)].position[:2]
    a = 2 * math.pi * 9.5 / 36
    assert uav.position == pytest.approx((50 * math.cos(a), 50 * math.sin(a), 50.0))


# -- diagnostics levels ------------------------------------------------------------------------

@pytest.mark.parametrize(("queue", "dropped", "level"), [
    (0, 0, OK), (120, 0, OK), (160, 0, OK),            # 200 - 160 = 40 is not within 40
    (161, 0, WARN), (199, 0, WARN),
    (200, 0, ERROR), (150, 3, ERROR), (0, 1, ERROR),   # full (dropping) or dropped lately
])
def test_ue_levels(queue: int, dropped: int, level: int) -> None:
    assert ue_level(PAPER, queue, dropped) == level
    st = state(queue_lengths=(queue, 0, 0, 0, 0), ue_dropped=(dropped, 0, 0, 0, 0))
    first = ue_statuses(PAPER, st)[0]
    assert first[0] == level and first[1] == "ue_0: queue" and first[3] == "ue_0"
    assert dict(first[4]) == {"queue_length": str(queue), "dropped": str(dropped)}


@pytest.mark.parametrize(("fraction", "level"), [(0.85, OK), (0.1, OK), (0.05, WARN),
                                                 (0.0, ERROR)])
def test_battery_levels(fraction: float, level: int) -> None:
    battery = ue_statuses(PAPER, state(battery_fraction=fraction))[-1]
    assert battery[:2] == (level, "uav: battery")


def test_tracker_counts_drops_since_the_last_scene() -> None:
    tracker = SceneTracker(THREE)
    a = tracker.state(0, 0, 0, 5.0, [1, 2, 3], THREE.ue_sectors, [0, 4, 0], 4, 35, 1, True, 10.0)
    b = tracker.state(0, 0, 10, 7.0, [1, 2, 3], THREE.ue_sectors, [0, 4, 6], 10, 0, 2, True, 9.0)
    c = tracker.state(1, 0, 0, 5.0, [1, 2, 3], THREE.ue_sectors, [2, 0, 0], 2, 35, 0, True, 9.0)
    assert a.ue_dropped == (0, 4, 0) and b.ue_dropped == (0, 0, 6) and c.ue_dropped == (2, 0, 0)
    assert 0.0 < a.battery_fraction <= 1.0 and a.positions != c.positions  # new run: reset


# -- timeline --------------------------------------------------------------------------------

def test_run_span_is_whole_hours_and_bounds_every_run() -> None:
    from unvail_model import run_direct
    from unvail_policy import make_policy

    assert run_span(PAPER) == 5 * 3600  # paper runs last ~9 300 s (2.6 h)
    small = PAPER.replace(events_per_frame=100, frames=2)
    assert run_span(small) == 3600
    assert run_span(PAPER.replace(frames=100)) > run_span(PAPER)
    # GIVEN short runs (the relative spread is largest) of policies that travel far
    for name in ("expert", "round_robin", "max_queue"):
        for run in range(3):
            end = run_direct(small, make_policy(name), run, small.frames).end_time
            assert end < run_span(small) / 10
    ns = ros_time_ns(3, 12.5, 18_000)
    assert ns == 3 * 18_000 * 10**9 + 12_500_000_000
    assert run_of_ros_time(ns, 18_000) == (3, 12.5)


def test_event_clock_refuses_to_overlap_the_next_run() -> None:
    clock = EventClock(PAPER, 0, PAPER.frames)
    clock.advance(run_span(PAPER) - clock.time - 1.0)
    with pytest.raises(OverflowError, match="18000 s each run"):
        clock.advance(2.0)


# -- bags ------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def scene_bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    bag = tmp_path_factory.mktemp("scene") / "bag"
    run_scenario(PAPER.replace(events_per_frame=100, frames=2, runs=2), engine="direct",
                 policy=ExpertPolicy(), bag=bag, telemetry_period=10)
    return bag


def test_bag_scene_matches_the_other_topics(scene_bag: Path) -> None:
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    # GIVEN every message of the bag, decoded with the schemas in the file (mcap_ros2)
    (mcap,) = scene_bag.glob("*.mcap")
    by_topic: dict[str, list[tuple[int, Any]]] = defaultdict(list)
    with open(mcap, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _schema, channel, message, msg in reader.iter_decoded_messages():
            by_topic[channel.topic].append((message.log_time, msg))
    from unvail_model.engine import make_uav

    cfg = PAPER.replace(events_per_frame=100, frames=2, runs=2)
    scenes, diags = by_topic[topics.SCENE], by_topic[topics.DIAGNOSTICS]
    assert len(scenes) == len(diags) == 2 * 20
    pose = {(i, ns): (m.point.x, m.point.y) for i in range(5)
            for ns, m in by_topic[topics.ue_pose_topic(i)]}
    relays = {ns: m.data for ns, m in by_topic[topics.RELAY]}
    ids = None
    for (ns, scene), (ns2, diag) in zip(scenes, diags, strict=True):
        assert ns == ns2
        markers = {(m.ns, m.id): m for m in scene.markers}
        # THEN ids are the same in every message, replaced in place (ADD, lifetime 0)
        if ids is None:
            ids = list(markers)
        assert list(markers) == ids and len(ids) == len(scene.markers)
        assert all(m.action == 0 and m.lifetime.sec == 0 == m.lifetime.nanosec
                   for m in scene.markers)
        # AND each column stands where the UE reported itself at this event
        for i in range(5):
            p = markers[("queue", i)].pose.position
            assert (p.x, p.y) == pose[(i, ns)]
        # AND the link ends at the UE the relay of this event names
        served = int(relays[ns][topics.RELAY_FIELDS.index("ue")])
        end = markers[("link", 0)].points[1]
        assert (end.x, end.y, end.z) == (*pose[(served, ns)], 0.0)
        # AND the battery's status is the relay's battery over the run's initial energy
        run, battery = int(relays[ns][0]), relays[ns][topics.RELAY_FIELDS.index("battery")]
        initial = make_uav(cfg, run, cfg.ue_sectors).battery
        assert diag.status[-1].values[0].value == f"{100 * battery / initial:.1f}"
    assert {s.name for s in diags[0][1].status} == {f"ue_{i}: queue" for i in range(5)} | {
        "uav: battery"}


def test_bag_scene_decodes_with_rosbags(scene_bag: Path) -> None:
    from rosbags.highlevel import AnyReader

    seen: dict[str, int] = defaultdict(int)
    with AnyReader([scene_bag]) as reader:
        conns = [c for c in reader.connections if c.topic in (topics.SCENE, topics.DIAGNOSTICS)]
        assert {c.msgtype for c in conns} == {topics.MARKER_ARRAY, topics.DIAGNOSTIC_ARRAY}
        for conn, ns, raw in reader.messages(connections=conns):
            msg = reader.deserialize(raw, conn.msgtype)
            seen[conn.topic] += 1
            if conn.topic == topics.SCENE:
                run, _ = run_of_ros_time(ns, 3600)
                assert msg.markers[0].header.stamp.sec == ns // 10**9
                assert f"run {run} " in msg.markers[-len(static_shapes(PAPER)) - 1].text
    assert seen == {topics.SCENE: 40, topics.DIAGNOSTICS: 40}


# -- viewer files --------------------------------------------------------------------------

def test_rviz_config_shows_the_scene_in_frame_cell(repo_root: Path) -> None:
    import yaml

    cfg = yaml.safe_load((repo_root / "config/rviz/unvail.rviz").read_text())
    manager = cfg["Visualization Manager"]
    assert manager["Global Options"]["Fixed Frame"] == topics.CELL_FRAME
    displays = {d["Class"]: d for d in manager["Displays"]}
    scene = displays["rviz_default_plugins/MarkerArray"]
    assert scene["Topic"]["Value"] == topics.SCENE and scene["Enabled"]
    # the QoS RViz asks for must match what the BS offers (reliable, volatile)
    assert scene["Topic"]["Reliability Policy"] == "Reliable"
    assert scene["Topic"]["Durability Policy"] == "Volatile"
    names = {s.ns for s in dynamic_shapes(PAPER, state())} | {s.ns for s in static_shapes(PAPER)}
    assert set(scene["Namespaces"]) == names and all(scene["Namespaces"].values())
    assert displays["rviz_default_plugins/Pose"]["Topic"]["Value"] == topics.UAV_POSE
    assert manager["Views"]["Current"]["Class"] == "rviz_default_plugins/Orbit"
    assert {p["Class"] for p in cfg["Panels"]} >= {"rviz_common/Displays", "rviz_common/Time"}


def test_foxglove_layout_plots_existing_fields(repo_root: Path) -> None:
    import json
    import re

    from rosbags.typesys import Stores, get_typestore

    layout = json.loads((repo_root / "config/foxglove/unvail.json").read_text())
    panels = layout["configById"]

    def leaves(node: Any) -> list[str]:
        if isinstance(node, str):
            return [node]
        return leaves(node["first"]) + leaves(node["second"])

    # THEN the layout tree shows exactly the configured panels
    assert sorted(leaves(layout["layout"])) == sorted(panels)
    three_d = panels["3D!scene"]
    assert three_d["followTf"] == topics.CELL_FRAME
    assert three_d["topics"][topics.SCENE]["visible"]
    kinds = {pid.split("!")[0] for pid in panels}
    assert kinds == {"3D", "Plot", "DiagnosticSummary", "DiagnosticStatusPanel", "Publish"}
    # AND a Publish panel for each command a client may publish, with a message of its type
    from unvail.live.foxglove_bridge import COMMANDS

    store_ = get_typestore(Stores.ROS2_JAZZY)
    publish = {cfg["topicName"]: cfg for pid, cfg in panels.items() if pid.startswith("Publish")}
    assert {t: c["datatype"] for t, c in publish.items()} == COMMANDS
    for topic, cfg in publish.items():
        assert set(json.loads(cfg["value"])) == {
            f for f, _ in store_.fielddefs[COMMANDS[topic]][1]}, topic
    for pid, cfg in panels.items():
        if pid.startswith("Diagnostic"):
            assert cfg["topicToRender"] == topics.DIAGNOSTICS
    # AND every plotted path names a field the graph publishes (arrays by index)
    graph = topics.all_topics(PAPER.ue_count)
    store = get_typestore(Stores.ROS2_JAZZY)
    x2 = topics.x2_fields(PAPER.ue_count)
    plotted = []
    for pid in ("Plot!queues", "Plot!battery"):
        for path in panels[pid]["paths"]:
            m = re.fullmatch(r"(/[\w/]+)\.(\w+)(?:\[(\d+)\])?", path["value"])
            assert m, path
            topic, field, index = m.group(1), m.group(2), m.group(3)
            assert field in [f for f, _ in store.fielddefs[graph[topic]][1]], path
            plotted.append((topic, field, index))
    assert [(t, f, x2[int(i)]) for t, f, i in plotted[:-1]] == [
        (topics.X2, "data", f"queue_length_{i}") for i in range(PAPER.ue_count)]
    assert plotted[-1] == (topics.UAV_BATTERY, "percentage", None)
