"""``unvail train``: a thin wrapper over train_from_files that prints the accuracy table."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from unvail.cli import main
from unvail_model import PAPER
from unvail_model.samples import expert_samples, save_samples


@pytest.fixture
def data(tmp_path: Path) -> Path:
    sc = PAPER.replace(events_per_frame=200)
    save_samples(tmp_path / "train.npz", expert_samples(sc, range(2), 2))
    save_samples(tmp_path / "test.npz", expert_samples(sc, [2], 2))
    return tmp_path


def test_train_cli_writes_checkpoint_and_prints_table(
        data: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = data / "model"
    args = ["train", str(data / "train.npz"), "--test", str(data / "test.npz"), "--features",
            "paper", "--out", str(out), "--epochs", "2", "--batch-size", "64", "--seed", "3",
            "--quiet"]
    assert main(args) == 0
    text = capsys.readouterr().out
    assert "features paper, 2 epochs" in text
    for name in ("train", "validation", "test"):
        assert name in text
    for f in ("config.json", "weights.pt", "history.csv", "metrics.json"):
        assert (out / f).exists(), f
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["features"]["name"] == "paper"
    assert cfg["provenance"]["config"]["batch_size"] == 64
    assert cfg["provenance"]["config"]["seed"] == 3
    assert len(json.loads((out / "history.json").read_text())) == 2
    # a second run into the same checkpoint folder needs --force
    assert main(args) == 2
    assert "--force" in capsys.readouterr().err
    assert main([*args, "--force"]) == 0


def test_train_cli_missing_dataset_is_a_clear_error(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["train", str(tmp_path / "none.npz"), "--out", str(tmp_path / "m"),
                 "--quiet"]) == 2
    assert "does not exist" in capsys.readouterr().err
