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
- ``RecordClock``: a node that takes part in the lockstep through records that carry their
  ``run`` and ``time`` (a UE's polls and grants, the UAV's X2) sets its clock to the time of
  each record it handles and does not subscribe ``/clock`` at all (the UE and UAV nodes):
  a separate process then handles no ``/clock`` message per event. Its ``now()`` is the time
  of the event it last took part in, which is ``/clock``'s whenever the node acts (the BS
  publishes ``/clock`` before the event's first record); between two of its events it lags
  ``/clock``. In one process ``ClockSetter.drive`` lets such nodes share the BS's clock.

``now()`` of a node that follows ``/clock`` is the last ``/clock`` time, exactly as with
rclpy's ``TimeSource``; if ``use_sim_time`` is switched off and on again, rclpy's own
subscription takes over.

The private rclpy internals this needs live in ``unvail_ros.compat`` (capability ``raw_clock``).
Without them (another rclpy, or ``UNVAIL_COMPAT_FALLBACK``) every function here leaves rclpy's
own ``TimeSource`` in place: each node subscribes ``/clock`` itself and deserialises it; the
times every clock shows are the same, the cost per event is higher.
"""
from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

from rclpy.clock import ROSClock
from rclpy.node import Node

from unvail_model.clock import ros_time_ns

from . import compat, topics
from .codec import encode_clock, raw_publish

__all__ = [
    "use_raw_clock", "share_clock", "ClockSetter", "RecordClock", "ClockOut", "sim_time_active",
]

#: The node attribute that holds its ``RecordClock`` (``ClockSetter.drive`` switches it off).
_RECORD_CLOCK_ATTR = "_unvail_record_clock"


def _record_clock(node: Node) -> RecordClock | None:
    return getattr(node, _RECORD_CLOCK_ATTR, None)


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
        """Make ``nodes`` (same process and context, following ``/clock`` or a
        ``RecordClock``) share this node's ROS clock, set to each time published, and remove
        their ``/clock`` subscriptions (a ``RecordClock`` stops): ``now()`` of every node is
        what ``/clock`` would have set, with no delivery and one clock update per event. Nodes
        without simulated time are left alone (and, in the fallback, every node: each keeps
        its own subscription)."""
        if self._driver is None:
            return
        sim = _simulated(nodes)
        for n in nodes:
            record = _record_clock(n)
            if record is not None and record.active and n not in sim:
                sim.append(n)
        if sim and self._driver.drive(sim):
            for n in sim:
                record = _record_clock(n)
                if record is not None:
                    record.stop()

    def __call__(self, ns: int) -> None:
        if self._driver is not None:
            self._driver.set_ns(ns)


class RecordClock:
    """For a node whose events come as records with ``run`` and ``time`` (the UE's poll and
    grant, the UAV's X2): ``clock(run, t)`` sets the node's ROS clock to that record's ROS
    time (``unvail_model.clock.ros_time_ns``), and the node's ``/clock`` subscription is
    removed (one message less per event and process). ``use_sim_time`` stays ``True``.
    Does nothing if the node does not use simulated time, and in the fallback (the node keeps
    rclpy's own ``TimeSource``, which follows ``/clock``). ``active``: the node's clock is set
    from records; ``ClockSetter.drive`` (one process) turns it off in favour of the BS's."""

    __slots__ = ("_set", "_span", "active")

    def __init__(self, node: Node, span: int) -> None:
        self._span = span
        self._set: Callable[[int], None] | None = None
        if sim_time_active(node) and compat.active("raw_clock"):
            self._set = compat.ClockDriver(node).set_ns
        self.active = self._set is not None
        setattr(node, _RECORD_CLOCK_ATTR, self)

    def stop(self) -> None:
        """Stop setting the clock (the node's clock is now set by someone else)."""
        self._set = None
        self.active = False

    def __call__(self, run: float, t: float) -> None:
        """Set the clock to run ``run``'s simulated time ``t`` (as decoded: floats)."""
        setter = self._set
        if setter is not None:
            setter(ros_time_ns(int(run), t, self._span))


class ClockOut:
    """The BS's ``/clock``: ``clock_out(event, ns)`` publishes the time of each event, but only
    while something takes it. No node of the graph subscribes ``/clock`` (above), and a
    ``/clock`` nobody takes still costs a publish per event. ``always`` (a recorder: its bag
    holds every ``/clock``) publishes every one; otherwise the publisher's matched count is
    looked at every ``LOOK_EVENTS`` events, so a tool (RViz, Foxglove, ``ros2 topic``) that
    subscribes mid-run gets ``/clock`` from at most that many events later. ``sent`` counts
    the messages."""

    __slots__ = ("_publisher", "_send", "_always", "_heard", "sent")

    LOOK_EVENTS = 32

    def __init__(self, publisher: Any, always: bool) -> None:
        self._publisher, self._send = publisher, raw_publish(publisher)
        self._always = self._heard = always
        self.sent = 0

    def __call__(self, event: int, ns: int) -> None:
        if not self._always and not event % self.LOOK_EVENTS:
            self._heard = self._publisher.get_subscription_count() > 0
        if self._heard:
            self._send(encode_clock(ns))
            self.sent += 1
