"""The UAV's circular orbit: sectors, moves, circular sector distance and the distance penalty.

Sector ``s`` covers angles ``[10*s, 10*s + 10)`` degrees counter-clockwise from the x axis (for
36 sectors). Moves: ``MOVE_CCW`` (0) adds one to the sector index, ``MOVE_CW`` (1) subtracts one,
``HOVER`` (2) stays.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = [
    "MOVE_CCW",
    "MOVE_CW",
    "HOVER",
    "MOVE_NAMES",
    "MOVE_STEP",
    "apply_move",
    "sector_distance",
    "distance_penalty",
    "movement_rule_batch",
    "movement_rule",
    "sector_centre_angle",
    "orbit_position",
]

MOVE_CCW = 0
MOVE_CW = 1
HOVER = 2
MOVE_NAMES = ("ccw", "cw", "hover")
MOVE_STEP = (1, -1, 0)


def apply_move(sector: int, move: int, sector_count: int = 36) -> int:
    """Return the UAV's sector after ``move``, wrapping around at 0 / ``sector_count - 1``."""
    return (sector + MOVE_STEP[move]) % sector_count


def sector_distance(a: int, b: int, sector_count: int = 36) -> int:
    """Circular distance between two sectors: ``0 <= d <= sector_count // 2``."""
    d = abs(a - b)
    return sector_count - d if d > sector_count // 2 else d


def distance_penalty(d: int, sector_count: int = 36) -> float:
    """The paper's ``alpha = d / d_max + 1`` in ``[1, 2]``, with ``d_max = sector_count // 2``."""
    return 1.0 + d / (sector_count // 2)


def movement_rule(uav_sector: int, ue_sector: int, sector_count: int = 36) -> int:
    """The shorter way round toward ``ue_sector``; hover when already there.

    On a tie (the UE is exactly half a circle away) move counter-clockwise if the UAV's sector
    index is lower than the UE's, else clockwise (the authors' simulator does so).
    """
    if uav_sector == ue_sector:
        return HOVER
    ccw_steps = (ue_sector - uav_sector) % sector_count
    cw_steps = sector_count - ccw_steps
    if ccw_steps < cw_steps:
        return MOVE_CCW
    if cw_steps < ccw_steps:
        return MOVE_CW
    return MOVE_CCW if uav_sector < ue_sector else MOVE_CW


def movement_rule_batch(uav_sector: np.ndarray, ue_sector: np.ndarray,
                        sector_count: int) -> np.ndarray:
    """``movement_rule`` for arrays (int8 moves)."""
    uav = uav_sector.astype(np.int16)
    ue = ue_sector.astype(np.int16)
    ccw = (ue - uav) % sector_count
    cw = sector_count - ccw
    tie = np.where(uav < ue, MOVE_CCW, MOVE_CW)
    move = np.where(ccw < cw, MOVE_CCW, np.where(cw < ccw, MOVE_CW, tie))
    return np.where(uav == ue, HOVER, move).astype(np.int8)


def sector_centre_angle(sector: int, sector_count: int = 36) -> float:
    """Angle of the sector's centre in radians, counter-clockwise from the x axis."""
    width = 2.0 * math.pi / sector_count
    return (sector + 0.5) * width


def orbit_position(sector: int, radius: float, altitude: float,
                   sector_count: int = 36) -> tuple[float, float, float]:
    """Position (x, y, z) in metres of the UAV above the centre of ``sector`` on its orbit."""
    a = sector_centre_angle(sector, sector_count)
    return radius * math.cos(a), radius * math.sin(a), altitude
