"""``unvail record``: record the paper's expert data set as bags and convert it.

The training set is runs ``0 .. runs-1`` and the test set the next ``test-runs`` runs, all with
the expert. Every run draws its traffic, battery and mobility from its own streams
(``unvail_model.rng.stream(seed, run, ...)``), so test runs are independent of the training
runs, as other seeds would be, while one ``--seed`` reproduces both.

    unvail record --config config/paper.yaml --out data/paper            # graph, 10+2 runs
    unvail record --out data/paper --engine direct                       # the same bytes, faster

Writes ``OUT/train_bag/``, ``OUT/test_bag/`` (rosbag2/MCAP), ``OUT/train.npz``,
``OUT/test.npz`` and ``OUT/record.json`` (timings and what was run).
"""

from __future__ import annotations

import argparse
import platform
import shutil
import time
from pathlib import Path
from typing import Any

from unvail_model import __version__
from unvail_model.config import scenario_from_file
from unvail_model.errors import UnvailError
from unvail_model.output import write_json_atomic
from unvail_model.policy import ExpertPolicy

from ..bag import BagExistsError
from ..dataset import OutputExistsError, convert_bags
from ..runner import ENGINES, run_scenario
from .emulate import default_config

__all__ = ["add_arguments", "run", "OUTPUTS", "record_dataset"]

#: What ``unvail record`` writes inside ``--out``.
OUTPUTS = ("train_bag", "test_bag", "train.npz", "test.npz", "record.json")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", type=Path, default=None,
                   help="scenario parameter file (default: config/paper.yaml)")
    p.add_argument("--out", type=Path, required=True, help="output folder")
    p.add_argument("--engine", choices=ENGINES, default="graph",
                   help="graph: record the ROS 2 graph's topics (default); direct: write the "
                        "same bags without ROS")
    p.add_argument("--runs", type=int, default=None,
                   help="training runs (default: the config's runs, 10 for the paper)")
    p.add_argument("--frames", type=int, default=None,
                   help="frames per run (default: the config's, 50 for the paper)")
    p.add_argument("--test-runs", type=int, default=2, help="test runs after the training runs")
    p.add_argument("--seed", type=int, default=None, help="seed (default: the config's)")
    p.add_argument("--telemetry-period", type=int, default=10,
                   help="record positions and battery every N events (0: off)")
    p.add_argument("--force", action="store_true",
                   help="replace earlier outputs of unvail record in --out")
    p.add_argument("--quiet", action="store_true", help="no progress bars")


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
    report: dict[str, Any] = {
        "engine": engine, "config": str(config), "policy": "expert",
        "versions": {"unvail": __version__, "python": platform.python_version()},
        "sets": {}}
    for name, first, count in (("train", 0, train_runs), ("test", train_runs, test_runs)):
        bag = out / f"{name}_bag"
        result = run_scenario(scenario, engine=engine, runs=count, frames=frames, seed=seed,
                              first_run=first, policy=ExpertPolicy(), progress=progress,
                              bag=bag, telemetry_period=telemetry_period,
                              isolated=engine == "graph")
        entry: dict[str, Any] = {
            "bag": str(bag), "runs": [r["run"] for r in result.runs],
            "events": result.events, "record_seconds": result.wall_time,
            "events_per_second": result.events_per_second, "completed": result.completed}
        report["sets"][name] = entry
        report["scenario"] = result.scenario.to_parameters()
        if result.interrupted:
            report["interrupted"] = True
            write_json_atomic(out / "record.json", report)
            return report
        start = time.perf_counter()
        samples = convert_bags([bag], out / f"{name}.npz", force=force, progress=progress)
        entry.update(dataset=str(out / f"{name}.npz"), samples=len(samples),
                     convert_seconds=time.perf_counter() - start)
    write_json_atomic(out / "record.json", report)
    return report


def run(args: argparse.Namespace) -> int:
    report = record_dataset(config=args.config or default_config(), out=args.out,
                            engine=args.engine, runs=args.runs, frames=args.frames,
                            test_runs=args.test_runs, seed=args.seed,
                            telemetry_period=args.telemetry_period, force=args.force,
                            progress=not args.quiet)
    for name, s in report["sets"].items():
        line = (f"{name}: runs {s['runs'][0]}..{s['runs'][-1]}, {s['events']} events recorded "
                f"in {s['record_seconds']:.1f} s ({s['events_per_second']:,.0f} events/s, "
                f"engine {report['engine']})") if s["runs"] else f"{name}: no run"
        if "samples" in s:
            line += (f"; {s['samples']} samples -> {s['dataset']} in "
                     f"{s['convert_seconds']:.1f} s")
        print(line)
    if report.get("interrupted"):
        print(f"interrupted: the bags in {args.out} hold every event up to the interruption; "
              "no data set was written")
        return 130
    print(f"wrote {args.out / 'record.json'}")
    return 0
