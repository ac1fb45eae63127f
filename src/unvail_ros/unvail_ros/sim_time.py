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

The private rclpy internals this needs live in ``unvail_ros.compat`` (capability ``raw_clock``).
Without them (another rclpy, or ``UNVAIL_COMPAT_FALLBACK``) every function here leaves rclpy's
own ``TimeSource`` in place: each node subscribes ``/clock`` itself and deserialises it; the
times every clock shows are the same, the cost per event is higher.
"""
from __future__ import annotations

from collections.abc import Sequence

from rclpy.clock import ROSClock
from rclpy.node import Node

from . import compat, topics

__all__ = ["use_raw_clock", "share_clock", "ClockSetter", "sim_time_active"]


def sim_time_active(node: Node) -> bool:
    """Whether ``node``'s clock follows simulated time (``use_sim_time`` is on)."""
    clock = node.get_clock()
    return isinstance(clock, ROSClock) and bool(clock.ros_time_is_active)


def _simulated(nodes: Sequence[Node]) -> list[Node]:
    """The nodes of ``nodes`` whose ``TimeSource`` subscribes ``/clock`` (hook on)."""
    return [n for n in nodes if compat.clock_subscription(n) is not None]


def use_raw_clock(node: Node) -> bool:
    """Make ``node``'s ``TimeSource`` read ``/clock`` raw. Returns whether the node follows
    simulated time (``False``: wall time, nothing changes); in the fallback the node keeps
    rclpy's own subscription."""
    if compat.raw_clock_subscription([node], topics.msg_class(topics.CLOCK_TYPE),
                                     topics.CLOCK):
        return True
    return sim_time_active(node)


def share_clock(nodes: Sequence[Node]) -> None:
    """Let every node of ``nodes`` (one process, one context) follow ``/clock`` through a
    single raw subscription on the first of them. Nodes without simulated time are left alone;
    in the fallback every node keeps its own subscription."""
    sim = _simulated(nodes)
    if sim:
        compat.raw_clock_subscription(sim, topics.msg_class(topics.CLOCK_TYPE), topics.CLOCK)


class ClockSetter:
    """For the node that publishes ``/clock``: sets the node's own clock to each time it
    publishes, in place of a subscription to itself (which would add a delivery per event and
    nothing else). Does nothing if the node does not use simulated time. ``active``: the node
    follows simulated time."""

    __slots__ = ("_driver", "active")

    def __init__(self, node: Node) -> None:
        self.active = sim_time_active(node)
        self._driver = compat.ClockDriver(node) if self.active else None

    def drive(self, nodes: Sequence[Node]) -> None:
        """Make ``nodes`` (same process and context, following ``/clock``) share this node's
        ROS clock, set to each time published, and remove their ``/clock`` subscriptions:
        ``now()`` of every node is what their subscriptions would have set, with no delivery
        and one clock update per event. Nodes without simulated time are left alone (and, in
        the fallback, every node: each keeps its own subscription)."""
        if self._driver is None:
            return
        sim = _simulated(nodes)
        if sim:
            self._driver.drive(sim)

    def __call__(self, ns: int) -> None:
        if self._driver is not None:
            self._driver.set_ns(ns)
