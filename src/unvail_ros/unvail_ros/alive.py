"""A node's liveliness, for the BS to watch (docs/faults.md).

Each UE, the UAV and a recorder keep one writer of ``std_msgs/Empty`` on a topic of their own
(``topics.alive_topic``) with automatic liveliness and a lease of ``LIVELINESS_LEASE_S``, and
publish on it every quarter lease from a steady timer. A process that is killed, stopped
(``kill -STOP``) or hung in Python stops asserting it; the BS's reader reports the lease lapsed,
and reports it alive again when the process continues or a new one starts.

Why not the protocol writers themselves: a finite liveliness lease on them made the in-process
graph about 45 % slower (measured: Fast DDS asserts liveliness on every write). Why publish:
a writer that never writes was often never reported alive to the BS at all.
"""

from __future__ import annotations

from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.publisher import Publisher
from rclpy.timer import Timer

from . import topics
from .qos import LIVELINESS_LEASE_S, LIVELINESS_QOS

__all__ = ["start_alive", "ASSERT_PERIOD_S"]

#: Seconds between two messages on a node's liveliness topic.
ASSERT_PERIOD_S = LIVELINESS_LEASE_S / 4


def start_alive(node: Node, topic: str) -> tuple[Publisher, Timer]:
    """Create ``node``'s liveliness writer on ``topic`` and the timer that asserts it."""
    empty = topics.msg_class(topics.EMPTY)
    pub = node.create_publisher(empty, topic, LIVELINESS_QOS)
    msg = empty()
    pub.publish(msg)   # at once: a reader matched already (same process) sees it alive now
    timer = node.create_timer(ASSERT_PERIOD_S, lambda: pub.publish(msg),
                              clock=Clock(clock_type=ClockType.STEADY_TIME))
    return pub, timer
