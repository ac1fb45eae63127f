"""The pipeline's steps across loads (``unvail reproduce``): the learner for every load and a
small sweep of every learner against the expert, as steps of ``pipeline_steps.plan_steps``.

- ``train_generalist``: ``generalist.train_generalist`` (what ``unvail train-grid`` runs) into
  ``model_generalist/``, beside the paper-rates trainings; it needs no recording.
- ``sweep_<cell>_<policy>``: one policy on one cell's paired runs (``sweep_cells.run_cell``
  with that policy alone), so the expert's and each learner's parts start as soon as their
  learner exists; every part of a cell runs the same runs, so the parts are the cell.
- ``sweep_tables``: the parts merged into cells, stored in ``sweep/`` exactly as
  ``unvail sweep`` stores them (``sweep.json``, ``cells/``, tables, figures, ``report.md``),
  so the same ``unvail sweep`` command on that folder reuses them and only adds what is new.

``grid_section`` is the report's section: the closed-loop agreement of every learner across
the loads, where the paper reports one number (79.44 % accuracy on two changed rate
vectors).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING, Any

from unvail_model.output import write_json_atomic

from ..report.report import PAPER_RESULTS
from ..sweeps.sweep_cells import CellResult, CellTask, PolicySpec, RatesVector
from .config import GridError, GridPlan, PipelineConfig
from .steps import Ref, Step

if TYPE_CHECKING:
    from unvail_model.config import ScenarioConfig

    from ..sweeps.sweep import SweepSpec

__all__ = ["GridPlan", "GridError", "plan_grid_steps", "sweep_spec", "grid_section",
           "grid_summary", "GENERALIST", "SWEEP", "PAPER_CHANGED_RATES"]

#: The generalist's checkpoint folder and the sweep's folder, in the pipeline's output.
GENERALIST = "model_generalist"
SWEEP = "sweep"

#: The paper's one number for changed rates (offline accuracy).
PAPER_CHANGED_RATES: float = PAPER_RESULTS["changed_rates"]["accuracy"]


def _generalist_step(config_file: Path, out_dir: Path, cfg: PipelineConfig,
                     progress: bool) -> dict[str, Any]:
    from .generalist import ScenarioDistribution, train_generalist
    from .steps import step_log

    plan = _plan(cfg)
    base, vectors = _scenario_and_vectors(cfg, config_file, permutations=0)
    dist = ScenarioDistribution(base, vectors, *plan.load, plan.load_draw)
    return train_generalist(
        dist, out_dir, train_runs=plan.runs, frames=plan.frames, test_runs=cfg.test_runs,
        epochs=cfg.epochs, batch_size=cfg.batch_size, seed=cfg.seed,
        dagger_rounds=plan.dagger_rounds, dagger_runs=plan.dagger_runs,
        dagger_frames=plan.dagger_frames, dagger_epochs=plan.dagger_epochs,
        dagger_lr=cfg.dagger_lr if cfg.dagger_lr is not None else 3e-4,
        dagger_augment=cfg.dagger_augment, progress=progress, log=step_log)


def _sweep_part_step(task: CellTask) -> CellResult:
    from ..sweeps.sweep_cells import run_cell

    return run_cell(task)


def _sweep_tables_step(spec: SweepSpec, out_dir: Path,
                       parts: list[list[CellResult]]) -> dict[str, Any]:
    """Merge each cell's parts (one per policy, in the spec's order), store the cells as
    ``unvail sweep`` does, write the tables, figures and report; returns ``grid_summary``."""
    from ..sweeps.sweep import store_cell, write_tables
    from ..sweeps.sweep_report import write_learner_curve, write_sweep_report

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    write_json_atomic(out / "sweep.json", spec.to_dict())
    h = spec.settings_hash()
    cells: list[CellResult] = []
    for cell, cell_parts in zip(spec.cells(), parts, strict=True):
        if any(p.key != cell.key for p in cell_parts):
            raise GridError(f"sweep parts of cell {cell.key} came from another cell")
        merged = CellResult(key=cell.key, rows=[r for p in cell_parts for r in p.rows],
                            wall_time=math.fsum(p.wall_time for p in cell_parts),
                            worker=",".join(sorted({p.worker for p in cell_parts})),
                            cpu_time=math.fsum(p.cpu_time for p in cell_parts))
        store_cell(out, spec, cell, merged, backend="pipeline", settings_hash=h)
        cells.append(merged)
    write_tables(spec, out, cells)
    write_sweep_report(out)
    learners = [p.label for p in spec.policies if p.name == "bc"]
    write_learner_curve(out, learners, reference=(
        PAPER_CHANGED_RATES, f"the paper: {100 * PAPER_CHANGED_RATES:.2f} % (offline accuracy, "
        "two changed rate vectors)"))
    return grid_summary(out)


def _scenario_and_vectors(cfg: PipelineConfig, config_file: Path, *, permutations: int
                          ) -> tuple[ScenarioConfig, tuple[RatesVector, ...]]:
    """The pipeline's scenario (with its scenario seed) and rates vectors: the configured
    rates, ``permutations`` reassignments of them and, unless ``new_rates`` is off, the
    new-rates vectors next to ``config_file``."""
    from unvail_model.config import scenario_from_file

    from ..sweeps.sweep_cells import new_rates_vectors, rate_vectors

    base = scenario_from_file(config_file)
    if cfg.scenario_seed is not None:
        base = base.replace(seed=cfg.scenario_seed)
    extra = new_rates_vectors(Path(config_file)) if cfg.new_rates else []
    return base, tuple(rate_vectors(base, permutations, extra=extra))


def _plan(cfg: PipelineConfig) -> GridPlan:
    if cfg.grid is None:
        raise GridError("this pipeline has no grid steps (grid = None)")
    return cfg.grid


def sweep_spec(cfg: PipelineConfig, out: Path, config_file: Path) -> SweepSpec:
    """The pipeline's sweep: the expert, each paper-rates learner (``model_<features>``) and
    the generalist, labelled by their folder's meaning, on every cell of the plan."""
    from ..sweeps.sweep import SweepSpec

    plan = _plan(cfg)
    base, vectors = _scenario_and_vectors(cfg, config_file,
                                          permutations=plan.sweep_permutations)
    policies = [PolicySpec(label="expert", name="expert")]
    policies += [PolicySpec(label=f, name="bc", model_path=str(out / f"model_{f}"))
                 for f in cfg.features]
    policies.append(PolicySpec(label="generalist", name="bc",
                               model_path=str(out / GENERALIST)))
    return SweepSpec(scenario=base, vectors=vectors, loads=plan.sweep_loads,
                     policies=tuple(policies),
                     runs=tuple(range(cfg.eval_first_run, cfg.eval_first_run + plan.sweep_seeds)),
                     frames=plan.sweep_frames, engine="direct", config_file=str(config_file))


#: Estimated CPU seconds per event (``pipeline_steps._COST``'s scale).
_EXPERT_EVENT, _LEARNER_EVENT, _TRAIN_SAMPLE_EPOCH = 1 / 1_000_000, 1 / 60_000, 10e-6


def plan_grid_steps(cfg: PipelineConfig, out: Path, config_file: Path, events_per_frame: int,
                    *, progress: bool) -> list[Step]:
    """The generalist's training, the sweep's parts and its tables (none if ``cfg.grid`` is
    None). Which steps exist depends on ``cfg`` only."""
    if cfg.grid is None:
        return []
    plan = cfg.grid
    demos = plan.runs * plan.frames * events_per_frame
    visited = plan.dagger_runs * plan.dagger_frames * events_per_frame * (1 + cfg.dagger_augment)
    retrain = sum(demos + k * visited for k in range(1, plan.dagger_rounds + 1))
    cost = (demos * cfg.epochs + retrain * plan.dagger_epochs) * _TRAIN_SAMPLE_EPOCH
    steps = [Step("train_generalist", _generalist_step,
                  (config_file, out / GENERALIST, cfg, progress), cost=cost)]
    spec = sweep_spec(cfg, out, config_file)
    trained = {"expert": (), "generalist": ("train_generalist",),
               **{f: (f"train_{f}",) for f in cfg.features}}
    events = plan.sweep_seeds * plan.sweep_frames * events_per_frame
    parts: list[list[Ref]] = []
    for cell in spec.cells():
        refs = []
        for p in spec.policies:
            name = f"sweep_{cell.key}_{p.label}"
            task = CellTask(cell, spec.scenario, (p,), spec.runs, spec.frames, spec.engine)
            steps.append(Step(name, _sweep_part_step, (task,), after=trained[p.label],
                              cost=events * (_EXPERT_EVENT if p.name == "expert"
                                             else _LEARNER_EVENT)))
            refs.append(Ref(name))
        parts.append(refs)
    steps.append(Step("sweep_tables", _sweep_tables_step, (spec, out / SWEEP, parts),
                      cost=10.0))
    return steps


# -- the report ------------------------------------------------------------------------------
def grid_summary(sweep_dir: Path) -> dict[str, Any]:
    """Per learner of the sweep in ``sweep_dir``: the closed-loop agreement per cell (mean and
    95 % interval), its lowest cell, and the cells meeting issue 12's targets
    (``sweep_report.learner_targets``)."""
    from ..sweeps.sweep_report import learner_targets, read_sweep

    manifest, rows = read_sweep(sweep_dir)
    settings = manifest["settings"]
    return {"cells": len(manifest["cells"]), "runs": len(settings["runs"]),
            "frames": settings["frames"],
            "learners": {p["label"]: learner_targets(rows, p["label"])
                         for p in settings["policies"] if p["name"] == "bc"}}


def grid_section(out: Path, summary: dict[str, Any] | None,
                 generalist: dict[str, Any] | None) -> list[str]:
    """The pipeline report's section on the learners across loads (markdown lines)."""
    if not summary:
        return []
    learners = summary["learners"]
    lines = ["## Across loads: every learner against the expert", "",
             "The paper tests its learner on two changed rate vectors and reports one number, "
             "79.44 % accuracy. Here each learner runs in closed loop on every cell of a grid "
             f"(rates vectors x loads: {summary['cells']} cells), {summary['runs']} paired "
             f"runs x {summary['frames']} frames per cell, against the expert on the same "
             "packets. `full` and `paper` are the learners above, trained on the paper's "
             "rates; `generalist` learned from demonstrations and DAgger rounds drawn across "
             "loads and rate permutations (`unvail train-grid`)"
             + (f": {generalist['demonstrations']} demonstrations, "
                f"{generalist['dagger']['rounds']} DAgger round(s), trained in "
                f"{generalist['seconds']:.0f} s" if generalist else "")
             + f". The whole sweep (every metric, figures, who wins where) is in "
             f"[{SWEEP}/report.md]({SWEEP}/report.md); `unvail sweep` with the same settings "
             f"and `--out {SWEEP}` reuses its cells.", "",
             f"![closed-loop agreement across loads]({SWEEP}/figures/agreement_learners.png)",
             "",
             "| learner | lowest agreement [95 % CI] (cell) | cells ≥ 99 % (mean / whole CI) | "
             "drops within ±2 % (mean / CI) | median EDT within ±2 % (mean / CI) |",
             "|---|---|---|---|---|"]
    n = summary["cells"]
    for pol, s in learners.items():
        w = s["lowest"]
        low = (f"{100 * w['agreement']:.2f} % [{100 * w['ci_low']:.2f}, "
               f"{100 * w['ci_high']:.2f}] ({w['rates']} x {w['load']:g})") if w else "–"
        lines.append(f"| {pol} | {low} | {s['agreement_99_point']} / {s['agreement_99_ci']} of "
                     f"{n} | {s['dropped_2pct_point']} / {s['dropped_2pct_ci']} | "
                     f"{s['edt_median_2pct_point']} / {s['edt_median_2pct_ci']} |")
    lines += ["", "Agreement per cell (mean over the paired runs):", ""]
    labels = list(learners)
    lines += ["| rates | load | " + " | ".join(labels) + " |",
              "|---|---|" + "---|" * len(labels)]
    first = learners[labels[0]]["cells"] if labels else []
    for i, c in enumerate(first):
        vals = [learners[p]["cells"][i]["agreement"] for p in labels]
        lines.append(f"| {c['rates']} | {c['load']:g} | "
                     + " | ".join(f"{100 * v:.2f} %" for v in vals) + " |")
    lines.append("")
    return lines

