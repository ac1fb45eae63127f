"""Checkpoints: exact round trip, and clear errors for missing, corrupt or unfit ones."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from unvail_model import PAPER
from unvail_model.samples import Samples, expert_samples
from unvail_policy import CheckpointError
from unvail_policy.bc_policy import BcPolicy
from unvail_policy.checkpoint import TrainedModel, load_checkpoint, save_checkpoint
from unvail_policy.train import TrainConfig, train


@pytest.fixture(scope="module")
def states() -> Samples:
    return expert_samples(PAPER, [5], 1)


@pytest.fixture(scope="module")
def model() -> TrainedModel:
    small = expert_samples(PAPER, [0], 1)
    return train(small, config=TrainConfig(features="full", epochs=1), progress=False).model


@pytest.fixture()
def saved(tmp_path: Path, model: TrainedModel) -> Path:
    return save_checkpoint(tmp_path / "ckpt", model)


def test_round_trip_is_exact(saved: Path, model: TrainedModel, states: Samples) -> None:
    back = load_checkpoint(saved, scenario=PAPER, features="full")
    sa, sb = model.network.state_dict(), back.network.state_dict()
    assert sa.keys() == sb.keys()
    for key in sa:
        assert torch.equal(sa[key], sb[key]), key
    assert back.features == model.features
    assert (back.queue_limit, back.sector_count) == (200, 36)
    assert back.provenance == json.loads(json.dumps(model.provenance))
    ue_a, move_a = BcPolicy(model).decide_batch(states)
    ue_b, move_b = BcPolicy(back).decide_batch(states)
    assert np.array_equal(ue_a, ue_b) and np.array_equal(move_a, move_b)
    assert load_checkpoint(saved / "config.json").features == model.features
    assert sorted(p.name for p in saved.iterdir()) == ["config.json", "weights.pt"]


def test_config_json_describes_the_model(saved: Path) -> None:
    cfg = json.loads((saved / "config.json").read_text())
    assert cfg["network"]["hidden"] == [40, 80, 160, 80]
    assert cfg["features"]["name"] == "full" and cfg["features"]["dim"] == 1005
    assert cfg["features"]["layout"][1000] == "active_ue[0]"
    assert set(cfg["normalisation"]) == {"queue_lengths", "active_ue"}
    assert cfg["normalisation"]["queue_lengths"]["code"] == "thermometer"
    assert cfg["normalisation"]["queue_lengths"]["levels"] == [1, 200]
    assert (cfg["ue_count"], cfg["queue_limit"], cfg["sector_count"]) == (5, 200, 36)
    assert cfg["format_version"] == 2
    assert cfg["provenance"]["config"]["epochs"] == 1


def test_missing_checkpoint(tmp_path: Path) -> None:
    with pytest.raises(CheckpointError, match=r"nothing.*does not exist"):
        load_checkpoint(tmp_path / "nothing")
    (tmp_path / "empty").mkdir()
    with pytest.raises(CheckpointError, match=r"has no config.json"):
        load_checkpoint(tmp_path / "empty")


def test_missing_weights(saved: Path) -> None:
    (saved / "weights.pt").unlink()
    with pytest.raises(CheckpointError, match=r"weights.pt are missing"):
        load_checkpoint(saved)


def test_corrupt_config(saved: Path) -> None:
    text = (saved / "config.json").read_text()
    (saved / "config.json").write_text(text[: len(text) // 2])
    with pytest.raises(CheckpointError, match=r"config.json is not valid JSON"):
        load_checkpoint(saved)


def test_corrupt_weights(saved: Path) -> None:
    raw = bytearray((saved / "weights.pt").read_bytes())
    raw[len(raw) // 2] ^= 0xFF
    (saved / "weights.pt").write_bytes(bytes(raw))
    with pytest.raises(CheckpointError, match=r"do not match .*corrupt"):
        load_checkpoint(saved)
    cfg = json.loads((saved / "config.json").read_text())
    del cfg["weights_sha256"]                   # no hash: torch.load must still refuse
    (saved / "config.json").write_text(json.dumps(cfg))
    (saved / "weights.pt").write_bytes(b"garbage")
    with pytest.raises(CheckpointError, match=r"cannot be read as a state dict"):
        load_checkpoint(saved)


def test_ue_count_mismatch(saved: Path) -> None:
    six = PAPER.replace(ue_count=6, arrival_rates=(3, 5, 10, 8, 7, 4),
                        ue_sectors=(27, 5, 22, 10, 25, 1))
    with pytest.raises(CheckpointError, match=r"does not fit scenario.*ue_count: checkpoint 5, "
                                              r"scenario 6"):
        load_checkpoint(saved, scenario=six)
    policy = BcPolicy.from_checkpoint(saved)
    with pytest.raises(CheckpointError, match=r"ue_count: checkpoint 5, scenario 6"):
        policy.reset(six, six.ue_sectors)


def test_scale_and_feature_mismatch(saved: Path) -> None:
    with pytest.raises(CheckpointError, match=r"queue_limit: checkpoint 200, scenario 100"):
        load_checkpoint(saved, scenario=PAPER.replace(queue_limit=100, overflow_margin=20,
                                                      service_threshold=40))
    with pytest.raises(CheckpointError, match=r"trained on features 'full', not 'paper'"):
        load_checkpoint(saved, features="paper")
    cfg = json.loads((saved / "config.json").read_text())
    cfg["features"]["name"] = "fancy"
    (saved / "config.json").write_text(json.dumps(cfg))
    with pytest.raises(CheckpointError, match=r"feature set 'fancy'"):
        load_checkpoint(saved)


def test_other_feature_encoding(saved: Path) -> None:
    cfg = json.loads((saved / "config.json").read_text())
    cfg["normalisation"]["queue_lengths"]["levels"] = [0, 200]    # e.g. another version
    (saved / "config.json").write_text(json.dumps(cfg))
    with pytest.raises(CheckpointError, match="feature normalisation"):
        load_checkpoint(saved)


def test_checkpoint_of_the_earlier_full_features(saved: Path) -> None:
    """A format-1 ``full`` checkpoint (10 inputs: centred queue lengths and the one-hot)."""
    cfg = json.loads((saved / "config.json").read_text())
    cfg["format_version"] = 1
    cfg["features"]["layout"] = ([f"queue_length[{i}]" for i in range(5)]
                                 + [f"active_ue[{i}]" for i in range(5)])
    cfg["features"]["dim"] = 10
    (saved / "config.json").write_text(json.dumps(cfg))
    with pytest.raises(CheckpointError, match=r"'full' inputs \(10 columns\) are not this "
                                              r"version's \(1005 columns.*retrain"):
        load_checkpoint(saved)


def test_weights_of_another_network(saved: Path) -> None:
    cfg = json.loads((saved / "config.json").read_text())
    cfg["network"]["hidden"] = [40, 80]
    (saved / "config.json").write_text(json.dumps(cfg))
    with pytest.raises(CheckpointError, match=r"do not fit the network"):
        load_checkpoint(saved)
