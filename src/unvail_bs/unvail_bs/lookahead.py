"""The BS's side of the lookahead (``unvail_bs.mirror``): each event's polls and X2, each
frame's arrivals (awaited: the X2 of a frame's first event waits for them), and the BSRs and
uplinks, which are checks against the mirror whenever they come, never waited for. It counts
the sequential cross-process hops the lockstep waits for (``hops``: 2 an event, X2 and relay,
and 2 more, poll and arrivals, at a frame's first event), which ``summary.json`` reports.
A mixin of ``BsNode``, kept apart because the BS module is long."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from unvail_model.clock import ros_time_ns
from unvail_ros import topics

from .mirror import Mismatch, UeMirror

__all__ = ["Lookahead"]


class Lookahead:
    """The per-event publishing and the arrivals, BSR and uplink callbacks of ``BsNode``
    (which has every attribute used here)."""

    #: sequential cross-process hops waited for, and events published, in the session
    hops = 0
    events_published = 0

    _mirrors: list[UeMirror]
    _queue: list[float]
    _heads: list[float]
    _polls: list[float]
    _early_uplink: bool
    _sectors: list[float]
    _answered: list[bool]
    _ue_dropped: list[float]
    _index: tuple[int, int, int, int, float]
    _dropped: float
    _waiting: int
    settling: str | None
    stale: dict[str, int]
    n: int
    _watch: Any
    _send_x2: Callable[[bytes], None]
    _pack_x2: Callable[..., bytes]
    _unpack_arrivals: Callable[[bytes], tuple[float, ...]]
    _unpack_bsr: Callable[[bytes], tuple[float, ...]]
    _unpack_uplink: Callable[[bytes], tuple[float, ...]]
    _event_clock: Any
    _attempts: int
    _span: int
    _epf: int
    telemetry_period: int
    _set_clock: Any   # a unvail_ros.sim_time.ClockSetter
    clock_out: Callable[[int, int], None]
    _pack_poll: Callable[..., bytes]
    _send_poll: list[Callable[[bytes], None]]

    def _publish_event(self) -> None:
        c = self._event_clock
        assert c is not None
        run, event, t = c.run, c.event, c.time
        frame = event // self._epf
        attempt = self._attempts
        self._index = (run, attempt, frame, event, t)
        ns = ros_time_ns(run, t, self._span)
        self._set_clock(ns)
        self.clock_out(event, ns)
        period = self.telemetry_period
        report_pose = 1.0 if period and event % period == 0 else 0.0
        pack, send, mirrors = self._pack_poll, self._send_poll, self._mirrors
        self.events_published += 1
        if event % self._epf == 0:
            self.hops += 4   # poll, arrivals, X2, relay
            # The UEs generate the frame's packets: every UE is polled, and the X2 waits
            # for every UE's announcement of them (on_arrivals).
            self._dropped = 0.0
            self._waiting = self.n
            polls = self._polls
            for i, m in enumerate(mirrors):
                self._answered[i] = False
                m.await_arrivals(float(frame))
                granted = m.grants
                m.poll(event, t, known=False)
                polls[i] = m.polls
                send[i](pack(run, attempt, frame, event, t, i, report_pose, granted))
            return
        # The mirror knows every buffer: poll the UEs a packet reached (and every UE at a
        # telemetry event, for its position); their BSRs are checked as they come.
        dropped = 0
        queue, heads, polls = self._queue, self._heads, self._polls
        for i, m in enumerate(mirrors):
            if report_pose or m.model.next_arrival < t:   # m.due(t), inlined
                granted = m.grants
                drops = m.poll(event, t)
                if drops:
                    dropped += drops
                    self._ue_dropped[i] += drops
                q = m.model.queue
                queue[i], heads[i], polls[i] = float(len(q)), q[0] if q else 0.0, m.polls
                send[i](pack(run, attempt, frame, event, t, i, report_pose, granted))
        self._dropped = float(dropped)
        self._waiting = 0
        self.hops += 2   # X2, relay
        self._send_current_x2()

    def _inconsistent(self, key: str, topic: str, detail: str,
                      event: int | None = None) -> None: ...
    def _end_run(self, reason: str, recorded: bool = False, checked: bool = False) -> None: ...

    def _send_current_x2(self) -> None:
        # _queue, _heads and _polls follow the mirrors (kept where they change: the polls,
        # the announcements, the relays)
        self._send_x2(self._pack_x2(*self._index, self.n, *self._queue, *self._sectors,
                                    self._dropped, *self._heads, *self._polls))

    def _make_arrivals_cb(self, i: int) -> Callable[[bytes], None]:
        unpack, mirror, slots = self._unpack_arrivals, self._mirrors[i], topics.ARRIVALS_SLOTS
        restarted, key, stale = self._watch.restarted, f"ue_{i}", self.stale

        def on_arrivals(data: bytes) -> None:
            v = unpack(data)
            index = self._index
            if v[3] != index[3] or v[1] != index[1] or v[0] != index[0] or self._answered[i]:
                stale["arrivals"] += 1   # of an aborted attempt, another event, or repeated
                return
            if restarted(key):   # of a new process: the graph is held
                return
            sector, first, count, total = v[6], v[7], v[8], v[9]
            try:
                if not mirror.arrivals(v[3], sector, first, count, total,
                                       v[10:10 + slots], v[10 + slots:10 + 2 * slots]):
                    return
                drops = mirror.announced(v[3], v[4])
            except Mismatch as err:
                self._inconsistent(key, topics.arrivals_topic(i), str(err), err.event)
                return
            self._sectors[i] = sector
            q = mirror.model.queue
            self._queue[i], self._heads[i] = float(len(q)), q[0] if q else 0.0
            self._answered[i] = True
            self._dropped += drops
            self._ue_dropped[i] += drops
            self._waiting -= 1
            if self._waiting == 0:
                self._send_current_x2()
        return on_arrivals

    def _make_bsr_cb(self, i: int) -> Callable[[bytes], None]:
        return self._answer_cb(i, "bsr", topics.bsr_topic(i), self._unpack_bsr)

    def _make_uplink_cb(self, i: int) -> Callable[[bytes], None]:
        return self._answer_cb(i, "uplink", topics.uplink_topic(i), self._unpack_uplink)

    def _answer_cb(self, i: int, kind: str, topic: str,
                   unpack: Callable[[bytes], tuple[float, ...]]) -> Callable[[bytes], None]:
        """A BSR or an uplink of UE ``i`` (``unpack``: run, attempt, event, then the values
        checked): a check against the mirror (``unvail_bs.mirror``), whenever it comes; never
        waited for."""
        restarted, key, stale = self._watch.restarted, f"ue_{i}", self.stale
        uplink = kind == "uplink"
        answers = self._mirrors[i].uplink if uplink else self._mirrors[i].bsr

        def on_answer(data: bytes) -> None:
            v = unpack(data)
            index = self._index
            event_f = v[2]
            if v[1] != index[1] or v[0] != index[0] or event_f > index[3]:
                stale[kind] += 1   # of an aborted attempt (late, or history it is handed)
                return
            if restarted(key):   # of a new process: the graph is held
                return
            try:
                answers.answer(event_f, v[3:])
            except Mismatch as err:
                self._inconsistent(key, topic, str(err), err.event)
                return
            if uplink and answers.early:
                self._early_uplink = True   # before its relay: on_relay checks whose it is
            if self.settling is not None and not self.unconfirmed():
                self._end_run(self.settling, checked=True)
        return on_answer

    def unconfirmed(self) -> int:
        """Answers of the current attempt (BSRs, uplinks) not in, or not checked, yet."""
        return sum(m.unconfirmed() for m in self._mirrors)
