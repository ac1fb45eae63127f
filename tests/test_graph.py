"""The ROS 2 graph in one process: same trace as the direct engine, any UE count, bad params."""

from __future__ import annotations

import pytest

from unvail.runs.runner import run_scenario
from unvail_model import PAPER, ConfigError, ExpertPolicy, ScenarioConfig

pytestmark = pytest.mark.ros


def small(cfg: ScenarioConfig, **kw: object) -> ScenarioConfig:
    return cfg.replace(events_per_frame=150, frames=2, runs=1, **kw)


SCENARIOS = {
    "paper": small(PAPER),
    "3ues": small(PAPER, ue_count=3, arrival_rates=(9.0, 6.0, 12.0), ue_sectors=(0, 18, 35),
                  uav_start_sector=35),
    "8ues": small(PAPER, ue_count=8, arrival_rates=(3, 5, 10, 8, 7, 2, 4, 6),
                  ue_sectors=(27, 5, 22, 10, 25, 0, 35, 17), seed=3),
}


@pytest.mark.parametrize("name", list(SCENARIOS))
def test_graph_trace_equals_direct_engine(name: str, ros_domain_id: int) -> None:
    # GIVEN a scenario and a seed
    cfg = SCENARIOS[name]
    # WHEN it runs through the direct engine and through the in-process ROS graph
    direct = run_scenario(cfg, engine="direct", policy=ExpertPolicy(), trace=True)
    graph = run_scenario(cfg, engine="graph", policy=ExpertPolicy(), trace=True,
                         isolated=True)
    # THEN every event and every frame is identical, and the runs completed
    assert direct.trace is not None and graph.trace is not None
    assert len(graph.trace) == cfg.frames * cfg.events_per_frame
    assert graph.trace == direct.trace
    assert graph.frames == direct.frames
    assert graph.completed and direct.completed
    assert [r["end_reason"] for r in graph.runs] == ["completed"]


def test_graph_two_runs_restart_state(ros_domain_id: int) -> None:
    # GIVEN two runs: the nodes must reset queues, battery and active UE between them
    cfg = small(PAPER, seed=11).replace(runs=2, frames=1)
    direct = run_scenario(cfg, engine="direct", policy=ExpertPolicy(), trace=True)
    graph = run_scenario(cfg, engine="graph", policy=ExpertPolicy(), trace=True,
                         isolated=True)
    assert graph.trace == direct.trace
    assert {r.run for r in graph.trace or []} == {0, 1}
    first_of_run1 = next(r for r in graph.trace or [] if r.run == 1)
    assert first_of_run1.event == 0 and first_of_run1.active_ue == -1


def test_graph_battery_depletion_ends_run_cleanly(ros_domain_id: int) -> None:
    # GIVEN a battery that lasts only a few events (each event costs at least 0.005)
    cfg = small(PAPER).replace(battery_min=0.5, battery_max=0.5, runs=2)
    result = run_scenario(cfg, engine="graph", policy=ExpertPolicy(), isolated=True)
    direct = run_scenario(cfg, engine="direct", policy=ExpertPolicy())
    # THEN each run ends early with the reason said, and the next run still starts
    assert [r["end_reason"] for r in result.runs] == ["battery_depleted"] * 2
    assert result.runs == direct.runs
    assert result.frames == direct.frames
    assert result.frames[-1].battery == 0.0


def test_node_rejects_bad_parameter(ros_domain_id: int) -> None:
    import rclpy
    from rclpy.context import Context
    from rclpy.parameter import Parameter

    from unvail_ue.ue_node import UeNode

    context = Context()
    rclpy.init(context=context)
    try:
        with pytest.raises(ConfigError, match=r"ue_id' = 7 .*ue_count - 1 = 4"):
            UeNode(context=context, parameter_overrides=[Parameter("ue_id", value=7)])
        with pytest.raises(ConfigError, match=r"arrival_rates\[1\]' = -2.0"):
            UeNode(context=context, parameter_overrides=[
                Parameter("arrival_rates", value=[3.0, -2.0, 1.0, 1.0, 1.0])])
        with pytest.raises(ConfigError, match=r"ue_sectors\[2\]' = 27 .*UE 0 is already"):
            UeNode(context=context, parameter_overrides=[
                Parameter("ue_sectors", value=[27, 5, 27, 10, 25])])
        from unvail_bs.bs_node import BsNode

        with pytest.raises(ConfigError, match=r"telemetry_period' = -3 is invalid: allowed >= 0"):
            BsNode(context=context, parameter_overrides=[Parameter("telemetry_period", value=-3)])
        with pytest.raises(ConfigError, match=r"'recorder' is true but 'extra_subscribers' is 0"):
            BsNode(context=context, parameter_overrides=[Parameter("recorder", value=True)])
    finally:
        rclpy.try_shutdown(context=context)


def _clock_graph(cfg: ScenarioConfig, tool: bool) -> tuple[int, list[int]]:
    """Run ``cfg`` in one process, with a tool node subscribed to /clock before the start
    (``tool``); the BS's count of /clock messages and the times the tool received."""
    import time

    import rclpy
    from rclpy.context import Context
    from rclpy.experimental import EventsExecutor
    from rclpy.signals import SignalHandlerOptions
    from rosgraph_msgs.msg import Clock

    from unvail.runs.runner import graph_nodes
    from unvail_ros.node_main import spin_until_done

    context = Context()
    rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
    received: list[int] = []
    try:
        bs, uav, ues = graph_nodes(context, cfg, ExpertPolicy())
        nodes = [bs, uav, *ues]
        if tool:
            viewer = rclpy.create_node("viewer", context=context)
            viewer.create_subscription(
                Clock, "/clock",
                lambda m: received.append(m.clock.sec * 10**9 + m.clock.nanosec), 10000)
            nodes.append(viewer)
            deadline = time.monotonic() + 30
            while bs.clock_pub.get_subscription_count() < 1:   # matched before the start
                assert time.monotonic() < deadline, "the viewer never matched /clock"
                time.sleep(0.01)
        executor = EventsExecutor(context=context)
        for n in nodes:
            executor.add_node(n)
        spin_until_done(executor, bs.done)
        if tool:   # the last messages may still be on their way to the viewer
            deadline = time.monotonic() + 30
            while len(received) < bs.clock_out.sent and time.monotonic() < deadline:
                executor.spin_once(timeout_sec=0.05)
        executor.shutdown()
        sent = bs.clock_out.sent
        for n in nodes:
            n.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)
    return sent, received


def test_clock_goes_out_only_while_something_subscribes(ros_domain_id: int) -> None:
    # GIVEN a small scenario, run in one process (no node of the graph subscribes /clock)
    cfg = small(PAPER, seed=5).replace(frames=1)
    # WHEN a viewer subscribes /clock before the start, THEN it gets one /clock per event, in
    # order (every event's start time)
    sent, received = _clock_graph(cfg, tool=True)
    assert sent == cfg.events_per_frame and len(received) == sent
    assert received == sorted(received) and len(set(received)) == sent
    # AND with nobody subscribed, no /clock goes out at all
    assert _clock_graph(cfg, tool=False) == (0, [])
