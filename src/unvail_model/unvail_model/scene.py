"""What the live scene shows, as plain shapes: a pure function of the scenario and one event's
state, free of ROS (``unvail_ros.scene`` turns the shapes into a ``visualization_msgs``
``MarkerArray`` and the levels into a ``diagnostic_msgs`` ``DiagnosticArray``).

The frame is ``cell``: origin at the damaged BS, x east, y north, z up, metres. Static shapes
(the cell, the orbit ring and its sector ticks, the BS) depend on the scenario only; dynamic
ones (each UE's queue column and label, the threshold marks, the UAV, the link to the UE it
serves, the summary text) on the event. Every shape has a fixed ``(ns, id)``, so a viewer
replaces it in place.

A UE's column rises ``COLUMN_HEIGHT * cell_radius`` metres for a full queue (``queue_limit``).
Two square marks around it show the expert's thresholds: ``service_threshold`` (75: below it,
the expert leaves the UE for a fuller one) and ``queue_limit - overflow_margin`` (160: above
it, the UE is near overflow and the expert serves the fullest UE at once).
"""

from __future__ import annotations

import math
from typing import NamedTuple

from .config import ScenarioConfig
from .orbit import orbit_position

__all__ = [
    "Shape", "SceneState", "static_shapes", "dynamic_shapes", "ue_level", "battery_level",
    "column_height", "near_overflow_level", "OK", "WARN", "ERROR", "STALE",
    "ARROW", "CUBE", "SPHERE", "CYLINDER", "LINE_STRIP", "LINE_LIST", "TEXT_VIEW_FACING",
    "COLUMN_HEIGHT", "COLUMN_WIDTH", "BATTERY_WARN", "column_color", "threshold_marks",
    "label_text", "summary_text", "THRESHOLD_STYLE", "UAV_STYLE", "LINK_STYLE", "LABEL_STYLE",
    "SUMMARY_STYLE",
]

# Shape kinds: the values of visualization_msgs/Marker's type constants.
ARROW, CUBE, SPHERE, CYLINDER, LINE_STRIP, LINE_LIST = 0, 1, 2, 3, 4, 5
TEXT_VIEW_FACING = 9

# Levels: the values of diagnostic_msgs/DiagnosticStatus's level constants.
OK, WARN, ERROR, STALE = 0, 1, 2, 3

#: Height of a full queue's column, and its width, as fractions of the cell radius.
COLUMN_HEIGHT = 0.4
COLUMN_WIDTH = 0.05
#: Battery fraction below which the UAV's battery status is WARN.
BATTERY_WARN = 0.1

Vec = tuple[float, float, float]
Rgba = tuple[float, float, float, float]

_GREEN: Rgba = (0.2, 0.75, 0.3, 0.9)
_AMBER: Rgba = (1.0, 0.7, 0.1, 0.9)
_RED: Rgba = (0.9, 0.15, 0.1, 0.95)
_GREY: Rgba = (0.6, 0.6, 0.6, 1.0)
_WHITE: Rgba = (1.0, 1.0, 1.0, 1.0)
_BLUE: Rgba = (0.2, 0.5, 1.0, 1.0)


class Shape(NamedTuple):
    """One marker: ``kind`` is a Marker type; ``position``/``yaw`` its pose; ``points`` (lines)
    are in the ``cell`` frame relative to the pose; ``text`` for text shapes."""

    ns: str
    id: int
    kind: int
    position: Vec
    scale: Vec
    color: Rgba
    points: tuple[Vec, ...] = ()
    text: str = ""
    yaw: float = 0.0


class SceneState(NamedTuple):
    """The state one scene shows, at the end of an event (after its service).

    ``queue_lengths`` after the event's service; ``positions`` of the UEs (x, y) on the
    ground; ``uav_sector`` after the move; ``served_ue`` the UE granted at the event;
    ``frame_dropped`` the packets dropped so far in the frame (all UEs); ``ue_dropped`` each
    UE's drops since the previous scene (the previous telemetry event); ``battery`` in J and
    ``battery_fraction`` of the run's initial energy.
    """

    run: int
    frame: int
    event: int
    time: float
    queue_lengths: tuple[int, ...]
    positions: tuple[tuple[float, float], ...]
    uav_sector: int
    served_ue: int
    delivered: bool
    frame_dropped: int
    ue_dropped: tuple[int, ...]
    battery: float
    battery_fraction: float


def column_height(scenario: ScenarioConfig, queue_length: float) -> float:
    """Height in metres of a column for ``queue_length`` packets (at least 0.2 m, so a viewer
    never gets a zero scale)."""
    return max(0.2, COLUMN_HEIGHT * scenario.cell_radius * queue_length / scenario.queue_limit)


def near_overflow_level(scenario: ScenarioConfig) -> int:
    """The queue length above which a UE is near overflow: ``queue_limit - overflow_margin``
    (the expert's rule 1 fires above it: ``queue_limit - q < overflow_margin``)."""
    return scenario.queue_limit - scenario.overflow_margin


def ue_level(scenario: ScenarioConfig, queue_length: int, dropped: int) -> int:
    """A UE's status: ERROR when it dropped packets since the last report or its queue is full
    (every arrival is then dropped), WARN near overflow (within ``overflow_margin`` packets of
    ``queue_limit``, the expert's rule), else OK."""
    if dropped > 0 or queue_length >= scenario.queue_limit:
        return ERROR
    if scenario.queue_limit - queue_length < scenario.overflow_margin:
        return WARN
    return OK


def battery_level(fraction: float) -> int:
    """The UAV battery's status: ERROR when empty (the run ends), WARN below ``BATTERY_WARN``."""
    if fraction <= 0.0:
        return ERROR
    return WARN if fraction < BATTERY_WARN else OK


_LEVEL_COLOR = {OK: _GREEN, WARN: _RED, ERROR: (0.6, 0.0, 0.6, 0.95)}


def column_color(scenario: ScenarioConfig, queue_length: int, dropped: int) -> Rgba:
    """A column's colour: green below ``service_threshold``, amber from it, red near overflow
    (WARN), purple when dropping (ERROR)."""
    level = ue_level(scenario, queue_length, dropped)
    if level == OK and queue_length >= scenario.service_threshold:
        return _AMBER
    return _LEVEL_COLOR[level]


def _circle(radius: float, z: float, n: int) -> tuple[Vec, ...]:
    return tuple((radius * math.cos(2 * math.pi * k / n), radius * math.sin(2 * math.pi * k / n),
                  z) for k in range(n + 1))


def static_shapes(scenario: ScenarioConfig) -> tuple[Shape, ...]:
    """The cell (a flat disk of ``cell_radius``), the orbit ring at ``orbit_altitude`` with a
    tick at each sector boundary (``sector_count`` ticks), the damaged BS at the origin and
    its label."""
    r, z, n = scenario.orbit_radius, scenario.orbit_altitude, scenario.sector_count
    cell = 2.0 * scenario.cell_radius
    ticks: list[Vec] = []
    inner, outer = r - 0.04 * r, r + 0.04 * r
    for k in range(n):
        a = 2.0 * math.pi * k / n
        c, s = math.cos(a), math.sin(a)
        ticks += [(inner * c, inner * s, z), (outer * c, outer * s, z)]
    return (
        Shape("cell", 0, CYLINDER, (0.0, 0.0, -0.05), (cell, cell, 0.1), (0.35, 0.3, 0.25, 0.35)),
        Shape("orbit", 0, LINE_STRIP, (0.0, 0.0, 0.0), (0.3, 0.0, 0.0), _GREY,
              _circle(r, z, n)),  # a vertex at each sector boundary
        Shape("orbit", 1, LINE_LIST, (0.0, 0.0, 0.0), (0.4, 0.0, 0.0), _WHITE, tuple(ticks)),
        Shape("bs", 0, CUBE, (0.0, 0.0, 4.0), (4.0, 4.0, 8.0), (0.3, 0.3, 0.3, 1.0)),
        Shape("bs", 1, TEXT_VIEW_FACING, (0.0, 0.0, 11.0), (0.0, 0.0, 3.0), _WHITE,
              text="damaged BS"),
    )


def threshold_marks(scenario: ScenarioConfig) -> tuple[tuple[Vec, ...], tuple[Vec, ...]]:
    """Points (relative to a UE's ground position) of its two threshold marks: a square
    around the column at the height of ``service_threshold`` and one at the height of
    ``queue_limit - overflow_margin``, as LINE_LIST segments."""
    half = 0.75 * COLUMN_WIDTH * scenario.cell_radius

    def square(z: float) -> tuple[Vec, ...]:
        c = [(-half, -half, z), (half, -half, z), (half, half, z), (-half, half, z)]
        return tuple(p for k in range(4) for p in (c[k], c[(k + 1) % 4]))

    return (square(column_height(scenario, scenario.service_threshold)),
            square(column_height(scenario, near_overflow_level(scenario))))


def label_text(ue: int, queue_length: int) -> str:
    return f"UE {ue}: {queue_length}"


def summary_text(state: SceneState) -> str:
    return (f"run {state.run} frame {state.frame} event {state.event} t={state.time:.1f} s | "
            f"dropped this frame: {state.frame_dropped} | "
            f"battery {100.0 * state.battery_fraction:.1f} %")


#: Style of the dynamic shapes that do not change: (scale, colour) by namespace.
THRESHOLD_STYLE = ((0.25, 0.0, 0.0), _AMBER), ((0.25, 0.0, 0.0), _RED)
UAV_STYLE = ((4.0, 4.0, 2.0), _BLUE)
LINK_STYLE = (0.5, 0.0, 0.0), _BLUE, _GREY  # scale, colour if delivered, if the queue was empty
LABEL_STYLE = (0.0, 0.0, 3.0), _WHITE
SUMMARY_STYLE = (0.0, 0.0, 4.0), _WHITE


def dynamic_shapes(scenario: ScenarioConfig, state: SceneState) -> list[Shape]:
    """The shapes of one event, in a fixed order with fixed ``(ns, id)``: each UE's column
    (``queue``, id = UE), its threshold marks (``service_threshold`` and
    ``overflow_threshold``, id = UE), the UAV, the link UAV -> served UE (``link``: its
    second point is the served UE's position on the ground), then the texts (``label`` per
    UE above its column, ``summary``)."""
    width = COLUMN_WIDTH * scenario.cell_radius
    out: list[Shape] = []
    q, pos, drops = state.queue_lengths, state.positions, state.ue_dropped
    for i in range(len(q)):
        h = column_height(scenario, q[i])
        x, y = pos[i]
        out.append(Shape("queue", i, CYLINDER, (x, y, h / 2), (width, width, h),
                         column_color(scenario, q[i], drops[i])))
    marks = threshold_marks(scenario)
    for ns, points, (scale, color) in zip(("service_threshold", "overflow_threshold"), marks,
                                          THRESHOLD_STYLE, strict=True):
        for i, (x, y) in enumerate(pos):
            out.append(Shape(ns, i, LINE_LIST, (x, y, 0.0), scale, color, points))
    uav = orbit_position(state.uav_sector, scenario.orbit_radius, scenario.orbit_altitude,
                         scenario.sector_count)
    out.append(Shape("uav", 0, SPHERE, uav, *UAV_STYLE))
    sx, sy = pos[state.served_ue]
    scale, served, idle = LINK_STYLE
    out.append(Shape("link", 0, LINE_LIST, (0.0, 0.0, 0.0), scale,
                     served if state.delivered else idle, (uav, (sx, sy, 0.0))))
    top = COLUMN_HEIGHT * scenario.cell_radius + 4.0
    for i in range(len(q)):
        x, y = pos[i]
        out.append(Shape("label", i, TEXT_VIEW_FACING, (x, y, top), *LABEL_STYLE,
                         text=label_text(i, q[i])))
    out.append(Shape("summary", 0, TEXT_VIEW_FACING, (0.0, 0.0, scenario.orbit_altitude + 15.0),
                     *SUMMARY_STYLE, text=summary_text(state)))
    return out
