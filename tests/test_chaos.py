"""A short seeded run of the chaos runner (``benchmarks/chaos.py``, issue 16): random fault
schedules on ``unvail launch --respawn --bag``; every trial ends in the undisturbed bytes and
data set, or in an honest failure, never in a wrong result.

The trials are three drawn schedules of two faults each, picked for what they cover: a UE
killed and another stopped while the graph is held; the recorder killed and the UAV killed in
the first events of the re-run; the BS killed (resumed) and the UAV killed after it. Frames of
200 events keep it short.
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from types import ModuleType

import pytest
from conftest import next_ros_domain_id

pytestmark = [pytest.mark.ros, pytest.mark.slow]

RUNS, FRAMES = 2, 6
#: (seed, trial) of each schedule the test runs (see the module docstring).
PLANS = [(3, 0), (3, 1), (1, 2)]
DEADLINE_S = 100.0


def _chaos(repo_root: Path) -> ModuleType:
    """benchmarks/chaos.py as a module (benchmarks/ is no package)."""
    spec = importlib.util.spec_from_file_location("chaos", repo_root / "benchmarks" / "chaos.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules["chaos"] = module  # dataclasses look their module up
    spec.loader.exec_module(module)
    return module


def test_draw_is_seeded_and_covers_the_timings(repo_root: Path) -> None:
    chaos = _chaos(repo_root)
    # GIVEN plans drawn twice from the same seeds
    draw = [chaos.draw_plan(0, t, faults=(2, 3), ue_count=5, total_frames=12)
            for t in range(60)]
    again = [chaos.draw_plan(0, t, faults=(2, 3), ue_count=5, total_frames=12)
             for t in range(60)]
    # THEN they are equal, and their faults are of every kind, target and timing asked for
    assert draw == again
    faults = [f for p in draw for f in p.faults]
    assert all(2 <= len(p.faults) <= 3 for p in draw)
    assert {f.kind for f in faults} == {"kill", "stop"}
    assert {f.target for f in faults} >= {"uav", "recorder", "bs", "ue_0", "ue_4"}
    assert {f.timing for f in faults} == {"frame", "close", "hold", "rerun"}
    assert all(0.5 <= f.stop_s <= 6.0 for f in faults if f.kind == "stop")
    assert all(0.0 <= f.delay <= 3.0 for f in faults if f.timing == "close")
    assert all(p.faults[0].timing == "frame" and 1 <= p.faults[0].after < 12 for p in draw)


def test_short_chaos_run_is_never_wrong(repo_root: Path, colcon_install: Path,
                                       tmp_path: Path) -> None:
    chaos = _chaos(repo_root)
    # GIVEN the paper scenario with frames of 200 events, and its direct-engine references
    config = tmp_path / "paper.yaml"
    config.write_text((repo_root / "config" / "paper.yaml").read_text()
                      .replace("events_per_frame: 1000", "events_per_frame: 200"))
    references = chaos.References(config, RUNS, FRAMES, tmp_path / "reference")
    results = []
    for seed, trial in PLANS:
        plan = chaos.draw_plan(seed, trial, faults=(2, 2), ue_count=5,
                               total_frames=RUNS * FRAMES)
        # WHEN the launch runs under the plan's faults
        results.append(chaos.run_trial(
            plan, config=config, runs=RUNS, frames=FRAMES, folder=tmp_path / f"t{trial}",
            install=colcon_install, domain_id=next_ros_domain_id(),
            reference=references.get(plan.seed), deadline=DEADLINE_S, keep_bags=False))
    report = "\n".join(r.line() for r in results)
    # THEN every trial ended ok or as an honest failure (never WRONG), leaving no process
    assert all(r.outcome in (chaos.OK, chaos.HONEST) for r in results), report
    assert all(not r.leftovers for r in results), report
    # AND the faults were applied (the first of each always falls inside the launch)
    assert all(r.faults[0].applied_at is not None for r in results), report
    summary = chaos.tally(results)
    assert summary["outcomes"][chaos.WRONG] == 0
    assert summary["faults"]["applied"] >= len(PLANS)
    assert "time to recover" in chaos.tally_text(summary)
