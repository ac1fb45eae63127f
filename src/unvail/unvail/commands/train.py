"""``unvail train``: behavioural cloning on data sets made by ``unvail dataset`` / ``record``.

    unvail train data/paper/train.npz --test data/paper/test.npz --features full --out models/full

Writes the checkpoint (``weights.pt``, ``config.json``), ``history.json`` / ``history.csv``
and ``metrics.json`` into ``--out`` and prints the accuracy / loss table.

``--dagger N`` adds N DAgger rounds after the behavioural cloning (``unvail_policy.dagger``):
each round runs the current learner in closed loop on ``--dagger-runs`` fresh runs (run
indices from 100, after the data set's, below the evaluation runs from 1000; never the test
runs), records them as bags with the direct engine, converts them with the expert's labels
(``unvail dataset --label expert``), adds them to everything so far and retrains
(``--dagger-epochs`` epochs, warm-started). The scenario comes from ``--config`` (default
config/paper.yaml) and must be the data set's. The rounds' data sets are kept in
``--out``/dagger/; ``dagger.json`` says what each round did.

    unvail train data/paper/train.npz --test data/paper/test.npz --out models/full --dagger 3

DAgger is an option of ``train`` rather than its own command because it *is* training: its
output is a checkpoint like any other, and the pipeline calls the same function.
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path
from typing import Any

from unvail_model.errors import UnvailError
from unvail_policy.dagger import DaggerConfig, round_of

from ..report.tables import format_table, pct, run_ranges
from ..runs.scenarios import default_config
from .dagger_options import add_dagger_arguments, dagger_config

__all__ = ["add_arguments", "run", "print_training_table", "check_out_dir"]

FEATURES = ("full", "paper")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("datasets", nargs="+", type=Path, metavar="DATASET",
                   help="training data set(s) (.npz); split 80/20 into train / validation")
    p.add_argument("--test", type=Path, action="append", default=[], metavar="TEST",
                   help="test data set from runs never trained on (repeatable)")
    p.add_argument("--features", choices=FEATURES, default="full",
                   help="full: the queue lengths as a thermometer code and the active UE "
                        "one-hot (default); paper: the N queue lengths, as the paper")
    p.add_argument("--out", type=Path, required=True, help="checkpoint folder to write")
    p.add_argument("--epochs", type=int, default=40, help="epochs (default 40, the paper's)")
    p.add_argument("--batch-size", type=int, default=32, help="batch size (default 32)")
    p.add_argument("--seed", type=int, default=0, help="seed of split, init and shuffles")
    p.add_argument("--force", action="store_true",
                   help="overwrite a checkpoint already in --out")
    p.add_argument("--config", type=Path, default=None,
                   help="scenario parameter file for --dagger (default: config/paper.yaml)")
    add_dagger_arguments(p, dataclasses.replace(DaggerConfig(), rounds=0),
                         frames_default="the data set's frames per run")
    p.add_argument("--quiet", action="store_true", help="no progress bars")


def check_out_dir(out: Path, force: bool) -> None:
    """Refuse to overwrite a checkpoint in ``out`` unless ``force``."""
    if (out / "config.json").exists() and not force:
        raise UnvailError(f"{out} already holds a checkpoint (config.json); pass --force to "
                          "overwrite it, or choose another --out")
    if out.exists() and not out.is_dir():
        raise UnvailError(f"--out {out} is a file; give a folder")


def print_training_table(metrics: dict[str, Any], title: str) -> None:
    """Print accuracy / loss / samples of the train, validation and test sets."""
    rows = []
    for name in ("train", "validation", "test"):
        m = metrics.get(name)
        if m:
            rows.append([name, pct(m["accuracy"]), f"{m['loss']:.4f}",
                         m.get("samples", "")])
    print(format_table(("set", "accuracy", "loss", "samples"), rows, title=title))


def print_dagger(summary: dict[str, Any]) -> None:
    """The DAgger rounds as a table."""
    rows = []
    for r in summary["rounds"]:
        test = (r.get("metrics") or {}).get("test") or {}
        visited = r.get("states_visited") or r["samples_added"]
        rows.append([round_of(r), run_ranges(r["runs"]), visited,
                     r["samples_added"] - visited, pct(r["agreement"]),
                     r["total_samples"] or "(not trained)", pct(test.get("accuracy")),
                     f"{r['collect_seconds'] + r['train_seconds']:.1f}"])
    print(format_table(("round", "runs", "states", "copies", "agreement", "trained on",
                        "test acc", "seconds"), rows,
                       title="DAgger: the learner of each round in closed loop on fresh runs "
                             "(agreement = its UE equals the expert's)"))


def run(args: argparse.Namespace) -> int:
    check_out_dir(args.out, args.force)
    dagger = dagger_config(args)
    common: dict[str, Any] = {
        "features": args.features, "out_dir": args.out, "epochs": args.epochs,
        "batch_size": args.batch_size, "seed": args.seed, "progress": not args.quiet}
    if dagger.rounds:
        from unvail_model.config import scenario_from_file
        from unvail_policy.dagger import dagger_from_files

        from ..runs.collector import BagCollector
        from ..runs.evaluate import DEFAULT_FIRST_RUN

        config = args.config or default_config()
        progress = not args.quiet
        result = dagger_from_files(
            args.datasets, args.test, **common, config=dagger,
            scenario=scenario_from_file(config), before=DEFAULT_FIRST_RUN,
            where=f"--config {config}", log=None if args.quiet else print,
            make_collector=lambda plan: BagCollector.from_plan(plan, args.out / "dagger",
                                                               progress=progress))
        print_dagger(result.model.provenance["dagger"])
    else:
        from unvail_policy.train import train_from_files

        result = train_from_files(args.datasets, args.test, **common)
    print_training_table(result.metrics_dict(),
                         title=f"behavioural cloning, features {args.features}, "
                               f"{args.epochs} epochs, {result.seconds:.1f} s "
                               f"({result.steps} steps)")
    if "test" not in result.metrics:
        print("no --test set: the test accuracy needs runs never trained on")
    print(f"wrote checkpoint {args.out} (weights.pt, config.json, history.csv, metrics.json)")
    return 0
