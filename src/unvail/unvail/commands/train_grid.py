"""``unvail train-grid``: one learner for every load (``unvail.pipeline.generalist``).

    unvail train-grid --config config/paper.yaml --load 0.1:1.5 --runs 50 --frames 2 \\
        --out runs/generalist

Expert demonstrations and DAgger rounds drawn across loads and rate permutations (of the
configured rates and the new-rates vectors), in the direct engine; writes a checkpoint like
``unvail train --dagger`` does (plus ``generalist.json``), for ``unvail sweep`` and
``unvail evaluate``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from unvail_model.errors import UnvailError

from ..pipeline.config import LOAD_DRAWS
from ..pipeline.grid_steps import GridPlan

__all__ = ["add_arguments", "run"]


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", type=Path, default=None,
                   help="scenario parameter file (default: config/paper.yaml)")
    g = GridPlan()   # the defaults unvail reproduce trains its learner for every load with
    low, high = (f"{x:g}" for x in g.load)
    p.add_argument("--load", default=f"{low}:{high}", metavar="LOW:HIGH",
                   help=f"range of the load drawn per run (default {low}:{high}: the sweep's "
                        "default grid)")
    p.add_argument("--load-draw", choices=LOAD_DRAWS, default=g.load_draw,
                   help="how a run's load is drawn in the range: uniformly, or uniformly in "
                        f"its logarithm, which gives light load more runs (default "
                        f"{g.load_draw})")
    p.add_argument("--permutations", type=int, default=0, metavar="P",
                   help="fixed permutations of the configured rates added to the vectors "
                        "drawn from (default 0: every run permutes its vector anyway)")
    p.add_argument("--no-new-rates", action="store_true",
                   help="draw from the configured rates only, not the new-rates vectors")
    g = GridPlan()   # the defaults unvail reproduce trains its learner for every load with
    p.add_argument("--runs", type=int, default=g.runs, help=f"expert runs (default {g.runs})")
    p.add_argument("--frames", type=int, default=g.frames,
                   help=f"frames per expert run (default {g.frames})")
    p.add_argument("--test-runs", type=int, default=2, help="test runs (default 2)")
    p.add_argument("--epochs", type=int, default=40, help="behavioural-cloning epochs")
    p.add_argument("--seed", type=int, default=0, help="training seed")
    p.add_argument("--dagger", type=int, default=g.dagger_rounds, metavar="N",
                   help=f"DAgger rounds ({g.dagger_rounds})")
    p.add_argument("--dagger-runs", type=int, default=g.dagger_runs,
                   help=f"learner runs per round ({g.dagger_runs})")
    p.add_argument("--dagger-frames", type=int, default=g.dagger_frames,
                   help=f"frames per learner run ({g.dagger_frames})")
    p.add_argument("--dagger-epochs", type=int, default=g.dagger_epochs,
                   help=f"epochs per retraining ({g.dagger_epochs})")
    p.add_argument("--dagger-augment", type=int, default=1,
                   help="perturbed, expert-labelled copies per visited state (1)")
    p.add_argument("--out", type=Path, required=True, help="checkpoint folder to write")
    p.add_argument("--force", action="store_true", help="overwrite a checkpoint in --out")


def run(args: argparse.Namespace) -> int:
    from unvail_model.config import scenario_from_file

    from ..pipeline.generalist import ScenarioDistribution, train_generalist
    from ..runs.scenarios import default_config
    from ..sweeps.sweep_cells import new_rates_vectors, rate_vectors

    if (args.out / "config.json").exists() and not args.force:
        raise UnvailError(f"{args.out} already holds a checkpoint (config.json); pass --force "
                          "to overwrite it, or choose another --out")
    try:
        low, high = (float(x) for x in args.load.split(":"))
    except ValueError as err:
        raise UnvailError(f"--load {args.load!r}: give LOW:HIGH, as 0.1:1.5") from err
    config = args.config or default_config()
    base = scenario_from_file(config)
    extra = [] if args.no_new_rates else new_rates_vectors(Path(config))
    dist = ScenarioDistribution(base, tuple(rate_vectors(base, args.permutations, extra=extra)),
                                low, high, args.load_draw)
    info = train_generalist(dist, args.out, train_runs=args.runs, frames=args.frames,
                            test_runs=args.test_runs, epochs=args.epochs, seed=args.seed,
                            dagger_rounds=args.dagger, dagger_runs=args.dagger_runs,
                            dagger_frames=args.dagger_frames, dagger_epochs=args.dagger_epochs,
                            dagger_augment=args.dagger_augment, log=print)
    agreement = info.get("final_agreement")
    print(f"wrote checkpoint {args.out} ({info['demonstrations']} demonstrations, "
          f"{info['seconds']:.0f} s; final closed-loop agreement on fresh runs "
          + ("n/a" if agreement is None else f"{100 * agreement:.2f} %") + ")")
    return 0
