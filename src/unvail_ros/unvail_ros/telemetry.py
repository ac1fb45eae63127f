"""Telemetry messages (positions, battery), built the same way by the nodes and the direct engine
so that both write identical bags."""

from __future__ import annotations

import math

from unvail_model.clock import ros_time_ns
from unvail_model.config import ScenarioConfig
from unvail_model.orbit import orbit_position, sector_centre_angle

from .codec import encode_battery_state, encode_point_stamped, encode_pose_stamped
from .topics import CELL_FRAME

__all__ = ["uav_pose", "uav_battery", "ue_pose", "is_telemetry_event"]


def is_telemetry_event(event: int, period: int) -> bool:
    return period > 0 and event % period == 0


def uav_pose(scenario: ScenarioConfig, run: int, t: float, sector: int, *, span: int) -> bytes:
    """``/uav/pose``: above the centre of ``sector`` on the orbit, heading counter-clockwise.
    ``span`` (here and below): ``unvail_model.clock.run_span(scenario)``."""
    x, y, z = orbit_position(sector, scenario.orbit_radius, scenario.orbit_altitude,
                             scenario.sector_count)
    yaw = sector_centre_angle(sector, scenario.sector_count) + math.pi / 2
    return encode_pose_stamped(ros_time_ns(run, t, span), CELL_FRAME, x, y, z, yaw)


def uav_battery(run: int, t: float, battery: float, initial: float, *, span: int) -> bytes:
    """``/uav/battery``: ``percentage`` = remaining / initial energy."""
    return encode_battery_state(ros_time_ns(run, t, span), CELL_FRAME,
                                max(0.0, battery / initial) if initial > 0 else 0.0)


def ue_pose(run: int, t: float, x: float, y: float, *, span: int) -> bytes:
    """``/ue_<i>/pose``: the UE's position on the ground."""
    return encode_point_stamped(ros_time_ns(run, t, span), CELL_FRAME, x, y, 0.0)
