"""The DAgger options of ``unvail train``, ``demo`` and ``reproduce``, defined once."""

from __future__ import annotations

import argparse
import dataclasses

from unvail_policy.dagger import DaggerConfig

__all__ = ["add_dagger_arguments", "dagger_config"]


def add_dagger_arguments(p: argparse.ArgumentParser, defaults: DaggerConfig, *,
                         frames_default: str | None = None, scratch: bool = True) -> None:
    """``--dagger N`` (rounds) and the ``--dagger-*`` options; ``defaults`` gives the help
    texts' defaults, ``frames_default`` the text for ``--dagger-frames`` when it is 0 or is
    not ``defaults.frames``; ``scratch`` adds ``--dagger-scratch``."""
    d = defaults
    p.add_argument("--dagger", "--dagger-rounds", dest="dagger", type=int, default=None,
                   metavar="N",
                   help=f"DAgger rounds after behavioural cloning (default {d.rounds}; 0: "
                        "behavioural cloning only)")
    p.add_argument("--dagger-runs", type=int, default=None, metavar="R",
                   help=f"learner runs per DAgger round, fresh runs from index 100 (default "
                        f"{d.runs})")
    p.add_argument("--dagger-frames", type=int, default=None, metavar="F",
                   help="frames per DAgger run (default: "
                        + (frames_default or str(d.frames)) + ")")
    p.add_argument("--dagger-epochs", type=int, default=None, metavar="E",
                   help=f"epochs of each DAgger retraining (default {d.epochs})")
    p.add_argument("--dagger-lr", type=float, default=None, metavar="LR",
                   help="learning rate of the warm-started retrainings (default "
                        + (f"{d.learning_rate:g}" if d.learning_rate else "the recipe's")
                        + ")")
    p.add_argument("--dagger-augment", type=int, default=None, metavar="K",
                   help=f"perturbed copies of each visited state, labelled by the expert "
                        f"(default {d.augment}; 0: the visited states only)")
    if scratch:
        p.add_argument("--dagger-scratch", action="store_true",
                       help="retrain from scratch with the full recipe each round instead of "
                            "warm-starting")


def dagger_config(args: argparse.Namespace, base: DaggerConfig | None = None) -> DaggerConfig:
    """The ``DaggerConfig`` of the command line over ``base`` (default: no rounds)."""
    cfg = base or dataclasses.replace(DaggerConfig(), rounds=0)
    changes = {k: v for k, v in (("rounds", args.dagger), ("runs", args.dagger_runs),
                                 ("frames", args.dagger_frames),
                                 ("epochs", args.dagger_epochs),
                                 ("learning_rate", args.dagger_lr),
                                 ("augment", args.dagger_augment)) if v is not None}
    if getattr(args, "dagger_scratch", False):
        changes["warm_start"] = False
    return dataclasses.replace(cfg, **changes)
