"""The orbit (SPEC.md, "Time and events", steps 5-7, and "The expert", move): sectors, moves,
circular distance, the movement rule with its d = 18 tie, and the distance penalty."""

from __future__ import annotations

import itertools
import math

import pytest

from unvail_model.orbit import (
    HOVER,
    MOVE_CCW,
    MOVE_CW,
    apply_move,
    distance_penalty,
    movement_rule,
    sector_centre_angle,
    sector_distance,
)

SECTORS = range(36)


# -- moves and wrap-around --------------------------------------------------------------------
@pytest.mark.parametrize(("sector", "move", "after"), [
    (0, MOVE_CW, 35),      # clockwise from 0 wraps to 35
    (35, MOVE_CCW, 0),     # counter-clockwise from 35 wraps to 0
    (0, MOVE_CCW, 1),
    (35, MOVE_CW, 34),
    (11, MOVE_CCW, 12),    # ccw = sector index + 1
    (11, MOVE_CW, 10),     # cw = sector index - 1
    (0, HOVER, 0),
    (35, HOVER, 35),
])
def test_apply_move_adds_one_subtracts_one_or_stays_modulo_36(sector: int, move: int,
                                                              after: int) -> None:
    # GIVEN a sector and a move / WHEN it is applied / THEN the index wraps modulo 36
    assert apply_move(sector, move) == after


def test_move_codes_are_the_papers() -> None:
    # GIVEN the move codes / THEN 0 = ccw, 1 = cw, 2 = hover (SPEC.md, step 3)
    assert (MOVE_CCW, MOVE_CW, HOVER) == (0, 1, 2)


# -- circular distance ------------------------------------------------------------------------
@pytest.mark.parametrize(("a", "b", "d"), [
    (0, 35, 1), (35, 0, 1),        # neighbours across the 0/35 seam
    (0, 0, 0), (17, 17, 0),
    (0, 18, 18), (18, 0, 18),      # half a circle: the largest distance
    (0, 19, 17), (19, 0, 17),      # |a - b| = 19 > 18, so 36 - 19
    (5, 27, 14), (27, 5, 14),      # |22| > 18: 36 - 22
    (11, 27, 16), (1, 34, 3), (35, 1, 2),
])
def test_sector_distance_is_circular(a: int, b: int, d: int) -> None:
    # GIVEN two sectors / WHEN their distance is measured / THEN it is the shorter way round
    assert sector_distance(a, b) == d


def test_sector_distance_is_symmetric_and_at_most_18() -> None:
    # GIVEN every pair of sectors
    for a in SECTORS:
        for b in SECTORS:
            d = sector_distance(a, b)
            # THEN 0 <= d <= 18, symmetric, and |a-b| or 36-|a-b|, whichever is smaller
            assert 0 <= d <= 18
            assert d == sector_distance(b, a)
            assert d == min(abs(a - b), 36 - abs(a - b))


# -- the movement rule ------------------------------------------------------------------------
@pytest.mark.parametrize(("uav", "ue", "move"), [
    (11, 11, HOVER),           # already there
    (0, 35, MOVE_CW),          # across the seam: one step clockwise
    (35, 0, MOVE_CCW),         # across the seam: one step counter-clockwise
    (0, 1, MOVE_CCW),
    (1, 0, MOVE_CW),
    (11, 27, MOVE_CCW),        # 16 steps ccw against 20 cw
    (11, 5, MOVE_CW),          # 6 cw against 30 ccw
    (30, 2, MOVE_CCW),         # 8 ccw through the seam against 28 cw
    (2, 30, MOVE_CW),
])
def test_movement_rule_takes_the_shorter_way(uav: int, ue: int, move: int) -> None:
    # GIVEN a UAV and a UE sector / WHEN the rule chooses / THEN it moves the shorter way
    assert movement_rule(uav, ue) == move


@pytest.mark.parametrize(("uav", "ue", "move"), [
    (0, 18, MOVE_CCW),     # UAV index lower than the UE's: counter-clockwise
    (12, 30, MOVE_CCW),
    (17, 35, MOVE_CCW),
    (18, 0, MOVE_CW),      # UAV index higher than the UE's: clockwise
    (30, 12, MOVE_CW),
    (35, 17, MOVE_CW),
])
def test_movement_rule_tie_at_d_18_goes_by_sector_index(uav: int, ue: int, move: int) -> None:
    # GIVEN a UE exactly half a circle away (both ways 18 sectors)
    assert sector_distance(uav, ue) == 18
    # WHEN the rule chooses / THEN ccw if the UAV's index is lower than the UE's, else cw
    assert movement_rule(uav, ue) == move


def test_following_the_rule_always_closes_the_distance_by_one() -> None:
    # GIVEN every UAV/UE sector pair
    for uav in SECTORS:
        for ue in SECTORS:
            move = movement_rule(uav, ue)
            # WHEN the UAV takes the rule's move
            after = apply_move(uav, move)
            # THEN it hovers only when there, and otherwise gets one sector closer
            if uav == ue:
                assert move == HOVER
            else:
                assert move != HOVER
                assert sector_distance(after, ue) == sector_distance(uav, ue) - 1


def test_movement_rule_with_another_sector_count() -> None:
    # GIVEN 8 sectors (half circle = 4) / THEN the tie rule and the wrap use that count
    assert movement_rule(0, 4, 8) == MOVE_CCW
    assert movement_rule(4, 0, 8) == MOVE_CW
    assert movement_rule(0, 7, 8) == MOVE_CW
    assert sector_distance(0, 7, 8) == 1


# -- the distance penalty ---------------------------------------------------------------------
@pytest.mark.parametrize(("d", "alpha"), [(0, 1.0), (9, 1.5), (18, 2.0), (6, 1.0 + 6 / 18)])
def test_distance_penalty_is_one_plus_d_over_18(d: int, alpha: float) -> None:
    # GIVEN a distance / THEN alpha = 1 + d / d_max with d_max = 18
    assert distance_penalty(d) == pytest.approx(alpha, rel=1e-15)


def test_distance_penalty_runs_from_1_to_2_increasing() -> None:
    # GIVEN every distance 0..18 / THEN alpha rises strictly from exactly 1 to exactly 2
    alphas = [distance_penalty(d) for d in range(19)]
    assert alphas[0] == 1.0
    assert alphas[-1] == 2.0
    assert all(a < b for a, b in itertools.pairwise(alphas))


def test_sector_centre_angle_is_10_s_plus_5_degrees() -> None:
    # GIVEN sector s / THEN its centre lies at 10 s + 5 degrees
    assert math.degrees(sector_centre_angle(0)) == pytest.approx(5.0)
    assert math.degrees(sector_centre_angle(27)) == pytest.approx(275.0)
