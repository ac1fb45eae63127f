"""Events per second of the in-process graph with rclpy's private hooks and with the public
fallbacks of ``unvail_ros.compat`` that act per event (and all of them), in one run,
interleaved. (``take_message`` drains the recorder once at the end of a run and ``overrides``
is read once when a node process starts: no cost per event.)

    python benchmarks/compat.py [--frames 2] [--events-per-frame 1000] [--repeat 3] [--bag]
                                [--micro]

Each configuration runs ``repeat`` times, the rounds interleaved so that a load change on a
shared machine hits every configuration alike; the best repeat counts (events per second of
running time, the graph's start-up excluded; and events per CPU second of this process,
which a loaded machine disturbs less). The outputs of every run are checked equal to
the first's (frames.csv, and the bag with ``--bag``). ``--micro`` adds the cost of one call of
each hook and its fallback (best of 5 x 20 000 calls, no delivery). Always exits 0.
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import tempfile
import time
from pathlib import Path

from unvail.runs.runner import run_scenario
from unvail_model import PAPER, ExpertPolicy
from unvail_ros import compat

CONFIGS: dict[str, tuple[str, ...]] = {
    "hooks": (),
    "fallback raw_publish": ("raw_publish",),
    "fallback raw_clock": ("raw_clock",),
    "all fallbacks": compat.CAPABILITIES,
}


def _digest(folder: Path, bag: bool) -> str:
    h = hashlib.sha1((folder / "frames.csv").read_bytes())
    if bag:
        (mcap,) = (folder / "bag").glob("*.mcap")
        h.update(mcap.read_bytes())
    return h.hexdigest()[:12]


def micro() -> None:
    """Microseconds per call: publishing 16 bytes, and handling one /clock message."""
    import timeit

    import rclpy
    import rosgraph_msgs.msg
    from rclpy.clock import ClockType, ROSClock
    from rclpy.context import Context
    from rclpy.node import Node
    from rclpy.serialization import deserialize_message
    from rclpy.time import Time
    from rclpy.time_source import TimeSource

    from unvail_ros.codec import encode_clock

    ctx = Context()
    rclpy.init(context=ctx)
    node = Node("compat_bench", context=ctx)
    try:
        pub = node.create_publisher(rosgraph_msgs.msg.Clock, "/compat_bench", 10)
        data = encode_clock(123)
        clock = ROSClock()
        raw_cb = compat._clock_callback([clock], Time(nanoseconds=0,
                                                      clock_type=ClockType.ROS_TIME))
        source = TimeSource()
        source.attach_clock(clock)
        raw, publish = pub.handle.publish_raw, pub.publish

        def rclpy_clock() -> None:  # what a deserialising subscription does per message
            source.clock_callback(deserialize_message(data, rosgraph_msgs.msg.Clock))

        cases = {"publish: hook publish_raw": lambda: raw(data),
                 "publish: Publisher.publish": lambda: publish(data),
                 "/clock: hook raw callback": lambda: raw_cb(data),
                 "/clock: TimeSource (deserialise)": rclpy_clock}
        print("per call (no delivery):")
        for name, fn in cases.items():
            us = min(timeit.repeat(fn, number=20_000, repeat=5)) / 20_000 * 1e6
            print(f"  {name:34s} {us:6.2f} us")
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--frames", type=int, default=2)
    p.add_argument("--events-per-frame", type=int, default=1000)
    p.add_argument("--repeat", type=int, default=3)
    p.add_argument("--bag", action="store_true", help="record a bag too")
    p.add_argument("--micro", action="store_true", help="also time single calls")
    args = p.parse_args()
    cfg = PAPER.replace(runs=1, frames=args.frames, events_per_frame=args.events_per_frame)
    best: dict[str, float] = {}
    best_cpu: dict[str, float] = {}
    digests: set[str] = set()
    with tempfile.TemporaryDirectory() as tmp:
        for rep in range(args.repeat):
            for name, fallbacks in CONFIGS.items():
                out = Path(tmp) / f"{rep}-{name.replace(' ', '_')}"
                ctx = compat.forced_fallback(fallbacks) if fallbacks else contextlib.nullcontext()
                cpu = time.process_time()
                with ctx:
                    r = run_scenario(cfg, engine="graph", policy=ExpertPolicy(), out_dir=out,
                                     bag=out / "bag" if args.bag else None, isolated=True)
                cpu = time.process_time() - cpu
                best[name] = max(best.get(name, 0.0), r.events_per_second)
                best_cpu[name] = max(best_cpu.get(name, 0.0), r.events / cpu)
                digests.add(_digest(out, args.bag))
    events = cfg.frames * cfg.events_per_frame
    print(f"in-process graph, paper scenario, {events} events per run, best of "
          f"{args.repeat}{', with bag' if args.bag else ''} (rclpy {compat.rclpy_version()})")
    print("  (wall: events per second of running time; cpu: events per CPU second of the "
          "whole call, start-up included)")
    base, base_cpu = best["hooks"], best_cpu["hooks"]
    for name, rate in best.items():
        cpu_rate = best_cpu[name]
        print(f"  {name:22s} wall {rate:7,.0f} events/s ({rate / base:4.2f} x hooks)   "
              f"cpu {cpu_rate:7,.0f} events/s ({cpu_rate / base_cpu:4.2f} x hooks)")
    print("outputs identical across configurations:", "yes" if len(digests) == 1 else
          f"NO ({len(digests)} different)")
    if args.micro:
        micro()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
