"""The UE node's answers do not depend on the order its polls (from the BS) and grants (from
the UAV) arrive in: each carries a causal fence (a poll the grants before it, a grant the polls
up to it), and the UE holds a record until it is passed. Records of another attempt are never
acted on."""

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
    node._send_arrivals = lambda data: sent.append(("arrivals", data))
    return node


def test_polls_and_grants_in_any_order_give_the_same_answers(context: object) -> None:
    poll = RecordCodec(topics.Record(topics.poll_topic(1), topics.POLL_FIELDS)).packer()
    grant = RecordCodec(topics.Record(topics.grant_topic(1), topics.GRANT_FIELDS)).packer()
    # run 0 attempt 1: poll 0 (the frame's packets), grants 1..3, poll 5 (telemetry) after
    # those 3 grants, grant 5 after 2 polls, poll 6 after 4 grants
    polls = [poll(0, 1, 0, 5, 5.05, 1, 1.0, 3), poll(0, 1, 0, 6, 5.06, 1, 0.0, 4)]
    grants = [grant(0, 1, 0, e, 5.0 + e * 0.01, 1, 2, 0, p)
              for e, p in ((1, 1), (2, 1), (3, 1), (5, 2))]
    in_order: list[tuple[str, bytes]] = []
    swapped: list[tuple[str, bytes]] = []
    a, b = _ue(context, in_order), _ue(context, swapped)
    try:
        for node in (a, b):
            node.on_poll(poll(0, 1, 0, 0, 5.0, 1, 0.0, 0))
        assert a.model.queue and a.model.next_arrival > 5.06   # not due before t = 5.06
        # GIVEN one UE that gets every record in causal order
        for data in (*grants[:3], polls[0], grants[3], polls[1]):
            (a.on_grant if data in grants else a.on_poll)(data)
        # WHEN the other gets both polls before any grant (each writer's records in order)
        b.on_poll(polls[0])
        b.on_poll(polls[1])
        assert [k for k, _ in swapped].count("bsr") == 1   # held: 3 grants are due first
        for data in grants:
            b.on_grant(data)
        # THEN both publish the same BSR, uplink, pose and arrivals bytes, in the same order
        assert in_order == swapped
        unpack = RecordCodec(topics.Record(topics.bsr_topic(1), topics.BSR_FIELDS)).unpacker(
            ("event", "queue_length"))
        bsrs = [unpack(d) for k, d in swapped if k == "bsr"]
        assert [e for e, _ in bsrs] == [0, 5, 6]
        assert bsrs[1][1] == bsrs[0][1] - 3   # three packets served before event 5
        assert bsrs[2][1] == len(b.model.queue) == bsrs[0][1] - 4
        # AND the frame's first poll announced every packet of the frame, in order
        arrivals = RecordCodec(topics.Record(topics.arrivals_topic(1), topics.ARRIVALS_FIELDS)
                               ).unpacker(("first", "count", "total"))
        chunks = [arrivals(d) for k, d in swapped if k == "arrivals"]
        total = chunks[0][2]
        assert total == 220 and sum(c for _, c, _ in chunks) == total
        assert [f for f, _, _ in chunks] == list(range(0, 220, topics.ARRIVALS_SLOTS))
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
        ue.on_poll(poll(0, 1, 0, 0, 5.0, 1, 0.0, 0))
        ue.on_poll(poll(0, 2, 0, 0, 5.0, 1, 0.0, 0))
        fresh = list(ue.model.queue)
        assert fresh and ue.attempt == 2
        before = len(sent)
        # WHEN attempt 1's records arrive late: a grant, a mid-run poll, its first poll again
        ue.on_grant(grant(0, 1, 0, 1, 5.01, 1, 2, 0, 1))
        ue.on_poll(poll(0, 1, 0, 2, 5.02, 1, 0.0, 1))
        ue.on_poll(poll(0, 1, 0, 0, 5.0, 1, 0.0, 0))
        # THEN none is acted on: nothing sent, the queue untouched, each counted stale
        assert len(sent) == before and list(ue.model.queue) == fresh
        assert ue.attempt == 2 and ue.fence.stale == 3
        # AND a grant of attempt 2 is served
        ue.on_grant(grant(0, 2, 0, 1, 5.01, 1, 2, 0, 1))
        assert [k for k, _ in sent[before:]] == ["uplink"]
        assert len(ue.model.queue) == len(fresh) - 1
        # AND a record of an attempt this process never saw begin is not acted on either
        ue.on_grant(grant(0, 3, 0, 2, 5.02, 1, 2, 0, 1))
        ue.on_poll(poll(0, 3, 0, 3, 5.03, 1, 0.0, 1))
        assert len(sent) == before + 1 and ue.fence.stale == 5
        # AND records of attempt 2 handed again (history given to a reader matched anew): its
        # first poll, and the grant already served, change nothing
        queue = list(ue.model.queue)
        ue.on_poll(poll(0, 2, 0, 0, 5.0, 1, 0.0, 0))
        ue.on_grant(grant(0, 2, 0, 1, 5.01, 1, 2, 0, 1))
        assert len(sent) == before + 1 and list(ue.model.queue) == queue
        assert ue.fence.stale == 7
    finally:
        ue.destroy_node()
