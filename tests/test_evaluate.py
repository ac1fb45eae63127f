"""Closed-loop evaluation: pairing (expert vs expert is identical), agreement, tables, CLI."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from unvail.cli import main
from unvail.runs.evaluate import (
    COMPARED_METRICS,
    AgreementPolicy,
    ClosedLoop,
    EvaluationError,
    compare,
    evaluate_model,
    load_scenarios,
    relative_difference,
    scenario_files,
    training_table,
    write_evaluation,
)
from unvail.runs.runner import run_scenario
from unvail_model import PAPER, ExpertPolicy, ScenarioConfig, expert_ue
from unvail_model.metrics import FrameMetrics
from unvail_model.samples import expert_samples, save_samples

REPO = Path(__file__).resolve().parents[1]


def small(cfg: ScenarioConfig = PAPER, **kw: object) -> ScenarioConfig:
    return cfg.replace(**{"events_per_frame": 200, "frames": 3, "runs": 2, **kw})


class FirstUe:
    """Always UE 0, hover: a learner that disagrees with the expert most of the time."""

    name = "first_ue"

    def reset(self, scenario: ScenarioConfig, ue_sectors: tuple[int, ...]) -> None:
        pass

    def decide(self, obs: object) -> tuple[int, int]:
        return 0, 2


@pytest.fixture(scope="module")
def model_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A checkpoint trained for one epoch on a few expert events (fast, not accurate)."""
    from unvail_policy import train_from_files

    d = tmp_path_factory.mktemp("model")
    sc = small()
    save_samples(d / "train.npz", expert_samples(sc, range(2), 3))
    save_samples(d / "test.npz", expert_samples(sc, [2], 3))
    train_from_files([d / "train.npz"], [d / "test.npz"], features="full", out_dir=d / "m",
                     epochs=1, progress=False)
    return d


def test_expert_vs_expert_is_identical_direct() -> None:
    # GIVEN two scenarios and the expert as the "learner"
    scenarios = [small(), small(arrival_rates=(14.0, 11.0, 4.0, 5.0, 3.0), name="other")]
    # WHEN the evaluation runs both on paired seeds
    ev = evaluate_model(None, scenarios, engine="direct", first_run=7, learner=ExpertPolicy())
    # THEN every frame is the same for both, every difference is zero, agreement is 100 %
    for s in ev.scenarios:
        assert s.expert.frames == s.learner.frames
        assert len(s.expert.frames) == 2 * 3 and s.paired_frames == 6
        assert [r["run"] for r in s.learner.runs] == [7, 8]
        for metric, c in s.comparison().items():
            assert c["difference"] == 0, metric
            assert c["relative_difference"] in (0.0, None), metric
        assert s.learner.agreement_rate == 1.0
        assert s.accuracy is None
    # AND the two scenarios really differ (so the check above is not vacuous)
    assert ev.scenarios[0].expert.frames != ev.scenarios[1].expert.frames
    assert [s.label for s in ev.scenarios] == ["paper", "other"]


@pytest.mark.ros
def test_expert_vs_expert_is_identical_in_graph(ros_domain_id: int) -> None:
    # GIVEN the paper scenario, tiny, in the ROS graph
    sc = small(runs=1, frames=2)
    # WHEN expert and "learner" (another expert) run on the same seeds
    ev = evaluate_model(None, [sc], engine="graph", first_run=3, learner=ExpertPolicy(),
                        progress=False)
    s = ev.scenarios[0]
    # THEN the metrics are identical, and equal to the direct engine's
    assert s.expert.frames == s.learner.frames
    assert all(c["difference"] == 0 for c in s.comparison().values())
    direct = run_scenario(sc, engine="direct", first_run=3, policy=ExpertPolicy())
    assert s.expert.frames == direct.frames
    assert s.learner.agreement_rate == 1.0


def test_other_seed_changes_the_arrivals() -> None:
    # GIVEN the same scenario with another seed: not paired, so the expert's metrics differ
    a = evaluate_model(None, [small(runs=1)], engine="direct", learner=ExpertPolicy())
    b = evaluate_model(None, [small(runs=1, seed=5)], engine="direct", learner=ExpertPolicy())
    assert a.scenarios[0].expert.frames != b.scenarios[0].expert.frames


def test_agreement_counts_expert_choices_on_the_learners_states() -> None:
    # GIVEN a learner that always serves UE 0, wrapped to count agreement
    sc = small(runs=1)
    wrapped = AgreementPolicy(FirstUe(), first_run=4)
    # WHEN it runs (with a trace of what it saw)
    result = run_scenario(sc, engine="direct", first_run=4, policy=wrapped, trace=True)
    assert result.trace is not None
    # THEN per frame, the count equals the expert rule evaluated on the traced states
    for frame in range(sc.frames):
        recs = [r for r in result.trace if r.frame == frame]
        want = sum(expert_ue(r.queue_lengths, r.active_ue, sc.queue_limit, sc.overflow_margin,
                             sc.service_threshold) == 0 for r in recs)
        assert wrapped.counts[(4, frame)] == [want, len(recs)]
    assert 0.0 < wrapped.agreement < 1.0
    # AND the wrapper does not change the decisions
    plain = run_scenario(sc, engine="direct", first_run=4, policy=FirstUe())
    assert plain.frames == result.frames


def _frame(run: int, frame: int, **kw: float) -> FrameMetrics:
    base = {"events": 10, "delivered": 10, "dropped": 0, "service_time": 1.0, "energy": 1.0,
            "edt": 1.0, "switches": 1, "longest_session": 5, "moves": 3, "hovers": 7,
            "battery": 1.0, "end_time": 1.0}
    base.update(kw)
    return FrameMetrics(run=run, frame=frame, **base)  # type: ignore[arg-type]


def test_compare_pairs_frames_and_handles_zero() -> None:
    # GIVEN an expert with 0 drops, a learner with some, and a learner frame the expert lacks
    e = ClosedLoop("expert", [_frame(0, 0, edt=100.0), _frame(0, 1, edt=50.0)],
                   [{"longest_session": 8}], 20, 1.0, 20.0, True)
    lr = ClosedLoop("bc", [_frame(0, 0, edt=90.0, dropped=3), _frame(0, 1, edt=60.0),
                           _frame(0, 2, edt=1e9)], [{"longest_session": 6}], 30, 1.0, 30.0,
                    True)
    c = compare(e, lr)
    # THEN means are over paired frames only, relative differences as defined
    assert c["edt"]["expert"] == 75.0 and c["edt"]["learner"] == 75.0
    assert c["edt"]["relative_difference"] == 0.0
    assert c["dropped"]["relative_difference"] is None  # the expert dropped nothing
    assert c["longest_session_run"] == {"expert": 8, "learner": 6, "difference": -2,
                                        "relative_difference": -0.25}
    assert c["edt_median"]["expert"] == 75.0 and c["edt_median"]["learner"] == 75.0
    assert set(COMPARED_METRICS) <= set(c)
    assert relative_difference(0.0, 0.0) == 0.0
    assert relative_difference(-1.0, -2.0) == 0.5


def test_training_table_from_metrics_json_and_retested(model_dir: Path) -> None:
    from unvail_policy import load_checkpoint

    saved = json.loads((model_dir / "m" / "metrics.json").read_text())
    # WHEN only the checkpoint is given
    table, confusion, source = training_table(model_dir / "m")
    # THEN train / validation / test come from metrics.json with its confusion matrix
    assert list(table) == ["train", "validation", "test"]
    assert table["test"]["accuracy"] == saved["test"]["accuracy"]
    assert confusion == saved["test"]["confusion"] and "metrics.json" in (source or "")
    # WHEN a test set is given, the learner is re-evaluated on it
    model = load_checkpoint(model_dir / "m")
    t2, c2, _ = training_table(model_dir / "m", model=model,
                                test_paths=[model_dir / "train.npz"])
    assert t2["test"]["source"] == str(model_dir / "train.npz")
    assert t2["test"]["samples"] == 2 * 3 * 200
    assert sum(map(sum, c2 or [])) == 2 * 3 * 200
    assert t2["train"] == table["train"]


def test_evaluate_model_with_checkpoint_writes_tables(model_dir: Path, tmp_path: Path) -> None:
    # GIVEN a checkpoint and the paper + one changed-rates scenario
    scenarios = [small(runs=1), small(runs=1, arrival_rates=(6.0, 5.0, 10.0, 8.0, 7.0),
                                      name="new_rates_1")]
    # WHEN it is evaluated and written
    ev = evaluate_model(model_dir / "m", scenarios, engine="direct", out_dir=tmp_path,
                        progress=False)
    files = write_evaluation(ev, tmp_path)
    m = json.loads((tmp_path / "metrics.json").read_text())
    # THEN metrics.json holds the table, the confusion matrix, per-scenario comparison,
    # offline accuracy on the expert's states and closed-loop agreement
    assert m["features"] == "full" and set(m["training"]) == {"train", "validation", "test"}
    assert len(m["confusion"]["matrix"]) == 5
    assert set(m["scenarios"]) == {"paper", "new_rates_1"}
    for s in m["scenarios"].values():
        assert s["accuracy"]["samples"] == 3 * 200
        assert 0.0 <= s["accuracy"]["accuracy"] <= 1.0
        assert 0.0 <= s["agreement"] <= 1.0
        assert {"edt", "dropped", "energy", "longest_session_run"} <= set(s["comparison"])
    assert len(m["history"]) == 1
    rows = (tmp_path / "frames_paper.csv").read_text().splitlines()
    assert rows[0].startswith("run,frame,expert_edt,learner_edt")
    assert len(rows) == 1 + 3
    assert (tmp_path / "runs" / "paper" / "learner" / "frames.csv").exists()
    assert {"training_metrics", "confusion", "comparison", "scenario_accuracy",
            "metrics"} <= set(files)


def test_scenario_files_default_and_missing(tmp_path: Path) -> None:
    files = scenario_files(REPO / "config" / "paper.yaml")
    assert [p.name for p in files] == ["paper.yaml", "new_rates_1.yaml", "new_rates_2.yaml"]
    loaded = load_scenarios(files, runs=1, frames=2, seed=None)
    assert [s.arrival_rates[0] for s in loaded] == [3.0, 6.0, 14.0]
    assert all(s.runs == 1 and s.frames == 2 for s in loaded)
    lone = tmp_path / "mine.yaml"
    lone.write_text((REPO / "config" / "paper.yaml").read_text())
    with pytest.raises(EvaluationError, match=r"new_rates_1\.yaml does not exist"):
        scenario_files(lone)
    assert scenario_files(lone, False) == [lone]


def test_evaluate_cli(model_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
                      ) -> None:
    out = tmp_path / "eval"
    args = ["evaluate", "--model", str(model_dir / "m"), "--engine", "direct", "--runs", "1",
            "--frames", "2", "--test", str(model_dir / "test.npz"), "--out", str(out),
            "--quiet", "--no-report"]
    assert main(args) == 0
    text = capsys.readouterr().out
    assert "accuracy and loss" in text and "new_rates_2" in text
    assert (out / "metrics.json").exists() and (out / "comparison.csv").exists()
    # a second run into the same folder is refused without --force
    assert main(args) == 2
    assert "--force" in capsys.readouterr().err
    assert main([*args, "--force", "--no-new-rates"]) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert list(m["scenarios"]) == ["paper"]
    # a missing checkpoint is a clear error
    assert main(["evaluate", "--model", str(tmp_path / "none"), "--out",
                 str(tmp_path / "e2"), "--engine", "direct"]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_checkpoint_that_does_not_fit_the_scenario(model_dir: Path) -> None:
    three = small(ue_count=3, arrival_rates=(3.0, 5.0, 10.0), ue_sectors=(1, 10, 20))
    from unvail_policy import CheckpointError

    with pytest.raises(CheckpointError, match="ue_count"):
        evaluate_model(model_dir / "m", [three], engine="direct")


@pytest.mark.ros
def test_learner_decisions_in_graph_equal_offline_network(model_dir: Path,
                                                          ros_domain_id: int) -> None:
    import numpy as np

    from unvail_model.samples import samples_from_records
    from unvail_policy import BcPolicy, load_checkpoint, make_policy

    # GIVEN the trained learner running in the UAV node of the ROS graph
    sc = small(runs=1, frames=2)
    result = run_scenario(sc, engine="graph", policy=make_policy("bc", model_path=model_dir / "m"),
                          trace=True, isolated=True)
    assert result.trace is not None and len(result.trace) == 2 * 200
    # WHEN the network decides offline on the very states the node saw
    states = samples_from_records(result.trace, sc)
    ue, move = BcPolicy(load_checkpoint(model_dir / "m")).decide_batch(states)
    # THEN the node's decisions are the network's, UE and move
    assert np.array_equal(ue, states.ue) and np.array_equal(move, states.move)
