"""Stale and wrong answers fed to the BS by hand, in the in-process graph (docs/faults.md).

A UE and the UAV are subclassed so that, at chosen events, they publish on their own raw
writers (one writer per topic: DDS keeps its order) records that are stale (an older attempt,
another event) before the real answer, or wrong (the right index, contents that cannot be
right) instead of it. The BS must refuse every stale one and detect every wrong one (hold,
re-run as the next attempt), never take one: the run then equals the direct engine's. The
BSRs and uplinks are checks the BS does not wait for (``unvail_bs.mirror``): a wrong one is
detected whenever it comes, and named by its own event.
"""

from __future__ import annotations

from typing import Any

import pytest

from unvail.runs.runner import _parameters, run_scenario
from unvail_model import PAPER, ExpertPolicy
from unvail_ros import topics
from unvail_ros.codec import RecordCodec

pytestmark = pytest.mark.ros

CFG = PAPER.replace(runs=1, frames=3, events_per_frame=200, seed=21)
# attempt 1: a wrong BSR -> attempt 2: a wrong relay -> attempt 3: a wrong uplink -> attempt
# 4, the one that counts: stale BSRs and a stale relay (of attempt 3)
WRONG_BSR_EVENT, WRONG_RELAY_EVENT, WRONG_UPLINK_EVENT = 400, 100, 300
STALE_BSR_EVENT, STALE_RELAY_EVENT = 200, 450
UE = 2


def _nodes(context: Any) -> tuple[Any, Any, list[Any]]:
    from unvail_bs.bs_node import BsNode
    from unvail_uav.uav_node import UavNode
    from unvail_ue.ue_node import UeNode

    class ForgingUe(UeNode):
        """UE ``UE``: in attempt 1, a wrong BSR instead of the real one at WRONG_BSR_EVENT's
        poll (``generated`` one frame short); in attempt 3, a wrong uplink (another service
        demand) at its first grant from WRONG_UPLINK_EVENT on; in attempt 4, stale BSRs
        before the real one at STALE_BSR_EVENT's (of attempt 3, then of the next event)."""

        forged_uplink_event = -1
        _unpack_bsr_all = staticmethod(RecordCodec(topics.Record(
            topics.bsr_topic(UE), topics.BSR_FIELDS)).unpacker())
        _unpack_uplink_all = staticmethod(RecordCodec(topics.Record(
            topics.uplink_topic(UE), topics.UPLINK_FIELDS)).unpacker())

        def _poll(self, v: tuple[float, ...]) -> None:
            run, attempt, event = v[0], v[1], v[3]
            send = self._send_bsr
            if (attempt, event) == (1, WRONG_BSR_EVENT):
                def forge(data: bytes) -> None:
                    values = list(self._unpack_bsr_all(data))
                    values[8] -= self.scenario.packets_per_frame
                    send(self._pack_bsr(*values))
                self._send_bsr = forge
            elif (attempt, event) == (4, STALE_BSR_EVENT):
                def stale(data: bytes) -> None:
                    values = list(self._unpack_bsr_all(data))
                    values[6] += 1   # plausible: one packet more than the real queue
                    send(self._pack_bsr(*[run, 3.0, *values[2:]]))
                    send(self._pack_bsr(*[*values[:3], event + 1, *values[4:]]))
                    send(data)
                self._send_bsr = stale
            try:
                super()._poll(v)
            finally:
                self._send_bsr = send

        def _grant(self, v: tuple[float, ...]) -> None:
            send = self._send_uplink
            if v[1] == 3 and v[3] >= WRONG_UPLINK_EVENT and self.forged_uplink_event < 0 \
                    and self.model is not None and self.model.queue:
                self.forged_uplink_event = int(v[3])

                def forge(data: bytes) -> None:
                    values = list(self._unpack_uplink_all(data))
                    values[7] *= 1.5   # another service demand than the packet's
                    send(self._pack_uplink(*values))
                self._send_uplink = forge
            try:
                super()._grant(v)
            finally:
                self._send_uplink = send

    class ForgingUav(UavNode):
        """In attempt 2, instead of the real relay at WRONG_RELAY_EVENT, one that says a
        packet was delivered from a buffer the BS knows empty, or none from a full one; in
        attempt 4, one of attempt 3 (aborted) with the right event before the real one at
        STALE_RELAY_EVENT."""

        def __init__(self, **kw: Any) -> None:
            super().__init__(**kw)
            send = self._send_relay
            unpack = RecordCodec(topics.Record(topics.RELAY, topics.RELAY_FIELDS)).unpacker()

            def relay(data: bytes) -> None:
                values = list(unpack(data))
                if (values[1], values[3]) == (2, WRONG_RELAY_EVENT):
                    values[11] = 1.0 - values[11]   # a packet from nowhere, or lost
                    values[12] = max(values[12], 1e-3)
                    send(self._pack_relay(*values))
                    return
                if (values[1], values[3]) == (4, STALE_RELAY_EVENT):
                    # of the aborted attempt, and plausible: another service time
                    send(self._pack_relay(*[values[0], 3.0, *values[2:13], 99.0,
                                            *values[14:]]))
                send(data)
            self._send_relay = relay

    bs = BsNode(context=context, parameter_overrides=_parameters(CFG))
    uav = ForgingUav(context=context, policy=ExpertPolicy(),
                     parameter_overrides=_parameters(CFG))
    ues = [(ForgingUe if i == UE else UeNode)(
        node_name=f"ue_{i}", context=context, parameter_overrides=_parameters(CFG, ue_id=i))
        for i in range(CFG.ue_count)]
    return bs, uav, ues


def _run(context: Any, bs: Any, uav: Any, ues: list[Any]) -> None:
    """Run the in-process graph until the BS is done, tracing its events; then destroy it."""
    from rclpy.experimental import EventsExecutor

    from unvail_ros.node_main import spin_until_done

    bs.trace = []
    executor = EventsExecutor(context=context)
    try:
        for n in (bs, uav, *ues):
            executor.add_node(n)
        spin_until_done(executor, bs.done)
    finally:
        executor.shutdown()
        for n in (bs, uav, *ues):
            n.destroy_node()


def _graph_with(context: Any, cfg: Any, ue_class: type, **bs_overrides: Any
                ) -> tuple[Any, Any, list[Any]]:
    """The BS, the UAV and the UEs of ``cfg``, UE ``UE`` of ``ue_class``."""
    from unvail_bs.bs_node import BsNode
    from unvail_uav.uav_node import UavNode
    from unvail_ue.ue_node import UeNode

    bs = BsNode(context=context, parameter_overrides=_parameters(cfg, **bs_overrides))
    uav = UavNode(context=context, policy=ExpertPolicy(), parameter_overrides=_parameters(cfg))
    ues = [(ue_class if i == UE else UeNode)(
        node_name=f"ue_{i}", context=context, parameter_overrides=_parameters(cfg, ue_id=i))
        for i in range(cfg.ue_count)]
    return bs, uav, ues


def test_stale_answers_are_refused_and_wrong_ones_detected(context: Any) -> None:


    # GIVEN the in-process graph with a UE and a UAV that forge answers at chosen events
    bs, uav, ues = _nodes(context)
    # WHEN it runs
    _run(context, bs, uav, ues)
    # THEN both wrong answers were detected where they were given, each made a new attempt
    kinds = [(k, node, where) for k, node, _, where in bs._watch.detected]
    up = ues[UE].forged_uplink_event
    assert up >= WRONG_UPLINK_EVENT
    assert kinds == [
        ("inconsistent", f"ue_{UE}", f"run 0 attempt 1 frame 2 event {WRONG_BSR_EVENT}"),
        ("inconsistent", "uav", f"run 0 attempt 2 frame 0 event {WRONG_RELAY_EVENT}"),
        ("inconsistent", f"ue_{UE}", f"run 0 attempt 3 frame {up // 200} event {up}")]
    assert bs.exit_code == 0 and bs.failure is None
    assert [s.attempts for s in bs.statuses] == [4]
    # AND every stale answer was refused: two BSRs and one relay at least (more may be late
    # answers of the aborted attempts), none taken
    assert bs.stale["bsr"] >= 2 and bs.stale["relay"] >= 1
    # AND the run is the direct engine's, event for event and frame for frame
    direct = run_scenario(CFG, engine="direct", policy=ExpertPolicy(), trace=True)
    assert bs.trace == direct.trace
    assert bs.frames == direct.frames


def test_an_uplink_for_a_grant_never_sent_is_detected(context: Any) -> None:

    from unvail_ue.ue_node import UeNode

    cfg = CFG.replace(frames=2)
    forged_at = 250   # the first poll of UE ``UE`` from this event on, in attempt 1

    class StrayUplinkUe(UeNode):
        """Answers one poll of attempt 1 with its BSR and an uplink, as if it had a grant."""

        stray_event = -1

        def _poll(self, v: tuple[float, ...]) -> None:
            super()._poll(v)
            if v[1] == 1 and v[3] >= forged_at and self.stray_event < 0:
                self.stray_event = int(v[3])
                self._send_uplink(self._pack_uplink(v[0], v[1], v[2], v[3], v[4], self.ue_id,
                                                    1.0, 12345.0))

    # GIVEN the in-process graph with a UE that sends an uplink no grant asked for
    bs, uav, ues = _graph_with(context, cfg, StrayUplinkUe)
    # WHEN it runs
    _run(context, bs, uav, ues)
    # THEN the stray uplink was detected, named by its own event, and the run re-run once
    stray = ues[UE].stray_event
    assert stray >= forged_at
    where = f"run 0 attempt 1 frame {stray // cfg.events_per_frame} event {stray}"
    assert [(k, node, w) for k, node, _, w in bs._watch.detected] == [
        ("inconsistent", f"ue_{UE}", where)]
    assert bs.exit_code == 0 and [s.attempts for s in bs.statuses] == [2]
    # AND the run is the direct engine's
    direct = run_scenario(cfg, engine="direct", policy=ExpertPolicy(), trace=True)
    assert bs.trace == direct.trace and bs.frames == direct.frames


def test_an_alive_ue_that_does_not_answer_makes_the_bs_re_run(context: Any) -> None:

    from unvail_ue.ue_node import UeNode

    cfg = CFG.replace(frames=2)

    class SilentUe(UeNode):
        """In attempt 1, says nothing of frame 1's packets (as if its announcement were lost
        on the way); its heartbeats go on."""

        silenced = 0

        def _announce(self, run_f: float, attempt: float, frame_f: float, event_f: float,
                      t: float, model: Any) -> None:
            if (attempt, frame_f) == (1.0, 1.0):
                self.silenced += 1
                return
            super()._announce(run_f, attempt, frame_f, event_f, t, model)

    # GIVEN the in-process graph with a UE whose frame-1 announcement never comes, and short
    # timeouts (an answer is due within 0.3 s; the BS waits 0.5 s more)
    bs, uav, ues = _graph_with(context, cfg, SilentUe, response_timeout=0.3,
                               rejoin_timeout=0.5)
    # WHEN it runs
    _run(context, bs, uav, ues)
    # THEN the stall was detected, named by the UE and its topic, and the run re-run once
    assert ues[UE].silenced == 1
    where = f"run 0 attempt 1 frame 1 event {cfg.events_per_frame}"
    assert [(k, node, topic, w) for k, node, topic, w in bs._watch.detected] == [
        ("stalled", f"ue_{UE}", topics.arrivals_topic(UE), where)]
    assert bs.exit_code == 0 and [s.attempts for s in bs.statuses] == [2]
    # AND the run is the direct engine's
    direct = run_scenario(cfg, engine="direct", policy=ExpertPolicy(), trace=True)
    assert bs.trace == direct.trace and bs.frames == direct.frames
