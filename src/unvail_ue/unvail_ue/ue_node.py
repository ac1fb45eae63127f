"""The UE node: one UE's traffic and FIFO queue (``unvail_model.UeModel``) on the graph.

Subscribes ``/ue_<i>/poll`` (the BS asks for a buffer status report at an event's time: enqueue
the packets that arrived before it, report on ``/ue_<i>/bsr`` the queue length, the drops and
the time of the next arrival) and ``/ue_<i>/grant`` (the UAV serves this UE: send the head packet
on ``/ue_<i>/uplink``). Publishes ``/ue_<i>/pose`` when a poll asks for it (every
``telemetry_period`` events of the BS).

    ros2 run unvail_ue ue_node --ros-args --params-file config/paper.yaml -p ue_id:=3 \
        -r __node:=ue_3
"""

from __future__ import annotations

from typing import Any

from rclpy.context import Context
from rclpy.parameter import Parameter

from unvail_model import rng as rngs
from unvail_model.clock import run_span
from unvail_model.errors import ConfigError
from unvail_model.ue import UeMobility, UeModel
from unvail_ros import topics
from unvail_ros.alive import start_alive
from unvail_ros.attempts import AttemptFence
from unvail_ros.codec import RecordCodec, raw_publish
from unvail_ros.graph_node import GraphNode
from unvail_ros.node_main import run_node
from unvail_ros.params import declare, declare_scenario, get
from unvail_ros.qos import PROTOCOL_QOS, TELEMETRY_QOS
from unvail_ros.sim_time import RecordClock
from unvail_ros.telemetry import ue_pose

__all__ = ["UeNode", "main"]


class UeNode(GraphNode):
    """One UE. Its model is rebuilt, from the run's own random stream, when a run starts."""

    def __init__(self, *, node_name: str = "ue_node", context: Context | None = None,
                 parameter_overrides: list[Parameter] | None = None, **kwargs: Any) -> None:
        super().__init__(node_name, context=context, parameter_overrides=parameter_overrides,
                         automatically_declare_parameters_from_overrides=False, **kwargs)
        declare(self, "ue_id", 0, "this UE's id, 0..ue_count-1")
        declare(self, "arrival_rate", 0.0,
                "this UE's arrival rate, packets/s; 0 takes arrival_rates[ue_id]")
        declare(self, "sector", -1, "this UE's sector; -1 takes ue_sectors[ue_id]")
        self.scenario = declare_scenario(self)
        self._span = run_span(self.scenario)  # seconds of ROS time per run
        self.ue_id = int(get(self, "ue_id"))
        n = self.scenario.ue_count
        if not 0 <= self.ue_id < n:
            raise ConfigError(f"parameter 'ue_id' = {self.ue_id} is invalid: allowed 0 to "
                              f"ue_count - 1 = {n - 1}")
        rate = float(get(self, "arrival_rate"))
        if rate < 0:
            raise ConfigError(f"parameter 'arrival_rate' = {rate} is invalid: allowed > 0, "
                              "or 0 to take arrival_rates[ue_id]")
        self.arrival_rate = rate or self.scenario.arrival_rates[self.ue_id]
        sector = int(get(self, "sector"))
        if sector >= self.scenario.sector_count or sector < -1:
            raise ConfigError(f"parameter 'sector' = {sector} is invalid: allowed 0 to "
                              f"{self.scenario.sector_count - 1}, or -1 for ue_sectors[ue_id]")
        self._sector_override = sector
        self.model: UeModel | None = None
        self.mobility: UeMobility | None = None
        # Events of the grants that took a packet since the last poll. At a telemetry event
        # the BS does not wait for the BSR of a UE whose buffer cannot have changed, so in
        # principle that event's grant could overtake its poll; the BSR then still reports
        # the queue as it was at the poll (no arrivals happen between: the UE was not due).
        self._pops: list[float] = []
        self.run = -1
        #: the attempt of ``run`` this UE is in (records of another one are stale)
        self.attempt = 0.0
        self._run_f = -1.0   # ``run`` as decoded, for the per-record comparison
        self._polled, self._granted = 0.0, -1.0
        i = self.ue_id
        self._events_per_frame = self.scenario.events_per_frame
        fma = topics.msg_class(topics.FLOAT64_MULTI_ARRAY)
        # Codecs bound once: one C call to decode or encode a record (see unvail_ros.codec).
        self._unpack_poll = RecordCodec(topics.Record(
            topics.poll_topic(i), topics.POLL_FIELDS)).unpacker(
                ("run", "attempt", "frame", "event", "time", "report_pose"))
        self._unpack_grant = RecordCodec(topics.Record(
            topics.grant_topic(i), topics.GRANT_FIELDS)).unpacker(topics.INDEX)
        self._pack_bsr = RecordCodec(topics.Record(
            topics.bsr_topic(i), topics.BSR_FIELDS)).packer()
        self._pack_uplink = RecordCodec(topics.Record(
            topics.uplink_topic(i), topics.UPLINK_FIELDS)).packer()
        self.bsr_pub = self.create_publisher(fma, topics.bsr_topic(i), PROTOCOL_QOS)
        self.uplink_pub = self.create_publisher(fma, topics.uplink_topic(i), PROTOCOL_QOS)
        self.pose_pub = self.create_publisher(topics.msg_class(topics.POINT_STAMPED),
                                              topics.ue_pose_topic(i), TELEMETRY_QOS)
        self._send_bsr = raw_publish(self.bsr_pub)
        self._send_uplink = raw_publish(self.uplink_pub)
        self._send_pose = raw_publish(self.pose_pub)
        self.create_subscription(fma, topics.poll_topic(i), self.on_poll, PROTOCOL_QOS, raw=True)
        self.create_subscription(fma, topics.grant_topic(i), self.on_grant, PROTOCOL_QOS,
                                 raw=True)
        # The clock follows the polls' and grants' times: no /clock message per event.
        self._set_time = RecordClock(self, self._span)
        self._alive = start_alive(self, topics.ue_alive_topic(i))   # for the BS (faults)
        self.fence = AttemptFence(self.get_logger(), "polls and grants")

    @property
    def sector(self) -> int:
        if self._sector_override >= 0:
            return self._sector_override
        return self.scenario.sectors_for_run(max(self.run, 0))[self.ue_id]

    def _start_run(self, run: int, attempt: float) -> None:
        s, i = self.scenario, self.ue_id
        self.run, self._run_f, self.attempt = run, float(run), attempt
        # the last event polled and granted in this attempt: a record of an event not after
        # it is one handed again (history given to a reader matched anew), never acted on
        self._polled, self._granted = 0.0, -1.0
        self._pops.clear()
        self.model = UeModel(ue_id=i, arrival_rate=self.arrival_rate, sector=self.sector,
                             queue_limit=s.queue_limit, packets_per_frame=s.packets_per_frame,
                             service_rate=s.service_rate,
                             rng=rngs.stream(s.seed, run, rngs.TRAFFIC + i))
        self.mobility = UeMobility(sector=self.sector, sector_count=s.sector_count,
                                   cell_radius=s.cell_radius, sigma=s.mobility_sigma,
                                   rng=rngs.stream(s.seed, run, rngs.MOBILITY + i))

    # The two callbacks run once per event or more: they keep to floats as decoded (run, frame
    # and event are whole numbers; ``==`` and ``%`` treat 3.0 as 3) and bound C calls.
    def on_poll(self, data: bytes) -> None:
        run_f, attempt, frame_f, event_f, t, report_pose = self._unpack_poll(data)
        if event_f == 0:   # an attempt's first record: enter it unless a newer one was seen
            if not self.fence.enter(run_f, attempt, (self._run_f, self.attempt)):
                return
            self._start_run(int(run_f), attempt)
        elif attempt != self.attempt or run_f != self._run_f or event_f <= self._polled:
            # of an aborted attempt, of one this process never began, or handed again
            self.fence.drop()
            return
        self._polled = event_f
        self._set_time(run_f, t)
        model = self.model
        assert model is not None
        if event_f % self._events_per_frame == 0:
            model.start_frame(int(frame_f), 0.0 if frame_f == 0 else t)
        drops = model.advance_to(t)
        queue_length = len(model.queue)
        pops = self._pops
        if pops:   # grants before this poll: of earlier events, or (late poll) of this or later
            pops[:] = [e for e in pops if e >= event_f]
            queue_length += len(pops)
        self._send_bsr(self._pack_bsr(run_f, attempt, frame_f, event_f, t, self.ue_id,
                                      queue_length, drops, model.generated, model.sector,
                                      model.next_arrival))
        if report_pose:
            assert self.mobility is not None
            x, y = self.mobility.advance_to(t)
            self._send_pose(ue_pose(int(run_f), t, x, y, span=self._span))

    def on_grant(self, data: bytes) -> None:
        run_f, attempt, frame_f, event_f, t = self._unpack_grant(data)
        if attempt != self.attempt or run_f != self._run_f or self.model is None or \
                event_f <= self._granted:
            # A grant of an aborted attempt: late, or history a restarted UE is handed by the
            # UAV's transient-local writer (docs/faults.md). Never served.
            self.fence.drop()
            return
        self._granted = event_f
        self._set_time(run_f, t)
        demand = self.model.serve()
        if demand is None:
            self._send_uplink(self._pack_uplink(run_f, attempt, frame_f, event_f, t, self.ue_id,
                                                0.0, 0.0))
        else:
            self._pops.append(event_f)
            self._send_uplink(self._pack_uplink(run_f, attempt, frame_f, event_f, t,
                                                self.ue_id, 1.0, demand))


def main(args: list[str] | None = None) -> None:
    raise SystemExit(run_node(UeNode, args))


if __name__ == "__main__":
    main()
