"""``unvail bag recover BAG``: rewrite a bag whose writer was killed into a closed bag."""

from __future__ import annotations

import argparse
from pathlib import Path

__all__ = ["add_arguments", "run"]


def add_arguments(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="bag_command", metavar="SUBCOMMAND", required=True)
    r = sub.add_parser(
        "recover", help="rewrite a torn bag (writer killed) into a closed, indexed bag",
        description="Rewrite a rosbag2/MCAP bag whose writer was killed (no footer, or a torn "
                    "last chunk) into a closed, indexed bag with metadata.yaml. Every complete "
                    "chunk is kept, and the whole messages of a torn uncompressed last chunk. "
                    "By default in place: the torn file is kept as <name>.mcap.torn.")
    r.add_argument("bag", type=Path, metavar="BAG", help="the bag folder (or its .mcap file)")
    r.add_argument("--out", type=Path, default=None,
                   help="write the recovered bag to this new folder; BAG stays as it is")
    r.add_argument("--config", type=Path, default=None,
                   help="the scenario parameter file the bag was recorded with, stored in the "
                        "bag's custom_data when the torn bag does not carry it (rosbag2 writes "
                        "it only on closing); `unvail dataset` needs it")
    r.add_argument("--runs", type=int, default=None, help="with --config: its runs override")
    r.add_argument("--frames", type=int, default=None, help="with --config: frames override")
    r.add_argument("--seed", type=int, default=None, help="with --config: seed override")


def run(args: argparse.Namespace) -> int:
    from ..bags.files import bag_custom_data
    from ..bags.recover import recover_bag

    custom = None
    if args.config is not None:
        from unvail_model.config import scenario_from_file

        overrides = {k: v for k, v in (("runs", args.runs), ("frames", args.frames),
                                       ("seed", args.seed)) if v is not None}
        custom = bag_custom_data(scenario_from_file(args.config, **overrides), engine="graph")
    report = recover_bag(args.bag, args.out, custom_data=custom)
    if report.already_closed:
        print(f"{args.bag} is a closed bag ({report.messages} messages); nothing to recover")
        return 0
    print(f"recovered {report.bag}: {report.summary_line()}")
    if report.torn_original is not None:
        print(f"the torn original is kept as {report.torn_original}")
    if not report.custom_data_source:
        print("note: the bag does not carry its scenario (custom_data is written when a bag "
              "closes); give --config to store it, or pass --config to `unvail dataset`")
    return 0
