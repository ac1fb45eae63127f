"""Per-frame metrics (SPEC.md, "Metrics"): EDT, switches, the longest session within a frame,
moves and hovers, packets counted in the frame they were delivered or dropped in, and
``RunMetrics.add_frame`` (the direct engine's) equal to ``add_event`` (the BS node's)."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import pytest

from unvail_model import RunMetrics, edt


class Ev(NamedTuple):
    """One event as ``RunMetrics.add_event`` takes it."""

    frame: int
    dropped: int = 0
    delivered: bool = True
    service_time: float = 1.0
    energy: float = 0.005
    switched: bool = False
    moved: bool = False
    battery: float = 100.0
    time: float = 0.0


def _feed(events: list[Ev]) -> RunMetrics:
    m = RunMetrics(run=0, packet_length=100_000)
    for e in events:
        m.add_event(*e)
    m.close_frame()
    return m


# -- EDT -----------------------------------------------------------------------------------------
def test_edt_is_l_d_over_one_plus_drops_t_e() -> None:
    # GIVEN L = 100 000, D = 3, drops = 1, T = 2 s, E = 4 / THEN 100000*3 / (2*2*4)
    assert edt(100_000, 3, 1, 2.0, 4.0) == 18_750.0
    # AND without drops the factor (1 + drops) is 1
    assert edt(100_000, 3, 0, 2.0, 4.0) == 37_500.0
    assert edt(10, 2, 4, 0.5, 0.25) == pytest.approx(10 * 2 / (5 * 0.5 * 0.25))


@pytest.mark.parametrize(("d", "t", "e"), [(0, 0.0, 1.0), (0, 1.0, 1.0), (3, 0.0, 1.0),
                                           (3, 1.0, 0.0)])
def test_edt_is_zero_when_nothing_was_served(d: int, t: float, e: float) -> None:
    # GIVEN a frame with no delivery, no service time or no energy / THEN EDT 0, not a crash
    assert edt(100_000, d, 0, t, e) == 0.0


# -- one frame -----------------------------------------------------------------------------------
def test_frame_row_sums_its_events() -> None:
    # GIVEN a frame of four events: two deliveries, one idle event, drops of 2 and 1
    m = _feed([
        Ev(0, dropped=2, service_time=0.5, energy=1.105, switched=True, moved=True,
           battery=98.895, time=5.5),
        Ev(0, service_time=0.25, energy=0.005, battery=98.89, time=5.75),
        Ev(0, dropped=1, delivered=False, service_time=0.0, energy=0.105, moved=True,
           battery=98.785, time=5.765),
        Ev(0, service_time=1.0, energy=1.005, switched=True, battery=97.78, time=6.765),
    ])
    (row,) = m.frames
    # THEN every sum is the frame's
    assert (row.run, row.frame, row.events, row.delivered, row.dropped) == (0, 0, 4, 3, 3)
    assert row.service_time == pytest.approx(1.75)
    assert row.energy == pytest.approx(1.105 + 0.005 + 0.105 + 1.005)
    assert (row.switches, row.moves, row.hovers) == (2, 2, 2)
    # AND the idle event adds no service time, and EDT follows from the sums
    assert row.edt == pytest.approx(100_000 * 3 / ((1 + 3) * 1.75 * 2.22))
    # AND battery and end time are the last event's
    assert (row.battery, row.end_time) == (97.78, 6.765)


def test_longest_session_within_a_frame() -> None:
    # GIVEN switches at events 0, 3 and 4 of a 9-event frame
    m = _feed([Ev(0, switched=i in (0, 3, 4)) for i in range(9)])
    # THEN the sessions are 3, 1 and 5 events long: the longest is 5
    assert m.frames[0].longest_session == 5
    assert m.frames[0].switches == 3
    assert m.longest_session == 5


def test_longest_session_is_cut_at_frame_boundaries_but_not_over_the_run() -> None:
    # GIVEN a session of 6 events (a switch, then 5 more) spanning frames 0 (4) and 1 (2)
    events = [Ev(0, switched=True)] + [Ev(0)] * 3 + [Ev(1)] * 2 + [Ev(1, switched=True)]
    m = _feed(events)
    f0, f1 = m.frames
    # THEN each frame sees only its part: 4 and 2 (the new session at frame 1's end is 1)
    assert (f0.longest_session, f1.longest_session) == (4, 2)
    # AND the run's longest session is the whole 6
    assert m.longest_session == 6
    # AND the first event of a frame is not a switch just for starting a frame
    assert (f0.switches, f1.switches) == (1, 1)


def test_packets_count_in_the_frame_they_were_delivered_or_dropped_in() -> None:
    # GIVEN a drop and a delivery in frame 0's last event, then one of each in frame 1
    m = _feed([Ev(0, dropped=1, service_time=0.5), Ev(1, dropped=2, service_time=0.25)])
    f0, f1 = m.frames
    # THEN each frame counts its own, whenever the packets were generated
    assert (f0.delivered, f0.dropped, f0.service_time) == (1, 1, 0.5)
    assert (f1.delivered, f1.dropped, f1.service_time) == (1, 2, 0.25)


def test_add_event_returns_the_closed_frame_when_the_next_begins() -> None:
    # GIVEN a frame with one event
    m = RunMetrics(run=3, packet_length=10)
    assert m.add_event(*Ev(0)) is None
    # WHEN the first event of frame 1 arrives / THEN frame 0's row comes back
    row = m.add_event(*Ev(1))
    assert row is not None and (row.run, row.frame, row.events) == (3, 0, 1)
    # AND closing twice gives the last row once
    assert m.close_frame() is not None
    assert m.close_frame() is None
    assert [f.frame for f in m.frames] == [0, 1]


# -- add_frame equals add_event ------------------------------------------------------------------
def _random_events(rng: np.random.Generator, frames: int) -> list[Ev]:
    out = []
    for frame in range(frames):
        for _ in range(int(rng.integers(1, 12))):
            delivered = bool(rng.random() < 0.8)
            out.append(Ev(frame, int(rng.integers(0, 3)), delivered,
                          float(rng.exponential(0.2)) if delivered else 0.0,
                          float(rng.choice([0.005, 0.105, 1.005, 1.105])),
                          bool(rng.random() < 0.3), bool(rng.random() < 0.5),
                          float(rng.uniform(0, 100)), float(rng.uniform(0, 100))))
    return out


def test_add_frame_equals_add_event_event_by_event() -> None:
    rng = np.random.default_rng(0)
    for _ in range(300):
        # GIVEN random events over a few frames, added one by one
        events = _random_events(rng, int(rng.integers(1, 6)))
        by_event = _feed(events)
        # WHEN the same frames are added as sums (summed in event order)
        by_frame = RunMetrics(run=0, packet_length=100_000)
        for frame in sorted({e.frame for e in events}):
            evs = [e for e in events if e.frame == frame]
            service = energy = 0.0
            for e in evs:
                if e.delivered:
                    service += e.service_time
                energy += e.energy
            row = by_frame.add_frame(
                frame, events=len(evs), delivered=sum(e.delivered for e in evs),
                dropped=sum(e.dropped for e in evs), service_time=service, energy=energy,
                switch_offsets=[i for i, e in enumerate(evs) if e.switched],
                moves=sum(e.moved for e in evs), battery=evs[-1].battery, time=evs[-1].time)
            assert row is not None
        # THEN the rows and the run's longest session are identical
        assert by_frame.close_frame() is None
        assert by_frame.frames == by_event.frames
        assert by_frame.longest_session == by_event.longest_session
