"""No node of the graph carries a DDS status-event handler (``unvail_ros.graph_node``).

With the pinned rmw_fastrtps, taking a status event (or registering its callback, which an
executor does when a node joins it) can deadlock a process; the BS watches its peers by
heartbeats and matched counts instead. Every node class the graph starts is built here as the
in-process graph builds it, and every endpoint and waitable of it is looked at.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import pytest

pytestmark = pytest.mark.ros


def _handlers(node: Any) -> list[str]:
    from rclpy.event_handler import EventHandler

    out = []
    for kind in ("publishers", "subscriptions"):
        for endpoint in getattr(node, kind):
            if endpoint.event_handlers:
                out.append(f"{node.get_name()}: {kind[:-1]} {endpoint.topic_name} has "
                           f"{len(endpoint.event_handlers)} event handler(s)")
    out += [f"{node.get_name()}: waitable {type(w).__name__}" for w in node.waitables
            if isinstance(w, EventHandler)]
    return out


def test_no_node_of_the_graph_has_a_status_event_handler(context: Any, repo_root: Path,
                                                         tmp_path: Path) -> None:
    # GIVEN every node class of the graph, built with its parameters on a private context
    from unvail.bags.recorder_node import BagRecorderNode
    from unvail.runs.runner import _parameters
    from unvail_bs.bs_node import BsNode
    from unvail_model import ExpertPolicy, scenario_from_file
    from unvail_teleop.teleop_node import TeleopNode
    from unvail_uav.uav_node import UavNode
    from unvail_ue.ue_node import UeNode

    scenario = scenario_from_file(repo_root / "config" / "paper.yaml")
    nodes = [
        BagRecorderNode(tmp_path / "bag", scenario=scenario, context=context),
        BsNode(context=context, parameter_overrides=_parameters(scenario,
                                                                extra_subscribers=1)),
        UavNode(context=context, policy=ExpertPolicy(),
                parameter_overrides=_parameters(scenario)),
        UeNode(node_name="ue_0", context=context, parameter_overrides=_parameters(scenario,
                                                                                 ue_id=0)),
        TeleopNode(context=context, parameter_overrides=_parameters(scenario)),
    ]
    try:
        # THEN none of their publishers, subscriptions or waitables is an event handler
        found = [line for node in nodes for line in _handlers(node)]
        assert sum(1 for node in nodes for _ in node.subscriptions) > 20
        assert found == [], "\n".join(found)
        # AND a plain rclpy node would have had them (the check sees what it looks for)
        from rclpy.node import Node

        plain = Node("plain", context=context)
        from std_msgs.msg import Empty

        plain.create_subscription(Empty, "/plain", lambda m: None, 1)
        assert _handlers(plain), "rclpy's default event handlers are not where looked for"
        plain.destroy_node()
    finally:
        for node in nodes:
            close = getattr(node, "close", None)
            if close is not None:
                close()
            node.destroy_node()


def test_a_bs_without_its_graph_says_what_it_waits_for_then_gives_up(
        context: Any, repo_root: Path, capfd: pytest.CaptureFixture[str]) -> None:
    # GIVEN a BS alone on its domain (no UE, no UAV), discovery_timeout a little over the
    # interval of its waiting lines
    from rclpy.experimental import EventsExecutor

    from unvail.runs.runner import _parameters
    from unvail_bs.bs_node import EXIT_NOT_READY, BsNode
    from unvail_bs.matching import WAIT_LOG_S
    from unvail_model import scenario_from_file

    scenario = scenario_from_file(repo_root / "config" / "paper.yaml")
    bs = BsNode(context=context, parameter_overrides=_parameters(
        scenario, discovery_timeout=WAIT_LOG_S + 1.0))
    executor = EventsExecutor(context=context)
    executor.add_node(bs)
    try:
        # WHEN it runs until it is done
        executor.spin_until_future_complete(bs.done, timeout_sec=WAIT_LOG_S + 30)
        # THEN it said what it waited for while it waited, and gave up naming it
        assert bs.done.done() and bs.exit_code == EXIT_NOT_READY
        assert bs.failure is not None and bs.failure.reason == "not_ready"
        err = capfd.readouterr().err
        assert re.search(r"waiting for the graph \(\d+ s of discovery_timeout 6 s\): "
                         r"/ue_0/poll: UE 0 not subscribed;", err), err[-2000:]
        assert "gave up waiting for the graph after 6 s" in err
    finally:
        executor.shutdown()
        bs.close()
        bs.destroy_node()
