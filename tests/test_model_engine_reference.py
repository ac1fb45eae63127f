"""The direct engine against a stored reference: its traces must never change by accident.

The hashes below were computed from the engine as it was before its fast loop was written
(``run_direct`` calling ``UeModel.advance_to``/``serve``, ``ExpertPolicy.decide``,
``UavModel.act`` and ``RunMetrics.add_event`` every event). Both loops of today's engine must
give exactly those events and frames: the step-by-step loop (taken with a sink, or any policy
that is not ``ExpertPolicy``) and the fast loop (the expert, no sink).

If a deliberate change of the model alters a trace, recompute the hashes with ``_digest`` and
say why in the commit.
"""

from __future__ import annotations

import hashlib
from collections.abc import Iterable

import pytest

from unvail_model import PAPER, EventRecord, ExpertPolicy, Observation, ScenarioConfig, run_direct

SCENARIOS: dict[str, ScenarioConfig] = {
    # the paper scenario: full queues, many drops
    "paper": PAPER,
    # 3 UEs with light traffic: empty queues (decision delay) and packets pending across frames
    "three": PAPER.replace(ue_count=3, arrival_rates=(1.0, 2.0, 0.5), ue_sectors=(0, 18, 35),
                           uav_start_sector=9, name="three"),
    # 8 UEs with heavy traffic
    "eight": PAPER.replace(ue_count=8, arrival_rates=(3.0, 5.0, 10.0, 8.0, 7.0, 2.0, 4.0, 6.0),
                           ue_sectors=(27, 5, 22, 10, 25, 0, 35, 16), name="eight"),
    # a small battery: every run ends with "battery_depleted" in its first frames
    "battery": PAPER.replace(battery_min=300.0, battery_max=320.0, name="battery"),
}

RUNS = range(3)
FRAMES = 50

# (trace hash, frames hash) per scenario, runs 0..2 of 50 frames, from the pre-fast-loop engine.
REFERENCE = {
    "paper": ("f0cd15a97b15566f928f227dc47bc1ee", "2e6d8f2f58f11be228208bcc0539e38f"),
    "three": ("37f8bdc067250854ca1695cfda65b840", "4c359833496db7ad1aa3258878ced7a7"),
    "eight": ("196555c97fd6142db1a8ad2a54f02f72", "2a337f75e9d81a6fb75c74d405589771"),
    "battery": ("194df5242fd3bc07259b56427a905759", "b3fbb890fc39bb18c3fdb0844b73097f"),
}


class WrappedExpert:
    """The expert behind an object that is not an ``ExpertPolicy``: forces the generic path."""

    name = "wrapped-expert"

    def __init__(self) -> None:
        self._inner = ExpertPolicy()

    def reset(self, scenario: ScenarioConfig, ue_sectors: tuple[int, ...]) -> None:
        self._inner.reset(scenario, ue_sectors)

    def decide(self, obs: Observation) -> tuple[int, int]:
        return self._inner.decide(obs)


def _digest(scenario: ScenarioConfig, runs: Iterable[int], frames: int, *, with_sink: bool,
            policy_type: type = ExpertPolicy) -> tuple[str | None, str]:
    """(hash of every ``(EventRecord, drops)``, hash of every run's result and frame rows).

    Floats enter through ``repr``, which is exact (it round-trips), so equal hashes mean
    bit-identical traces.
    """
    trace = hashlib.sha256()
    rows = hashlib.sha256()
    for run in runs:
        def sink(record: EventRecord, drops: tuple[int, ...]) -> None:
            trace.update(repr((tuple(record), drops)).encode())

        seen: list = []
        result = run_direct(scenario, policy_type(), run, frames,
                            sink=sink if with_sink else None, on_frame=seen.append)
        assert seen == result.frames, "on_frame must see every row, in order"
        rows.update(repr((result.run, result.events, result.end_reason,
                          result.longest_session, result.end_time)).encode())
        for frame in result.frames:
            rows.update(repr(tuple(frame.as_dict().values())).encode())
    return (trace.hexdigest()[:32] if with_sink else None), rows.hexdigest()[:32]


@pytest.mark.parametrize("name", sorted(SCENARIOS))
def test_step_loop_with_sink_gives_the_reference_trace(name: str) -> None:
    # GIVEN a scenario and the hashes of its reference trace
    # WHEN runs 0..2 run with a sink (the step-by-step loop)
    trace, rows = _digest(SCENARIOS[name], RUNS, FRAMES, with_sink=True)
    # THEN every event and every frame row is bit-identical to the reference
    assert (trace, rows) == REFERENCE[name]


@pytest.mark.parametrize("name", sorted(SCENARIOS))
def test_fast_loop_gives_the_reference_frames(name: str) -> None:
    # GIVEN the expert and no sink, which takes the fast loop
    # WHEN runs 0..2 run
    _, rows = _digest(SCENARIOS[name], RUNS, FRAMES, with_sink=False)
    # THEN the frame rows and run results are bit-identical to the reference
    assert rows == REFERENCE[name][1]


@pytest.mark.parametrize("name", ["paper", "three"])
def test_generic_policy_without_sink_gives_the_reference_frames(name: str) -> None:
    # GIVEN the expert wrapped in another object (the generic policy path) and no sink
    # WHEN runs 0..2 run
    _, rows = _digest(SCENARIOS[name], RUNS, FRAMES, with_sink=False, policy_type=WrappedExpert)
    # THEN the result equals the reference too
    assert rows == REFERENCE[name][1]


def test_the_battery_scenario_really_depletes() -> None:
    # GIVEN the small-battery reference scenario (so the hashes cover that ending)
    # WHEN a run runs
    result = run_direct(SCENARIOS["battery"], ExpertPolicy(), 0, FRAMES)
    # THEN it ends on the battery, before its last frame
    assert result.end_reason == "battery_depleted"
    assert result.events < FRAMES * PAPER.events_per_frame
