"""Record the paper's expert data set as bags and convert it (``unvail record``).

The training set is runs ``0 .. runs-1`` and the test set the next ``test_runs`` runs, all with
the expert. Every run draws its traffic, battery and mobility from its own streams
(``unvail_model.rng.stream(seed, run, ...)``), so test runs are independent of the training
runs, as other seeds would be, while one seed reproduces both.

Writes ``OUT/train_bag/``, ``OUT/test_bag/`` (rosbag2/MCAP), ``OUT/train.npz``,
``OUT/test.npz`` and ``OUT/record.json`` (timings and what was run).
"""

from __future__ import annotations

import platform
import shutil
import time
from pathlib import Path
from typing import Any

from unvail_model import __version__
from unvail_model.config import ScenarioConfig, scenario_from_file
from unvail_model.errors import UnvailError
from unvail_model.output import write_json_atomic
from unvail_model.policy import ExpertPolicy

from ..bags.errors import BagExistsError
from ..data.convert import OutputExistsError, convert_bags
from .runner import run_scenario

__all__ = ["OUTPUTS", "record_dataset", "record_set", "record_report", "clear_outputs"]

#: What ``unvail record`` writes inside ``--out``.
OUTPUTS = ("train_bag", "test_bag", "train.npz", "test.npz", "record.json")


def clear_outputs(out: Path, force: bool) -> None:
    """Remove an earlier ``unvail record``'s outputs in ``out`` (refused without ``force``)."""
    _clear(out, force)


def _clear(out: Path, force: bool) -> None:
    present = [out / name for name in OUTPUTS if (out / name).exists()]
    if not present:
        return
    if not force:
        raise OutputExistsError(f"{present[0]} exists; pass --force to replace the outputs "
                                f"of an earlier unvail record in {out}, or choose another "
                                "--out")
    for p in present:
        if p.is_dir():
            foreign = [c for c in p.iterdir() if c.name != "metadata.yaml"
                       and c.suffix != ".mcap"]
            if foreign:
                raise BagExistsError(f"{p} holds files that are not a bag ({foreign[0].name});"
                                     " not removing it: remove it yourself")
            shutil.rmtree(p)
        else:
            p.unlink()


def record_dataset(*, config: Path, out: Path, engine: str = "graph", runs: int | None = None,
                   frames: int | None = None, test_runs: int = 2, seed: int | None = None,
                   telemetry_period: int = 10, force: bool = False,
                   progress: bool = True) -> dict[str, Any]:
    """Record the training and test bags, convert them; returns what ``record.json`` holds."""
    if test_runs < 1:
        raise UnvailError(f"--test-runs = {test_runs} is invalid: allowed >= 1")
    scenario = scenario_from_file(config)
    out.mkdir(parents=True, exist_ok=True)
    _clear(out, force)
    train_runs = runs if runs is not None else scenario.runs
    report = record_report(engine=engine, config=config)
    for name, first, count in (("train", 0, train_runs), ("test", train_runs, test_runs)):
        entry, parameters, interrupted = record_set(
            scenario, out, name, first, count, engine=engine, frames=frames, seed=seed,
            telemetry_period=telemetry_period, force=force, progress=progress)
        report["sets"][name] = entry
        report["scenario"] = parameters
        if interrupted:
            report["interrupted"] = True
            write_json_atomic(out / "record.json", report)
            return report
    write_json_atomic(out / "record.json", report)
    return report


def record_report(*, engine: str, config: Path) -> dict[str, Any]:
    """``record.json`` before any set is recorded (``sets`` empty)."""
    return {"engine": engine, "config": str(config), "policy": "expert",
            "versions": {"unvail": __version__, "python": platform.python_version()},
            "sets": {}}


def record_set(scenario: ScenarioConfig, out: Path, name: str, first: int, count: int, *,
               engine: str, frames: int | None, seed: int | None, telemetry_period: int,
               force: bool, progress: bool) -> tuple[dict[str, Any], dict[str, Any], bool]:
    """Record the expert's runs ``first .. first+count-1`` as ``out/<name>_bag`` and convert
    them to ``out/<name>.npz``. Returns the set's entry of ``record.json``, the scenario's
    parameters as run, and whether it was interrupted (then nothing was converted). Sets are
    independent of each other, so they may be recorded in parallel."""
    bag = out / f"{name}_bag"
    result = run_scenario(scenario, engine=engine, runs=count, frames=frames, seed=seed,
                          first_run=first, policy=ExpertPolicy(), progress=progress,
                          bag=bag, telemetry_period=telemetry_period,
                          isolated=engine == "graph")
    entry: dict[str, Any] = {
        "bag": str(bag), "runs": [r["run"] for r in result.runs],
        "events": result.events, "record_seconds": result.wall_time,
        "events_per_second": result.events_per_second, "completed": result.completed}
    parameters = result.scenario.to_parameters()
    if result.interrupted:
        return entry, parameters, True
    start = time.perf_counter()
    samples = convert_bags([bag], out / f"{name}.npz", force=force, progress=progress)
    entry.update(dataset=str(out / f"{name}.npz"), samples=len(samples),
                 convert_seconds=time.perf_counter() - start)
    return entry, parameters, False
