"""``unvail record``: record the paper's expert data set as bags and convert it.

The training set is runs ``0 .. runs-1`` and the test set the next ``test-runs`` runs, all with
the expert. Every run draws its traffic, battery and mobility from its own streams
(``unvail_model.rng.stream(seed, run, ...)``), so test runs are independent of the training
runs, as other seeds would be, while one ``--seed`` reproduces both.

    unvail record --config config/paper.yaml --out data/paper            # graph, 10+2 runs
    unvail record --out data/paper --engine direct                       # the same bytes, faster

Writes ``OUT/train_bag/``, ``OUT/test_bag/`` (rosbag2/MCAP), ``OUT/train.npz``,
``OUT/test.npz`` and ``OUT/record.json`` (``unvail.runs.record``).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from ..runs.record import record_dataset
from ..runs.runner import ENGINES
from ..runs.scenarios import default_config

__all__ = ["add_arguments", "run"]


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
