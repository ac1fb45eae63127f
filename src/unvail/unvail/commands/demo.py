"""``unvail demo``: the whole pipeline on a small embedded default (``make demo``).

Expert runs recorded as bags (direct engine: the graph's bags, byte for byte; ``--engine
graph`` records through the ROS graph) -> data set -> training (``full`` features, the
paper's recipe: 40 epochs, batch 32) -> DAgger (4 rounds: the learner on 25 fresh runs'
first frame, recorded as bags with the direct engine, labelled by the expert, retrained;
docs/dagger.md) -> closed-loop evaluation in the ROS graph (the expert's runs beside the
training, on the other core) -> figures and report. Sizes:
``unvail.pipeline.pipeline.DEMO`` (10 training runs and 1 test run of 10 frames, closed
loop over 2 runs of 10 frames per scenario). Independent steps run at once on ``--workers``
processes (default: every CPU); the numbers do not depend on it.

Without ``--out`` it writes into a fresh ``runs/demo/<YYYYmmdd-HHMMSS>/`` (``runs/demo/latest``
points at it), so it never overwrites anything; with ``--out`` the folder must be empty unless
``--force``.
"""

from __future__ import annotations

import argparse
import dataclasses
import shlex
import sys
from pathlib import Path
from typing import Any

from unvail_policy.dagger import DaggerConfig

from ..pipeline.pipeline import (
    DEMO,
    INTERVAL_METRICS,
    PipelineConfig,
    paired_intervals,
    prepare_out_dir,
    relative_to_cwd,
    run_pipeline,
)
from ..report.tables import format_table, pct, rel
from ..runs.runner import ENGINES
from ..runs.scenarios import default_config
from ..sweeps.sweep_cells import parse_loads
from .dagger_options import add_dagger_arguments

__all__ = ["add_arguments", "run", "add_pipeline_arguments", "run_with", "print_headline"]


def add_pipeline_arguments(p: argparse.ArgumentParser, base: PipelineConfig) -> None:
    """Options shared by ``demo`` and ``reproduce`` (defaults from ``base``)."""
    p.add_argument("--config", type=Path, default=None,
                   help="scenario parameter file (default: config/paper.yaml)")
    p.add_argument("--out", type=Path, default=None,
                   help=f"output folder (default: a fresh runs/{base.name}/<timestamp>/)")
    p.add_argument("--force", action="store_true",
                   help="replace an earlier pipeline run's outputs in --out")
    p.add_argument("--engine", choices=ENGINES, default=None,
                   help=f"engine that records the expert (default {base.record_engine}; "
                        "direct writes the same bags, much faster)")
    p.add_argument("--eval-engine", choices=ENGINES, default=None,
                   help=f"engine of the closed-loop evaluation (default {base.eval_engine})")
    p.add_argument("--train-runs", type=int, default=None,
                   help=f"expert training runs (default {base.train_runs})")
    p.add_argument("--test-runs", type=int, default=None,
                   help=f"expert test runs, after the training runs (default {base.test_runs})")
    p.add_argument("--frames", type=int, default=None,
                   help=f"frames per recorded run (default {base.frames})")
    p.add_argument("--epochs", type=int, default=None,
                   help=f"training epochs (default {base.epochs})")
    p.add_argument("--features", choices=("full", "paper"), nargs="+", default=None,
                   help=f"feature sets to train (default {' '.join(base.features)})")
    p.add_argument("--eval-runs", type=int, default=None,
                   help=f"closed-loop runs per scenario and policy (default {base.eval_runs})")
    p.add_argument("--eval-frames", type=int, default=None,
                   help=f"frames per closed-loop run (default {base.eval_frames})")
    p.add_argument("--seed", type=int, default=None, help="training seed (default 0)")
    p.add_argument("--no-new-rates", action="store_true",
                   help="evaluate the configured scenario only")
    add_dagger_arguments(p, DaggerConfig(
        rounds=base.dagger_rounds, runs=base.dagger_runs, frames=base.dagger_frames,
        epochs=base.dagger_epochs, learning_rate=base.dagger_lr, augment=base.dagger_augment),
        frames_default=None if base.dagger_frames else "--frames", scratch=False)
    p.add_argument("--dagger-features", choices=("full", "paper"), nargs="+", default=None,
                   help=f"learners DAgger improves (default {' '.join(base.dagger_features)})")
    p.add_argument("--graph-runs", type=int, default=None,
                   help="with --eval-engine direct: also run the headline closed loop (the "
                        "configured scenario, expert and first learner) in the ROS graph on "
                        f"its first N runs, checked equal (default {base.graph_runs})")
    p.add_argument("--accuracy-runs", type=int, default=None,
                   help="offline accuracy (the learner on the expert's states) on the first N "
                        f"closed-loop runs (default {base.accuracy_runs or 'all'}; 0: all)")
    p.add_argument("--eval-chunk-runs", type=int, default=None,
                   help="closed-loop runs per step (the results do not depend on it; default "
                        f"{base.eval_chunk_runs})")
    if base.grid is not None:
        g = base.grid
        p.add_argument("--no-grid", action="store_true",
                       help="skip the learner for every load and the sweep across loads")
        p.add_argument("--grid-runs", type=int, default=None,
                       help=f"expert runs of the learner for every load (default {g.runs})")
        p.add_argument("--grid-dagger", type=int, default=None, metavar="N",
                       help=f"its DAgger rounds (default {g.dagger_rounds})")
        p.add_argument("--sweep-load", default=None, metavar="LOADS",
                       help="loads of the sweep, START:STOP:STEP or a,b,c (default "
                            + ",".join(f"{x:g}" for x in g.sweep_loads) + ")")
        p.add_argument("--sweep-permutations", type=int, default=None, metavar="P",
                       help="random reassignments of the rates added to the sweep's vectors "
                            f"(default {g.sweep_permutations})")
        p.add_argument("--sweep-seeds", type=int, default=None,
                       help=f"paired runs per sweep cell (default {g.sweep_seeds})")
        p.add_argument("--sweep-frames", type=int, default=None,
                       help=f"frames per sweep run (default {g.sweep_frames})")
    p.add_argument("--workers", type=int, default=0,
                   help="worker processes that run independent steps at once (recording, "
                        "the two trainings, closed loops); 1: one step after another in this "
                        "process; the numbers are the same (default 0: every CPU)")
    p.add_argument("--quiet", action="store_true", help="no progress bars or step lines")


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_pipeline_arguments(p, DEMO)


def print_headline(result: Any) -> None:
    """The headline numbers: accuracies, then expert vs learner per scenario, then times."""
    for features, ev in result.evaluations.items():
        dagger = (result.training.get(features) or {}).get("dagger")
        if dagger:
            from .train import print_dagger

            print()
            print_dagger(dagger)
        print()
        print(format_table(("set", "accuracy", "loss", "samples"),
                           [[k, pct(t["accuracy"]), f"{t['loss']:.4f}", t["samples"] or ""]
                            for k, t in ev.training.items()],
                           title=f"learner '{features}': accuracy (paper: test 97.52 %, "
                                 "validation 98.47 %, training 98.71 %)"))
        rows = []
        for s in ev.scenarios:
            c = s.comparison()
            rows.append([s.label, f"{c['edt']['expert']:.1f}", f"{c['edt']['learner']:.1f}",
                         rel(c["edt"]["relative_difference"]),
                         f"{c['dropped']['expert']:.1f}", f"{c['dropped']['learner']:.1f}",
                         rel(c["dropped"]["relative_difference"]),
                         f"{c['energy']['expert']:.1f}", f"{c['energy']['learner']:.1f}",
                         f"{c['longest_session_run']['expert']}/"
                         f"{c['longest_session_run']['learner']}",
                         pct(s.learner.agreement_rate),
                         pct((s.accuracy or {}).get("accuracy"))])
        print()
        print(format_table(
            ("scenario", "EDT exp", "EDT bc", "rel", "drops exp", "drops bc", "rel",
             "energy exp", "energy bc", "session e/bc", "agreement", "accuracy"), rows,
            title=f"learner '{features}' vs expert, closed loop, mean per frame (paper: "
                  "longest session 160/158; accuracy on changed rates 79.44 %)"))
        rows = []
        for s in ev.scenarios:
            iv = paired_intervals(s)
            rows.append([s.label, iv["runs"], *[
                f"{rel(iv[m]['relative'])} [{rel(iv[m]['relative_low'])}, "
                f"{rel(iv[m]['relative_high'])}]" for m in INTERVAL_METRICS]])
        print()
        print(format_table(("scenario", "runs", *INTERVAL_METRICS), rows,
                           title=f"learner '{features}' minus expert per frame, relative, with "
                                 "95 % t-intervals over paired runs"))
    g = getattr(result, "graph_check", None) or {}
    if g:
        print()
        print(format_table(
            ("policy", "scenario", "runs", "events", "events/s", "frames identical"),
            [[who, c["scenario"], f"{c['runs'][0]}..{c['runs'][-1]}", c["events"],
              f"{c['events_per_second']:.0f}", "yes" if c["identical"] else "NO"]
             for who, c in g.items()],
            title="the headline closed loop in the ROS graph against the direct engine"))
    grid = getattr(result, "grid", None)
    if grid:
        rows = []
        for pol, s in grid["learners"].items():
            w = s["lowest"]
            rows.append([pol, f"{pct(w['agreement'])} ({w['rates']} x {w['load']:g})" if w else "",
                         f"{s['agreement_99_point']} / {s['agreement_99_ci']}",
                         f"{s['dropped_2pct_point']} / {s['dropped_2pct_ci']}",
                         f"{s['edt_median_2pct_point']} / {s['edt_median_2pct_ci']}"])
        print()
        print(format_table(
            ("learner", "lowest agreement (cell)", "agreement >= 99 %", "drops +-2 %",
             "median EDT +-2 %"), rows,
            title=f"every learner against the expert across {grid['cells']} cells (rates x "
                  f"load), {grid['runs']} paired runs x {grid['frames']} frames; cells meeting "
                  "each target by the mean / by the whole 95 % CI (the paper: one number, "
                  "79.44 % on changed rates)"))
    cpu = getattr(result, "cpu", {}) or {}
    proc = getattr(result, "cpu_seconds", {}) or {}
    print()
    print(format_table(("phase", "wall seconds", "step seconds", "CPU seconds"),
                       [[k, f"{v:.1f}", f"{cpu[k]:.1f}" if k in cpu else "",
                         f"{proc[k]:.1f}" if k in proc else ""]
                        for k, v in result.timings.items()],
                       title=f"wall time ({getattr(result, 'workers', 1)} worker(s); phases "
                             "overlap)"))
    idle = getattr(result, "idle_estimate", {}) or {}
    if idle:
        print("the steps' CPU seconds scheduled on idle CPUs: "
              + ", ".join(f"{v:.0f} s on {w} worker(s)" for w, v in idle.items()))


def pipeline_config(args: argparse.Namespace, base: PipelineConfig) -> PipelineConfig:
    """``base`` with the options given on the command line (``add_pipeline_arguments``)."""
    cfg = base.replace(record_engine=args.engine, eval_engine=args.eval_engine,
                       train_runs=args.train_runs, test_runs=args.test_runs,
                       frames=args.frames, epochs=args.epochs,
                       features=tuple(args.features) if args.features else None,
                       eval_runs=args.eval_runs, eval_frames=args.eval_frames, seed=args.seed,
                       new_rates=False if args.no_new_rates else None,
                       dagger_rounds=args.dagger, dagger_runs=args.dagger_runs,
                       dagger_lr=args.dagger_lr,
                       dagger_frames=args.dagger_frames, dagger_epochs=args.dagger_epochs,
                       dagger_augment=args.dagger_augment,
                       dagger_features=(tuple(args.dagger_features) if args.dagger_features
                                        else None),
                       graph_runs=args.graph_runs, eval_chunk_runs=args.eval_chunk_runs,
                       accuracy_runs=args.accuracy_runs)
    if base.grid is not None:
        grid = None if args.no_grid else base.grid.replace(
            runs=args.grid_runs, dagger_rounds=args.grid_dagger,
            sweep_loads=parse_loads(args.sweep_load) if args.sweep_load else None,
            sweep_permutations=args.sweep_permutations, sweep_seeds=args.sweep_seeds,
            sweep_frames=args.sweep_frames)
        cfg = dataclasses.replace(cfg, grid=grid)
    return cfg


def run_with(args: argparse.Namespace, base: PipelineConfig) -> int:
    cfg = pipeline_config(args, base)
    config = args.config or default_config()
    out = prepare_out_dir(args.out, default_root=Path("runs") / base.name, force=args.force)
    print(f"unvail {base.name}: {cfg.describe()}")
    print(f"writing into {relative_to_cwd(out)}/")
    command = " ".join(["unvail", *[shlex.quote(a) for a in sys.argv[1:]]]) if Path(
        sys.argv[0]).name == "unvail" else f"unvail {base.name}"
    quiet = (lambda _msg: None) if args.quiet else print
    result = run_pipeline(cfg, out, config_file=config, progress=not args.quiet, log=quiet,
                          command=command, workers=args.workers or None)
    print_headline(result)
    print(f"\nreport: {relative_to_cwd(result.report) if result.report else '-'} "
          f"(figures and CSVs in {relative_to_cwd(out)}/eval_*/, "
          f"everything in {relative_to_cwd(out / 'pipeline.json')})")
    return 0


def run(args: argparse.Namespace) -> int:
    return run_with(args, DEMO)
