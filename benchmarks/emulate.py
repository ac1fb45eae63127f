"""Events per second of the direct engine and of the in-process ROS graph, side by side.

    python benchmarks/emulate.py [--runs 3] [--frames 50] [--repeat 3]
                                 [--graph-runs 1] [--graph-frames 2] [--config config/paper.yaml]

The direct engine (``unvail_model.run_direct``, the expert, no sink: the fast loop) runs
``runs x frames`` frames of the scenario ``repeat`` times; the best repeat counts. The graph
engine (``unvail.runs.runner.run_scenario(engine="graph")``) runs a smaller size in the
same process right after, if ``unvail.runs.runner`` is importable; otherwise that line
says why it is missing.
Targets (issue 2): direct >= 500 000 events/s, graph >= 5 000 events/s. Always exits 0.
"""

from __future__ import annotations

import argparse
import importlib
import inspect
import platform
import time
from collections.abc import Sequence
from typing import Any, NamedTuple

from unvail_model import PAPER, ExpertPolicy, ScenarioConfig, run_direct, scenario_from_file

DIRECT_TARGET = 500_000
GRAPH_TARGET = 5_000


class Rate(NamedTuple):
    """One measurement: events run in ``seconds`` of wall time (the best repeat) and in
    ``cpu_seconds`` of this process's CPU time (0 when not measured)."""

    events: int
    seconds: float
    note: str = ""
    cpu_seconds: float = 0.0

    @property
    def per_second(self) -> float:
        return self.events / self.seconds if self.seconds > 0 else 0.0


def measure_direct(scenario: ScenarioConfig, runs: int, frames: int, repeat: int) -> Rate:
    """Best of ``repeat``: runs ``0..runs-1`` of ``frames`` frames with the expert."""
    best: Rate | None = None
    for _ in range(repeat):
        events = 0
        start, cpu = time.perf_counter(), time.process_time()
        for run in range(runs):
            events += run_direct(scenario, ExpertPolicy(), run, frames).events
        rate = Rate(events, time.perf_counter() - start,
                    cpu_seconds=time.process_time() - cpu)
        if best is None or rate.per_second > best.per_second:
            best = rate
    assert best is not None
    return best


def measure_graph(scenario: ScenarioConfig, runs: int, frames: int, repeat: int
                  ) -> Rate | str:
    """Best of ``repeat`` runs of the in-process graph, or why it cannot be measured.

    Counts the runner's ``run_time`` (events only, start-up excluded) when it reports one, else
    its ``wall_time``; the note says which. The graph stays inside this process
    (``isolated=True``) when the runner offers that. A failing graph run is reported, not
    raised: the benchmark always finishes.
    """
    try:
        runner: Any = importlib.import_module("unvail.runs.runner")
    except ImportError as err:
        return f"not measured: cannot import unvail.runs.runner ({err})"
    run_scenario = getattr(runner, "run_scenario", None)
    if run_scenario is None:
        return "not measured: unvail.runs.runner has no run_scenario()"
    extra = ({"isolated": True}
             if "isolated" in inspect.signature(run_scenario).parameters else {})
    best: Rate | None = None
    for _ in range(repeat):
        try:
            result = run_scenario(scenario, engine="graph", runs=runs, frames=frames,
                                  out_dir=None, progress=False, **extra)
        except Exception as err:  # a benchmark reports a broken graph and goes on
            return f"not measured: run_scenario failed: {type(err).__name__}: {err}"
        run_time = getattr(result, "run_time", 0.0) or 0.0
        if run_time > 0:
            rate = Rate(result.events, run_time,
                        f"start-up excluded; {result.wall_time:.2f} s with it")
        else:
            rate = Rate(result.events, result.wall_time, "wall time, start-up included")
        if best is None or rate.per_second > best.per_second:
            best = rate
    assert best is not None
    return best


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--runs", type=int, default=3, help="direct engine: runs (default 3)")
    parser.add_argument("--frames", type=int, default=50,
                        help="direct engine: frames per run (default 50)")
    parser.add_argument("--repeat", type=int, default=3,
                        help="repeats of each measurement; the best counts (default 3)")
    parser.add_argument("--graph-runs", type=int, default=1, help="graph: runs (default 1)")
    parser.add_argument("--graph-frames", type=int, default=2,
                        help="graph: frames per run (default 2)")
    parser.add_argument("--config", default=None,
                        help="ROS parameter file of the scenario (default: the paper scenario)")
    args = parser.parse_args(argv)
    for name in ("runs", "frames", "repeat", "graph_runs", "graph_frames"):
        if getattr(args, name) < 1:
            parser.error(f"--{name.replace('_', '-')} must be >= 1")
    scenario = scenario_from_file(args.config) if args.config else PAPER

    print(f"scenario {scenario.name}: {scenario.ue_count} UEs, "
          f"{scenario.events_per_frame} events/frame, expert; "
          f"CPython {platform.python_version()} on {platform.machine()}")
    direct = measure_direct(scenario, args.runs, args.frames, args.repeat)
    print(f"direct engine: {direct.events:>9,} events in {direct.seconds:7.3f} s = "
          f"{direct.per_second:>11,.0f} events/s  ({args.runs} runs x {args.frames} frames, "
          f"best of {args.repeat}; target {DIRECT_TARGET:,})")
    if direct.cpu_seconds > 0:
        print(f"               (by this process's CPU time: "
              f"{direct.events / direct.cpu_seconds:,.0f} events/s; the two differ when "
              "other processes share the cores)")
    graph = measure_graph(scenario, args.graph_runs, args.graph_frames, args.repeat)
    if isinstance(graph, str):
        print(f"graph engine:  {graph}")
        return 0
    print(f"graph engine:  {graph.events:>9,} events in {graph.seconds:7.3f} s = "
          f"{graph.per_second:>11,.0f} events/s  ({args.graph_runs} runs x "
          f"{args.graph_frames} frames, best of {args.repeat}, {graph.note}; "
          f"target {GRAPH_TARGET:,})")
    if graph.per_second > 0:
        print(f"ratio direct / graph: {direct.per_second / graph.per_second:,.1f}x")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
