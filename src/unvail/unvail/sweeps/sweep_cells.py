"""The grid of ``unvail sweep`` and one cell of it: what runs, and how one cell is run.

The grid. A *rates vector* assigns an arrival rate to each UE: the configured one, ``P`` random
permutations of it (drawn from the scenario seed, so one seed gives one grid), and the
paper's new-rates vectors (``config/new_rates_1.yaml``, ``new_rates_2.yaml``). A *load*
scales every rate of a vector. A *cell* is one (rates vector, load): its scenario is the
configured one with the arrival rates ``load * rates``.

Pairing. In every cell, every policy runs the same run indices (``first_run ..``), and every
random draw of a run comes from ``unvail_model.rng.stream(seed, run, kind)``, which no policy
changes: all policies face the same packets and service demands (common random numbers, the
same across cells too). Differences against the expert are therefore taken run by run.

A cell is the unit of work of the backends (``unvail.sweeps.backends``): ``run_cell``
runs every policy on every run and returns one row per policy and run (``RESULT_COLUMNS``);
``read_results`` reads those rows back from ``results.csv``. The sweep itself (settings,
stored cells, tables) is ``unvail.sweeps.sweep``; the statistics ``.stats``.
"""

from __future__ import annotations

import csv
import hashlib
import math
import os
import platform
import statistics
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from unvail_model.config import ScenarioConfig, scenario_from_file
from unvail_model.engine import run_direct
from unvail_model.errors import UnvailError
from unvail_model.metrics import FrameMetrics
from unvail_model.policy import ExpertPolicy, Policy

from ..report.tables import run_stretches
from ..runs.evaluate import AgreementPolicy

__all__ = [
    "SweepError",
    "DEFAULT_LOADS",
    "DEFAULT_FIRST_RUN",
    "ENGINES",
    "RESULT_COLUMNS",
    "SUMMARY_METRICS",
    "PolicySpec",
    "RatesVector",
    "Cell",
    "CellTask",
    "CellResult",
    "parse_policies",
    "parse_loads",
    "rate_vectors",
    "new_rates_vectors",
    "run_cell",
    "read_results",
]

#: The first run index of a sweep (the evaluation runs: never used for training or DAgger).
DEFAULT_FIRST_RUN = 1000
ENGINES = ("direct", "graph")

#: ``results.csv``: the cell, the policy, the run, then the run's metrics. Per-frame metrics
#: (``delivered``, ``dropped``, ``edt``, ``energy``, ``service_time``, ``switches``, ``moves``)
#: are means over the run's frames; ``edt_median`` is the median over its frames;
#: ``longest_session`` is the run's (not cut at frame boundaries); ``agreement`` is the fraction
#: of the run's decisions whose UE equals the expert's choice on the same observation.
RESULT_COLUMNS = ("cell", "rates", "load", "arrival_rates", "policy", "run", "frames", "events",
                  "end_reason", "delivered", "dropped", "edt", "edt_median", "energy",
                  "service_time", "switches", "moves", "longest_session", "battery",
                  "agreed", "agreement")
_PER_FRAME = ("delivered", "dropped", "edt", "energy", "service_time", "switches", "moves")

#: The metrics ``summary.csv`` summarises, and whether more is better (for "who wins").
SUMMARY_METRICS: dict[str, bool] = {
    "dropped": False, "edt": True, "edt_median": True, "energy": False, "switches": False,
    "agreement": True, "delivered": True, "service_time": False, "longest_session": True,
}


class SweepError(UnvailError):
    """A sweep cannot start or its outputs are inconsistent; the message says what to do."""


# -- the pieces of the grid ---------------------------------------------------------------------
@dataclass(frozen=True)
class PolicySpec:
    """One policy of a sweep: its label in the tables, its ``make_policy`` name, its model."""

    label: str
    name: str
    model_path: str | None = None

    def make(self) -> Policy:
        from unvail_policy import make_policy

        return make_policy(self.name, model_path=self.model_path)

    def fingerprint(self) -> dict[str, Any]:
        """What identifies the policy's decisions: name, model and the model's file hashes."""
        out: dict[str, Any] = {"label": self.label, "name": self.name}
        if self.model_path is not None:
            out["model_path"] = self.model_path
            h = hashlib.sha256()
            for name in ("config.json", "weights.pt"):
                p = Path(self.model_path) / name
                if p.exists():
                    h.update(name.encode())
                    h.update(p.read_bytes())
            out["model_sha256"] = h.hexdigest()
        return out


#: Policies that need a person at a terminal: never in a sweep.
_INTERACTIVE = ("human",)
_TRAINED = ("bc", "rl")   # the policies that read a checkpoint folder


def parse_policies(text: str | Sequence[str]) -> list[PolicySpec]:
    """``expert,max_queue,bc:runs/bc,dag=bc:runs/dag`` -> specs, in order.

    ``NAME`` or ``NAME:MODEL`` (``bc:DIR``, ``rl:DIR``), optionally prefixed with ``LABEL=``;
    the default label of ``bc:DIR`` is the folder's name (``bc``, ``dag``; made unique with
    ``_2``...)."""
    from unvail_policy import POLICY_NAMES

    items = text.split(",") if isinstance(text, str) else list(text)
    out: list[PolicySpec] = []
    taken: set[str] = set()
    for raw in items:
        item = raw.strip()
        if not item:
            continue
        label = None
        if "=" in item:
            label, item = (s.strip() for s in item.split("=", 1))
        name, _, model = item.partition(":")
        choices = [n for n in POLICY_NAMES if n not in _INTERACTIVE]
        if name not in choices:
            raise SweepError(f"--policies: {name!r} is not a policy a sweep can run; choose "
                             f"among {', '.join(choices)} (bc as bc:CHECKPOINT_DIR, rl as "
                             "rl:CHECKPOINT_DIR)")
        if name in _TRAINED and not model:
            raise SweepError(f"--policies: {raw.strip()!r} needs a checkpoint folder, as "
                             f"{name}:runs/{name}")
        if model and name not in _TRAINED:
            raise SweepError(f"--policies: {raw.strip()!r}: only bc and rl take a model "
                             "folder")
        if model and not (Path(model) / "config.json").exists():
            raise SweepError(f"--policies: {model} holds no checkpoint (config.json); train "
                             f"one with 'unvail {'train-rl' if name == 'rl' else 'train'} "
                             "--out DIR'")
        base = label or (Path(model).name if model else name)
        label, i = base, 2
        while label in taken:
            label, i = f"{base}_{i}", i + 1
        if "," in label or not label:
            raise SweepError(f"--policies: bad label {label!r}")
        taken.add(label)
        out.append(PolicySpec(label=label, name=name, model_path=model or None))
    if not out:
        raise SweepError("--policies is empty; give e.g. expert,max_queue,round_robin")
    if "expert" not in [p.name for p in out]:
        out.insert(0, PolicySpec(label="expert", name="expert"))
    return out


# The default grid of loads: light load to twice the overload, finer where the regime changes
# (the expert drops nothing up to 0.4 on the paper's rates, 3.9 packets a frame at 0.45, 9.7 at
# 0.5) and coarser beyond.
DEFAULT_LOADS = "0.1:0.5:0.05,0.625:1.5:0.125"


def parse_loads(text: str) -> tuple[float, ...]:
    """Loads from a comma-separated list of items, each ``START:STOP:STEP`` (STOP included) or
    one number: ``0.1:0.5:0.05,0.625:1.5:0.125`` is a fine grid where the regime changes and a
    coarser one beyond; ``0.5,1,1.5``; ``1``. The loads come out sorted, each once.

    Values are rounded to 10 decimals so that ``0.5:1.5:0.125`` gives exactly 0.5, 0.625, ..."""
    loads: list[float] = []
    try:
        for item in (x.strip() for x in text.split(",")):
            if not item:
                continue
            if ":" in item:
                parts = [float(x) for x in item.split(":")]
                if len(parts) != 3:
                    raise ValueError
                start, stop, step = parts
                if not step > 0 or stop < start:
                    raise ValueError
                n = math.floor((stop - start) / step + 1e-9) + 1
                loads.extend(round(start + i * step, 10) for i in range(n))
            else:
                loads.append(round(float(item), 10))
    except ValueError as err:
        raise SweepError(f"--load {text!r}: give START:STOP:STEP with STEP > 0 and "
                         "STOP >= START (0.5:1.5:0.125), a list (0.5,1,1.5), a number, or "
                         "ranges and numbers joined by commas (0.1:0.5:0.05,0.625:1.5:0.125)"
                         ) from err
    if not loads or any(not (v > 0 and math.isfinite(v)) for v in loads):
        raise SweepError(f"--load {text!r}: every load must be a number > 0")
    return tuple(sorted(set(loads)))


@dataclass(frozen=True)
class RatesVector:
    """Arrival rates per UE before the load scales them, and their label in the tables."""

    label: str
    rates: tuple[float, ...]
    source: str = ""


def rate_vectors(base: ScenarioConfig, permutations: int, *, seed: int | None = None,
                 extra: Sequence[RatesVector] = ()) -> list[RatesVector]:
    """The configured rates, ``permutations`` distinct random reassignments of them to the
    UEs (stream ``(seed, spawn_key=(8000,))``; a permutation that gives a vector already in
    the list is drawn again), then ``extra`` (vectors equal to an earlier one are dropped)."""
    rates = tuple(base.arrival_rates)
    out = [RatesVector(base.name or "config", rates, "the configured order")]
    distinct = len(set(_all_orders(rates))) if len(rates) <= 8 else math.inf
    if permutations > distinct - 1:
        raise SweepError(f"--permutations {permutations}: the rates {list(rates)} have only "
                         f"{distinct - 1} other distinct order(s)")
    rng = np.random.default_rng(np.random.SeedSequence(
        base.seed if seed is None else seed, spawn_key=(8_000,)))
    seen = {rates}
    while len(out) < 1 + permutations:
        order = tuple(int(i) for i in rng.permutation(len(rates)))
        v = tuple(rates[i] for i in order)
        if v in seen:
            continue
        seen.add(v)
        out.append(RatesVector(f"perm{len(out)}", v,
                               "UE i gets rate " + ", ".join(f"{j}" for j in order)
                               + " of the configured list"))
    labels = {v.label for v in out}
    for e in extra:
        if tuple(e.rates) not in seen:
            seen.add(tuple(e.rates))
            label, i = e.label, 2
            while label in labels:   # labels name the cells' files: keep them unique
                label, i = f"{e.label}_{i}", i + 1
            labels.add(label)
            out.append(RatesVector(label, tuple(e.rates), e.source))
    return out


def _all_orders(rates: tuple[float, ...]) -> list[tuple[float, ...]]:
    import itertools

    return list(itertools.permutations(rates))


def new_rates_vectors(config: Path, files: Sequence[Path] | None = None) -> list[RatesVector]:
    """The new-rates vectors: ``files``, or ``new_rates_1.yaml`` / ``new_rates_2.yaml`` next to
    ``config`` (those that exist)."""
    if files is None:
        names = ("new_rates_1.yaml", "new_rates_2.yaml")
        files = [p for p in (Path(config).parent / n for n in names) if p.exists()]
    out = []
    for f in files:
        sc = scenario_from_file(f)
        out.append(RatesVector(sc.name or Path(f).stem, tuple(sc.arrival_rates), str(f)))
    return out


@dataclass(frozen=True)
class Cell:
    """One point of the grid: a rates vector scaled by a load."""

    index: int
    vector: RatesVector
    load: float

    @property
    def rates(self) -> tuple[float, ...]:
        return tuple(self.load * r for r in self.vector.rates)

    @property
    def key(self) -> str:
        """The cell's file name stem (stable across runs: label and load)."""
        safe = "".join(c if c.isalnum() or c in "-_" else "_" for c in self.vector.label)
        return f"{safe}_load{self.load:.10g}"

    def to_dict(self) -> dict[str, Any]:
        return {"key": self.key, "rates": self.vector.label, "base_rates": list(
            self.vector.rates), "load": self.load, "arrival_rates": list(self.rates)}


@dataclass(frozen=True)
class CellTask:
    """Everything a worker needs to run one cell (picklable, no open resources)."""

    cell: Cell
    scenario: ScenarioConfig
    policies: tuple[PolicySpec, ...]
    runs: tuple[int, ...]
    frames: int
    engine: str = "direct"


@dataclass
class CellResult:
    """One cell's rows (``RESULT_COLUMNS``), and where and how long it ran."""

    key: str
    rows: list[dict[str, Any]]
    wall_time: float
    worker: str
    cpu_time: float = 0.0   # the worker process's CPU time spent on the cell

    def to_dict(self) -> dict[str, Any]:
        return {"key": self.key, "rows": self.rows, "wall_time": self.wall_time,
                "cpu_time": self.cpu_time, "worker": self.worker}


# -- running one cell ---------------------------------------------------------------------------
_POLICY_CACHE: dict[PolicySpec, Policy] = {}


def _policy(spec: PolicySpec) -> Policy:
    """The policy of ``spec``, loaded once per process (a checkpoint costs a torch import)."""
    pol = _POLICY_CACHE.get(spec)
    if pol is None:
        pol = _POLICY_CACHE[spec] = spec.make()
    return pol


def _median(values: Sequence[float]) -> float:
    return statistics.median(values) if values else math.nan


def _row(task: CellTask, label: str, run: int, frames: Sequence[FrameMetrics], events: int,
         end_reason: str, longest: int, agreed: int, decisions: int) -> dict[str, Any]:
    cell = task.cell
    n = len(frames)
    row: dict[str, Any] = {
        "cell": cell.key, "rates": cell.vector.label, "load": cell.load,
        "arrival_rates": ";".join(repr(r) for r in cell.rates), "policy": label, "run": run,
        "frames": n, "events": events, "end_reason": end_reason}
    for m in _PER_FRAME:
        row[m] = math.fsum(float(getattr(f, m)) for f in frames) / n if n else math.nan
    row["edt_median"] = _median([f.edt for f in frames])
    row["longest_session"] = longest
    row["battery"] = frames[-1].battery if n else math.nan
    row["agreed"] = agreed
    row["agreement"] = agreed / decisions if decisions else math.nan
    return {c: row[c] for c in RESULT_COLUMNS}


def run_cell(task: CellTask) -> CellResult:
    """Run every policy of ``task`` on every run of its cell; one row per policy and run.

    The direct engine runs the expert in its fast loop (its agreement is 1 by definition);
    every other policy is wrapped to count its agreement. The graph engine runs each policy's
    runs in one in-process graph (isolated from other processes)."""
    start, cpu = time.perf_counter(), time.process_time()
    cell = task.cell
    scenario = task.scenario.replace(arrival_rates=cell.rates, frames=task.frames,
                                     runs=len(task.runs), name=cell.key)
    rows: list[dict[str, Any]] = []
    for spec in task.policies:
        policy = _policy(spec)
        expert = type(policy) is ExpertPolicy
        if task.engine == "direct":
            for run in task.runs:
                wrapped = None if expert else AgreementPolicy(policy, first_run=run)
                r = run_direct(scenario, wrapped or policy, run, task.frames)
                agreed, decisions = (r.events, r.events) if wrapped is None else \
                    wrapped.run_counts(run)
                rows.append(_row(task, spec.label, run, r.frames, r.events, r.end_reason,
                                 r.longest_session, agreed, decisions))
        else:
            rows += _run_cell_graph(task, scenario, spec, policy, expert)
    return CellResult(key=cell.key, rows=rows, wall_time=time.perf_counter() - start,
                      worker=f"{platform.node()}:{os.getpid()}",
                      cpu_time=time.process_time() - cpu)


def _run_cell_graph(task: CellTask, scenario: ScenarioConfig, spec: PolicySpec,
                    policy: Policy, expert: bool) -> list[dict[str, Any]]:
    from ..runs.runner import run_scenario

    rows = []
    for first, count in run_stretches(task.runs):
        wrapped = AgreementPolicy(policy, first_run=first)
        result = run_scenario(scenario.replace(runs=count), engine="graph", first_run=first,
                              policy=wrapped, telemetry_period=0, isolated=True)
        if result.interrupted:
            raise KeyboardInterrupt
        for info in result.runs:
            run = int(info["run"])
            frames = [f for f in result.frames if f.run == run]
            agreed, decisions = wrapped.run_counts(run)
            rows.append(_row(task, spec.label, run, frames, int(info["events"]),
                             str(info["end_reason"]), int(info["longest_session"]),
                             decisions if expert else agreed, decisions))
    return rows


# -- results.csv back ---------------------------------------------------------------------------
def read_results(path: str | Path) -> list[dict[str, Any]]:
    """``results.csv`` back, numbers as int or float."""
    out = []
    with open(path, newline="", encoding="utf-8") as f:
        for row in csv.DictReader(f):
            out.append({k: _parse(k, v) for k, v in row.items()})
    return out


_TEXT_COLUMNS = {"cell", "rates", "arrival_rates", "policy", "end_reason", "metric", "worker"}


def _parse(key: str, v: str) -> Any:
    if key in _TEXT_COLUMNS:
        return v
    try:
        return int(v)
    except ValueError:
        try:
            return float(v)
        except ValueError:
            return v
