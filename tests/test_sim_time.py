"""Simulated time read from raw /clock (unvail_ros.sim_time): every node keeps use_sim_time and
its clock follows /clock exactly, through its own raw subscription, a shared one, or (the BS)
the times it publishes itself."""

from __future__ import annotations

import pytest

from unvail_ros import topics
from unvail_ros.codec import encode_clock, raw_publish
from unvail_ros.qos import CLOCK_QOS
from unvail_ros.sim_time import (
    ClockSetter,
    RecordClock,
    share_clock,
    sim_time_active,
    use_raw_clock,
)

pytestmark = pytest.mark.ros



def _node(context: object, name: str, sim: bool = True) -> object:
    from rclpy.node import Node
    from rclpy.parameter import Parameter

    return Node(name, context=context,
                parameter_overrides=[Parameter("use_sim_time", value=sim)])


def _clock_subscriptions(node: object) -> int:
    return sum(1 for s in node.subscriptions if s.topic_name == topics.CLOCK)


def _publish_until(context: object, nodes: list, times: list[int]) -> None:
    """Publish each time on /clock and spin until every node's clock shows it."""
    from rclpy.experimental import EventsExecutor

    pub_node = _node(context, "clock_pub", sim=False)
    send = raw_publish(pub_node.create_publisher(topics.msg_class(topics.CLOCK_TYPE),
                                                 topics.CLOCK, CLOCK_QOS))
    executor = EventsExecutor(context=context)
    for n in [pub_node, *nodes]:
        executor.add_node(n)
    try:
        for ns in times:
            send(encode_clock(ns))
            for _ in range(400):
                if all(n.get_clock().now().nanoseconds == ns for n in nodes):
                    break
                executor.spin_once(timeout_sec=0.01)
            assert [n.get_clock().now().nanoseconds for n in nodes] == [ns] * len(nodes)
    finally:
        executor.shutdown()
        pub_node.destroy_node()


def test_raw_clock_follows_clock_exactly(context: object) -> None:
    # GIVEN a node with use_sim_time whose time source reads /clock raw
    node = _node(context, "ue")
    assert use_raw_clock(node)
    # THEN it still has one /clock subscription and simulated time stays active
    assert _clock_subscriptions(node) == 1
    assert sim_time_active(node)
    # AND its clock shows every published time to the nanosecond (run epochs included)
    _publish_until(context, [node], [1, 999_999_999, 1_000_000_000, 1_000_012_345_678_901])
    # AND a clock attached later starts from the last time, as with rclpy's TimeSource
    from rclpy.clock import ROSClock

    late = ROSClock()
    node._time_source.attach_clock(late)
    assert late.now().nanoseconds == 1_000_012_345_678_901
    node.destroy_node()


def test_raw_clock_leaves_a_wall_clock_node_alone(context: object) -> None:
    node = _node(context, "wall", sim=False)
    assert not use_raw_clock(node)
    assert _clock_subscriptions(node) == 0 and not sim_time_active(node)
    node.destroy_node()


def test_shared_clock_one_subscription_drives_every_node(context: object) -> None:
    # GIVEN three simulated-time nodes in one process sharing one /clock subscription
    nodes = [_node(context, f"n{i}") for i in range(3)]
    share_clock(nodes)
    # THEN only the first subscribes, and every node keeps simulated time
    assert [_clock_subscriptions(n) for n in nodes] == [1, 0, 0]
    assert all(sim_time_active(n) for n in nodes)
    # AND every clock follows each /clock message
    _publish_until(context, nodes, [5_000_000, 7_250_000_001])
    # AND a clock attached to any of their time sources starts from the last time
    from rclpy.clock import ROSClock

    late = ROSClock()
    nodes[2]._time_source.attach_clock(late)
    assert late.now().nanoseconds == 7_250_000_001
    for n in nodes:
        n.destroy_node()


def test_clock_setter_sets_the_publishers_own_clock(context: object) -> None:
    # GIVEN the node that publishes /clock (the BS)
    node = _node(context, "bs")
    setter = ClockSetter(node)
    # THEN it does not subscribe to its own clock, and keeps simulated time
    assert setter.active and _clock_subscriptions(node) == 0 and sim_time_active(node)
    # AND its clock shows what it publishes at once
    for ns in (3, 2_000_000_000_123):
        setter(ns)
        assert node.get_clock().now().nanoseconds == ns
    node.destroy_node()


def test_clock_setter_drives_other_nodes_in_process(context: object) -> None:
    # GIVEN the BS's clock setter driving two simulated-time nodes and one wall-clock node
    bs, ue, uav = (_node(context, n) for n in ("bs", "ue", "uav"))
    wall = _node(context, "wall", sim=False)
    setter = ClockSetter(bs)
    setter.drive([ue, uav, wall])
    # THEN no node subscribes /clock any more, and the simulated ones keep simulated time
    assert [_clock_subscriptions(n) for n in (bs, ue, uav, wall)] == [0, 0, 0, 0]
    assert all(sim_time_active(n) for n in (bs, ue, uav)) and not sim_time_active(wall)
    # AND every simulated clock shows each time as it is set; the wall clock does not
    for ns in (11, 1_000_000_005_000_000_000):
        setter(ns)
        assert [n.get_clock().now().nanoseconds for n in (bs, ue, uav)] == [ns] * 3
    assert wall.get_clock().now().nanoseconds != 11
    # AND a clock attached later to a driven node starts from the last time
    from rclpy.clock import ROSClock

    late = ROSClock()
    uav._time_source.attach_clock(late)
    assert late.now().nanoseconds == 1_000_000_005_000_000_000
    for n in (bs, ue, uav, wall):
        n.destroy_node()


def test_graph_nodes_keep_use_sim_time(ros_domain_id: int) -> None:
    # GIVEN the nodes as the in-process runner builds them
    import rclpy
    from rclpy.context import Context

    from unvail.runs.runner import _parameters
    from unvail_bs.bs_node import BsNode
    from unvail_model import PAPER, ExpertPolicy
    from unvail_uav.uav_node import UavNode
    from unvail_ue.ue_node import UeNode

    ctx = Context()
    rclpy.init(context=ctx)
    try:
        bs = BsNode(context=ctx, parameter_overrides=_parameters(PAPER))
        uav = UavNode(context=ctx, policy=ExpertPolicy(), parameter_overrides=_parameters(PAPER))
        ue = UeNode(node_name="ue_0", context=ctx,
                    parameter_overrides=_parameters(PAPER, ue_id=0))
        nodes = [bs, uav, ue]
        # THEN every node has use_sim_time on and a simulated clock, and none subscribes
        # /clock: the BS sets its own clock from what it publishes, the UAV and the UE from
        # the records they handle (sim_time.RecordClock)
        assert all(n.get_parameter("use_sim_time").value for n in nodes)
        assert all(sim_time_active(n) for n in nodes)
        assert [_clock_subscriptions(n) for n in nodes] == [0, 0, 0]
        for n in nodes:
            n.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)


def test_record_clock_sets_the_time_of_each_record(context: object) -> None:
    # GIVEN a simulated-time node whose clock follows the records it handles (UE, UAV)
    from unvail_model.clock import ros_time_ns

    node = _node(context, "ue")
    clock = RecordClock(node, span=18000)
    # THEN it does not subscribe /clock and keeps simulated time
    assert clock.active and _clock_subscriptions(node) == 0 and sim_time_active(node)
    # AND its clock shows each record's ROS time (run offsets included) at once
    for run, t in ((0.0, 5.0), (3.0, 9412.123456789), (9.0, 5.000000001)):
        clock(run, t)
        assert node.get_clock().now().nanoseconds == ros_time_ns(int(run), t, 18000)
    node.destroy_node()


def test_record_clock_gives_way_to_the_bs_clock_in_one_process(context: object) -> None:
    # GIVEN a UE with a record clock and the BS's clock setter driving it (in-process runner)
    bs, ue = _node(context, "bs"), _node(context, "ue")
    record = RecordClock(ue, span=18000)
    setter = ClockSetter(bs)
    setter.drive([ue])
    # THEN the record clock stops, and the UE's clock is the BS's
    assert not record.active and _clock_subscriptions(ue) == 0 and sim_time_active(ue)
    setter(42)
    record(1.0, 7.0)   # a record handled now changes nothing
    assert ue.get_clock().now().nanoseconds == 42
    for n in (bs, ue):
        n.destroy_node()


def test_record_clock_leaves_wall_clock_and_fallback_alone(context: object) -> None:
    from unvail_ros import compat

    # GIVEN a wall-clock node / THEN a record clock is inactive and sets nothing
    wall = _node(context, "wall", sim=False)
    assert not RecordClock(wall, span=18000).active
    # GIVEN the raw_clock hook forced off / THEN rclpy's own /clock subscription stays
    with compat.forced_fallback(["raw_clock"]):
        node = _node(context, "ue")
        record = RecordClock(node, span=18000)
    assert not record.active and _clock_subscriptions(node) == 1 and sim_time_active(node)
    record(0.0, 5.0)
    assert node.get_clock().now().nanoseconds == 0
    for n in (wall, node):
        n.destroy_node()
