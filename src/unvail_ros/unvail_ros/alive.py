"""A node's heartbeat, for the BS to watch (docs/faults.md).

Each UE, the UAV and a recorder keep one writer of ``std_msgs/Empty`` on a topic of their own
(``topics.alive_topic``) and publish on it every ``ASSERT_PERIOD_S`` (a quarter of
``LIVELINESS_LEASE_S``) from a steady timer. A process that is killed, stopped (``kill -STOP``)
or hung in Python stops beating; the BS counts it lost once its last heartbeat is older than
the lease, and alive again at its next one (``unvail_bs.faults``). The BS reads the messages,
not DDS liveliness events: taking a status event can deadlock a process with the pinned
rmw_fastrtps (``unvail_ros.graph_node``).

Why not the protocol writers themselves: a finite liveliness lease on them made the in-process
graph about 45 % slower (measured: Fast DDS asserts liveliness on every write), and an answer
is no heartbeat while the lockstep waits for another node.
"""

from __future__ import annotations

from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.publisher import Publisher
from rclpy.timer import Timer

from . import topics
from .qos import LIVELINESS_LEASE_S, LIVELINESS_QOS

__all__ = ["start_alive", "ASSERT_PERIOD_S", "FIRST_BEAT_S"]

#: Seconds between two heartbeats of a node.
ASSERT_PERIOD_S = LIVELINESS_LEASE_S / 4
#: Seconds from the node's creation to its first heartbeat (once its executor runs it).
FIRST_BEAT_S = 0.001


def start_alive(node: Node, topic: str) -> tuple[Publisher, Timer]:
    """Create ``node``'s heartbeat writer on ``topic`` and the timer that publishes on it.

    Every heartbeat, the first too, comes from a timer of the node, so only a node whose
    executor runs beats: one still busy in its start-up (a recorder opening its bag, a process
    starved by the machine) is not alive yet, rather than alive once and then silent. The first
    one is published as soon as the executor runs the node (a one-shot timer), not a period
    later."""
    empty = topics.msg_class(topics.EMPTY)
    pub = node.create_publisher(empty, topic, LIVELINESS_QOS)
    msg = empty()
    steady = Clock(clock_type=ClockType.STEADY_TIME)
    timer = node.create_timer(ASSERT_PERIOD_S, lambda: pub.publish(msg), clock=steady)
    first: list[Timer] = []

    def at_once() -> None:
        pub.publish(msg)
        first[0].cancel()
        node.destroy_timer(first[0])

    first.append(node.create_timer(FIRST_BEAT_S, at_once, clock=steady))
    return pub, timer
