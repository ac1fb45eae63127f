"""Stale and wrong answers fed to the BS by hand, in the in-process graph (docs/faults.md).

A UE and the UAV are subclassed so that, at chosen events, they publish on their own raw
writers (one writer per topic: DDS keeps its order) records that are stale (an older attempt,
another event) before the real answer, or wrong (the right index, contents that cannot be
right) instead of it. The BS must refuse every stale one and detect every wrong one (hold,
re-run as the next attempt), never take one: the run then equals the direct engine's.
"""

from __future__ import annotations

from typing import Any

import pytest

from unvail.runs.runner import _parameters, run_scenario
from unvail_model import PAPER, ExpertPolicy

pytestmark = pytest.mark.ros

CFG = PAPER.replace(runs=1, frames=3, events_per_frame=200, seed=21)
# attempt 1: a wrong BSR (at a frame start: every UE's BSR is awaited) -> attempt 2: a wrong
# relay -> attempt 3, the one that counts: stale BSRs and a stale relay (of attempt 2)
WRONG_BSR_EVENT, WRONG_RELAY_EVENT = 400, 100
STALE_BSR_EVENT, STALE_RELAY_EVENT = 200, 450
UE = 2


def _nodes(context: Any) -> tuple[Any, Any, list[Any]]:
    from unvail_bs.bs_node import BsNode
    from unvail_uav.uav_node import UavNode
    from unvail_ue.ue_node import UeNode

    class ForgingUe(UeNode):
        """UE ``UE``: in attempt 1, a wrong BSR instead of the real one at WRONG_BSR_EVENT's
        poll (``generated`` one frame short); in attempt 3, stale ones before the real one at
        STALE_BSR_EVENT's (of attempt 2, then of the next event)."""

        def on_poll(self, data: bytes) -> None:
            run, attempt, frame, event, t, _ = self._unpack_poll(data)
            if (attempt, event) in ((1, WRONG_BSR_EVENT), (3, STALE_BSR_EVENT)) and \
                    self.model is not None:
                m = self.model
                forged = [run, attempt, frame, event, t, self.ue_id, len(m.queue), 0.0,
                          m.generated, m.sector, max(m.next_arrival, t)]
                if event == WRONG_BSR_EVENT:
                    forged[8] -= self.scenario.packets_per_frame
                    self._send_bsr(self._pack_bsr(*forged))
                    return
                # stale, and plausible: one packet more than the real queue
                forged[6] += 1
                self._send_bsr(self._pack_bsr(*[run, 2.0, *forged[2:]]))
                self._send_bsr(self._pack_bsr(*[*forged[:3], event + 1, *forged[4:]]))
            super().on_poll(data)

    class ForgingUav(UavNode):
        """In attempt 2, instead of the real relay at WRONG_RELAY_EVENT, one that says a
        packet was delivered from a buffer the BS knows empty, or none from a full one; in
        attempt 3, one of attempt 2 (aborted) with the right event before the real one at
        STALE_RELAY_EVENT."""

        def on_uplink(self, data: bytes) -> None:
            pending = self._pending
            if pending is not None and \
                    (pending[1], pending[3]) in ((2, WRONG_RELAY_EVENT), (3, STALE_RELAY_EVENT)):
                run, attempt, frame, event, t, active, a = pending
                ue, has_packet, demand = self._unpack_uplink(data)[3:]
                if int(ue) == a.ue:
                    values = [run, attempt, frame, event, t, a.ue, a.move, active,
                              a.sector_before, a.sector, a.distance, has_packet, demand,
                              0.0, a.energy, 1.0 if a.switched else 0.0, self.uav.battery]
                    if event == WRONG_RELAY_EVENT:
                        values[11] = 1.0 - has_packet   # a packet from nowhere, or lost
                        values[12] = max(demand, 1e-3)
                        self._pending = None
                        self._send_relay(self._pack_relay(*values))
                        return
                    # of the aborted attempt, and plausible: another service time
                    values[1], values[13] = 2.0, 99.0
                    self._send_relay(self._pack_relay(*values))
            super().on_uplink(data)

    bs = BsNode(context=context, parameter_overrides=_parameters(CFG))
    uav = ForgingUav(context=context, policy=ExpertPolicy(),
                     parameter_overrides=_parameters(CFG))
    ues = [(ForgingUe if i == UE else UeNode)(
        node_name=f"ue_{i}", context=context, parameter_overrides=_parameters(CFG, ue_id=i))
        for i in range(CFG.ue_count)]
    return bs, uav, ues


def test_stale_answers_are_refused_and_wrong_ones_detected(context: Any) -> None:
    from rclpy.experimental import EventsExecutor

    from unvail_ros.node_main import spin_until_done

    # GIVEN the in-process graph with a UE and a UAV that forge answers at chosen events
    bs, uav, ues = _nodes(context)
    bs.trace = []
    executor = EventsExecutor(context=context)
    try:
        for n in (bs, uav, *ues):
            executor.add_node(n)
        # WHEN it runs
        spin_until_done(executor, bs.done)
    finally:
        executor.shutdown()
        for n in (bs, uav, *ues):
            n.destroy_node()
    # THEN both wrong answers were detected where they were given, each made a new attempt
    kinds = [(k, node, where) for k, node, _, where in bs._watch.detected]
    assert kinds == [
        ("inconsistent", f"ue_{UE}", f"run 0 attempt 1 frame 2 event {WRONG_BSR_EVENT}"),
        ("inconsistent", "uav", f"run 0 attempt 2 frame 0 event {WRONG_RELAY_EVENT}")]
    assert bs.exit_code == 0 and bs.failure is None
    assert [s.attempts for s in bs.statuses] == [3]
    # AND every stale answer was refused: two BSRs and one relay at least (more may be late
    # answers of the aborted attempts), none taken
    assert bs.stale["bsr"] >= 2 and bs.stale["relay"] >= 1
    # AND the run is the direct engine's, event for event and frame for frame
    direct = run_scenario(CFG, engine="direct", policy=ExpertPolicy(), trace=True)
    assert bs.trace == direct.trace
    assert bs.frames == direct.frames
