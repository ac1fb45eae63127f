"""The whole job, as one library call: record expert bags -> data set -> training ->
closed-loop evaluation -> report. ``unvail demo`` and ``unvail reproduce`` are this function
with two embedded configurations (``DEMO``, ``REPRODUCE``).

Output folder layout (``out``)::

    data/            unvail record's outputs: train_bag/, test_bag/ (rosbag2/MCAP), train.npz,
                     test.npz, record.json
    model_<features>/  checkpoint, history.csv, metrics.json (unvail train)
    eval_<features>/   metrics.json, CSVs, figures, report.md (unvail evaluate)
    report.md        every learner's tables and figures, with the paper's numbers beside ours
    pipeline.json    the configuration, each step's wall time and the headline numbers

Runs: the training set is runs ``0 .. train_runs-1``, the test set the next ``test_runs`` runs
(``unvail record``), the closed-loop evaluation starts at run ``eval_first_run`` (1000), so no
evaluated arrival sequence was seen in training. The expert's closed-loop runs are shared by
all learners (same seeds, same result).
"""

from __future__ import annotations

import dataclasses
import functools
import os
import platform
import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any

from unvail_model import __version__
from unvail_model.errors import UnvailError
from unvail_model.output import write_json_atomic

from .evaluate import (
    DEFAULT_FIRST_RUN,
    ClosedLoop,
    Evaluation,
    evaluate_model,
    load_scenarios,
    scenario_files,
    write_evaluation,
)
from .runner import ENGINES

__all__ = ["PipelineConfig", "PipelineResult", "PipelineError", "DEMO", "REPRODUCE",
           "DAGGER_DEFAULTS", "OUTPUTS", "prepare_out_dir", "run_pipeline", "headline",
           "relative_to_cwd"]

#: What ``run_pipeline`` writes at the top of ``out`` (``--force`` removes exactly these).
OUTPUTS = ("data", "report.md", "pipeline.json")
_OUTPUT_PREFIXES = ("model_", "eval_")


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
    note: str = ""

    def __post_init__(self) -> None:
        for name in ("train_runs", "test_runs", "frames", "epochs", "eval_runs", "eval_frames",
                     "batch_size"):
            v = getattr(self, name)
            if not isinstance(v, int) or v < 1:
                raise PipelineError(f"pipeline option {name} = {v!r} is invalid: allowed an "
                                    "integer >= 1")
        for name in ("dagger_rounds", "dagger_frames", "dagger_augment"):
            v = getattr(self, name)
            if not isinstance(v, int) or v < 0:
                raise PipelineError(f"pipeline option {name} = {v!r} is invalid: allowed an "
                                    "integer >= 0")
        for name in ("dagger_runs", "dagger_epochs"):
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
        return (f"{self.note}: {self.train_runs} expert training run(s) and {self.test_runs} "
                f"test run(s) of {self.frames} frames (the paper: 10 runs of 50 frames x 1000 "
                f"events); training with the paper's recipe, {self.epochs} epochs (the "
                f"paper: 40), batch {self.batch_size}, features {', '.join(self.features)}"
                f"{dagger}; closed loop over {self.eval_runs} run(s) of {self.eval_frames} "
                "frames per scenario and policy")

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

#: ``unvail demo``: sized by measurement: 251 s on the 2-core machine (graph recording 110 000
#: events with the bag recorder 47 s; training 170 s, of which 40 epochs on 80 000 samples
#: ~55 s and 4 DAgger rounds of 25 fresh runs (+ their perturbed copies) ~95 s; closed loop
#: 120 000 events in 26 s). With 50 runs per round, as ``reproduce``, it took 296 s for the
#: same closed-loop agreement within noise (99.95 against 99.80 %). Fewer training runs cost
#: accuracy fast (BC test accuracy 94.7 % with 6 runs, 96.1 % with 8, 98.5 % with 10, measured
#: with the earlier features and the direct engine's samples).
DEMO = PipelineConfig(
    name="demo", train_runs=10, test_runs=1, frames=10, epochs=40, eval_runs=2, eval_frames=10,
    features=("full",), **{**DAGGER_DEFAULTS, "dagger_runs": 25}, note="demo scale")

#: ``unvail reproduce``: the paper's scale; closed loop: five runs of 50 frames per scenario
#: and policy (the paper's figures show one; one run's mean EDT per frame swings by tens of
#: per cent with a single early drop). DAgger for the ``full`` learner.
REPRODUCE = PipelineConfig(
    name="reproduce", train_runs=10, test_runs=2, frames=50, epochs=40, eval_runs=5,
    eval_frames=50, features=("full", "paper"), **DAGGER_DEFAULTS, note="the paper's scale")


@dataclass
class PipelineResult:
    """What ``run_pipeline`` did and where it wrote it."""

    out_dir: Path
    config: PipelineConfig
    timings: dict[str, float] = field(default_factory=dict)
    record: dict[str, Any] = field(default_factory=dict)
    training: dict[str, dict[str, Any]] = field(default_factory=dict)
    evaluations: dict[str, Evaluation] = field(default_factory=dict)
    report: Path | None = None
    command: str = ""

    def to_dict(self) -> dict[str, Any]:
        cfg = dataclasses.asdict(self.config)
        return {"format": "unvail-pipeline", "format_version": 1, "config": cfg,
                "out_dir": str(self.out_dir), "command": self.command,
                "timings": self.timings,
                "record": self.record, "training": self.training,
                "headline": headline(self),
                "report": str(self.report) if self.report else None,
                "versions": {"unvail": __version__, "python": platform.python_version()}}


def headline(result: PipelineResult) -> dict[str, Any]:
    """Per learner: test accuracy; per scenario, expert vs learner means and agreement."""
    out: dict[str, Any] = {}
    for features, ev in result.evaluations.items():
        entry: dict[str, Any] = {name: t.get("accuracy") for name, t in ev.training.items()}
        entry["scenarios"] = {}
        for s in ev.scenarios:
            c = s.comparison()
            entry["scenarios"][s.label] = {
                **{f"{m}_{who}": c[m][who] for m in ("edt", "dropped", "energy")
                   for who in ("expert", "learner")},
                **{f"{m}_relative": c[m]["relative_difference"]
                   for m in ("edt", "dropped", "energy")},
                "longest_session_expert": c["longest_session_run"]["expert"],
                "longest_session_learner": c["longest_session_run"]["learner"],
                "agreement": s.learner.agreement_rate,
                "accuracy": (s.accuracy or {}).get("accuracy")}
        d = (result.training.get(features) or {}).get("dagger")
        if d:
            entry["dagger"] = {"rounds": len([r for r in d["rounds"] if r["total_samples"]]),
                               "samples_added": d["samples_added"],
                               "agreement": [r["agreement"] for r in d["rounds"]]}
        out[features] = entry
    return out


def _is_output(p: Path) -> bool:
    return p.name in OUTPUTS or p.name.startswith(_OUTPUT_PREFIXES)


def prepare_out_dir(out: Path | None, *, default_root: Path, force: bool = False) -> Path:
    """The folder to write into.

    ``out`` is ``None``: a fresh ``default_root/<YYYYmmdd-HHMMSS>`` (never overwrites; the
    symlink ``default_root/latest`` is pointed at it where the file system allows). ``out``
    given: it must be absent or empty, or ``force`` must be set, which removes the previous
    pipeline outputs in it (``OUTPUTS``, ``model_*``, ``eval_*``) and nothing else.
    """
    if out is None:
        stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
        target = default_root / stamp
        i = 2
        while target.exists():
            target, i = default_root / f"{stamp}-{i}", i + 1
        target.mkdir(parents=True)
        latest = default_root / "latest"
        try:
            if latest.is_symlink():
                latest.unlink()
            if not latest.exists():
                latest.symlink_to(target.name, target_is_directory=True)
        except OSError:
            pass
        return target
    if out.exists() and not out.is_dir():
        raise PipelineError(f"--out {out} is a file; give a folder")
    if out.exists() and any(out.iterdir()):
        if not force:
            raise PipelineError(f"{out} is not empty; pass --force to replace the outputs of "
                                "an earlier run there, choose another --out, or leave --out "
                                "out for a fresh timestamped folder")
        for p in out.iterdir():
            if _is_output(p):
                if p.is_dir() and not p.is_symlink():
                    shutil.rmtree(p)
                else:
                    p.unlink()
    out.mkdir(parents=True, exist_ok=True)
    return out


def _timed(timings: dict[str, float], name: str) -> Callable[[], None]:
    start = time.perf_counter()

    def done() -> None:
        timings[name] = time.perf_counter() - start
    return done


def _header(result: PipelineResult, config_file: Path) -> str:
    cfg = result.config
    t = result.timings
    rec = result.record.get("sets", {})
    lines = [f"# UnVAIL-ROS {cfg.name}: behavioural cloning of the expert", "",
             cfg.describe() + ".", "",
             f"Scenario `{config_file}`; expert recorded in the **{cfg.record_engine}** "
             f"engine, closed loop in the **{cfg.eval_engine}** engine. Pipeline: expert bags "
             "(rosbag2/MCAP) → data set (`.npz`) → training → closed-loop evaluation → this "
             "report.", ""]
    rows = []
    for name in ("train", "test"):
        s = rec.get(name)
        if s:
            rows.append(f"| {name} | {s['runs'][0]}..{s['runs'][-1]} | {s['events']} | "
                        f"{s.get('samples', '–')} | {s['record_seconds']:.1f} s |")
    if rows:
        lines += ["| data set | runs | events | samples | recorded in |", "|---|---|---|---|---|",
                  *rows, ""]
    lines += ["| step | wall time |", "|---|---|"]
    lines += [f"| {k} | {v:.1f} s |" for k, v in t.items()]
    lines += ["", f"Command: `{result.command or 'unvail ' + cfg.name}` (every option in "
              "`pipeline.json`).", ""]
    return "\n".join(lines)


def run_pipeline(cfg: PipelineConfig, out_dir: Path, *, config_file: Path,
                 progress: bool = True, log: Callable[[str], None] = print,
                 command: str = "") -> PipelineResult:
    """Run ``cfg`` into ``out_dir`` (prepared by ``prepare_out_dir``). ``command`` (the
    command line, for the report) is only recorded."""
    from .record import record_dataset

    out = Path(out_dir)
    result = PipelineResult(out_dir=out, config=cfg, command=command)
    timings = result.timings
    start = time.perf_counter()
    files = scenario_files(config_file, cfg.new_rates)
    scenarios = load_scenarios(files, runs=cfg.eval_runs, frames=cfg.eval_frames,
                               seed=cfg.scenario_seed)
    ev = cfg.events(scenarios[0].events_per_frame)

    log(f"[1/4] recording the expert: {cfg.train_runs} training + {cfg.test_runs} test runs x "
        f"{cfg.frames} frames ({ev['record']:,} events) through the {cfg.record_engine} engine")
    done = _timed(timings, "record")
    data = out / "data"
    result.record = record_dataset(config=config_file, out=data, engine=cfg.record_engine,
                                   runs=cfg.train_runs, frames=cfg.frames,
                                   test_runs=cfg.test_runs, seed=cfg.scenario_seed,
                                   telemetry_period=cfg.telemetry_period, force=True,
                                   progress=progress)
    done()
    if result.record.get("interrupted"):
        raise KeyboardInterrupt
    _write_state(result)

    from unvail_model.config import scenario_from_file
    from unvail_policy.dagger import dagger_from_files
    from unvail_policy.train import train_from_files

    from .collector import BagCollector

    for i, features in enumerate(cfg.features, start=1):
        dagger = cfg.dagger(features)
        log(f"[2/4] training ({features} features, {cfg.epochs} epochs, batch "
            f"{cfg.batch_size}"
            + (f", then {dagger.rounds} DAgger round(s)" if dagger else "")
            + f") [{i}/{len(cfg.features)}]")
        done = _timed(timings, f"train_{features}")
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
            collector_dir = data / f"dagger_{features}"
            tr = dagger_from_files(
                *train_files, **common, config=dagger, scenario=sc, log=log,
                before=cfg.eval_first_run, where=f"scenario {config_file}",
                make_collector=functools.partial(BagCollector.from_plan, out_dir=collector_dir))
        done()
        result.training[features] = {**tr.metrics_dict(), "seconds": tr.seconds,
                                     "steps": tr.steps}
        if dagger is not None:
            result.training[features]["dagger"] = tr.model.provenance.get("dagger")
        for name in result.training[features]:
            if isinstance(result.training[features][name], dict):
                result.training[features][name].pop("confusion", None)
        _write_state(result)

    expert_cache: dict[Any, ClosedLoop] = {}
    for i, features in enumerate(cfg.features, start=1):
        log(f"[3/4] closed-loop evaluation of the {features} learner against the expert "
            f"({len(scenarios)} scenario(s), {cfg.eval_runs} run(s) x {cfg.eval_frames} "
            f"frames, {cfg.eval_engine} engine) [{i}/{len(cfg.features)}]")
        done = _timed(timings, f"evaluate_{features}")
        evaluation = evaluate_model(out / f"model_{features}", scenarios,
                                    engine=cfg.eval_engine, first_run=cfg.eval_first_run,
                                    out_dir=out / f"eval_{features}", progress=progress,
                                    expert_cache=expert_cache, log=log)
        evaluation.settings["command"] = f"unvail {cfg.name}"
        write_evaluation(evaluation, out / f"eval_{features}")
        done()
        result.evaluations[features] = evaluation
        _write_state(result)

    log("[4/4] figures and report")
    done = _timed(timings, "report")
    from ..report.report import write_pipeline_report, write_report

    for features in cfg.features:
        write_report(out / f"eval_{features}")
    done()
    timings["total"] = time.perf_counter() - start
    result.report = write_pipeline_report(out, [out / f"eval_{f}" for f in cfg.features],
                                          _header(result, config_file), render=False)
    _write_state(result)
    return result


def _write_state(result: PipelineResult) -> None:
    """``pipeline.json`` after every step, so an interrupted run says how far it got."""
    write_json_atomic(result.out_dir / "pipeline.json", result.to_dict())


def relative_to_cwd(path: Path) -> str:
    """``path`` relative to the working directory when it is inside it (for messages)."""
    try:
        return os.path.relpath(path)
    except ValueError:
        return str(path)
