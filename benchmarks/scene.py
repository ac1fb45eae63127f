"""What the live scene (``/scene``, ``/diagnostics``) costs the in-process graph, in one run.

    python benchmarks/scene.py [--frames 3] [--repeat 3] [--telemetry-period 10]

Runs the in-process graph (``unvail.runs.runner.run_scenario``, paper scenario, expert,
no bag) in turn without the scene (the BS's ``_publish_scene`` a no-op), with it as it is (no
subscriber: the BS advances the scene's state but encodes nothing) and with it watched (the BS
encodes and publishes both messages, as for a viewer or a recorder), ``repeat`` rounds. It
prints the best rate of each, the least CPU time per event, and the share of each run spent
inside ``_publish_scene`` (measured in the same run, so the load of the machine matters less).
Then it times one scene message three ways: ``SceneTracker`` (what the BS and the direct
engine's bag writer use), the obvious encoder (``scene_messages``) and
``rclpy.serialization.serialize_message`` of the same message built as Python objects. The
target (issue 9): the scene slows the graph by at most 10 %. Always exits 0; the numbers are
noisy on a shared machine.
"""

from __future__ import annotations

import argparse
import math
import time
from collections.abc import Sequence

from unvail_model import PAPER, ExpertPolicy


def graph_rate(frames: int, period: int, scene: str) -> tuple[float, float, float]:
    """``(events/s, share of the run spent in the BS's _publish_scene, CPU seconds of this
    process per event)`` of one in-process graph run (start-up excluded from the first two,
    included in the CPU time). ``scene``: ``off`` (``_publish_scene`` a no-op), ``unwatched``
    (as it is: nobody subscribes, so the BS only advances the tracker) or ``watched`` (the
    BS encodes and publishes both messages, as when a viewer or a recorder subscribes)."""
    from unvail.runs.runner import run_scenario
    from unvail_bs.bs_node import BsNode

    original = BsNode._publish_scene
    spent = [0.0]

    def timed(self: BsNode, *args: object) -> None:
        if scene == "watched":
            self.scene_pub.get_subscription_count = lambda: 1  # type: ignore[method-assign]
            self.diagnostics_pub.get_subscription_count = lambda: 1  # type: ignore
        start = time.perf_counter()
        original(self, *args)  # type: ignore[arg-type]
        spent[0] += time.perf_counter() - start

    BsNode._publish_scene = timed if scene != "off" else (  # type: ignore[method-assign]
        lambda self, *args: None)
    cpu = time.process_time()
    try:
        result = run_scenario(PAPER, engine="graph", runs=1, frames=frames, policy=ExpertPolicy(),
                              telemetry_period=period, isolated=True)
    finally:
        BsNode._publish_scene = original  # type: ignore[method-assign]
    cpu = time.process_time() - cpu
    seconds = getattr(result, "run_time", 0.0) or result.wall_time
    return result.events / seconds, spent[0] / seconds, cpu / result.events


def message_costs(n: int = 2000) -> dict[str, float]:
    """Microseconds per scene message (``/scene`` + ``/diagnostics``) for each encoder."""
    from geometry_msgs.msg import Point
    from rclpy.serialization import serialize_message
    from visualization_msgs.msg import Marker, MarkerArray

    from unvail_model.scene import dynamic_shapes, static_shapes
    from unvail_ros.scene import SceneTracker, scene_messages

    tracker = SceneTracker(PAPER)
    states = [tracker.state(0, k // 100, 10 * k, 5.0 + 1.8 * k, (k % 200, 80, 170, 200, 3),
                            PAPER.ue_sectors, (0, 0, k, 2 * k, 0), k % 50, k % 36, k % 5, True,
                            45_000.0 - k) for k in range(n)]
    out = {}
    start = time.perf_counter()
    for st in states:
        tracker.messages(st)
    out["SceneTracker.messages"] = (time.perf_counter() - start) / n * 1e6
    start = time.perf_counter()
    for st in states[:200]:
        scene_messages(PAPER, st)
    out["scene_messages (obvious encoder)"] = (time.perf_counter() - start) / 200 * 1e6

    def as_message(st: object) -> MarkerArray:
        msg = MarkerArray()
        for shape in [*dynamic_shapes(PAPER, st), *static_shapes(PAPER)]:  # type: ignore[arg-type]
            m = Marker()
            m.header.frame_id = "cell"
            m.ns, m.id, m.type = shape.ns, shape.id, shape.kind
            m.pose.position.x, m.pose.position.y, m.pose.position.z = shape.position
            m.pose.orientation.z = math.sin(shape.yaw / 2)
            m.pose.orientation.w = math.cos(shape.yaw / 2)
            m.scale.x, m.scale.y, m.scale.z = shape.scale
            m.color.r, m.color.g, m.color.b, m.color.a = shape.color
            m.points = [Point(x=p[0], y=p[1], z=p[2]) for p in shape.points]
            m.text = shape.text
            msg.markers.append(m)
        return msg

    start = time.perf_counter()
    for st in states[:100]:
        serialize_message(as_message(st))
    out["MarkerArray objects + serialize_message (scene only)"] = \
        (time.perf_counter() - start) / 100 * 1e6
    return out


def _join(rates: list[float]) -> str:
    return ", ".join(f"{x:,.0f}" for x in rates)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--frames", type=int, default=3)
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--telemetry-period", type=int, default=10)
    args = parser.parse_args(argv)
    rates: dict[str, list[float]] = {k: [] for k in ("off", "unwatched", "watched")}
    shares: dict[str, list[float]] = {k: [] for k in rates}
    cpus: dict[str, list[float]] = {k: [] for k in rates}
    for _ in range(args.repeat):
        for kind in rates:
            rate, share, cpu = graph_rate(args.frames, args.telemetry_period, kind)
            rates[kind].append(rate)
            shares[kind].append(share)
            cpus[kind].append(cpu)
    print(f"in-process graph, paper scenario, {args.frames} frames, telemetry_period "
          f"{args.telemetry_period}, {args.repeat} rounds (off, unwatched, watched in turn):")
    best = {k: max(v) for k, v in rates.items()}
    for kind, label in (("off", "no scene"), ("unwatched", "scene, no subscriber"),
                        ("watched", "scene, subscribed")):
        line = (f"  {label:21s} best {best[kind]:7,.0f} events/s (all: {_join(rates[kind])}); "
                f"CPU {1e6 * min(cpus[kind]):.1f} us/event (least)")
        if kind != "off":
            share = sorted(shares[kind])[len(shares[kind]) // 2]
            line += (f"; in _publish_scene {100 * share:.1f} % of the run (median) = a "
                     f"slowdown of {100 * share / (1 - share):.1f} %")
        print(line)
    for kind in ("unwatched", "watched"):
        print(f"  {kind}: best against best {100 * (1 - best[kind] / best['off']):.1f} %, CPU "
              f"{100 * (min(cpus[kind]) / min(cpus['off']) - 1):.1f} % (target <= 10 %)")
    print("one /scene + /diagnostics message:")
    for name, us in message_costs().items():
        print(f"  {name}: {us:,.1f} us")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
