"""``unvail evaluate``: the learner against the expert in closed loop, on paired seeds.

    unvail evaluate --model models/full --config config/paper.yaml --runs 1 --frames 50 \\
        --test data/paper/test.npz --out eval/full

Runs the configured scenario and the two new-rates scenarios (``config/new_rates_*.yaml``,
or ``--new-rates FILE...``, or ``--no-new-rates``) with both policies, in the ROS graph by
default, and writes the tables (``metrics.json``, CSVs) and, unless ``--no-report``, the
figures and ``report.md`` into ``--out``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from unvail_model.errors import UnvailError

from ..report.tables import format_table, pct, rel
from ..runs.evaluate import (
    DEFAULT_FIRST_RUN,
    Evaluation,
    evaluate_model,
    load_scenarios,
    scenario_files,
    write_evaluation,
)
from ..runs.runner import ENGINES
from ..runs.scenarios import default_config

__all__ = ["add_arguments", "run", "print_evaluation"]


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--model", type=Path, required=True,
                   help="checkpoint folder written by 'unvail train --out'")
    p.add_argument("--config", type=Path, default=None,
                   help="scenario parameter file (default: config/paper.yaml)")
    p.add_argument("--runs", type=int, default=1,
                   help="runs per scenario and policy (default 1; 0: the config's, 10 for "
                        "the paper, which takes about an hour in the graph)")
    p.add_argument("--frames", type=int, default=50,
                   help="frames per run (default 50, as the paper's figures; 0: the config's)")
    p.add_argument("--seed", type=int, default=None, help="seed (default: the config's)")
    p.add_argument("--first-run", type=int, default=DEFAULT_FIRST_RUN,
                   help=f"index of the first run (default {DEFAULT_FIRST_RUN}: runs that "
                        "'unvail record' does not use for training or testing)")
    p.add_argument("--engine", choices=ENGINES, default="graph",
                   help="graph: the ROS 2 node graph in this process (default); direct: the "
                        "same model objects without ROS (same metrics, much faster)")
    p.add_argument("--test", type=Path, action="append", default=[], metavar="DATASET",
                   help="re-evaluate the test accuracy on this data set (repeatable)")
    rates = p.add_mutually_exclusive_group()
    rates.add_argument("--new-rates", type=Path, nargs="+", default=None, metavar="FILE",
                       help="new-rates scenario files (default: new_rates_1.yaml and "
                            "new_rates_2.yaml next to --config)")
    rates.add_argument("--no-new-rates", action="store_true",
                       help="evaluate the configured scenario only")
    p.add_argument("--demonstration", type=Path, default=None, metavar="DIR",
                   help="the --out folder of 'unvail demonstrate': put the person's frames, "
                        "the --model learner and the expert side by side on its run and seed "
                        "(the scenario options are then the demonstration's)")
    p.add_argument("--out", type=Path, required=True, help="output folder")
    p.add_argument("--force", action="store_true",
                   help="write into --out even if it holds an earlier evaluation")
    p.add_argument("--no-report", action="store_true", help="tables only: no figures/report")
    p.add_argument("--quiet", action="store_true", help="no progress bars")


def print_evaluation(ev: Evaluation) -> None:
    """The accuracy table, then per scenario the expert-vs-learner means."""
    if ev.training:
        print(format_table(("set", "accuracy", "loss", "samples", "source"),
                           [[k, pct(t["accuracy"]), f"{t['loss']:.4f}", t["samples"] or "",
                             t["source"]] for k, t in ev.training.items()],
                           title="accuracy and loss (cross-entropy)"))
        print()
    rows = []
    for s in ev.scenarios:
        c = s.comparison()
        acc = s.accuracy or {}
        rows.append([s.label, f"{c['edt']['expert']:.1f}", f"{c['edt']['learner']:.1f}",
                     rel(c["edt"]["relative_difference"]),
                     f"{c['dropped']['expert']:.1f}", f"{c['dropped']['learner']:.1f}",
                     rel(c["dropped"]["relative_difference"]),
                     f"{c['energy']['expert']:.1f}", f"{c['energy']['learner']:.1f}",
                     f"{c['longest_session_run']['expert']}/"
                     f"{c['longest_session_run']['learner']}",
                     pct(s.learner.agreement_rate), pct(acc.get("accuracy"))])
    print(format_table(
        ("scenario", "EDT exp", "EDT bc", "rel", "drops exp", "drops bc", "rel",
         "energy exp", "energy bc", "session e/bc", "agreement", "accuracy"), rows,
        title="closed loop, mean per frame (expert vs learner, paired seeds)"))


def run(args: argparse.Namespace) -> int:
    if args.demonstration is not None:  # issue 10: the person, their learner, the expert
        from .demonstrate import evaluate_and_report

        return evaluate_and_report(args)
    config = args.config or default_config()
    new_rates: bool | list[Path] = (False if args.no_new_rates else
                                    (args.new_rates if args.new_rates else True))
    files = scenario_files(config, new_rates)
    scenarios = load_scenarios(files, runs=args.runs or None, frames=args.frames or None,
                               seed=args.seed)
    out: Path = args.out
    if (out / "metrics.json").exists() and not args.force:
        raise UnvailError(f"{out} already holds an evaluation (metrics.json); pass --force to "
                          "overwrite it, or choose another --out")
    ev = evaluate_model(args.model, scenarios, engine=args.engine, first_run=args.first_run,
                        test_paths=args.test, out_dir=out, progress=not args.quiet, log=print)
    ev.settings["command"] = "unvail evaluate"
    write_evaluation(ev, out)
    print()
    print_evaluation(ev)
    if not args.no_report:
        from ..report.report import write_report

        report = write_report(out)
        print(f"\nwrote {out / 'metrics.json'}, CSVs, figures and {report}")
    else:
        print(f"\nwrote {out / 'metrics.json'} and CSVs")
    return 0
