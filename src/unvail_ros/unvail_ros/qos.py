"""The graph's QoS profiles, named once and passed to every publisher and subscription.

Lockstep protocol and telemetry topics are reliable with deep history so that a recorder never
loses a message; protocol topics are transient-local so that a reader matched a moment late still
gets the first message of a run. ``/clock`` is published reliably; rclpy's time sources subscribe
best-effort (compatible), the recorder reliably.

``LIVELINESS_QOS`` is the QoS of each node's heartbeat writer (``unvail_ros.alive``): depth 1,
automatic liveliness with a lease of ``LIVELINESS_LEASE_S``; the BS counts a UE, the UAV or a
recorder lost (``kill -9``, ``kill -STOP``) when its last heartbeat is older than the lease,
and back at its next (``unvail_bs.faults``; it takes no DDS liveliness events). The protocol
writers keep the default (infinite) lease: a finite one there costs every write. See
docs/faults.md.
"""

from __future__ import annotations

from rclpy.duration import Duration
from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    LivelinessPolicy,
    QoSProfile,
    ReliabilityPolicy,
)

__all__ = ["PROTOCOL_QOS", "TELEMETRY_QOS", "CLOCK_QOS", "RECORDER_QOS", "LIVELINESS_LEASE_S",
           "LIVELINESS_QOS", "PROGRESS_QOS", "COMMAND_QOS",
           "SESSION_END_QOS"]

#: Wall seconds after a node's last heartbeat (``unvail_ros.alive``) that it counts as lost.
LIVELINESS_LEASE_S = 2.0

PROTOCOL_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                          reliability=ReliabilityPolicy.RELIABLE,
                          durability=DurabilityPolicy.TRANSIENT_LOCAL)
TELEMETRY_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                           reliability=ReliabilityPolicy.RELIABLE,
                           durability=DurabilityPolicy.VOLATILE)
CLOCK_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                       reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.VOLATILE)
#: A writer that only carries its node's liveliness (``topics.RECORDER_ALIVE``).
LIVELINESS_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                            reliability=ReliabilityPolicy.RELIABLE,
                            durability=DurabilityPolicy.VOLATILE,
                            liveliness=LivelinessPolicy.AUTOMATIC,
                            liveliness_lease_duration=Duration(seconds=LIVELINESS_LEASE_S))
RECORDER_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10000,
                          reliability=ReliabilityPolicy.RELIABLE,
                          durability=DurabilityPolicy.VOLATILE)
#: ``/recorder/progress`` (the recorder to the BS): reliable, volatile (a record names the
#: attempt it is about, so one of an earlier BS or attempt is never taken for the current).
PROGRESS_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100,
                          reliability=ReliabilityPolicy.RELIABLE,
                          durability=DurabilityPolicy.VOLATILE)
#: A person's commands (``/uav/command``, ``/uav/autopilot``, ``/bs/pause``,
#: ``/bs/real_time_factor``): reliable, volatile, a short history, the QoS ``ros2 topic pub``
#: and Foxglove's Publish panel offer by default. The teleop, the Foxglove bridge and their
#: subscribers (the UAV, the BS's pacer) all use it.
COMMAND_QOS = QoSProfile(depth=10)
#: ``/bs/session_end``: reliable and volatile, depth 1. The BS waits (``SESSION_END_ACK_S``
#: at most) until every matched reader acknowledged it before it exits.
SESSION_END_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                             reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.VOLATILE)
