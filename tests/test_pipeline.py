"""The whole job end to end (tiny): bags through the ROS graph -> data set -> a few training
steps -> closed loop in the graph -> report; and the output-folder rules of demo/reproduce."""

from __future__ import annotations

import argparse
import json
import re
from pathlib import Path

import pytest

from unvail.cli import main
from unvail.commands.demo import pipeline_config
from unvail.commands.reproduce import add_arguments
from unvail.pipeline.grid_steps import GridError, GridPlan
from unvail.pipeline.pipeline import (
    DEMO,
    REPRODUCE,
    PipelineConfig,
    PipelineError,
    prepare_out_dir,
)


@pytest.mark.ros
def test_demo_end_to_end_through_the_graph(tmp_path: Path, tiny_config: Path, ros_domain_id: int,
                                           capfd: pytest.CaptureFixture[str]) -> None:
    # GIVEN tiny scenarios (100 events per frame)
    config = tiny_config
    out = tmp_path / "demo"
    # WHEN the demo runs: 2 training runs + 1 test run of 2 frames recorded through the graph
    # (the demo's default is the direct engine, which writes the same bags),
    # 1 epoch, closed loop (1 run of 2 frames per scenario) in the graph
    # and one small DAgger round (1 learner run of 1 frame, direct engine, 1 epoch)
    code = main(["demo", "--config", str(config), "--out", str(out), "--engine", "graph",
                 "--train-runs", "2",
                 "--test-runs", "1", "--frames", "2", "--epochs", "1", "--eval-runs", "1",
                 "--eval-frames", "2", "--dagger", "1", "--dagger-runs", "1",
                 "--dagger-frames", "1", "--dagger-epochs", "1", "--quiet"])
    # THEN it succeeds and prints the headline numbers and where the report is
    assert code == 0
    text = capfd.readouterr().out
    assert "learner 'full'" in text and "EDT exp" in text and "report: " in text
    # AND the bags, data sets, checkpoint, evaluation and report exist
    for rel in ("data/train_bag/metadata.yaml", "data/test_bag/metadata.yaml",
                "data/train.npz", "data/test.npz", "model_full/config.json",
                "model_full/weights.pt", "model_full/history.csv", "eval_full/metrics.json",
                "eval_full/frames_paper.csv", "eval_full/closed_loop_paper.png",
                "eval_full/new_rates.png", "eval_full/training_curves.png",
                "eval_full/confusion.png", "eval_full/report.md", "report.md",
                "pipeline.json"):
        assert (out / rel).exists(), rel
    # AND the data set came from the graph's bags: 2 runs x 2 frames x 100 events
    rec = json.loads((out / "data" / "record.json").read_text())
    assert rec["engine"] == "graph" and rec["sets"]["train"]["samples"] == 400
    # AND metrics.json has the keys a reader needs
    m = json.loads((out / "eval_full" / "metrics.json").read_text())
    assert {"training", "confusion", "scenarios", "history", "settings"} <= set(m)
    assert m["settings"]["engine"] == "graph"
    assert set(m["training"]) == {"train", "validation", "test"}
    assert set(m["scenarios"]) == {"paper", "new_rates_1", "new_rates_2"}
    for s in m["scenarios"].values():
        assert s["paired_frames"] == 2
        assert {"expert", "learner", "agreement", "accuracy", "comparison"} <= set(s)
        assert s["expert"]["completed"] and s["learner"]["completed"]
    # AND the top-level report links figures that exist
    report = (out / "report.md").read_text()
    links = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", report)
    assert links and all((out / link).exists() for link in links)
    p = json.loads((out / "pipeline.json").read_text())
    assert {"record", "train_full", "evaluate_full", "report", "total"} <= set(p["timings"])
    assert "full" in p["headline"]
    assert p["headline"]["full"]["dagger"]["rounds"] == 1


def test_out_dir_rules(tmp_path: Path) -> None:
    # GIVEN no --out: a fresh timestamped folder each time, and 'latest' points at the newest
    a = prepare_out_dir(None, default_root=tmp_path / "runs")
    b = prepare_out_dir(None, default_root=tmp_path / "runs")
    assert a != b and a.parent == b.parent == tmp_path / "runs"
    assert (tmp_path / "runs" / "latest").resolve() == b.resolve()
    # GIVEN --out with earlier outputs and a file of the user's
    out = tmp_path / "mine"
    (out / "model_full").mkdir(parents=True)
    (out / "report.md").write_text("old")
    (out / "notes.txt").write_text("keep me")
    # THEN it is refused without force
    with pytest.raises(PipelineError, match="--force"):
        prepare_out_dir(out, default_root=tmp_path, force=False)
    # AND with force only the pipeline's outputs go
    prepare_out_dir(out, default_root=tmp_path, force=True)
    assert sorted(p.name for p in out.iterdir()) == ["notes.txt"]
    # AND an empty or absent folder is fine
    assert prepare_out_dir(tmp_path / "new", default_root=tmp_path) == tmp_path / "new"


def test_pipeline_configs() -> None:
    assert REPRODUCE.train_runs == 10 and REPRODUCE.frames == 50 and REPRODUCE.epochs == 40
    assert REPRODUCE.features == ("full", "paper") and REPRODUCE.record_engine == "direct"
    # the headline closed loop also in the graph, checked against the direct engine
    assert REPRODUCE.eval_engine == "direct" and REPRODUCE.graph_runs >= 1
    assert REPRODUCE.eval_runs >= 20
    assert DEMO.record_engine == "direct" and DEMO.eval_engine == "graph"
    assert "40 epochs (the paper: 40)" in DEMO.describe()
    with pytest.raises(PipelineError, match="epochs"):
        PipelineConfig(name="x", train_runs=1, test_runs=1, frames=1, epochs=0, eval_runs=1,
                       eval_frames=1)
    with pytest.raises(PipelineError, match="record_engine"):
        DEMO.replace(record_engine="fast")
    # reproduce also trains the learner for every load and sweeps the learners; demo does not
    assert REPRODUCE.grid is not None and DEMO.grid is None
    assert REPRODUCE.grid.sweep_seeds >= 20 and "a sweep of every learner" in REPRODUCE.describe()
    with pytest.raises(GridError, match="sweep_seeds"):
        GridPlan(sweep_seeds=0)
    with pytest.raises(GridError, match="load range"):
        GridPlan(load=(1.5, 0.5))
    # AND the command line maps onto it: --no-grid drops both, the sweep options change it
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    assert pipeline_config(parser.parse_args(["--no-grid"]), REPRODUCE).grid is None
    grid = pipeline_config(parser.parse_args(["--sweep-load", "0.5:1:0.25", "--sweep-seeds",
                                              "30", "--grid-dagger", "2"]), REPRODUCE).grid
    assert grid is not None and grid.sweep_loads == (0.5, 0.75, 1.0)
    assert (grid.sweep_seeds, grid.dagger_rounds, grid.runs) == (30, 2, REPRODUCE.grid.runs)
    with pytest.raises(GridError, match="sweep_seeds"):
        pipeline_config(parser.parse_args(["--sweep-seeds", "0"]), REPRODUCE)


def test_reproduce_both_feature_sets_direct(tmp_path: Path, tiny_config: Path,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    # GIVEN reproduce's pipeline, shrunk, in the direct engine (the same bags and metrics)
    config = tiny_config
    out = tmp_path / "rep"
    code = main(["reproduce", "--config", str(config), "--out", str(out), "--engine", "direct",
                 "--eval-engine", "direct", "--train-runs", "1", "--test-runs", "1",
                 "--frames", "2", "--epochs", "1", "--eval-runs", "1", "--eval-frames", "2",
                 "--no-new-rates", "--dagger", "0", "--grid-runs", "2", "--grid-dagger", "1",
                 "--sweep-load", "0.5,1", "--sweep-seeds", "2", "--sweep-frames", "1",
                 "--quiet"])
    assert code == 0
    printed = capsys.readouterr().out
    assert "learner 'paper'" in printed and "across 2 cells" in printed
    # THEN both learners are trained and evaluated against the same expert runs
    full = json.loads((out / "eval_full" / "metrics.json").read_text())
    paper = json.loads((out / "eval_paper" / "metrics.json").read_text())
    assert full["features"] == "full" and paper["features"] == "paper"
    assert list(full["scenarios"]) == ["paper"]
    assert (full["scenarios"]["paper"]["comparison"]["edt"]["expert"]
            == paper["scenarios"]["paper"]["comparison"]["edt"]["expert"])
    report = (out / "report.md").read_text()
    assert "Learner with 'full' features" in report
    assert "Learner with 'paper' features" in report
    # AND the learner for every load is trained, and the sweep ran the expert and all three
    # learners on the same paired runs of every cell, stored as 'unvail sweep' stores it
    info = json.loads((out / "model_generalist" / "generalist.json").read_text())
    assert info["train_runs"] == 2
    rows = (out / "sweep" / "results.csv").read_text().splitlines()
    assert len(rows) == 1 + 2 * 4 * 2     # cells x policies x runs
    assert {r.split(",")[4] for r in rows[1:]} == {"expert", "full", "paper", "generalist"}
    assert len(list((out / "sweep" / "cells").glob("*.json"))) == 2
    assert (out / "sweep" / "figures" / "agreement_learners.png").stat().st_size > 1000
    assert "## Across loads" in report and "sweep/figures/agreement_learners.png" in report
    grid = json.loads((out / "pipeline.json").read_text())["grid"]
    assert set(grid["sweep"]["learners"]) == {"full", "paper", "generalist"}
    assert grid["generalist"]["demonstrations"] == 2 * REPRODUCE.grid.frames * 100
    # AND 'unvail sweep' with the same settings on that folder reuses every cell
    before = (out / "sweep" / "results.csv").read_bytes()
    policies = ",".join(["expert"] + [f"{p}=bc:{out / ('model_' + p)}"
                                      for p in ("full", "paper", "generalist")])
    assert main(["sweep", "--config", str(config), "--load", "0.5,1", "--permutations", "0",
                 "--no-new-rates", "--policies", policies, "--seeds", "2", "--frames", "1",
                 "--out", str(out / "sweep"), "--quiet", "--backend", "serial"]) == 0
    assert "2 reused" in capsys.readouterr().out
    assert (out / "sweep" / "results.csv").read_bytes() == before
    # AND running again into the same folder is refused without --force
    again = ["reproduce", "--config", str(config), "--out", str(out), "--engine", "direct",
             "--quiet"]
    assert main(again) == 2
    assert "--force" in capsys.readouterr().err
