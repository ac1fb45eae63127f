"""Closed-loop evaluation of a learner against the expert, on paired arrival seeds.

*Paired* means: for every scenario, the expert and the learner run with the same scenario
seed and the same run indices. Every random draw of a run comes from
``unvail_model.rng.stream(seed, run, kind)`` (traffic and service demands per UE, battery), and
none depends on the policy, so both policies face exactly the same packets; only their
decisions differ. An expert-vs-expert evaluation therefore gives identical metrics (tested).

What an evaluation measures, per scenario (the configured one and, by default, the two
new-rates scenarios of SPEC.md):

- both policies' per-frame metrics (EDT, drops, energy, longest session, ...), in the ROS graph
  by default;
- the relative difference of the learner's mean over frames from the expert's, per metric;
- *closed-loop agreement*: on the states the learner itself visits, how often its UE equals the
  one the expert would choose there (the expert rule is evaluated beside the learner in the UAV
  node; it costs a few microseconds per event);
- *offline accuracy*: the learner's accuracy, loss and confusion matrix on the expert's own
  states of the same runs (recorded with the direct engine, which gives the graph's events
  exactly). On the new-rates scenarios this is the number the paper reports as 79.44 %.

And, from the checkpoint: the accuracy / loss table of the training, validation and test sets
(``metrics.json`` written by ``unvail train``; the test set re-evaluated when one is given).
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from unvail_model import __version__
from unvail_model.config import ScenarioConfig, scenario_from_file
from unvail_model.errors import UnvailError
from unvail_model.expert import expert_ue
from unvail_model.metrics import FrameMetrics
from unvail_model.output import write_atomic, write_json_atomic
from unvail_model.policy import ExpertPolicy, Observation, Policy

from ..report.tables import csv_text
from .runner import ENGINES, EmulationResult, run_scenario

__all__ = [
    "EvaluationError",
    "COMPARED_METRICS",
    "SETS",
    "NEW_RATES_FILES",
    "DEFAULT_FIRST_RUN",
    "AgreementPolicy",
    "ClosedLoop",
    "ScenarioEvaluation",
    "Evaluation",
    "scenario_files",
    "closed_loop",
    "compare",
    "training_table",
    "evaluate_model",
    "write_evaluation",
    "relative_difference",
    "load_scenarios",
    "assemble_evaluation",
    "scenario_labels",
    "offline_accuracy",
]

#: Per-frame metrics compared between the policies (``FrameMetrics`` fields).
COMPARED_METRICS = ("edt", "delivered", "dropped", "energy", "service_time", "switches",
                    "longest_session", "moves")
#: The data sets of the accuracy / loss table, in order.
SETS = ("train", "validation", "test")
#: The new-rates scenarios (SPEC.md), next to the paper's parameter file.
NEW_RATES_FILES = ("new_rates_1.yaml", "new_rates_2.yaml")
#: Default first run index of an evaluation: far from the runs ``unvail record`` uses for
#: training and test sets (0 .. 11 at the paper's scale), so the arrivals are new to the learner.
DEFAULT_FIRST_RUN = 1000


class EvaluationError(UnvailError):
    """An evaluation cannot run or its outputs cannot be written; the message says why."""


# -- closed-loop agreement --------------------------------------------------------------------
class AgreementPolicy:
    """Wraps a policy and counts, per frame, how often its UE equals the expert's choice.

    The expert rule is evaluated on the very observation the wrapped policy decides on, so the
    count measures agreement on the states the wrapped policy itself visits (closed loop).
    ``reset`` is called once per run by both engines; runs are numbered from ``first_run`` in
    the order they start. Decisions are the wrapped policy's, unchanged.
    """

    def __init__(self, inner: Policy, *, first_run: int = 0) -> None:
        self.inner = inner
        self.name = inner.name
        self._first_run = first_run
        self._resets = 0
        self._run = first_run
        self._limit, self._margin, self._threshold, self._epf = 200, 40, 75, 1000
        #: ``(run, frame) -> [agreeing events, events]``
        self.counts: dict[tuple[int, int], list[int]] = {}

    def reset(self, scenario: ScenarioConfig, ue_sectors: tuple[int, ...]) -> None:
        self.inner.reset(scenario, ue_sectors)
        self._limit, self._margin = scenario.queue_limit, scenario.overflow_margin
        self._threshold, self._epf = scenario.service_threshold, scenario.events_per_frame
        self._run = self._first_run + self._resets
        self._resets += 1

    def decide(self, obs: Observation) -> tuple[int, int]:
        k, m = self.inner.decide(obs)
        want = expert_ue(obs.queue_lengths, obs.active_ue, self._limit, self._margin,
                         self._threshold)
        key = (self._run, obs.event // self._epf)
        c = self.counts.get(key)
        if c is None:
            c = self.counts[key] = [0, 0]
        c[0] += k == want
        c[1] += 1
        return k, m

    def run_counts(self, run: int) -> tuple[int, int]:
        """``(agreeing decisions, decisions)`` of one run, over all its frames."""
        cs = [c for (r, _), c in self.counts.items() if r == run]
        return sum(c[0] for c in cs), sum(c[1] for c in cs)

    @property
    def agreement(self) -> float:
        """Fraction of all decisions so far that equal the expert's (nan before any)."""
        agree = sum(c[0] for c in self.counts.values())
        total = sum(c[1] for c in self.counts.values())
        return agree / total if total else math.nan


# -- results ----------------------------------------------------------------------------------
@dataclass
class ClosedLoop:
    """One policy's closed-loop run of one scenario."""

    policy: str
    frames: list[FrameMetrics]
    runs: list[dict[str, Any]]
    events: int
    wall_time: float
    events_per_second: float
    completed: bool
    agreement: dict[tuple[int, int], list[int]] | None = None

    @classmethod
    def from_result(cls, result: EmulationResult,
                    agreement: AgreementPolicy | None = None) -> ClosedLoop:
        return cls(policy=result.policy, frames=list(result.frames), runs=list(result.runs),
                   events=result.events, wall_time=result.wall_time,
                   events_per_second=result.events_per_second, completed=result.completed,
                   agreement=dict(agreement.counts) if agreement is not None else None)

    @property
    def longest_session(self) -> int:
        """The longest session of any run (sessions not cut at frame boundaries)."""
        return max((int(r["longest_session"]) for r in self.runs), default=0)

    @property
    def agreement_rate(self) -> float | None:
        if self.agreement is None:
            return None
        total = sum(c[1] for c in self.agreement.values())
        return sum(c[0] for c in self.agreement.values()) / total if total else None

    def summary(self) -> dict[str, Any]:
        return {"policy": self.policy, "events": self.events, "wall_time": self.wall_time,
                "events_per_second": self.events_per_second, "completed": self.completed,
                "runs": self.runs, "longest_session": self.longest_session,
                "agreement": self.agreement_rate}


def relative_difference(learner: float, expert: float) -> float | None:
    """``(learner - expert) / |expert|``; ``None`` when the expert's value is 0."""
    if expert == 0:
        return None if learner != 0 else 0.0
    return (learner - expert) / abs(expert)


def _mean(values: Sequence[float]) -> float:
    return sum(values) / len(values) if values else math.nan


def _median(values: Sequence[float]) -> float:
    v = sorted(values)
    n = len(v)
    if not n:
        return math.nan
    return v[n // 2] if n % 2 else (v[n // 2 - 1] + v[n // 2]) / 2


def compare(expert: ClosedLoop, learner: ClosedLoop) -> dict[str, dict[str, Any]]:
    """Per metric: both policies' mean over the frames both have, and their differences;
    also ``edt_median`` (the median over frames) and ``longest_session_run`` (per run).

    Frames are paired by ``(run, frame)``; a frame one policy did not reach (its battery ran
    out, say) is left out of both means.
    """
    e = {(f.run, f.frame): f for f in expert.frames}
    lr = {(f.run, f.frame): f for f in learner.frames}
    keys = sorted(e.keys() & lr.keys())
    out: dict[str, dict[str, Any]] = {}
    for m in COMPARED_METRICS:
        me = _mean([float(getattr(e[k], m)) for k in keys])
        ml = _mean([float(getattr(lr[k], m)) for k in keys])
        out[m] = {"expert": me, "learner": ml, "difference": ml - me,
                  "relative_difference": relative_difference(ml, me) if keys else None}
    me, ml = (_median([e[k].edt for k in keys]), _median([lr[k].edt for k in keys]))
    out["edt_median"] = {"expert": me, "learner": ml, "difference": ml - me,
                         "relative_difference": relative_difference(ml, me) if keys else None}
    le, ll = expert.longest_session, learner.longest_session
    out["longest_session_run"] = {"expert": le, "learner": ll, "difference": ll - le,
                                  "relative_difference": relative_difference(ll, le)}
    return out


@dataclass
class ScenarioEvaluation:
    """The expert and the learner on one scenario, paired."""

    label: str
    scenario: ScenarioConfig
    expert: ClosedLoop
    learner: ClosedLoop
    accuracy: dict[str, Any] | None = None   # offline, on the expert's states of these runs

    def comparison(self) -> dict[str, dict[str, Any]]:
        return compare(self.expert, self.learner)

    @property
    def paired_frames(self) -> int:
        return len({(f.run, f.frame) for f in self.expert.frames}
                   & {(f.run, f.frame) for f in self.learner.frames})

    def frame_rows(self) -> list[dict[str, Any]]:
        """One row per paired frame: ``run, frame, expert_<metric>, learner_<metric>, ...``
        and the learner's closed-loop agreement with the expert in that frame."""
        e = {(f.run, f.frame): f for f in self.expert.frames}
        lr = {(f.run, f.frame): f for f in self.learner.frames}
        rows = []
        for key in sorted(e.keys() & lr.keys()):
            row: dict[str, Any] = {"run": key[0], "frame": key[1]}
            for m in COMPARED_METRICS:
                row[f"expert_{m}"] = getattr(e[key], m)
                row[f"learner_{m}"] = getattr(lr[key], m)
            c = (self.learner.agreement or {}).get(key)
            row["agreement"] = c[0] / c[1] if c and c[1] else ""
            rows.append(row)
        return rows

    def to_dict(self) -> dict[str, Any]:
        return {"label": self.label, "name": self.scenario.name,
                "arrival_rates": list(self.scenario.arrival_rates),
                "seed": self.scenario.seed, "runs": self.scenario.runs,
                "frames": self.scenario.frames,
                "events_per_frame": self.scenario.events_per_frame,
                "paired_frames": self.paired_frames,
                "expert": self.expert.summary(), "learner": self.learner.summary(),
                "agreement": self.learner.agreement_rate,
                "accuracy": self.accuracy, "comparison": self.comparison()}


@dataclass
class Evaluation:
    """Everything ``unvail evaluate`` measured (``to_dict`` is ``metrics.json``)."""

    model_dir: Path | None
    features: str | None
    training: dict[str, dict[str, Any]]
    confusion: list[list[int]] | None
    confusion_source: str | None
    scenarios: list[ScenarioEvaluation]
    settings: dict[str, Any] = field(default_factory=dict)
    history: list[dict[str, Any]] = field(default_factory=list)
    wall_time: float = 0.0

    def to_dict(self) -> dict[str, Any]:
        return {"format": "unvail-evaluation", "format_version": 1,
                "model": str(self.model_dir) if self.model_dir else None,
                "features": self.features, "settings": self.settings,
                "training": self.training,
                "confusion": {"source": self.confusion_source, "matrix": self.confusion,
                              "rows": "expert's UE", "columns": "learner's UE"},
                "scenarios": {s.label: s.to_dict() for s in self.scenarios},
                "history": self.history,
                "wall_time": self.wall_time,
                "versions": {"unvail": __version__}}


# -- pieces -----------------------------------------------------------------------------------
def scenario_files(config: Path, new_rates: bool | Sequence[Path] = True) -> list[Path]:
    """``config`` followed by the new-rates scenarios: the default files next to ``config``
    (``new_rates=True``), the given files, or none (``False`` / empty)."""
    files = [Path(config)]
    if new_rates is True:
        extra = [Path(config).parent / name for name in NEW_RATES_FILES]
        missing = [p for p in extra if not p.exists()]
        if missing:
            raise EvaluationError(f"new-rates scenario {missing[0]} does not exist; pass the "
                                  "files with --new-rates FILE..., or --no-new-rates")
        files += extra
    elif new_rates:
        files += [Path(p) for p in new_rates]
    return files


def _label(scenario: ScenarioConfig, taken: set[str]) -> str:
    base = "".join(c if c.isalnum() or c in "-_" else "_" for c in scenario.name) or "scenario"
    label, i = base, 2
    while label in taken:
        label, i = f"{base}_{i}", i + 1
    taken.add(label)
    return label


def closed_loop(scenario: ScenarioConfig, policy: Policy, *, engine: str, first_run: int,
                out_dir: Path | None, progress: bool, track_agreement: bool = False
                ) -> ClosedLoop:
    """Run ``policy`` on ``scenario`` (its runs, frames and seed) from run ``first_run``."""
    wrapped = AgreementPolicy(policy, first_run=first_run) if track_agreement else None
    result = run_scenario(scenario, engine=engine, first_run=first_run, out_dir=out_dir,
                          policy=wrapped if wrapped is not None else policy, progress=progress,
                          telemetry_period=0, isolated=engine == "graph")
    if result.interrupted:
        raise KeyboardInterrupt
    return ClosedLoop.from_result(result, wrapped)


def _eval_dict(result: Any, source: str) -> dict[str, Any]:
    return {"accuracy": float(result.accuracy), "loss": float(result.loss),
            "samples": int(result.samples), "source": source}


def training_table(model_dir: Path | None, *, model: Any = None,
                   test_paths: Sequence[Path] = ()) -> tuple[dict[str, dict[str, Any]],
                                                             list[list[int]] | None,
                                                             str | None]:
    """The accuracy / loss table (``SETS``), the confusion matrix and where it comes from.

    Train and validation come from the checkpoint's ``metrics.json``; test too unless
    ``test_paths`` are given, in which case the learner is re-evaluated on them. The confusion
    matrix is the test set's, else the validation set's.
    """
    table: dict[str, dict[str, Any]] = {}
    confusion: list[list[int]] | None = None
    source: str | None = None
    saved: dict[str, Any] = {}
    if model_dir is not None and (Path(model_dir) / "metrics.json").exists():
        try:
            saved = json.loads((Path(model_dir) / "metrics.json").read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError) as err:
            raise EvaluationError(f"{Path(model_dir) / 'metrics.json'} is unreadable ({err}); "
                                  "retrain, or remove the file to evaluate without it") from err
    for name in SETS:
        entry = saved.get(name)
        if isinstance(entry, dict) and "accuracy" in entry:
            table[name] = {"accuracy": entry["accuracy"], "loss": entry.get("loss"),
                           "samples": entry.get("samples"), "source": "metrics.json"}
    if test_paths and model is not None:
        from unvail_model.samples import concat_samples, load_samples
        from unvail_policy import evaluate_samples

        test = concat_samples([load_samples(p) for p in test_paths])
        result = evaluate_samples(model, test)
        table["test"] = _eval_dict(result, ", ".join(str(p) for p in test_paths))
        confusion, source = result.confusion.tolist(), table["test"]["source"]
    for name in ("test", "validation"):
        if confusion is None and isinstance(saved.get(name), dict) and "confusion" in saved[name]:
            confusion, source = saved[name]["confusion"], f"{name} set (metrics.json)"
    return table, confusion, source


def _read_history(model_dir: Path | None) -> list[dict[str, Any]]:
    if model_dir is None or not (Path(model_dir) / "history.json").exists():
        return []
    try:
        data = json.loads((Path(model_dir) / "history.json").read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError):
        return []
    return data if isinstance(data, list) else []


def _training_info(model_dir: Path | None) -> dict[str, Any]:
    """Training time and steps from the checkpoint's ``metrics.json`` (empty if absent)."""
    if model_dir is None:
        return {}
    try:
        saved = json.loads((Path(model_dir) / "metrics.json").read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError):
        return {}
    if "engine" in saved:   # checkpoints written before the key was renamed
        saved.setdefault("training_engine", saved.pop("engine"))
    return {k: saved[k] for k in ("seconds", "steps", "training_engine", "dagger")
            if k in saved}


def _offline_accuracy(model: Any, scenario: ScenarioConfig, first_run: int) -> dict[str, Any]:
    """The learner on the expert's states of ``scenario``'s runs (direct engine)."""
    from unvail_model.samples import expert_samples
    from unvail_policy import evaluate_samples

    samples = expert_samples(scenario, range(first_run, first_run + scenario.runs),
                             scenario.frames)
    result = evaluate_samples(model, samples)
    return {**_eval_dict(result, "expert states, direct engine, same runs"),
            "confusion": result.confusion.tolist()}


# -- the evaluation ---------------------------------------------------------------------------
def evaluate_model(model_dir: Path | None, scenarios: Sequence[ScenarioConfig], *,
                   engine: str = "graph", first_run: int = DEFAULT_FIRST_RUN,
                   test_paths: Sequence[Path] = (), out_dir: Path | None = None,
                   progress: bool = True, learner: Policy | None = None,
                   expert_cache: dict[Any, ClosedLoop] | None = None,
                   log: Callable[[str], None] | None = None) -> Evaluation:
    """Evaluate the checkpoint ``model_dir`` (or the policy ``learner``) against the expert.

    Each scenario runs as configured (``runs``, ``frames``, ``seed``), from run ``first_run``,
    with the expert and with the learner. ``out_dir`` receives each closed-loop run's
    ``frames.csv`` and ``summary.json`` under ``runs/<scenario>/<policy>/`` as it streams.
    ``expert_cache`` (a dict kept by the caller) lets several learners share the expert's runs.
    ``learner`` replaces the checkpoint's policy (then ``model_dir`` may be ``None`` and no
    accuracy is computed; an expert ``learner`` checks the pairing).
    """
    if engine not in ENGINES:
        raise EvaluationError(f"unknown engine {engine!r}; choose one of {', '.join(ENGINES)}")
    if not scenarios:
        raise EvaluationError("no scenario to evaluate")
    say = log or (lambda _msg: None)
    start = time.perf_counter()
    model = None
    features = None
    if model_dir is not None:
        from unvail_policy import load_checkpoint

        model = load_checkpoint(model_dir, scenario=scenarios[0])
        features = model.features.name
        for sc in scenarios[1:]:
            model.check_fits(sc, source=f"checkpoint {model_dir}")
    if learner is None:
        if model is None:  # no model_dir
            raise EvaluationError("evaluate_model needs a checkpoint directory or a learner")
        from unvail_policy import BcPolicy

        learner = BcPolicy(model, source=f"checkpoint {model_dir}")
    training, confusion, confusion_source = training_table(model_dir, model=model,
                                                           test_paths=test_paths)
    taken: set[str] = set()
    results: list[ScenarioEvaluation] = []
    for sc in scenarios:
        label = _label(sc, taken)
        rates = ", ".join(f"{r:g}" for r in sc.arrival_rates)
        say(f"scenario {label} (arrival rates {rates}): {sc.runs} run(s) x {sc.frames} "
            f"frames from run {first_run}, seed {sc.seed}, engine {engine}")
        key = (sc, first_run, engine)
        expert = expert_cache.get(key) if expert_cache is not None else None
        if expert is None:
            expert = closed_loop(sc, ExpertPolicy(), engine=engine, first_run=first_run,
                                 out_dir=out_dir / "runs" / label / "expert" if out_dir else None,
                                 progress=progress)
            if expert_cache is not None:
                expert_cache[key] = expert
        mine = closed_loop(sc, learner, engine=engine, first_run=first_run,
                           out_dir=out_dir / "runs" / label / "learner" if out_dir else None,
                           progress=progress, track_agreement=True)
        accuracy = _offline_accuracy(model, sc, first_run) if model is not None else None
        results.append(ScenarioEvaluation(label=label, scenario=sc, expert=expert,
                                          learner=mine, accuracy=accuracy))
    return assemble_evaluation(model_dir, features, results, engine=engine,
                               first_run=first_run, learner_name=learner.name,
                               test_paths=test_paths, table=(training, confusion,
                                                             confusion_source),
                               wall_time=time.perf_counter() - start)


def assemble_evaluation(model_dir: Path | None, features: str | None,
                        results: list[ScenarioEvaluation], *, engine: str, first_run: int,
                        learner_name: str, wall_time: float, test_paths: Sequence[Path] = (),
                        table: tuple[dict[str, dict[str, Any]], list[list[int]] | None,
                                     str | None] | None = None) -> Evaluation:
    """The ``Evaluation`` of closed loops already run (``evaluate_model``'s last step; the
    pipeline runs the closed loops as parallel steps and assembles them with this).
    ``table``: ``training_table``'s result (default: from ``model_dir``'s ``metrics.json``)."""
    training, confusion, confusion_source = (table if table is not None
                                             else training_table(model_dir))
    settings: dict[str, Any] = {"engine": engine, "first_run": first_run,
                "test": [str(p) for p in test_paths],
                "learner": learner_name, "scenarios": [s.scenario.name for s in results],
                "training": _training_info(model_dir)}
    return Evaluation(model_dir=Path(model_dir) if model_dir is not None else None,
                      features=features, training=training, confusion=confusion,
                      confusion_source=confusion_source, scenarios=results,
                      settings=settings, history=_read_history(model_dir),
                      wall_time=wall_time)


def scenario_labels(scenarios: Sequence[ScenarioConfig]) -> list[str]:
    """The label of each scenario in reports and file names (unique, in order)."""
    taken: set[str] = set()
    return [_label(sc, taken) for sc in scenarios]


def offline_accuracy(model_dir: Path, scenario: ScenarioConfig, first_run: int
                     ) -> dict[str, Any]:
    """The checkpoint's accuracy on the expert's states of ``scenario``'s runs from
    ``first_run`` (``ScenarioEvaluation.accuracy``)."""
    from unvail_policy import load_checkpoint

    return _offline_accuracy(load_checkpoint(model_dir, scenario=scenario), scenario,
                             first_run)


# -- files ------------------------------------------------------------------------------------
def _write_csv(path: Path, header: Sequence[str], rows: Sequence[Sequence[Any]]) -> Path:
    write_atomic(path, csv_text(header, rows))
    return path


def write_evaluation(evaluation: Evaluation, out_dir: Path) -> dict[str, Path]:
    """Write the evaluation's tables into ``out_dir``; returns ``{what: path}``.

    ``metrics.json`` (everything), ``training_metrics.csv`` (set, accuracy, loss, samples),
    ``confusion.csv`` (rows: expert's UE, columns: learner's UE), ``frames_<scenario>.csv``
    (paired per-frame metrics of both policies), ``comparison.csv`` (per scenario and metric:
    means and relative difference) and ``scenario_accuracy.csv`` (offline accuracy and
    closed-loop agreement per scenario).
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    files: dict[str, Path] = {}
    files["training_metrics"] = _write_csv(
        out / "training_metrics.csv", ("set", "accuracy", "loss", "samples", "source"),
        [(name, t["accuracy"], t["loss"], t["samples"], t["source"])
         for name, t in evaluation.training.items()])
    if evaluation.confusion is not None:
        n = len(evaluation.confusion)
        files["confusion"] = _write_csv(
            out / "confusion.csv", ("expert_ue", *[f"learner_ue_{j}" for j in range(n)]),
            [(i, *row) for i, row in enumerate(evaluation.confusion)])
    comparison_rows = []
    accuracy_rows = []
    for s in evaluation.scenarios:
        rows = s.frame_rows()
        header = list(rows[0]) if rows else ["run", "frame"]
        files[f"frames_{s.label}"] = _write_csv(out / f"frames_{s.label}.csv", header,
                                                [[r[h] for h in header] for r in rows])
        for metric, c in s.comparison().items():
            comparison_rows.append((s.label, metric, c["expert"], c["learner"],
                                    c["difference"], c["relative_difference"]))
        acc = s.accuracy or {}
        accuracy_rows.append((s.label, " ".join(f"{r:g}" for r in s.scenario.arrival_rates),
                              acc.get("accuracy"), acc.get("loss"), acc.get("samples"),
                              s.learner.agreement_rate))
    files["comparison"] = _write_csv(
        out / "comparison.csv",
        ("scenario", "metric", "expert", "learner", "difference", "relative_difference"),
        comparison_rows)
    files["scenario_accuracy"] = _write_csv(
        out / "scenario_accuracy.csv",
        ("scenario", "arrival_rates", "accuracy", "loss", "samples", "agreement"),
        accuracy_rows)
    try:
        write_json_atomic(out / "metrics.json", evaluation.to_dict())
    except OSError as err:
        raise EvaluationError(f"cannot write {out / 'metrics.json'}: {err}") from err
    files["metrics"] = out / "metrics.json"
    return files


def load_scenarios(files: Sequence[Path], *, runs: int | None, frames: int | None,
                   seed: int | None) -> list[ScenarioConfig]:
    """The scenarios of ``files`` with ``runs`` / ``frames`` / ``seed`` overridden if given."""
    changes = {k: v for k, v in (("runs", runs), ("frames", frames), ("seed", seed))
               if v is not None}
    return [scenario_from_file(p).replace(**changes) if changes else scenario_from_file(p)
            for p in files]
