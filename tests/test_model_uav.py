"""The UAV (SPEC.md, steps 4-7 and the battery): energy per event, the move with its wrap-around,
the distance measured after the move, the service time, and the battery."""

from __future__ import annotations

import numpy as np
import pytest

from unvail_model import NO_ACTIVE_UE, PAPER, ScenarioConfig, UavModel
from unvail_model.engine import make_uav
from unvail_model.orbit import HOVER, MOVE_CCW, MOVE_CW

SECTORS = (27, 5, 22, 10, 25)


def _uav(scenario: ScenarioConfig = PAPER, *, sector: int | None = None) -> UavModel:
    uav = UavModel(scenario=scenario, ue_sectors=scenario.ue_sectors,
                   rng=np.random.default_rng(0))
    if sector is not None:
        uav.sector = sector
    return uav


# -- energy -----------------------------------------------------------------------------------
def test_first_event_counts_as_a_switch_and_costs_1_105_when_moving() -> None:
    # GIVEN a fresh UAV (no active UE yet) in sector 11
    uav = _uav()
    battery = uav.battery
    assert uav.active_ue == NO_ACTIVE_UE
    # WHEN it serves UE 3 (sector 10) moving clockwise
    action = uav.act(3, MOVE_CW)
    # THEN the event is a switch: 0.005 + 0.1 + 1.0
    assert action.switched
    assert action.energy == pytest.approx(1.105, abs=1e-12)
    assert uav.battery == pytest.approx(battery - 1.105, abs=1e-9)
    assert uav.active_ue == 3


@pytest.mark.parametrize(("move", "same_ue", "energy"), [
    (HOVER, True, 0.005),       # transmission only
    (MOVE_CCW, True, 0.105),    # + move
    (MOVE_CW, True, 0.105),
    (HOVER, False, 1.005),      # + switch
    (MOVE_CW, False, 1.105),    # + move + switch
])
def test_energy_per_event(move: int, same_ue: bool, energy: float) -> None:
    # GIVEN a UAV whose active UE is 1
    uav = _uav()
    uav.act(1, HOVER)
    before = uav.battery
    # WHEN it acts
    action = uav.act(1 if same_ue else 2, move)
    # THEN the energy is 0.005, plus 0.1 for a move, plus 1.0 for a switch
    assert action.energy == pytest.approx(energy, abs=1e-12)
    assert action.switched is (not same_ue)
    assert before - uav.battery == pytest.approx(energy, abs=1e-9)


def test_energy_constants_come_from_the_scenario() -> None:
    # GIVEN other energy parameters
    sc = PAPER.replace(transmission_energy=0.25, move_energy=0.5, switch_energy=2.0)
    uav = _uav(sc)
    # WHEN the first event moves / THEN 0.25 + 0.5 + 2.0
    assert uav.act(0, MOVE_CCW).energy == 2.75
    # WHEN the next hovers on the same UE / THEN 0.25
    assert uav.act(0, HOVER).energy == 0.25


# -- move and distance ------------------------------------------------------------------------
def test_move_wraps_at_0_and_35() -> None:
    # GIVEN a UAV in sector 0 / WHEN it moves clockwise / THEN it is in sector 35
    uav = _uav(sector=0)
    action = uav.act(0, MOVE_CW)
    assert (action.sector_before, action.sector, uav.sector) == (0, 35, 35)
    # WHEN it moves counter-clockwise from 35 / THEN it is back in 0
    action = uav.act(0, MOVE_CCW)
    assert (action.sector_before, action.sector) == (35, 0)


def test_distance_is_measured_after_the_move() -> None:
    # GIVEN a UAV in sector 0 and UE 0 in sector 27 (distance 9 before the move)
    uav = _uav(sector=0)
    # WHEN it moves clockwise to 35 / THEN the distance is 8 (to sector 27)
    assert uav.act(0, MOVE_CW).distance == 8
    # WHEN it moves ccw back to 0 and beyond, to 1 / THEN 9, then 10
    assert uav.act(0, MOVE_CCW).distance == 9
    assert uav.act(0, MOVE_CCW).distance == 10


def test_transition_does_not_change_the_uav() -> None:
    # GIVEN a UAV / WHEN a transition is asked for / THEN it answers without moving
    uav = _uav(sector=0)
    # (UE 1 is in sector 5: from 35 that is 6 sectors, across the seam)
    assert uav.transition(0, 1, MOVE_CW) == (35, 6)
    assert (uav.sector, uav.active_ue) == (0, NO_ACTIVE_UE)


def test_invalid_choices_are_refused() -> None:
    # GIVEN a UAV / WHEN a policy chooses a UE or move that does not exist / THEN ValueError
    uav = _uav()
    with pytest.raises(ValueError, match="UE 5"):
        uav.act(5, HOVER)
    with pytest.raises(ValueError, match="UE -1"):
        uav.act(-1, HOVER)
    with pytest.raises(ValueError, match="move 3"):
        uav.act(0, 3)
    with pytest.raises(ValueError, match="move -1"):
        uav.act(0, -1)
    # AND nothing was charged
    assert uav.active_ue == NO_ACTIVE_UE


# -- service time -----------------------------------------------------------------------------
@pytest.mark.parametrize(("demand", "d", "service"), [
    (0.5, 0, 0.5), (0.5, 18, 1.0), (0.3, 9, 0.45), (1.0, 6, 1.0 + 6 / 18)])
def test_service_time_is_demand_times_the_distance_penalty(demand: float, d: int,
                                                           service: float) -> None:
    # GIVEN a service demand and a distance / THEN s * (1 + d / 18)
    assert _uav().service_time(demand, d) == pytest.approx(service, rel=1e-15)


# -- battery ----------------------------------------------------------------------------------
def test_battery_starts_uniform_in_40000_50000() -> None:
    # GIVEN the UAVs of 200 runs of the paper scenario
    batteries = [make_uav(PAPER, run, SECTORS).battery for run in range(200)]
    # THEN each starts in [40 000, 50 000], drawn from the run's seed (not a constant)
    assert all(40_000.0 <= b <= 50_000.0 for b in batteries)
    assert len(set(batteries)) == 200
    assert min(batteries) < 42_000 and max(batteries) > 48_000
    # AND the same run gives the same battery
    assert make_uav(PAPER, 7, SECTORS).battery == batteries[7]


def test_battery_stops_at_zero() -> None:
    # GIVEN a UAV with a battery of 1.5
    uav = _uav(PAPER.replace(battery_min=1.5, battery_max=1.5))
    assert uav.battery == 1.5 and not uav.depleted
    # WHEN the first event costs 1.105 / THEN 0.395 is left
    uav.act(0, MOVE_CCW)
    assert uav.battery == pytest.approx(0.395, abs=1e-12) and not uav.depleted
    # WHEN the next costs 1.105 again / THEN the battery is 0, not negative, and depleted
    uav.act(1, MOVE_CCW)
    assert uav.battery == 0.0
    assert uav.depleted
