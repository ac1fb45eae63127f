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
from pathlib import Path
from typing import Any

from unvail_model.errors import UnvailError

from ..tables import format_table, run_ranges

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
    add_dagger_arguments(p)
    p.add_argument("--quiet", action="store_true", help="no progress bars")


def add_dagger_arguments(p: argparse.ArgumentParser, defaults: Any = None) -> None:
    """The DAgger options (``defaults``: a ``DaggerConfig`` for the help texts, or None)."""
    import dataclasses

    from unvail_policy.dagger import DaggerConfig

    d = defaults or dataclasses.replace(DaggerConfig(), iterations=0)
    p.add_argument("--dagger", type=int, default=None, metavar="N",
                   help=f"DAgger rounds after behavioural cloning (default {d.iterations})")
    p.add_argument("--dagger-runs", type=int, default=None, metavar="R",
                   help=f"learner runs per DAgger round, fresh runs from index 100 (default "
                        f"{d.runs})")
    p.add_argument("--dagger-frames", type=int, default=None, metavar="F",
                   help="frames per DAgger run (default: "
                        + (str(d.frames) if d.frames else "the data set's frames per run")
                        + ")")
    p.add_argument("--dagger-epochs", type=int, default=None, metavar="E",
                   help=f"epochs of each DAgger retraining (default {d.epochs})")
    p.add_argument("--dagger-lr", type=float, default=None, metavar="LR",
                   help="learning rate of the warm-started retrainings (default "
                        + (f"{d.learning_rate:g}" if d.learning_rate else "the recipe's")
                        + ")")
    p.add_argument("--dagger-augment", type=int, default=None, metavar="K",
                   help=f"perturbed copies of each visited state, labelled by the expert "
                        f"(default {d.augment}; 0: the visited states only)")
    p.add_argument("--dagger-scratch", action="store_true",
                   help="retrain from scratch with the full recipe each round instead of "
                        "warm-starting")


def dagger_config(args: argparse.Namespace, base: Any = None) -> Any:
    """The ``DaggerConfig`` of the command line over ``base`` (default: no rounds)."""
    import dataclasses

    from unvail_policy.dagger import DaggerConfig

    cfg = base or dataclasses.replace(DaggerConfig(), iterations=0)
    changes = {k: v for k, v in (("iterations", args.dagger), ("runs", args.dagger_runs),
                                 ("frames", args.dagger_frames),
                                 ("epochs", args.dagger_epochs),
                                 ("learning_rate", args.dagger_lr),
                                 ("augment", args.dagger_augment)) if v is not None}
    if args.dagger_scratch:
        changes["warm_start"] = False
    return dataclasses.replace(cfg, **changes)


def frames_per_run(samples: Any) -> int:
    """Frames per run of a data set (the most frames any run has)."""
    import numpy as np

    if not len(samples):
        return 1
    return max(int(np.max(samples.frame[samples.run == r])) + 1 for r in samples.runs)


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


def make_collector(train_paths: list[Path], dagger: Any, *, config: Path | None,
                   out_dir: Path, progress: bool = False, learner_runs: Any = None) -> Any:
    """The DAgger collector for learners trained on ``train_paths``: the scenario of
    ``config`` (checked against the data), fresh learner runs after the data's (below the
    evaluation runs from 1000), bags under ``out_dir``."""
    from unvail_model.config import scenario_from_file
    from unvail_model.samples import concat_samples, load_samples

    from ..pipeline import BagCollector
    from .emulate import default_config

    data = concat_samples([load_samples(p) for p in train_paths])
    scenario = scenario_from_file(config or default_config())
    for what in ("ue_count", "queue_limit", "sector_count"):
        if getattr(scenario, what) != getattr(data, what):
            raise UnvailError(f"--config {config or default_config()} has {what} = "
                              f"{getattr(scenario, what)}, the data set {getattr(data, what)}; "
                              "DAgger must run the scenario the data set was recorded in")
    seeds = data.provenance.get("seeds")
    if seeds is None:
        seeds = sorted({p.get("seed") for p in _parts(data.provenance)} - {None})
    if seeds and seeds != [scenario.seed]:
        raise UnvailError(f"the data set was recorded with seed(s) {seeds}, --config has seed "
                          f"{scenario.seed}; DAgger must run the data set's scenario")
    if learner_runs is None:
        from ..evaluate import DEFAULT_FIRST_RUN
        from ..pipeline import dagger_learner_runs

        learner_runs = dagger_learner_runs(dagger.iterations, dagger.runs,
                                           after=max(data.runs, default=-1) + 1,
                                           before=DEFAULT_FIRST_RUN)
    return BagCollector(scenario, out_dir, runs=dagger.runs,
                        frames=dagger.frames or frames_per_run(data),
                        learner_runs=list(learner_runs), progress=progress,
                        augment=dagger.augment)


def _parts(prov: dict[str, Any]) -> list[dict[str, Any]]:
    parts = prov.get("parts")
    if not parts:
        return [prov]
    return [q for p in parts for q in _parts(p)]


def print_dagger(summary: dict[str, Any]) -> None:
    """The DAgger rounds as a table."""
    rows = []
    for r in summary["rounds"]:
        test = (r.get("metrics") or {}).get("test") or {}
        visited = r.get("states_visited") or r["samples_added"]
        rows.append([r["iteration"], run_ranges(r["runs"]), visited,
                     r["samples_added"] - visited,
                     "" if r["agreement"] is None else f"{100 * r['agreement']:.2f} %",
                     r["total_samples"] or "(not trained)",
                     f"{100 * test['accuracy']:.2f} %" if test else "",
                     f"{r['collect_seconds'] + r['train_seconds']:.1f}"])
    print(format_table(("round", "runs", "states", "copies", "agreement", "trained on",
                        "test acc", "seconds"), rows,
                       title="DAgger: the learner of each round in closed loop on fresh runs "
                             "(agreement = its UE equals the expert's)"))


def run(args: argparse.Namespace) -> int:
    from unvail_policy import train_from_files

    check_out_dir(args.out, args.force)
    dagger = dagger_config(args)
    collect = None
    if dagger.iterations:
        collect = make_collector(args.datasets, dagger, config=args.config,
                                 out_dir=args.out / "dagger")
    result = train_from_files(args.datasets, args.test, features=args.features,
                              out_dir=args.out, epochs=args.epochs, batch_size=args.batch_size,
                              seed=args.seed, progress=not args.quiet,
                              dagger=dagger if dagger.iterations else None, collect=collect,
                              log=None if args.quiet else print)
    if dagger.iterations:
        print_dagger(result.model.provenance["dagger"])
    print_training_table(result.metrics_dict(),
                         title=f"behavioural cloning, features {args.features}, "
                               f"{args.epochs} epochs, {result.seconds:.1f} s "
                               f"({result.steps} steps)")
    if "test" not in result.metrics:
        print("no --test set: the test accuracy needs runs never used in training")
    print(f"wrote checkpoint {args.out} (weights.pt, config.json, history.csv, metrics.json)")
    return 0
