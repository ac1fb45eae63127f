"""The expert (SPEC.md, "The expert"): every rule, in order, and ties in argmax.

Paper values: Q = 200, overflow margin 40 (overflow when Q - q_i < 40, i.e. q_i > 160),
service threshold 75. ``p`` is the active UE.
"""

from __future__ import annotations

import numpy as np
import pytest

from unvail_model import NO_ACTIVE_UE, PAPER, ExpertPolicy, Observation, expert_ue
from unvail_model.expert import argmax_lowest, expert_ue_batch
from unvail_model.orbit import HOVER, MOVE_CCW, MOVE_CW, movement_rule, movement_rule_batch


def spec_expert(q: list[int], p: int, limit: int = 200, margin: int = 40,
                threshold: int = 75) -> int:
    """SPEC.md's rule, transcribed line by line, as an oracle."""
    best = max(range(len(q)), key=lambda i: (q[i], -i))   # ties: lowest id
    if p == NO_ACTIVE_UE:
        return best
    k = best if any(limit - qi < margin for qi in q) else p
    if q[k] < threshold:
        k = best
    if all(qi < threshold for qi in q):
        k = p
    if q[k] == 0:
        k = best
    return k


# -- argmax -----------------------------------------------------------------------------------
@pytest.mark.parametrize(("values", "index"), [
    ((5, 5, 5), 0), ((1, 7, 7), 1), ((0, 0, 3, 3, 3), 2), ((9,), 0), ((2, 1, 2), 0),
    ((0, 0, 0, 0, 0), 0)])
def test_argmax_ties_go_to_the_lowest_id(values: tuple[int, ...], index: int) -> None:
    # GIVEN queue lengths with a tied maximum / THEN the lowest id wins
    assert argmax_lowest(values) == index
    assert argmax_lowest(list(values)) == index
    assert argmax_lowest(np.array(values)) == index   # a sequence without .index


# -- the rules, in order ----------------------------------------------------------------------
@pytest.mark.parametrize(("q", "p", "k", "why"), [
    # first event of a run: argmax
    ((10, 50, 50), NO_ACTIVE_UE, 1, "first event: argmax, tie to the lowest id"),
    ((0, 0, 0), NO_ACTIVE_UE, 0, "first event, all empty: UE 0"),
    ((100, 10, 10), NO_ACTIVE_UE, 0, "first event: argmax"),
    # rule 1: overflow margin
    ((100, 161, 80), 0, 1, "rule 1: Q - 161 = 39 < 40: argmax"),
    ((100, 160, 80), 0, 0, "rule 1: Q - 160 = 40 is not < 40: stay with p"),
    ((200, 200, 80), 2, 0, "rule 1: two full queues: argmax, lowest id"),
    ((180, 170, 190), 1, 2, "rule 1: p is close to overflow too, but argmax wins"),
    # rule 2: q_k < 75
    ((74, 150, 80), 0, 1, "rule 2: q_p = 74 < 75: argmax"),
    ((75, 150, 80), 0, 0, "rule 2: q_p = 75 is not < 75: stay"),
    ((50, 120, 120), 0, 1, "rule 2: argmax with a tie: lowest id"),
    # rule 3: every q_i < 75: stay with p (overrides rule 2)
    ((10, 74, 30), 0, 0, "rule 3: all < 75: stay with p although rule 2 chose argmax"),
    ((10, 75, 30), 0, 1, "rule 3 does not apply (75 is not < 75): rule 2's argmax"),
    ((3, 1, 2), 1, 1, "rule 3: stay with the smallest queue"),
    # rule 4: q_k == 0: argmax (overrides rule 3)
    ((0, 74, 30), 0, 1, "rule 4: rule 3 kept p, whose queue is empty: argmax"),
    ((0, 0, 0), 2, 0, "rule 4: all empty: argmax = UE 0, served from an empty queue"),
    ((0, 5, 5), 0, 1, "rule 4: argmax with a tie: lowest id"),
    ((1, 74, 30), 0, 0, "rule 4 does not apply: one packet is enough to stay"),
])
def test_expert_rules(q: tuple[int, ...], p: int, k: int, why: str) -> None:
    # GIVEN queue lengths and the active UE / WHEN the expert decides / THEN the rule's choice
    assert expert_ue(q, p) == k, why
    assert expert_ue(list(q), p) == k, why
    assert expert_ue(np.array(q), p) == k, why
    assert spec_expert(list(q), p) == k, "the oracle disagrees with the table: " + why


def test_expert_parameters_are_used() -> None:
    # GIVEN Q = 10, margin 2, threshold 4
    # WHEN q_1 = 9 (10 - 9 = 1 < 2) / THEN overflow: argmax
    assert expert_ue((5, 9), 0, queue_limit=10, overflow_margin=2, service_threshold=4) == 1
    # WHEN q_1 = 8 (10 - 8 = 2, not < 2) / THEN stay
    assert expert_ue((5, 8), 0, queue_limit=10, overflow_margin=2, service_threshold=4) == 0
    # WHEN q_p = 3 < 4 / THEN argmax
    assert expert_ue((3, 5), 0, queue_limit=10, overflow_margin=2, service_threshold=4) == 1


def test_expert_agrees_with_the_spec_on_random_states() -> None:
    # GIVEN 6 000 random states over 2..8 UEs, queue lengths that hit every threshold
    rng = np.random.default_rng(0)
    for _ in range(6_000):
        n = int(rng.integers(2, 9))
        q = [int(x) for x in rng.choice([0, 1, 40, 74, 75, 76, 159, 160, 161, 199, 200], n)]
        if rng.random() < 0.5:
            q = [int(x) for x in rng.integers(0, 201, n)]
        p = int(rng.integers(-1, n))
        # WHEN the expert decides / THEN it agrees with the rule as SPEC.md writes it
        assert expert_ue(q, p) == spec_expert(q, p), (q, p)


# -- the policy object ------------------------------------------------------------------------
def test_expert_policy_moves_toward_the_chosen_ue() -> None:
    # GIVEN the expert reset for the paper scenario
    policy = ExpertPolicy()
    policy.reset(PAPER, PAPER.ue_sectors)
    sectors = PAPER.ue_sectors   # (27, 5, 22, 10, 25)
    # WHEN UE 2 (sector 22) has the longest queue at the first event, UAV in sector 11
    k, m = policy.decide(Observation((1, 2, 9, 3, 4), sectors, 11, NO_ACTIVE_UE, 0))
    # THEN it picks UE 2 and moves ccw (11 steps ccw against 25 cw)
    assert (k, m) == (2, MOVE_CCW)
    # WHEN it stays with UE 1 (sector 5) from sector 11 / THEN it moves cw
    assert policy.decide(Observation((100, 150, 80, 90, 90), sectors, 11, 1, 5)) == (1, MOVE_CW)
    # WHEN the UAV is above UE 1 already / THEN it hovers
    assert policy.decide(Observation((100, 150, 80, 90, 90), sectors, 5, 1, 6)) == (1, HOVER)


def test_expert_policy_uses_the_scenario_after_reset() -> None:
    # GIVEN a scenario with Q = 10, margin 2, threshold 4 and 8 sectors
    sc = PAPER.replace(ue_count=2, arrival_rates=(1.0, 1.0), ue_sectors=(0, 4), sector_count=8,
                       uav_start_sector=0, queue_limit=10, overflow_margin=2,
                       service_threshold=4)
    policy = ExpertPolicy()
    policy.reset(sc, sc.ue_sectors)
    # WHEN UE 1 nears overflow / THEN UE 1, at the tie distance 4 of 8 sectors: ccw (0 < 4)
    k, m = policy.decide(Observation((5, 9), sc.ue_sectors, 0, 0, 3))
    assert (k, m) == (1, movement_rule(0, 4, 8)) == (1, MOVE_CCW)


def test_vectorised_expert_equals_the_rule() -> None:
    # GIVEN random states dense in ties and near the thresholds (75, 160, empty queues)
    rng = np.random.default_rng(7)
    n = 20_000
    q = rng.integers(0, 201, (n, 5))
    q[::3, 1] = q[::3, 2]                                   # ties
    q[1::5] = rng.integers(70, 80, (len(q[1::5]), 5))       # around the threshold 75
    q[2::7] = rng.integers(155, 166, (len(q[2::7]), 5))     # around 200 - 40
    q[3::11, 0] = 0
    active = rng.integers(-1, 5, n)
    # WHEN labelled in one call, THEN every label is expert_ue's
    got = expert_ue_batch(q, active, queue_limit=200, overflow_margin=40, service_threshold=75)
    want = [expert_ue(list(row), int(a)) for row, a in zip(q.tolist(), active, strict=True)]
    assert got.dtype == np.int8 and got.tolist() == want
    # AND other thresholds are honoured
    got = expert_ue_batch(q, active, queue_limit=200, overflow_margin=10, service_threshold=30)
    want = [expert_ue(list(row), int(a), 200, 10, 30)
            for row, a in zip(q.tolist(), active, strict=True)]
    assert got.tolist() == want
    # AND an empty batch gives an empty answer
    assert expert_ue_batch(q[:0], active[:0], queue_limit=200, overflow_margin=40,
                           service_threshold=75).shape == (0,)


def test_vectorised_movement_rule_equals_the_rule() -> None:
    # every (UAV sector, UE sector) pair of 36 and of 8 sectors, in one call each
    for sectors in (36, 8):
        uav, ue = np.meshgrid(np.arange(sectors), np.arange(sectors))
        got = movement_rule_batch(uav.ravel(), ue.ravel(), sectors)
        want = [movement_rule(int(a), int(b), sectors)
                for a, b in zip(uav.ravel(), ue.ravel(), strict=True)]
        assert got.tolist() == want
