"""Every topic of the graph: name, message type and field layout, declared once.

The lockstep protocol topics carry ``std_msgs/msg/Float64MultiArray`` records: a 1-D array whose
single ``layout.dim`` is labelled with the record's field names (``"run,frame,event,time,..."``;
``name[N]`` marks an N-value field), so every ROS tool shows what each value means and a reader
needs nothing from this project. Each record starts with ``run, attempt, frame, event, time``
(``INDEX``): nothing downstream depends on timing, and a record of an aborted attempt cannot
be taken for one of the attempt that re-runs it. See docs/interfaces.md for the full table.

The BS polls a UE for its buffer status report (``/ue_<i>/poll`` -> ``/ue_<i>/bsr``) only when
the UE's buffer can have changed by itself: at the first event of every frame (the UE generates
the frame's packets), when the ``next_arrival`` its last report announced has passed, and every
``telemetry_period`` events (then the UE also reports its position). Between polls the BS keeps
each buffer's length from the last report minus the packets relayed since, which is exactly the
UE's queue: only arrivals and service change it. This is the lookahead of conservative parallel
discrete-event simulation, and it is what lets an event cost about half of the messages.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = [
    "Record",
    "INDEX",
    "CLOCK",
    "X2",
    "RELAY",
    "RECORDER_PROGRESS",
    "SESSION_END",
    "PROGRESS_FIELDS",
    "FRAME_METRICS",
    "UAV_POSE",
    "UAV_BATTERY",
    "SCENE",
    "DIAGNOSTICS",
    "MARKER_ARRAY",
    "DIAGNOSTIC_ARRAY",
    "poll_topic",
    "bsr_topic",
    "grant_topic",
    "uplink_topic",
    "ue_pose_topic",
    "arrivals_topic",
    "ARRIVALS_FIELDS",
    "ARRIVALS_SLOTS",
    "x2_fields_before_lookahead",
    "BSR_FIELDS",
    "GRANT_FIELDS",
    "UPLINK_FIELDS",
    "POLL_FIELDS",
    "RELAY_FIELDS",
    "x2_fields",
    "frame_metrics_fields",
    "protocol_topics",
    "all_topics",
    "FLOAT64_MULTI_ARRAY",
    "CLOCK_TYPE",
    "POSE_STAMPED",
    "POINT_STAMPED",
    "BATTERY_STATE",
    "CELL_FRAME",
    "msg_class",
    "polls_every_ue",
]

FLOAT64_MULTI_ARRAY = "std_msgs/msg/Float64MultiArray"
CLOCK_TYPE = "rosgraph_msgs/msg/Clock"
POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
POINT_STAMPED = "geometry_msgs/msg/PointStamped"
BATTERY_STATE = "sensor_msgs/msg/BatteryState"
MARKER_ARRAY = "visualization_msgs/msg/MarkerArray"
DIAGNOSTIC_ARRAY = "diagnostic_msgs/msg/DiagnosticArray"

#: The fixed frame of every position: origin at the damaged BS, x east, y north, z up (metres).
CELL_FRAME = "cell"

CLOCK = "/clock"
X2 = "/x2/scheduling"
RELAY = "/uav/relay"
FRAME_METRICS = "/bs/frame_metrics"
UAV_POSE = "/uav/pose"
UAV_BATTERY = "/uav/battery"
#: The live scene (markers in frame ``cell``) and the diagnostics, both published by the BS
#: every ``telemetry_period`` events (``unvail_ros.scene``).
SCENE = "/scene"
DIAGNOSTICS = "/diagnostics"
#: ``std_msgs/Empty``, a few a second: each UE's, the UAV's and a recorder's writer here
#: carries its DDS liveliness, which the BS watches (``unvail_ros.alive``, docs/faults.md).
UAV_ALIVE = "/uav/alive"
RECORDER_ALIVE = "/recorder/alive"
#: Record: what the recorder holds of the attempt it records (``PROGRESS_FIELDS``): how many
#: events of ``/x2/scheduling`` and ``/uav/relay`` from event 0 on, with no gap, and whether
#: it saw a gap. The BS ends a run only once its recorder holds all of it (docs/faults.md).
RECORDER_PROGRESS = "/recorder/progress"
PROGRESS_FIELDS = ("run", "attempt", "x2_recorded", "relay_recorded", "gap")
EMPTY = "std_msgs/msg/Empty"
#: ``std_msgs/Int32``, once, when the BS ends its session: its exit code (0 every run ran, 3
#: the graph never became ready, 4 a node lost, 5 inconsistent, 130 stopped). A host that runs
#: no BS (``unvail launch --nodes``) ends its nodes on it (``unvail.system.session_watch``).
#: Reliable and volatile (``SESSION_END_QOS``): a reader of a later session on the same
#: domain never gets an earlier session's end.
SESSION_END = "/bs/session_end"


def ue_alive_topic(ue: int) -> str:
    return f"/ue_{ue}/alive"


def poll_topic(ue: int) -> str:
    return f"/ue_{ue}/poll"


def bsr_topic(ue: int) -> str:
    return f"/ue_{ue}/bsr"


def grant_topic(ue: int) -> str:
    return f"/ue_{ue}/grant"


def uplink_topic(ue: int) -> str:
    return f"/ue_{ue}/uplink"


def ue_pose_topic(ue: int) -> str:
    return f"/ue_{ue}/pose"


def arrivals_topic(ue: int) -> str:
    return f"/ue_{ue}/arrivals"


#: Every protocol record starts with its index: the run, the run's **attempt** (1, raised by
#: the BS each time it re-runs the run after a fault: a fencing token, docs/faults.md), the
#: frame, the event and the simulated time. A node acts only on records of the newest attempt
#: it has seen of a run; records of an older attempt are stale and dropped.
INDEX = ("run", "attempt", "frame", "event", "time")
#: ``granted``: the grants of this attempt the UE got before this event (it handles the poll
#: after them: a causal fence, since the grants come from the UAV).
POLL_FIELDS = (*INDEX, "ue", "report_pose", "granted")
BSR_FIELDS = (*INDEX, "ue", "queue_length", "dropped", "generated", "sector", "next_arrival")
#: ``polled``: the polls of this attempt the UE got up to this event (it serves the grant
#: after them; from the X2's ``polled_<k>``).
GRANT_FIELDS = (*INDEX, "ue", "move", "uav_sector", "polled")
#: Packets per ``/ue_<i>/arrivals`` record.
ARRIVALS_SLOTS = 64
#: At a frame's first event the UE announces the packets it has generated that have not
#: arrived yet (``UeModel.pending``) and its sector: ``total`` packets, in arrival order,
#: ``ARRIVALS_SLOTS``
#: per record (``first``: the index of the record's first packet; ``count`` of its slots
#: hold one, the others 0). The BS mirrors the UE's queue from them (``UeModel.follow``), so
#: it knows every queue and head packet at every event without waiting for a BSR.
ARRIVALS_FIELDS = (*INDEX, "ue", "sector", "first", "count", "total",
                   *(f"arrival_time_{j}" for j in range(ARRIVALS_SLOTS)),
                   *(f"service_demand_{j}" for j in range(ARRIVALS_SLOTS)))
UPLINK_FIELDS = (*INDEX, "ue", "has_packet", "service_demand")
RELAY_FIELDS = (*INDEX, "ue", "move", "active_ue", "uav_sector_before", "uav_sector",
                "distance", "delivered", "service_demand", "service_time", "energy",
                "switched", "battery")


def x2_fields(ue_count: int) -> tuple[str, ...]:
    """X2 scheduling information: every UE's buffer status and sector, the service demand of
    every head packet (0: an empty queue; the UAV relays the served UE's at once) and how
    many polls of this attempt each UE got (the grant's causal fence)."""
    return (*x2_fields_before_lookahead(ue_count),
            *(f"head_demand_{i}" for i in range(ue_count)),
            *(f"polled_{i}" for i in range(ue_count)))


def x2_fields_before_lookahead(ue_count: int) -> tuple[str, ...]:
    """The X2 record of bags recorded before the head demands (and, without ``attempt``,
    before the attempts): a prefix of today's."""
    return (*INDEX, "ue_count", *(f"queue_length_{i}" for i in range(ue_count)),
            *(f"sector_{i}" for i in range(ue_count)), "dropped")


def frame_metrics_fields() -> tuple[str, ...]:
    from unvail_model.metrics import FRAME_COLUMNS

    return FRAME_COLUMNS


@dataclass(frozen=True)
class Record:
    """A protocol topic: its name and the fields of its ``Float64MultiArray`` record."""

    topic: str
    fields: tuple[str, ...]
    msgtype: str = FLOAT64_MULTI_ARRAY

    @property
    def label(self) -> str:
        return ",".join(self.fields)

    def index(self, name: str) -> int:
        """The position of field ``name`` in the record's values."""
        return self.fields.index(name)

    def span(self, prefix: str, count: int) -> slice:
        """The positions of the per-UE fields ``<prefix>_0 .. <prefix>_<count-1>``, which
        follow each other (``ValueError`` if they do not)."""
        first = self.fields.index(f"{prefix}_0")
        if self.fields[first:first + count] != tuple(f"{prefix}_{i}" for i in range(count)):
            raise ValueError(f"{self.topic}: the fields {prefix}_0 .. {prefix}_{count - 1} do "
                             "not follow each other")
        return slice(first, first + count)


def protocol_topics(ue_count: int) -> list[Record]:
    """The lockstep topics, in the order an event uses them."""
    out = [Record(poll_topic(i), POLL_FIELDS) for i in range(ue_count)]
    out += [Record(arrivals_topic(i), ARRIVALS_FIELDS) for i in range(ue_count)]
    out += [Record(bsr_topic(i), BSR_FIELDS) for i in range(ue_count)]
    out.append(Record(X2, x2_fields(ue_count)))
    out += [Record(grant_topic(i), GRANT_FIELDS) for i in range(ue_count)]
    out += [Record(uplink_topic(i), UPLINK_FIELDS) for i in range(ue_count)]
    out.append(Record(RELAY, RELAY_FIELDS))
    out.append(Record(FRAME_METRICS, frame_metrics_fields()))
    return out


def all_topics(ue_count: int) -> dict[str, str]:
    """Every topic the graph publishes, with its message type."""
    out = {CLOCK: CLOCK_TYPE}
    out.update({r.topic: r.msgtype for r in protocol_topics(ue_count)})
    out[UAV_POSE] = POSE_STAMPED
    out[UAV_BATTERY] = BATTERY_STATE
    out.update({ue_pose_topic(i): POINT_STAMPED for i in range(ue_count)})
    out[SCENE] = MARKER_ARRAY
    out[DIAGNOSTICS] = DIAGNOSTIC_ARRAY
    return out


def msg_class(msgtype: str) -> type:
    """The rclpy message class of ``msgtype`` (``pkg/msg/Name``), imported on demand."""
    import importlib

    pkg, _, name = msgtype.split("/")
    cls: type = getattr(importlib.import_module(f"{pkg}.msg"), name)
    return cls


def polls_every_ue(event: int, events_per_frame: int, telemetry_period: int) -> bool:
    """Whether the BS polls every UE at ``event``: a frame's first event (the UEs generate its
    packets), and every ``telemetry_period`` events (the UEs also report their positions).
    At other events it polls only the UEs whose announced ``next_arrival`` has passed."""
    return event % events_per_frame == 0 or (telemetry_period > 0 and
                                             event % telemetry_period == 0)


# -- human demonstrations (issue 10): the teleop's commands and the UAV's decision record -------
# Standard messages, so `ros2 topic pub` or Foxglove's Publish panel can drive them too.
INT32 = "std_msgs/msg/Int32"
BOOL = "std_msgs/msg/Bool"
FLOAT64 = "std_msgs/msg/Float64"
#: ``std_msgs/Int32``: the UE the UAV serves from its next decision on (policy ``human``).
UAV_COMMAND = "/uav/command"
#: ``std_msgs/Bool``: ``true`` hands the decisions to the expert (autopilot), ``false`` back.
UAV_AUTOPILOT = "/uav/autopilot"
#: Record: who made each decision of the ``human`` policy (see ``DECISION_FIELDS``).
UAV_DECISION = "/uav/decision"
#: ``std_msgs/Bool``: ``true`` holds the graph before its next event, ``false`` resumes.
BS_PAUSE = "/bs/pause"
#: ``std_msgs/Float64``: sets the BS's ``real_time_factor`` (0: as fast as possible).
BS_REAL_TIME_FACTOR = "/bs/real_time_factor"
#: ``decided_by``: 0 default (longest queue, before the first command), 1 human, 2 autopilot;
#: ``commanded``: the UE last commanded (-1: none yet); ``autopilot``: 0/1.
DECISION_FIELDS = (*INDEX, "ue", "decided_by", "commanded", "autopilot")


def demonstration_topics() -> dict[str, str]:
    """The topics of a human demonstration beyond ``all_topics``, with their types."""
    return {UAV_COMMAND: INT32, UAV_AUTOPILOT: BOOL, UAV_DECISION: FLOAT64_MULTI_ARRAY,
            BS_PAUSE: BOOL, BS_REAL_TIME_FACTOR: FLOAT64}
