"""The graph's QoS profiles, named once and passed to every publisher and subscription.

Lockstep protocol and telemetry topics are reliable with deep history so that a recorder never
loses a message; protocol topics are transient-local so that a reader matched a moment late still
gets the first message of a run. ``/clock`` is published reliably; rclpy's time sources subscribe
best-effort (compatible), the recorder reliably.
"""

from __future__ import annotations

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

__all__ = ["PROTOCOL_QOS", "TELEMETRY_QOS", "CLOCK_QOS", "RECORDER_QOS"]

PROTOCOL_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                          reliability=ReliabilityPolicy.RELIABLE,
                          durability=DurabilityPolicy.TRANSIENT_LOCAL)
TELEMETRY_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                           reliability=ReliabilityPolicy.RELIABLE,
                           durability=DurabilityPolicy.VOLATILE)
CLOCK_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                       reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.VOLATILE)
RECORDER_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10000,
                          reliability=ReliabilityPolicy.RELIABLE,
                          durability=DurabilityPolicy.VOLATILE)
