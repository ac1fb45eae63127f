"""The pipeline with DAgger (tiny, direct engine): rounds recorded as bags, converted with the
expert's labels, trained on, and reported."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from unvail.cli import main
from unvail.pipeline.pipeline import DEMO, REPRODUCE, PipelineError
from unvail_policy.errors import PolicyError


def test_pipeline_with_dagger_direct(tmp_path: Path, tiny_config: Path,
                                     capsys: pytest.CaptureFixture[str]) -> None:
    config = tiny_config
    out = tmp_path / "demo"
    code = main(["demo", "--config", str(config), "--out", str(out), "--engine", "direct",
                 "--eval-engine", "direct", "--train-runs", "2", "--test-runs", "1",
                 "--frames", "2", "--epochs", "1", "--eval-frames", "2", "--no-new-rates",
                 "--dagger", "2", "--dagger-runs", "1", "--dagger-frames", "2",
                 "--dagger-epochs", "1", "--quiet"])
    assert code == 0
    text = capsys.readouterr().out
    assert "DAgger: the learner of each round" in text
    # THEN each round's data set (expert labels) is in data/dagger_full/
    for i in (1, 2, 3):
        assert (out / "data" / "dagger_full" / f"round_{i}.npz").exists()
    p = json.loads((out / "pipeline.json").read_text())
    d = p["training"]["full"]["dagger"]
    assert [r["round"] for r in d["rounds"]] == [1, 2, 3]
    # AND the learner ran on fresh runs: not the training (0, 1) or test (2) runs, not the
    # evaluation runs (from 1000), a new one each round
    assert [r["runs"] for r in d["rounds"]] == [[100], [101], [102]]
    assert p["config"]["dagger_rounds"] == 2
    # AND the evaluation and the report say what DAgger did
    m = json.loads((out / "eval_full" / "metrics.json").read_text())
    # (200 visited states and, by default, one perturbed copy of each)
    first = m["settings"]["training"]["dagger"]["rounds"][0]
    assert (first["states_visited"], first["samples_added"]) == (200, 400)
    report = (out / "report.md").read_text()
    assert "### DAgger" in report and "closed-loop agreement" in report
    assert "1 perturbed copy of each" in report and "| perturbed copies |" in report


def test_dagger_options_of_the_embedded_configs() -> None:
    assert DEMO.dagger_rounds >= 1 and REPRODUCE.dagger_rounds >= 1
    assert "DAgger round(s)" in REPRODUCE.describe()
    assert "(+ 1 perturbed copy per state)" in REPRODUCE.describe()
    assert DEMO.dagger().augment == REPRODUCE.dagger().augment == 1
    assert DEMO.replace(dagger_rounds=0).dagger() is None
    assert DEMO.dagger().rounds == DEMO.dagger_rounds
    with pytest.raises(PipelineError, match="dagger_runs"):
        DEMO.replace(dagger_runs=0)


def test_dagger_learner_runs_are_fresh_and_below_the_evaluation_runs() -> None:
    from unvail_policy.dagger import DAGGER_FIRST_RUN, dagger_learner_runs

    # GIVEN 4 rounds of 50 runs (and the final measurement) after 12 expert runs
    runs = dagger_learner_runs(4, 50, after=12, before=1000)
    # THEN they start at DAGGER_FIRST_RUN, one run each, 250 of them
    assert runs == range(DAGGER_FIRST_RUN, DAGGER_FIRST_RUN + 250)
    # AND they start after the expert's runs when those reach past it
    assert dagger_learner_runs(1, 2, after=500, before=1000) == range(500, 504)
    # AND runs that would reach the evaluation runs are refused, naming the fix
    with pytest.raises(PolicyError, match="reach the evaluation runs from 1000"):
        dagger_learner_runs(9, 100, after=12, before=1000)
