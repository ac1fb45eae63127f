"""``unvail emulate``: run a scenario and write frames.csv and summary.json."""

from __future__ import annotations

import argparse
from pathlib import Path

from unvail_model.config import parse_parameter_arguments, scenario_from_file

from ..report.tables import format_table
from ..runs.runner import ENGINES, run_scenario
from ..runs.scenarios import default_config

__all__ = ["add_arguments", "run", "print_frames"]


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", type=Path, default=None,
                   help="ROS parameter file of the scenario (default: config/paper.yaml)")
    p.add_argument("--engine", choices=ENGINES, default="graph",
                   help="graph: the ROS 2 node graph in this process (default); "
                        "direct: the same model objects without ROS")
    p.add_argument("--runs", type=int, default=None, help="number of runs (default: config)")
    p.add_argument("--frames", type=int, default=None, help="frames per run (default: config)")
    p.add_argument("--seed", type=int, default=None, help="seed (default: config)")
    p.add_argument("--first-run", type=int, default=0, help="index of the first run")
    p.add_argument("--policy", default="expert",
                   help="expert (default), bc (with --model), max_queue, round_robin")
    p.add_argument("--model", default=None, help="checkpoint folder for --policy bc or rl")
    p.add_argument("--out", type=Path, default=None, help="write frames.csv, summary.json here")
    p.add_argument("--bag", type=Path, default=None, help="record a rosbag2/MCAP bag here")
    p.add_argument("--telemetry-period", type=int, default=10,
                   help="publish positions and battery every N events (0: off)")
    p.add_argument("--quiet", action="store_true", help="no progress bar and no table")
    p.add_argument("-p", "--param", dest="params", action="append", default=[],
                   metavar="NAME:=VALUE",
                   help="set a scenario parameter, as ROS's -p does (repeatable; the value in "
                        "YAML, e.g. -p arrival_rates:=[3.0,5.0,10.0,8.0,7.0]); an unknown "
                        "name is an error")


def print_frames(result: object, limit: int = 12) -> None:
    frames = result.frames  # type: ignore[attr-defined]
    cols = ("run", "frame", "delivered", "dropped", "service_time", "energy", "edt",
            "switches", "longest_session", "moves")
    shown = frames if len(frames) <= limit else frames[: limit // 2] + frames[-limit // 2:]
    print(format_table(cols, [[getattr(f, c) for c in cols] for f in shown],
                       title=f"per-frame metrics ({len(frames)} frames"
                             f"{', first and last shown' if len(shown) < len(frames) else ''})"))


def run(args: argparse.Namespace) -> int:
    config = args.config or default_config()
    overrides = parse_parameter_arguments(getattr(args, "params", []) or [])
    scenario = scenario_from_file(config, **overrides)
    result = run_scenario(scenario, engine=args.engine, runs=args.runs, frames=args.frames,
                          seed=args.seed, first_run=args.first_run, out_dir=args.out,
                          policy=args.policy, model_path=args.model, progress=not args.quiet,
                          bag=args.bag, telemetry_period=args.telemetry_period)
    if not args.quiet:
        print_frames(result)
        t = result.totals()
        print(f"\n{result.events} events in {result.wall_time:.2f} s "
              f"({result.events_per_second:,.0f} events/s, engine {result.engine}); "
              f"mean EDT {t['mean_edt']:.2f}, drops/frame {t['mean_dropped_per_frame']:.1f}, "
              f"energy/frame {t['mean_energy_per_frame']:.1f}, "
              f"longest session {t['longest_session']}")
        if args.out:
            print(f"wrote {args.out / 'frames.csv'} and {args.out / 'summary.json'}")
        if args.bag:
            print(f"recorded {args.bag}")
    if result.interrupted:
        print("interrupted: summary.json marks the run incomplete; finished frames are kept")
        return 130
    return 0
