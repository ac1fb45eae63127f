"""The UE node's answers do not depend on the order a poll and a grant of the same event
arrive in: at a telemetry event the BS does not wait for the BSR of a UE whose buffer cannot
have changed, so that event's grant may in principle reach the UE before its poll."""

from __future__ import annotations

import pytest

from unvail_ros import topics
from unvail_ros.codec import RecordCodec

pytestmark = pytest.mark.ros



def _ue(context: object, sent: list[tuple[str, bytes]]) -> object:
    from unvail.runs.runner import _parameters
    from unvail_model import PAPER
    from unvail_ue.ue_node import UeNode

    node = UeNode(node_name="ue_1", context=context,
                  parameter_overrides=_parameters(PAPER, ue_id=1))
    node._send_bsr = lambda data: sent.append(("bsr", data))
    node._send_uplink = lambda data: sent.append(("uplink", data))
    node._send_pose = lambda data: sent.append(("pose", data))
    return node


def test_a_grant_that_overtakes_its_poll_leaves_the_bsr_unchanged(context: object) -> None:
    poll = RecordCodec(topics.Record(topics.poll_topic(1), topics.POLL_FIELDS)).packer()
    grant = RecordCodec(topics.Record(topics.grant_topic(1), topics.GRANT_FIELDS)).packer()
    in_order: list[tuple[str, bytes]] = []
    swapped: list[tuple[str, bytes]] = []
    a, b = _ue(context, in_order), _ue(context, swapped)
    try:
        # GIVEN two UEs at a frame's first event, then granted at events 1..3
        for node in (a, b):
            node.on_poll(poll(0, 1, 0, 0, 5.0, 1, 0.0))
            for e in (1, 2, 3):
                node.on_grant(grant(0, 1, 0, e, 5.0 + e * 0.01, 1, 2, 0))
        assert a.model.queue and a.model.next_arrival > 5.05   # not due at t = 5.05
        # WHEN at telemetry event 5 one gets poll then grant, the other grant then poll
        a.on_poll(poll(0, 1, 0, 5, 5.05, 1, 1.0))
        a.on_grant(grant(0, 1, 0, 5, 5.05, 1, 2, 0))
        b.on_grant(grant(0, 1, 0, 5, 5.05, 1, 2, 0))
        b.on_poll(poll(0, 1, 0, 5, 5.05, 1, 1.0))
        # THEN both publish the same BSR, uplink and pose bytes (the BSR: before the grant)
        assert sorted(in_order) == sorted(swapped)
        unpack = RecordCodec(topics.Record(topics.bsr_topic(1), topics.BSR_FIELDS)).unpacker(
            ("event", "queue_length"))
        bsrs = [unpack(d) for k, d in swapped if k == "bsr"]
        assert bsrs[-1][1] == bsrs[0][1] - 3   # three packets served before event 5
        assert bsrs[-1][1] == len(b.model.queue) + 1   # b's model had served event 5's too
        # AND the next poll, in order, reports the queue after every grant
        for node in (a, b):
            node.on_poll(poll(0, 1, 0, 6, 5.06, 1, 0.0))
        assert in_order[-1] == swapped[-1]
        assert unpack(swapped[-1][1])[1] == len(b.model.queue)
    finally:
        a.destroy_node()
        b.destroy_node()


def test_records_of_an_older_attempt_are_never_acted_on(context: object) -> None:
    # GIVEN a UE in attempt 2 of run 0 (re-run after a fault), after attempt 1's first events
    poll = RecordCodec(topics.Record(topics.poll_topic(1), topics.POLL_FIELDS)).packer()
    grant = RecordCodec(topics.Record(topics.grant_topic(1), topics.GRANT_FIELDS)).packer()
    sent: list[tuple[str, bytes]] = []
    ue = _ue(context, sent)
    try:
        ue.on_poll(poll(0, 1, 0, 0, 5.0, 1, 0.0))
        ue.on_poll(poll(0, 2, 0, 0, 5.0, 1, 0.0))
        fresh = list(ue.model.queue)
        assert fresh and ue.attempt == 2
        before = len(sent)
        # WHEN attempt 1's records arrive late: a grant, a mid-run poll, its first poll again
        ue.on_grant(grant(0, 1, 0, 1, 5.01, 1, 2, 0))
        ue.on_poll(poll(0, 1, 0, 2, 5.02, 1, 0.0))
        ue.on_poll(poll(0, 1, 0, 0, 5.0, 1, 0.0))
        # THEN none is acted on: nothing sent, the queue untouched, each counted stale
        assert len(sent) == before and list(ue.model.queue) == fresh
        assert ue.attempt == 2 and ue.fence.stale == 3
        # AND a grant of attempt 2 is served
        ue.on_grant(grant(0, 2, 0, 1, 5.01, 1, 2, 0))
        assert [k for k, _ in sent[before:]] == ["uplink"]
        assert len(ue.model.queue) == len(fresh) - 1
        # AND a record of an attempt this process never saw begin is not acted on either
        ue.on_grant(grant(0, 3, 0, 2, 5.02, 1, 2, 0))
        ue.on_poll(poll(0, 3, 0, 3, 5.03, 1, 0.0))
        assert len(sent) == before + 1 and ue.fence.stale == 5
        # AND records of attempt 2 handed again (history given to a reader matched anew): its
        # first poll, and the grant already served, change nothing
        queue = list(ue.model.queue)
        ue.on_poll(poll(0, 2, 0, 0, 5.0, 1, 0.0))
        ue.on_grant(grant(0, 2, 0, 1, 5.01, 1, 2, 0))
        assert len(sent) == before + 1 and list(ue.model.queue) == queue
        assert ue.fence.stale == 7
    finally:
        ue.destroy_node()
