"""The steps of ``unvail demo`` / ``unvail reproduce`` (``plan_steps``) and the functions
they call. Worker processes receive each function by reference, so they are module-level;
each takes everything it needs as arguments and returns a picklable value.

Which steps exist and how the closed loops are split into stretches of runs depend on the
``PipelineConfig`` only, never on the number of workers: every worker count gives the same
numbers (tests/test_pipeline_steps.py).

Adding a step (helper steps of a sweep or a generalist learner, say): append a
``Step(name, function, args, after=..., cost=...)`` in ``plan_steps``; ``Ref(name)`` in its
arguments stands for another step's value (``unvail.pipeline.steps``). A step whose name
matches no phase of ``pipeline._phase`` is timed under its own name.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from unvail_model.errors import UnvailError
from unvail_model.output import frames_csv_text, write_atomic, write_json_atomic
from unvail_model.summary import summary_dict

from ..runs.evaluate import ClosedLoop, Evaluation, offline_accuracy, write_evaluation
from .config import PipelineConfig
from .grid_steps import plan_grid_steps
from .steps import Ref, Step

if TYPE_CHECKING:
    from unvail_model.config import ScenarioConfig


__all__ = ["plan_steps", "graph_check_runs", "graph_check", "merge_closed_loops",
           "write_closed_loop", "PipelineStepError"]


class PipelineStepError(UnvailError):
    """A pipeline step got inputs it cannot combine; the message says which."""


def graph_check_runs(cfg: PipelineConfig) -> int:
    """Runs of the headline closed loop also run in the graph (0: none, or all are)."""
    return min(cfg.graph_runs, cfg.eval_runs) if cfg.eval_engine != "graph" else 0


# -- the steps (module-level functions: worker processes receive them by reference) ---------
def _record_step(config_file: Path, data: Path, name: str, first: int, count: int,
                 cfg: PipelineConfig, progress: bool) -> tuple[dict[str, Any], dict[str, Any]]:
    from unvail_model.config import scenario_from_file

    from ..runs.record import record_set

    entry, parameters, interrupted = record_set(
        scenario_from_file(config_file), data, name, first, count, engine=cfg.record_engine,
        frames=cfg.frames, seed=cfg.scenario_seed, telemetry_period=cfg.telemetry_period,
        force=True, progress=progress)
    if interrupted:
        raise KeyboardInterrupt
    return entry, parameters


def _train_step(cfg: PipelineConfig, features: str, out: Path, config_file: Path,
                progress: bool) -> dict[str, Any]:
    from unvail_model.config import scenario_from_file
    from unvail_policy.dagger import dagger_from_files
    from unvail_policy.train import train_from_files

    from ..runs.collector import BagCollector
    from .steps import step_log

    data = out / "data"
    dagger = cfg.dagger(features)
    common: dict[str, Any] = {
        "features": features, "out_dir": out / f"model_{features}", "epochs": cfg.epochs,
        "batch_size": cfg.batch_size, "seed": cfg.seed, "progress": progress}
    train_files = ([data / "train.npz"], [data / "test.npz"])
    if dagger is None:
        tr = train_from_files(*train_files, **common)
    else:
        sc = scenario_from_file(config_file)
        if cfg.scenario_seed is not None:
            sc = sc.replace(seed=cfg.scenario_seed)
        tr = dagger_from_files(
            *train_files, **common, config=dagger, scenario=sc, log=step_log,
            before=cfg.eval_first_run, where=f"scenario {config_file}",
            make_collector=functools.partial(BagCollector.from_plan,
                                             out_dir=data / f"dagger_{features}"))
    training: dict[str, Any] = {**tr.metrics_dict(), "seconds": tr.seconds, "steps": tr.steps}
    if dagger is not None:
        training["dagger"] = tr.model.provenance.get("dagger")
    for name in training:
        if isinstance(training[name], dict):
            training[name].pop("confusion", None)
    return training


def _closed_loop_step(scenario: ScenarioConfig, model_dir: Path | None, engine: str,
                      first_run: int, out_dir: Path | None, progress: bool) -> ClosedLoop:
    """The expert (``model_dir`` None) or the checkpoint's learner (with its agreement) on
    ``scenario``'s runs from ``first_run``."""
    from unvail_model.policy import ExpertPolicy

    from ..runs.evaluate import closed_loop

    if model_dir is None:
        return closed_loop(scenario, ExpertPolicy(), engine=engine, first_run=first_run,
                           out_dir=out_dir, progress=progress)
    from unvail_policy import BcPolicy, load_checkpoint

    model = load_checkpoint(model_dir, scenario=scenario)
    return closed_loop(scenario, BcPolicy(model, source=f"checkpoint {model_dir}"),
                       engine=engine, first_run=first_run, out_dir=out_dir, progress=progress,
                       track_agreement=True)


def _evaluation_step(cfg: PipelineConfig, model_dir: Path, eval_dir: Path,
                     scenarios: list[Any], labels: list[str],
                     experts: list[list[ClosedLoop]], learners: list[list[ClosedLoop]],
                     accuracies: list[dict[str, Any]]) -> Evaluation:
    """Merge the closed-loop steps of one learner into its ``Evaluation``; write it."""
    from unvail_policy import load_checkpoint

    from ..runs.evaluate import ScenarioEvaluation, assemble_evaluation

    model = load_checkpoint(model_dir, scenario=scenarios[0])
    for sc in scenarios[1:]:
        model.check_fits(sc, source=f"checkpoint {model_dir}")
    results = []
    for sc, label, e_parts, l_parts, acc in zip(scenarios, labels, experts, learners,
                                                accuracies, strict=True):
        expert, learner = merge_closed_loops(e_parts), merge_closed_loops(l_parts)
        for who, loop in (("expert", expert), ("learner", learner)):
            write_closed_loop(loop, sc, cfg.eval_engine, eval_dir / "runs" / label / who)
        results.append(ScenarioEvaluation(label=label, scenario=sc, expert=expert,
                                          learner=learner, accuracy=acc))
    wall = sum(r.learner.wall_time for r in results)
    evaluation = assemble_evaluation(model_dir, model.features.name, results,
                                     engine=cfg.eval_engine, first_run=cfg.eval_first_run,
                                     learner_name=results[0].learner.policy, wall_time=wall)
    evaluation.settings["command"] = f"unvail {cfg.name}"
    write_evaluation(evaluation, eval_dir)
    return evaluation


def _accuracy_step(model_dir: Path, scenario: ScenarioConfig, first_run: int
                   ) -> dict[str, Any]:
    """The offline accuracy on the expert's states of ``scenario``'s runs from ``first_run``
    (its ``source`` names the runs)."""
    acc = offline_accuracy(model_dir, scenario, first_run)
    last = first_run + scenario.runs - 1
    acc["source"] = f"expert states of runs {first_run}..{last}, direct engine"
    return acc


def graph_check(graph: ClosedLoop, direct: ClosedLoop, scenario: str) -> dict[str, Any]:
    """Whether the graph's frames equal the direct engine's for the graph's runs."""
    runs = sorted({f.run for f in graph.frames})
    mine = [f for f in direct.frames if f.run in set(runs)]
    return {"scenario": scenario, "runs": runs, "events": graph.events,
            "events_per_second": graph.events_per_second, "wall_time": graph.wall_time,
            "identical": graph.frames == mine and graph.completed,
            "agreement": graph.agreement_rate}


def _chunks(first: int, count: int, size: int) -> list[tuple[int, int]]:
    return [(a, min(size, first + count - a)) for a in range(first, first + count, size)]


#: Estimated CPU seconds per event (per sample and epoch for training; orders ready steps
#: only), measured on the paper's scale (``pipeline.json``'s ``cpu_seconds``).
_COST = {"record_graph": 1 / 2750, "record_direct": 1 / 20000, "loop_graph": 1 / 10000,
         "expert_direct": 1 / 1000000, "learner_direct": 1 / 60000,
         "train_full": 10e-6, "train_paper": 5e-6, "accuracy_full": 24e-6,
         "accuracy_paper": 9e-6}


def plan_steps(cfg: PipelineConfig, out: Path, config_file: Path, scenarios: list[Any], *,
               progress: bool) -> list[Step]:
    """The pipeline's steps (``unvail.pipeline.steps``). Which steps exist and how the
    closed loops are split into stretches of ``eval_chunk_runs`` runs depend on ``cfg``
    only, never on the number of workers, so every worker count gives the same values."""
    from ..runs.evaluate import scenario_labels

    data = out / "data"
    epf = scenarios[0].events_per_frame
    rec_cost = _COST[f"record_{cfg.record_engine}"] * cfg.frames * epf
    steps = [Step("record_train", _record_step, (config_file, data, "train", 0,
                                                 cfg.train_runs, cfg, progress),
                  cost=rec_cost * cfg.train_runs),
             Step("record_test", _record_step, (config_file, data, "test", cfg.train_runs,
                                                cfg.test_runs, cfg, progress),
                  cost=rec_cost * cfg.test_runs)]
    samples = cfg.train_runs * cfg.frames * epf
    for f in cfg.features:
        d = cfg.dagger(f)
        epochs = cfg.epochs + (d.rounds * d.epochs * 1.5 if d else 0)
        cost = samples * epochs * _COST[f"train_{f}"]
        steps.append(Step(f"train_{f}", _train_step, (cfg, f, out, config_file, progress),
                          after=("record_train", "record_test"), cost=cost))
    labels = scenario_labels(scenarios)
    loop_events = cfg.eval_frames * epf
    chunks = _chunks(cfg.eval_first_run, cfg.eval_runs, cfg.eval_chunk_runs)
    engine = cfg.eval_engine
    expert_cost = _COST["loop_graph" if engine == "graph" else "expert_direct"] * loop_events
    learner_cost = _COST["loop_graph" if engine == "graph" else "learner_direct"] * loop_events
    for sc, label in zip(scenarios, labels, strict=True):
        for a, n in chunks:
            steps.append(Step(f"expert_{label}_{a}", _closed_loop_step,
                              (sc.replace(runs=n), None, engine, a, None, progress),
                              cost=expert_cost * n))
    for f in cfg.features:
        model_dir = out / f"model_{f}"
        for sc, label in zip(scenarios, labels, strict=True):
            for a, n in chunks:
                steps.append(Step(f"{f}_{label}_{a}", _closed_loop_step,
                                  (sc.replace(runs=n), model_dir, engine, a, None, progress),
                                  after=(f"train_{f}",), cost=learner_cost * n))
            acc_runs = min(cfg.accuracy_runs or cfg.eval_runs, cfg.eval_runs)
            steps.append(Step(f"accuracy_{f}_{label}", _accuracy_step,
                              (model_dir, sc.replace(runs=acc_runs), cfg.eval_first_run),
                              after=(f"train_{f}",),
                              cost=_COST[f"accuracy_{f}"] * acc_runs * loop_events))
        steps.append(Step(
            f"evaluate_{f}", _evaluation_step,
            (cfg, model_dir, out / f"eval_{f}", scenarios, labels,
             [[Ref(f"expert_{lb}_{a}") for a, _ in chunks] for lb in labels],
             [[Ref(f"{f}_{lb}_{a}") for a, _ in chunks] for lb in labels],
             [Ref(f"accuracy_{f}_{lb}") for lb in labels]), cost=3.0))
        steps.append(Step(f"report_{f}", _report_step, (out / f"eval_{f}",),
                          after=(f"evaluate_{f}",), cost=5.0))
    k = graph_check_runs(cfg)
    if k:
        sc = scenarios[0].replace(runs=k)
        g_cost = _COST["loop_graph"] * loop_events * k
        steps.append(Step(f"graph_expert_{labels[0]}", _closed_loop_step,
                          (sc, None, "graph", cfg.eval_first_run,
                           out / "graph_check" / labels[0] / "expert", progress),
                          cost=g_cost))
        f = cfg.features[0]
        steps.append(Step(f"graph_{f}_{labels[0]}", _closed_loop_step,
                          (sc, out / f"model_{f}", "graph", cfg.eval_first_run,
                           out / "graph_check" / labels[0] / "learner", progress),
                          after=(f"train_{f}",), cost=g_cost))
    return steps + plan_grid_steps(cfg, out, config_file, epf, progress=progress)


def _report_step(eval_dir: Path) -> Path:
    from ..report.report import write_report

    return write_report(eval_dir)


def merge_closed_loops(parts: Sequence[ClosedLoop]) -> ClosedLoop:
    """One policy's closed loop from loops over consecutive stretches of runs, in run order.

    Every run draws from its own streams and the policy is reset per run, so the frames, runs
    and agreement counts equal one loop over all the runs; ``wall_time`` is the parts' sum.
    """
    if not parts:
        raise PipelineStepError("no closed loop to merge")
    if len({p.policy for p in parts}) != 1:
        raise PipelineStepError("closed loops of different policies cannot be merged: "
                              + ", ".join(sorted({p.policy for p in parts})))
    parts = sorted(parts, key=lambda p: min((f.run for f in p.frames), default=0))
    agreement: dict[tuple[int, int], list[int]] | None = None
    if any(p.agreement is not None for p in parts):
        agreement = {}
        for p in parts:
            agreement.update(p.agreement or {})
    wall = sum(p.wall_time for p in parts)
    events = sum(p.events for p in parts)
    run_time = sum(p.events / p.events_per_second for p in parts if p.events_per_second)
    return ClosedLoop(policy=parts[0].policy, frames=[f for p in parts for f in p.frames],
                      runs=[r for p in parts for r in p.runs], events=events, wall_time=wall,
                      events_per_second=events / run_time if run_time else 0.0,
                      completed=all(p.completed for p in parts), agreement=agreement)


def write_closed_loop(loop: ClosedLoop, scenario: ScenarioConfig, engine: str,
                      out_dir: Path) -> None:
    """``frames.csv`` and ``summary.json`` of ``loop`` in ``out_dir`` (what ``closed_loop``
    writes as it streams)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    write_atomic(out / "frames.csv", frames_csv_text(loop.frames))
    run_time = loop.events / loop.events_per_second if loop.events_per_second else 0.0
    write_json_atomic(out / "summary.json", summary_dict(
        engine=engine, policy=loop.policy, scenario=scenario, runs=loop.runs,
        frames=loop.frames, wall_time=loop.wall_time, run_time=run_time,
        completed=loop.completed, interrupted=False))
