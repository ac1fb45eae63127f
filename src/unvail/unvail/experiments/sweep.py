"""``unvail sweep``: every policy across a grid of loads and rate assignments, on paired runs.

The grid. A *rates vector* assigns an arrival rate to each UE: the configured one, ``P`` random
permutations of it (drawn from the scenario seed, so one seed gives one grid), and the
paper's new-rates vectors (``config/new_rates_1.yaml``, ``new_rates_2.yaml``). A *load*
scales every rate of a vector. A *cell* is one (rates vector, load): its scenario is the
configured one with the arrival rates ``load * rates``.

Pairing. In every cell, every policy runs the same run indices (``first_run ..``), and every
random draw of a run comes from ``unvail_model.rng.stream(seed, run, kind)``, which no policy
changes: all policies face the same packets and service demands (common random numbers, the
same across cells too). Differences against the expert are therefore taken run by run.

A cell is the unit of work of the backends (``unvail.experiments.backends``): it runs every
policy on every run and returns one row per policy and run. Finished cells are stored as they
end (``cells/<cell>.json``, written atomically); a rerun with the same settings skips them, so
an interrupted sweep loses at most the cells that were running. The tables are built from the
stored cells only, in grid order, with floats written exactly (``repr``): the same settings
give the same ``results.csv`` byte for byte, whatever backend and worker count ran them. Wall
times, which differ from run to run, go to ``walls.csv``.

Outputs in ``--out``: ``sweep.json`` (settings), ``cells/``, ``results.csv`` (one row per
cell x policy x run), ``walls.csv``, ``summary.csv`` (per cell, policy and metric: the mean
with its 95 % t-interval, and the mean paired difference against the expert with its
t-interval), and, from ``unvail.experiments.sweep_report``, the figures and ``report.md``.
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import math
import os
import platform
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from unvail_model import __version__
from unvail_model.config import ScenarioConfig, scenario_from_file
from unvail_model.engine import run_direct
from unvail_model.errors import UnvailError
from unvail_model.expert import expert_ue
from unvail_model.metrics import FrameMetrics
from unvail_model.output import write_json_atomic
from unvail_model.policy import ExpertPolicy, Observation, Policy

__all__ = [
    "SweepError",
    "DEFAULT_FIRST_RUN",
    "ENGINES",
    "RESULT_COLUMNS",
    "SUMMARY_METRICS",
    "PolicySpec",
    "RatesVector",
    "Cell",
    "CellTask",
    "CellResult",
    "SweepSpec",
    "SweepResult",
    "parse_policies",
    "parse_loads",
    "rate_vectors",
    "new_rates_vectors",
    "run_cell",
    "run_sweep",
    "build_spec",
    "read_results",
    "summarise",
    "t_quantile",
    "t_interval",
    "write_text_atomic",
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


def parse_policies(text: str | Sequence[str]) -> list[PolicySpec]:
    """``expert,max_queue,bc:runs/bc,dag=bc:runs/dag`` -> specs, in order.

    ``NAME`` or ``NAME:MODEL`` (``bc:DIR``), optionally prefixed with ``LABEL=``; the default
    label of ``bc:DIR`` is the folder's name (``bc``, ``dag``; made unique with ``_2``...)."""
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
                             f"among {', '.join(choices)} (bc as bc:CHECKPOINT_DIR)")
        if name == "bc" and not model:
            raise SweepError(f"--policies: {raw.strip()!r} needs a checkpoint folder, as "
                             "bc:runs/bc")
        if model and name != "bc":
            raise SweepError(f"--policies: {raw.strip()!r}: only bc takes a model folder")
        if model and not (Path(model) / "config.json").exists():
            raise SweepError(f"--policies: {model} holds no checkpoint (config.json); train "
                             "one with 'unvail train --out DIR'")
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


def parse_loads(text: str) -> tuple[float, ...]:
    """``START:STOP:STEP`` (STOP included), ``a,b,c`` or one number -> the loads.

    Values are rounded to 10 decimals so that ``0.5:1.5:0.125`` gives exactly 0.5, 0.625, ..."""
    try:
        if ":" in text:
            parts = [float(x) for x in text.split(":")]
            if len(parts) != 3:
                raise ValueError
            start, stop, step = parts
            if step <= 0 or stop < start:
                raise ValueError
            n = math.floor((stop - start) / step + 1e-9) + 1
            loads = [round(start + i * step, 10) for i in range(n)]
        else:
            loads = [round(float(x), 10) for x in text.split(",") if x.strip()]
    except ValueError as err:
        raise SweepError(f"--load {text!r}: give START:STOP:STEP with STEP > 0 and "
                         "STOP >= START (0.5:1.5:0.125), a list (0.5,1,1.5) or a number"
                         ) from err
    if not loads or any(not (v > 0 and math.isfinite(v)) for v in loads):
        raise SweepError(f"--load {text!r}: every load must be a number > 0")
    return tuple(dict.fromkeys(loads))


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


class _Agreement:
    """Wraps a policy; counts, per run, its decisions whose UE equals the expert's choice on
    the same observation (closed loop: on the states the wrapped policy visits). Both engines
    call ``reset`` once per run, in run order."""

    def __init__(self, inner: Policy) -> None:
        self.inner = inner
        self.name = inner.name
        self.counts: list[list[int]] = []   # per run: [agreeing decisions, decisions]
        self._limit, self._margin, self._threshold = 200, 40, 75

    def reset(self, scenario: ScenarioConfig, ue_sectors: tuple[int, ...]) -> None:
        self.inner.reset(scenario, ue_sectors)
        self._limit, self._margin = scenario.queue_limit, scenario.overflow_margin
        self._threshold = scenario.service_threshold
        self.counts.append([0, 0])

    def decide(self, obs: Observation) -> tuple[int, int]:
        k, m = self.inner.decide(obs)
        c = self.counts[-1]
        c[0] += k == expert_ue(obs.queue_lengths, obs.active_ue, self._limit, self._margin,
                               self._threshold)
        c[1] += 1
        return k, m


def _median(values: Sequence[float]) -> float:
    v = sorted(values)
    n = len(v)
    if not n:
        return math.nan
    return v[n // 2] if n % 2 else (v[n // 2 - 1] + v[n // 2]) / 2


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
                wrapped = None if expert else _Agreement(policy)
                r = run_direct(scenario, wrapped or policy, run, task.frames)
                agreed, decisions = (r.events, r.events) if wrapped is None else \
                    wrapped.counts[-1]
                rows.append(_row(task, spec.label, run, r.frames, r.events, r.end_reason,
                                 r.longest_session, agreed, decisions))
        else:
            rows += _run_cell_graph(task, scenario, spec, policy, expert)
    return CellResult(key=cell.key, rows=rows, wall_time=time.perf_counter() - start,
                      worker=f"{platform.node()}:{os.getpid()}",
                      cpu_time=time.process_time() - cpu)


def _run_cell_graph(task: CellTask, scenario: ScenarioConfig, spec: PolicySpec,
                    policy: Policy, expert: bool) -> list[dict[str, Any]]:
    from .runner import run_scenario

    rows = []
    for first, count in _stretches(task.runs):
        wrapped = _Agreement(policy)
        result = run_scenario(scenario.replace(runs=count), engine="graph", first_run=first,
                              policy=wrapped, telemetry_period=0, isolated=True)
        if result.interrupted:
            raise KeyboardInterrupt
        for i, info in enumerate(result.runs):
            run = int(info["run"])
            frames = [f for f in result.frames if f.run == run]
            agreed, decisions = wrapped.counts[i]
            rows.append(_row(task, spec.label, run, frames, int(info["events"]),
                             str(info["end_reason"]), int(info["longest_session"]),
                             decisions if expert else agreed, decisions))
    return rows


def _stretches(runs: Sequence[int]) -> list[tuple[int, int]]:
    out: list[tuple[int, int]] = []
    for r in runs:
        if out and out[-1][0] + out[-1][1] == r:
            out[-1] = (out[-1][0], out[-1][1] + 1)
        else:
            out.append((r, 1))
    return out


# -- the sweep ------------------------------------------------------------------------------------
@dataclass(frozen=True)
class SweepSpec:
    """A whole sweep: the base scenario, the grid, the policies, the paired runs."""

    scenario: ScenarioConfig
    vectors: tuple[RatesVector, ...]
    loads: tuple[float, ...]
    policies: tuple[PolicySpec, ...]
    runs: tuple[int, ...]
    frames: int
    engine: str = "direct"
    config_file: str = ""

    def __post_init__(self) -> None:
        if self.engine not in ENGINES:
            raise SweepError(f"--engine {self.engine!r}: choose one of {', '.join(ENGINES)}")
        if not self.runs:
            raise SweepError("--seeds must be >= 1 (paired runs per cell and policy)")
        if self.frames < 1:
            raise SweepError(f"--frames {self.frames}: allowed >= 1")
        for v in self.vectors:
            if len(v.rates) != self.scenario.ue_count:
                raise SweepError(f"rates vector {v.label} ({v.source}) has {len(v.rates)} "
                                 f"rates; the scenario has {self.scenario.ue_count} UEs")

    def cells(self) -> list[Cell]:
        """Rates vector by rates vector, each over every load."""
        return [Cell(i * len(self.loads) + j, v, load)
                for i, v in enumerate(self.vectors) for j, load in enumerate(self.loads)]

    def tasks(self) -> list[CellTask]:
        return [CellTask(c, self.scenario, self.policies, self.runs, self.frames, self.engine)
                for c in self.cells()]

    def settings(self) -> dict[str, Any]:
        """What must be equal for stored cells to be reused (``sweep.json``)."""
        params = self.scenario.to_parameters()
        params.pop("arrival_rates")
        for k in ("runs", "frames", "name"):
            params.pop(k, None)
        return {"scenario": params, "policies": [p.fingerprint() for p in self.policies],
                "runs": list(self.runs), "frames": self.frames, "engine": self.engine}

    def settings_hash(self) -> str:
        text = json.dumps(self.settings(), sort_keys=True, default=str)
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    def to_dict(self) -> dict[str, Any]:
        return {"format": "unvail-sweep", "format_version": 1, "config": self.config_file,
                "settings": self.settings(), "settings_hash": self.settings_hash(),
                "loads": list(self.loads),
                "vectors": [{"label": v.label, "rates": list(v.rates), "source": v.source}
                            for v in self.vectors],
                "cells": [c.to_dict() for c in self.cells()],
                "versions": {"unvail": __version__, "python": platform.python_version()}}


@dataclass
class SweepResult:
    """Where a sweep wrote its outputs and what it did."""

    out_dir: Path
    spec: SweepSpec
    cells_total: int
    cells_reused: int
    cells_run: int
    wall_time: float
    backend: str
    completed: bool
    files: dict[str, Path] = field(default_factory=dict)


def write_text_atomic(path: Path, text: str) -> None:
    """``text`` to ``path`` atomically (a temporary file in the same folder, then rename)."""
    import tempfile

    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8", newline="") as f:
            f.write(text)
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _cell_path(out: Path, cell: Cell) -> Path:
    return out / "cells" / f"{cell.key}.json"


def _load_cell(path: Path, cell: Cell, settings_hash: str) -> CellResult | None:
    """A stored cell if it is this sweep's (same settings and cell), else None."""
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError):
        return None
    if data.get("settings_hash") != settings_hash or data.get("cell") != cell.to_dict():
        return None
    return CellResult(key=data["key"], rows=data["rows"], wall_time=data["wall_time"],
                      worker=data["worker"], cpu_time=data.get("cpu_time", 0.0))


def _check_out(out: Path, spec: SweepSpec, force: bool) -> None:
    manifest = out / "sweep.json"
    if not manifest.exists():
        return
    try:
        old = json.loads(manifest.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError):
        old = {}
    if old.get("settings_hash") == spec.settings_hash():
        return
    if not force:
        raise SweepError(f"{out} holds a sweep with other settings (sweep.json: scenario, "
                         "policies, models, runs, frames or engine differ); choose another "
                         "--out, or pass --force to discard its cells")
    cells = out / "cells"
    if cells.is_dir():
        for p in cells.glob("*.json"):
            p.unlink()


def run_sweep(spec: SweepSpec, out_dir: str | Path, *, backend: Any = None,
              progress: bool = True, force: bool = False, report: bool = True,
              log: Callable[[str], None] | None = None) -> SweepResult:
    """Run the cells of ``spec`` not yet stored in ``out_dir`` on ``backend`` (default: the
    local process pool), then write the tables (and, with ``report``, figures and report.md).

    Ctrl-C (KeyboardInterrupt) stops the backend; every cell that finished is already stored,
    the tables are not written, and the exception propagates."""
    from .backends import LocalBackend

    say = log or (lambda _m: None)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    _check_out(out, spec, force)
    write_json_atomic(out / "sweep.json", spec.to_dict())
    backend = backend or LocalBackend()
    h = spec.settings_hash()
    cells = spec.cells()
    done: dict[str, CellResult] = {}
    for c in cells:
        stored = _load_cell(_cell_path(out, c), c, h)
        if stored is not None:
            done[c.key] = stored
    todo = [t for t in spec.tasks() if t.cell.key not in done]
    say(f"sweep: {len(cells)} cells ({len(spec.vectors)} rates vectors x {len(spec.loads)} "
        f"loads) x {len(spec.policies)} policies x {len(spec.runs)} runs x {spec.frames} "
        f"frames, {spec.engine} engine; {len(done)} cell(s) stored, {len(todo)} to run on "
        f"{backend.describe()}")
    by_key = {c.key: c for c in cells}
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(cells), initial=len(done), desc="sweep", unit="cell",
                   dynamic_ncols=True, smoothing=0.1)

    def finished(result: CellResult) -> None:
        cell = by_key[result.key]
        write_json_atomic(_cell_path(out, cell), {"settings_hash": h, "cell": cell.to_dict(),
                                                  "backend": backend.name,
                                                  **result.to_dict()})
        done[result.key] = result
        if bar is not None:
            bar.update(1)

    start = time.perf_counter()
    try:
        if todo:
            backend.run(todo, finished)
    finally:
        if bar is not None:
            bar.close()
    wall = time.perf_counter() - start
    result = SweepResult(out_dir=out, spec=spec, cells_total=len(cells),
                         cells_reused=len(cells) - len(todo), cells_run=len(todo),
                         wall_time=wall, backend=backend.name, completed=True)
    result.files = write_tables(spec, out, [done[c.key] for c in cells])
    if report:
        from .sweep_report import write_sweep_report

        result.files.update(write_sweep_report(out))
    return result


# -- tables -------------------------------------------------------------------------------------
def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return repr(v)
    return str(v)


def _csv_text(columns: Sequence[str], rows: Sequence[dict[str, Any]]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(columns)
    for r in rows:
        w.writerow([_fmt(r[c]) for c in columns])
    return buf.getvalue()


def write_tables(spec: SweepSpec, out: Path, cells: Sequence[CellResult]) -> dict[str, Path]:
    """``results.csv`` (grid order, then policy order, then run), ``walls.csv``,
    ``summary.csv`` and ``summary.json``."""
    order = {p.label: i for i, p in enumerate(spec.policies)}
    rows = [r for c in cells for r in sorted(c.rows, key=lambda r: (order[r["policy"]],
                                                                    r["run"]))]
    files = {"results": out / "results.csv", "walls": out / "walls.csv",
             "summary": out / "summary.csv", "summary_json": out / "summary.json"}
    write_text_atomic(files["results"], _csv_text(RESULT_COLUMNS, rows))
    walls = [{"cell": c.key, "wall_time": c.wall_time, "cpu_time": c.cpu_time,
              "worker": c.worker} for c in cells]
    write_text_atomic(files["walls"], _csv_text(("cell", "wall_time", "cpu_time", "worker"),
                                                walls))
    summary = summarise(rows, [p.label for p in spec.policies])
    write_text_atomic(files["summary"], _csv_text(SUMMARY_COLUMNS, summary))
    write_json_atomic(files["summary_json"], {"format": "unvail-sweep-summary",
                                              "format_version": 1, "rows": summary})
    return files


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


# -- statistics ---------------------------------------------------------------------------------
def _betacf(a: float, b: float, x: float) -> float:
    """The continued fraction of the regularised incomplete beta function (modified Lentz)."""
    tiny, eps = 1e-300, 1e-15
    qab, qap, qam = a + b, a + 1.0, a - 1.0
    c, d = 1.0, 1.0 - qab * x / qap
    d = 1.0 / (d if abs(d) > tiny else tiny)
    h = d
    for m in range(1, 10_000):
        m2 = 2 * m
        aa = m * (b - m) * x / ((qam + m2) * (a + m2))
        d = 1.0 + aa * d
        d = 1.0 / (d if abs(d) > tiny else tiny)
        c = 1.0 + aa / c
        c = c if abs(c) > tiny else tiny
        h *= d * c
        aa = -(a + m) * (qab + m) * x / ((a + m2) * (qap + m2))
        d = 1.0 + aa * d
        d = 1.0 / (d if abs(d) > tiny else tiny)
        c = 1.0 + aa / c
        c = c if abs(c) > tiny else tiny
        delta = d * c
        h *= delta
        if abs(delta - 1.0) < eps:
            break
    return h


def _betainc(a: float, b: float, x: float) -> float:
    """The regularised incomplete beta function ``I_x(a, b)``."""
    if x <= 0.0:
        return 0.0
    if x >= 1.0:
        return 1.0
    ln = (math.lgamma(a + b) - math.lgamma(a) - math.lgamma(b) + a * math.log(x)
          + b * math.log1p(-x))
    front = math.exp(ln)
    if x < (a + 1.0) / (a + b + 2.0):
        return front * _betacf(a, b, x) / a
    return 1.0 - front * _betacf(b, a, 1.0 - x) / b


def _t_cdf(t: float, df: float) -> float:
    tail = 0.5 * _betainc(df / 2.0, 0.5, df / (df + t * t))
    return 1.0 - tail if t >= 0 else tail


def t_quantile(p: float, df: float) -> float:
    """The ``p`` quantile of Student's t distribution with ``df`` degrees of freedom (the
    normal's for ``df = inf``), by bisection on the CDF (numpy and scipy not needed)."""
    if not 0.0 < p < 1.0:
        raise ValueError(f"t_quantile: p = {p} must lie in (0, 1)")
    if not df > 0:
        raise ValueError(f"t_quantile: df = {df} must be > 0")
    if p < 0.5:
        return -t_quantile(1.0 - p, df)
    if p == 0.5:
        return 0.0
    cdf: Callable[[float], float] = (
        (lambda x: 0.5 * (1.0 + math.erf(x / math.sqrt(2.0)))) if math.isinf(df)
        else (lambda x: _t_cdf(x, df)))
    lo, hi = 0.0, 1.0
    while cdf(hi) < p:
        lo, hi = hi, hi * 2.0
        if hi > 1e12:
            return math.inf
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if cdf(mid) < p:
            lo = mid
        else:
            hi = mid
        if hi - lo <= 1e-13 * max(1.0, hi):
            break
    return 0.5 * (lo + hi)


def t_interval(values: Sequence[float], confidence: float = 0.95
               ) -> tuple[float, float, float]:
    """``(mean, low, high)``: the mean and its two-sided t-interval (nan bounds for n < 2)."""
    v = [float(x) for x in values if not math.isnan(float(x))]
    n = len(v)
    if n == 0:
        return math.nan, math.nan, math.nan
    mean = math.fsum(v) / n
    if n < 2:
        return mean, math.nan, math.nan
    sd = math.sqrt(math.fsum((x - mean) ** 2 for x in v) / (n - 1))
    half = t_quantile(0.5 + confidence / 2.0, n - 1) * sd / math.sqrt(n)
    return mean, mean - half, mean + half


SUMMARY_COLUMNS = ("cell", "rates", "load", "policy", "metric", "n", "mean", "ci_low",
                   "ci_high", "expert_mean", "difference", "difference_ci_low",
                   "difference_ci_high", "relative_difference", "relative_ci_low",
                   "relative_ci_high", "significant")


def summarise(rows: Sequence[dict[str, Any]], policies: Sequence[str],
              metrics: Sequence[str] = tuple(SUMMARY_METRICS), confidence: float = 0.95
              ) -> list[dict[str, Any]]:
    """Per cell, policy and metric: the mean over runs with its t-interval, and the mean paired
    difference against the expert (policy minus expert, run by run) with its t-interval; the
    relative difference and its interval divide those by the expert's mean (nan when it is 0).
    ``significant`` is 1 when the difference's interval excludes 0."""
    cells: dict[str, list[dict[str, Any]]] = {}
    for r in rows:
        cells.setdefault(r["cell"], []).append(r)
    out = []
    for key, crow in cells.items():
        expert = {r["run"]: r for r in crow if r["policy"] == "expert"}
        for pol in policies:
            mine = {r["run"]: r for r in crow if r["policy"] == pol}
            if not mine:
                continue
            first = next(iter(mine.values()))
            paired = sorted(mine.keys() & expert.keys())
            for m in metrics:
                mean, lo, hi = t_interval([mine[k][m] for k in sorted(mine)], confidence)
                em = (math.fsum(float(expert[k][m]) for k in paired) / len(paired)
                      if paired else math.nan)
                d, dlo, dhi = t_interval([float(mine[k][m]) - float(expert[k][m])
                                          for k in paired], confidence)
                scale = abs(em) if em and not math.isnan(em) else math.nan
                sig = (int(dlo > 0 or dhi < 0) if not (math.isnan(dlo) or math.isnan(dhi))
                       else 0)
                out.append({"cell": key, "rates": first["rates"], "load": first["load"],
                            "policy": pol, "metric": m, "n": len(mine), "mean": mean,
                            "ci_low": lo, "ci_high": hi, "expert_mean": em, "difference": d,
                            "difference_ci_low": dlo, "difference_ci_high": dhi,
                            "relative_difference": d / scale, "relative_ci_low": dlo / scale,
                            "relative_ci_high": dhi / scale, "significant": sig})
    return out


def build_spec(*, config: str | Path, loads: str | Sequence[float] = "0.5:1.5:0.125",
               permutations: int = 4, new_rates: bool | Sequence[Path] | None = None,
               policies: str | Sequence[str] = "expert", seeds: int = 20,
               first_run: int = DEFAULT_FIRST_RUN, frames: int = 50,
               events_per_frame: int | None = None, seed: int | None = None,
               engine: str = "direct") -> SweepSpec:
    """The ``SweepSpec`` of ``unvail sweep``'s options. ``new_rates``: ``None``/``True`` the
    files next to ``config``, ``False`` none, or the files to add."""
    if permutations < 0:
        raise SweepError(f"--permutations {permutations}: allowed >= 0")
    if seeds < 1:
        raise SweepError(f"--seeds {seeds}: allowed >= 1")
    changes: dict[str, Any] = {}
    if events_per_frame is not None:
        changes["events_per_frame"] = events_per_frame
    if seed is not None:
        changes["seed"] = seed
    base = scenario_from_file(config, **changes)
    if new_rates is False:
        extra: list[RatesVector] = []
    elif new_rates is None or new_rates is True:
        extra = new_rates_vectors(Path(config))
    else:
        extra = new_rates_vectors(Path(config), list(new_rates))
    load_values = parse_loads(loads) if isinstance(loads, str) else tuple(loads)
    return SweepSpec(scenario=base, vectors=tuple(rate_vectors(base, permutations, extra=extra)),
                     loads=load_values, policies=tuple(parse_policies(policies)),
                     runs=tuple(range(first_run, first_run + seeds)), frames=frames,
                     engine=engine, config_file=str(config))
