"""DAgger (Ross, Gordon & Bagnell 2011): behavioural cloning, then rounds of "run the learner,
let the expert label the states it visited, aggregate, retrain". Everything DAgger is lives here.

Why: a learner trained on the expert's states only (behavioural cloning) meets, in closed loop,
states the expert never produced once its first mistakes have moved the queues elsewhere; its
error there is not bounded by its offline accuracy. DAgger adds exactly those states, labelled
with the expert's decision, so the learner is trained on the distribution it induces.

Composed over behavioural cloning as ``imitation``'s ``DAggerTrainer`` is over its BC trainer:
``unvail_policy.train`` knows nothing of DAgger, this module calls its ``train`` once per round.
What this module owns:

- the rounds (``dagger``) and the entry point that reads data sets and writes the checkpoint,
  ``history``, ``metrics.json`` and ``dagger.json`` (``dagger_from_files``);
- relabelling (``relabel_with_expert``: the vectorised expert of ``unvail_model.expert``) and
  perturbation (``perturbed_states``, ``with_perturbed_copies``): the expert's queries;
- run allocation with the scenario and seed checks every entry point shares (``plan_dagger``,
  ``dagger_learner_runs``);
- the ``Collector`` protocol: where the on-policy states come from. The ``unvail.runs`` room
  implements it (``unvail.runs.collector.BagCollector`` records the learner's runs as bags
  with the direct engine and converts them with the expert's labels). The provenance's ``label``
  entry of what it returns gives the closed-loop agreement per round.

Each round retrains on every sample so far (the expert's demonstrations and all on-policy
samples): either warm-started from the previous round's weights for ``epochs`` epochs (fresh
Adam, the recipe's time decay over those epochs), or from scratch with the full recipe.

Importing this module does not import torch (the training is imported when a round trains), so
the data layer can relabel with it.
"""

from __future__ import annotations

import dataclasses
import json
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from unvail_model import rng as rngs
from unvail_model.config import ScenarioConfig
from unvail_model.expert import expert_ue_batch
from unvail_model.orbit import movement_rule_batch
from unvail_model.output import write_atomic
from unvail_model.samples import DatasetError, Samples, concat_samples

from .errors import PolicyError

if TYPE_CHECKING:
    from .checkpoint import TrainedModel
    from .train import TrainConfig, TrainResult

__all__ = [
    "DaggerConfig",
    "DaggerRound",
    "DaggerResult",
    "Collector",
    "DaggerPlan",
    "DAGGER_FIRST_RUN",
    "dagger_learner_runs",
    "frames_per_run",
    "check_scenario",
    "plan_dagger",
    "relabel_with_expert",
    "perturbed_states",
    "with_perturbed_copies",
    "dagger",
    "dagger_from_files",
]

#: The first run index of DAgger's learner runs: after the expert's training and test runs
#: (0 .. 11 at the paper's scale), before the evaluation runs (1000 by default).
DAGGER_FIRST_RUN = 100


class Collector(Protocol):
    """``collect(model, round) -> Samples``: the learner's closed-loop states in round
    ``round`` (1, 2, ...), labelled by the expert (``relabel_with_expert``)."""

    def __call__(self, model: TrainedModel, round: int, /) -> Samples: ...


@dataclass(frozen=True)
class DaggerConfig:
    """How many DAgger rounds, and how each retrains (``runs``/``frames`` are for the
    collector: on-policy runs per round and frames per run; 0 frames: the data set's).

    The defaults are what ``unvail demo`` / ``reproduce`` use (measured: docs/dagger.md): the
    learner on 50 fresh runs for their first frame per round, 5 warm-started epochs at
    learning rate 3e-4."""

    rounds: int = 4
    runs: int = 50
    frames: int = 1
    epochs: int = 5
    warm_start: bool = True
    learning_rate: float | None = 3e-4   # warm-start rounds; None: the recipe's
    augment: int = 1   # perturbed, expert-labelled copies of each visited state
    measure_final: bool = True   # one more collection, not trained on: the final agreement

    def __post_init__(self) -> None:
        for name, low in (("rounds", 0), ("runs", 1), ("frames", 0), ("epochs", 1),
                          ("augment", 0)):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < low:
                raise PolicyError(f"DAgger option {name} = {v!r} is invalid: allowed an "
                                  f"integer >= {low}")
        if self.learning_rate is not None and not self.learning_rate > 0:
            raise PolicyError(f"DAgger option learning_rate = {self.learning_rate!r} is "
                              "invalid: allowed a number > 0, or None for the recipe's")

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


@dataclass
class DaggerRound:
    """One round: the learner that was run, what it visited, and the retraining."""

    round: int
    samples_added: int        # samples the collector returned (visited states + their copies)
    agreement: float | None   # the learner's closed-loop agreement on the states it visited
    relabelled: int           # visited states where its decision was not the expert's
    total_samples: int        # the aggregate trained on after this round (0: not trained)
    runs: list[int] = field(default_factory=list)
    collect_seconds: float = 0.0
    train_seconds: float = 0.0
    metrics: dict[str, Any] = field(default_factory=dict)  # train/validation/test after retraining
    states_visited: int = 0   # states the learner visited (without perturbed copies)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def round_of(entry: dict[str, Any]) -> int:
    """The round number of a ``DaggerRound.to_dict`` entry, also of files written before the
    rename (key ``iteration``)."""
    return int(entry["round"] if "round" in entry else entry["iteration"])


@dataclass
class DaggerResult:
    """The final learner and the rounds that made it (round 0: behavioural cloning alone)."""

    model: TrainedModel
    result: TrainResult            # the last training (its history and metrics)
    initial: TrainResult           # the behavioural-cloning training
    rounds: list[DaggerRound]
    config: DaggerConfig
    seconds: float = 0.0
    histories: list[list[dict[str, float]]] = field(default_factory=list)  # per retraining

    def summary(self) -> dict[str, Any]:
        """JSON-ready: the configuration, per-round numbers, the final agreement."""
        final = next((r.agreement for r in reversed(self.rounds) if r.agreement is not None),
                     None)
        return {"algorithm": "DAgger (Ross, Gordon & Bagnell 2011)",
                "config": self.config.to_dict(), "seconds": self.seconds,
                "samples_added": sum(r.samples_added for r in self.rounds
                                     if r.total_samples),
                "final_agreement": final,
                "rounds": [r.to_dict() for r in self.rounds]}


# -- run allocation -------------------------------------------------------------------------
def dagger_learner_runs(rounds: int, runs: int, *, after: int, before: int) -> range:
    """The run indices of ``rounds`` DAgger collections of ``runs`` runs each (one more for the
    final measurement), fresh: from ``max(DAGGER_FIRST_RUN, after)``, all below ``before``."""
    first = max(DAGGER_FIRST_RUN, after)
    out = range(first, first + (rounds + 1) * runs)
    if out.stop > before:
        raise PolicyError(f"DAgger needs runs {out.start}..{out.stop - 1}, which reach the "
                          f"evaluation runs from {before}; use fewer --dagger-runs or rounds")
    return out


def frames_per_run(samples: Samples) -> int:
    """Frames per run of a data set (the most frames any run has; 1 for an empty one)."""
    if not len(samples):
        return 1
    return max(int(np.max(samples.frame[samples.run == r])) + 1 for r in samples.runs)


def _parts(prov: dict[str, Any]) -> list[dict[str, Any]]:
    parts = prov.get("parts")
    if not parts:
        return [prov]
    return [q for p in parts for q in _parts(p)]


def check_scenario(scenario: ScenarioConfig, demonstrations: Samples, *,
                   where: str = "the scenario") -> None:
    """Refuse to run DAgger in a scenario other than the one ``demonstrations`` were recorded
    in: the UE count, queue limit and sector count, and the seed(s) the data set records."""
    for what in ("ue_count", "queue_limit", "sector_count"):
        if getattr(scenario, what) != getattr(demonstrations, what):
            raise PolicyError(f"{where} has {what} = {getattr(scenario, what)}, the data set "
                              f"{getattr(demonstrations, what)}; DAgger must run the scenario "
                              "the data set was recorded in")
    seeds = demonstrations.provenance.get("seeds")
    if seeds is None:
        seeds = sorted({p.get("seed") for p in _parts(demonstrations.provenance)} - {None})
    if seeds and seeds != [scenario.seed]:
        raise PolicyError(f"the data set was recorded with seed(s) {seeds}, {where} has seed "
                          f"{scenario.seed}; DAgger must run the data set's scenario")


@dataclass(frozen=True)
class DaggerPlan:
    """Where DAgger's collector runs the learner: the scenario (checked against the data set),
    the fresh run indices to take in turn, frames per run, and the copies per visited state."""

    scenario: ScenarioConfig
    runs_per_round: int
    frames: int
    learner_runs: tuple[int, ...]
    augment: int


def plan_dagger(config: DaggerConfig, demonstrations: Samples, scenario: ScenarioConfig, *,
                before: int, test_samples: Samples | None = None,
                where: str = "the scenario") -> DaggerPlan:
    """The plan every entry point uses: ``check_scenario``, then learner runs after every run
    of the demonstrations and the test set (never a test run) and below ``before`` (the first
    evaluation run), ``config.frames`` frames per run (0: the demonstrations')."""
    check_scenario(scenario, demonstrations, where=where)
    used = list(demonstrations.runs) + (list(test_samples.runs) if test_samples else [])
    runs = dagger_learner_runs(config.rounds, config.runs, after=max(used, default=-1) + 1,
                               before=before)
    return DaggerPlan(scenario=scenario, runs_per_round=config.runs,
                      frames=config.frames or frames_per_run(demonstrations),
                      learner_runs=tuple(runs), augment=config.augment)


# -- relabelling and perturbation -----------------------------------------------------------
def relabel_with_expert(samples: Samples, scenario: ScenarioConfig) -> Samples:
    """``samples`` with ``ue`` and ``move`` replaced by the expert's decision on each state.

    The expert (``unvail_model.expert.expert_ue_batch``) uses ``scenario``'s ``queue_limit``,
    ``overflow_margin`` and ``service_threshold``; the move is the movement rule toward the
    expert's UE from ``uav_sector_before`` (the sector before the move). The provenance's
    ``label`` entry records this and how many recorded decisions were the expert's already
    (``recorded_agreement``: the closed-loop agreement of the policy that made them, on the
    states it visited).
    """
    if samples.queue_limit != scenario.queue_limit:
        raise DatasetError(f"the samples have queue_limit {samples.queue_limit}, the "
                           f"scenario {scenario.queue_limit}; relabel with their scenario")
    ue = expert_ue_batch(samples.queue_lengths, samples.active_ue,
                         queue_limit=scenario.queue_limit,
                         overflow_margin=scenario.overflow_margin,
                         service_threshold=scenario.service_threshold)
    n = len(samples)
    move = movement_rule_batch(samples.uav_sector_before, samples.ue_sectors[np.arange(n), ue],
                               samples.sector_count)
    same_ue = int(np.count_nonzero(ue == samples.ue))
    prov = dict(samples.provenance)
    prov["label"] = {
        "source": "expert",
        "what": "the expert's decision on each recorded state (unvail_model.expert."
                "expert_ue_batch: SPEC.md's rule with the scenario's queue_limit, "
                "overflow_margin and service_threshold; the move by the movement rule), not "
                "the recorded one",
        "thresholds": {"queue_limit": scenario.queue_limit,
                       "overflow_margin": scenario.overflow_margin,
                       "service_threshold": scenario.service_threshold},
        "samples": n,
        "recorded_agreement": same_ue / n if n else None,
        "relabelled": n - same_ue,
    }
    fields = {name: getattr(samples, name) for name in
              ("queue_lengths", "active_ue", "uav_sector_before", "ue_sectors", "run", "frame",
               "event")}
    return Samples(**fields, ue=ue, move=move, queue_limit=samples.queue_limit,
                   sector_count=samples.sector_count, provenance=prov)


def perturbed_states(samples: Samples, scenario: ScenarioConfig, *, copies: int,
                     rng: np.random.Generator, sigmas: tuple[float, ...] = (2.0, 15.0),
                     keep_active: float = 0.5, no_active: float = 0.5) -> Samples:
    """``copies`` perturbed copies of every state of ``samples``, labelled by the expert.

    DAgger's expert queries, widened: around each state the learner visited, states it may
    visit next. Each copy moves every queue length by a rounded normal step (standard deviation
    drawn per copy from ``sigmas``, in packets: 2 probes the thresholds and ties next to the
    state, 15 the neighbourhood), clipped to ``0 .. queue_limit``. It keeps the active UE with
    probability ``keep_active``; otherwise the active UE becomes "none" (a run's first event,
    when the expert serves the longest queue whatever the thresholds) with probability
    ``no_active``, else a UE drawn uniformly. The first event is one decision per run, so the
    learner's own runs show it rarely, but it sets the course of the whole first frame.
    Sectors, run, frame and event stay those of the original state; the UE and the move are
    the expert's (``relabel_with_expert``). Deterministic given ``rng``.
    """
    if copies < 0:
        raise ValueError(f"copies = {copies}; need a count >= 0")
    n, ue_count = samples.queue_lengths.shape
    if copies == 0 or n == 0:
        return samples.select(np.zeros(0, dtype=np.intp))
    reps = np.tile(np.arange(n), copies)
    q0 = samples.queue_lengths[reps].astype(np.int64)
    sigma = np.asarray(sigmas, dtype=np.float64)[rng.integers(0, len(sigmas), len(reps))]
    q = np.clip(np.rint(q0 + rng.standard_normal(q0.shape) * sigma[:, None]), 0,
                samples.queue_limit).astype(samples.queue_lengths.dtype)
    active = samples.active_ue[reps].astype(np.int64)
    redraw = rng.random(len(reps)) >= keep_active
    drawn = rng.integers(0, ue_count, int(redraw.sum()))
    drawn[rng.random(len(drawn)) < no_active] = -1
    active[redraw] = drawn
    fields = {name: getattr(samples, name)[reps] for name in
              ("uav_sector_before", "ue_sectors", "ue", "move", "run", "frame", "event")}
    prov = {"source": "perturbed states", "of": samples.provenance.get("source"),
            "copies": copies, "sigmas": list(sigmas), "keep_active": keep_active,
            "no_active": no_active,
            "what": "unvail_policy.dagger.perturbed_states: queue lengths + rounded normal "
                    "steps, active UE kept or redrawn, labelled by the expert"}
    perturbed = Samples(queue_lengths=q, active_ue=active.astype(samples.active_ue.dtype),
                        **fields, queue_limit=samples.queue_limit,
                        sector_count=samples.sector_count, provenance=prov)
    return relabel_with_expert(perturbed, scenario)


def with_perturbed_copies(visited: Samples, scenario: ScenarioConfig, *, copies: int,
                          round: int) -> Samples:
    """``visited`` and ``copies`` perturbed copies of each of its states, all labelled by the
    expert (``perturbed_states`` on stream ``PERTURB + round`` of the scenario's seed). The
    provenance's ``label`` (the round's closed-loop agreement) and ``dagger`` entries stay
    those of the visited states."""
    rng = rngs.stream(scenario.seed, 0, rngs.PERTURB + round)
    extra = perturbed_states(visited, scenario, copies=copies, rng=rng)
    both = concat_samples([visited, extra])
    both.provenance["label"] = visited.provenance["label"]
    both.provenance["dagger"] = visited.provenance["dagger"]
    both.provenance["perturbed_copies"] = {"copies": copies, "samples": len(extra)}
    return both


# -- the rounds -----------------------------------------------------------------------------
def _label_info(samples: Samples) -> tuple[float | None, int, int]:
    """(agreement, relabelled, states visited) from the provenance's ``label`` entry, which
    describes the visited states (``samples`` may hold perturbed copies besides them)."""
    lab = samples.provenance.get("label")
    if not isinstance(lab, dict) or lab.get("source") != "expert":
        raise PolicyError("DAgger's collector must return samples labelled by the expert "
                          "(provenance label.source = 'expert', e.g. "
                          "unvail_policy.dagger.relabel_with_expert)")
    return (lab.get("recorded_agreement"), int(lab.get("relabelled", 0)),
            int(lab.get("samples", len(samples))))


def dagger(demonstrations: Samples, *, collect: Collector, config: DaggerConfig | None = None,
           train_config: TrainConfig | None = None, test_samples: Samples | None = None,
           progress: bool = True, log: Callable[[str], None] | None = None,
           initial: TrainResult | None = None, runs_of: Callable[[int], list[int]] | None = None,
           ) -> DaggerResult:
    """Behavioural cloning on ``demonstrations``, then ``config.rounds`` DAgger rounds.

    ``initial`` skips the first training (a learner already trained on ``demonstrations``).
    ``runs_of(round)`` only annotates the rounds with the run indices the collector used.
    The training seed, split and recipe are ``train_config``'s in every round.
    """
    from .train import TrainConfig, train

    cfg = config or DaggerConfig()
    tcfg = train_config or TrainConfig()
    say = log or (lambda _msg: None)
    start = time.perf_counter()
    if initial is None:
        say(f"DAgger round 0: behavioural cloning on {len(demonstrations)} expert samples "
            f"({tcfg.epochs} epochs)")
        initial = train(demonstrations, config=tcfg, test_samples=test_samples,
                        progress=progress)
    result = initial
    model = initial.model
    parts = [demonstrations]
    rounds: list[DaggerRound] = []
    histories: list[list[dict[str, float]]] = []
    retrain = tcfg
    if cfg.warm_start:
        retrain = dataclasses.replace(tcfg, epochs=cfg.epochs, learning_rate=(
            cfg.learning_rate if cfg.learning_rate is not None else tcfg.learning_rate),
            decay=None)
    for rn in range(1, cfg.rounds + cfg.measure_final + 1):
        t0 = time.perf_counter()
        visited = collect(model, rn)
        collect_seconds = time.perf_counter() - t0
        agreement, relabelled, n_visited = _label_info(visited)
        rnd = DaggerRound(round=rn, samples_added=len(visited), agreement=agreement,
                          relabelled=relabelled, total_samples=0,
                          runs=runs_of(rn) if runs_of else [], collect_seconds=collect_seconds,
                          states_visited=n_visited)
        rounds.append(rnd)
        pct = "n/a" if agreement is None else f"{100 * agreement:.2f} %"
        if rn > cfg.rounds:
            say(f"DAgger: the final learner agrees with the expert on {pct} of the "
                f"{n_visited} states it visits ({relabelled} decisions differ)")
            break
        parts.append(visited)
        aggregate = concat_samples(parts)
        extra = len(visited) - n_visited
        say(f"DAgger round {rn}/{cfg.rounds}: the learner visited {n_visited} states, "
            f"agreement {pct} ({relabelled} relabelled"
            + (f"; + {extra} perturbed copies" if extra else "")
            + f"); retraining on {len(aggregate)} "
            f"samples ({retrain.epochs} epochs, "
            f"{'warm start' if cfg.warm_start else 'from scratch'})")
        t1 = time.perf_counter()
        result = train(aggregate, config=retrain, test_samples=test_samples, progress=progress,
                       init=model if cfg.warm_start else None,
                       provenance={"dagger_round": rn})
        rnd.train_seconds = time.perf_counter() - t1
        rnd.total_samples = len(aggregate)
        rnd.metrics = {k: {"accuracy": v.accuracy, "loss": v.loss, "samples": v.samples}
                       for k, v in result.metrics.items()}
        histories.append(result.history)
        model = result.model
    seconds = time.perf_counter() - start
    out = DaggerResult(model=model, result=result, initial=initial, rounds=rounds, config=cfg,
                       seconds=seconds, histories=histories)
    model.provenance["dagger"] = out.summary()
    return out


def dagger_from_files(train_paths: Sequence[str | Path], test_paths: Sequence[str | Path], *,
                      features: str, out_dir: str | Path, config: DaggerConfig,
                      scenario: ScenarioConfig, make_collector: Callable[[DaggerPlan], Collector],
                      before: int, epochs: int = 40, batch_size: int = 32, seed: int = 0,
                      progress: bool = True, threads: int = 2,
                      hidden: Sequence[int] | None = None,
                      log: Callable[[str], None] | None = None,
                      where: str = "the scenario") -> TrainResult:
    """``unvail_policy.train.train_from_files``, then ``config.rounds`` DAgger rounds.

    The plan (``plan_dagger``: the scenario and seed checks, fresh learner runs below
    ``before``) is made before any training, so a wrong scenario fails fast; then
    ``make_collector(plan)`` gives the collector. ``out_dir`` receives the last round's
    learner as the checkpoint, the history of every training (each row's ``dagger_round``: 0
    for the behavioural cloning), ``metrics.json`` with the rounds under ``dagger`` and
    ``dagger.json`` (the same entry). Returns the last training.
    """
    from .network import PAPER_HIDDEN
    from .train import load_training_data, train, write_training

    data = load_training_data(train_paths, test_paths, features=features, epochs=epochs,
                              batch_size=batch_size, seed=seed, threads=threads,
                              hidden=PAPER_HIDDEN if hidden is None else hidden)
    plan = plan_dagger(config, data.train, scenario, before=before, test_samples=data.test,
                       where=where)
    collect = make_collector(plan)
    result = train(data.train, config=data.config, test_samples=data.test, progress=progress,
                   provenance=data.files)
    history = [{**row, "dagger_round": 0} for row in result.history]
    done = dagger(data.train, collect=collect, config=config, train_config=data.config,
                  test_samples=data.test, progress=progress, log=log, initial=result,
                  runs_of=getattr(collect, "runs_of", None))
    trained = [r for r in done.rounds if r.total_samples]
    if trained:
        result = done.result
        result.model.provenance.update(data.files)
        for rnd, hist in zip(trained, done.histories, strict=True):
            epochs_before = len(history)
            history += [{**row, "epoch": epochs_before + row["epoch"],
                         "dagger_round": rnd.round} for row in hist]
    summary = done.summary()
    summary["behavioural_cloning"] = {
        name: {"accuracy": m.accuracy, "loss": m.loss, "samples": m.samples}
        for name, m in done.initial.metrics.items()}
    summary["behavioural_cloning_seconds"] = done.initial.seconds
    result.model.provenance["dagger"] = summary
    out = Path(out_dir)
    seconds = summary["behavioural_cloning_seconds"] + sum(
        r["train_seconds"] for r in summary["rounds"])
    write_training(out, result, history, extra_metrics={"dagger": summary, "seconds": seconds})
    write_atomic(out / "dagger.json", json.dumps(summary, indent=2) + "\n")
    return result
