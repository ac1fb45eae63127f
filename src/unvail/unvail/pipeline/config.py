"""The pipeline's settings: ``PipelineConfig`` (sizes and options of one run of ``unvail demo``
or ``unvail reproduce``; ``DEMO`` and ``REPRODUCE`` are instances) and ``GridPlan`` (the
learner for every load and the sweep of ``reproduce``). A module of its own, so that the run of
the pipeline (``pipeline``) and the plans of its steps (``pipeline_steps``, ``grid_steps``)
import it without importing each other."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

from unvail_model.errors import UnvailError

from ..runs.evaluate import DEFAULT_FIRST_RUN
from ..runs.runner import ENGINES

__all__ = ["LOAD_DRAWS", "PipelineConfig", "PipelineError", "GridPlan", "GridError", "DEMO",
           "REPRODUCE", "DAGGER_DEFAULTS"]


#: How a run's load is drawn in the generalist's range: uniformly, or uniformly in its
#: logarithm (as many runs between 0.1 and 0.39 as between 0.39 and 1.5).
LOAD_DRAWS = ("uniform", "log")


class GridError(UnvailError):
    """A grid option is out of range; the message names it."""


@dataclass(frozen=True)
class GridPlan:
    """Sizes of the generalist's training and of the pipeline's sweep.

    The generalist: ``runs`` expert runs of ``frames`` frames, each in a scenario drawn from
    the rates vectors (the configured rates and the new-rates vectors), permuted and scaled by
    a load uniform in ``load``; BC with the pipeline's epochs; then ``dagger_rounds`` rounds of
    ``dagger_runs`` fresh runs x ``dagger_frames`` frames, each retraining ``dagger_epochs``
    epochs (with the pipeline's DAgger learning rate and perturbed copies). The defaults are
    those measured in docs/sweep.md: runs of several frames, because a learner that has only
    seen first frames (the start-of-run transient) meets states it never saw from the second
    frame on (lowest agreement 93 % over 5-frame runs with ``frames = dagger_frames = 1``).
    The sweep: every rates vector (configured, the new-rates ones, ``sweep_permutations``
    random reassignments) x ``sweep_loads``, the expert and every learner on ``sweep_seeds``
    paired runs of ``sweep_frames`` frames from the evaluation runs, in the direct engine.
    """

    load: tuple[float, float] = (0.1, 1.5)
    load_draw: str = "uniform"
    runs: int = 50
    frames: int = 2
    dagger_rounds: int = 8
    dagger_runs: int = 50
    dagger_frames: int = 4
    dagger_epochs: int = 3
    sweep_loads: tuple[float, ...] = (0.1, 0.25, 0.5, 0.75, 1.0, 1.25, 1.5)
    sweep_permutations: int = 0
    sweep_seeds: int = 20
    sweep_frames: int = 5

    def __post_init__(self) -> None:
        for name in ("runs", "frames", "dagger_runs", "dagger_frames", "dagger_epochs",
                     "sweep_seeds", "sweep_frames"):
            v = getattr(self, name)
            if not isinstance(v, int) or v < 1:
                raise GridError(f"grid option {name} = {v!r} is invalid: allowed an integer "
                                ">= 1")
        for name in ("dagger_rounds", "sweep_permutations"):
            v = getattr(self, name)
            if not isinstance(v, int) or v < 0:
                raise GridError(f"grid option {name} = {v!r} is invalid: allowed an integer "
                                ">= 0")
        low, high = (float(x) for x in self.load)
        if not 0 < low <= high:
            raise GridError(f"grid load range {low}..{high}: need 0 < low <= high")
        object.__setattr__(self, "load", (low, high))
        if self.load_draw not in LOAD_DRAWS:
            raise GridError(f"grid load_draw = {self.load_draw!r} is invalid: allowed "
                            + " or ".join(LOAD_DRAWS))
        loads = tuple(float(x) for x in self.sweep_loads)
        if not loads or any(not math.isfinite(x) or x <= 0 for x in loads):
            raise GridError(f"grid sweep_loads = {list(self.sweep_loads)}: give loads > 0")
        object.__setattr__(self, "sweep_loads", loads)

    def replace(self, **changes: Any) -> GridPlan:
        return dataclasses.replace(self, **{k: v for k, v in changes.items() if v is not None})

    def describe(self) -> str:
        return (f"the learner for every load ({self.runs} expert runs x {self.frames} frame(s)"
                f" drawn across loads {self.load[0]:g}-{self.load[1]:g} and rate permutations, "
                f"{self.dagger_rounds} DAgger round(s) of {self.dagger_runs} runs x "
                f"{self.dagger_frames} frame(s), {self.dagger_epochs} epochs each); a sweep of "
                "every learner against the expert "
                f"over {len(self.sweep_loads)} loads x every rates vector, {self.sweep_seeds} "
                f"paired runs x {self.sweep_frames} frames per cell")


# -- the steps (module-level functions: worker processes receive them by reference) ---------


class PipelineError(UnvailError):
    """The pipeline cannot start (bad option, output folder in the way)."""


@dataclass(frozen=True)
class PipelineConfig:
    """Sizes and options of one pipeline run (``DEMO`` and ``REPRODUCE`` are instances)."""

    name: str
    train_runs: int
    test_runs: int
    frames: int                       # frames per recorded run (1000 events each)
    epochs: int
    eval_runs: int
    eval_frames: int
    features: tuple[str, ...] = ("full",)
    batch_size: int = 32
    seed: int = 0                     # training seed (split, init, shuffles)
    scenario_seed: int | None = None  # None: the config's
    record_engine: str = "graph"
    eval_engine: str = "graph"
    eval_first_run: int = DEFAULT_FIRST_RUN
    new_rates: bool = True            # evaluate the new-rates scenarios too
    telemetry_period: int = 10        # positions / battery in the bags every N events
    dagger_rounds: int = 0        # DAgger rounds after the behavioural cloning
    dagger_runs: int = 2              # learner runs per round (unvail_policy.dagger.plan_dagger)
    dagger_frames: int = 0            # frames per DAgger run (0: ``frames``)
    dagger_epochs: int = 5            # epochs of each warm-started retraining
    dagger_lr: float | None = None    # their learning rate (None: the recipe's)
    dagger_augment: int = 0           # perturbed, expert-labelled copies per visited state
    dagger_features: tuple[str, ...] = ("full",)   # the learners DAgger improves
    eval_chunk_runs: int = 5          # closed-loop runs per step (a fixed split, see plan_steps)
    graph_runs: int = 0               # the headline's first runs also in the graph (direct eval)
    accuracy_runs: int = 0            # offline accuracy on the first N eval runs (0: all)
    grid: GridPlan | None = None      # the learner for every load and a sweep (grid_steps)
    note: str = ""

    def __post_init__(self) -> None:
        for name in ("train_runs", "test_runs", "frames", "epochs", "eval_runs", "eval_frames",
                     "batch_size"):
            v = getattr(self, name)
            if not isinstance(v, int) or v < 1:
                raise PipelineError(f"pipeline option {name} = {v!r} is invalid: allowed an "
                                    "integer >= 1")
        for name in ("dagger_rounds", "dagger_frames", "dagger_augment", "graph_runs",
                     "accuracy_runs"):
            v = getattr(self, name)
            if not isinstance(v, int) or v < 0:
                raise PipelineError(f"pipeline option {name} = {v!r} is invalid: allowed an "
                                    "integer >= 0")
        for name in ("dagger_runs", "dagger_epochs", "eval_chunk_runs"):
            v = getattr(self, name)
            if not isinstance(v, int) or v < 1:
                raise PipelineError(f"pipeline option {name} = {v!r} is invalid: allowed an "
                                    "integer >= 1")
        for name in ("record_engine", "eval_engine"):
            if getattr(self, name) not in ENGINES:
                raise PipelineError(f"pipeline option {name} = {getattr(self, name)!r}: "
                                    f"allowed {', '.join(ENGINES)}")
        if not self.features or any(f not in ("full", "paper") for f in self.features):
            raise PipelineError(f"pipeline option features = {self.features!r}: allowed "
                                "'full' and/or 'paper'")
        object.__setattr__(self, "features", tuple(dict.fromkeys(self.features)))
        if any(f not in ("full", "paper") for f in self.dagger_features):
            raise PipelineError(f"pipeline option dagger_features = {self.dagger_features!r}: "
                                "allowed 'full' and/or 'paper'")
        object.__setattr__(self, "dagger_features", tuple(self.dagger_features))

    def replace(self, **changes: Any) -> PipelineConfig:
        return dataclasses.replace(self, **{k: v for k, v in changes.items() if v is not None})

    def dagger(self, features: str = "full") -> Any:
        """The ``unvail_policy.dagger.DaggerConfig`` of these options for the learner of
        ``features`` (None: no DAgger for it)."""
        if not self.dagger_rounds or features not in self.dagger_features:
            return None
        from unvail_policy.dagger import DaggerConfig

        return DaggerConfig(rounds=self.dagger_rounds, runs=self.dagger_runs,
                            frames=self.dagger_frames or self.frames,
                            epochs=self.dagger_epochs, learning_rate=self.dagger_lr,
                            augment=self.dagger_augment)

    def describe(self) -> str:
        """One sentence: the sizes, next to the paper's."""
        dagger = (f"; then, for {', '.join(self.dagger_features)}, {self.dagger_rounds} "
                  f"DAgger round(s) of {self.dagger_runs} learner run(s) x "
                  f"{self.dagger_frames or self.frames} frames"
                  + (f" (+ {self.dagger_augment} perturbed cop"
                     + ("y" if self.dagger_augment == 1 else "ies") + " per state)"
                     if self.dagger_augment else "")
                  + f", {self.dagger_epochs} epochs each"
                  if self.dagger_rounds and self.dagger_features else "")
        grid = f"; then {self.grid.describe()}" if self.grid is not None else ""
        return (f"{self.note}: {self.train_runs} expert training run(s) and {self.test_runs} "
                f"test run(s) of {self.frames} frames (the paper: 10 runs of 50 frames x 1000 "
                f"events); training with the paper's recipe, {self.epochs} epochs (the "
                f"paper: 40), batch {self.batch_size}, features {', '.join(self.features)}"
                f"{dagger}; closed loop over {self.eval_runs} run(s) of {self.eval_frames} "
                f"frames per scenario and policy{grid}")

    def events(self, per_frame: int = 1000) -> dict[str, int]:
        """Events each stage runs, with ``per_frame`` events per frame."""
        scenarios = 3 if self.new_rates else 1
        dagger = (self.dagger_rounds + 1) * self.dagger_runs * (
            self.dagger_frames or self.frames) * per_frame if self.dagger_rounds else 0
        learners = len([f for f in self.features if f in self.dagger_features])
        return {"record": (self.train_runs + self.test_runs) * self.frames * per_frame,
                "dagger": learners * dagger,
                "evaluate": scenarios * (1 + len(self.features)) * self.eval_runs
                * self.eval_frames * per_frame}


#: DAgger as the pipelines run it (measured on the paper scale with the direct engine, 10
#: evaluation runs x 50 frames from run 1000; see docs/dagger.md): 4 rounds, each the learner on
#: 50 fresh runs for their first frame (the start-of-run transient, where the mean EDT per frame
#: is decided and the expert's demonstrations hold only one example per run), its states and
#: one perturbed copy of each (``unvail_policy.dagger.perturbed_states``) labelled by the expert,
#: then 5 warm-started epochs at learning rate 3e-4 on everything so far.
DAGGER_DEFAULTS: dict[str, Any] = {"dagger_rounds": 4, "dagger_runs": 50, "dagger_frames": 1,
                                   "dagger_epochs": 5, "dagger_lr": 3e-4, "dagger_augment": 1}

#: ``unvail demo``: sized by measurement: 251 s on the 2-core machine with everything in one
#: process (graph recording 110 000 events with the bag recorder 47 s; training 170 s, of
#: which 40 epochs on 80 000 samples ~55 s and 4 DAgger rounds of 25 fresh runs (+ their
#: perturbed copies) ~95 s; closed loop 120 000 events in 26 s). With 50 runs per round, as
#: ``reproduce``, it took 296 s for the same closed-loop agreement within noise (99.95
#: against 99.80 %). Fewer training runs cost accuracy fast (BC test accuracy 94.7 % with 6
#: runs, 96.1 % with 8, 98.5 % with 10, measured with the earlier features and the direct
#: engine's samples). The expert is recorded with the direct engine (the graph's bags, byte
#: for byte); every closed loop runs in the ROS graph, the expert's beside the training.
DEMO = PipelineConfig(
    name="demo", train_runs=10, test_runs=1, frames=10, epochs=40, eval_runs=2, eval_frames=10,
    features=("full",), record_engine="direct", eval_engine="graph",
    **{**DAGGER_DEFAULTS, "dagger_runs": 25}, note="demo scale")

#: ``unvail reproduce``: the paper's scale. The expert is recorded with the direct engine (the
#: graph's bags, byte for byte, ~5x faster). Closed loop: 30 runs of 50 frames per scenario
#: and policy in the direct engine, for the 95 % intervals of the paired differences (with
#: 20 runs the drops' interval is about +-0.1 %, the mean EDT's +-5 to 15 %: one early drop
#: moves a run's mean EDT by tens of per cent), and the headline (paper scenario, ``full``
#: learner and expert) on its first 5 runs in the ROS graph too, the learner inside the UAV
#: node, checked frame for frame against the direct engine. The offline accuracy (the learner
#: on the expert's states) on the first 5 of those runs, 250 000 states per scenario (on all
#: 30 it cost ~36 CPU seconds per scenario for ``full``). DAgger for the ``full`` learner.
REPRODUCE = PipelineConfig(
    name="reproduce", train_runs=10, test_runs=2, frames=50, epochs=40, eval_runs=30,
    eval_frames=50, features=("full", "paper"), record_engine="direct", eval_engine="direct",
    graph_runs=5, accuracy_runs=5, **DAGGER_DEFAULTS, grid=GridPlan(),
    note="the paper's scale")
