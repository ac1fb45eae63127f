"""``unvail dataset``: convert expert bags into a behavioural-cloning data set (``.npz``)."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from unvail_model.config import scenario_from_file

from ..data.convert import convert_bags
from ..data.labels import LABELS

__all__ = ["add_arguments", "run"]


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("bags", nargs="+", type=Path, metavar="BAG",
                   help="rosbag2 folders (MCAP storage) or .mcap files, converted in this order")
    p.add_argument("--out", type=Path, required=True,
                   help="the data set to write (.npz; written atomically)")
    p.add_argument("--force", action="store_true", help="overwrite --out if it exists")
    p.add_argument("--config", type=Path, default=None,
                   help="scenario parameter file, for bags that do not record their scenario")
    p.add_argument("--label", choices=LABELS, default="recorded",
                   help="recorded: the decisions in the bags are the labels (default); expert: "
                        "label every recorded state with the expert's decision (DAgger: bags "
                        "of a learner's runs); the data set's provenance records which")
    p.add_argument("--quiet", action="store_true", help="no progress bar and no summary")


def run(args: argparse.Namespace) -> int:
    scenario = scenario_from_file(args.config) if args.config else None
    start = time.perf_counter()
    samples = convert_bags(args.bags, args.out, force=args.force, scenario=scenario,
                           progress=not args.quiet, label=args.label)
    wall = time.perf_counter() - start
    if not args.quiet:
        sources = samples.provenance["sources"]
        messages = sum(s["message_count"] for s in sources)
        print(f"wrote {args.out}: {len(samples)} samples of {samples.ue_count} UEs from "
              f"{len(sources)} bag(s), runs {list(samples.runs)}; {messages} messages in "
              f"{wall:.2f} s ({messages / wall if wall > 0 else 0:,.0f} messages/s)")
        for s in sources:
            lost = s["x2_without_relay"] + s["relay_without_x2"]
            if lost:
                print(f"note: {s['path']}: {lost} record(s) without their pair were skipped "
                      "(an interrupted run?)")
        dem = samples.provenance.get("demonstrator")
        if dem:  # a human demonstration (unvail demonstrate): who decided the events
            print("demonstrator: " + ", ".join(f"{v} {k}" for k, v in dem["counts"].items())
                  + " events (provenance 'demonstrator')")
        lab = samples.provenance.get("label", {})
        if lab.get("source") == "expert":
            print(f"labels: the expert's decisions; {lab['relabelled']} of {lab['samples']} "
                  f"recorded decisions differed (agreement {100 * lab['recorded_agreement']:.2f}"
                  " %)")
    return 0
