"""The whole job, as one library call: record expert bags -> data set -> training ->
closed-loop evaluation -> report. ``unvail demo`` and ``unvail reproduce`` are this function
with two embedded configurations (``DEMO``, ``REPRODUCE``).

It runs as a graph of steps (``pipeline_steps.plan_steps``, run by
``unvail.pipeline.steps.run_steps`` on a pool of worker processes): the training and test
recordings; one training per feature set once both exist; the expert's closed loops (which
need no training) in stretches of ``eval_chunk_runs`` runs; each learner's stretches and
offline accuracy once it is trained; then its evaluation (the stretches merged) and figures.
A step's value depends only on its arguments, so any number of workers gives the same
numbers.

Output folder layout (``out``)::

    data/            unvail record's outputs: train_bag/, test_bag/ (rosbag2/MCAP), train.npz,
                     test.npz, record.json; dagger_<features>/ (DAgger's rounds)
    model_<features>/  checkpoint, history.csv, metrics.json (unvail train)
    eval_<features>/   metrics.json, CSVs, figures, report.md (unvail evaluate)
    graph_check/     the headline closed loop in the ROS graph (``graph_runs``), per policy
    report.md        every learner's tables and figures, with the paper's numbers beside ours
    pipeline.json    the configuration, each step's start, end and worker, the headline numbers

Runs: the training set is runs ``0 .. train_runs-1``, the test set the next ``test_runs`` runs
(``unvail record``), the closed-loop evaluation starts at run ``eval_first_run`` (1000), so no
evaluated arrival sequence was seen in training. The expert's closed-loop runs are shared by
all learners (same seeds, same result).
"""

from __future__ import annotations

import dataclasses
import math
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
from unvail_model.output import write_json_atomic

from ..report.tables import rel
from ..runs.evaluate import (
    Evaluation,
    load_scenarios,
    scenario_files,
)
from .config import DAGGER_DEFAULTS, DEMO, REPRODUCE, PipelineConfig, PipelineError
from .grid_steps import grid_section
from .pipeline_steps import graph_check, graph_check_runs, plan_steps
from .steps import Step, available_cpus, run_steps, simulate

__all__ = ["PipelineConfig", "PipelineResult", "PipelineError", "DEMO", "REPRODUCE",
           "DAGGER_DEFAULTS", "OUTPUTS", "prepare_out_dir", "run_pipeline", "headline",
           "relative_to_cwd", "plan_steps", "paired_intervals", "INTERVAL_METRICS"]

#: What ``run_pipeline`` writes at the top of ``out`` (``--force`` removes exactly these).
OUTPUTS = ("data", "report.md", "pipeline.json", "graph_check", "sweep")
_OUTPUT_PREFIXES = ("model_", "eval_")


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
    workers: int = 1
    steps: dict[str, dict[str, Any]] = field(default_factory=dict)   # start, end, seconds
    cpu: dict[str, float] = field(default_factory=dict)   # per phase: its steps' seconds
    graph_check: dict[str, dict[str, Any]] = field(default_factory=dict)
    idle_estimate: dict[str, float] = field(default_factory=dict)   # workers -> seconds
    cpu_seconds: dict[str, float] = field(default_factory=dict)   # per phase
    generalist: dict[str, Any] | None = None   # generalist.json of the learner for every load
    grid: dict[str, Any] | None = None         # grid_steps.grid_summary of the sweep

    def to_dict(self) -> dict[str, Any]:
        cfg = dataclasses.asdict(self.config)
        return {"format": "unvail-pipeline", "format_version": 1, "config": cfg,
                "out_dir": str(self.out_dir), "command": self.command,
                "workers": self.workers, "timings": self.timings, "step_seconds": self.cpu,
                "cpu_seconds": self.cpu_seconds,
                "steps": self.steps, "graph_check": self.graph_check,
                "idle_estimate": self.idle_estimate,
                "record": self.record, "training": self.training,
                "headline": headline(self),
                "grid": {"generalist": self.generalist, "sweep": self.grid}
                if self.generalist is not None or self.grid is not None else None,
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
                "accuracy": (s.accuracy or {}).get("accuracy"),
                "intervals": paired_intervals(s)}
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


def _header(result: PipelineResult, config_file: Path) -> str:
    cfg = result.config
    rec = result.record.get("sets", {})
    lines = [f"# UnVAIL-ROS {cfg.name}: behavioural cloning of the expert", "",
             cfg.describe() + ".", "",
             f"Scenario `{config_file}`; expert recorded in the **{cfg.record_engine}** "
             f"engine, closed loop in the **{cfg.eval_engine}** engine"
             + (f" (and, for the headline, the first {cfg.graph_runs} run(s) in the ROS "
                "graph, checked equal)" if graph_check_runs(cfg) else "")
             + ". Pipeline: expert bags (rosbag2/MCAP) → data set (`.npz`) → training → "
             "closed-loop evaluation → this report.", ""]
    rows = []
    for name in ("train", "test"):
        s = rec.get(name)
        if s:
            rows.append(f"| {name} | {s['runs'][0]}..{s['runs'][-1]} | {s['events']} | "
                        f"{s.get('samples', '–')} | {s['record_seconds']:.1f} s |")
    if rows:
        lines += ["| data set | runs | events | samples | recorded in |", "|---|---|---|---|---|",
                  *rows, ""]
    lines += _interval_lines(result)
    lines += _graph_check_lines(result)
    lines += [f"Steps on {result.workers} worker process(es); wall time of each phase (from "
              "its first step's start to its last step's end; phases overlap), the sum of "
              "its steps' wall seconds and of their CPU seconds:", "",
              "| phase | wall time | step seconds | CPU seconds |", "|---|---|---|---|"]
    lines += [f"| {k} | {v:.1f} s | {result.cpu.get(k, v):.1f} s | "
              + (f"{result.cpu_seconds[k]:.1f} s |" if k in result.cpu_seconds else "– |")
              for k, v in result.timings.items()]
    if result.idle_estimate:
        lines += ["", "The steps' CPU seconds scheduled as here on idle CPUs (what a loaded "
                  "machine would have taken unloaded): "
                  + ", ".join(f"{v:.0f} s on {w} worker(s)"
                              for w, v in result.idle_estimate.items()) + "."]
    lines += ["", f"Command: `{result.command or 'unvail ' + cfg.name}` (every option and "
              "each step's start and end in `pipeline.json`).", ""]
    return "\n".join(lines)


def _interval_lines(result: PipelineResult) -> list[str]:
    rows = []
    for features, ev in result.evaluations.items():
        for s in ev.scenarios:
            iv = paired_intervals(s)
            cells = []
            for m in INTERVAL_METRICS:
                d = iv[m]
                cells.append(f"{rel(d['relative'])} [{rel(d['relative_low'])}, "
                             f"{rel(d['relative_high'])}]")
            rows.append(f"| {features} | {s.label} | {iv['runs']} | " + " | ".join(cells)
                        + " |")
    if not rows:
        return []
    return ["Learner against the expert, closed loop: the mean paired difference per frame "
            "(learner minus expert, run by run, relative to the expert's mean) with its 95 % "
            "t-interval over runs. One early drop moves a run's mean EDT by tens of per cent, "
            "so its interval stays wide; drops are tight.", "",
            "| learner | scenario | runs | " + " | ".join(INTERVAL_METRICS) + " |",
            "|---|---|---|" + "---|" * len(INTERVAL_METRICS), *rows, ""]


def _graph_check_lines(result: PipelineResult) -> list[str]:
    g = result.graph_check
    if not g:
        return []
    rows = [f"| {who} | {c['scenario']} | {c['runs'][0]}..{c['runs'][-1]} | {c['events']} | "
            f"{c['events_per_second']:.0f} | {'yes' if c['identical'] else '**NO**'} |"
            for who, c in g.items()]
    return ["The headline closed loop in the ROS graph (the learner back inside the UAV node), "
            "against the same runs of the direct engine:", "",
            "| policy | scenario | runs | events | events/s (graph) | frames identical |",
            "|---|---|---|---|---|---|", *rows, ""]


#: Metrics of the paired intervals in the report and ``pipeline.json``.
INTERVAL_METRICS = ("edt", "dropped", "energy")


def paired_intervals(s: Any, confidence: float = 0.95) -> dict[str, Any]:
    """Per metric of ``INTERVAL_METRICS``: the mean over runs of the per-run paired difference
    of the mean per frame (learner minus expert) and its t-interval, absolute and relative
    to the expert's mean (``ScenarioEvaluation`` ``s``)."""
    from ..sweeps.stats import t_interval

    e = {(f.run, f.frame): f for f in s.expert.frames}
    lr = {(f.run, f.frame): f for f in s.learner.frames}
    keys = sorted(e.keys() & lr.keys())
    runs = sorted({k[0] for k in keys})
    out: dict[str, Any] = {"runs": len(runs), "confidence": confidence}
    for m in INTERVAL_METRICS:
        exp_run, diff_run = [], []
        for r in runs:
            ks = [k for k in keys if k[0] == r]
            me = sum(float(getattr(e[k], m)) for k in ks) / len(ks)
            ml = sum(float(getattr(lr[k], m)) for k in ks) / len(ks)
            exp_run.append(me)
            diff_run.append(ml - me)
        scale = abs(sum(exp_run) / len(exp_run)) if exp_run else 0.0
        d, lo, hi = t_interval(diff_run, confidence)

        def relative(v: float, scale: float = scale) -> float | None:
            return v / scale if scale and not math.isnan(v) else None

        out[m] = {"difference": d, "low": lo, "high": hi, "relative": relative(d),
                  "relative_low": relative(lo), "relative_high": relative(hi)}
    return out


def _phase(name: str) -> str:
    """The phase of a step in the timings table."""
    if name.startswith(("record_", "train_", "report_")):
        return name.split("_")[0] if not name.startswith("train_") else name
    if name.startswith("expert_"):
        return "closed_loop_expert"
    if name.startswith("graph_"):
        return "graph_check"
    if name.startswith("sweep_"):
        return "sweep"
    if name.startswith(("accuracy_", "evaluate_")):
        return "evaluate_" + name.split("_")[1]
    return "evaluate_" + name.split("_")[0]


def run_pipeline(cfg: PipelineConfig, out_dir: Path, *, config_file: Path,
                 progress: bool = True, log: Callable[[str], None] = print,
                 command: str = "", workers: int | None = None) -> PipelineResult:
    """Run ``cfg`` into ``out_dir`` (prepared by ``prepare_out_dir``) as steps on ``workers``
    processes (default: every CPU; 1: in this process, one step after another; the values are
    the same). ``command`` (the command line, for the report) is only recorded."""
    from ..runs.record import clear_outputs, record_report

    out = Path(out_dir)
    nworkers = workers if workers is not None else available_cpus()
    if nworkers < 1:
        raise PipelineError(f"--workers {nworkers}: allowed >= 1 (0 or none: every CPU)")
    result = PipelineResult(out_dir=out, config=cfg, command=command, workers=nworkers)
    files = scenario_files(config_file, cfg.new_rates)
    scenarios = load_scenarios(files, runs=cfg.eval_runs, frames=cfg.eval_frames,
                               seed=cfg.scenario_seed)
    ev = cfg.events(scenarios[0].events_per_frame)
    data = out / "data"
    data.mkdir(parents=True, exist_ok=True)
    clear_outputs(data, force=True)
    steps = plan_steps(cfg, out, config_file, scenarios,
                       progress=progress and nworkers == 1)
    log(f"{len(steps)} steps on {nworkers} worker(s): recording {ev['record']:,} expert events "
        f"({cfg.record_engine} engine), {len(cfg.features)} training(s), closed loops of "
        f"{ev['evaluate']:,} events ({cfg.eval_engine} engine"
        + (f"; the headline's first {graph_check_runs(cfg)} run(s) also in the graph"
           if graph_check_runs(cfg) else "") + ")")
    record = record_report(engine=cfg.record_engine, config=config_file)
    result.record = record
    t0 = time.perf_counter()

    def started(step: Step, worker: int) -> None:
        if not _quiet_step(step.name, cfg):
            log(f"[{time.perf_counter() - t0:6.1f} s] start {step.name} (worker {worker})")

    def done(res: Any) -> None:
        result.steps[res.name] = {"start": res.start, "end": res.end, "seconds": res.seconds,
                                  "cpu_seconds": res.cpu, "worker": res.worker}
        if res.name.startswith("record_"):
            entry, parameters = res.value
            record["sets"][res.name.split("_", 1)[1]] = entry
            if res.name == "record_test":   # the scenario as last run (unvail record's)
                record["scenario"] = parameters
            if len(record["sets"]) == 2:
                record["sets"] = {k: record["sets"][k] for k in ("train", "test")}
                write_json_atomic(data / "record.json", record)
        elif res.name == "train_generalist":
            result.generalist = res.value
        elif res.name == "sweep_tables":
            result.grid = res.value
        elif res.name.startswith("train_"):
            result.training[res.name.split("_", 1)[1]] = res.value
        elif res.name.startswith("evaluate_"):
            result.evaluations[res.name.split("_", 1)[1]] = res.value
        if not _quiet_step(res.name, cfg):
            log(f"[{time.perf_counter() - t0:6.1f} s] done  {res.name} in {res.seconds:.1f} s")
        _timings(result)
        _write_state(result)

    values = run_steps(steps, workers=nworkers, on_start=started, on_done=done)
    # What the same steps would take on idle CPUs: their measured CPU seconds list-scheduled
    # as run_steps does (an estimate for a loaded machine, where wall times stretch).
    cpu_s = {n: st["cpu_seconds"] for n, st in result.steps.items()}
    result.idle_estimate = {str(w): simulate(steps, cpu_s, w) for w in sorted({1, nworkers})}
    result.training = {f: result.training[f] for f in cfg.features}
    result.evaluations = {f: result.evaluations[f] for f in cfg.features}
    k = graph_check_runs(cfg)
    if k:
        label = result.evaluations[cfg.features[0]].scenarios[0].label
        first = result.evaluations[cfg.features[0]].scenarios[0]
        result.graph_check = {
            "expert": graph_check(values[f"graph_expert_{label}"].value, first.expert, label),
            "learner": graph_check(values[f"graph_{cfg.features[0]}_{label}"].value,
                                    first.learner, label)}
        for who, c in result.graph_check.items():
            if not c["identical"]:
                log(f"WARNING: the {who}'s closed loop in the ROS graph differs from the direct "
                    f"engine's on runs {c['runs']}; see {out / 'graph_check'}")
    _timings(result)
    from ..report.report import write_pipeline_report

    header = _header(result, config_file) + "\n" + "\n".join(
        grid_section(out, result.grid, result.generalist))
    result.report = write_pipeline_report(out, [out / f"eval_{f}" for f in cfg.features],
                                          header, render=False)
    result.timings["total"] = time.perf_counter() - t0
    _write_state(result)
    return result


def _is_chunk(name: str, cfg: PipelineConfig) -> bool:
    return any(name.startswith(f"{f}_") for f in cfg.features)


def _quiet_step(name: str, cfg: PipelineConfig) -> bool:
    """Steps too many to log one by one (closed-loop stretches, sweep parts)."""
    return (name.startswith(("expert_", "accuracy_"))
            or (name.startswith("sweep_") and name != "sweep_tables") or _is_chunk(name, cfg))


def _timings(result: PipelineResult) -> None:
    """Each phase's wall time (first start to last end of its steps) and step seconds."""
    spans: dict[str, list[float]] = {}
    cpu: dict[str, float] = {}
    proc: dict[str, float] = {}
    for name, st in result.steps.items():
        ph = _phase(name)
        lo, hi = spans.get(ph, [st["start"], st["end"]])
        spans[ph] = [min(lo, st["start"]), max(hi, st["end"])]
        cpu[ph] = cpu.get(ph, 0.0) + st["seconds"]
        proc[ph] = proc.get(ph, 0.0) + st.get("cpu_seconds", 0.0)
    order = ["record", *[f"train_{f}" for f in result.config.features], "train_generalist",
             "closed_loop_expert", *[f"evaluate_{f}" for f in result.config.features],
             "graph_check", "sweep", "report"]
    total = result.timings.get("total")
    result.timings = {ph: spans[ph][1] - spans[ph][0] for ph in order if ph in spans}
    result.cpu = {ph: cpu[ph] for ph in order if ph in cpu}
    result.cpu_seconds = {ph: proc[ph] for ph in order if ph in proc}
    if total is not None:
        result.timings["total"] = total


def _write_state(result: PipelineResult) -> None:
    """``pipeline.json`` after every step, so an interrupted run says how far it got."""
    write_json_atomic(result.out_dir / "pipeline.json", result.to_dict())


def relative_to_cwd(path: Path) -> str:
    """``path`` relative to the working directory when it is inside it (for messages)."""
    try:
        return os.path.relpath(path)
    except ValueError:
        return str(path)
