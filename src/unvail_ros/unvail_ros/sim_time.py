"""Simulated time for the nodes, at a fraction of what rclpy's own ``TimeSource`` costs.

With ``use_sim_time`` rclpy's ``TimeSource`` subscribes ``/clock`` on every node and, per
message, builds a ``rosgraph_msgs/Clock``, a ``Time`` and a ``builtin_interfaces/Time`` in
Python before it sets the node's clock: about 37 µs per node and event here (7 nodes: 260 of
the ~480 µs an event of a bare lockstep prototype costs). The functions below keep every
node's clock a ROS clock with simulated time active (``use_sim_time`` stays ``True``) that
follows ``/clock``, but read ``/clock`` raw (8 bytes of CDR) and set the override directly:

- ``use_raw_clock(node)``: the node's own ``TimeSource`` subscription becomes a raw one (same
  QoS, best effort as rclpy's). The UE and UAV nodes call it in their constructors, so a node
  started on its own (as ``ros2 run`` does) follows ``/clock`` through its own subscription.
- ``share_clock(nodes)``: nodes in one process follow ``/clock`` through one raw subscription
  of the first node, which sets every node's clock; the others' subscriptions are removed
  (the in-process runner: one delivery per event instead of one per node).
- ``ClockSetter``: the node that publishes ``/clock`` (the BS) sets its own clock to each time
  it publishes, instead of subscribing to itself; in one process the other nodes can share
  its clock (``ClockSetter.drive``: the in-process runner; no delivery per event at all).

``now()`` of such a node is the last ``/clock`` time, exactly as with rclpy's ``TimeSource``;
if ``use_sim_time`` is switched off and on again, rclpy's own subscription takes over.
"""
from __future__ import annotations

import struct
from collections.abc import Callable, Sequence

from rclpy.clock import Clock
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.time import Time

from . import topics

__all__ = ["use_raw_clock", "share_clock", "ClockSetter", "sim_time_active"]

_ROS_TIME = _rclpy.ClockType.ROS_TIME
# A time point built from a plain int clock type costs half of one built from the enum (1.5 µs).
_ROS_TIME_INT = int(_ROS_TIME)
_TIME_POINT = _rclpy.rcl_time_point_t
_UNPACK = struct.Struct("<iI").unpack_from


def sim_time_active(node: Node) -> bool:
    """Whether ``node``'s clock follows simulated time (``use_sim_time`` is on)."""
    return bool(node.get_clock().ros_time_is_active)


def _clock_callback(clocks: Sequence[Clock], last: Time) -> Callable[[bytes], None]:
    """A raw ``/clock`` callback that sets every clock in ``clocks`` and keeps ``last`` (the
    ``TimeSource``'s last time, from which ``attach_clock`` starts a new clock) current."""
    setters = tuple(c.handle.set_ros_time_override for c in clocks)

    if len(setters) == 1:
        (set_one,) = setters

        def on_clock(data: bytes) -> None:
            sec, nsec = _UNPACK(data, 4)
            point = _TIME_POINT(sec * 1_000_000_000 + nsec, _ROS_TIME_INT)
            set_one(point)
            last._time_handle = point
    else:
        def on_clock(data: bytes) -> None:
            sec, nsec = _UNPACK(data, 4)
            point = _TIME_POINT(sec * 1_000_000_000 + nsec, _ROS_TIME_INT)
            for set_ros_time in setters:
                set_ros_time(point)
            last._time_handle = point
    return on_clock


def _last_time(nodes: Sequence[Node]) -> Time:
    """A ``Time`` that becomes the nodes' ``TimeSource._last_time_set`` and that the callbacks
    update in place (one attribute store per message instead of a new ``Time``)."""
    last = Time(nanoseconds=nodes[0]._time_source._last_time_set.nanoseconds,
                clock_type=_ROS_TIME)
    for n in nodes:
        n._time_source._last_time_set = last
    return last


def _replace_subscription(nodes: Sequence[Node]) -> bool:
    """Replace ``nodes[0]``'s ``/clock`` subscription by a raw one that drives every node's
    clock; ``False`` (nothing changed) if ``nodes[0]`` does not use simulated time."""
    node = nodes[0]
    source = node._time_source
    old = source._clock_sub
    if old is None:
        return False
    qos = old.qos_profile
    node.destroy_subscription(old)
    callback = _clock_callback([n.get_clock() for n in nodes], _last_time(nodes))
    source._clock_sub = node.create_subscription(
        topics.msg_class(topics.CLOCK_TYPE), topics.CLOCK, callback, qos, raw=True)
    return True


def use_raw_clock(node: Node) -> bool:
    """Make ``node``'s ``TimeSource`` read ``/clock`` raw; ``False`` if the node does not use
    simulated time (then nothing changes)."""
    return _replace_subscription([node])


def share_clock(nodes: Sequence[Node]) -> None:
    """Let every node of ``nodes`` (one process, one context) follow ``/clock`` through a
    single raw subscription on ``nodes[0]``. Nodes without simulated time are left alone."""
    sim = [n for n in nodes if n._time_source._clock_sub is not None]
    if not sim:
        return
    for n in sim[1:]:
        source = n._time_source
        n.destroy_subscription(source._clock_sub)
        source._clock_sub = None
    _replace_subscription(sim)


class ClockSetter:
    """For the node that publishes ``/clock``: sets the node's own clock to each time it
    publishes, in place of a subscription to itself (which would add a delivery per event and
    nothing else). Does nothing if the node does not use simulated time."""

    __slots__ = ("_node", "_set", "_last", "active")

    def __init__(self, node: Node) -> None:
        source = node._time_source
        self.active = source._clock_sub is not None
        if self.active:
            node.destroy_subscription(source._clock_sub)
            source._clock_sub = None
        self._node = node
        self._set = node.get_clock().handle.set_ros_time_override
        self._last = _last_time([node])

    def drive(self, nodes: Sequence[Node]) -> None:
        """Make ``nodes`` (same process and context, following ``/clock``) share this node's
        ROS clock, set to each time published, and remove their ``/clock`` subscriptions:
        ``now()`` of every node is what their subscriptions would have set, with no delivery
        and one clock update per event. Nodes without simulated time are left alone."""
        sim = [n for n in nodes if n._time_source._clock_sub is not None]
        if not sim or not self.active:
            return
        clock = self._node.get_clock()
        for n in sim:
            source = n._time_source
            n.destroy_subscription(source._clock_sub)
            source._clock_sub = None
            n._clock = clock
        self._last = _last_time([self._node, *sim])

    def __call__(self, ns: int) -> None:
        if self.active:
            point = _TIME_POINT(ns, _ROS_TIME_INT)
            self._set(point)
            self._last._time_handle = point
