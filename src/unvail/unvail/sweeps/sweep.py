"""``unvail sweep``: every policy across a grid of loads and rate assignments, on paired runs.

The grid (rates vectors x loads = cells) and the pairing of runs across policies and cells
are described, and built, in ``.sweep_cells``.

A cell is the unit of work of the backends (``unvail.sweeps.backends``): it runs every
policy on every run and returns one row per policy and run (``.stats``: the intervals).
Finished cells are stored as they end (``cells/<cell>.json``, written atomically); a rerun
with the same settings skips them, so an interrupted sweep loses at most the cells that were
running. The tables are built from the stored cells only, in grid order, with floats written
exactly (``repr``): the same settings give the same ``results.csv`` byte for byte, whatever
backend and worker count ran them. Wall times, which differ from run to run, go to
``walls.csv``.

Outputs in ``--out``: ``sweep.json`` (settings), ``cells/``, ``results.csv`` (one row per
cell x policy x run), ``walls.csv``, ``summary.csv`` (per cell, policy and metric: the mean
with its 95 % t-interval, and the mean paired difference against the expert with its
t-interval), and, from ``unvail.sweeps.sweep_report``, the figures and ``report.md``.
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import platform
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from unvail_model import __version__
from unvail_model.config import ScenarioConfig, scenario_from_file
from unvail_model.output import write_atomic, write_json_atomic

from .stats import SUMMARY_COLUMNS, summarise
from .sweep_cells import (
    DEFAULT_FIRST_RUN,
    DEFAULT_LOADS,
    ENGINES,
    RESULT_COLUMNS,
    Cell,
    CellResult,
    CellTask,
    PolicySpec,
    RatesVector,
    SweepError,
    new_rates_vectors,
    parse_loads,
    parse_policies,
    rate_vectors,
)

__all__ = ["SweepSpec", "SweepResult", "run_sweep", "write_tables", "build_spec", "store_cell"]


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


def _cell_path(out: Path, cell: Cell) -> Path:
    return out / "cells" / f"{cell.key}.json"


def store_cell(out: Path, spec: SweepSpec, cell: Cell, result: CellResult, *,
               backend: str, settings_hash: str | None = None) -> None:
    """Store one finished cell (atomically) where ``run_sweep`` looks for it
    (``settings_hash``: ``spec.settings_hash()``, if the caller has it)."""
    h = settings_hash or spec.settings_hash()
    write_json_atomic(_cell_path(out, cell), {"settings_hash": h,
                                              "cell": cell.to_dict(), "backend": backend,
                                              **result.to_dict()})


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
        store_cell(out, spec, by_key[result.key], result, backend=backend.name,
                   settings_hash=h)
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
    write_atomic(files["results"], _csv_text(RESULT_COLUMNS, rows))
    walls = [{"cell": c.key, "wall_time": c.wall_time, "cpu_time": c.cpu_time,
              "worker": c.worker} for c in cells]
    write_atomic(files["walls"], _csv_text(("cell", "wall_time", "cpu_time", "worker"),
                                           walls))
    summary = summarise(rows, [p.label for p in spec.policies])
    write_atomic(files["summary"], _csv_text(SUMMARY_COLUMNS, summary))
    write_json_atomic(files["summary_json"], {"format": "unvail-sweep-summary",
                                              "format_version": 1, "rows": summary})
    return files


def build_spec(*, config: str | Path, loads: str | Sequence[float] = DEFAULT_LOADS,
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
