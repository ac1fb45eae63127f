"""Expert labels for recorded states (DAgger's data path): the vectorised expert equals the
rule, and bags of a non-expert policy convert into the expert's decisions on their states."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from unvail.bags.errors import BagContentError
from unvail.cli import main
from unvail.data.convert import samples_from_bags
from unvail.runs.runner import run_scenario
from unvail_model import PAPER
from unvail_model.expert import expert_ue
from unvail_model.orbit import movement_rule
from unvail_model.samples import DatasetError, load_samples
from unvail_policy import MaxQueuePolicy
from unvail_policy.dagger import relabel_with_expert

CFG = PAPER.replace(events_per_frame=150, frames=2, runs=1)


@pytest.fixture(scope="module")
def learner_bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    # a policy that is not the expert (always the longest queue), recorded as a bag
    bag = tmp_path_factory.mktemp("bags") / "maxq"
    run_scenario(CFG, engine="direct", policy=MaxQueuePolicy(), bag=bag, telemetry_period=0)
    return bag


def test_expert_labels_replace_the_recorded_decisions(learner_bag: Path) -> None:
    recorded = samples_from_bags([learner_bag])
    labelled = samples_from_bags([learner_bag], label="expert")
    # THEN the states are the recorded ones
    for name in ("queue_lengths", "active_ue", "uav_sector_before", "ue_sectors", "run", "event"):
        assert np.array_equal(getattr(recorded, name), getattr(labelled, name)), name
    # AND each action is the expert's on that state (UE by the rule, move by the movement rule)
    for q, a, sector, sectors, ue, move in zip(
            labelled.queue_lengths.tolist(), labelled.active_ue.tolist(),
            labelled.uav_sector_before.tolist(), labelled.ue_sectors.tolist(),
            labelled.ue.tolist(), labelled.move.tolist(), strict=True):
        k = expert_ue(q, a)
        assert (ue, move) == (k, movement_rule(sector, sectors[k], 36))
    # AND the provenance says so and counts the recorded decisions that were the expert's
    lab = labelled.provenance["label"]
    same = int(np.count_nonzero(recorded.ue == labelled.ue))
    assert lab["source"] == "expert" and lab["samples"] == len(recorded)
    assert lab["relabelled"] == len(recorded) - same > 0
    assert lab["recorded_agreement"] == pytest.approx(same / len(recorded))
    assert recorded.provenance["label"]["source"] == "recorded"


def test_relabelling_the_expert_changes_nothing(tmp_path: Path) -> None:
    bag = tmp_path / "expert"
    run_scenario(CFG, engine="direct", policy="expert", bag=bag, telemetry_period=0)
    s = samples_from_bags([bag], label="expert")
    r = samples_from_bags([bag])
    assert np.array_equal(s.ue, r.ue) and np.array_equal(s.move, r.move)
    assert s.provenance["label"]["recorded_agreement"] == 1.0
    with pytest.raises(DatasetError, match="queue_limit"):
        relabel_with_expert(r, CFG.replace(queue_limit=150, overflow_margin=10,
                                           service_threshold=50))


def test_unknown_label_and_cli(learner_bag: Path, tmp_path: Path,
                               capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(BagContentError, match="label"):
        samples_from_bags([learner_bag], label="oracle")
    out = tmp_path / "dagger.npz"
    assert main(["dataset", str(learner_bag), "--out", str(out), "--label", "expert"]) == 0
    assert "labels: the expert's decisions" in capsys.readouterr().out
    assert load_samples(out).provenance["label"]["source"] == "expert"
