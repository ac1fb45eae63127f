"""A UE (SPEC.md, "Traffic and queues"): per-frame arrivals counted from the frame's start, the
FIFO queue with tail drop, and packets of one frame still arriving in the next."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import pytest

from unvail_model import PAPER, UeMobility, UeModel
from unvail_model import rng as rngs
from unvail_model.engine import make_ues


class ScriptedRng:
    """Stands in for ``np.random.Generator``: ``exponential`` returns the scripted arrays in
    order (a frame's inter-arrival gaps, then its service demands), ignoring the scale."""

    def __init__(self, draws: Sequence[Sequence[float]]) -> None:
        self._draws = [np.asarray(d, dtype=float) for d in draws]

    def exponential(self, scale: float, size: int) -> np.ndarray:
        draw = self._draws.pop(0)
        assert draw.shape == (size,), f"scripted {draw.shape[0]} values, asked for {size}"
        return draw


def _ue(draws: Sequence[Sequence[float]], *, queue_limit: int = 10,
        packets_per_frame: int = 4) -> UeModel:
    return UeModel(ue_id=0, arrival_rate=1.0, sector=3, queue_limit=queue_limit,
                   packets_per_frame=packets_per_frame, service_rate=6.0,
                   rng=ScriptedRng(draws))  # type: ignore[arg-type]


def test_arrivals_count_from_the_frame_start() -> None:
    # GIVEN gaps 1, 1, 2, 10 and frame 0 starting at 0 s
    ue = _ue([[1, 1, 2, 10], [0.1, 0.2, 0.3, 0.4]])
    ue.start_frame(0, 0.0)
    # WHEN time reaches 5 s (the first event)
    drops = ue.advance_to(5.0)
    # THEN the packets of 1, 2 and 4 s are queued, in order, and the one of 14 s is not
    assert drops == 0
    assert list(ue.queue) == [0.1, 0.2, 0.3]
    assert ue.next_arrival == 14.0
    assert ue.generated == 4 and ue.frame == 0


def test_a_later_frame_counts_from_its_own_start() -> None:
    # GIVEN frame 1 starting at 100 s with gaps 1, 1, 1, 1
    ue = _ue([[1, 1, 1, 1], [1, 1, 1, 1], [1, 1, 1, 1], [0.5, 0.6, 0.7, 0.8]])
    ue.start_frame(0, 0.0)
    ue.advance_to(50.0)
    ue.start_frame(1, 100.0)
    # THEN its first packet arrives at 101 s, none before
    assert ue.next_arrival == 101.0
    assert ue.advance_to(101.0) == 0 and len(ue.queue) == 4   # frame 0's four only
    ue.advance_to(103.5)
    assert list(ue.queue)[4:] == [0.5, 0.6, 0.7]


def test_only_packets_earlier_than_t_arrive() -> None:
    # GIVEN a packet arriving at exactly 2 s
    ue = _ue([[1, 1, 1, 1], [0.1, 0.2, 0.3, 0.4]])
    ue.start_frame(0, 0.0)
    # WHEN time is 2 s / THEN only the 1 s packet is in (arrival time < t, strictly)
    ue.advance_to(2.0)
    assert list(ue.queue) == [0.1]
    # WHEN time passes 2 s / THEN the 2 s packet follows
    ue.advance_to(2.000001)
    assert list(ue.queue) == [0.1, 0.2]


def test_full_queue_drops_the_tail_and_keeps_fifo_order() -> None:
    # GIVEN a queue limit of 3 and 6 packets arriving before t
    ue = _ue([[1] * 6, [0.1, 0.2, 0.3, 0.4, 0.5, 0.6]], queue_limit=3, packets_per_frame=6)
    ue.start_frame(0, 0.0)
    # WHEN time reaches 10 s
    drops = ue.advance_to(10.0)
    # THEN the first three are queued in arrival order, the last three dropped and counted
    assert drops == 3 and ue.dropped == 3
    assert list(ue.queue) == [0.1, 0.2, 0.3]
    # AND service is first in, first out
    assert ue.serve() == 0.1
    assert ue.serve() == 0.2
    assert list(ue.queue) == [0.3]


def test_drops_count_packet_by_packet_as_the_queue_drains() -> None:
    # GIVEN a full queue of 2 (packets at 1 and 2 s) and more arriving at 3, 4 and 5 s
    ue = _ue([[1] * 5, [0.1, 0.2, 0.3, 0.4, 0.5]], queue_limit=2, packets_per_frame=5)
    ue.start_frame(0, 0.0)
    assert ue.advance_to(2.5) == 0
    # WHEN one packet is served before 3 s and time reaches 4.5 s
    assert ue.serve() == 0.1
    drops = ue.advance_to(4.5)
    # THEN the 3 s packet takes the free place and the 4 s packet is dropped
    assert drops == 1
    assert list(ue.queue) == [0.2, 0.3]
    # AND later drops add up
    assert ue.advance_to(6.0) == 1 and ue.dropped == 2


def test_an_empty_queue_serves_nothing() -> None:
    # GIVEN a UE whose packets have not arrived yet
    ue = _ue([[10, 1, 1, 1], [0.1, 0.2, 0.3, 0.4]])
    ue.start_frame(0, 0.0)
    ue.advance_to(5.0)
    # WHEN it is served / THEN there is nothing to serve
    assert ue.serve() is None
    assert ue.queue_length == 0


def test_pending_arrivals_merge_in_time_order() -> None:
    # GIVEN frame 0 whose packets at 13 s and 20 s have not arrived when frame 1 starts at 8 s
    ue = _ue([[1, 1, 11, 7], [0.1, 0.2, 0.3, 0.4],      # arrivals 1, 2, 13, 20
              [0.5, 5, 0.5, 20], [1.1, 1.2, 1.3, 1.4]])  # frame 1: 8.5, 13.5, 14, 34
    ue.start_frame(0, 0.0)
    ue.advance_to(8.0)
    assert list(ue.queue) == [0.1, 0.2]
    ue.start_frame(1, 8.0)
    # WHEN time passes every arrival
    ue.advance_to(100.0)
    # THEN the packets are queued by arrival time: 8.5, 13 (frame 0), 13.5, 14, 20 (frame 0), 34
    assert list(ue.queue) == [0.1, 0.2, 1.1, 0.3, 1.2, 1.3, 0.4, 1.4]
    assert ue.generated == 8


def test_pending_arrival_tie_keeps_the_earlier_frame_first() -> None:
    # GIVEN a frame 0 packet at 10 s pending when frame 1 starts at 9 s with a packet at 10 s
    ue = _ue([[10], [0.1], [1], [0.9]], packets_per_frame=1)
    ue.start_frame(0, 0.0)
    ue.advance_to(5.0)
    ue.start_frame(1, 9.0)
    # WHEN both arrive / THEN frame 0's comes first
    ue.advance_to(11.0)
    assert list(ue.queue) == [0.1, 0.9]


def test_real_streams_give_increasing_arrivals_from_the_frame_start() -> None:
    # GIVEN the paper scenario's UEs of run 0
    ues = make_ues(PAPER, 0, PAPER.ue_sectors)
    for ue in ues:
        ue.start_frame(0, 0.0)
        # THEN 220 packets arrive after 0 s, in increasing time, at about 1/lambda apart
        times = np.asarray(ue._times)
        assert times.shape == (220,)
        assert times[0] > 0.0 and np.all(np.diff(times) >= 0)
        assert times[-1] / 220 == pytest.approx(1 / ue.arrival_rate, rel=0.25)
        # AND service demands are exponential with mean 1/6 s
        assert np.mean(ue._demands) == pytest.approx(1 / 6, rel=0.25)
    # AND each UE has its own stream: the same run gives the same draws, other runs others
    again = make_ues(PAPER, 0, PAPER.ue_sectors)[0]
    again.start_frame(0, 0.0)
    assert again._times == ues[0]._times
    other = make_ues(PAPER, 1, PAPER.ue_sectors)[0]
    other.start_frame(0, 0.0)
    assert other._times != ues[0]._times


def test_streams_are_named_by_seed_run_and_kind() -> None:
    # GIVEN the named streams / THEN equal names give equal draws, other names other draws
    a = rngs.stream(0, 0, rngs.TRAFFIC).random(4).tolist()
    assert a == rngs.stream(0, 0, rngs.TRAFFIC).random(4).tolist()
    assert a != rngs.stream(1, 0, rngs.TRAFFIC).random(4).tolist()
    assert a != rngs.stream(0, 1, rngs.TRAFFIC).random(4).tolist()
    assert a != rngs.stream(0, 0, rngs.TRAFFIC + 1).random(4).tolist()


def test_mobility_never_leaves_the_sector_or_the_cell() -> None:
    # GIVEN a UE in sector 27 walking with a large step for 2 000 steps
    walk = UeMobility(sector=27, sector_count=36, cell_radius=100.0, sigma=5.0,
                      rng=np.random.default_rng(0))
    for step in range(1, 2001):
        x, y = walk.advance_to(float(step))
        # THEN it stays inside sector 27's wedge [270, 280) degrees and the 100 m disk
        angle = math.degrees(math.atan2(y, x)) % 360.0
        assert 270.0 <= angle < 280.0
        assert math.hypot(x, y) < 100.0
