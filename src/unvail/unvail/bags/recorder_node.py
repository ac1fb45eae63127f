"""The recorder node: writes the graph's topics into a rosbag2/MCAP bag, like ``ros2 bag record``.

It subscribes with ``raw=True`` (the CDR bytes go to the bag untouched) and reliable QoS with a
deep history (``unvail_ros.qos.RECORDER_QOS``; transient local where the publishers offer it,
see ``subscription_qos``), so a lockstep run loses no message: the BS starts only when the
recorder is matched (its ``extra_subscribers`` parameter), and a protocol topic matched a moment
late still delivers what it published before. The log time of a message is its own simulated
time (``unvail.bags.writer``); messages of topics whose bytes carry no time (foreign topics) get
the node clock's receive time. Between processes, DDS may pad a payload with up to 3 zero bytes
to a multiple of 4; the recorder stores what it receives, as ``ros2 bag record`` does.

In the in-process runner it is one more node of the executor; on its own:

    ros2 run unvail recorder_node --ros-args --params-file config/paper.yaml \
        -p bag_path:=bags/run0                 # all of the graph's topics (ue_count from file)
    ros2 run unvail recorder_node --ros-args -p bag_path:=b -p all_topics:=true   # everything
    ros2 run unvail recorder_node --ros-args -p bag_path:=b -p demonstration:=true
                                           # and a person's commands, the UAV's decisions
    ros2 run unvail recorder_node --ros-args -p bag_path:=b -p "topics:=[/x2/scheduling]"

Ctrl-C or SIGTERM closes the bag (index and ``metadata.yaml`` written).
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

from rclpy.clock import Clock, ClockType
from rclpy.context import Context
from rclpy.exceptions import ParameterUninitializedException
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rclpy.subscription import Subscription

from unvail_model.clock import run_span
from unvail_model.config import ScenarioConfig
from unvail_model.errors import ConfigError
from unvail_ros import topics as graph_topics
from unvail_ros.alive import start_alive
from unvail_ros.compat import drain_subscriptions
from unvail_ros.graph_node import GraphNode
from unvail_ros.params import declare, declare_scenario, get
from unvail_ros.qos import RECORDER_QOS

from .errors import BagError
from .files import bag_custom_data
from .writer import BagWriter, log_time_function, offered_qos

__all__ = ["BagRecorderNode", "main", "run_recorder", "default_bag_path", "subscription_qos"]


def default_bag_path() -> str:
    """``rosbag2_YYYY_MM_DD-HH_MM_SS``, the name ``ros2 bag record`` gives a bag."""
    return time.strftime("rosbag2_%Y_%m_%d-%H_%M_%S")


def _rosbags_qos(profiles: list[QoSProfile]) -> list[Any]:
    """rclpy QoS profiles as rosbags ``Qos`` records (for ``offered_qos_profiles``)."""
    from rosbags.interfaces import (
        Qos,
        QosDurability,
        QosHistory,
        QosLiveliness,
        QosReliability,
        QosTime,
    )

    def t(d: Any) -> QosTime:
        ns = d.nanoseconds
        return QosTime(ns // 1_000_000_000, ns % 1_000_000_000) if ns < 2**62 else \
            QosTime(0, 0)

    def enum(cls: Any, value: Any) -> Any:
        try:
            return cls(int(value))
        except ValueError:
            return cls.UNKNOWN

    return [Qos(enum(QosHistory, p.history), p.depth, enum(QosReliability, p.reliability),
                enum(QosDurability, p.durability), t(p.deadline), t(p.lifespan),
                enum(QosLiveliness, p.liveliness), t(p.liveliness_lease_duration),
                p.avoid_ros_namespace_conventions) for p in profiles]


def subscription_qos(offered: list[Any]) -> QoSProfile:
    """The recorder's QoS for a topic whose publishers offer ``offered`` (rosbags ``Qos``).

    ``RECORDER_QOS`` (reliable, deep, volatile), adapted as ``ros2 bag record`` does: transient
    local when every publisher offers it, so a recorder matched a moment late still gets what
    was published before (up to the publisher's depth); best effort when a publisher is, else
    it would never match.
    """
    latched = bool(offered) and all(q.durability.name == "TRANSIENT_LOCAL" for q in offered)
    reliable = all(q.reliability.name == "RELIABLE" for q in offered)
    if not latched and reliable:
        return RECORDER_QOS
    return QoSProfile(
        history=RECORDER_QOS.history, depth=RECORDER_QOS.depth,
        reliability=RECORDER_QOS.reliability if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else RECORDER_QOS.durability)


#: Seconds between two looks, at start-up, at whether every recorded graph topic has a writer
#: matched to the recorder's reader (then its heartbeat begins: ``_look_matched``).
MATCH_LOOK_S = 0.02


class BagRecorderNode(GraphNode):
    """Records topics into the bag at ``bag_path`` (created here; an existing path is refused).

    ``scenario`` given (the in-process runner): record ``all_topics(ue_count)`` and store the
    scenario in the bag. Without it, the node reads its parameters: the scenario parameters
    (as every node), ``bag_path``, ``topics`` (default: every topic of the graph),
    ``all_topics`` (record every topic discovered), ``discovery_period`` and
    ``status_period`` (seconds between "recorded N messages" log lines; 0: off).
    """

    def __init__(self, bag_path: str | Path | None = None, *,
                 scenario: ScenarioConfig | None = None, context: Context | None = None,
                 topics: list[str] | None = None, node_name: str = "recorder",
                 parameter_overrides: list[Parameter] | None = None,
                 engine: str = "graph", **kwargs: Any) -> None:
        super().__init__(node_name, context=context, parameter_overrides=parameter_overrides,
                         automatically_declare_parameters_from_overrides=False, **kwargs)
        declare(self, "bag_path", "", "folder of the new bag (default rosbag2_<date-time>)")
        self.declare_parameter("topics", Parameter.Type.STRING_ARRAY)
        declare(self, "all_topics", False, "record every topic discovered, not a list")
        declare(self, "demonstration", False, "also record a person's commands and the UAV's "
                "decisions (policy human: unvail_ros.topics.demonstration_topics)")
        declare(self, "discovery_period", 0.1, "seconds between looks for new topics")
        declare(self, "status_period", 0.0,
                "seconds between 'recorded N messages' log lines; 0: off")
        declare(self, "recording", "",
                "name shared by the bags of one recording (a restarted recorder's next bags)")
        if scenario is None:
            scenario = declare_scenario(self)
        self.scenario = scenario
        self.n = scenario.ue_count
        self.discover_all = bool(get(self, "all_topics"))
        if topics is None:
            try:
                topics = [str(t) for t in get(self, "topics")]
            except ParameterUninitializedException:
                topics = []
        graph = graph_topics.all_topics(self.n)
        if bool(get(self, "demonstration")):
            graph = {**graph, **graph_topics.demonstration_topics()}
        wanted = topics or (list(graph) if not self.discover_all else [])
        path = bag_path if bag_path is not None else (str(get(self, "bag_path")) or
                                                      default_bag_path())
        self.bag = BagWriter(path, custom_data=bag_custom_data(
            scenario, engine=engine, recording=str(get(self, "recording")) or None))
        self.path = self.bag.path
        # Its heartbeat tells the BS this recorder lives (docs/faults.md); it begins once
        # the recorder is ready (_look_matched).
        self._alive: Any = None
        # What it holds of the attempt it records, for the BS: /recorder/progress (only when
        # it records both /x2/scheduling and /uav/relay; see _start_progress).
        self._progress: _Progress | None = None
        self._coverage = {graph_topics.X2: self._on_x2, graph_topics.RELAY: self._on_relay}
        self._subs: list[Subscription] = []
        self._pending: set[str] = set()  # wanted topics whose type is not known yet
        self._skipped: set[str] = set()
        try:
            for name in wanted:
                if name in graph:
                    self._record(name, graph[name], offered_qos(name, self.n))
                else:
                    self._pending.add(name)
        except BaseException:
            self.bag.close()
            raise
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        period = float(get(self, "discovery_period"))
        status = float(get(self, "status_period"))
        if period <= 0 or status < 0:
            self.bag.close()
            raise ConfigError("parameter 'discovery_period' must be > 0 and 'status_period' "
                              ">= 0 (0 turns the status lines off)")
        self._discovery = None
        if self._pending or self.discover_all:
            self._discovery = self.create_timer(period, self._discover, clock=steady)
        self._status_count = -1
        if status > 0:
            self.create_timer(status, self._log_status, clock=steady)
        self._start_progress()
        # Ready = a writer matched on each of the graph's topics it records, as its readers
        # see them; then its heartbeat begins. A BS told of a recorder (recorder:=true) waits
        # for that heartbeat before the first event, so nothing of the run is published
        # before the recorder takes it. (A writer can count the reader matched before the
        # reader has matched the writer; a volatile reader matched late then never gets what
        # was written before: a run shorter than that lag lost every telemetry message.)
        base = graph_topics.all_topics(self.n)
        self._unmatched = [s for s in self._subs if s.topic_name in base]
        self._match_timer = self.create_timer(MATCH_LOOK_S, self._look_matched, clock=steady)
        self.get_logger().info(f"recording {len(self._subs)} topics into {self.path}"
                               + (" (and every topic discovered)" if self.discover_all else ""))

    # -- subscriptions ---------------------------------------------------------------------
    def _record(self, name: str, msgtype: str, qos: list[Any]) -> None:
        conn = self.bag.add_topic(name, msgtype, qos)
        log_time = log_time_function(name, msgtype, self.n, span=run_span(self.scenario))
        write = self.bag.write
        now = self.get_clock().now
        if log_time is None:
            def write_one(data: bytes) -> None:
                write(conn, now().nanoseconds, data)
        else:
            def write_one(data: bytes) -> None:
                try:
                    ns = log_time(data)
                except Exception:  # a foreign message on a known topic name
                    ns = now().nanoseconds
                write(conn, ns, data)

        callback = write_one
        coverage = self._coverage.get(name) if msgtype == graph_topics.FLOAT64_MULTI_ARRAY \
            else None
        if coverage is not None and log_time is not None:
            def callback(data: bytes) -> None:   # /x2/scheduling, /uav/relay: what it holds
                write_one(data)
                coverage(data)

        self._subs.append(self.create_subscription(graph_topics.msg_class(msgtype), name,
                                                   callback, subscription_qos(qos), raw=True))

    def _on_x2(self, data: bytes) -> None:
        if self._progress is not None:
            self._progress.on_x2(data)

    def _on_relay(self, data: bytes) -> None:
        if self._progress is not None:
            self._progress.on_relay(data)

    def _start_progress(self) -> None:
        """Tell the BS what this recorder holds once it records both topics a data set needs
        (a recorder of other topics tells nothing, and the BS does not wait for it)."""
        recorded = self.bag.connections
        if self._progress is None and graph_topics.X2 in recorded and \
                graph_topics.RELAY in recorded:
            self._progress = _Progress(self, self.scenario)

    def _discover(self) -> None:
        recorded = self.bag.connections
        for name, types in self.get_topic_names_and_types():
            if name in recorded or name in self._skipped:
                continue
            if not self.discover_all and name not in self._pending:
                continue
            msgtype = types[0]
            try:
                graph_topics.msg_class(msgtype)
                qos = _rosbags_qos([i.qos_profile for i in
                                    self.get_publishers_info_by_topic(name)])
                self._record(name, msgtype, qos)
            except (BagError, ImportError, AttributeError, ValueError) as err:
                self._skipped.add(name)
                self.get_logger().warning(f"not recording {name} ({msgtype}): {err}")
                continue
            self._pending.discard(name)
            self.get_logger().info(f"recording {name} ({msgtype})")
        self._start_progress()

    def _look_matched(self) -> None:
        self._unmatched = [s for s in self._unmatched if s.get_publisher_count() == 0]
        if self._unmatched or self._alive is not None:
            return
        self._match_timer.cancel()
        self.destroy_timer(self._match_timer)
        self._alive = start_alive(self, graph_topics.RECORDER_ALIVE)
        self.get_logger().info(f"ready: a writer matched on each of the graph's topics "
                               f"({len(self._subs)} recorded); alive on "
                               f"{graph_topics.RECORDER_ALIVE}")

    def _log_status(self) -> None:
        counts = self.bag.counts
        total = sum(counts.values())
        if total != self._status_count:
            self._status_count = total
            self.get_logger().info(f"recorded {total} messages on {len(counts)} topics")

    # -- shutdown --------------------------------------------------------------------------
    def drain(self) -> int:
        """Write messages that arrived but were not handed to a callback yet (the executor
        stopped first); returns how many. Per topic they come after the ones written
        (``unvail_ros.compat.drain_subscriptions``: its rclpy hook, or its public fallback)."""
        return drain_subscriptions(self, self._subs)

    def close(self) -> None:
        """Drain pending messages and close the bag (idempotent)."""
        if self.bag.closed:
            return
        drained = 0
        try:
            drained = self.drain()
        finally:
            self.bag.close()
            late = f" ({drained} taken after the executor stopped)" if drained else ""
            self.get_logger().info(
                f"closed {self.path}: {sum(self.bag.counts.values())} messages{late}")

    def destroy_node(self) -> None:
        self.close()
        super().destroy_node()  # type: ignore[no-untyped-call]  # rclpy leaves it unannotated


class _Coverage:
    """Which events of one attempt a topic's records cover: ``count`` events from event 0 on
    with no gap (``gap``: a record was missing). The first record of an attempt that is not
    its event 0 (a restarted recorder handed history from mid-attempt, or one that fell
    behind) is a gap: this recorder cannot hold that attempt whole."""

    __slots__ = ("run", "attempt", "count", "gap")

    def __init__(self) -> None:
        self.run, self.attempt, self.count, self.gap = -1.0, -1.0, 0, False

    def add(self, run: float, attempt: float, event: float) -> None:
        if event == 0:
            self.run, self.attempt, self.count, self.gap = run, attempt, 1, False
        elif run == self.run and attempt == self.attempt:
            if event == self.count:
                self.count += 1
            else:
                self.gap = True
        else:
            self.run, self.attempt, self.count, self.gap = run, attempt, 0, True


class _Progress:
    """``/recorder/progress``: what the recorder holds of the attempt it records. Published
    at once when the run's records are all in the bag (the bag's chunk written to the file
    first, so a recorder killed after it keeps them) or a gap is seen, and again every
    ``PERIOD_S`` (a BS that matched late, or missed one, still learns it). The BS ends a run
    only once its recorder holds all of it, and re-runs a run its recorder lost records of
    (docs/faults.md)."""

    PERIOD_S = 0.2

    def __init__(self, node: BagRecorderNode, scenario: ScenarioConfig) -> None:
        import struct

        from unvail_ros.codec import RecordCodec, raw_publish
        from unvail_ros.qos import PROGRESS_QOS

        self.node = node
        self._total = scenario.frames * scenario.events_per_frame
        self.x2, self.relay = _Coverage(), _Coverage()
        self._end = -1     # events of the run being recorded, once its last relay is in
        self._sent: tuple[float, ...] = ()
        self._flushed: tuple[float, ...] = ()   # (run, attempt) whose chunk was written
        x2 = graph_topics.Record(graph_topics.X2, graph_topics.x2_fields(scenario.ue_count))
        relay = graph_topics.Record(graph_topics.RELAY, graph_topics.RELAY_FIELDS)
        d = RecordCodec(x2).data_offset
        self._x2_at = [d + 8 * x2.index(f) for f in ("run", "attempt", "event")]
        d = RecordCodec(relay).data_offset
        self._relay_at = [d + 8 * relay.index(f) for f in ("run", "attempt", "event",
                                                             "battery")]
        self._unpack = struct.Struct("<d").unpack_from
        self._pack = RecordCodec(graph_topics.Record(
            graph_topics.RECORDER_PROGRESS, graph_topics.PROGRESS_FIELDS)).packer()
        pub = node.create_publisher(graph_topics.msg_class(graph_topics.FLOAT64_MULTI_ARRAY),
                                    graph_topics.RECORDER_PROGRESS, PROGRESS_QOS)
        self._send = raw_publish(pub)
        self._pub = pub
        node.create_timer(self.PERIOD_S, lambda: self.publish(again=True),
                          clock=Clock(clock_type=ClockType.STEADY_TIME))

    def _values(self, data: bytes, at: list[int]) -> list[float] | None:
        try:
            return [self._unpack(data, i)[0] for i in at]
        except Exception:  # not a record of this layout (a foreign message): not counted
            return None

    def on_x2(self, data: bytes) -> None:
        v = self._values(data, self._x2_at)
        if v is not None:
            self.x2.add(*v)
            if v[2] == 0:
                self._end = -1
            self._check()

    def on_relay(self, data: bytes) -> None:
        v = self._values(data, self._relay_at)
        if v is not None:
            run, attempt, event, battery = v
            self.relay.add(run, attempt, event)
            if run == self.relay.run and attempt == self.relay.attempt and \
                    (event + 1 >= self._total or battery <= 0.0):
                self._end = int(event) + 1
            self._check()

    def _same(self) -> bool:
        x, r = self.x2, self.relay
        return x.run == r.run and x.attempt == r.attempt

    def _check(self) -> None:
        x, r = self.x2, self.relay
        if not self._same():
            return
        if x.gap or r.gap or (self._end > 0 and x.count >= self._end and
                              r.count >= self._end):
            self.publish()

    def publish(self, again: bool = False) -> None:
        x, r = self.x2, self.relay
        if not self._same() or x.run < 0:
            return
        values = (x.run, x.attempt, float(x.count), float(r.count),
                  1.0 if x.gap or r.gap else 0.0)
        if values == self._sent and not again:
            return
        if self._end > 0 and x.count >= self._end and r.count >= self._end and \
                self._flushed != values[:2]:
            # the run's records in the file before the BS goes on; once per attempt, at the
            # record that completed it (chunk ends follow the records, not the clock)
            self.node.bag.flush()
            self._flushed = values[:2]
        self._sent = values
        self._send(self._pack(*values))


def run_recorder(args: list[str] | None = None) -> int:
    """Record until SIGINT or SIGTERM, then close the bag; returns the exit code (130 after a
    signal, 2 for a configuration error). ``run_node`` keeps the context valid until the
    node's ``close()``, so messages already received are drained into the bag."""
    from unvail_ros.node_main import run_node

    return run_node(BagRecorderNode, args)


def main(args: list[str] | None = None) -> None:
    raise SystemExit(run_recorder(args))


if __name__ == "__main__":
    main()
