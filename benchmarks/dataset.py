"""Messages per second of bag -> data set conversion, beside rosbags' own reading speed.

    python benchmarks/dataset.py [--frames 20] [--runs 1] [--repeat 3] [--bag DIR] [--no-reference]

Records a bag with the direct engine (the expert; byte for byte the graph's bag) of ``runs x
frames`` frames of the paper scenario into a temporary folder (or converts ``--bag``), then
converts it ``repeat`` times with ``unvail.data.convert.samples_from_bags``; the best repeat
counts.
"messages" are all the bag's messages (every topic), the unit ``ros2 bag info`` counts; the
converter reads two of them per event. For reference it also times rosbags' raw iteration
(``AnyReader.messages()``, no deserialisation) over the same bag. Target (issue 3): at least
500 000 messages/s. Always exits 0.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

TARGET = 500_000


def record(bag: Path, runs: int, frames: int) -> float:
    from unvail.runs.runner import run_scenario
    from unvail_model import PAPER, ExpertPolicy

    start = time.perf_counter()
    run_scenario(PAPER.replace(runs=runs, frames=frames), engine="direct",
                 policy=ExpertPolicy(), bag=bag)
    return time.perf_counter() - start


def convert(bag: Path, repeat: int) -> tuple[float, float, int, int]:
    """Best ``(wall s, cpu s)`` of ``repeat`` conversions, messages, samples."""
    from unvail.data.convert import samples_from_bags

    best = (float("inf"), 0.0)
    messages = samples = 0
    for _ in range(repeat):
        start, cpu = time.perf_counter(), time.process_time()
        s = samples_from_bags([bag])
        wall = time.perf_counter() - start
        if wall < best[0]:
            best = (wall, time.process_time() - cpu)
        messages = sum(src["message_count"] for src in s.provenance["sources"])
        samples = len(s)
    return best[0], best[1], messages, samples


def rosbags_raw(bag: Path) -> tuple[float, int]:
    from rosbags.highlevel import AnyReader

    start = time.perf_counter()
    n = 0
    with AnyReader([bag]) as reader:
        for _ in reader.messages():
            n += 1
    return time.perf_counter() - start, n


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--runs", type=int, default=1)
    p.add_argument("--frames", type=int, default=20)
    p.add_argument("--repeat", type=int, default=3)
    p.add_argument("--bag", type=Path, default=None, help="convert this bag instead")
    p.add_argument("--no-reference", action="store_true",
                   help="skip the rosbags reference (slow on a large bag)")
    args = p.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        bag = args.bag
        if bag is None:
            bag = Path(tmp) / "bench_bag"
            took = record(bag, args.runs, args.frames)
            size = sum(f.stat().st_size for f in bag.iterdir())
            print(f"recorded {bag.name}: {args.runs} run(s) x {args.frames} frames with the "
                  f"direct engine in {took:.1f} s, {size / 1e6:.1f} MB")
        wall, cpu, messages, samples = convert(bag, args.repeat)
        rate = messages / wall
        print(f"conversion: {messages} messages ({samples} samples) in {wall:.3f} s wall, "
              f"{cpu:.3f} s cpu (best of {args.repeat}): {rate:,.0f} messages/s, "
              f"{samples / wall:,.0f} samples/s; target {TARGET:,} messages/s: "
              f"{'met' if rate >= TARGET else 'NOT met'}")
        if args.no_reference:
            return
        raw_wall, raw_n = rosbags_raw(bag)
        print(f"reference: rosbags AnyReader raw iteration {raw_n} messages in {raw_wall:.3f} "
              f"s: {raw_n / raw_wall:,.0f} messages/s")


if __name__ == "__main__":
    main()
