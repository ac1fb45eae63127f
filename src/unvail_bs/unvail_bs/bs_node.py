"""The neighbour BS node: the graph's timing reference and scheduler bookkeeping.

Per event it publishes ``/clock``, polls the UEs whose buffer can have changed by itself
(``/ue_<i>/poll``: a frame's first event, a passed ``next_arrival``, every ``telemetry_period``
events) and collects their ``/ue_<i>/bsr``, forwards every buffer's length with the UE sectors
as X2 scheduling information (``/x2/scheduling``) to the UAV, receives the relayed packet
(``/uav/relay``), accounts the frame metrics (``/bs/frame_metrics``) and advances time. Between
polls it keeps each buffer's length from the last report minus the packets relayed since. It
runs ``runs`` runs of ``frames`` frames, starting once every protocol topic is matched.

    ros2 run unvail_bs bs_node --ros-args --params-file config/paper.yaml -p output_dir:=out
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

from rclpy.clock import Clock, ClockType
from rclpy.context import Context
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.task import Future

from unvail_model.clock import EventClock, ros_time_ns
from unvail_model.errors import ConfigError
from unvail_model.metrics import EventRecord, FrameMetrics, RunMetrics
from unvail_model.orbit import HOVER
from unvail_model.output import FramesWriter, write_json_atomic
from unvail_ros import topics
from unvail_ros.codec import RecordCodec, encode_clock, raw_publish
from unvail_ros.node_main import run_node
from unvail_ros.params import declare, declare_scenario, get
from unvail_ros.qos import CLOCK_QOS, PROTOCOL_QOS, TELEMETRY_QOS
from unvail_ros.sim_time import ClockSetter

__all__ = ["BsNode", "RunStatus", "main"]


class RunStatus:
    """How one run ended."""

    __slots__ = ("run", "events", "end_reason", "longest_session", "end_time")

    def __init__(self, run: int, events: int, end_reason: str, longest_session: int,
                 end_time: float) -> None:
        self.run, self.events, self.end_reason = run, events, end_reason
        self.longest_session, self.end_time = longest_session, end_time

    def as_dict(self) -> dict[str, Any]:
        return {k: getattr(self, k) for k in self.__slots__}


class BsNode(Node):
    """Drives the lockstep graph. ``done`` completes when every run has ended."""

    def __init__(self, *, node_name: str = "bs", context: Context | None = None,
                 parameter_overrides: list[Parameter] | None = None, **kwargs: Any) -> None:
        super().__init__(node_name, context=context, parameter_overrides=parameter_overrides,
                         automatically_declare_parameters_from_overrides=False, **kwargs)
        declare(self, "output_dir", "", "write frames.csv and summary.json here ('' : don't)")
        declare(self, "discovery_timeout", 60.0,
                "seconds to wait for every protocol topic to be matched before giving up")
        declare(self, "extra_subscribers", 0,
                "extra subscribers (e.g. a recorder) every topic must have before starting")
        declare(self, "first_run", 0, "index of the first run (runs first_run .. +runs-1)")
        declare(self, "telemetry_period", 10,
                "poll every UE, and ask for its position, every this many events; 0: off")
        self.scenario = s = declare_scenario(self)
        self.n = s.ue_count
        self._decision_delay = s.decision_delay
        self.first_run = int(get(self, "first_run"))
        self.extra_subscribers = int(get(self, "extra_subscribers"))
        self.discovery_timeout = float(get(self, "discovery_timeout"))
        self.telemetry_period = int(get(self, "telemetry_period"))
        if self.first_run < 0 or self.extra_subscribers < 0 or self.discovery_timeout <= 0:
            raise ConfigError("parameters 'first_run' and 'extra_subscribers' must be >= 0 "
                              "and 'discovery_timeout' > 0")
        if self.telemetry_period < 0:
            raise ConfigError(f"parameter 'telemetry_period' = {self.telemetry_period} is "
                              "invalid: allowed >= 0 (0 turns telemetry off)")
        out = str(get(self, "output_dir"))
        self.output_dir = out or None
        self.done: Future = Future()
        self.exit_code = 0
        self.on_frame: Callable[[FrameMetrics], None] | None = None
        self.on_run_end: Callable[[RunStatus], None] | None = None
        self.trace: list[EventRecord] | None = None
        self.statuses: list[RunStatus] = []
        self.frames: list[FrameMetrics] = []
        self.stop_requested = False
        self.started_at: float | None = None
        self.finished_at: float | None = None
        fma = topics.msg_class(topics.FLOAT64_MULTI_ARRAY)
        n = self.n
        # Codecs bound once: one C call to decode or encode a record (see unvail_ros.codec).
        self._pack_poll = RecordCodec(topics.Record(topics.poll_topic(0), topics.POLL_FIELDS)
                                      ).packer()
        self._unpack_bsr = RecordCodec(topics.Record(topics.bsr_topic(0), topics.BSR_FIELDS)
                                       ).unpacker(("queue_length", "dropped", "sector",
                                                   "next_arrival"))
        self._pack_x2 = RecordCodec(topics.Record(topics.X2, topics.x2_fields(n))).packer()
        self._unpack_relay = RecordCodec(topics.Record(topics.RELAY, topics.RELAY_FIELDS)
                                         ).unpacker()
        self._fm = RecordCodec(topics.Record(topics.FRAME_METRICS, topics.frame_metrics_fields()))
        self.clock_pub = self.create_publisher(topics.msg_class(topics.CLOCK_TYPE),
                                               topics.CLOCK, CLOCK_QOS)
        self.poll_pubs = [self.create_publisher(fma, topics.poll_topic(i), PROTOCOL_QOS)
                          for i in range(n)]
        self.x2_pub = self.create_publisher(fma, topics.X2, PROTOCOL_QOS)
        self.fm_pub = self.create_publisher(fma, topics.FRAME_METRICS, TELEMETRY_QOS)
        self._send_clock = raw_publish(self.clock_pub)
        self._send_poll = [raw_publish(p) for p in self.poll_pubs]
        self._send_x2 = raw_publish(self.x2_pub)
        # The BS is the time reference: it sets its own clock to each /clock it publishes.
        self._set_clock = ClockSetter(self)
        # The BS's view of the UEs, as decoded (floats): each buffer's length (the last BSR's,
        # minus the packets relayed since), sector and announced next arrival; the drops
        # reported at the current event and how many polled UEs have not reported yet.
        self._queue = [0.0] * n
        self._sectors = [0.0] * n
        self._next_arrival = [0.0] * n
        self._dropped = 0.0
        self._waiting = 0
        self._epf = s.events_per_frame
        self._index: tuple[int, int, int, float] = (0, 0, 0, 0.0)
        self._bsr_subs = [
            self.create_subscription(fma, topics.bsr_topic(i), self._make_bsr_cb(i),
                                     PROTOCOL_QOS, raw=True) for i in range(n)]
        self._relay_sub = self.create_subscription(fma, topics.RELAY, self.on_relay,
                                                   PROTOCOL_QOS, raw=True)
        # (not `_clock`: that is rclpy Node's ROS clock, which get_clock() returns)
        self._event_clock: EventClock | None = None
        self._metrics: RunMetrics | None = None
        self._writer: FramesWriter | None = None
        self._run = self.first_run
        self._wait_started = time.monotonic()
        self._ready_timer = self.create_timer(
            0.01, self._poll_ready, clock=Clock(clock_type=ClockType.STEADY_TIME))

    def drive_clocks(self, nodes: list[Node]) -> None:
        """Set the clocks of ``nodes`` (same process) as ``/clock`` is published, in place of
        their ``/clock`` subscriptions (see ``unvail_ros.sim_time.ClockSetter.drive``)."""
        self._set_clock.drive(nodes)

    # -- start-up ------------------------------------------------------------------------------
    def missing_matches(self) -> list[str]:
        """What is not matched yet (empty when the graph is ready)."""
        missing = []
        extra = self.extra_subscribers
        for i, pub in enumerate(self.poll_pubs):
            if pub.get_subscription_count() < 1 + extra:
                missing.append(f"{topics.poll_topic(i)}: UE {i} not subscribed")
        if self.x2_pub.get_subscription_count() < 1 + extra:
            missing.append(f"{topics.X2}: no UAV subscribed")
        for i, sub in enumerate(self._bsr_subs):
            if sub.get_publisher_count() < 1:
                missing.append(f"{topics.bsr_topic(i)}: UE {i} not publishing")
        if self._relay_sub.get_publisher_count() < 1:
            missing.append(f"{topics.RELAY}: no UAV publishing")
        for i in range(self.n):
            for name in (topics.grant_topic(i), topics.uplink_topic(i)):
                if self.count_publishers(name) < 1 or self.count_subscribers(name) < 1 + extra:
                    missing.append(f"{name}: not matched")
        if extra:
            watched = [topics.CLOCK, topics.RELAY, topics.FRAME_METRICS, topics.UAV_POSE,
                       topics.UAV_BATTERY]
            for i in range(self.n):
                watched += [topics.bsr_topic(i), topics.ue_pose_topic(i)]
            for name in watched:
                # The BS's own subscriptions count too (BSR, relay): add them.
                own = 1 if name == topics.RELAY or name.endswith("/bsr") else 0
                if self.count_subscribers(name) < extra + own:
                    missing.append(f"{name}: {extra} extra subscriber(s) missing")
        return missing

    def _poll_ready(self) -> None:
        missing = self.missing_matches()
        if not missing:
            self._ready_timer.cancel()
            self.destroy_timer(self._ready_timer)
            self._begin()
            return
        if time.monotonic() - self._wait_started > self.discovery_timeout:
            self._ready_timer.cancel()
            self.get_logger().error(
                f"gave up waiting for the graph after {self.discovery_timeout:.0f} s; not "
                f"matched: {'; '.join(missing[:6])}. Start the UE nodes (ue_id 0..{self.n - 1}) "
                "and the UAV node with the same parameter file and ROS_DOMAIN_ID.")
            self.exit_code = 3
            self._finish()

    def _begin(self) -> None:
        self.started_at = time.perf_counter()
        if self.output_dir:
            from pathlib import Path

            self._writer = FramesWriter(Path(self.output_dir) / "frames.csv")
        self._start_run(self._run)

    # -- runs ------------------------------------------------------------------------------------
    def _start_run(self, run: int) -> None:
        s = self.scenario
        self._run = run
        self._event_clock = EventClock(s, run, s.frames)
        self._metrics = RunMetrics(run, s.packet_length)
        self._publish_event()

    # The callbacks below run once or more per event: bound C calls, few attribute lookups.
    def _publish_event(self) -> None:
        c = self._event_clock
        assert c is not None
        run, event, t = c.run, c.event, c.time
        frame = event // self._epf
        self._index = (run, frame, event, t)
        ns = ros_time_ns(run, t)
        self._set_clock(ns)
        self._send_clock(encode_clock(ns))
        self._dropped = 0.0
        period = self.telemetry_period
        if event % self._epf == 0 or (period and event % period == 0):
            polled: list[int] | range = range(self.n)
            report_pose = 1.0 if period and event % period == 0 else 0.0
        else:
            na = self._next_arrival
            polled = [i for i in range(self.n) if na[i] < t]
            report_pose = 0.0
            if not polled:  # no buffer can have changed: the X2 information is current
                self._send_x2(self._pack_x2(run, frame, event, t, self.n, *self._queue,
                                            *self._sectors, 0.0))
                return
        self._waiting = len(polled)
        pack, send = self._pack_poll, self._send_poll
        for i in polled:
            send[i](pack(run, frame, event, t, i, report_pose))

    def _make_bsr_cb(self, i: int) -> Callable[[bytes], None]:
        unpack, n = self._unpack_bsr, self.n
        queue, sectors, next_arrival = self._queue, self._sectors, self._next_arrival

        def on_bsr(data: bytes) -> None:
            queue[i], dropped, sectors[i], next_arrival[i] = unpack(data)
            self._dropped += dropped
            self._waiting -= 1
            if self._waiting == 0:
                self._send_x2(self._pack_x2(*self._index, n, *queue, *sectors, self._dropped))
        return on_bsr

    def on_relay(self, data: bytes) -> None:
        (run, frame_f, event_f, t, ue, move, active, before, sector, distance, delivered,
         demand, service, energy, switched, battery) = self._unpack_relay(data)
        c, m = self._event_clock, self._metrics
        assert c is not None and m is not None
        frame = int(frame_f)
        dropped = int(self._dropped)
        was_delivered = delivered > 0.5
        if self.trace is not None:
            self.trace.append(EventRecord(
                int(run), frame, int(event_f), t, tuple(map(int, self._queue)), int(active),
                int(before), int(ue), int(move), int(sector), int(distance), was_delivered,
                demand, service, energy, battery, dropped))
        if was_delivered:  # the UE's buffer lost its head packet
            self._queue[int(ue)] -= 1.0
        c.advance(service if was_delivered else self._decision_delay)
        closed = m.add_event(frame, dropped, was_delivered, service, energy, switched > 0.5,
                             move != HOVER, battery, c.time)
        if closed is not None:
            self._frame_done(closed)
        if battery <= 0.0:
            self._end_run("battery_depleted")
        elif c.event >= c.total_events:
            self._end_run("completed")
        elif self.stop_requested:
            self._end_run("interrupted")
        else:
            self._publish_event()

    def _frame_done(self, row: FrameMetrics) -> None:
        self.frames.append(row)
        self.fm_pub.publish(self._fm.encode([float(v) for v in row.as_dict().values()]))
        if self._writer is not None:
            self._writer.write(row)
        if self.on_frame is not None:
            self.on_frame(row)

    def _end_run(self, reason: str) -> None:
        c, m = self._event_clock, self._metrics
        assert c is not None and m is not None
        # An interrupted run keeps its finished frames only; a partial frame is not a row.
        last = m.close_frame() if reason != "interrupted" else None
        if last is not None:
            self._frame_done(last)
        status = RunStatus(c.run, c.event, reason, m.longest_session, c.time)
        self.statuses.append(status)
        if reason == "battery_depleted":
            self.get_logger().warning(
                f"run {c.run}: the UAV's battery is empty after {c.event} events; the run "
                "ends here")
        if self.on_run_end is not None:
            self.on_run_end(status)
        next_run = c.run + 1
        if reason != "interrupted" and not self.stop_requested and \
                next_run < self.first_run + self.scenario.runs:
            self._start_run(next_run)
        else:
            self._finish()

    def request_stop(self) -> None:
        """End the current run after the current event, then finish (used on Ctrl-C)."""
        self.stop_requested = True

    def _finish(self) -> None:
        self.finished_at = time.perf_counter()
        if self._writer is not None:
            self._writer.close()
            self._write_summary()
        if not self.done.done():
            self.done.set_result(self.exit_code)

    def _write_summary(self) -> None:
        from pathlib import Path

        assert self.output_dir is not None
        completed = (len(self.statuses) == self.scenario.runs and
                     all(s.end_reason != "interrupted" for s in self.statuses))
        events = sum(s.events for s in self.statuses)
        wall = (self.finished_at or 0.0) - (self.started_at or 0.0)
        write_json_atomic(Path(self.output_dir) / "summary.json", {
            "engine": "graph-processes",
            "completed": completed,
            "scenario": self.scenario.to_parameters(),
            "seed": self.scenario.seed,
            "runs": [s.as_dict() for s in self.statuses],
            "events": events,
            "wall_time": wall,
            "events_per_second": events / wall if wall > 0 else 0.0,
        })

    def close(self) -> None:
        """Flush outputs when the node is torn down before finishing (Ctrl-C)."""
        if not self.done.done():
            self.stop_requested = True
            self._finish()


def main(args: list[str] | None = None) -> None:
    raise SystemExit(run_node(BsNode, args))


if __name__ == "__main__":
    main()
