"""The UE node: one UE's traffic and FIFO queue (``unvail_model.UeModel``) on the graph.

Subscribes ``/ue_<i>/poll`` (the BS asks for a buffer status report at an event's time: enqueue
the packets that arrived before it, report on ``/ue_<i>/bsr`` the queue length, the drops and
the time of the next arrival; at a frame's first event, first announce the frame's packets on
``/ue_<i>/arrivals``) and ``/ue_<i>/grant`` (the UAV serves this UE: send the head packet on
``/ue_<i>/uplink``). Publishes ``/ue_<i>/pose`` when a poll asks for it (every
``telemetry_period`` events of the BS).

Polls come from the BS and grants from the UAV, so one can overtake the other: each carries
a causal fence (a poll the grants before it, a grant the polls up to it), and the UE handles a
record only after those, holding it until then.

    ros2 run unvail_ue ue_node --ros-args --params-file config/paper.yaml -p ue_id:=3 \
        -r __node:=ue_3
"""

from __future__ import annotations

from collections import deque
from typing import Any

from rclpy.clock import Clock, ClockType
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

#: seconds between the looks at held polls and grants (one held across two looks is logged)
HELD_LOOK_S = 2.0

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
        # The causal fence (POLL_FIELDS' granted, GRANT_FIELDS' polled): the polls and grants
        # of this attempt handled, and those held until the other kind catches up.
        self._polls_done = self._grants_done = 0.0
        self._held_polls: deque[tuple[float, ...]] = deque()
        self._held_grants: deque[tuple[float, ...]] = deque()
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
                (*topics.INDEX, "report_pose", "granted"))
        self._unpack_grant = RecordCodec(topics.Record(
            topics.grant_topic(i), topics.GRANT_FIELDS)).unpacker((*topics.INDEX, "polled"))
        self._pack_arrivals = RecordCodec(topics.Record(
            topics.arrivals_topic(i), topics.ARRIVALS_FIELDS)).packer()
        self._pack_bsr = RecordCodec(topics.Record(
            topics.bsr_topic(i), topics.BSR_FIELDS)).packer()
        self._pack_uplink = RecordCodec(topics.Record(
            topics.uplink_topic(i), topics.UPLINK_FIELDS)).packer()
        self.bsr_pub = self.create_publisher(fma, topics.bsr_topic(i), PROTOCOL_QOS)
        self.arrivals_pub = self.create_publisher(fma, topics.arrivals_topic(i), PROTOCOL_QOS)
        self.uplink_pub = self.create_publisher(fma, topics.uplink_topic(i), PROTOCOL_QOS)
        self.pose_pub = self.create_publisher(topics.msg_class(topics.POINT_STAMPED),
                                              topics.ue_pose_topic(i), TELEMETRY_QOS)
        self._send_bsr = raw_publish(self.bsr_pub)
        self._send_arrivals = raw_publish(self.arrivals_pub)
        self._send_uplink = raw_publish(self.uplink_pub)
        self._send_pose = raw_publish(self.pose_pub)
        self.create_subscription(fma, topics.poll_topic(i), self.on_poll, PROTOCOL_QOS, raw=True)
        self.create_subscription(fma, topics.grant_topic(i), self.on_grant, PROTOCOL_QOS,
                                 raw=True)
        # The clock follows the polls' and grants' times: no /clock message per event.
        self._set_time = RecordClock(self, self._span)
        self._alive = start_alive(self, topics.ue_alive_topic(i))   # for the BS (faults)
        self.fence = AttemptFence(self.get_logger(), "polls and grants")
        # A record held across two looks (HELD_LOOK_S apart) is said once in the log: what it
        # waits for. Only a lost record or a fault holds one that long (the BS then re-runs).
        self._held_seen: tuple[float, ...] | None = None
        self._held_said: tuple[float, ...] | None = None
        self.create_timer(HELD_LOOK_S, self._look_held,
                          clock=Clock(clock_type=ClockType.STEADY_TIME))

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
        self._polls_done = self._grants_done = 0.0
        self._held_polls.clear()
        self._held_grants.clear()
        self.model = UeModel(ue_id=i, arrival_rate=self.arrival_rate, sector=self.sector,
                             queue_limit=s.queue_limit, packets_per_frame=s.packets_per_frame,
                             service_rate=s.service_rate,
                             rng=rngs.stream(s.seed, run, rngs.TRAFFIC + i))
        self.mobility = UeMobility(sector=self.sector, sector_count=s.sector_count,
                                   cell_radius=s.cell_radius, sigma=s.mobility_sigma,
                                   rng=rngs.stream(s.seed, run, rngs.MOBILITY + i))

    # The callbacks run once per event or more: they keep to floats as decoded (run, frame and
    # event are whole numbers; ``==`` and ``%`` treat 3.0 as 3) and bound C calls.
    def on_poll(self, data: bytes) -> None:
        v = self._unpack_poll(data)
        run_f, attempt, event_f = v[0], v[1], v[3]
        if event_f == 0:   # an attempt's first record: enter it unless a newer one was seen
            if not self.fence.enter(run_f, attempt, (self._run_f, self.attempt)):
                return
            self._start_run(int(run_f), attempt)
        elif attempt != self.attempt or run_f != self._run_f or event_f <= self._polled:
            # of an aborted attempt, of one this process never began, or handed again
            self.fence.drop()
            return
        self._polled = event_f
        if v[6] > self._grants_done or self._held_polls:   # a grant before it is on its way
            self._held_polls.append(v)
        else:
            self._poll(v)
            if self._held_grants:   # grants held for this poll
                self._release()

    def _poll(self, v: tuple[float, ...]) -> None:
        run_f, attempt, frame_f, event_f, t, report_pose = v[0], v[1], v[2], v[3], v[4], v[5]
        self._set_time(run_f, t)
        model = self.model
        assert model is not None
        if event_f % self._events_per_frame == 0:
            model.start_frame(int(frame_f), 0.0 if frame_f == 0 else t)
            self._announce(run_f, attempt, frame_f, event_f, t, model)
        drops = model.advance_to(t)
        self._send_bsr(self._pack_bsr(run_f, attempt, frame_f, event_f, t, self.ue_id,
                                      len(model.queue), drops, model.generated, model.sector,
                                      model.next_arrival))
        if report_pose:
            assert self.mobility is not None
            x, y = self.mobility.advance_to(t)
            self._send_pose(ue_pose(int(run_f), t, x, y, span=self._span))
        self._polls_done += 1.0

    def _announce(self, run_f: float, attempt: float, frame_f: float, event_f: float, t: float,
                  model: UeModel) -> None:
        """``/ue_<i>/arrivals``: the packets generated that have not arrived yet."""
        times, demands = model.pending()
        total, slots = len(times), topics.ARRIVALS_SLOTS
        for first in range(0, max(total, 1), slots):
            chunk_t, chunk_d = times[first:first + slots], demands[first:first + slots]
            pad = [0.0] * (slots - len(chunk_t))
            self._send_arrivals(self._pack_arrivals(
                run_f, attempt, frame_f, event_f, t, self.ue_id, model.sector, first,
                len(chunk_t), total,
                *chunk_t, *pad, *chunk_d, *pad))

    def on_grant(self, data: bytes) -> None:
        v = self._unpack_grant(data)
        run_f, attempt, event_f = v[0], v[1], v[3]
        if attempt != self.attempt or run_f != self._run_f or self.model is None or \
                event_f <= self._granted:
            # A grant of an aborted attempt: late, or history a restarted UE is handed by the
            # UAV's transient-local writer (docs/faults.md). Never served.
            self.fence.drop()
            return
        self._granted = event_f
        if v[5] > self._polls_done or self._held_grants:   # a poll up to it is on its way
            self._held_grants.append(v)
        else:
            self._grant(v)
            if self._held_polls:   # polls held for this grant
                self._release()

    def _grant(self, v: tuple[float, ...]) -> None:
        run_f, attempt, frame_f, event_f, t = v[0], v[1], v[2], v[3], v[4]
        self._set_time(run_f, t)
        assert self.model is not None
        demand = self.model.serve()
        self._send_uplink(self._pack_uplink(run_f, attempt, frame_f, event_f, t, self.ue_id,
                                            0.0 if demand is None else 1.0, demand or 0.0))
        self._grants_done += 1.0

    def _look_held(self) -> None:
        polls, grants = self._held_polls, self._held_grants
        head = polls[0] if polls else grants[0] if grants else None
        if head is not None and head is self._held_seen and head is not self._held_said:
            self._held_said = head
            if polls and head is polls[0]:
                what = (f"poll of event {int(head[3])} follows {int(head[6])} grant(s) of "
                        f"the attempt; {int(self._grants_done)} came")
            else:
                what = (f"grant of event {int(head[3])} follows {int(head[5])} poll(s) of "
                        f"the attempt; {int(self._polls_done)} came")
            self.get_logger().warning(
                f"run {self.run} attempt {int(self.attempt)}: held for over {HELD_LOOK_S:g} s: "
                f"{what} ({len(polls)} poll(s), {len(grants)} grant(s) held)")
        self._held_seen = head

    def _release(self) -> None:
        """Handle the held records whose fence is passed now, in causal order."""
        polls, grants = self._held_polls, self._held_grants
        while True:
            if polls and polls[0][6] <= self._grants_done:
                self._poll(polls.popleft())
            elif grants and grants[0][5] <= self._polls_done:
                self._grant(grants.popleft())
            else:
                return


def main(args: list[str] | None = None) -> None:
    raise SystemExit(run_node(UeNode, args))


if __name__ == "__main__":
    main()
