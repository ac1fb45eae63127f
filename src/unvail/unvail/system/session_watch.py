"""What ``unvail launch --nodes`` runs on a host without the BS: a hidden node that says when
the nodes expected on other hosts appear on the domain, and ends when the BS ends the session
(``/bs/session_end``, ``unvail_ros.topics.SESSION_END``).

    python -m unvail.system.session_watch --expect bs,ue_0,ue_1

It prints one line per event, for the launcher to pass on:

- ``seen <node>`` when an expected node first appears (``gone <node>`` / ``seen`` again if it
  leaves and comes back: a restarted node);
- ``session ended <code>`` when the BS's end arrives (the BS's exit code), then it exits 0.

SIGINT or SIGTERM ends it with 130. It runs with the nodes' environment (``ROS_DOMAIN_ID``,
discovery range, transports), so it sees what they see.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys

__all__ = ["main", "SEEN", "GONE", "ENDED"]

SEEN, GONE, ENDED = "seen", "gone", "session ended"
_GRAPH_PERIOD_S = 0.5


def _say(line: str) -> None:
    print(line, flush=True)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m unvail.system.session_watch",
                                 description=__doc__.split("\n\n")[0])
    ap.add_argument("--expect", default="", help="comma-separated node names expected elsewhere")
    args = ap.parse_args(argv)
    expected = [n for n in args.expect.split(",") if n]

    import rclpy
    from rclpy.experimental import EventsExecutor
    from rclpy.signals import SignalHandlerOptions
    from rclpy.task import Future
    from std_msgs.msg import Int32

    from unvail_ros import topics
    from unvail_ros.qos import SESSION_END_QOS

    stop: list[int] = []
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda signum, frame: stop.append(signum))
    rclpy.init(args=[], signal_handler_options=SignalHandlerOptions.NO)
    # a hidden node (leading underscore): `ros2 node list` does not show it
    node = rclpy.create_node(f"_unvail_launch_{os.getpid()}")
    ended: Future = Future()
    present: set[str] = set()

    def on_end(msg: Int32) -> None:
        if not ended.done():
            ended.set_result(int(msg.data))

    def look() -> None:
        names = {name for name, _ns in node.get_node_names_and_namespaces()}
        for name in expected:
            if name in names and name not in present:
                present.add(name)
                _say(f"{SEEN} {name}")
            elif name not in names and name in present:
                present.discard(name)
                _say(f"{GONE} {name}")

    node.create_subscription(Int32, topics.SESSION_END, on_end, SESSION_END_QOS)
    node.create_timer(_GRAPH_PERIOD_S, look)
    executor = EventsExecutor()
    executor.add_node(node)
    code = 130
    try:
        while not stop and not ended.done():
            executor.spin_until_future_complete(ended, timeout_sec=0.25)
        if ended.done():
            look()
            if "bs" in expected and "bs" not in present:
                # the end came from the BS, so it was on the domain (its node name may reach
                # the graph after its first messages)
                _say(f"{SEEN} bs")
            _say(f"{ENDED} {ended.result()}")
            code = 0
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
    return code


if __name__ == "__main__":
    sys.exit(main())
