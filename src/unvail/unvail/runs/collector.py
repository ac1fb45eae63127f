"""DAgger's collector (``unvail_policy.dagger.Collector``): the learner's closed-loop runs,
recorded as bags and converted with the expert's labels."""

from __future__ import annotations

import shutil
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from unvail_model.config import ScenarioConfig
from unvail_model.errors import UnvailError
from unvail_model.samples import Samples, save_samples
from unvail_policy.dagger import DaggerPlan, with_perturbed_copies

from ..data.convert import samples_from_bags
from ..report.tables import run_stretches
from .runner import run_scenario

if TYPE_CHECKING:
    from unvail_policy.checkpoint import TrainedModel

__all__ = ["BagCollector"]


class BagCollector:
    """DAgger's data path: run the current learner in closed loop, record each run as a bag
    (direct engine: the graph's bytes, much faster), convert the bags with the expert's labels
    (``unvail.data.convert.samples_from_bags(..., label="expert")``), add the round's
    perturbed copies (``unvail_policy.dagger.with_perturbed_copies``).

    Round ``i`` runs ``runs`` runs of ``frames`` frames, taken in turn from ``learner_runs``
    (fresh runs, ``unvail_policy.dagger.plan_dagger``; never the test or evaluation runs). Each
    round's data set is kept as ``out_dir/round_<i>.npz``; its bags
    ``round_<i>_bag_runs<first>-<last>`` (one per stretch of consecutive runs) too when
    ``keep_bags`` (they take ~1 kB per event), else they are removed once converted.
    """

    def __init__(self, scenario: ScenarioConfig, out_dir: Path, *, runs: int, frames: int,
                 learner_runs: Sequence[int], engine: str = "direct", keep_bags: bool = False,
                 progress: bool = False, augment: int = 0) -> None:
        if not learner_runs:
            raise UnvailError("DAgger needs the indices of the runs to run the learner on")
        self.scenario = scenario.replace(frames=frames)
        self.out_dir = Path(out_dir)
        self.runs, self.frames = runs, frames
        self.learner_runs = [int(r) for r in learner_runs]
        self.engine, self.keep_bags, self.progress = engine, keep_bags, progress
        self.augment = int(augment)

    @classmethod
    def from_plan(cls, plan: DaggerPlan, out_dir: Path, *, progress: bool = False,
                  engine: str = "direct", keep_bags: bool = False) -> BagCollector:
        """The collector of ``plan`` (``unvail_policy.dagger.plan_dagger``)."""
        return cls(plan.scenario, out_dir, runs=plan.runs_per_round, frames=plan.frames,
                   learner_runs=plan.learner_runs, engine=engine, keep_bags=keep_bags,
                   progress=progress, augment=plan.augment)

    def runs_of(self, round: int) -> list[int]:
        """The run indices of round ``round`` (1, 2, ...)."""
        t = self.learner_runs
        return [t[((round - 1) * self.runs + j) % len(t)] for j in range(self.runs)]

    def __call__(self, model: TrainedModel, round: int, /) -> Samples:
        from unvail_policy.bc_policy import BcPolicy

        self.out_dir.mkdir(parents=True, exist_ok=True)
        policy = BcPolicy(model, source=f"DAgger round {round} learner")
        bags = []
        # One bag per stretch of consecutive runs: opening and closing a bag costs ~0.3 s
        # (metadata.yaml), more than a one-frame run itself.
        for first, count in run_stretches(self.runs_of(round)):
            bag = self.out_dir / f"round_{round}_bag_runs{first}-{first + count - 1}"
            if bag.exists():
                shutil.rmtree(bag)
            result = run_scenario(self.scenario.replace(runs=count), engine=self.engine,
                                  policy=policy, first_run=first, bag=bag, telemetry_period=0,
                                  progress=self.progress, isolated=self.engine == "graph")
            if result.interrupted:
                raise KeyboardInterrupt
            bags.append(bag)
        samples = samples_from_bags(bags, label="expert")
        samples.provenance["dagger"] = {"round": round, "runs": self.runs_of(round),
                                        "frames": self.frames, "engine": self.engine,
                                        "policy": "the round's learner (bc)"}
        if self.augment:
            samples = with_perturbed_copies(samples, self.scenario, copies=self.augment,
                                            round=round)
        save_samples(self.out_dir / f"round_{round}.npz", samples)
        if not self.keep_bags:
            for bag in bags:
                shutil.rmtree(bag, ignore_errors=True)
        return samples
