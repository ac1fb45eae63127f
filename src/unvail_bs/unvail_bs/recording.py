"""The recorder's confirmation that it holds a run, before the BS ends it (docs/faults.md).

The recorder node (``unvail.bags.recorder_node``) publishes on ``/recorder/progress`` how many
events of the attempt it records it holds from event 0 on, and whether it lost one. The BS
ends a run only once its recorder holds every event of the run's last attempt, so a graph that
exits 0 has a complete bag; a gap is a detected fault (the run is re-run). A recorder that
does not publish progress (a foreign one, or one of other topics) is not waited for.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from unvail_ros import topics
from unvail_ros.codec import RecordCodec
from unvail_ros.qos import PROGRESS_QOS

__all__ = ["RecorderConfirmation"]


class RecorderConfirmation:
    """``/recorder/progress`` as the BS reads it. ``pending``: the end reason of a run whose
    last relay is in, while the BS waits for the recorder to hold all of it."""

    def __init__(self, node: Any, *, seen: Callable[[], bool], held: Callable[[], bool],
                 on_gap: Callable[[str], None], on_recorded: Callable[[str], None],
                 expected: bool = False) -> None:
        self._seen, self._held, self._expected = seen, held, expected
        self._on_gap, self._on_recorded = on_gap, on_recorded
        self._unpack = RecordCodec(topics.Record(topics.RECORDER_PROGRESS,
                                                 topics.PROGRESS_FIELDS)).unpacker()
        self._sub = node.create_subscription(
            topics.msg_class(topics.FLOAT64_MULTI_ARRAY), topics.RECORDER_PROGRESS,
            self.on_progress, PROGRESS_QOS, raw=True)
        self.pending: str | None = None
        self._attempt = (-1.0, -1.0)   # (run, attempt) in progress
        self._events = 0               # events of the run whose end is pending
        self._recorded = 0.0           # events of the attempt it holds, as it last said

    def watched(self) -> bool:
        """Whether each run ends only once the recorder holds all of it: always when the BS
        expects a recorder (its ``recorder`` parameter: it waited for it before the first
        event, and a recorder lost later holds the graph like any node); else once its
        liveliness was seen and it tells what it holds (a recorder the BS was not told of is
        waited for only if it was seen in time)."""
        return self._expected or (self._seen() and self._sub.get_publisher_count() > 0)

    def missing(self) -> list[str]:
        """What of an expected recorder is not seen yet (start-up)."""
        out = []
        if not self._seen():
            out.append(f"{topics.RECORDER_ALIVE}: the recorder not alive yet")
        if self._sub.get_publisher_count() == 0:
            out.append(f"{topics.RECORDER_PROGRESS}: no writer yet (the recorder)")
        return out

    def begin(self, run: int, attempt: int) -> None:
        """An attempt begins: nothing of it is held yet."""
        self._attempt, self._recorded, self.pending = (float(run), float(attempt)), 0.0, None

    def wait(self, reason: str, events: int) -> None:
        """The run's last relay is in (``events`` events): end it (``on_recorded(reason)``)
        once the recorder holds them, perhaps at once."""
        self.pending, self._events = reason, events
        self._check()

    def on_progress(self, data: bytes) -> None:
        try:
            run, attempt, x2, relay, gap = self._unpack(data)
        except Exception:   # not this record (a foreign publisher): nothing to take
            return
        if (run, attempt) != self._attempt or self._held():
            return   # of another attempt or run, or the graph is held (a re-run comes)
        if gap:
            self._on_gap(f"the recorder lost records of this attempt (it holds {x2:g} X2 and "
                         f"{relay:g} relay records from event 0 on)")
            return
        self._recorded = min(x2, relay)
        self._check()

    def _check(self) -> None:
        reason = self.pending
        if reason is not None and self._recorded >= self._events:
            self.pending = None
            self._on_recorded(reason)
