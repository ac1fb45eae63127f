"""``unvail sweep``: every policy across loads and rate assignments, on paired runs, with
95 % intervals (``unvail.sweeps.sweep``).

    unvail sweep --config config/paper.yaml --load 0.1:0.5:0.05,0.625:1.5:0.125 --permutations 4 \\
        --policies expert,max_queue,round_robin,bc:runs/bc,bc:runs/dag --seeds 20 \\
        --frames 50 --out runs/sweep [--backend local|ray|serial] [--address RAY_ADDRESS]

Writes ``results.csv`` (one row per cell x policy x run), ``walls.csv``, ``summary.csv``,
figures and ``report.md`` into ``--out``; a rerun with the same settings skips the cells
already stored there (Ctrl-C keeps every finished cell).
"""

from __future__ import annotations

import argparse
from pathlib import Path

__all__ = ["add_arguments", "run"]

_DEFAULT_POLICIES = "expert,max_queue,round_robin,max_weight,nearest,proportional_fair"


def add_arguments(p: argparse.ArgumentParser) -> None:
    from ..sweeps.backends import BACKENDS
    from ..sweeps.sweep_cells import DEFAULT_FIRST_RUN, DEFAULT_LOADS, ENGINES

    p.add_argument("--config", type=Path, default=None,
                   help="scenario parameter file (default: config/paper.yaml)")
    p.add_argument("--load", default=DEFAULT_LOADS, metavar="LOADS",
                   help="loads that scale every arrival rate: START:STOP:STEP (STOP "
                        "included), a number, or ranges and numbers joined by commas "
                        f"(default {DEFAULT_LOADS})")
    p.add_argument("--permutations", type=int, default=4, metavar="P",
                   help="random reassignments of the configured rates to the UEs, besides "
                        "the configured order (default 4; drawn from the scenario seed)")
    rates = p.add_mutually_exclusive_group()
    rates.add_argument("--new-rates", type=Path, nargs="+", default=None, metavar="FILE",
                       help="rates vectors added to the grid (default: new_rates_1.yaml and "
                            "new_rates_2.yaml next to --config)")
    rates.add_argument("--no-new-rates", action="store_true",
                       help="no new-rates vectors: the configured rates and permutations only")
    p.add_argument("--policies", default=_DEFAULT_POLICIES, metavar="LIST",
                   help="comma-separated policies: expert, max_queue, round_robin, "
                        "max_weight, nearest, proportional_fair, bc:CHECKPOINT_DIR, "
                        "rl:CHECKPOINT_DIR (unvail train-rl), each "
                        "optionally LABEL=...; the expert is added if missing (default "
                        f"{_DEFAULT_POLICIES})")
    p.add_argument("--seeds", type=int, default=20, metavar="N",
                   help="paired runs per cell and policy, each with its own random streams "
                        "(default 20)")
    p.add_argument("--first-run", type=int, default=DEFAULT_FIRST_RUN,
                   help=f"index of the first run (default {DEFAULT_FIRST_RUN}: never used in "
                        "training)")
    p.add_argument("--frames", type=int, default=50, help="frames per run (default 50)")
    p.add_argument("--events-per-frame", type=int, default=None,
                   help="events per frame (default: the config's, 1000)")
    p.add_argument("--seed", type=int, default=None, help="scenario seed (default: config's)")
    p.add_argument("--engine", choices=ENGINES, default="direct",
                   help="direct: the model objects without ROS (default); graph: the ROS 2 "
                        "node graph in each worker process (same results, much slower)")
    p.add_argument("--backend", choices=BACKENDS, default="local",
                   help="local: a process pool over every CPU (default); ray: Ray tasks on a "
                        "local instance or --address; serial: this process only")
    p.add_argument("--workers", type=int, default=None,
                   help="processes of the local pool / CPUs of a local Ray instance "
                        "(default: every CPU)")
    p.add_argument("--address", default=None,
                   help="Ray cluster address (ray://HOST:10001, HOST:6379 or auto); default: "
                        "start a local instance")
    p.add_argument("--out", type=Path, required=True, help="output folder")
    p.add_argument("--force", action="store_true",
                   help="discard stored cells of a sweep with other settings in --out")
    p.add_argument("--no-report", action="store_true", help="tables only: no figures/report")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    from ..runs.scenarios import default_config
    from ..sweeps.backends import make_backend
    from ..sweeps.sweep import build_spec, run_sweep

    spec = build_spec(config=args.config or default_config(), loads=args.load,
                      permutations=args.permutations,
                      new_rates=False if args.no_new_rates else args.new_rates,
                      policies=args.policies, seeds=args.seeds, first_run=args.first_run,
                      frames=args.frames, events_per_frame=args.events_per_frame,
                      seed=args.seed, engine=args.engine)
    backend = make_backend(args.backend, workers=args.workers, address=args.address)
    try:
        result = run_sweep(spec, args.out, backend=backend, progress=not args.quiet,
                           force=args.force, report=not args.no_report, log=print)
    except KeyboardInterrupt:
        kept = len(list((args.out / "cells").glob("*.json")))
        print(f"interrupted: {kept} finished cell(s) kept in {args.out / 'cells'}; rerun the "
              "same command to run the others")
        raise
    print(f"{result.cells_run} cell(s) run in {result.wall_time:.1f} s on {backend.describe()}"
          f", {result.cells_reused} reused; wrote "
          + ", ".join(str(p) for k, p in result.files.items() if not k.startswith("figure_")))
    return 0
