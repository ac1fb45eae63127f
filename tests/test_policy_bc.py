"""BcPolicy: its decisions equal the torch network's argmax; it runs in the engine."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from unvail_model import PAPER, run_direct
from unvail_model.orbit import movement_rule
from unvail_model.policy import Observation, Policy
from unvail_model.samples import SampleRecorder, Samples, expert_samples
from unvail_policy import make_policy
from unvail_policy.bc_policy import BcPolicy, movement_rule_batch
from unvail_policy.checkpoint import TrainedModel, save_checkpoint
from unvail_policy.train import TrainConfig, train


@pytest.fixture(scope="module", params=["full", "paper"])
def model(request: pytest.FixtureRequest) -> TrainedModel:
    small = expert_samples(PAPER, [0], 1)
    return train(small, config=TrainConfig(features=request.param, epochs=1),
                 progress=False).model


@pytest.fixture(scope="module")
def states() -> Samples:
    return expert_samples(PAPER, [7], 2)


def _obs(s: Samples, i: int) -> Observation:
    return Observation(tuple(int(v) for v in s.queue_lengths[i]), PAPER.ue_sectors,
                       int(s.uav_sector_before[i]), int(s.active_ue[i]), int(s.event[i]))


def test_decisions_equal_the_torch_argmax(model: TrainedModel, states: Samples) -> None:
    # GIVEN the torch network's decisions on 2000 recorded states, computed offline
    x = torch.from_numpy(model.featurizer().samples(states))
    with torch.no_grad():
        expected = model.network(x).argmax(1).numpy()
    # WHEN the policy decides on the same states, one by one and in a batch
    policy = BcPolicy(model)
    policy.reset(PAPER, PAPER.ue_sectors)
    one_by_one = [policy.decide(_obs(states, i)) for i in range(len(states))]
    ue_batch, move_batch = policy.decide_batch(states)
    # THEN the UEs agree, and each move is the movement rule toward the chosen UE
    assert [k for k, _ in one_by_one] == expected.tolist()
    assert ue_batch.tolist() == expected.tolist()
    assert [m for _, m in one_by_one] == move_batch.tolist()
    for i in range(0, len(states), 50):
        k, m = one_by_one[i]
        assert m == movement_rule(int(states.uav_sector_before[i]), PAPER.ue_sectors[k], 36)
    with torch.no_grad():
        z = model.network(x[:20]).numpy()
    assert np.allclose(policy.logits_batch(x[:20].numpy()), z, atol=1e-5)


def test_movement_rule_batch_equals_movement_rule() -> None:
    uav, ue = np.meshgrid(np.arange(36), np.arange(36))
    got = movement_rule_batch(uav.ravel(), ue.ravel(), 36)
    want = [movement_rule(int(a), int(b), 36)
            for a, b in zip(uav.ravel(), ue.ravel(), strict=True)]
    assert got.tolist() == want


def test_bc_policy_runs_closed_loop(tmp_path: Path, model: TrainedModel) -> None:
    path = save_checkpoint(tmp_path / "m", model)
    policy = make_policy("bc", model_path=path)
    assert isinstance(policy, Policy) and policy.name == "bc"
    scenario = PAPER.replace(events_per_frame=200)
    recorder = SampleRecorder(scenario)
    result = run_direct(scenario, policy, 3, 2, sink=recorder)
    assert result.events == 400
    # the decisions the engine recorded are the network's on the recorded states
    s = recorder.samples()
    ue, move = BcPolicy(model).decide_batch(s)
    assert np.array_equal(ue, s.ue) and np.array_equal(move, s.move)
