"""What the Foxglove live view costs the in-process graph, three ways side by side, one run.

    python benchmarks/foxglove.py [--frames 4] [--repeat 5]

Each measurement is a child process that runs the paper scenario's graph in one process
(``--frames`` frames, the expert), and reports the events/s of its running time:

- ``none``: no bridge;
- ``idle``: the bridge serving, nobody connected (every topic advertised, none read);
- ``panels``: one client subscribed to the channels the shipped layout's panels show
  (``config/foxglove/unvail.json``: the 3D panel's visible topics, the plotted topics, the
  diagnostics), reading all of it: what a person watching with that layout costs;
- ``watched``: the bridge with one client subscribed to every channel, reading all of it.

The four alternate (the order reversed every other repeat), ``--repeat`` times each; the table
gives each one's median, range, ratio of medians to ``none``, and the median of the per-repeat
ratios to the ``none`` run of the same repeat (``pairs``: slow drift of the machine cancels).
Target (issue 19): ``idle`` costs under 3 %. Always exits 0.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
from pathlib import Path

LAYOUT = Path(__file__).resolve().parents[1] / "config" / "foxglove" / "unvail.json"

CHILD = r"""
import json, socket, sys, threading, time
kind, frames, wanted = sys.argv[1], int(sys.argv[2]), json.loads(sys.argv[3])
import rclpy
from rclpy.context import Context
from rclpy.experimental import EventsExecutor
from rclpy.signals import SignalHandlerOptions
from unvail_model import PAPER, ExpertPolicy
from unvail.runs.runner import graph_nodes
from unvail_ros.node_main import spin_until_done
cfg = PAPER.replace(frames=frames, runs=1)
context = Context()
rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
bs, uav, ues = graph_nodes(context, cfg, ExpertPolicy())
nodes = [bs, uav, *ues]
if kind != "none":
    from unvail.live.foxglove_bridge import FoxgloveBridge
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0)); port = s.getsockname()[1]
    bridge = FoxgloveBridge(port=port, context=context)
    bridge.discover()
    nodes.append(bridge)
    if kind in ("watched", "panels"):
        import websocket
        ws = websocket.create_connection(f"ws://127.0.0.1:{port}", timeout=10,
                                         subprotocols=["foxglove.sdk.v1", "foxglove.websocket.v1"])
        channels = {}
        while len(channels) < len(bridge.channels):
            op, frame = ws.recv_data()
            if op == 1:
                m = json.loads(frame)
                if m.get("op") == "advertise":
                    channels.update({c["topic"]: c["id"] for c in m["channels"]})
        if kind == "panels":
            channels = {t: c for t, c in channels.items() if t in wanted}
        ws.send(json.dumps({"op": "subscribe", "subscriptions": [
            {"id": i, "channelId": c} for i, c in enumerate(channels.values())]}))
        def drain():
            while True:
                try:
                    ws.recv_data()
                except Exception:
                    return
        threading.Thread(target=drain, daemon=True).start()
        deadline = time.monotonic() + 30
        while set(bridge.readers) != set(channels) and time.monotonic() < deadline:
            bridge.apply(); time.sleep(0.01)
executor = EventsExecutor(context=context)
for n in nodes:
    executor.add_node(n)
spin_until_done(executor, bs.done)
print(json.dumps({"started": bs.started_at, "finished": bs.finished_at,
                  "events": cfg.frames * cfg.events_per_frame}))
"""


def panel_topics(layout: Path = LAYOUT) -> list[str]:
    """The topics the layout's panels show: the 3D panel's visible ones, the plotted ones
    (``/topic.field[i]``), the diagnostics panels'."""
    panels = json.loads(layout.read_text())["configById"]
    topics: set[str] = set()
    for pid, cfg in panels.items():
        if pid.startswith("3D"):
            topics |= {t for t, c in cfg["topics"].items() if c.get("visible")}
        elif pid.startswith("Plot"):
            topics |= {p["value"].split(".")[0] for p in cfg["paths"]}
        elif pid.startswith("Diagnostic"):
            topics.add(cfg["topicToRender"])
    return sorted(topics)


def _measure(kind: str, frames: int, domain: int) -> float:
    env = {**os.environ, "ROS_DOMAIN_ID": str(domain), "ROS_AUTOMATIC_DISCOVERY_RANGE": "OFF"}
    done = subprocess.run([sys.executable, "-c", CHILD, kind, str(frames),
                           json.dumps(panel_topics())], env=env,
                          capture_output=True, text=True, timeout=900, check=False)
    lines = [ln for ln in done.stdout.splitlines() if ln.startswith("{")]
    if done.returncode != 0 or not lines:
        raise SystemExit(f"foxglove.py: {kind} failed (exit {done.returncode}):\n"
                         f"{done.stderr[-2000:]}")
    r = json.loads(lines[-1])
    return float(r["events"]) / (float(r["finished"]) - float(r["started"]))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--frames", type=int, default=4)
    p.add_argument("--repeat", type=int, default=5)
    a = p.parse_args(argv)
    if a.frames < 1 or a.repeat < 1:
        p.error("--frames and --repeat must be >= 1")
    from unvail.system.dds import free_domain_id

    kinds = ("none", "idle", "panels", "watched")
    print("panels: " + ", ".join(panel_topics()))
    got: dict[str, list[float]] = {k: [] for k in kinds}
    for i in range(a.repeat):
        order = kinds if i % 2 == 0 else tuple(reversed(kinds))
        for kind in order:
            eps = _measure(kind, a.frames, free_domain_id())
            got[kind].append(eps)
            print(f"repeat {i + 1}/{a.repeat} {kind:8s} {eps:8.0f} events/s", flush=True)
    base = statistics.median(got["none"])
    print(f"\nin-process graph, paper scenario, {a.frames} frames, {a.repeat} runs each, "
          "interleaved")
    print(f"{'bridge':10s} {'median':>8s} {'(min-max)':>15s} {'/ none':>7s} {'pairs':>7s}")
    for kind in kinds:
        m = statistics.median(got[kind])
        rng = f"{min(got[kind]):.0f}-{max(got[kind]):.0f}"
        # the median of each repeat's ratio to the `none` run beside it (drift cancels)
        pairs = statistics.median(x / n for x, n in zip(got[kind], got["none"], strict=True))
        print(f"{kind:10s} {m:8.0f} {rng:>15s} {m / base:7.3f} {pairs:7.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
