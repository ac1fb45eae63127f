"""`unvail record`: the paper's training and test sets as bags and data sets, in one command."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from unvail.cli import main
from unvail_model.samples import load_samples

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture
def small_config(tmp_path: Path) -> Path:
    cfg = tmp_path / "small.yaml"
    cfg.write_text((REPO / "config/paper.yaml").read_text().replace(
        "events_per_frame: 1000", "events_per_frame: 100"))
    return cfg


@pytest.mark.parametrize("engine", ["direct", pytest.param("graph", marks=pytest.mark.ros)])
def test_record_writes_train_and_test_sets(tmp_path: Path, small_config: Path, engine: str,
                                           ros_domain_id: int,
                                           capfd: pytest.CaptureFixture[str]) -> None:
    # capfd, not capsys: rclpy's EventsExecutor needs a real stderr (faulthandler)
    out = tmp_path / "data"
    # WHEN the paper's sets are recorded at a small size
    code = main(["record", "--config", str(small_config), "--out", str(out), "--engine", engine,
                 "--runs", "2", "--frames", "2", "--test-runs", "1", "--seed", "3", "--quiet"])
    assert code == 0
    # THEN the training set holds runs 0-1 and the test set run 2, each from its own bag
    train, test = load_samples(out / "train.npz"), load_samples(out / "test.npz")
    assert train.runs == (0, 1) and len(train) == 400
    assert test.runs == (2,) and len(test) == 200
    assert train.provenance["seeds"] == test.provenance["seeds"] == [3]
    assert train.provenance["sources"][0]["engine"] == engine
    assert (out / "train_bag/metadata.yaml").is_file() and (out / "test_bag").is_dir()
    report = json.loads((out / "record.json").read_text())
    assert report["engine"] == engine and report["sets"]["train"]["events"] == 400
    assert report["sets"]["test"]["runs"] == [2]
    assert report["sets"]["train"]["record_seconds"] > 0
    printed = capfd.readouterr().out
    assert "train: runs 0..1, 400 events" in printed and "test: runs 2..2" in printed


def test_record_refuses_earlier_outputs_unless_force(tmp_path: Path, small_config: Path,
                                                     capsys: pytest.CaptureFixture[str]
                                                     ) -> None:
    out = tmp_path / "data"
    args = ["record", "--config", str(small_config), "--out", str(out), "--engine", "direct",
            "--runs", "1", "--frames", "1", "--test-runs", "1", "--quiet"]
    assert main(args) == 0
    first = (out / "train.npz").read_bytes()
    assert main(args) == 2
    assert "train_bag exists; pass --force" in capsys.readouterr().err
    assert main([*args, "--force"]) == 0
    assert (out / "train.npz").read_bytes() == first  # same seed, same data set
    # --force never deletes a folder that is not a bag
    (out / "train_bag" / "notes.txt").write_text("mine")
    assert main([*args, "--force"]) == 2
    assert "not removing it" in capsys.readouterr().err
    assert (out / "train_bag" / "notes.txt").read_text() == "mine"
