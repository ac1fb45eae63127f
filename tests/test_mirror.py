"""The BS's mirror of a UE (``unvail_bs.mirror``, ROS-free): it follows a UE's announcements
exactly, and its checks of BSRs and uplinks take every right answer, whenever it comes, and
find every wrong one, naming its event."""

from __future__ import annotations

import numpy as np
import pytest

from unvail_bs.mirror import BSR_CHECKED, Mismatch, UeMirror, _Answers
from unvail_model import PAPER, UeModel
from unvail_model import rng as rngs
from unvail_ros import topics

SLOTS = topics.ARRIVALS_SLOTS


def _ue(ue: int = 1, run: int = 0) -> UeModel:
    s = PAPER
    return UeModel(ue_id=ue, arrival_rate=s.arrival_rates[ue] * 5, sector=2,
                   queue_limit=s.queue_limit, packets_per_frame=s.packets_per_frame,
                   service_rate=s.service_rate, rng=rngs.stream(s.seed, run, rngs.TRAFFIC + ue))


def _announce(mirror: UeMirror, ue: UeModel, event: int, sector: float = 2.0) -> bool:
    """Feed ``ue``'s pending packets to ``mirror`` as the UE node's records would carry them."""
    times, demands = ue.pending()
    total, done = len(times), False
    for first in range(0, max(total, 1), SLOTS):
        t, d = times[first:first + SLOTS], demands[first:first + SLOTS]
        pad = (0.0,) * (SLOTS - len(t))
        done = mirror.arrivals(float(event), sector, float(first), float(len(t)), float(total),
                               (*t, *pad), (*d, *pad))
    return done


def _bsr(ue: UeModel, drops: int) -> tuple[float, ...]:
    return (float(len(ue.queue)), float(drops), float(ue.generated), float(ue.sector),
            ue.next_arrival)


def test_the_mirror_follows_a_ue_event_for_event_across_frames() -> None:
    # GIVEN a UE under five times the paper's load, rarely served (its queue fills, packets
    # are dropped, some of a frame's packets arrive in the next) and the BS's mirror of it
    ue, mirror = _ue(), UeMirror(PAPER, 1)
    mirror.start(2.0)
    rng = np.random.default_rng(5)
    t, event, epf, drops_seen, carried = 0.0, 0, 300, 0, 0
    # WHEN both go through 3 frames: announced at each frame's start, polled when a packet
    # is due, served now and then, and each BSR and uplink is checked by the mirror
    for frame in range(3):
        mirror.await_arrivals(float(frame))
        ue.start_frame(frame, 0.0 if frame == 0 else t)
        carried += len(ue.pending()[0]) - PAPER.packets_per_frame
        mirror.poll(float(event), t, known=False)
        assert _announce(mirror, ue, event)
        drops = ue.advance_to(t)
        assert mirror.announced(float(event), t) == drops
        mirror.bsr.answer(float(event), _bsr(ue, drops))
        for e in range(event + 1, (frame + 1) * epf):
            event = e
            t += float(rng.exponential(0.02))
            if mirror.due(t):
                want = mirror.poll(float(event), t)
                drops = ue.advance_to(t)
                assert want == drops
                drops_seen += drops
                mirror.bsr.answer(float(event), _bsr(ue, drops))
            else:   # the mirror says nothing arrived: the UE agrees
                assert ue.advance_to(t) == 0
            # THEN the mirror's queue and head packet are the UE's at every event
            assert mirror.model.queue == ue.queue
            assert mirror.head_demand == (ue.queue[0] if ue.queue else 0.0)
            if rng.random() < 0.2:   # the UAV served this UE
                delivered = len(mirror.model.queue) >= 1
                demand = mirror.served(float(event), delivered)
                got = ue.serve()
                assert demand == (got or 0.0)
                mirror.uplink.answer(float(event), (1.0 if got is not None else 0.0, got or 0.0))
        event += 1
    assert drops_seen > 0 and carried > 0 and mirror.unconfirmed() == 0


def test_an_answer_that_comes_before_its_expectation_is_checked_when_that_comes() -> None:
    # GIVEN the uplink checks of a UE
    a = _Answers("uplink", ("has_packet", "service_demand"))
    # WHEN the uplink of event 7 comes before the relay of event 7 told what it must be
    a.answer(7.0, (1.0, 0.25))
    # THEN it waits, unconfirmed; it agrees once the relay says so
    assert a.unconfirmed() == 1
    a.expect(7.0, (1.0, 0.25))
    assert a.unconfirmed() == 0 and a.checked == 7.0
    # and a copy of it handed again (a reader matched anew) is counted as stale, not taken
    a.answer(7.0, (1.0, 0.25))
    assert a.stale == 1 and a.unconfirmed() == 0
    # an early answer that disagrees is found when its expectation comes, named by its event
    a.answer(9.0, (1.0, 0.5))
    with pytest.raises(Mismatch, match=r"uplink of event 9: service_demand 0\.5 "
                                       r"\(expected 0\.25\)"):
        a.expect(9.0, (1.0, 0.25))


def test_a_wrong_answer_is_a_mismatch_naming_each_field_that_differs() -> None:
    a = _Answers("bsr", BSR_CHECKED)
    a.expect(3.0, (4.0, 0.0, 100.0, 2.0, 1.5))
    with pytest.raises(Mismatch) as err:
        a.answer(3.0, (5.0, 0.0, 100.0, 2.0, 1.75))
    assert err.value.kind == "bsr" and err.value.event == 3
    assert "queue_length 5.0 (expected 4.0)" in err.value.detail
    assert "next_arrival 1.75 (expected 1.5)" in err.value.detail
    assert "dropped" not in err.value.detail


def test_an_answer_to_nothing_asked_is_found_at_the_next_expectation() -> None:
    # GIVEN a BSR of event 4 that the BS never asked for (it polled this UE at 3 and 6)
    a = _Answers("bsr", BSR_CHECKED)
    a.expect(3.0, (1.0, 0.0, 100.0, 2.0, 1.5))
    a.answer(3.0, (1.0, 0.0, 100.0, 2.0, 1.5))
    a.answer(4.0, (1.0, 0.0, 100.0, 2.0, 1.5))
    # WHEN the next expectation comes THEN the stray answer is a mismatch of its own event
    with pytest.raises(Mismatch, match="bsr of event 4: an answer of event 4"):
        a.expect(6.0, (2.0, 0.0, 100.0, 2.0, 2.5))


def test_a_bsr_due_before_the_announcement_is_settled_by_it_and_may_come_first() -> None:
    # GIVEN a frame's first poll: the BSR's values are not known until the arrivals are in
    a = _Answers("bsr", BSR_CHECKED)
    a.expect(0.0, None)
    # WHEN the BSR comes first, then the announcement settles what it must be
    a.answer(0.0, (0.0, 0.0, 100.0, 2.0, 0.5))
    assert a.unconfirmed() == 2
    a.settle(0.0, (0.0, 0.0, 100.0, 2.0, 0.5))
    # THEN it is checked then, and agrees
    assert a.unconfirmed() == 0 and a.checked == 0.0
    # and a settle that disagrees with an early answer is a mismatch
    a.expect(1000.0, None)
    a.answer(1000.0, (3.0, 0.0, 200.0, 2.0, 9.0))
    with pytest.raises(Mismatch, match="bsr of event 1000"):
        a.settle(1000.0, (2.0, 0.0, 200.0, 2.0, 9.0))


def test_an_announcement_that_does_not_continue_is_a_mismatch() -> None:
    # GIVEN the mirror awaiting frame 0's announcement
    ue, mirror = _ue(), UeMirror(PAPER, 1)
    mirror.start(2.0)
    mirror.await_arrivals(0.0)
    ue.start_frame(0, 0.0)
    times, demands = ue.pending()
    assert len(times) > SLOTS   # the frame's announcement takes several records
    first = tuple(times[:SLOTS]), tuple(demands[:SLOTS])
    total = float(len(times))
    assert not mirror.arrivals(0.0, 2.0, 0.0, float(SLOTS), total, *first)
    # WHEN a record skips packets (64..127 missing), or claims another total
    with pytest.raises(Mismatch, match="arrivals of event 0: record of packets 128"):
        mirror.arrivals(0.0, 2.0, 2.0 * SLOTS, float(SLOTS), total, *first)
    with pytest.raises(Mismatch, match="arrivals of event 0"):
        mirror.arrivals(0.0, 2.0, float(SLOTS), float(SLOTS), total + 1, *first)
