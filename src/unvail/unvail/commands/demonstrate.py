"""``unvail demonstrate``: fly the UAV yourself from the terminal; the run is recorded as a bag."""

from __future__ import annotations

import argparse
from pathlib import Path

from unvail_model.config import scenario_from_file

from ..runs.demonstrate import DEFAULT_REAL_TIME_FACTOR, run_demonstration
from ..runs.scenarios import default_config

__all__ = ["add_arguments", "run"]


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", type=Path, default=None,
                   help="ROS parameter file of the scenario (default: config/paper.yaml)")
    p.add_argument("--frames", type=int, default=3, help="frames to fly (default 3)")
    p.add_argument("--seed", type=int, default=None, help="seed (default: config)")
    p.add_argument("--run", type=int, default=0, dest="first_run",
                   help="index of the run (its traffic and battery streams; default 0)")
    p.add_argument("--out", type=Path, required=True,
                   help="write frames.csv, summary.json (and demonstrate.log) here")
    p.add_argument("--bag", type=Path, required=True, help="record the rosbag2/MCAP bag here")
    p.add_argument("--script", type=Path, default=None,
                   help="play key presses from FILE instead of (or beside) a person: lines "
                        "'EVENT: KEY'; a key pressed at event E acts from event E+1. A bag "
                        "folder of a demonstration replays it (same --config and --frames)")
    p.add_argument("--real-time-factor", type=float, default=DEFAULT_REAL_TIME_FACTOR,
                   help="simulated seconds per wall second (default 10: a frame of ~185 s "
                        "takes ~18 s; 0: as fast as possible); + and - change it live")
    p.add_argument("--foxglove", type=int, default=None, nargs="?", const=8765, metavar="PORT",
                   help="also serve the graph to Foxglove on ws://127.0.0.1:PORT (default "
                        "8765): watch it and fly from its panels (docs/viewers.md)")
    p.add_argument("--no-ui", action="store_true",
                   help="no terminal UI (needs --script): a scripted demonstration headless")
    p.add_argument("--telemetry-period", type=int, default=10,
                   help="publish positions and battery every N events (0: off)")
    p.add_argument("--force", action="store_true",
                   help="overwrite frames.csv and summary.json of an earlier demonstration in "
                        "--out (the bag must be new)")


def run(args: argparse.Namespace) -> int:
    scenario = scenario_from_file(args.config or default_config())
    result = run_demonstration(
        scenario, out_dir=args.out, bag=args.bag, frames=args.frames, seed=args.seed,
        first_run=args.first_run, script=args.script, real_time_factor=args.real_time_factor,
        ui=False if args.no_ui else None, telemetry_period=args.telemetry_period,
        force=args.force, foxglove=args.foxglove)
    d = result.decisions
    print(f"{len(result.frames)} finished frame(s), {result.events} events in "
          f"{result.wall_time:.1f} s; decisions: {d.get('human', 0)} yours, "
          f"{d.get('autopilot', 0)} autopilot, {d.get('default', 0)} longest queue (before "
          f"your first choice)")
    if result.refused_commands:
        print(f"{result.refused_commands} command(s) for UEs that do not exist were refused "
              "(see the log)")
    drops = sum(f.dropped for f in result.frames)
    edt = [f.edt for f in result.frames]
    if edt:
        print(f"drops {drops}, mean EDT per frame {sum(edt) / len(edt):.2f}")
    print(f"wrote {args.out / 'frames.csv'}, {args.out / 'summary.json'}; bag {args.bag}")
    print(f"next: unvail dataset {args.bag} --out {args.out / 'human.npz'}")
    if result.quit and not result.completed:
        print("quit: the unfinished frame is not in frames.csv; summary.json says "
              "\"completed\": false")
    return 0


def evaluate_and_report(args: argparse.Namespace) -> int:
    """``unvail evaluate --demonstration DIR --model M --out OUT``."""
    from unvail_model.errors import UnvailError

    from ..report.tables import format_table, pct
    from ..runs.demonstrate import evaluate_demonstration

    out: Path = args.out
    if (out / "demonstration.json").exists() and not args.force:
        raise UnvailError(f"{out} already holds an evaluation (demonstration.json); pass "
                          "--force to overwrite it, or choose another --out")
    data = evaluate_demonstration(args.demonstration, args.model, engine=args.engine,
                                  out_dir=out, progress=not args.quiet)
    means = data["means"]
    print(format_table(("who", "EDT/frame", "drops/frame", "energy/frame", "switches/frame"),
                       [[who, means[who]["edt"], means[who]["dropped"], means[who]["energy"],
                         means[who]["switches"]] for who in ("person", "learner", "expert")],
                       title=f"run {data['run']}, seed {data['seed']}, {data['frames']} "
                             "frame(s): the person, the learner of the person, the expert"))
    pve = data["person_vs_expert"]
    print(f"\nthe person chose the expert's UE at {pct(pve['agreement']['agreement'])} of "
          f"{pve['events']} events; the learner the person's at "
          f"{pct(data['learner_vs_person']['accuracy'])}")
    print(format_table(("state (expert's rules)", "events", "agreement"),
                       [[k, v["events"], pct(v["agreement"])]
                        for k, v in pve["by_region"].items()]))
    if not args.no_report:
        from ..report.demonstration import write_demonstration_report

        print(f"\nwrote {out / 'demonstration.json'}, figures and "
              f"{write_demonstration_report(out)}")
    else:
        print(f"\nwrote {out / 'demonstration.json'}")
    return 0
