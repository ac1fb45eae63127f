"""One learner for every load: expert demonstrations and DAgger rounds drawn across a
distribution of loads and rate assignments instead of the paper's rates alone.

The distribution (``ScenarioDistribution``): for run ``r``, a rates vector is drawn from the
given ones (the configured rates and the new-rates vectors), its rates are reassigned to the
UEs by a random permutation, and every rate is scaled by a load drawn uniformly from
``[load_low, load_high]``; the draw comes from the stream ``(seed, run, SCENARIO_DRAW)``, so a
run index always gets the same scenario. The sweep's cells (identity permutations, loads on
the grid) lie in its support; its evaluation runs (from 1000) are never drawn here.

The training is the project's DAgger (``unvail_policy.dagger.dagger``) over behavioural
cloning on the demonstrations; the collector (``GridCollector``) runs each round's learner in
the direct engine on fresh runs, each in its drawn scenario, records its states with
``SampleRecorder``, labels them with the expert (``relabel_with_expert``) and adds perturbed
copies (``with_perturbed_copies``), as ``BagCollector`` does on one scenario, without bags.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from unvail_model.config import ScenarioConfig
from unvail_model.engine import run_direct
from unvail_model.errors import UnvailError
from unvail_model.output import write_json_atomic
from unvail_model.samples import SampleRecorder, Samples, concat_samples, expert_samples

from ..sweeps.sweep_cells import RatesVector
from .config import LOAD_DRAWS

if TYPE_CHECKING:
    from unvail_policy.checkpoint import TrainedModel

__all__ = ["LOAD_DRAWS", "SCENARIO_DRAW", "ScenarioDistribution", "GridCollector",
           "train_generalist"]

#: The stream kind of a run's scenario draw (``SeedSequence(seed, spawn_key=(run, kind))``).
SCENARIO_DRAW = 9_000


@dataclass(frozen=True)
class ScenarioDistribution:
    """Scenarios around ``base``: a vector of ``vectors``, permuted, scaled by a load."""

    base: ScenarioConfig
    vectors: tuple[RatesVector, ...]
    load_low: float = 0.1
    load_high: float = 1.5
    load_draw: str = "uniform"

    def __post_init__(self) -> None:
        if not self.vectors:
            raise UnvailError("the scenario distribution needs at least one rates vector")
        if not 0 < self.load_low <= self.load_high:
            raise UnvailError(f"load range {self.load_low}..{self.load_high}: need "
                              "0 < low <= high")
        if self.load_draw not in LOAD_DRAWS:
            raise UnvailError(f"load draw {self.load_draw!r}: choose one of "
                              f"{', '.join(LOAD_DRAWS)}")

    def draw(self, run: int) -> ScenarioConfig:
        """The scenario of run ``run`` (the same every time)."""
        rng = np.random.default_rng(np.random.SeedSequence(self.base.seed,
                                                           spawn_key=(run, SCENARIO_DRAW)))
        vec = self.vectors[int(rng.integers(len(self.vectors)))].rates
        order = rng.permutation(len(vec))
        if self.load_draw == "log":
            load = float(np.exp(rng.uniform(np.log(self.load_low), np.log(self.load_high))))
        else:
            load = float(rng.uniform(self.load_low, self.load_high))
        rates = tuple(load * vec[int(i)] for i in order)
        return self.base.replace(arrival_rates=rates, name=f"{self.base.name}_run{run}")

    def describe(self) -> dict[str, Any]:
        return {"vectors": {v.label: list(v.rates) for v in self.vectors},
                "load": [self.load_low, self.load_high], "load_draw": self.load_draw,
                "seed": self.base.seed,
                "what": "per run: a vector drawn uniformly, its rates permuted uniformly, "
                        "scaled by a load drawn in the range (uniform, or log-uniform: "
                        "uniform in its logarithm)"}

    def samples(self, runs: Sequence[int], frames: int) -> Samples:
        """The expert's states and decisions on ``runs``, each in its drawn scenario."""
        parts = [expert_samples(self.draw(r).replace(frames=frames), [r], frames)
                 for r in runs]
        out = concat_samples(parts)
        out.provenance["distribution"] = self.describe()
        out.provenance["seeds"] = [self.base.seed]
        return out


class GridCollector:
    """DAgger's collector across the distribution: round ``i`` runs the learner on
    ``runs`` fresh runs from ``first_run`` (``first_run + (i-1)*runs ...``), ``frames``
    frames each, in the direct engine, each run in its drawn scenario."""

    def __init__(self, distribution: ScenarioDistribution, *, runs: int, frames: int,
                 first_run: int, before: int, augment: int = 1, rounds: int = 5) -> None:
        self.distribution, self.runs, self.frames = distribution, runs, frames
        self.first_run, self.augment = first_run, augment
        if first_run + rounds * runs > before:
            raise UnvailError(f"DAgger needs runs {first_run}..{first_run + rounds * runs - 1},"
                              f" which reach the evaluation runs from {before}; use fewer runs")

    def runs_of(self, round: int) -> list[int]:
        return [self.first_run + (round - 1) * self.runs + j for j in range(self.runs)]

    def __call__(self, model: TrainedModel, round: int, /) -> Samples:
        from unvail_policy.bc_policy import BcPolicy
        from unvail_policy.dagger import relabel_with_expert, with_perturbed_copies

        base = self.distribution.base
        policy = BcPolicy(model, source=f"DAgger round {round} learner")
        recorder = SampleRecorder(base)
        for run in self.runs_of(round):
            run_direct(self.distribution.draw(run).replace(frames=self.frames), policy, run,
                       self.frames, sink=recorder)
        visited = relabel_with_expert(recorder.samples({"source": "run_direct",
                                                        "policy": "bc"}), base)
        visited.provenance["dagger"] = {"round": round, "runs": self.runs_of(round),
                                        "frames": self.frames, "engine": "direct",
                                        "policy": "the round's learner (bc)",
                                        "distribution": self.distribution.describe()}
        if self.augment:
            visited = with_perturbed_copies(visited, base, copies=self.augment, round=round)
        return visited


def train_generalist(distribution: ScenarioDistribution, out_dir: str | Path, *,
                     train_runs: int, frames: int, test_runs: int = 2, epochs: int = 40,
                     batch_size: int = 32, seed: int = 0, dagger_rounds: int = 4,
                     dagger_runs: int = 50, dagger_frames: int = 1, dagger_epochs: int = 5,
                     dagger_lr: float = 3e-4, dagger_augment: int = 1, threads: int = 1,
                     progress: bool = False, log: Callable[[str], None] | None = None
                     ) -> dict[str, Any]:
    """Train the learner on the distribution and write its checkpoint into ``out_dir``
    (``weights.pt``, ``config.json``, ``history.*``, ``metrics.json``, ``dagger.json``,
    ``generalist.json``). Demonstrations: runs ``0 .. train_runs-1``; test set: the next
    ``test_runs``; DAgger: runs from 100 (below the evaluation runs from 1000)."""
    import torch

    from unvail_policy.dagger import DAGGER_FIRST_RUN, DaggerConfig, dagger
    from unvail_policy.train import TrainConfig, train, write_training

    say = log or (lambda _m: None)
    out = Path(out_dir)
    start = time.perf_counter()
    torch.manual_seed(seed)
    torch.set_num_threads(threads)
    demos = distribution.samples(range(train_runs), frames)
    test = distribution.samples(range(train_runs, train_runs + test_runs), frames)
    say(f"generalist: {len(demos)} expert samples from {train_runs} runs x {frames} frames "
        f"across the distribution; test {len(test)} samples")
    data_seconds = time.perf_counter() - start
    tcfg = TrainConfig(features="full", epochs=epochs, batch_size=batch_size, seed=seed)
    dcfg = DaggerConfig(rounds=dagger_rounds, runs=dagger_runs, frames=dagger_frames,
                        epochs=dagger_epochs, learning_rate=dagger_lr, augment=dagger_augment)
    collect = GridCollector(distribution, runs=dagger_runs, frames=dagger_frames,
                            first_run=max(DAGGER_FIRST_RUN, train_runs + test_runs),
                            before=1000, augment=dagger_augment, rounds=dagger_rounds + 1)
    initial = train(demos, config=tcfg, test_samples=test, progress=progress)
    say(f"generalist: behavioural cloning {initial.seconds:.0f} s, test accuracy "
        f"{100 * initial.metrics['test'].accuracy:.2f} %")
    done = dagger(demos, collect=collect, config=dcfg, train_config=tcfg, test_samples=test,
                  progress=progress, log=say, initial=initial, runs_of=collect.runs_of)
    result = done.result
    history = [{**row, "dagger_round": 0} for row in initial.history]
    for rnd, hist in zip([r for r in done.rounds if r.total_samples], done.histories,
                         strict=True):
        history += [{**row, "epoch": len(history) + row["epoch"], "dagger_round": rnd.round}
                    for row in hist]
    summary = done.summary()
    info = {"distribution": distribution.describe(), "train_runs": train_runs,
            "frames": frames, "test_runs": test_runs, "demonstrations": len(demos),
            "epochs": epochs, "dagger": dcfg.to_dict(), "data_seconds": data_seconds,
            "behavioural_cloning_seconds": initial.seconds,
            "seconds": time.perf_counter() - start,
            "final_agreement": summary.get("final_agreement")}
    result.model.provenance["generalist"] = info
    write_training(out, result, history, extra_metrics={"dagger": summary})
    write_json_atomic(out / "dagger.json", summary)
    write_json_atomic(out / "generalist.json", info)
    return info
