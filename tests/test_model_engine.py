"""The direct engine (SPEC.md, "Time and events"): hand-computed traces of a tiny scenario,
the empty queue, the first event, the battery running out, determinism, 3 and 8 UEs, and the
fast loop (expert, no sink) against the step-by-step loop (any policy, or a sink)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pytest

from unvail_model import (
    PAPER,
    EventRecord,
    ExpertPolicy,
    FrameMetrics,
    Observation,
    ScenarioConfig,
    run_direct,
)
from unvail_model import rng as rngs
from unvail_model.engine import RunResult
from unvail_model.orbit import HOVER, MOVE_CCW, MOVE_CW, apply_move, sector_distance

E_TX, E_MOVE, E_SWITCH = 0.005, 0.1, 1.0


class WrappedExpert:
    """The expert behind an object that is not an ``ExpertPolicy``: the step-by-step loop."""

    name = "wrapped-expert"

    def __init__(self) -> None:
        self._inner = ExpertPolicy()

    def reset(self, scenario: ScenarioConfig, ue_sectors: tuple[int, ...]) -> None:
        self._inner.reset(scenario, ue_sectors)

    def decide(self, obs: Observation) -> tuple[int, int]:
        return self._inner.decide(obs)


def _trace(scenario: ScenarioConfig, run: int = 0, frames: int | None = None, **kw: object
           ) -> tuple[RunResult, list[EventRecord], list[tuple[int, ...]]]:
    records: list[EventRecord] = []
    drops: list[tuple[int, ...]] = []

    def sink(record: EventRecord, d: tuple[int, ...]) -> None:
        records.append(record)
        drops.append(d)

    result = run_direct(scenario, ExpertPolicy(), run, frames or scenario.frames, sink=sink,
                        **kw)  # type: ignore[arg-type]
    return result, records, drops


# -- scripted randomness --------------------------------------------------------------------------
class ScriptedRng:
    """Stands in for a stream: ``exponential`` returns the scripted arrays in order (a frame's
    gaps, then its demands), ``uniform`` the scripted battery."""

    def __init__(self, draws: Sequence[Sequence[float]] = (), battery: float = 0.0) -> None:
        self._draws = [np.asarray(d, dtype=float) for d in draws]
        self._battery = battery

    def exponential(self, scale: float, size: int) -> np.ndarray:
        draw = self._draws.pop(0)
        assert draw.shape == (size,)
        return draw

    def uniform(self, low: float, high: float) -> float:
        return self._battery


def _script(monkeypatch: pytest.MonkeyPatch, ues: Sequence[Sequence[Sequence[float]]],
            battery: float) -> None:
    """Make every run's streams the scripted ones (fresh copies per run)."""
    def stream(seed: int, run: int, kind: int) -> ScriptedRng:
        if kind == rngs.BATTERY:
            return ScriptedRng(battery=battery)
        return ScriptedRng(ues[kind - rngs.TRAFFIC])

    monkeypatch.setattr(rngs, "stream", stream)


# A 2-UE scenario with tiny numbers: UEs in sectors 1 and 34, the UAV starting in sector 0,
# queues of 3, 4 packets per UE and frame, 3 events per frame, overflow when 3 - q < 1 (q = 3),
# service threshold 1.
TWO = PAPER.replace(ue_count=2, arrival_rates=(1.0, 2.0), ue_sectors=(1, 34), uav_start_sector=0,
                    queue_limit=3, packets_per_frame=4, events_per_frame=3, frames=2,
                    overflow_margin=1, service_threshold=1, name="two")
TWO_DRAWS = (
    # UE 0: frame 0 arrives at 1, 2, 3, 13 s; frame 1 at start + 0.5, 5.5, 6, 6.5 s
    ([1, 1, 1, 10], [0.5, 0.25, 1.0, 0.125], [0.5, 5.0, 0.5, 0.5], [0.0625, 3.0, 0.375, 0.25]),
    # UE 1: frame 0 arrives at 4, 4.5, 4.75, 4.875 s; frame 1 from start + 100 s
    ([4, 0.5, 0.25, 0.125], [0.75, 2.0, 0.5, 1.5], [100, 1, 1, 1], [1, 1, 1, 1]),
)


def _two_expected() -> tuple[list[tuple], list[dict]]:
    """The hand-computed events and frames of TWO (see the comments for each step)."""
    pen = [1 + d / 18 for d in range(19)]
    e_sw_mv = E_TX + E_MOVE + E_SWITCH    # 1.105
    e_mv = E_TX + E_MOVE                  # 0.105
    b, t = 1000.0, 5.0
    ev = []

    def add(frame, q, active, before, ue, move, after, d, demand, energy, dropped):
        nonlocal b, t
        b -= energy
        service = demand * pen[d]
        ev.append((frame, t, q, active, before, ue, move, after, d, demand, service, energy, b,
                   dropped))
        t += service
    # e0, t = 5: UE 0 has 1, 2, 3 s queued; UE 1 has 4, 4.5, 4.75 s and drops 4.875 s (full).
    #    First event: argmax of (3, 3) is UE 0 (tie: lowest id); 0 -> 1 ccw; a switch: 1.105.
    add(0, (3, 3), -1, 0, 0, MOVE_CCW, 1, 0, 0.5, e_sw_mv, 1)
    # e1: q = (2, 3); 3 - 3 < 1 (overflow): argmax = UE 1; 1 -> 34 is 3 cw: 0, distance 2.
    add(0, (2, 3), 0, 1, 1, MOVE_CW, 0, 2, 0.75, e_sw_mv, 0)
    # e2: q = (2, 2); no overflow: stay with UE 1; 0 -> 35 (cw, wraps), distance 1.
    add(0, (2, 2), 1, 0, 1, MOVE_CW, 35, 1, 2.0, e_mv, 0)
    t_frame1 = t
    # e3 (frame 1 starts now): UE 0's next packet is at start + 0.5: not yet. q = (2, 1);
    #    stay with UE 1; 35 -> 34 cw, distance 0.
    add(1, (2, 1), 1, 35, 1, MOVE_CW, 34, 0, 0.5, e_mv, 0)
    # e4: t = start + 0.5 exactly: the packet arriving then is not earlier than t: q = (2, 0).
    #    q_p = 0 < 1: argmax = UE 0; 34 -> 1 is 3 ccw: 35, distance 2. A switch.
    add(1, (2, 0), 1, 34, 0, MOVE_CCW, 35, 2, 0.25, e_sw_mv, 0)
    # e5: the packet has arrived: q = (1 + 1, 0); stay with UE 0; 35 -> 0 ccw, distance 1.
    add(1, (2, 0), 0, 35, 0, MOVE_CCW, 0, 1, 1.0, e_mv, 0)
    frames = []
    for f, (lo, hi) in enumerate(((0, 3), (3, 6))):
        rows = ev[lo:hi]
        service = sum(r[10] for r in rows)
        energy = sum(r[11] for r in rows)
        dropped = sum(r[13] for r in rows)
        frames.append(dict(frame=f, events=3, delivered=3, dropped=dropped, service_time=service,
                           energy=energy, edt=100_000 * 3 / ((1 + dropped) * service * energy),
                           switches=2 if f == 0 else 1, longest_session=2, moves=3, hovers=0,
                           battery=rows[-1][12], end_time=t_frame1 if f == 0 else t))
    return ev, frames


def _assert_frames(rows: list[FrameMetrics], expected: list[dict]) -> None:
    assert len(rows) == len(expected)
    for row, exp in zip(rows, expected, strict=True):
        got = row.as_dict()
        for key, value in exp.items():
            assert got[key] == pytest.approx(value, rel=1e-12, abs=1e-12), (row.frame, key)


def test_hand_computed_trace_step_loop(monkeypatch: pytest.MonkeyPatch) -> None:
    # GIVEN the tiny 2-UE scenario with scripted arrivals, demands and a battery of 1000
    _script(monkeypatch, TWO_DRAWS, battery=1000.0)
    expected_events, expected_frames = _two_expected()
    # WHEN it runs with a sink (the step-by-step loop)
    result, records, drops = _trace(TWO)
    # THEN every event is the hand-computed one
    assert len(records) == 6
    for i, (rec, exp) in enumerate(zip(records, expected_events, strict=True)):
        (frame, t, q, active, before, ue, move, after, d, demand, service, energy, battery,
         dropped) = exp
        assert (rec.run, rec.frame, rec.event) == (0, frame, i)
        assert (rec.queue_lengths, rec.active_ue, rec.uav_sector_before) == (q, active, before)
        assert (rec.ue, rec.move, rec.uav_sector, rec.distance) == (ue, move, after, d), i
        assert rec.delivered and rec.dropped == dropped
        assert (rec.time, rec.service_demand, rec.service_time, rec.energy, rec.battery) == (
            pytest.approx((t, demand, service, energy, battery), rel=1e-12)), i
    assert drops[0] == (0, 1)   # the drop was UE 1's
    # AND the frames and the run are the hand-computed ones
    _assert_frames(result.frames, expected_frames)
    assert result.events == 6 and result.end_reason == "completed"
    assert result.longest_session == 3   # e1..e3, across the frame boundary
    assert result.end_time == pytest.approx(expected_frames[-1]["end_time"], rel=1e-12)


def test_hand_computed_trace_fast_loop(monkeypatch: pytest.MonkeyPatch) -> None:
    # GIVEN the same scripted scenario
    _script(monkeypatch, TWO_DRAWS, battery=1000.0)
    _, expected_frames = _two_expected()
    # WHEN the expert runs it without a sink (the fast loop)
    result = run_direct(TWO, ExpertPolicy(), 0, 2)
    # THEN its frames are the hand-computed ones too
    _assert_frames(result.frames, expected_frames)
    assert (result.events, result.longest_session) == (6, 3)


@pytest.mark.parametrize("fast", [True, False])
def test_empty_queue_costs_the_decision_delay_and_delivers_nothing(
        monkeypatch: pytest.MonkeyPatch, fast: bool) -> None:
    # GIVEN two UEs whose first packets arrive at 10 s, and the UAV above UE 0 (sector 1)
    late = ([10, 1, 1, 1], [0.5, 0.5, 0.5, 0.5])
    _script(monkeypatch, (late, late), battery=1000.0)
    sc = TWO.replace(uav_start_sector=1, frames=1, events_per_frame=2)
    # WHEN two events run, at 5 s and 5.015 s
    if fast:
        result = run_direct(sc, ExpertPolicy(), 0, 1)
    else:
        result, records, _ = _trace(sc)
        # THEN both serve UE 0 (argmax of (0, 0); then rule 4) from an empty queue: nothing is
        # delivered, time advances by 0.015 s; the first event is a switch (hovering: 1.005)
        assert [(r.ue, r.move, r.delivered, r.service_time, r.service_demand)
                for r in records] == [(0, HOVER, False, 0.0, 0.0)] * 2
        assert [r.time for r in records] == [5.0, pytest.approx(5.015)]
        assert [r.energy for r in records] == [pytest.approx(1.005), pytest.approx(0.005)]
    (row,) = result.frames
    # THEN the frame delivered nothing, spent no service time, and its EDT is 0
    assert (row.delivered, row.service_time, row.edt) == (0, 0.0, 0.0)
    assert row.end_time == pytest.approx(5.03)
    assert row.energy == pytest.approx(1.01)


# -- the first event, arrivals from the frame start ----------------------------------------------
def test_first_event_at_5s_sees_packets_and_picks_the_argmax() -> None:
    # GIVEN the paper scenario (frame 0 starts at 0 s, the first event is at 5 s)
    _, records, _ = _trace(PAPER, frames=1)
    first = records[0]
    # THEN the first event already sees queued packets
    assert first.time == 5.0
    assert sum(first.queue_lengths) > 0
    # AND it serves the argmax (lowest id on ties), counts as a switch and moves toward it
    q = first.queue_lengths
    assert first.ue == q.index(max(q))
    assert first.active_ue == -1
    assert first.uav_sector_before == PAPER.uav_start_sector
    assert first.move != HOVER
    assert first.energy == pytest.approx(1.105)


def test_frames_start_at_the_time_of_their_first_event() -> None:
    # GIVEN a run of 3 frames of 1000 events
    result, records, _ = _trace(PAPER, frames=3)
    # THEN frame f > 0 begins at the time the previous frame ended
    for f in (1, 2):
        first = records[f * 1000]
        assert first.frame == f
        assert first.time == result.frames[f - 1].end_time


# -- invariants of a whole trace -----------------------------------------------------------------
@pytest.mark.parametrize("scenario", [
    PAPER,
    PAPER.replace(ue_count=3, arrival_rates=(1.0, 2.0, 0.5), ue_sectors=(0, 18, 35),
                  uav_start_sector=9, name="three"),
], ids=["paper", "three-light"])
def test_every_event_follows_the_rules(scenario: ScenarioConfig) -> None:
    # GIVEN a trace of 5 frames
    result, records, drops = _trace(scenario, frames=5)
    sectors = scenario.ue_sectors
    battery = records[0].battery + records[0].energy
    # THEN the battery starts in [40 000, 50 000]
    assert 40_000.0 <= battery <= 50_000.0
    for i, r in enumerate(records):
        # move and distance
        assert r.uav_sector == apply_move(r.uav_sector_before, r.move)
        assert r.distance == sector_distance(r.uav_sector, sectors[r.ue])
        # energy: 0.005 + 0.1 if moved + 1.0 if switched
        switched = r.ue != r.active_ue
        assert r.energy == pytest.approx(E_TX + E_MOVE * (r.move != HOVER)
                                         + E_SWITCH * switched)
        battery -= r.energy
        assert r.battery == pytest.approx(battery, abs=1e-6)
        # service: s * (1 + d/18), or nothing and 0.015 s on an empty queue
        if r.delivered:
            assert r.queue_lengths[r.ue] > 0
            assert r.service_time == pytest.approx(r.service_demand * (1 + r.distance / 18))
        else:
            assert r.queue_lengths[r.ue] == 0 and r.service_time == 0.0
        if i + 1 < len(records):
            nxt = records[i + 1]
            assert nxt.time == pytest.approx(r.time + (r.service_time if r.delivered
                                                       else 0.015))
            assert nxt.active_ue == r.ue and nxt.uav_sector_before == r.uav_sector
        # queues never exceed the limit; drops are the sum over UEs
        assert max(r.queue_lengths) <= scenario.queue_limit
        assert r.dropped == sum(drops[i])
    # AND the frames sum the events
    for f, row in enumerate(result.frames):
        mine = [r for r in records if r.frame == f]
        assert row.delivered == sum(r.delivered for r in mine)
        assert row.dropped == sum(r.dropped for r in mine)
        assert row.moves == sum(r.move != HOVER for r in mine)
        assert row.switches == sum(r.ue != r.active_ue for r in mine)


# -- the battery ---------------------------------------------------------------------------------
@pytest.mark.parametrize("fast", [True, False])
def test_run_ends_cleanly_when_the_battery_runs_out(fast: bool) -> None:
    # GIVEN the paper scenario with a battery of 30
    sc = PAPER.replace(battery_min=30.0, battery_max=30.0)
    frames: list[FrameMetrics] = []
    # WHEN a run of 2 frames starts
    if fast:
        result = run_direct(sc, ExpertPolicy(), 0, 2, on_frame=frames.append)
    else:
        result, records, _ = _trace(sc, frames=2, on_frame=frames.append)
        # THEN the last event brought the battery to 0 and the ones before did not
        assert records[-1].battery == 0.0
        assert all(r.battery > 0.0 for r in records[:-1])
        assert sum(r.energy for r in records) >= 30.0 > sum(r.energy for r in records[:-1])
        assert len(records) == result.events
    # THEN the run stops early, says why, and keeps the partial frame
    assert result.end_reason == "battery_depleted"
    assert 0 < result.events < 1000
    assert frames == result.frames and len(frames) == 1
    assert frames[0].battery == 0.0 and frames[0].events == result.events
    assert result.end_time == frames[0].end_time


def test_battery_of_exactly_one_event() -> None:
    # GIVEN a battery of exactly the first event's energy (1.105: it moves and switches)
    result = run_direct(PAPER.replace(battery_min=1.105, battery_max=1.105), ExpertPolicy(), 0, 1)
    # THEN the run has one event and ends on the battery
    assert (result.events, result.end_reason) == (1, "battery_depleted")
    assert result.frames[0].battery == 0.0


# -- determinism ---------------------------------------------------------------------------------
def test_same_seed_same_trace_other_seed_other_trace() -> None:
    # GIVEN two runs with seed 0 and one with seed 1
    _, a, _ = _trace(PAPER, frames=2)
    _, b, _ = _trace(PAPER, frames=2)
    _, c, _ = _trace(PAPER.replace(seed=1), frames=2)
    _, d, _ = _trace(PAPER, run=1, frames=2)
    # THEN the same seed and run give the identical trace; another seed or run another
    assert a == b
    assert a != c
    assert [r.queue_lengths for r in a] != [r.queue_lengths for r in c]
    assert [r.time for r in a] != [r.time for r in d]


# -- UE counts ---------------------------------------------------------------------------------
@pytest.mark.parametrize(("count", "rates", "sectors"), [
    (3, (4.0, 9.0, 6.0), (0, 18, 35)),
    (8, (3.0, 5.0, 10.0, 8.0, 7.0, 2.0, 4.0, 6.0), (27, 5, 22, 10, 25, 0, 35, 16)),
])
def test_3_and_8_ues(count: int, rates: tuple[float, ...], sectors: tuple[int, ...]) -> None:
    # GIVEN a scenario with `count` UEs
    sc = PAPER.replace(ue_count=count, arrival_rates=rates, ue_sectors=sectors)
    # WHEN it runs 3 frames
    result, records, drops = _trace(sc, frames=3)
    # THEN every event sees `count` queues and serves one of those UEs
    assert result.events == 3000 and len(result.frames) == 3
    assert all(len(r.queue_lengths) == count and 0 <= r.ue < count for r in records)
    assert all(len(d) == count for d in drops)
    assert {r.ue for r in records} == set(range(count))
    # AND the fast loop gives the same frames
    assert run_direct(sc, ExpertPolicy(), 0, 3).frames == result.frames


# -- the fast loop equals the step-by-step loop ---------------------------------------------------
EQUIVALENCE = {
    "paper": PAPER,
    "one-ue": PAPER.replace(ue_count=1, arrival_rates=(4.0,), ue_sectors=(20,)),
    "light": PAPER.replace(ue_count=2, arrival_rates=(0.5, 1.0), ue_sectors=(3, 21),
                           uav_start_sector=3),
    "small-frames": PAPER.replace(events_per_frame=7, packets_per_frame=5, queue_limit=4,
                                  overflow_margin=1, service_threshold=2),
    "tie-sectors": PAPER.replace(ue_count=2, arrival_rates=(6.0, 6.0), ue_sectors=(0, 18),
                                 uav_start_sector=9),
    "eight-sectors": PAPER.replace(ue_count=3, arrival_rates=(2.0, 3.0, 4.0), ue_sectors=(0, 3, 5),
                                   sector_count=8, uav_start_sector=7),
}


@pytest.mark.parametrize("name", sorted(EQUIVALENCE))
def test_fast_loop_equals_the_step_loop(name: str) -> None:
    sc = EQUIVALENCE[name]
    frames = 4 if sc.events_per_frame > 100 else 60
    for run in (0, 1):
        calls_fast: list[object] = []
        calls_step: list[object] = []
        # GIVEN the expert (fast loop) and the same expert behind another object (step loop)
        fast = run_direct(sc, ExpertPolicy(), run, frames, on_frame=calls_fast.append,
                          should_stop=lambda c=calls_fast: c.append("stop?") or False)
        step = run_direct(sc, WrappedExpert(), run, frames, on_frame=calls_step.append,
                          should_stop=lambda c=calls_step: c.append("stop?") or False)
        # THEN the runs are identical, callbacks included, in the same order
        assert fast == step
        assert calls_fast == calls_step
        assert calls_fast.count("stop?") == frames - 1


@pytest.mark.parametrize("policy_type", [ExpertPolicy, WrappedExpert])
def test_should_stop_interrupts_at_a_frame_boundary(policy_type: type) -> None:
    # GIVEN a stop request raised once two frames have been reported
    frames: list[FrameMetrics] = []
    polls: list[int] = []

    def should_stop() -> bool:
        polls.append(len(frames))
        return len(frames) >= 2

    # WHEN a run of 5 frames runs
    result = run_direct(PAPER, policy_type(), 0, 5, on_frame=frames.append,
                        should_stop=should_stop)
    # THEN it ends after frame 2 (frame 1's row is reported after the poll at frame 2's start),
    # with the frames done so far, and says it was interrupted
    assert result.end_reason == "interrupted"
    assert result.events == 3000
    assert [f.frame for f in result.frames] == [0, 1, 2] == [f.frame for f in frames]
    assert polls == [0, 1, 2]


def test_a_policy_choosing_a_ue_that_does_not_exist_is_an_error() -> None:
    # GIVEN a policy that chooses UE 7 of 5
    class Broken(WrappedExpert):
        def decide(self, obs: Observation) -> tuple[int, int]:
            return 7, HOVER

    # WHEN a run starts / THEN it fails naming the choice
    with pytest.raises(ValueError, match="UE 7"):
        run_direct(PAPER, Broken(), 0, 1)


def test_sink_records_are_event_records_in_event_order() -> None:
    # GIVEN a short run with a sink
    _, records, _ = _trace(PAPER, frames=1)
    # THEN the sink saw every event once, in order, as EventRecords, both move directions used
    assert all(isinstance(r, EventRecord) for r in records)
    assert [r.event for r in records] == list(range(1000))
    assert MOVE_CW in {r.move for r in records} and MOVE_CCW in {r.move for r in records}
