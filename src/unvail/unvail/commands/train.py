"""``unvail train``: behavioural cloning on data sets made by ``unvail dataset`` / ``record``.

    unvail train data/paper/train.npz --test data/paper/test.npz --features full --out models/full

Writes the checkpoint (``weights.pt``, ``config.json``), ``history.json`` / ``history.csv``
and ``metrics.json`` into ``--out`` and prints the accuracy / loss table.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from unvail_model.errors import UnvailError

from ..tables import format_table

__all__ = ["add_arguments", "run", "print_training_table", "check_out_dir"]

FEATURES = ("full", "paper")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("datasets", nargs="+", type=Path, metavar="DATASET",
                   help="training data set(s) (.npz); split 80/20 into train / validation")
    p.add_argument("--test", type=Path, action="append", default=[], metavar="TEST",
                   help="test data set from runs never trained on (repeatable)")
    p.add_argument("--features", choices=FEATURES, default="full",
                   help="full: scaled queue lengths, active UE, sector distances (default); "
                        "paper: the N queue lengths, as the paper")
    p.add_argument("--out", type=Path, required=True, help="checkpoint folder to write")
    p.add_argument("--epochs", type=int, default=40, help="epochs (default 40, the paper's)")
    p.add_argument("--batch-size", type=int, default=32, help="batch size (default 32)")
    p.add_argument("--seed", type=int, default=0, help="seed of split, init and shuffles")
    p.add_argument("--force", action="store_true",
                   help="overwrite a checkpoint already in --out")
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
            rows.append([name, f"{100 * m['accuracy']:.2f} %", f"{m['loss']:.4f}",
                         m.get("samples", "")])
    print(format_table(("set", "accuracy", "loss", "samples"), rows, title=title))


def run(args: argparse.Namespace) -> int:
    from unvail_policy import train_from_files

    check_out_dir(args.out, args.force)
    result = train_from_files(args.datasets, args.test, features=args.features,
                              out_dir=args.out, epochs=args.epochs, batch_size=args.batch_size,
                              seed=args.seed, progress=not args.quiet)
    print_training_table(result.metrics_dict(),
                         title=f"behavioural cloning, features {args.features}, "
                               f"{args.epochs} epochs, {result.seconds:.1f} s "
                               f"({result.steps} steps)")
    if "test" not in result.metrics:
        print("no --test set: the test accuracy needs runs never used in training")
    print(f"wrote checkpoint {args.out} (weights.pt, config.json, history.csv, metrics.json)")
    return 0
