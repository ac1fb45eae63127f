"""DAgger: warm starts, the loop's bookkeeping, and a tiny end-to-end run through bags."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from unvail.cli import main
from unvail.runs.collector import BagCollector
from unvail_model import PAPER
from unvail_model.samples import Samples, expert_samples, load_samples, save_samples
from unvail_policy import PolicyError, load_checkpoint
from unvail_policy.dagger import DaggerConfig, dagger
from unvail_policy.train import TrainConfig, train

SC = PAPER.replace(events_per_frame=100, frames=2, runs=2)


@pytest.fixture(scope="module")
def demos() -> tuple[Samples, Samples]:
    return expert_samples(SC, [0, 1], 2), expert_samples(SC, [2], 2)


def test_warm_start_continues_from_the_given_weights(demos: tuple[Samples, Samples]) -> None:
    cfg = TrainConfig(epochs=2, batch_size=64)
    first = train(demos[0], config=cfg, progress=False)
    # WHEN retrained with a learning rate too small to move the weights measurably
    tiny = TrainConfig(epochs=1, batch_size=64, learning_rate=1e-12)
    warm = train(demos[0], config=tiny, progress=False, init=first.model)
    cold = train(demos[0], config=tiny, progress=False)
    # THEN the warm start kept the first training's weights; the cold start did not
    a, b = first.model.network.state_dict(), warm.model.network.state_dict()
    assert all(np.allclose(a[k].numpy(), b[k].numpy(), atol=1e-6) for k in a)
    c = cold.model.network.state_dict()
    assert not all(np.allclose(a[k].numpy(), c[k].numpy(), atol=1e-6) for k in a)
    assert warm.model.provenance["init"].startswith("warm start")
    # AND a model of other features cannot seed it
    with pytest.raises(PolicyError, match="warm-start"):
        train(demos[0], config=TrainConfig(features="paper", epochs=1), progress=False,
              init=first.model)


def test_dagger_loop_aggregates_and_reports_agreement(
        demos: tuple[Samples, Samples], tmp_path: Path) -> None:
    # GIVEN the bag collector on the training runs 0 and 1 (1 run of 2 frames per round)
    collector = BagCollector(SC, tmp_path / "dagger", runs=1, frames=2, learner_runs=[0, 1])
    cfg = DaggerConfig(rounds=2, runs=1, frames=2, epochs=1)
    result = dagger(demos[0], collect=collector, config=cfg,
                    train_config=TrainConfig(epochs=1, batch_size=64),
                    test_samples=demos[1], progress=False, runs_of=collector.runs_of)
    # THEN 2 trained rounds and a final measurement, on the training runs in turn
    rounds = result.rounds
    assert [r.round for r in rounds] == [1, 2, 3]
    assert [r.runs for r in rounds] == [[0], [1], [0]]
    n = len(demos[0])
    assert [r.total_samples for r in rounds] == [n + 200, n + 400, 0]
    assert all(r.samples_added == 200 and 0.0 <= r.agreement <= 1.0 for r in rounds)
    assert all(r.relabelled == round((1 - r.agreement) * 200) for r in rounds)
    assert "test" in rounds[0].metrics and len(result.histories) == 2
    # AND each round's data set is kept, labelled by the expert; the bags are removed
    for i in (1, 2, 3):
        s = load_samples(tmp_path / "dagger" / f"round_{i}.npz")
        assert s.provenance["label"]["source"] == "expert"
        assert s.provenance["dagger"]["round"] == i
    assert not list((tmp_path / "dagger").glob("*_bag_*"))
    summary = result.summary()
    assert summary["samples_added"] == 400
    assert summary["final_agreement"] == rounds[-1].agreement
    assert result.model.provenance["dagger"]["rounds"][0]["round"] == 1


def test_dagger_refuses_unlabelled_samples(demos: tuple[Samples, Samples]) -> None:
    with pytest.raises(PolicyError, match="labelled by the expert"):
        dagger(demos[0], collect=lambda model, it: demos[1],
               config=DaggerConfig(rounds=1, epochs=1),
               train_config=TrainConfig(epochs=1, batch_size=64), progress=False)
    with pytest.raises(PolicyError, match="rounds"):
        DaggerConfig(rounds=-1)


def test_train_cli_with_dagger(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # GIVEN a tiny expert data set of the paper scenario (runs 0-1, 2 frames of 100 events)
    config = tmp_path / "paper.yaml"
    text = (Path(__file__).resolve().parents[1] / "config" / "paper.yaml").read_text()
    config.write_text(text.replace("events_per_frame: 1000", "events_per_frame: 100"))
    save_samples(tmp_path / "train.npz", expert_samples(SC, [0, 1], 2))
    save_samples(tmp_path / "test.npz", expert_samples(SC, [2], 2))
    out = tmp_path / "model"
    code = main(["train", str(tmp_path / "train.npz"), "--test", str(tmp_path / "test.npz"),
                 "--out", str(out), "--epochs", "1", "--batch-size", "64", "--config",
                 str(config), "--dagger", "1", "--dagger-runs", "1", "--dagger-epochs", "1",
                 "--quiet"])
    assert code == 0
    assert "DAgger" in capsys.readouterr().out
    # THEN the checkpoint is DAgger's, with its rounds in metrics.json and dagger.json
    metrics = json.loads((out / "metrics.json").read_text())
    assert [r["round"] for r in metrics["dagger"]["rounds"]] == [1, 2]
    assert json.loads((out / "dagger.json").read_text()) == metrics["dagger"]
    assert load_checkpoint(out).provenance["dagger"]["config"]["rounds"] == 1
    rows = list(csv.DictReader((out / "history.csv").open()))
    assert [r["dagger_round"] for r in rows] == ["0", "1"]
    assert (out / "dagger" / "round_1.npz").exists()
    # AND a scenario other than the data set's is refused
    other = tmp_path / "other.yaml"
    other.write_text(config.read_text().replace("seed: 0", "seed: 5"))
    code = main(["train", str(tmp_path / "train.npz"), "--out", str(tmp_path / "m2"),
                 "--epochs", "1", "--config", str(other), "--dagger", "1", "--quiet"])
    assert code == 2 and "seed" in capsys.readouterr().err


def test_perturbed_states_are_labelled_by_the_expert(demos: tuple[Samples, Samples]) -> None:
    from unvail_model import rng as rngs
    from unvail_model.expert import expert_ue
    from unvail_model.orbit import movement_rule
    from unvail_policy.dagger import perturbed_states

    base = demos[0]
    a = perturbed_states(base, SC, copies=2, rng=rngs.stream(0, 0, rngs.PERTURB))
    b = perturbed_states(base, SC, copies=2, rng=rngs.stream(0, 0, rngs.PERTURB))
    # deterministic given the stream; two copies of every state, in range
    assert len(a) == 2 * len(base)
    assert np.array_equal(a.queue_lengths, b.queue_lengths) and np.array_equal(a.ue, b.ue)
    assert a.queue_lengths.min() >= 0 and a.queue_lengths.max() <= SC.queue_limit
    moved = np.abs(a.queue_lengths.astype(int) - np.tile(base.queue_lengths, (2, 1)))
    assert moved.max() > 10 and (moved <= 2).mean() > 0.3     # near steps and far ones
    assert set(np.unique(a.active_ue)) == {-1, 0, 1, 2, 3, 4}
    # every label is the expert's decision on the perturbed state, the move its movement rule
    for i in range(0, len(a), 37):
        q = tuple(int(v) for v in a.queue_lengths[i])
        k = expert_ue(q, int(a.active_ue[i]), SC.queue_limit, SC.overflow_margin,
                      SC.service_threshold)
        assert a.ue[i] == k
        assert a.move[i] == movement_rule(int(a.uav_sector_before[i]), int(a.ue_sectors[i, k]), 36)
    assert len(perturbed_states(base, SC, copies=0, rng=rngs.stream(0, 0, 1))) == 0


def test_collector_adds_perturbed_copies(demos: tuple[Samples, Samples], tmp_path: Path) -> None:
    collector = BagCollector(SC, tmp_path / "dagger", runs=1, frames=2, learner_runs=[0, 1],
                             augment=1)
    result = dagger(demos[0], collect=collector,
                    config=DaggerConfig(rounds=1, runs=1, frames=2, epochs=1, augment=1),
                    train_config=TrainConfig(epochs=1, batch_size=64), progress=False)
    first = result.rounds[0]
    # the round's agreement is the visited states'; the copies are trained on besides them
    assert first.states_visited == 200 and first.samples_added == 400
    assert first.relabelled == round((1 - first.agreement) * 200)
    assert first.total_samples == len(demos[0]) + 400
    s = load_samples(tmp_path / "dagger" / "round_1.npz")
    assert s.provenance["perturbed_copies"] == {"copies": 1, "samples": 200}
    assert s.provenance["label"]["samples"] == 200


def test_plan_checks_the_scenario_and_allocates_fresh_runs(
        demos: tuple[Samples, Samples]) -> None:
    from unvail_policy.dagger import DAGGER_FIRST_RUN, plan_dagger

    cfg = DaggerConfig(rounds=2, runs=3, frames=0, augment=2)
    # GIVEN demonstrations of runs 0-1 and a test set of run 2 in scenario SC
    plan = plan_dagger(cfg, demos[0], SC, before=1000, test_samples=demos[1])
    # THEN (2 rounds + the final measurement) x 3 fresh runs from 100, the data set's frames
    assert plan.learner_runs == tuple(range(DAGGER_FIRST_RUN, DAGGER_FIRST_RUN + 9))
    assert (plan.frames, plan.runs_per_round, plan.augment) == (2, 3, 2)
    # AND a test set reaching past 100 pushes them after it
    late = plan_dagger(cfg, demos[0], SC, before=1000,
                       test_samples=expert_samples(SC, [150], 1))
    assert late.learner_runs[0] == 151
    # AND another seed, UE count or queue limit is refused, naming the setting
    for other, what in ((SC.replace(seed=5), "seed"), (SC.replace(queue_limit=150,
                         overflow_margin=10, service_threshold=50), "queue_limit")):
        with pytest.raises(PolicyError, match=what):
            plan_dagger(cfg, demos[0], other, before=1000, where="--config x.yaml")
    with pytest.raises(PolicyError, match="reach the evaluation runs"):
        plan_dagger(cfg, demos[0], SC, before=105)
