"""The UAV node's side of the ``human`` policy: command topics in, a decision record out.

- ``/uav/command`` (``std_msgs/msg/Int32``, ``data`` = UE id): serve that UE from the next
  decision on. A UE that does not exist is refused and logged (the UAV keeps its choice).
- ``/uav/autopilot`` (``std_msgs/msg/Bool``): ``true`` hands the decisions to the expert,
  ``false`` back to the person.
- ``/uav/decision`` (record ``run, frame, event, time, ue, decided_by, commanded,
  autopilot``): published at every decision, so a bag says per event who decided (0 default:
  the longest queue before the first command, 1 human, 2 autopilot).

The subscriptions are reliable and volatile with a short history, the QoS ``ros2 topic pub``
and Foxglove's Publish panel offer by default.
"""

from __future__ import annotations

from typing import Any

from rclpy.node import Node

from unvail_policy.human import DECIDERS, CommandError, HumanPolicy
from unvail_ros import topics
from unvail_ros.codec import RecordCodec, raw_publish
from unvail_ros.qos import COMMAND_QOS, PROTOCOL_QOS

__all__ = ["HumanHook"]

_CODE = {name: float(i) for i, name in enumerate(DECIDERS)}


class HumanHook:
    """Feeds ``/uav/command`` and ``/uav/autopilot`` into ``policy`` and publishes
    ``/uav/decision``. ``attach`` returns ``None`` for any other policy (nothing created)."""

    def __init__(self, node: Node, policy: HumanPolicy, ue_count: int) -> None:
        self.node, self.policy = node, policy
        if policy.ue_count is None:
            policy.ue_count = ue_count
        self.commands = 0
        self.refused = 0
        node.create_subscription(topics.msg_class(topics.INT32), topics.UAV_COMMAND,
                                 self.on_command, COMMAND_QOS)
        node.create_subscription(topics.msg_class(topics.BOOL), topics.UAV_AUTOPILOT,
                                 self.on_autopilot, COMMAND_QOS)
        self.decision_pub = node.create_publisher(
            topics.msg_class(topics.FLOAT64_MULTI_ARRAY), topics.UAV_DECISION, PROTOCOL_QOS)
        self._send = raw_publish(self.decision_pub)
        self._pack = RecordCodec(topics.Record(topics.UAV_DECISION,
                                               topics.DECISION_FIELDS)).packer()

    @classmethod
    def attach(cls, node: Node, policy: Any, ue_count: int) -> HumanHook | None:
        return cls(node, policy, ue_count) if isinstance(policy, HumanPolicy) else None

    def on_command(self, msg: Any) -> None:
        try:
            self.policy.command(int(msg.data))
        except CommandError as err:
            self.refused += 1
            self.node.get_logger().warning(str(err))
            return
        self.commands += 1
        self.node.get_logger().info(f"command: serve UE {int(msg.data)} from the next decision")

    def on_autopilot(self, msg: Any) -> None:
        self.policy.set_autopilot(bool(msg.data))
        self.node.get_logger().info("autopilot " + ("on: the expert decides" if msg.data
                                                    else "off: the person decides"))

    def decided(self, run: float, attempt: float, frame: float, event: float, t: float,
                ue: int) -> None:
        """Publish who made the decision of this event (call right after ``decide``)."""
        p = self.policy
        self._send(self._pack(run, attempt, frame, event, t, ue, _CODE[p.last_decider],
                              -1 if p.commanded is None else p.commanded,
                              1.0 if p.autopilot else 0.0))
