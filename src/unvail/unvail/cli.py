"""The ``unvail`` command line. Each sub-command lives in ``unvail.commands.<name>`` with
``add_arguments(parser)`` and ``run(args) -> int``; this module only dispatches."""

from __future__ import annotations

import argparse
import importlib
import sys

from unvail_model.errors import UnvailError

__all__ = ["main", "COMMANDS"]

#: name -> (module, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "emulate": ("unvail.commands.emulate", "run a scenario in the ROS graph or direct engine"),
    "dataset": ("unvail.commands.dataset", "convert expert bags into a training set"),
    "record": ("unvail.commands.record", "record the paper's expert training and test bags"),
    "train": ("unvail.commands.train", "train a behavioural-cloning policy on a data set"),
    "train-rl": ("unvail.commands.train_rl", "train the PPO baseline on unvail/Relay-v0"),
    "evaluate": ("unvail.commands.evaluate", "closed-loop evaluation of a policy vs the expert"),
    "demo": ("unvail.commands.demo", "the whole pipeline on a small embedded default"),
    "reproduce": ("unvail.commands.reproduce", "the whole pipeline at the paper's full scale"),
    "sweep": ("unvail.commands.sweep", "every policy across loads and rate assignments, with CIs"),
    "train-grid": ("unvail.commands.train_grid", "one learner for every load (DAgger on a grid)"),
    "demonstrate": ("unvail.commands.demonstrate", "fly the UAV yourself; the run becomes a bag"),
    "launch": ("unvail.commands.launch", "run every node in its own process (like ros2 run)"),
    "bag": ("unvail.commands.bag", "bag tools: recover a bag whose writer was killed"),
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="unvail", description="UnVAIL-ROS: UAV relaying emulation and imitation learning")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (module, help_text) in COMMANDS.items():
        try:
            mod = importlib.import_module(module)
        except ModuleNotFoundError as err:
            if err.name != module:
                raise
            continue
        p = sub.add_parser(name, help=help_text, description=help_text)
        mod.add_arguments(p)
        p.set_defaults(_run=mod.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "_run", None):
        parser.print_help()
        return 2
    try:
        return int(args._run(args) or 0)
    except UnvailError as err:
        print(f"unvail {args.command}: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"unvail {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
