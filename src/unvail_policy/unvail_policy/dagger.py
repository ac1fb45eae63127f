"""DAgger (Ross, Gordon & Bagnell 2011): behavioural cloning, then rounds of "run the learner,
let the expert label the states it visited, aggregate, retrain".

Why: a learner trained on the expert's states only (behavioural cloning) meets, in closed loop,
states the expert never produced once its first mistakes have moved the queues elsewhere; its
error there is not bounded by its offline accuracy. DAgger adds exactly those states, labelled
with the expert's decision, so the learner is trained on the distribution it induces.

This module is the loop only; where the on-policy states come from is the caller's
``collect(model, iteration)``, which must return ``Samples`` of the learner's closed-loop runs
*labelled by the expert* (``unvail.pipeline.BagCollector`` records bags with the direct engine
and converts them with ``label="expert"``). Its provenance's ``label`` entry supplies the
closed-loop agreement per round (how often the learner's recorded decision was the expert's).

Each round retrains on every sample so far (the expert's demonstrations and all on-policy
samples): either warm-started from the previous round's weights for ``epochs`` epochs (fresh
Adam, the recipe's time decay over those epochs), or from scratch with the full recipe.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from unvail_model.samples import Samples, concat_samples

from .checkpoint import TrainedModel
from .errors import PolicyError
from .train import TrainConfig, TrainResult, train

__all__ = ["DaggerConfig", "DaggerRound", "DaggerResult", "Collector", "dagger"]

#: ``collect(model, iteration) -> Samples``: the learner's closed-loop states, expert-labelled.
Collector = Callable[[TrainedModel, int], Samples]


@dataclass(frozen=True)
class DaggerConfig:
    """How many DAgger rounds, and how each retrains (``runs``/``frames`` are for the caller's
    collector: on-policy runs per round and frames per run; 0 frames: the caller's default).

    The defaults are what ``unvail demo`` / ``reproduce`` use (measured: docs/dagger.md): the
    learner on 50 fresh runs for their first frame per round, 5 warm-started epochs at
    learning rate 3e-4."""

    iterations: int = 4
    runs: int = 50
    frames: int = 1
    epochs: int = 5
    warm_start: bool = True
    learning_rate: float | None = 3e-4   # warm-start rounds; None: the recipe's
    augment: int = 1   # for the caller's collector: perturbed, expert-labelled copies per state
    measure_final: bool = True   # one more collection, not trained on: the final agreement

    def __post_init__(self) -> None:
        for name, low in (("iterations", 0), ("runs", 1), ("frames", 0), ("epochs", 1),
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

    iteration: int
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


def _label_info(samples: Samples) -> tuple[float | None, int, int]:
    """(agreement, relabelled, states visited) from the provenance's ``label`` entry, which
    describes the visited states (``samples`` may hold perturbed copies besides them)."""
    lab = samples.provenance.get("label")
    if not isinstance(lab, dict) or lab.get("source") != "expert":
        raise PolicyError("DAgger's collector must return samples labelled by the expert "
                          "(provenance label.source = 'expert', e.g. "
                          "unvail.dataset.samples_from_bags(..., label='expert'))")
    return (lab.get("recorded_agreement"), int(lab.get("relabelled", 0)),
            int(lab.get("samples", len(samples))))


def dagger(demonstrations: Samples, *, collect: Collector, config: DaggerConfig | None = None,
           train_config: TrainConfig | None = None, test_samples: Samples | None = None,
           progress: bool = True, log: Callable[[str], None] | None = None,
           initial: TrainResult | None = None, runs_of: Callable[[int], list[int]] | None = None,
           ) -> DaggerResult:
    """Behavioural cloning on ``demonstrations``, then ``config.iterations`` DAgger rounds.

    ``initial`` skips the first training (a learner already trained on ``demonstrations``).
    ``runs_of(iteration)`` only annotates the rounds with the run indices the collector used.
    The training seed, split and recipe are ``train_config``'s in every round.
    """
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
    for it in range(1, cfg.iterations + cfg.measure_final + 1):
        t0 = time.perf_counter()
        visited = collect(model, it)
        collect_seconds = time.perf_counter() - t0
        agreement, relabelled, n_visited = _label_info(visited)
        rnd = DaggerRound(iteration=it, samples_added=len(visited), agreement=agreement,
                          relabelled=relabelled, total_samples=0,
                          runs=runs_of(it) if runs_of else [], collect_seconds=collect_seconds,
                          states_visited=n_visited)
        rounds.append(rnd)
        pct = "n/a" if agreement is None else f"{100 * agreement:.2f} %"
        if it > cfg.iterations:
            say(f"DAgger: the final learner agrees with the expert on {pct} of the "
                f"{n_visited} states it visits ({relabelled} decisions differ)")
            break
        parts.append(visited)
        aggregate = concat_samples(parts)
        extra = len(visited) - n_visited
        say(f"DAgger round {it}/{cfg.iterations}: the learner visited {n_visited} states, "
            f"agreement {pct} ({relabelled} relabelled"
            + (f"; + {extra} perturbed copies" if extra else "")
            + f"); retraining on {len(aggregate)} "
            f"samples ({retrain.epochs} epochs, "
            f"{'warm start' if cfg.warm_start else 'from scratch'})")
        t1 = time.perf_counter()
        result = train(aggregate, config=retrain, test_samples=test_samples, progress=progress,
                       init=model if cfg.warm_start else None,
                       provenance={"dagger_iteration": it})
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
