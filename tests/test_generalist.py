"""One learner for every load: the scenario distribution, the grid collector, the training."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from unvail.pipeline.generalist import GridCollector, ScenarioDistribution, train_generalist
from unvail.sweeps.sweep import build_spec
from unvail.sweeps.sweep_cells import RatesVector, run_cell
from unvail_model.config import scenario_from_file
from unvail_model.errors import UnvailError


def _distribution(config: Path) -> ScenarioDistribution:
    base = scenario_from_file(config)
    return ScenarioDistribution(base, (RatesVector("paper", base.arrival_rates),
                                       RatesVector("new_rates_2", (14.0, 11.0, 4.0, 5.0, 3.0))),
                                0.5, 1.5)


def test_each_run_draws_one_scenario_of_the_distribution(tiny_config: Path) -> None:
    dist = _distribution(tiny_config)
    draws = [dist.draw(r) for r in range(40)]
    assert [d.arrival_rates for d in draws] == [dist.draw(r).arrival_rates for r in range(40)]
    seen = set()
    for d in draws:
        # a permutation of one vector, every rate scaled by one load in [0.5, 1.5]
        fits = []
        for v in dist.vectors:
            ratios = [x / y for x, y in zip(sorted(d.arrival_rates), sorted(v.rates),
                                            strict=True)]
            if max(ratios) - min(ratios) < 1e-9:
                fits.append(ratios[0])
        assert fits and all(0.5 <= load <= 1.5 for load in fits), d.arrival_rates
        seen.add(d.arrival_rates)
    assert len(seen) == 40   # permutations and loads differ from run to run
    assert draws[0].queue_limit == dist.base.queue_limit


def test_a_log_uniform_load_draw_gives_light_load_its_share(tiny_config: Path) -> None:
    """--load-draw log: loads uniform in their logarithm over 0.1..1.5, so about as many runs
    below 0.39 (the geometric mean) as above; the uniform draw puts 21 % there. Each run's
    vector and permutation are those of the uniform draw (one draw of the stream each)."""
    base = scenario_from_file(tiny_config)
    vecs = (RatesVector("paper", base.arrival_rates),)
    uni = ScenarioDistribution(base, vecs, 0.1, 1.5)
    log = ScenarioDistribution(base, vecs, 0.1, 1.5, "log")

    def load(d: ScenarioDistribution, r: int) -> float:
        return sum(d.draw(r).arrival_rates) / sum(base.arrival_rates)

    lu = [load(uni, r) for r in range(400)]
    ll = [load(log, r) for r in range(400)]
    assert all(0.1 - 1e-9 <= x <= 1.5 + 1e-9 for x in lu + ll)
    gm = (0.1 * 1.5) ** 0.5
    assert 0.4 < sum(x < gm for x in ll) / 400 < 0.6
    assert 0.12 < sum(x < gm for x in lu) / 400 < 0.3
    for r in range(20):   # the same permutation in both: the rates' ranks agree
        a, b = uni.draw(r).arrival_rates, log.draw(r).arrival_rates
        assert sorted(range(len(a)), key=a.__getitem__) == sorted(range(len(b)),
                                                                   key=b.__getitem__)
    with pytest.raises(UnvailError, match="load draw 'cubic'"):
        ScenarioDistribution(base, vecs, 0.1, 1.5, "cubic")


def test_collector_labels_the_learners_states_with_the_expert(tmp_path: Path,
                                                              tiny_config: Path) -> None:
    info = train_generalist(_distribution(tiny_config), tmp_path / "gen", train_runs=3,
                            frames=1, test_runs=1, epochs=1, dagger_rounds=1, dagger_runs=2,
                            dagger_frames=1, dagger_epochs=1)
    assert info["demonstrations"] == 3 * 100
    summary = json.loads((tmp_path / "gen" / "dagger.json").read_text())
    rounds = summary["rounds"]
    assert [r["round"] for r in rounds] == [1, 2]   # one trained round, one final measurement
    assert rounds[0]["runs"] == [100, 101] and rounds[0]["states_visited"] == 200
    assert rounds[0]["samples_added"] == 400   # the visited states and one perturbed copy each
    assert 0.0 <= rounds[-1]["agreement"] <= 1.0
    assert (tmp_path / "gen" / "generalist.json").exists()
    # the checkpoint runs in a sweep cell like any learner
    spec = build_spec(config=tiny_config, loads="1", permutations=0,
                      policies=f"expert,gen=bc:{tmp_path / 'gen'}", seeds=1, frames=1,
                      new_rates=False)
    rows = run_cell(spec.tasks()[0]).rows
    assert [r["policy"] for r in rows] == ["expert", "gen"]


def test_grid_collector_runs_fresh_runs_per_round(tiny_config: Path) -> None:
    c = GridCollector(_distribution(tiny_config), runs=3, frames=1, first_run=100,
                      before=1000)
    assert c.runs_of(1) == [100, 101, 102] and c.runs_of(2) == [103, 104, 105]
