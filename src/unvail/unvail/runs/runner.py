"""Run a scenario, either as the ROS 2 graph in this process or with the direct engine.

Both engines run the same model objects; the graph engine starts one BS, one UAV and N UE nodes
in one process with a private context and spins them with rclpy's ``EventsExecutor``. Outputs:
``frames.csv`` (one row per run and frame, flushed as frames finish) and ``summary.json``
(written atomically at the end, also after Ctrl-C / SIGTERM, then marked incomplete).
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from unvail_model.config import ScenarioConfig
from unvail_model.engine import run_direct
from unvail_model.errors import UnvailError
from unvail_model.metrics import EventRecord, FrameMetrics
from unvail_model.output import FramesWriter, write_json_atomic
from unvail_model.policy import Policy
from unvail_model.signals import stop_signals
from unvail_model.summary import summary_dict
from unvail_model.summary import totals as summary_totals

__all__ = ["EmulationResult", "run_scenario", "graph_nodes", "ENGINES", "RunnerError"]

ENGINES = ("graph", "direct")


class RunnerError(UnvailError):
    """The emulation could not run (bad engine, graph never became ready, ...)."""


@dataclass
class EmulationResult:
    """What an emulation produced."""

    engine: str
    scenario: ScenarioConfig
    policy: str
    frames: list[FrameMetrics] = field(default_factory=list)
    runs: list[dict[str, Any]] = field(default_factory=list)
    events: int = 0
    wall_time: float = 0.0
    run_time: float = 0.0   # time spent running events (the graph's start-up excluded)
    completed: bool = False
    interrupted: bool = False
    trace: list[EventRecord] | None = None
    out_dir: Path | None = None

    @property
    def events_per_second(self) -> float:
        """Events per second of running time (excluding the graph's start-up)."""
        t = self.run_time or self.wall_time
        return self.events / t if t > 0 else 0.0

    def totals(self) -> dict[str, float]:
        return summary_totals(self.frames, self.runs)

    def summary(self) -> dict[str, Any]:
        """``summary.json``: the one schema of every engine (``unvail_model.summary``)."""
        return summary_dict(engine=self.engine, policy=self.policy, scenario=self.scenario,
                            runs=self.runs, frames=self.frames, wall_time=self.wall_time,
                            run_time=self.run_time, completed=self.completed,
                            interrupted=self.interrupted)


class _Stop:
    """SIGINT/SIGTERM turn into a stop request; the run ends cleanly after the current event."""

    def __init__(self) -> None:
        self.requested = False
        self.callbacks: list[Callable[[], None]] = []

    def __call__(self, signum: int, frame: object) -> None:
        self.requested = True
        for cb in self.callbacks:
            cb()


def _progress(total: int, enabled: bool, desc: str) -> Any:
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit="frame", dynamic_ncols=True, leave=True)


def run_scenario(scenario: ScenarioConfig, *, engine: str = "graph",
                 runs: int | None = None, frames: int | None = None, seed: int | None = None,
                 first_run: int = 0, out_dir: str | Path | None = None,
                 policy: str | Policy = "expert", model_path: str | None = None,
                 progress: bool = False, trace: bool = False, bag: str | Path | None = None,
                 telemetry_period: int = 10, isolated: bool = False,
                 on_frame: Callable[[FrameMetrics], None] | None = None) -> EmulationResult:
    """Run ``runs`` runs of ``frames`` frames of ``scenario`` (overrides win over the config).

    ``policy`` is a policy name (see ``unvail_policy.make_policy``) or a policy object.
    ``bag`` records every topic to a rosbag2/MCAP bag folder. ``isolated`` keeps the in-process
    graph invisible to other processes (``ROS_AUTOMATIC_DISCOVERY_RANGE=OFF``).
    """
    if engine not in ENGINES:
        raise RunnerError(f"unknown engine {engine!r}; choose one of {', '.join(ENGINES)}")
    changes: dict[str, Any] = {}
    if runs is not None:
        changes["runs"] = runs
    if frames is not None:
        changes["frames"] = frames
    if seed is not None:
        changes["seed"] = seed
    scenario = scenario.replace(**changes) if changes else scenario
    out = Path(out_dir) if out_dir is not None else None
    policy_name = policy if isinstance(policy, str) else getattr(policy, "name", "custom")
    result = EmulationResult(engine=engine, scenario=scenario, policy=policy_name,
                             out_dir=out, trace=[] if trace else None)
    writer = FramesWriter(out / "frames.csv") if out is not None else None
    bar = _progress(scenario.runs * scenario.frames, progress, f"{engine} {policy_name}")

    def frames_rerun(run: int) -> None:
        # A lost node came back and the graph re-runs ``run``: drop its aborted attempt's rows.
        result.frames[:] = [f for f in result.frames if f.run != run]
        if writer is not None:
            writer.rewrite(result.frames)

    def frame_done(row: FrameMetrics) -> None:
        result.frames.append(row)
        if writer is not None:
            writer.write(row)
        if bar is not None:
            bar.set_postfix(run=row.run, edt=f"{row.edt:.1f}", drops=row.dropped,
                            refresh=False)
            bar.update(1)
        if on_frame is not None:
            on_frame(row)

    stop = _Stop()
    start = time.perf_counter()
    try:
        with stop_signals(stop):
            if engine == "direct":
                _run_direct(scenario, result, policy, model_path, first_run, frame_done, stop,
                            bag, telemetry_period)
            else:
                _run_graph(scenario, result, policy, model_path, first_run, frame_done, stop,
                           bag, telemetry_period, isolated, on_rerun=frames_rerun)
    finally:
        result.wall_time = time.perf_counter() - start
        result.interrupted = stop.requested or any(
            r["end_reason"] == "interrupted" for r in result.runs)
        result.completed = (not result.interrupted and len(result.runs) == scenario.runs)
        if bar is not None:
            bar.close()
        if writer is not None:
            writer.close()
        if out is not None:
            write_json_atomic(out / "summary.json", result.summary())
    return result


def _make_policy(policy: str | Policy, model_path: str | None) -> Policy:
    if not isinstance(policy, str):
        return policy
    from unvail_policy import make_policy

    return make_policy(policy, model_path=model_path)


class _TraceSink:
    """Collects the direct engine's events."""

    def __init__(self, trace: list[EventRecord]) -> None:
        self.trace = trace

    def __call__(self, record: EventRecord, drops: tuple[int, ...]) -> None:
        self.trace.append(record)


class _FanOut:
    """Hands each event to several sinks."""

    def __init__(self, sinks: list[Callable[[EventRecord, tuple[int, ...]], None]]) -> None:
        self.sinks = sinks

    def __call__(self, record: EventRecord, drops: tuple[int, ...]) -> None:
        for s in self.sinks:
            s(record, drops)


def _run_direct(scenario: ScenarioConfig, result: EmulationResult, policy: str | Policy,
                model_path: str | None, first_run: int,
                frame_done: Callable[[FrameMetrics], None], stop: _Stop,
                bag: str | Path | None, telemetry_period: int) -> None:
    pol = _make_policy(policy, model_path)
    bag_sink = None
    if bag is not None:
        from ..bags.writer import DirectBagWriter

        bag_sink = DirectBagWriter(bag, scenario, telemetry_period=telemetry_period)
    try:
        for run in range(first_run, first_run + scenario.runs):
            sinks: list[Callable[[EventRecord, tuple[int, ...]], None]] = []
            if result.trace is not None:
                sinks.append(_TraceSink(result.trace))
            if bag_sink is not None:
                bag_sink.start_run(run)
                sinks.append(bag_sink.event)
            sink = sinks[0] if len(sinks) == 1 else (_FanOut(sinks) if sinks else None)

            def on_frame(row: FrameMetrics) -> None:
                if bag_sink is not None:
                    bag_sink.frame(row)
                frame_done(row)

            r = run_direct(scenario, pol, run, scenario.frames, sink=sink, on_frame=on_frame,
                           should_stop=lambda: stop.requested)
            if bag_sink is not None:
                bag_sink.end_run(r)
            result.events += r.events
            result.runs.append(r.as_dict())
            if r.end_reason == "interrupted" or stop.requested:
                if r.end_reason != "interrupted":
                    result.runs[-1]["end_reason"] = "interrupted"
                break
    finally:
        if bag_sink is not None:
            bag_sink.close()


def _parameters(scenario: ScenarioConfig, **extra: Any) -> list[Any]:
    from rclpy.parameter import Parameter

    params = [Parameter("use_sim_time", value=True)]
    for k, v in {**scenario.to_parameters(), **extra}.items():
        params.append(Parameter(k, value=v))
    return params


def graph_nodes(context: Any, scenario: ScenarioConfig, policy: Policy, *, first_run: int = 0,
                extra_subscribers: int = 0, telemetry_period: int = 10,
                bs_parameters: dict[str, Any] | None = None) -> tuple[Any, Any, list[Any]]:
    """The BS, the UAV (deciding with ``policy``) and the UEs of ``scenario`` as nodes of one
    process in ``context``; ``bs_parameters`` are more of the BS's (``start_paused``, ...).
    The UAV and UEs (all with use_sim_time) share the BS's clock, set as it publishes /clock,
    instead of one raw subscription each: no /clock delivery per event (README, "Speed"). A
    recorder keeps its own subscription and records /clock."""
    from unvail_bs.bs_node import BsNode
    from unvail_uav.uav_node import UavNode
    from unvail_ue.ue_node import UeNode

    common = {"telemetry_period": telemetry_period}
    bs = BsNode(context=context, parameter_overrides=_parameters(
        scenario, first_run=first_run, extra_subscribers=extra_subscribers, **common,
        **(bs_parameters or {})))
    uav = UavNode(context=context, policy=policy,
                  parameter_overrides=_parameters(scenario, **common))
    ues = [UeNode(node_name=f"ue_{i}", context=context,
                  parameter_overrides=_parameters(scenario, ue_id=i))
           for i in range(scenario.ue_count)]
    bs.drive_clocks([uav, *ues])
    return bs, uav, ues


def _run_graph(scenario: ScenarioConfig, result: EmulationResult, policy: str | Policy,
               model_path: str | None, first_run: int,
               frame_done: Callable[[FrameMetrics], None], stop: _Stop,
               bag: str | Path | None, telemetry_period: int, isolated: bool,
               on_rerun: Callable[[int], None] | None = None) -> None:
    import rclpy
    from rclpy.context import Context
    from rclpy.experimental import EventsExecutor
    from rclpy.signals import SignalHandlerOptions

    from unvail_ros.node_main import spin_until_done

    # isolated: OFF for this graph only, the caller's setting back after it (a launch later in
    # this process would give its nodes OFF: they could not find each other)
    before = os.environ.get("ROS_AUTOMATIC_DISCOVERY_RANGE")
    if isolated:
        os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "OFF"
    pol = _make_policy(policy, model_path)
    context = Context()
    rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
    nodes: list[Any] = []
    executor = None
    recorder = None
    try:
        extra = 1 if bag is not None else 0
        if bag is not None:
            from ..bags.recorder_node import BagRecorderNode

            recorder = BagRecorderNode(bag, scenario=scenario, context=context)
            nodes.append(recorder)
        bs, uav, ues = graph_nodes(context, scenario, pol, first_run=first_run,
                                   extra_subscribers=extra, telemetry_period=telemetry_period,
                                   bs_parameters={"recorder": bool(extra)})
        nodes += [bs, uav, *ues]
        if result.trace is not None:
            bs.trace = result.trace
        bs.on_frame = frame_done
        bs.on_run_end = lambda st: result.runs.append(st.as_dict())
        bs.on_rerun = on_rerun
        stop.callbacks.append(bs.request_stop)
        executor = EventsExecutor(context=context)
        for n in nodes:
            executor.add_node(n)
        spin_until_done(executor, bs.done)
        if bs.exit_code == 3:
            raise RunnerError("the in-process graph never became ready: "
                              + "; ".join(bs.missing_matches()[:5]))
        result.events = sum(st["events"] for st in result.runs)
        if bs.started_at is not None and bs.finished_at is not None:
            result.run_time = bs.finished_at - bs.started_at
    finally:
        if executor is not None:
            executor.shutdown()
        if recorder is not None:
            recorder.close()
        for n in nodes:
            n.destroy_node()
        rclpy.try_shutdown(context=context)
        if isolated:
            if before is None:
                os.environ.pop("ROS_AUTOMATIC_DISCOVERY_RANGE", None)
            else:
                os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = before
