"""The live scene (``/scene``, ``visualization_msgs/msg/MarkerArray``) and the diagnostics
(``/diagnostics``, ``diagnostic_msgs/msg/DiagnosticArray``), encoded to CDR bytes.

The BS publishes both at every telemetry event (``telemetry_period``), after the event's relay;
the direct engine's bag writer writes the same bytes at the same events. ``SceneTracker`` keeps
what one event does not say: the UEs' positions (replayed from each UE's own mobility stream,
``MOBILITY + i``, at the telemetry events, exactly as the UE nodes move), the run's initial
battery (``BATTERY`` stream) and each UE's drops since the previous scene. The shapes are
``unvail_model.scene``'s (a pure function of the state); this module only encodes them.

Encoding is by hand, like ``unvail_ros.codec``, not ``rclpy.serialization``: a Python
``MarkerArray`` of ~20 markers takes ~1.3 ms to build and serialise, ten events' worth of the
in-process graph. Each marker's layout (its strings, counts and alignment) is compiled once
into one ``struct.Struct``; a message then costs one ``pack`` per marker. The static markers
(stamp 0: "latest", they never change) are encoded once per scenario. Tests check the bytes
against ``rclpy.serialization.serialize_message`` of the real message types (all but the
padding bytes, which Fast CDR leaves uninitialised and this module, like rosbags, zeroes).

Every scene message carries the whole scene, static markers included, each with a fixed
``(ns, id)`` and ``action = ADD`` (add or replace), lifetime 0 (until replaced): a viewer that
joins late (RViz on a live graph, ``ros2 bag play``, a seek in Foxglove, which shows the last
message of each topic before the seek point) has the whole scene from the next message on.
Transient-local QoS would not do that for a seek (nor for ``ros2 bag play`` unless asked), and
a second topic for the static part would need its own display in every viewer; the static part
costs ~3.8 KB of a message's ~11 KB.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Sequence

from unvail_model import rng as rngs
from unvail_model.clock import ros_time_ns, run_span
from unvail_model.config import ScenarioConfig
from unvail_model.orbit import orbit_position
from unvail_model.scene import (
    ERROR,
    LABEL_STYLE,
    OK,
    STALE,
    SUMMARY_STYLE,
    TEXT_VIEW_FACING,
    WARN,
    SceneState,
    Shape,
    battery_level,
    column_color,
    column_height,
    dynamic_shapes,
    label_text,
    static_shapes,
    summary_text,
    ue_level,
)
from unvail_model.ue import UeMobility

from .topics import CELL_FRAME, DIAGNOSTIC_ARRAY, MARKER_ARRAY

__all__ = [
    "SceneTracker", "encode_marker_array", "encode_diagnostic_array", "marker_array_time",
    "stalled_node_status", "node_status", "DiagnosticStatus", "scene_messages",
    "MARKER_ARRAY", "DIAGNOSTIC_ARRAY", "LEVEL_NAMES",
]

LEVEL_NAMES = {OK: "OK", WARN: "WARN", ERROR: "ERROR", STALE: "STALE"}

_HEADER = b"\x00\x01\x00\x00"
_U32 = struct.Struct("<I").pack


def _cdr_string(s: bytes, offset: int) -> tuple[bytes, int]:
    """``s`` (already UTF-8, without NUL) as a CDR string at ``offset``: padding to 4, the
    length including the NUL, the bytes, the NUL. Returns ``(bytes, offset after)``."""
    pad = (-offset) & 3
    out = b"\x00" * pad + _U32(len(s) + 1) + s + b"\x00"
    return out, offset + len(out)


class _MarkerLayout:
    """One marker's bytes at one start offset (mod 8), for one set of strings and counts.

    The bytes are ``lead + stamp + c1 + pose/scale/color (10d4f) + c2 + points (3d each) +
    c3 + text + NUL + c4``: ``lead`` aligns the marker (its first field is an int32) from the
    offset; ``c1..c4`` are the constant parts (frame, ns, id, type, action ADD; lifetime 0,
    frame_locked false, the points' count; the empty colours, texture and uv coordinates, the
    text's length; the empty mesh fields). ``pack(sec, nsec, psc, points_flat, text_nul)``
    builds it in one ``struct`` call."""

    __slots__ = ("pack", "size", "lead", "c1", "c2", "c3", "c4")

    def __init__(self, offset: int, frame_id: bytes, ns: bytes, marker_id: int, kind: int,
                 n_points: int, text_len: int) -> None:
        off = offset
        self.lead = b"\x00" * ((-off) % 4)
        off += len(self.lead) + 8                     # stamp: int32 sec, uint32 nanosec
        s1, off = _cdr_string(frame_id, off)
        s2, off = _cdr_string(ns, off)
        p = (-off) % 4
        c1 = s1 + s2 + b"\x00" * p + struct.pack("<iii", marker_id, kind, 0)  # action ADD
        off += p + 12
        p = (-off) % 8
        self.c1 = c1 + b"\x00" * p
        off += p + 96                                 # pose 7d, scale 3d, color 4f
        c2 = struct.pack("<iI", 0, 0) + b"\x00"       # lifetime 0 (forever), frame_locked
        off += 9
        p = (-off) % 4
        c2 += b"\x00" * p + _U32(n_points)
        off += p + 4
        if n_points:
            p = (-off) % 8
            c2 += b"\x00" * p
            off += p + 24 * n_points
        self.c2 = c2
        # colors[] empty, texture_resource "", texture (header: stamp 0, frame_id ""; format
        # ""; data[] empty), uv_coordinates[] empty, then the text's length.
        c3 = b""
        for piece in ("seq", "str", "stamp", "str", "str", "seq", "seq", "len"):
            p = (-off) % 4
            c3 += b"\x00" * p
            off += p
            b = {"seq": _U32(0), "str": _U32(1) + b"\x00", "stamp": b"\x00" * 8,
                 "len": _U32(text_len + 1)}[piece]
            c3 += b
            off += len(b)
        self.c3 = c3
        off += text_len + 1                           # the text and its NUL
        # mesh_resource "", mesh_file (filename "", data[] empty), mesh_use_embedded_materials
        c4 = b""
        for piece in ("str", "str", "seq"):
            p = (-off) % 4
            c4 += b"\x00" * p
            off += p
            b = _U32(1) + b"\x00" if piece == "str" else _U32(0)
            c4 += b
            off += len(b)
        self.c4 = c4 + b"\x00"
        self.size = off + 1 - offset
        fmt = (f"<{len(self.lead)}xiI{len(self.c1)}s10d4f{len(self.c2)}s{3 * n_points}d"
               f"{len(self.c3)}s{text_len + 1}s{len(self.c4)}s")
        st = struct.Struct(fmt)
        assert st.size == self.size
        c1, c2, c3, c4 = self.c1, self.c2, self.c3, self.c4
        pack = st.pack

        def packer(sec: int, nsec: int, psc: Sequence[float], points: Sequence[float],
                   text_nul: bytes) -> bytes:
            return pack(sec, nsec, c1, *psc, c2, *points, c3, text_nul, c4)

        self.pack = packer


_PSC = struct.Struct("<10d4f").pack        # pose (position, orientation), scale, color
_P3 = struct.Struct("<3d").pack
_P6 = struct.Struct("<6d").pack


class _MarkerEncoder:
    """Encodes shapes to ``Marker`` bytes, layouts compiled once per (shape, offset mod 8)."""

    def __init__(self, frame_id: str) -> None:
        self.frame_id = frame_id.encode()
        self._layouts: dict[tuple[str, int, int, int, int, int], _MarkerLayout] = {}

    def layout(self, ns: str, marker_id: int, kind: int, n_points: int, text_len: int,
               offset: int) -> _MarkerLayout:
        key = (ns, marker_id, kind, n_points, text_len, offset & 7)
        layout = self._layouts.get(key)
        if layout is None:
            layout = self._layouts[key] = _MarkerLayout(
                offset & 7, self.frame_id, ns.encode(), marker_id, kind, n_points, text_len)
        return layout

    def encode(self, shape: Shape, offset: int, sec: int, nsec: int) -> bytes:
        text = shape.text.encode()
        layout = self.layout(shape.ns, shape.id, shape.kind, len(shape.points), len(text),
                             offset)
        (x, y, z), (sx, sy, sz), (r, g, b, a) = shape.position, shape.scale, shape.color
        yaw = shape.yaw
        qz, qw = (math.sin(yaw / 2), math.cos(yaw / 2)) if yaw else (0.0, 1.0)
        flat = [c for p in shape.points for c in p]
        return layout.pack(sec, nsec, (x, y, z, 0.0, 0.0, qz, qw, sx, sy, sz, r, g, b, a),
                           flat, text + b"\x00")


def encode_marker_array(stamp_ns: int, shapes: Sequence[Shape], frame_id: str = CELL_FRAME,
                        *, static: Sequence[Shape] = ()) -> bytes:
    """``visualization_msgs/msg/MarkerArray`` of ``shapes`` stamped ``stamp_ns``, then
    ``static`` shapes stamped 0, every marker in ``frame_id`` with action ADD and lifetime 0."""
    enc = _MarkerEncoder(frame_id)
    sec, nsec = divmod(stamp_ns, 1_000_000_000)
    parts = [_HEADER, _U32(len(shapes) + len(static))]
    off = 4
    for shape in shapes:
        b = enc.encode(shape, off, sec, nsec)
        parts.append(b)
        off += len(b)
    for shape in static:
        b = enc.encode(shape, off, 0, 0)
        parts.append(b)
        off += len(b)
    return b"".join(parts)


_STAMP = struct.Struct("<iI")


def marker_array_time(data: bytes | memoryview) -> int:
    """The log time of a ``/scene`` message: the stamp of its first marker (the dynamic ones
    come first and carry the event's time)."""
    sec: int
    nsec: int
    sec, nsec = _STAMP.unpack_from(data, 8)
    return sec * 1_000_000_000 + nsec


# -- diagnostics -------------------------------------------------------------------------------

DiagnosticStatus = tuple[int, str, str, str, Sequence[tuple[str, str]]]
"""``(level, name, message, hardware_id, ((key, value), ...))``."""


def encode_diagnostic_array(stamp_ns: int, statuses: Sequence[DiagnosticStatus]) -> bytes:
    """``diagnostic_msgs/msg/DiagnosticArray`` of ``statuses`` (header frame_id empty)."""
    sec, nsec = divmod(stamp_ns, 1_000_000_000)
    parts = [_HEADER, _STAMP.pack(sec, nsec), _DIAG_HEAD[len(statuses)]]
    off = 20
    for status in statuses:
        b = _encode_status(status, off)
        parts.append(b)
        off += len(b)
    return b"".join(parts)


def node_status(name: str, run: int, frame: int, event: int, *, answering: bool,
                detail: str = "") -> DiagnosticStatus:
    """The status of node ``name`` (``ue_3``, ``uav``, ``recorder``): ERROR "stopped
    answering" at run/frame/event, or OK "answering" (after it rejoined)."""
    where = f"run {run}, frame {frame}, event {event}"
    if answering:
        level, message = OK, f"answering (at {where})"
    else:
        level, message = ERROR, f"stopped answering; the BS waits for it at {where}"
    if detail:
        message += f": {detail}"
    return (level, f"{name}: liveness", message, name,
            (("run", str(run)), ("frame", str(frame)), ("event", str(event))))


def stalled_node_status(name: str, run: int, frame: int, event: int, *, stamp_ns: int = 0,
                        detail: str = "", answering: bool = False) -> bytes:
    """A ``/diagnostics`` message (CDR bytes, publish them as they are) that says node
    ``name`` stopped answering at ``run``/``frame``/``event`` (level ERROR), or, with
    ``answering=True``, that it answers again (OK). ``stamp_ns``: the ROS time of the event
    waited on (``ros_time_ns(run, t, span)``), so the bag's time line puts it there."""
    return encode_diagnostic_array(stamp_ns, [node_status(name, run, frame, event,
                                                          answering=answering,
                                                          detail=detail)])


def _ue_status(scenario: ScenarioConfig, i: int, q: int, dropped: int) -> DiagnosticStatus:
    limit = scenario.queue_limit
    level = ue_level(scenario, q, dropped)
    if level == ERROR:
        message = (f"dropping: {dropped} packets dropped since the last report; "
                   f"queue {q}/{limit}")
    elif level == WARN:
        message = f"near overflow: queue {q}/{limit} (within {scenario.overflow_margin})"
    else:
        message = f"queue {q}/{limit}"
    return (level, f"ue_{i}: queue", message, f"ue_{i}",
            (("queue_length", str(q)), ("dropped", str(dropped))))


def _battery_status(level: int, percent: str) -> DiagnosticStatus:
    message = f"battery {percent} %" + (" (empty: the run ends)" if level == ERROR else "")
    return (level, "uav: battery", message, "uav", (("percentage", percent),))


def ue_statuses(scenario: ScenarioConfig, state: SceneState) -> list[DiagnosticStatus]:
    """One status per UE (``ue_<i>: queue``: OK, WARN near overflow, ERROR dropping; values
    ``queue_length`` and ``dropped`` since the last report) and the UAV's battery (``uav:
    battery``: OK, WARN below 10 %, ERROR empty; value ``percentage`` with one decimal)."""
    out = [_ue_status(scenario, i, q, d)
           for i, (q, d) in enumerate(zip(state.queue_lengths, state.ue_dropped, strict=True))]
    fraction = state.battery_fraction
    out.append(_battery_status(battery_level(fraction), f"{100.0 * fraction:.1f}"))
    return out


def scene_messages(scenario: ScenarioConfig, state: SceneState) -> tuple[bytes, bytes]:
    """``(/scene bytes, /diagnostics bytes)`` of ``state``, the obvious way (every marker
    encoded from ``dynamic_shapes`` and ``static_shapes``); ``SceneTracker.messages`` gives
    the same bytes faster."""
    ns = ros_time_ns(state.run, state.time, run_span(scenario))
    scene = encode_marker_array(ns, dynamic_shapes(scenario, state),
                                static=static_shapes(scenario))
    return scene, encode_diagnostic_array(ns, ue_statuses(scenario, state))


class _FastScene:
    """``encode_marker_array(ns, dynamic_shapes(...), static=static_shapes(...))``, fast: the
    markers before the texts have fixed sizes, so their offsets, constant parts and the
    unchanging numbers (threshold marks, the UAV per sector, the static markers) are packed
    once; an event packs the columns' numbers and the texts. A test holds the bytes equal."""

    def __init__(self, scenario: ScenarioConfig, encoder: _MarkerEncoder) -> None:
        from unvail_model import scene as sc

        self.s, self.enc = scenario, encoder
        n = self.n = scenario.ue_count
        self.width = sc.COLUMN_WIDTH * scenario.cell_radius
        self.top = sc.COLUMN_HEIGHT * scenario.cell_radius + 4.0
        self.summary_z = scenario.orbit_altitude + 15.0
        self.static = static_shapes(scenario)
        self._static_bytes: dict[int, bytes] = {}
        marks = sc.threshold_marks(scenario)
        off = 4
        # (c1, rest-after-the-numbers): rest = tail of this marker + lead of the next one
        self.columns: list[tuple[bytes, bytes]] = []
        self.marks: list[tuple[bytes, bytes]] = []
        leads: list[bytes] = []
        tails: list[bytes] = []
        layouts = []
        for i in range(n):
            layouts.append(encoder.layout("queue", i, sc.CYLINDER, 0, 0, off))
            off += layouts[-1].size
        for ns, points in zip(("service_threshold", "overflow_threshold"), marks, strict=True):
            for i in range(n):
                layouts.append(encoder.layout(ns, i, sc.LINE_LIST, len(points), 0, off))
                off += layouts[-1].size
        layouts.append(encoder.layout("uav", 0, sc.SPHERE, 0, 0, off))
        off += layouts[-1].size
        layouts.append(encoder.layout("link", 0, sc.LINE_LIST, 2, 0, off))
        off += layouts[-1].size
        self.text_offset = off
        for k, lay in enumerate(layouts):
            leads.append(lay.lead)
            points_bytes = b""
            if n <= k < 3 * n:
                points_bytes = b"".join(_P3(*p) for p in marks[(k - n) // n])
            tails.append(lay.c2 + points_bytes + lay.c3 + b"\x00" + lay.c4)
        self.lead0 = leads[0]
        nxt = [*leads[1:], b""]
        self.c1 = [lay.c1 for lay in layouts]
        self.rest = [tails[k] + nxt[k] for k in range(len(layouts))]
        # numbers after the position of a threshold mark (orientation, scale, colour)
        self.mark_tail = [_PSC(0, 0, 0, 0.0, 0.0, 0.0, 1.0, *scale, *color)[24:]
                          for scale, color in sc.THRESHOLD_STYLE]
        scale, color = sc.UAV_STYLE
        self.uav_pos = [orbit_position(k, scenario.orbit_radius, scenario.orbit_altitude,
                                       scenario.sector_count)
                        for k in range(scenario.sector_count)]
        self.uav_psc = [_PSC(*pos, 0.0, 0.0, 0.0, 1.0, *scale, *color) for pos in self.uav_pos]
        scale, served, idle = sc.LINK_STYLE
        self.link_psc = {True: _PSC(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, *scale, *served),
                         False: _PSC(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, *scale, *idle)}
        link = layouts[-1]
        self.link_c2, self.link_rest = link.c2, link.c3 + b"\x00" + link.c4
        self.count = _U32(len(layouts) + n + 1 + len(self.static))

    def encode(self, stamp_ns: int, state: SceneState) -> bytes:
        s, n, enc = self.s, self.n, self.enc
        sec, nsec = divmod(stamp_ns, 1_000_000_000)
        st = _STAMP.pack(sec, nsec)
        c1, rest = self.c1, self.rest
        parts = [_HEADER, self.count, self.lead0]
        append = parts.append
        q, pos, drops = state.queue_lengths, state.positions, state.ue_dropped
        w = self.width
        for i in range(n):
            h = column_height(s, q[i])
            x, y = pos[i]
            cr, cg, cb, ca = column_color(s, q[i], drops[i])
            parts += (st, c1[i], _PSC(x, y, h / 2, 0.0, 0.0, 0.0, 1.0, w, w, h, cr, cg, cb, ca),
                      rest[i])
        k = n
        ground = [_P3(x, y, 0.0) for x, y in pos]
        for tail in self.mark_tail:
            for g in ground:
                parts += (st, c1[k], g, tail, rest[k])
                k += 1
        sector = state.uav_sector
        parts += (st, c1[k], self.uav_psc[sector], rest[k])
        ux, uy, uz = self.uav_pos[sector]
        sx, sy = pos[state.served_ue]
        parts += (st, c1[k + 1], self.link_psc[state.delivered], self.link_c2,
                  _P6(ux, uy, uz, sx, sy, 0.0), self.link_rest)
        off = self.text_offset
        scale, color = LABEL_STYLE
        top = self.top
        for i in range(n):
            text = label_text(i, q[i]).encode()
            x, y = pos[i]
            lay = enc.layout("label", i, TEXT_VIEW_FACING, 0, len(text), off)
            b = lay.pack(sec, nsec, (x, y, top, 0.0, 0.0, 0.0, 1.0, *scale, *color), (),
                         text + b"\x00")
            append(b)
            off += len(b)
        scale, color = SUMMARY_STYLE
        text = summary_text(state).encode()
        lay = enc.layout("summary", 0, TEXT_VIEW_FACING, 0, len(text), off)
        b = lay.pack(sec, nsec, (0.0, 0.0, self.summary_z, 0.0, 0.0, 0.0, 1.0, *scale, *color),
                     (), text + b"\x00")
        append(b)
        off += len(b)
        static = self._static_bytes.get(off & 7)
        if static is None:
            static_parts = []
            o = off
            for shape in self.static:
                b = enc.encode(shape, o, 0, 0)
                static_parts.append(b)
                o += len(b)
            static = self._static_bytes[off & 7] = b"".join(static_parts)
        append(static)
        return b"".join(parts)


class SceneTracker:
    """The scene's state across events: call ``state`` then ``messages`` at every telemetry
    event (after the event's service), with what the BS knows then. It replays the UEs'
    mobility (one ``advance_to`` per telemetry event, as the UE nodes do when polled with
    ``report_pose``), so it must see every telemetry event of a run, in order, from event 0."""

    def __init__(self, scenario: ScenarioConfig) -> None:
        self.scenario = scenario
        self._span = run_span(scenario)
        self._fast = _FastScene(scenario, _MarkerEncoder(CELL_FRAME))
        self._run = -1
        self._mobility: list[UeMobility] = []
        self._initial_battery = 0.0
        self._dropped_before: list[int] = []
        # status bytes by (UE, queue length, drops, offset mod 4); the battery's by
        # (-1, level, percentage text, offset mod 4)
        self._status_cache: dict[tuple[int, int, int | str, int], bytes] = {}

    def start_run(self, run: int, sectors: Sequence[float]) -> None:
        """Reset for ``run`` (UE sectors as the UEs report them)."""
        from unvail_model.engine import make_uav

        s = self.scenario
        self._run = run
        self._mobility = [UeMobility(sector=int(sectors[i]), sector_count=s.sector_count,
                                     cell_radius=s.cell_radius, sigma=s.mobility_sigma,
                                     rng=rngs.stream(s.seed, run, rngs.MOBILITY + i))
                          for i in range(s.ue_count)]
        self._initial_battery = make_uav(s, run, tuple(int(x) for x in sectors)).battery
        self._dropped_before = [0] * s.ue_count

    def state(self, run: int, frame: int, event: int, t: float, queue_lengths: Sequence[float],
              sectors: Sequence[float], ue_dropped: Sequence[float], frame_dropped: float,
              uav_sector: float, served_ue: float, delivered: bool,
              battery: float) -> SceneState:
        """The ``SceneState`` of a telemetry event. ``queue_lengths`` after the event's
        service; ``ue_dropped`` each UE's drops since the run began; ``frame_dropped`` the
        frame's so far. Numbers may be floats as decoded from records."""
        if run != self._run or event == 0:
            self.start_run(run, sectors)
        positions = tuple([m.advance_to(t) for m in self._mobility])
        dropped = [int(d) for d in ue_dropped]
        since = tuple([d - b for d, b in zip(dropped, self._dropped_before, strict=True)])
        self._dropped_before = dropped
        initial = self._initial_battery
        return SceneState(run, frame, event, t, tuple([int(q) for q in queue_lengths]),
                          positions, int(uav_sector), int(served_ue), delivered,
                          int(frame_dropped), since, battery,
                          max(0.0, battery / initial) if initial > 0 else 0.0)

    def messages(self, state: SceneState) -> tuple[bytes, bytes]:
        """``(/scene bytes, /diagnostics bytes)`` of ``state``: the bytes of
        ``scene_messages``, faster."""
        return self.scene(state), self.diagnostics(state)

    def scene(self, state: SceneState) -> bytes:
        """The ``/scene`` message of ``state``."""
        return self._fast.encode(ros_time_ns(state.run, state.time, self._span), state)

    def diagnostics(self, state: SceneState) -> bytes:
        """The ``/diagnostics`` message of ``state``."""
        return self._diagnostics(ros_time_ns(state.run, state.time, self._span), state)

    def _diagnostics(self, stamp_ns: int, state: SceneState) -> bytes:
        """``encode_diagnostic_array(stamp_ns, ue_statuses(...))``, statuses' bytes cached."""
        s = self.scenario
        if len(self._status_cache) > 100_000:  # many distinct drop counts: start over
            self._status_cache.clear()
        sec, nsec = divmod(stamp_ns, 1_000_000_000)
        parts = [_HEADER, _STAMP.pack(sec, nsec), _DIAG_HEAD[s.ue_count + 1]]
        off = 20
        cache = self._status_cache
        for i, (q, d) in enumerate(zip(state.queue_lengths, state.ue_dropped, strict=True)):
            key = (i, q, d, off & 3)
            b = cache.get(key)
            if b is None:
                b = cache[key] = _encode_status(_ue_status(s, i, q, d), off)
            parts.append(b)
            off += len(b)
        fraction = state.battery_fraction
        key2 = (-1, battery_level(fraction), f"{100.0 * fraction:.1f}", off & 3)
        b = cache.get(key2)
        if b is None:
            b = cache[key2] = _encode_status(_battery_status(key2[1], key2[2]), off)
        parts.append(b)
        return b"".join(parts)


def _encode_status(status: DiagnosticStatus, off: int) -> bytes:
    level, name, message, hardware_id, values = status
    parts = [bytes((level,))]
    off += 1
    for text in (name, message, hardware_id):
        b, off = _cdr_string(text.encode(), off)
        parts.append(b)
    p = (-off) & 3
    parts.append(b"\x00" * p + _U32(len(values)))
    off += p + 4
    for key, value in values:
        b, off = _cdr_string(key.encode(), off)
        parts.append(b)
        b, off = _cdr_string(value.encode(), off)
        parts.append(b)
    return b"".join(parts)


class _DiagHead(dict[int, bytes]):
    """frame_id "" and the status count of a DiagnosticArray, after its stamp."""

    def __missing__(self, count: int) -> bytes:
        b = _U32(1) + b"\x00" + b"\x00" * 3 + _U32(count)
        self[count] = b
        return b


_DIAG_HEAD = _DiagHead()
