"""The BS's mirror of the UEs, and the checks of what the UEs answer against it (ROS-free).

At a frame's first event every UE announces the packets it has generated that have not arrived
yet (``/ue_<i>/arrivals``: arrival times and service demands). From then on the BS knows every
UE's queue at every event without asking: a ``UeModel`` per UE follows the announcement
(``UeModel.follow``), enqueues the packets that arrived before each event's time (tail drops
included) and loses its head packet when the UAV's relay says it was served. So the X2 goes
out at once, with every queue and every head packet's service demand, and the UAV relays at
once: an event is two sequential hops (X2, relay), a frame's first event four (poll,
arrivals, X2, relay).

The UEs still answer every poll with a BSR and every grant with an uplink; these are
**checks**, not waits. Each answer is compared with what the mirror says it must be, whenever
it comes (before or after the BS has gone on), and a run ends only once every answer of it has
come and agreed (``unconfirmed``). An answer that disagrees is a detected fault
(``Mismatch``: the BS holds and re-runs, docs/faults.md). A BSR or uplink of another attempt
is stale (the BS's callbacks fence those by the record's index before they get here).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

from unvail_model.config import ScenarioConfig
from unvail_model.ue import UeModel

__all__ = ["UeMirror", "Mismatch", "BSR_CHECKED", "UPLINK_CHECKED"]

#: What a BSR must say, after its ``event``: queue_length, dropped, generated, sector,
#: next_arrival.
BSR_CHECKED = ("queue_length", "dropped", "generated", "sector", "next_arrival")
#: What an uplink must say: has_packet, service_demand.
UPLINK_CHECKED = ("has_packet", "service_demand")


class Mismatch(Exception):
    """An answer of a UE that cannot be right: ``topic`` kind (``bsr``, ``uplink``,
    ``arrivals``) and what differs."""

    def __init__(self, kind: str, event: int, detail: str) -> None:
        super().__init__(f"{kind} of event {event}: {detail}")
        self.kind, self.event, self.detail = kind, event, detail


@dataclass
class _Answers:
    """One kind of answer of one UE: what the BS expects, by event, in the order it asked,
    and answers that came before their expectation was known."""

    kind: str
    names: tuple[str, ...]
    expected: deque[tuple[float, tuple[float, ...] | None]] = field(default_factory=deque)
    early: dict[float, tuple[float, ...]] = field(default_factory=dict)
    checked: float = -1.0   # the last event whose answer agreed
    stale: int = 0

    def expect(self, event: float, values: tuple[float, ...] | None) -> None:
        """An answer of ``event`` is due; ``values`` None: not known yet (``settle``)."""
        early = self.early
        if not early:   # the usual case: no answer came before it was asked for
            self.expected.append((event, values))
            return
        if min(early) < event:   # an answer to nothing asked
            e = min(self.early)
            raise Mismatch(self.kind, int(e), f"an answer of event {e:g}, which asked for "
                                              "none of this UE")
        self.expected.append((event, values))
        if values is not None and event in self.early:
            self._compare(event, values, self.early.pop(event))
            self.expected.pop()

    def settle(self, event: float, values: tuple[float, ...]) -> None:
        """What the answer of ``event`` (expected with ``None``) must be, now known."""
        for j, (e, v) in enumerate(self.expected):
            if e == event and v is None:
                if event in self.early:
                    del self.expected[j]
                    self._compare(event, values, self.early.pop(event))
                else:
                    self.expected[j] = (event, values)
                return
        raise AssertionError(f"no answer of event {event} was due")

    def answer(self, event: float, got: tuple[float, ...]) -> None:
        """An answer came (of this UE's current attempt)."""
        expected = self.expected
        if expected:   # the usual case first: the answer the BS asked for first, known
            e, want = expected[0]
            if e == event and want is not None and event > self.checked:
                expected.popleft()
                if got != want:
                    self._compare(event, want, got)
                self.checked = event
                return
        if event <= self.checked or event in self.early:
            self.stale += 1   # handed again (a reader matched anew is given history)
            return
        for j, (e, v) in enumerate(self.expected):
            if e == event:
                if v is None:   # its expectation is not known yet
                    self.early[event] = got
                else:
                    del self.expected[j]
                    self._compare(event, v, got)
                return
        # not asked for yet: the BS asks later (an uplink before its relay), or never (a
        # mismatch found when that event's expectation comes, or at the run's end)
        self.early[event] = got

    def _compare(self, event: float, want: tuple[float, ...], got: tuple[float, ...]) -> None:
        if got != want:
            diff = ", ".join(f"{n} {g!r} (expected {w!r})"
                             for n, g, w in zip(self.names, got, want, strict=True) if g != w)
            raise Mismatch(self.kind, int(event), diff)
        self.checked = max(self.checked, event)

    def unconfirmed(self) -> int:
        return len(self.expected) + len(self.early)

    def clear(self) -> None:
        self.expected.clear()
        self.early.clear()
        self.checked = -1.0


class UeMirror:
    """The BS's mirror of one UE for one attempt of a run: its queue (a ``UeModel`` that
    follows the UE's announcements) and the checks of its BSRs and uplinks."""

    __slots__ = ("ue", "model", "_scenario", "_times", "_demands", "_total", "_frame",
                 "sector", "bsr", "uplink", "grants", "polls")

    def __init__(self, scenario: ScenarioConfig, ue: int) -> None:
        self.ue, self._scenario = ue, scenario
        self.bsr = _Answers("bsr", BSR_CHECKED)
        self.uplink = _Answers("uplink", UPLINK_CHECKED)
        self.start(-1.0)

    def start(self, sector: float) -> None:
        """A new attempt: empty buffer, no announcement, nothing due."""
        s = self._scenario
        self.model = UeModel(ue_id=self.ue, arrival_rate=0.0, sector=int(sector),
                             queue_limit=s.queue_limit, packets_per_frame=s.packets_per_frame,
                             service_rate=s.service_rate, rng=None)
        self.sector = sector
        self._times: list[float] = []
        self._demands: list[float] = []
        self._total, self._frame = -1, -1.0
        self.bsr.clear()
        self.uplink.clear()
        self.grants = 0.0   # grants of this attempt before the current event (the polls' fence)
        self.polls = 0.0    # polls of this attempt up to the current event (the grants' fence)

    # -- a frame's announcement ---------------------------------------------------------------
    def await_arrivals(self, frame: float) -> None:
        self._times, self._demands, self._total, self._frame = [], [], -1, frame

    def arrivals(self, event: float, sector: float, first: float, count: float, total: float,
                 times: tuple[float, ...], demands: tuple[float, ...]) -> bool:
        """One ``/ue_<i>/arrivals`` record of the frame awaited; ``True`` once the whole
        announcement is in (the mirror then follows it). Raises ``Mismatch`` for a record
        that does not continue the announcement."""
        n = int(count)
        if first != len(self._times) or (self._total >= 0 and total != self._total) or \
                not 0 <= n <= len(times) or len(self._times) + n > total or \
                (event != 0 and sector != self.sector):
            raise Mismatch("arrivals", int(event),
                           f"record of packets {first:g}..{first + count - 1:g} of {total:g} "
                           f"in sector {sector:g}; the BS had {len(self._times)} of "
                           f"{self._total if self._total >= 0 else total:g}, sector "
                           f"{self.sector:g}")
        self._total = int(total)
        self._times.extend(times[:n])
        self._demands.extend(demands[:n])
        if len(self._times) < self._total:
            return False
        self.sector = sector
        self.model.sector = int(sector)
        self.model.follow(int(self._frame), self._times, self._demands)
        return True

    # -- each event -----------------------------------------------------------------------------
    def due(self, t: float) -> bool:
        """Whether a packet arrived before ``t`` that the mirror has not enqueued: the BS
        polls the UE at such an event (its BSR then reports the arrival)."""
        return self.model.next_arrival < t

    def poll(self, event: float, t: float, known: bool = True) -> int:
        """The BS polls the UE at ``event`` (time ``t``): the mirror takes the arrivals before
        ``t``; returns the drops. ``known`` False: a frame's first event, before the
        announcement is in (``announced`` then settles the BSR's expectation)."""
        self.polls += 1.0
        if not known:
            self.bsr.expect(event, None)
            return 0
        drops = self.model.advance_to(t)
        self.bsr.expect(event, self._bsr_values(drops))
        return drops

    def announced(self, event: float, t: float) -> int:
        """The frame's announcement is in (after ``arrivals`` returned ``True``): the arrivals
        before ``t``; returns the drops."""
        drops = self.model.advance_to(t)
        self.bsr.settle(event, self._bsr_values(drops))
        return drops

    def _bsr_values(self, drops: int) -> tuple[float, ...]:
        m = self.model
        return (float(len(m.queue)), float(drops), float(m.generated), self.sector,
                m.next_arrival)

    def served(self, event: float, delivered: bool) -> float:
        """The UAV's relay of ``event`` served this UE (``delivered``: its head packet);
        returns that packet's service demand (0.0 if none)."""
        demand = self.model.serve() if delivered else None
        self.grants += 1.0
        self.uplink.expect(event, (1.0, demand) if demand is not None else (0.0, 0.0))
        return demand or 0.0

    @property
    def queue_length(self) -> float:
        return float(len(self.model.queue))

    @property
    def head_demand(self) -> float:
        return self.model.head_demand

    def unconfirmed(self) -> int:
        """Answers of this attempt that have not come, or not been checked, yet."""
        return self.bsr.unconfirmed() + self.uplink.unconfirmed()
