"""The UAV node: chooses the UE to serve with a pluggable policy and relays its packets.

Subscribes the X2 scheduling information (``/x2/scheduling``: every UE's buffer status, sector
and head packet's service demand), asks its policy for ``(ue, move)``, charges energy and moves
(``unvail_model.UavModel``), grants the UE (``/ue_<k>/grant``) and relays its head packet to the
BS (``/uav/relay``) at once: the X2 already says its service demand, so the UE's packet
(``/ue_<k>/uplink``, which the BS checks against the relay) is not waited for. Publishes
``/uav/pose`` and ``/uav/battery`` every ``telemetry_period`` events. The policy is the
``policy`` parameter (``expert``, ``bc`` or ``rl`` with ``model_path``, or a baseline); any
object with ``reset`` and ``decide`` plugs in without touching this node.

    ros2 run unvail_uav uav_node --ros-args --params-file config/paper.yaml -p policy:=expert
"""

from __future__ import annotations

from typing import Any

from rclpy.context import Context
from rclpy.parameter import Parameter

from unvail_model import rng as rngs
from unvail_model.clock import run_span
from unvail_model.errors import ConfigError
from unvail_model.policy import Observation, Policy
from unvail_model.uav import UavModel
from unvail_ros import topics
from unvail_ros.alive import start_alive
from unvail_ros.attempts import AttemptFence
from unvail_ros.codec import RecordCodec, raw_publish
from unvail_ros.graph_node import GraphNode
from unvail_ros.node_main import run_node
from unvail_ros.params import declare, declare_scenario, get
from unvail_ros.qos import PROTOCOL_QOS, TELEMETRY_QOS
from unvail_ros.sim_time import RecordClock
from unvail_ros.telemetry import uav_battery, uav_pose

__all__ = ["UavNode", "main"]


class UavNode(GraphNode):
    """The UAV. ``policy`` may also be passed in directly (tests, the evaluation harness)."""

    def __init__(self, *, node_name: str = "uav", context: Context | None = None,
                 parameter_overrides: list[Parameter] | None = None,
                 policy: Policy | None = None, **kwargs: Any) -> None:
        super().__init__(node_name, context=context, parameter_overrides=parameter_overrides,
                         automatically_declare_parameters_from_overrides=False, **kwargs)
        declare(self, "policy", "expert",
                "scheduler: expert, bc or rl (need model_path), max_queue, round_robin, ...")
        declare(self, "model_path", "", "checkpoint folder of the bc or rl policy")
        declare(self, "telemetry_period", 10,
                "publish pose and battery every this many events; 0: off")
        self.scenario = s = declare_scenario(self)
        self._span = run_span(s)  # seconds of ROS time per run
        self.n = s.ue_count
        self.telemetry_period = int(get(self, "telemetry_period"))
        if self.telemetry_period < 0:
            raise ConfigError(f"parameter 'telemetry_period' = {self.telemetry_period} is "
                              "invalid: allowed >= 0 (0 turns telemetry off)")
        if policy is None:
            from unvail_policy import make_policy

            name = str(get(self, "policy"))
            model_path = str(get(self, "model_path")) or None
            policy = make_policy(name, model_path=model_path)
        self.policy = policy
        self.uav: UavModel | None = None
        self.run = -1
        #: the attempt of ``run`` the UAV is in (records of another one are stale)
        self.attempt = 0.0
        self._run_f = -1.0   # ``run`` as decoded, for the per-record comparison
        self._decided = 0.0
        self.ue_sectors: tuple[int, ...] = ()
        self._initial_battery = 0.0
        fma = topics.msg_class(topics.FLOAT64_MULTI_ARRAY)
        n = self.n
        # Codecs bound once: one C call to decode or encode a record (see unvail_ros.codec).
        x2 = topics.Record(topics.X2, topics.x2_fields(n))
        self._unpack_x2 = RecordCodec(x2).unpacker()
        self._pack_grant = RecordCodec(topics.Record(topics.grant_topic(0),
                                                     topics.GRANT_FIELDS)).packer()
        self._pack_relay = RecordCodec(topics.Record(topics.RELAY, topics.RELAY_FIELDS)).packer()
        self._queues = x2.span("queue_length", n)   # positions by name (topics.Record)
        self._sectors = x2.span("sector", n)
        self._heads = x2.span("head_demand", n).start
        self._polls = x2.span("polled", n).start
        self.grant_pubs = [self.create_publisher(fma, topics.grant_topic(i), PROTOCOL_QOS)
                           for i in range(n)]
        self.relay_pub = self.create_publisher(fma, topics.RELAY, PROTOCOL_QOS)
        self.pose_pub = self.create_publisher(topics.msg_class(topics.POSE_STAMPED),
                                              topics.UAV_POSE, TELEMETRY_QOS)
        self.battery_pub = self.create_publisher(topics.msg_class(topics.BATTERY_STATE),
                                                 topics.UAV_BATTERY, TELEMETRY_QOS)
        self._send_grant = [raw_publish(p) for p in self.grant_pubs]
        self._send_relay = raw_publish(self.relay_pub)
        self._send_pose = raw_publish(self.pose_pub)
        self._send_battery = raw_publish(self.battery_pub)
        self.create_subscription(fma, topics.X2, self.on_x2, PROTOCOL_QOS, raw=True)
        # The clock follows the X2's times: no /clock message per event.
        self._set_time = RecordClock(self, self._span)
        # policy `human` (issue 10): /uav/command and /uav/autopilot in, /uav/decision out;
        # before the heartbeat's writer, so that the BS knows of /uav/decision by the time it
        # sees the UAV alive (it then waits for a recorder to take it)
        from .human_hook import HumanHook

        self._human = HumanHook.attach(self, policy, n)
        self._alive = start_alive(self, topics.UAV_ALIVE)   # for the BS (faults)
        self.fence = AttemptFence(self.get_logger(), "X2 records")

    def _start_run(self, run: int, attempt: float, sectors: tuple[int, ...]) -> None:
        s = self.scenario
        self.run, self._run_f, self.attempt = run, float(run), attempt
        self._decided = 0.0   # the last event decided in this attempt (see on_x2)
        self.ue_sectors = sectors
        self.uav = UavModel(scenario=s, ue_sectors=sectors,
                            rng=rngs.stream(s.seed, run, rngs.BATTERY))
        self._initial_battery = self.uav.battery
        self.policy.reset(s, sectors)

    def on_x2(self, data: bytes) -> None:
        v = self._unpack_x2(data)
        run_f, attempt, frame_f, event_f, t = v[0], v[1], v[2], v[3], v[4]
        if event_f == 0:   # an attempt's first record: enter it unless a newer one was seen
            if not self.fence.enter(run_f, attempt, (self._run_f, self.attempt)):
                return
            self._start_run(int(run_f), attempt, tuple(map(int, v[self._sectors])))
        elif attempt != self.attempt or run_f != self._run_f or event_f <= self._decided:
            # of an aborted attempt, of one this process never began, or handed again
            self.fence.drop()
            return
        self._decided = event_f
        self._set_time(run_f, t)
        uav = self.uav
        assert uav is not None
        active = uav.active_ue
        k, m = self.policy.decide(Observation(tuple(map(int, v[self._queues])), self.ue_sectors,
                                              uav.sector, active, int(event_f)))
        if self._human is not None:
            self._human.decided(run_f, attempt, frame_f, event_f, t, k)
        a = uav.act(k, m)
        self._send_grant[k](self._pack_grant(run_f, attempt, frame_f, event_f, t, k, m,
                                             a.sector, v[self._polls + k]))
        switched = 1.0 if a.switched else 0.0
        if v[self._queues.start + k] >= 1.0:   # UE k's head packet, relayed
            demand = v[self._heads + k]
            self._send_relay(self._pack_relay(
                run_f, attempt, frame_f, event_f, t, k, m, active, a.sector_before, a.sector,
                a.distance, 1.0, demand, uav.service_time(demand, a.distance), a.energy,
                switched, uav.battery))
        else:   # an empty queue: nothing to relay
            self._send_relay(self._pack_relay(
                run_f, attempt, frame_f, event_f, t, k, m, active, a.sector_before, a.sector,
                a.distance, 0.0, 0.0, 0.0, a.energy, switched, uav.battery))
        period = self.telemetry_period
        if period and event_f % period == 0:
            run = int(run_f)
            self._send_pose(uav_pose(self.scenario, run, t, a.sector, span=self._span))
            self._send_battery(uav_battery(run, t, uav.battery, self._initial_battery,
                                           span=self._span))


def main(args: list[str] | None = None) -> None:
    raise SystemExit(run_node(UavNode, args))


if __name__ == "__main__":
    main()
