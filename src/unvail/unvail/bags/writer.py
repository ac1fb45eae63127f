"""rosbag2/MCAP bags of the graph's topics, written in simulated time by either engine.

Two writers produce the same bag, message for message:

- ``BagRecorderNode`` (``unvail.bags.recorder_node``) subscribes with ``raw=True`` to the
  graph's topics and writes the CDR bytes it receives;
- ``DirectBagWriter`` (here) rebuilds, from the direct engine's ``EventRecord``s, the bytes every
  node would have published (the same ``unvail_ros`` encoders, the same random streams).

The log time of a message is its own simulated time, not its receive time, so a bag is a pure
function of the seed: protocol records carry ``run`` and ``time`` (frame metrics ``end_time``),
stamped messages their header stamp, ``/clock`` its value (``unvail_model.clock.ros_time_ns``).

Bags are written with rosbags' ``Writer`` (rosbag2 version 9, MCAP storage, ``ros2msg``
schemas generated from the Jazzy typestore, so a reader needs nothing from this project). The
scenario travels in the bag's ``custom_data`` (``unvail.bags.files``). A bag is closed -- index
and ``metadata.yaml`` written -- on success, on Ctrl-C and on errors, so an interrupted run
leaves a bag that opens and holds every message written before.
"""

from __future__ import annotations

import struct
from collections.abc import Callable, Mapping, Sequence
from functools import lru_cache
from pathlib import Path
from typing import TYPE_CHECKING, Final

from unvail_model.clock import ros_time_ns, run_span
from unvail_model.config import ScenarioConfig
from unvail_model.metrics import EventRecord, FrameMetrics
from unvail_model.ue import UeMobility, UeModel
from unvail_ros import topics
from unvail_ros.codec import RecordCodec, decode_clock, encode_clock
from unvail_ros.telemetry import is_telemetry_event, uav_battery, uav_pose, ue_pose

from .errors import BagError, BagExistsError
from .files import bag_custom_data

if TYPE_CHECKING:
    from rosbags.interfaces import Connection, Qos
    from rosbags.typesys.store import Typestore

    from unvail_model.engine import RunResult

__all__ = [
    "BagWriter",
    "DirectBagWriter",
    "LogTime",
    "log_time_function",
    "offered_qos",
    "check_new_bag_path",
    "BAG_VERSION",
]

#: rosbag2 metadata version written (the one Jazzy's ``ros2 bag`` writes and reads).
BAG_VERSION: Final = 9

#: Given a message's CDR bytes, its log time in nanoseconds.
LogTime = Callable[[bytes], int]
#: The attempt of every record the direct engine writes: it runs each run once, no fault.
_ATTEMPT = 1


def check_new_bag_path(path: Path) -> None:
    """Raise ``BagExistsError`` if ``path`` exists (a bag is a new folder, never reused)."""
    if path.exists() or path.is_symlink():
        raise BagExistsError(
            f"bag path {path} exists already; bags are never overwritten: remove it or "
            "choose another --bag path")



# -- QoS offered by the graph's publishers (recorded like `ros2 bag record` does) ------------

def _qos(durability: str) -> Qos:
    from rosbags.interfaces import (
        Qos,
        QosDurability,
        QosHistory,
        QosLiveliness,
        QosReliability,
        QosTime,
    )

    zero = QosTime(0, 0)  # 0 s = unspecified, the rmw default (infinite)
    return Qos(QosHistory.KEEP_LAST, 1000, QosReliability.RELIABLE,
               QosDurability[durability], zero, zero, QosLiveliness.SYSTEM_DEFAULT, zero,
               False)


def offered_qos(topic: str, ue_count: int) -> list[Qos]:
    """The QoS the graph's publisher of ``topic`` offers (``unvail_ros.qos``; a test keeps the
    two equal): protocol topics ``PROTOCOL_QOS`` (transient local), the rest volatile."""
    protocol = {r.topic for r in topics.protocol_topics(ue_count)} - {topics.FRAME_METRICS}
    if topic in protocol:
        return [_qos("TRANSIENT_LOCAL")]
    if topic in topics.all_topics(ue_count):
        return [_qos("VOLATILE")]
    return []


# -- log times ---------------------------------------------------------------------------------

_STAMPED = {topics.CLOCK_TYPE, topics.POSE_STAMPED, topics.POINT_STAMPED,
            topics.BATTERY_STATE, topics.DIAGNOSTIC_ARRAY, "std_msgs/msg/Header"}
_DOUBLE = struct.Struct("<d")


def _record_time(record: topics.Record, span: int) -> LogTime:
    codec = RecordCodec(record)
    time_field = "time" if "time" in record.fields else "end_time"
    run_at = codec.data_offset + 8 * record.index("run")
    time_at = codec.data_offset + 8 * record.index(time_field)
    unpack = _DOUBLE.unpack_from

    def log_time(data: bytes) -> int:
        return ros_time_ns(int(unpack(data, run_at)[0]), unpack(data, time_at)[0], span)

    return log_time


def log_time_function(topic: str, msgtype: str, ue_count: int, *,
                      span: int) -> LogTime | None:
    """How to read the simulated time of a message of ``topic``, or ``None`` if its bytes do
    not say (the recorder then uses the receive time).

    Protocol records: ``ros_time_ns(run, time)`` (frame metrics: ``end_time``); ``/clock``
    and messages that start with a ``std_msgs/Header``: the stamp; ``/scene``: its first
    marker's stamp.
    """
    for record in topics.protocol_topics(ue_count):
        if record.topic == topic and record.msgtype == msgtype:
            return _record_time(record, span)
    if msgtype in _STAMPED:
        return decode_clock
    if topic == topics.SCENE and msgtype == topics.MARKER_ARRAY:
        from unvail_ros.scene import marker_array_time

        return marker_array_time
    return None



# -- writing --------------------------------------------------------------------------------------

@lru_cache(maxsize=1)
def _typestore() -> Typestore:
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_JAZZY)


class BagWriter:
    """A rosbag2 (version 9, MCAP) bag being written: topics are added, then raw CDR messages.

    ``write`` appends through ``unvail.bags.rosbags_compat`` (the one door to rosbags'
    internals; the same bytes as rosbags' ``Writer.write``, which is its fallback).
    ``close()`` (idempotent; also on leaving a ``with`` block, error or not) writes the index
    and ``metadata.yaml``: unlike rosbags' own context manager, an error does not abort the bag,
    so everything written before stays readable.
    """

    def __init__(self, path: str | Path, *, custom_data: Mapping[str, str] | None = None) -> None:
        from rosbags.rosbag2 import StoragePlugin, Writer
        from rosbags.rosbag2.errors import WriterError

        from .rosbags_compat import message_appender

        self.path = Path(path)
        check_new_bag_path(self.path)
        if not self.path.parent.exists():
            self.path.parent.mkdir(parents=True)
        self._writer = Writer(self.path, version=BAG_VERSION,
                              storage_plugin=StoragePlugin.MCAP)
        for key, value in (custom_data or {}).items():
            self._writer.set_custom_data(key, value)
        try:
            self._writer.open()
        except WriterError as err:  # lost a race with another writer
            raise BagExistsError(f"cannot create bag {self.path}: {err}") from err
        self.connections: dict[str, Connection] = {}
        self._closed = False
        self._appender = message_appender(self._writer)
        #: ``write(connection, log_time_ns, data)``: append one message (``data``: its CDR
        #: bytes) with log time ``log_time_ns``.
        self.write: Callable[[Connection, int, bytes], None] = self._appender.write

    @property
    def fast(self) -> bool:
        """Whether messages go through the rosbags hook (else rosbags' ``Writer.write``)."""
        return self._appender.fast

    def add_topic(self, topic: str, msgtype: str, qos: Sequence[Qos] = ()) -> Connection:
        """Add a topic, its message definition taken from the Jazzy typestore."""
        if topic in self.connections:
            raise BagError(f"bag {self.path}: topic {topic} added twice")
        store = _typestore()
        if msgtype not in store.fielddefs:
            raise BagError(f"bag {self.path}: no message definition for {msgtype} (topic "
                           f"{topic}); only the types of ROS 2 Jazzy's common interfaces can "
                           "be recorded")
        conn = self._writer.add_connection(topic, msgtype, typestore=store,
                                           offered_qos_profiles=list(qos))
        self.connections[topic] = conn
        return conn

    @property
    def counts(self) -> dict[str, int]:
        """Messages written so far, per topic."""
        return {t: self._writer.counts[c.id] for t, c in self.connections.items()}

    @property
    def closed(self) -> bool:
        return self._closed

    def flush(self) -> bool:
        """Write what was appended so far as a complete chunk into the file (see
        ``MessageAppender.flush``); ``False`` if this writer cannot."""
        return not self._closed and self._appender.flush()

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self._appender.finish()
        self._writer.close()

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class DirectBagWriter:
    """The direct engine's bag: the messages the graph would publish, rebuilt per event.

    Call ``start_run(run)`` before a run's first event, ``event(record, drops)`` once per event
    (before time advances; ``drops`` are the per-UE drops of the event's arrival step),
    ``frame(row)`` for each finished frame, ``end_run(result)`` after the run and ``close()``.
    Per topic, the messages are those the nodes publish, in their order, byte for byte (a test
    compares with the graph): telemetry is reproduced from the same random streams
    (``UeMobility`` on ``MOBILITY + i``, the initial battery on ``BATTERY``), and so are the
    UEs' arrival times (``UeModel`` on ``TRAFFIC + i``), which decide when the BS polls a UE
    (``topics.polls_every_ue`` and each BSR's ``next_arrival``).
    """

    def __init__(self, bag_path: str | Path, scenario: ScenarioConfig, *,
                 telemetry_period: int = 10, engine: str = "direct") -> None:
        if telemetry_period < 0:
            raise BagError(f"telemetry_period = {telemetry_period} is invalid: allowed >= 0 "
                           "(0 turns telemetry off)")
        self.scenario = scenario
        self.telemetry_period = telemetry_period
        self._span = run_span(scenario)  # seconds of ROS time per run
        n = self.n = scenario.ue_count
        self._bag = BagWriter(bag_path, custom_data=bag_custom_data(
            scenario, engine=engine, telemetry_period=telemetry_period))
        self.path = self._bag.path
        try:
            self._conn = {t: self._bag.add_topic(t, msgtype, offered_qos(t, n))
                          for t, msgtype in topics.all_topics(n).items()}
        except BaseException:
            self._bag.close()
            raise
        rec = topics.Record
        self._poll = RecordCodec(rec(topics.poll_topic(0), topics.POLL_FIELDS)).encode
        self._bsr = RecordCodec(rec(topics.bsr_topic(0), topics.BSR_FIELDS)).encode
        self._announce = RecordCodec(rec(topics.arrivals_topic(0), topics.ARRIVALS_FIELDS)).encode
        self._x2 = RecordCodec(rec(topics.X2, topics.x2_fields(n))).encode
        self._grant = RecordCodec(rec(topics.grant_topic(0), topics.GRANT_FIELDS)).encode
        self._uplink = RecordCodec(rec(topics.uplink_topic(0), topics.UPLINK_FIELDS)).encode
        self._relay = RecordCodec(rec(topics.RELAY, topics.RELAY_FIELDS)).encode
        self._fm = RecordCodec(rec(topics.FRAME_METRICS, topics.frame_metrics_fields())).encode
        c = self._conn
        self._c_clock, self._c_x2 = c[topics.CLOCK], c[topics.X2]
        self._c_relay, self._c_fm = c[topics.RELAY], c[topics.FRAME_METRICS]
        self._c_poll = [c[topics.poll_topic(i)] for i in range(n)]
        self._c_bsr = [c[topics.bsr_topic(i)] for i in range(n)]
        self._c_arrivals = [c[topics.arrivals_topic(i)] for i in range(n)]
        self._c_grant = [c[topics.grant_topic(i)] for i in range(n)]
        self._c_uplink = [c[topics.uplink_topic(i)] for i in range(n)]
        self._c_ue_pose = [c[topics.ue_pose_topic(i)] for i in range(n)]
        self._c_uav_pose, self._c_battery = c[topics.UAV_POSE], c[topics.UAV_BATTERY]
        self._write = self._bag.write
        self._run = -1
        self._sectors: tuple[int, ...] = ()
        self._mobility: list[UeMobility] = []
        self._arrivals: list[UeModel] = []
        self._polls = [0.0] * n    # per UE, this run's polls so far (the grants' fence)
        self._grants = [0.0] * n   # per UE, this run's grants so far (the polls' fence)
        self._initial_battery = 0.0
        # /scene and /diagnostics, as the BS publishes them (unvail_ros.scene)
        from unvail_ros.scene import SceneTracker

        self._scene = SceneTracker(scenario)
        self._c_scene, self._c_diagnostics = c[topics.SCENE], c[topics.DIAGNOSTICS]
        self._ue_dropped = [0] * n
        self._frame, self._frame_dropped = -1, 0

    @property
    def counts(self) -> dict[str, int]:
        return self._bag.counts

    def start_run(self, run: int) -> None:
        """Reset the per-run state exactly as the nodes do when a run starts."""
        from unvail_model import rng as rngs
        from unvail_model.engine import make_uav, make_ues

        s = self.scenario
        self._run = run
        self._sectors = s.sectors_for_run(run)
        self._mobility = [UeMobility(sector=self._sectors[i], sector_count=s.sector_count,
                                     cell_radius=s.cell_radius, sigma=s.mobility_sigma,
                                     rng=rngs.stream(s.seed, run, rngs.MOBILITY + i))
                          for i in range(self.n)]
        # The UEs' traffic and queues, replayed from their own streams (the BS's mirror): their
        # next_arrival tells when the BS polls each UE, their head packets what the X2 says.
        self._arrivals = make_ues(s, run, self._sectors)
        self._polls, self._grants = [0.0] * self.n, [0.0] * self.n
        self._initial_battery = make_uav(s, run, self._sectors).battery
        self._ue_dropped = [0] * self.n
        self._frame, self._frame_dropped = -1, 0

    def event(self, record: EventRecord, drops: tuple[int, ...]) -> None:
        """Write one event's messages: what the BS, the UEs and the UAV publish for it (every
        record of attempt ``_ATTEMPT``: the direct engine has no faults to re-run after)."""
        if record.run != self._run:
            self.start_run(record.run)
        write, span = self._write, self._span
        run, frame, event, t = record.run, record.frame, record.event, record.time
        ns = ros_time_ns(run, t, span)
        epf = self.scenario.events_per_frame
        telemetry = is_telemetry_event(event, self.telemetry_period)
        every = topics.polls_every_ue(event, epf, self.telemetry_period)
        report_pose = 1.0 if telemetry else 0.0
        # BS: /clock
        write(self._c_clock, ns, encode_clock(ns))
        # BS polls, UEs answer: BSR (queue length after the arrivals, next arrival), pose
        generated = (frame + 1) * self.scenario.packets_per_frame
        q, sectors = record.queue_lengths, self._sectors
        polls, grants = self._polls, self._grants
        for i, ue in enumerate(self._arrivals):
            if not (every or ue.next_arrival < t):
                continue
            write(self._c_poll[i], ns,
                  self._poll((run, _ATTEMPT, frame, event, t, i, report_pose, grants[i])))
            polls[i] += 1.0
            if event % epf == 0:   # the frame's packets, announced
                ue.start_frame(frame, 0.0 if frame == 0 else t)
                self._write_arrivals(i, ns, (run, _ATTEMPT, frame, event, t), ue)
            ue.advance_to(t)
            write(self._c_bsr[i], ns, self._bsr(
                (run, _ATTEMPT, frame, event, t, i, q[i], drops[i], generated, sectors[i],
                 ue.next_arrival)))
            if telemetry:
                x, y = self._mobility[i].advance_to(t)
                write(self._c_ue_pose[i], ns, ue_pose(run, t, x, y, span=span))
        # BS: X2 scheduling information
        ues = self._arrivals
        write(self._c_x2, ns, self._x2((run, _ATTEMPT, frame, event, t, self.n, *q, *sectors,
                                        record.dropped, *(ue.head_demand for ue in ues),
                                        *polls)))
        # UAV: grant, telemetry after the act
        k = record.ue
        write(self._c_grant[k], ns, self._grant((run, _ATTEMPT, frame, event, t, k, record.move,
                                                 record.uav_sector, polls[k])))
        grants[k] += 1.0
        if record.delivered:
            ues[k].serve()
        if telemetry:
            write(self._c_uav_pose, ns, uav_pose(self.scenario, run, t, record.uav_sector,
                                                    span=span))
            write(self._c_battery, ns, uav_battery(run, t, record.battery,
                                                   self._initial_battery, span=span))
        # UE k: uplink; UAV: relay
        delivered = 1.0 if record.delivered else 0.0
        write(self._c_uplink[k], ns, self._uplink(
            (run, _ATTEMPT, frame, event, t, k, delivered, record.service_demand)))
        write(self._c_relay, ns, self._relay(
            (run, _ATTEMPT, frame, event, t, k, record.move, record.active_ue,
             record.uav_sector_before, record.uav_sector, record.distance, delivered,
             record.service_demand, record.service_time, record.energy,
             1.0 if k != record.active_ue else 0.0, record.battery)))
        # BS: the scene and diagnostics after the relay (unvail_bs.bs_node._publish_scene)
        if frame != self._frame:
            self._frame, self._frame_dropped = frame, 0
        if record.dropped:
            self._frame_dropped += record.dropped
            cum = self._ue_dropped
            for i, d in enumerate(drops):
                cum[i] += d
        if telemetry:
            served = list(q)
            if record.delivered:
                served[k] -= 1
            scene = self._scene
            scene_bytes, diagnostics = scene.messages(scene.state(
                run, frame, event, t, served, sectors, self._ue_dropped, self._frame_dropped,
                record.uav_sector, k, record.delivered, record.battery))
            write(self._c_scene, ns, scene_bytes)
            write(self._c_diagnostics, ns, diagnostics)

    def _write_arrivals(self, i: int, ns: int, index: tuple[float, ...], ue: UeModel) -> None:
        """UE ``i``'s ``/ue_<i>/arrivals`` at a frame's first event (``UeNode._announce``)."""
        times, demands = ue.pending()
        total, slots = len(times), topics.ARRIVALS_SLOTS
        for first in range(0, max(total, 1), slots):
            chunk_t, chunk_d = times[first:first + slots], demands[first:first + slots]
            pad = [0.0] * (slots - len(chunk_t))
            self._write(self._c_arrivals[i], ns, self._announce(
                (*index, i, ue.sector, first, len(chunk_t), total, *chunk_t, *pad, *chunk_d,
                 *pad)))

    def frame(self, row: FrameMetrics) -> None:
        """Write a finished frame's ``/bs/frame_metrics`` (log time: its ``end_time``)."""
        self._bag.write(self._c_fm, ros_time_ns(row.run, row.end_time, self._span),
                        self._fm([float(v) for v in row.as_dict().values()]))

    def end_run(self, result: RunResult) -> None:
        """A run ended; nothing is pending (every message is written as its event happens)."""
        self._run = -1

    def close(self) -> None:
        self._bag.close()

    def __enter__(self) -> DirectBagWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
