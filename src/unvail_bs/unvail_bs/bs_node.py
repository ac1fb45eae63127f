"""The neighbour BS node: the graph's timing reference and scheduler bookkeeping.

Per event it publishes ``/clock``, polls the UEs whose buffer can have changed by itself
(``/ue_<i>/poll``: a frame's first event, a packet arrived, every ``telemetry_period``
events), forwards every buffer's length, sector and head packet's service demand as X2
scheduling information (``/x2/scheduling``) to the UAV, receives the relayed packet
(``/uav/relay``), accounts the frame metrics (``/bs/frame_metrics``) and advances time. It
knows the buffers from its mirror of the UEs (``unvail_bs.mirror``: at a frame's first event it
waits for each UE's announcement of the frame's packets, ``/ue_<i>/arrivals``), so it waits
for nothing else than the relay; the UEs' BSRs and uplinks are checked against the mirror as
they come, and a run ends once all of them agreed. It runs ``runs`` runs of ``frames`` frames,
starting once every protocol topic is matched.

    ros2 run unvail_bs bs_node --ros-args --params-file config/paper.yaml -p output_dir:=out

Faults (``unvail_bs.faults``, docs/faults.md): a node that dies, stops, restarts or answers
what cannot be right is noticed, named with run, attempt, frame and event; the BS holds the
graph and re-runs the interrupted run as its next attempt once the node is back (every record
carries its attempt; the nodes drop older ones, so its frames equal an undisturbed run's).
A run ends only once a recorder holds all of it (``unvail_bs.recording``). ``resume``
continues an ``output_dir`` of a BS that was killed, above every attempt it had begun.

Exit codes: 0 every run ran (or ended on an empty battery); 2 a parameter is invalid; 3 the
graph never became ready within ``discovery_timeout``; 4 a node was lost mid-run and did not
come back within ``rejoin_timeout`` (``summary.json``: ``"failure"`` names it; ``frames.csv``
keeps every finished frame); 5 a run got answers that cannot be right (the BS's checks) in
``max_attempts`` attempts; 130 stopped by SIGINT/SIGTERM.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from rclpy.clock import Clock, ClockType
from rclpy.context import Context
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.task import Future

from unvail_model.clock import EventClock, run_span
from unvail_model.metrics import EventRecord, FrameMetrics, RunMetrics
from unvail_model.orbit import HOVER
from unvail_model.output import FramesWriter
from unvail_model.summary import Failure, RunStatus, write_summary
from unvail_ros import topics
from unvail_ros.codec import RecordCodec, raw_publish
from unvail_ros.graph_node import GraphNode
from unvail_ros.node_main import run_node
from unvail_ros.params import declare_scenario
from unvail_ros.qos import CLOCK_QOS, LIVELINESS_QOS, PROTOCOL_QOS, TELEMETRY_QOS
from unvail_ros.sim_time import ClockOut, ClockSetter

from . import checks
from .faults import EXIT_INCONSISTENT, EXIT_NODE_LOST, EXIT_NOT_READY, FaultWatch
from .lookahead import Lookahead
from .matching import ReadyWait, missing_matches
from .mirror import UeMirror
from .parameters import declare_bs_parameters
from .recording import RecorderConfirmation
from .session import SessionEnd, ask_policy, restore, session_record

__all__ = ["BsNode", "RunStatus", "main", "EXIT_NOT_READY", "EXIT_NODE_LOST",
           "EXIT_INCONSISTENT"]


class BsNode(Lookahead, GraphNode):
    """Drives the lockstep graph. ``done`` completes when every run has ended."""

    def __init__(self, *, node_name: str = "bs", context: Context | None = None,
                 parameter_overrides: list[Parameter] | None = None, **kwargs: Any) -> None:
        super().__init__(node_name, context=context, parameter_overrides=parameter_overrides,
                         automatically_declare_parameters_from_overrides=False, **kwargs)
        p = declare_bs_parameters(self)
        self.scenario = s = declare_scenario(self)
        self._span = run_span(s)  # seconds of ROS time per run
        self.n = s.ue_count
        self._decision_delay = s.decision_delay
        self.first_run, self.extra_subscribers = p.first_run, p.extra_subscribers
        self.expect_recorder = p.recorder
        self.discovery_timeout, self.telemetry_period = p.discovery_timeout, p.telemetry_period
        self.max_attempts, self.output_dir, self.resume = p.max_attempts, p.output_dir, p.resume
        timeouts = {"response_timeout": p.response_timeout, "rejoin_timeout": p.rejoin_timeout}
        self.done: Future = Future()
        self.exit_code = 0
        self.on_frame: Callable[[FrameMetrics], None] | None = None
        self.on_run_end: Callable[[RunStatus], None] | None = None
        #: Called with the run's index when a lost node came back and the run is re-run (its
        #: frames handed to ``on_frame`` so far belong to an aborted attempt: drop them).
        self.on_rerun: Callable[[int], None] | None = None
        self.failure: Failure | None = None
        self.policy_name = "unknown"   # asked from the UAV node when the first run starts
        self.trace: list[EventRecord] | None = None
        self.statuses: list[RunStatus] = []
        self.frames: list[FrameMetrics] = []
        self.stop_requested = False
        self._attempts = 1      # attempt of the current run (1 + re-runs after faults)
        #: Answers dropped because they were not the ones awaited: of an older attempt, of
        #: another event, or repeated (docs/faults.md). Logged at each re-run and at the end.
        self.stale = {"arrivals": 0, "bsr": 0, "uplink": 0, "relay": 0}
        self._stale_logged = 0
        self._resume_attempt = 0   # a resumed BS: the attempt its predecessor had begun
        self._trace_start = 0   # len(trace) when the current attempt started
        self._restored: list[RunStatus] = []   # the finished runs a resumed BS kept
        self._watch = FaultWatch(self, **timeouts)
        self.started_at: float | None = None
        self.finished_at: float | None = None
        fma = topics.msg_class(topics.FLOAT64_MULTI_ARRAY)
        n = self.n
        # Codecs bound once: one C call to decode or encode a record (see unvail_ros.codec).
        self._pack_poll = RecordCodec(topics.Record(topics.poll_topic(0), topics.POLL_FIELDS)
                                      ).packer()
        self._unpack_bsr = RecordCodec(topics.Record(topics.bsr_topic(0), topics.BSR_FIELDS)
                                       ).unpacker(("run", "attempt", "event", "queue_length",
                                                   "dropped", "generated", "sector",
                                                   "next_arrival"))
        self._unpack_uplink = RecordCodec(topics.Record(
            topics.uplink_topic(0), topics.UPLINK_FIELDS)).unpacker(
                ("run", "attempt", "event", "has_packet", "service_demand"))
        self._unpack_arrivals = RecordCodec(topics.Record(
            topics.arrivals_topic(0), topics.ARRIVALS_FIELDS)).unpacker()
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
        self.clock_out = ClockOut(self.clock_pub, always=bool(self.extra_subscribers))
        self.session_end = SessionEnd(self, p.session_watchers)   # for the hosts without a BS
        self._send_poll = [raw_publish(p) for p in self.poll_pubs]
        self._send_x2 = raw_publish(self.x2_pub)
        self._init_scene()
        # The BS is the time reference: it sets its own clock to each /clock it publishes.
        self._set_clock = ClockSetter(self)
        # The BS's mirror of the UEs (unvail_bs.mirror), and what the X2 says of them (floats):
        # each buffer's length, sector, head packet's service demand and polls in the attempt
        # (kept as the mirror changes: the X2 is packed from these lists as they are); the
        # drops at the current event's arrivals.
        self._mirrors = [UeMirror(s, i) for i in range(n)]
        self._queue = [0.0] * n
        self._heads = [0.0] * n
        self._polls = [0.0] * n
        self._early_uplink = False   # an uplink came before its relay (checked at the relay)
        self._sectors = [0.0] * n
        self._dropped = 0.0
        # UEs whose announcement of the frame is awaited at the current event; 0: the X2 is
        # out, the relay is awaited; -1: no event in progress (a relay now is dropped).
        self._waiting = -1
        self._answered = [True] * n   # whether each UE's announcement is in
        #: a run whose last relay is in, while some answer of it is not checked yet: its end
        #: reason (it ends once ``unconfirmed()`` is 0)
        self.settling: str | None = None
        self._epf = s.events_per_frame
        #: (run, attempt, frame, event, time) of the event in progress
        self._index: tuple[int, int, int, int, float] = (0, 0, 0, 0, 0.0)
        # What the last relay of this attempt said (the checks of on_relay): served UE, UAV
        # sector and battery; ``_last_ue`` None before the attempt's first relay.
        self._last_ue: float | None = None
        self._last_sector = self._last_battery = 0.0
        self._bsr_subs = [
            self.create_subscription(fma, topics.bsr_topic(i), self._make_bsr_cb(i),
                                     PROTOCOL_QOS, raw=True) for i in range(n)]
        self._relay_sub = self.create_subscription(fma, topics.RELAY, self.on_relay,
                                                   PROTOCOL_QOS, raw=True)
        self._arrivals_subs = [
            self.create_subscription(fma, topics.arrivals_topic(i), self._make_arrivals_cb(i),
                                     PROTOCOL_QOS, raw=True) for i in range(n)]
        self._uplink_subs = [
            self.create_subscription(fma, topics.uplink_topic(i), self._make_uplink_cb(i),
                                     PROTOCOL_QOS, raw=True) for i in range(n)]
        self._callbacks = [(sub, sub.callback) for sub in (
            *self._bsr_subs, *self._arrivals_subs, *self._uplink_subs, self._relay_sub)]
        # The nodes' heartbeats (unvail_ros.alive) and answer topics: how the BS knows they
        # live and whether they were restarted (unvail_bs.faults).
        answers = {f"ue_{i}": sub for i, sub in enumerate(self._bsr_subs)}
        answers["uav"] = self._relay_sub
        for key, peer in self._watch.peers.items():
            self._watch.bind(key, answers.get(key), self.create_subscription(
                topics.msg_class(topics.EMPTY), peer.alive_topic, self._watch.heartbeat(key),
                LIVELINESS_QOS))
        # What the recorder holds (unvail_bs.recording): a run ends only once it holds all
        # of the run's last attempt.
        self._recording: RecorderConfirmation | None = None
        if self.extra_subscribers:
            recorder = self._watch.peers["recorder"]
            self._recording = RecorderConfirmation(
                self, seen=lambda: recorder.seen, held=lambda: self._watch.held,
                expected=self.expect_recorder,
                on_gap=lambda why: self._inconsistent("recorder", topics.RECORDER_PROGRESS,
                                                      why),
                on_recorded=lambda reason: self._end_run(reason, recorded=True))
        # (not `_clock`: that is rclpy Node's ROS clock, which get_clock() returns)
        self._event_clock: EventClock | None = None
        self._metrics: RunMetrics | None = None
        self._writer: FramesWriter | None = None
        self._run = self.first_run
        self._ready_wait = ReadyWait(self.get_logger(), self.discovery_timeout)
        self._ready_timer = self.create_timer(
            0.01, self._poll_ready, clock=Clock(clock_type=ClockType.STEADY_TIME))
        # real_time_factor and /bs/pause (issue 10): when the next event starts
        from .pacing import Pacer

        self._pacer = Pacer(self, publish=self._publish_event,
                            interrupt=lambda: self._end_run("interrupted"),
                            sim_time=lambda: self._event_clock.time,  # type: ignore[union-attr]
                            stopping=lambda: self.stop_requested)

    def drive_clocks(self, nodes: list[Node]) -> None:
        """Set the clocks of ``nodes`` (same process) as ``/clock`` is published, in place of
        their ``/clock`` subscriptions (see ``unvail_ros.sim_time.ClockSetter.drive``)."""
        self._set_clock.drive(nodes)
        self._watch.same_process(n.get_name() for n in nodes)

    # -- start-up ------------------------------------------------------------------------------
    def missing_matches(self) -> list[str]:
        """What is not matched yet (empty when the graph is ready)."""
        return missing_matches(self, ue_count=self.n, extra=self.extra_subscribers,
                               poll_pubs=self.poll_pubs, x2_pub=self.x2_pub,
                               bsr_subs=self._bsr_subs,
                               relay_sub=self._relay_sub) + self.session_end.missing()

    def _recorder_missing(self) -> list[str]:
        """With ``recorder``: what of the recorder the BS has not seen yet (its heartbeat, its
        /recorder/progress writer), so that every run waits for it from the first event on,
        however short the run and however late its first heartbeat would have come."""
        if not self.expect_recorder or self._recording is None:
            return []
        return self._recording.missing()

    def _poll_ready(self) -> None:
        missing = (self.missing_matches() or self._watch.not_alive()
                   or self._recorder_missing())
        if not missing:
            self._ready_timer.cancel()
            self.destroy_timer(self._ready_timer)
            self._begin()
            return
        if self._ready_wait.expired(missing):
            self._ready_timer.cancel()
            self.get_logger().error(
                f"gave up waiting for the graph after {self.discovery_timeout:.0f} s; not "
                f"matched: {'; '.join(missing[:6])}. Start the UE nodes (ue_id 0..{self.n - 1}) "
                "and the UAV node with the same parameter file and ROS_DOMAIN_ID"
                + ("; the recorder too (ros2 run unvail recorder_node), or set recorder:=false "
                   "if another tool records" if any(m.startswith("/recorder/") for m in missing)
                   else "") + ".")
            self.exit_code = EXIT_NOT_READY
            topic = missing[0].split(":")[0]
            self.failure = Failure(
                reason="not_ready", node="", topic=topic, run=-1, frame=-1, event=-1,
                waited=round(self._ready_wait.waited(), 3),
                message=f"the graph never became ready: {'; '.join(missing[:6])}")
            self._finish()

    def _begin(self) -> None:
        self.started_at = time.perf_counter()
        if self.output_dir:
            path = Path(self.output_dir) / "frames.csv"
            if self.resume:
                self._writer = FramesWriter(path, rows=self._restore(Path(self.output_dir)))
            else:
                self._writer = FramesWriter(path)
            self._ask_policy()
        if self._run >= self.first_run + self.scenario.runs:
            self.get_logger().info("resume: every run of output_dir is done already")
            self._finish()
            return
        self._watch.start()
        self._start_run(self._run)

    def _restore(self, out: Any) -> list[FrameMetrics]:
        """``resume``: keep the finished runs of ``out`` (``unvail_bs.session.restore``);
        returns the rows of ``frames.csv`` kept."""
        kept = restore(out, self.scenario, self.first_run)
        log = self.get_logger().info if kept.found else self.get_logger().warning
        log(f"resume: {kept.note}")
        self._resume_attempt = kept.attempt_begun
        self._restored = kept.runs
        self.statuses = list(kept.runs)
        self.frames = list(kept.rows)
        self._run = kept.next_run
        return kept.rows

    def _ask_policy(self) -> None:
        """Ask the node that publishes ``/uav/relay`` for its ``policy`` (for summary.json)."""
        def named(name: str) -> None:
            self.policy_name = name

        self._policy_client = ask_policy(self, topics.RELAY, named)

    # -- runs ------------------------------------------------------------------------------------
    def _start_run(self, run: int) -> None:
        s = self.scenario
        if run != self._run:
            self._attempts = 1
        if self._resume_attempt and run == self._run:
            # a resumed BS: above every attempt its predecessor may have sent of this run
            self._attempts = max(self._attempts, self._resume_attempt + 1)
            self._resume_attempt = 0
        self._run = run
        if self.trace is not None:
            self._trace_start = len(self.trace)
        self._event_clock = EventClock(s, run, s.frames)
        self._metrics = RunMetrics(run, s.packet_length)
        self._ue_dropped[:] = [0.0] * self.n
        # The mirror of the UEs starts empty: a run starts with empty buffers (every UE
        # announces its packets at event 0, so nothing of the run before is used).
        sectors = s.sectors_for_run(run)
        for i, mirror in enumerate(self._mirrors):
            mirror.start(float(sectors[i]))
        self._queue[:] = [0.0] * self.n
        self._heads[:] = [0.0] * self.n
        self._polls[:] = [0.0] * self.n
        self._early_uplink = False
        self._last_ue, self.settling = None, None
        if self._recording is not None:
            self._recording.begin(run, self._attempts)
        if self._writer is not None:
            # The attempt is on disk before its first record goes out: a BS that is killed
            # and resumed continues with a higher one (docs/faults.md).
            self._write_summary()
        self._pacer.first_event()

    # The callbacks below run once or more per event: bound C calls, few attribute lookups.
    def on_relay(self, data: bytes) -> None:
        (run, attempt, frame_f, event_f, t, ue, move, active, before, sector, distance,
         delivered, demand, service, energy, switched, battery) = self._unpack_relay(data)
        index = self._index
        if self._waiting or event_f != index[3] or attempt != index[1] or run != index[0]:
            # not the answer to this event's X2 (of an aborted attempt, or repeated)
            self.stale["relay"] += 1
            return
        if self._watch.restarted("uav"):   # the answer of a new UAV process: not taken
            return
        was_delivered = delivered > 0.5
        # What the relay must be: the served UE's head packet (the mirror's, which the X2
        # said) exactly when its buffer is not empty; the UAV's active UE, sector and battery
        # continue from its last relay (the battery less this event's energy).
        k = int(ue)
        last = self._last_ue
        if not (0 <= ue < self.n and k == ue) or was_delivered != (self._queue[k] >= 1.0) or \
                (was_delivered and demand != self._heads[k]) or \
                (last is not None and (
                    active != last or before != self._last_sector or
                    battery != max(0.0, self._last_battery - energy))):
            self._inconsistent("uav", topics.RELAY, checks.relay_detail(
                ue, delivered, demand, active, before, battery, energy,
                self._queue[k] if 0 <= k < self.n else 0.0, last, self._last_sector,
                self._last_battery))
            return
        self._last_ue, self._last_sector, self._last_battery = ue, sector, battery
        self._waiting = -1
        c, m = self._event_clock, self._metrics
        assert c is not None and m is not None
        frame = int(frame_f)
        dropped = int(self._dropped)
        if self.trace is not None:
            self.trace.append(EventRecord(
                int(run), frame, int(event_f), t, tuple(map(int, self._queue)), int(active),
                int(before), k, int(move), int(sector), int(distance), was_delivered,
                demand, service, energy, battery, dropped))
        mirrors = self._mirrors
        served = mirrors[k]
        served.served(event_f, was_delivered)   # its uplink is checked when it comes
        if was_delivered:  # the UE's buffer lost its head packet
            self._queue[k] -= 1.0
            self._heads[k] = served.model.head_demand
        if self._early_uplink:   # some uplink came before its relay: of the UE served?
            self._early_uplink = False
            for j, other in enumerate(mirrors):
                if not other.uplink.early:
                    continue
                if j == k:   # the served UE's uplink of a later event (not asked for yet)
                    self._early_uplink = True
                    continue
                e = int(min(other.uplink.early))   # an uplink of a UE the UAV did not serve
                self._inconsistent(f"ue_{j}", topics.uplink_topic(j), f"uplink of event {e}: "
                                   f"UE {j} answered a grant; the relay served UE {k}", e)
                return
        c.advance(service if was_delivered else self._decision_delay)
        closed = m.add_event(frame, dropped, was_delivered, service, energy, switched > 0.5,
                             move != HOVER, battery, c.time)
        if self.telemetry_period and event_f % self.telemetry_period == 0:
            self._publish_scene(int(run), frame, int(event_f), t, ue, sector, was_delivered,
                                battery, m.frame_dropped)
        if closed is not None:
            self._frame_done(closed)
        if battery <= 0.0:
            self._end_run("battery_depleted")
        elif c.event >= c.total_events:
            self._end_run("completed")
        elif self.stop_requested:
            self._end_run("interrupted")
        else:
            self._pacer.next_event()

    def _inconsistent(self, key: str, topic: str, detail: str,
                      event: int | None = None) -> None:
        """An answer that cannot be right (of this event, or ``event``): a detected fault."""
        self._watch.inconsistent(key, topic, detail, event)

    # -- scene and diagnostics (unvail_ros.scene) ---------------------------------------------
    def _init_scene(self) -> None:
        from unvail_ros.scene import SceneTracker

        self.scene_pub = self.create_publisher(topics.msg_class(topics.MARKER_ARRAY),
                                               topics.SCENE, TELEMETRY_QOS)
        self.diagnostics_pub = self.create_publisher(topics.msg_class(topics.DIAGNOSTIC_ARRAY),
                                                     topics.DIAGNOSTICS, TELEMETRY_QOS)
        self._send_scene = raw_publish(self.scene_pub)
        self.send_diagnostics = raw_publish(self.diagnostics_pub)  # any DiagnosticArray bytes
        self._scene = SceneTracker(self.scenario)
        self._ue_dropped = [0.0] * self.n  # each UE's drops in the run, from its BSRs

    def _publish_scene(self, run: int, frame: int, event: int, t: float, ue: float,
                       sector: float, delivered: bool, battery: float,
                       frame_dropped: int) -> None:
        """``/scene`` and ``/diagnostics`` at a telemetry event, after its relay: the queues
        after the service, the UAV where it moved, the UE it served. Each is encoded only when
        some subscription (a viewer, a recorder) is matched, as ``image_transport`` does; the
        tracker's state advances at every telemetry event all the same, so what a late
        viewer sees does not depend on when it came."""
        scene = self._scene
        state = scene.state(run, frame, event, t, self._queue, self._sectors, self._ue_dropped,
                            frame_dropped, sector, ue, delivered, battery)
        if self.scene_pub.get_subscription_count():
            self._send_scene(scene.scene(state))
        if self.diagnostics_pub.get_subscription_count():
            self.send_diagnostics(scene.diagnostics(state))

    def _frame_done(self, row: FrameMetrics) -> None:
        self.frames.append(row)
        self.fm_pub.publish(self._fm.encode([float(v) for v in row.as_dict().values()]))
        if self._writer is not None:
            self._writer.write(row)
        if self.on_frame is not None:
            self.on_frame(row)

    @property
    def confirming(self) -> str | None:
        """The end reason of a run whose last relay is in while the BS waits for its recorder
        to hold all of it (``unvail_bs.recording``), else ``None``."""
        return self._recording.pending if self._recording is not None else None

    def recorder_watched(self) -> bool:
        return self._recording is not None and self._recording.watched()

    def _end_run(self, reason: str, recorded: bool = False, checked: bool = False) -> None:
        c, m = self._event_clock, self._metrics
        assert c is not None and m is not None
        # A run cut short keeps its finished frames only; a partial frame is not a row.
        finished = reason in ("completed", "battery_depleted")
        if finished and not (checked or recorded or self.stop_requested) and \
                self.unconfirmed():
            # The run's last relay is in; it ends once every BSR and uplink of it agreed with
            # the mirror (unvail_bs.mirror: they are checked, not waited for, as they come).
            self._waiting = -1
            self.settling = reason
            return
        self.settling = None
        if finished and not recorded and self._recording is not None and \
                self._recording.watched():
            # The run's last relay is in; it ends once the recorder holds all of it (FaultWatch
            # re-runs it if that does not come).
            self._waiting = -1
            self._recording.wait(reason, c.event)
            return
        last = m.close_frame() if finished else None
        if last is not None:
            self._frame_done(last)
        status = RunStatus(run=c.run, frames=list(m.frames), events=c.event, end_reason=reason,
                           longest_session=m.longest_session, end_time=c.time,
                           attempts=self._attempts)
        self.statuses.append(status)
        if reason == "battery_depleted":
            self.get_logger().warning(
                f"run {c.run}: the UAV's battery is empty after {c.event} events; the run "
                "ends here")
        if self.on_run_end is not None:
            self.on_run_end(status)
        next_run = c.run + 1
        if finished and not self.stop_requested and \
                next_run < self.first_run + self.scenario.runs:
            self._start_run(next_run)   # (its summary.json: a killed BS resumes after it)
        else:
            self._finish()

    # -- faults (unvail_bs.faults) ---------------------------------------------------------------
    def _hold_graph(self, discard: Callable[[bytes], None]) -> None:
        """Hold the lockstep: the protocol callbacks drop what arrives from now on."""
        for sub, _ in self._callbacks:
            sub.callback = discard

    def _rerun(self) -> None:
        """The lost node is back: run the current run again from its first event, as the
        next attempt (whatever the aborted one still sends is stale from now on)."""
        run = self._run
        self._log_stale(f"run {run} attempt {self._attempts}")
        self.frames = [f for f in self.frames if f.run != run]
        if self._writer is not None:
            self._writer.rewrite(self.frames)
        if self.trace is not None:
            del self.trace[self._trace_start:]
        if self.on_rerun is not None:
            self.on_rerun(run)
        for sub, cb in self._callbacks:
            sub.callback = cb
        self._attempts += 1
        self._start_run(run)

    def _lose_run(self, reason: str = "node_lost", code: int = EXIT_NODE_LOST) -> None:
        """A lost node did not come back, or a run could not be made right: the current run
        ends ``reason`` and the BS finishes with ``code``."""
        self.failure = self._watch.failure
        self.exit_code = code
        if self._event_clock is not None and self._metrics is not None:
            self._end_run(reason)
        else:
            self._finish()

    def request_stop(self) -> None:
        """End the current run after the current event, then finish (used on Ctrl-C)."""
        self.stop_requested = True

    def _finish(self) -> None:
        if self.done.done():
            return
        self.finished_at = time.perf_counter()
        self._watch.stop()
        self._log_stale("the session")
        if self._writer is not None:
            self._writer.close()
        if self.output_dir:
            self._write_summary()
        self.session_end.announce(self.exit_code)
        self.done.set_result(self.exit_code)

    def _write_summary(self) -> None:
        """``summary.json`` (``unvail_model.summary``): after every finished run and at the
        end, so that it always says what ``frames.csv`` holds."""
        assert self.output_dir is not None
        final = self.finished_at is not None
        completed = (final and self.failure is None and not self.stop_requested and
                     len(self.statuses) == self.scenario.runs and
                     all(s.finished for s in self.statuses))
        end = self.finished_at if final else time.perf_counter()
        wall = (end or 0.0) - (self.started_at or end or 0.0)
        write_summary(
            Path(self.output_dir) / "summary.json", engine="graph-processes",
            policy=self.policy_name, scenario=self.scenario, runs=self.statuses,
            frames=self.frames, wall_time=wall, run_time=wall, completed=completed,
            interrupted=self.stop_requested, failure=self.failure,
            exit_code=self.exit_code if final else 0,
            extra=self._summary_extra())

    def _summary_extra(self) -> dict[str, Any]:
        out = session_record(self._run, self._attempts, self.stale, self._watch.detected,
                             [s.run for s in self._restored] if self.resume else None)
        # the lockstep's critical path, counted (unvail_bs.lookahead): benchmarks/processes.py
        out["lockstep"] = {"events": self.events_published, "sequential_hops": self.hops}
        return out

    def _log_stale(self, what: str) -> None:
        total = sum(self.stale.values())
        if total > self._stale_logged:
            self.get_logger().info(
                f"{what}: dropped {total - self._stale_logged} stale answers (of another "
                f"attempt or event; in all: " + ", ".join(f"{v} {k}" for k, v in
                                                         self.stale.items()) + ")")
            self._stale_logged = total

    def close(self) -> None:
        """Flush outputs when the node is torn down before finishing (Ctrl-C): the summary
        says ``interrupted`` and the exit code 130 the process exits with."""
        if not self.done.done():
            self.stop_requested = True
            if self.exit_code == 0:
                self.exit_code = 130
            self._finish()


def main(args: list[str] | None = None) -> None:
    raise SystemExit(run_node(BsNode, args))


if __name__ == "__main__":
    main()
