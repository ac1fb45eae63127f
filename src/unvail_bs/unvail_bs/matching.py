"""Whether the BS's graph is matched: every UE and the UAV, and the extra subscribers (a
recorder) on every topic they must take, before a run starts or is re-run."""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

from unvail_ros import topics

__all__ = ["missing_matches", "ReadyWait", "WAIT_LOG_S"]

#: Seconds between two lines of the BS saying what it still waits for at start-up.
WAIT_LOG_S = 5.0


class ReadyWait:
    """The BS's start-up wait (``discovery_timeout``): while the graph is not matched, a line
    every ``WAIT_LOG_S`` seconds says what is missing, so a graph that never gets ready is
    never silent."""

    def __init__(self, logger: Any, timeout: float) -> None:
        self._logger, self._timeout = logger, timeout
        self._started = self._logged = time.monotonic()

    def waited(self) -> float:
        return time.monotonic() - self._started

    def expired(self, missing: Sequence[str]) -> bool:
        """Whether the wait is over (``discovery_timeout`` passed), ``missing`` being what is
        not matched yet; logs it every ``WAIT_LOG_S`` seconds."""
        now = time.monotonic()
        if now - self._logged >= WAIT_LOG_S and now - self._started < self._timeout:
            self._logged = now
            more = f" and {len(missing) - 3} more" if len(missing) > 3 else ""
            self._logger.info(f"waiting for the graph ({now - self._started:.0f} s of "
                              f"discovery_timeout {self._timeout:g} s): "
                              f"{'; '.join(missing[:3])}{more}")
        return now - self._started > self._timeout


def missing_matches(node: Any, *, ue_count: int, extra: int, poll_pubs: Sequence[Any],
                    x2_pub: Any, bsr_subs: Sequence[Any], relay_sub: Any) -> list[str]:
    """What is not matched yet, one line each (empty when the graph is ready)."""
    missing = []
    for i, pub in enumerate(poll_pubs):
        if pub.get_subscription_count() < 1 + extra:
            missing.append(f"{topics.poll_topic(i)}: UE {i} not subscribed")
    if x2_pub.get_subscription_count() < 1 + extra:
        missing.append(f"{topics.X2}: no UAV subscribed")
    for i, sub in enumerate(bsr_subs):
        if sub.get_publisher_count() < 1:
            missing.append(f"{topics.bsr_topic(i)}: UE {i} not publishing")
    for i in range(ue_count):
        name = topics.arrivals_topic(i)
        if node.count_publishers(name) < 1 or node.count_subscribers(name) < 1 + extra:
            missing.append(f"{name}: not matched")
    if relay_sub.get_publisher_count() < 1:
        missing.append(f"{topics.RELAY}: no UAV publishing")
    for i in range(ue_count):
        for name in (topics.grant_topic(i), topics.uplink_topic(i)):
            if node.count_publishers(name) < 1 or node.count_subscribers(name) < 1 + extra:
                missing.append(f"{name}: not matched")
    if extra:
        watched = [topics.CLOCK, topics.RELAY, topics.FRAME_METRICS, topics.UAV_POSE,
                   topics.UAV_BATTERY, topics.SCENE, topics.DIAGNOSTICS]
        for i in range(ue_count):
            watched += [topics.bsr_topic(i), topics.ue_pose_topic(i)]
        if node.count_publishers(topics.UAV_DECISION):
            # a UAV flown by a person (policy human): who decided each event goes to the bag
            # from the first event on (the UAV creates this writer before its heartbeat's,
            # so it is known here before the UAV counts as alive)
            watched.append(topics.UAV_DECISION)
        for name in watched:
            # The BS's own subscriptions count too (BSR, relay): add them.
            own = 1 if name == topics.RELAY or name.endswith("/bsr") else 0
            if node.count_subscribers(name) < extra + own:
                missing.append(f"{name}: {extra} extra subscriber(s) missing")
    return missing
