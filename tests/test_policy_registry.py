"""The policy registry and the baselines."""

from __future__ import annotations

from pathlib import Path

import pytest

from unvail_model import PAPER, ExpertPolicy, run_direct
from unvail_model.policy import Observation, Policy
from unvail_policy import (
    POLICY_NAMES,
    CheckpointError,
    MaxQueuePolicy,
    PolicyError,
    RoundRobinPolicy,
    make_policy,
)

SECTORS = PAPER.ue_sectors


def test_names_build_policies() -> None:
    assert POLICY_NAMES == ("expert", "bc", "rl", "max_queue", "round_robin", "max_weight",
                            "nearest", "proportional_fair", "human")
    assert isinstance(make_policy("expert"), ExpertPolicy)
    assert isinstance(make_policy("max_queue"), MaxQueuePolicy)
    assert isinstance(make_policy("round_robin", model_path="ignored"), RoundRobinPolicy)
    for name in ("expert", "max_queue", "round_robin", "max_weight", "nearest",
                 "proportional_fair"):
        p = make_policy(name)
        assert isinstance(p, Policy) and p.name == name


def test_unknown_name_lists_the_choices() -> None:
    with pytest.raises(PolicyError, match="unknown policy 'greedy'; choose one of expert, bc, "
                                          "rl, max_queue, round_robin"):
        make_policy("greedy")


def test_bc_needs_a_model_path(tmp_path: Path) -> None:
    with pytest.raises(PolicyError, match="policy 'bc' needs model_path"):
        make_policy("bc")
    with pytest.raises(PolicyError, match="needs model_path"):
        make_policy("bc", model_path="")
    with pytest.raises(CheckpointError, match="does not exist"):
        make_policy("bc", model_path=tmp_path / "missing")


def test_max_queue_serves_the_longest_queue() -> None:
    p = MaxQueuePolicy()
    p.reset(PAPER, SECTORS)
    assert p.decide(Observation((3, 9, 9, 1, 0), SECTORS, 11, 2, 5)) == (1, 1)
    assert p.decide(Observation((3, 9, 9, 1, 0), SECTORS, 5, 2, 5)) == (1, 2)


def test_round_robin_cycles_over_non_empty_queues() -> None:
    p = RoundRobinPolicy()
    p.reset(PAPER, SECTORS)
    assert p.decide(Observation((1, 1, 1, 1, 1), SECTORS, 11, -1, 0))[0] == 0
    assert p.decide(Observation((1, 1, 1, 1, 1), SECTORS, 11, 0, 1))[0] == 1
    assert p.decide(Observation((1, 0, 0, 1, 1), SECTORS, 11, 0, 1))[0] == 3
    assert p.decide(Observation((0, 0, 0, 0, 0), SECTORS, 11, 4, 1))[0] == 0


@pytest.mark.parametrize("name", ["max_queue", "round_robin"])
def test_baselines_run_in_the_engine(name: str) -> None:
    result = run_direct(PAPER.replace(events_per_frame=100), make_policy(name), 0, 2)
    assert result.events == 200 and result.end_reason == "completed"
