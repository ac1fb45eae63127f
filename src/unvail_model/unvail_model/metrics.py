"""Per-frame metrics (SPEC.md, "Metrics"), accumulated as events stream in.

A packet counts in the frame it was delivered or dropped in. ``longest_session`` of a frame is
the longest run of consecutive events of that frame with no switch (sessions are cut at frame
boundaries); ``RunMetrics.longest_session`` is the same over the whole run, uncut.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import NamedTuple

__all__ = ["FrameMetrics", "RunMetrics", "EventRecord", "edt", "FRAME_COLUMNS"]


def edt(packet_length: int, delivered: int, dropped: int, service_time: float,
        energy: float) -> float:
    """Energy/delay throughput ``L * D / ((1 + drops) * T * E)``; 0 when nothing was served."""
    if delivered == 0 or service_time <= 0.0 or energy <= 0.0:
        return 0.0
    return packet_length * delivered / ((1 + dropped) * service_time * energy)


@dataclass(frozen=True)
class FrameMetrics:
    """One row of ``frames.csv``."""

    run: int
    frame: int
    events: int
    delivered: int
    dropped: int
    service_time: float
    energy: float
    edt: float
    switches: int
    longest_session: int
    moves: int
    hovers: int
    battery: float
    end_time: float

    def as_dict(self) -> dict[str, float | int]:
        return asdict(self)


FRAME_COLUMNS = tuple(FrameMetrics.__dataclass_fields__)


class EventRecord(NamedTuple):
    """One event, as both engines trace it (the graph's BS node and the direct engine)."""

    run: int
    frame: int
    event: int
    time: float
    queue_lengths: tuple[int, ...]
    active_ue: int
    uav_sector_before: int
    ue: int
    move: int
    uav_sector: int
    distance: int
    delivered: bool
    service_demand: float
    service_time: float
    energy: float
    battery: float
    dropped: int


class RunMetrics:
    """Accumulates one run's events into ``FrameMetrics`` rows."""

    __slots__ = ("run", "packet_length", "frames", "_frame", "_events", "_delivered",
                 "_dropped", "_service", "_energy", "_switches", "_moves", "_session",
                 "_frame_session", "_frame_longest", "longest_session", "_battery", "_time")

    def __init__(self, run: int, packet_length: int) -> None:
        self.run = run
        self.packet_length = packet_length
        self.frames: list[FrameMetrics] = []
        self._frame = 0
        self._reset_frame()
        self._session = 0
        self.longest_session = 0
        self._battery = 0.0
        self._time = 0.0

    def _reset_frame(self) -> None:
        self._events = self._delivered = self._dropped = 0
        self._service = self._energy = 0.0
        self._switches = self._moves = 0
        self._frame_session = self._frame_longest = 0

    @property
    def frame_dropped(self) -> int:
        """Packets dropped so far in the open frame (the current event's included)."""
        return self._dropped

    def add_event(self, frame: int, dropped: int, delivered: bool, service_time: float,
                  energy: float, switched: bool, moved: bool, battery: float,
                  time: float) -> FrameMetrics | None:
        """Add one event; returns the previous frame's row if ``frame`` starts a new one."""
        closed = None
        if frame != self._frame:
            closed = self.close_frame()
            self._frame = frame
        self._events += 1
        self._dropped += dropped
        if delivered:
            self._delivered += 1
            self._service += service_time
        self._energy += energy
        if switched:
            self._switches += 1
            self._session = 1
            self._frame_session = 1
        else:
            self._session += 1
            self._frame_session += 1
        if self._session > self.longest_session:
            self.longest_session = self._session
        if self._frame_session > self._frame_longest:
            self._frame_longest = self._frame_session
        if moved:
            self._moves += 1
        self._battery = battery
        self._time = time
        return closed

    def add_frame(self, frame: int, *, events: int, delivered: int, dropped: int,
                  service_time: float, energy: float, switch_offsets: Sequence[int],
                  moves: int, battery: float, time: float) -> FrameMetrics | None:
        """Add a whole frame's events at once and close it; returns its row.

        The same as ``events`` calls of ``add_event`` followed by ``close_frame``, for a caller
        (the direct engine) that has summed the frame itself, in event order (so the float sums
        are the same). ``switch_offsets`` are the indices, within the frame, of the events that
        switched UE, ascending. A frame still open from ``add_event`` is closed first.
        """
        if self._events:
            self.close_frame()
        self._frame = frame
        if events == 0:
            return None
        first = switch_offsets[0] if switch_offsets else events
        session = self._session + first  # the session running into this frame continues
        longest = max(self.longest_session, session)
        frame_longest = first
        if switch_offsets:  # the sessions that start at a switch, each up to the next one
            ends = [*switch_offsets[1:], events]
            for start, end in zip(switch_offsets, ends, strict=True):
                if end - start > frame_longest:
                    frame_longest = end - start
        if frame_longest > longest:
            longest = frame_longest
        self.longest_session = longest
        self._session = events - switch_offsets[-1] if switch_offsets else session
        self._events, self._delivered, self._dropped = events, delivered, dropped
        self._service, self._energy = service_time, energy
        self._switches, self._moves = len(switch_offsets), moves
        self._frame_session = self._frame_longest = frame_longest
        self._battery, self._time = battery, time
        return self.close_frame()

    def close_frame(self) -> FrameMetrics | None:
        """Finish the current frame; returns its row (``None`` if it had no event)."""
        if self._events == 0:
            return None
        row = FrameMetrics(
            run=self.run, frame=self._frame, events=self._events, delivered=self._delivered,
            dropped=self._dropped, service_time=self._service, energy=self._energy,
            edt=edt(self.packet_length, self._delivered, self._dropped, self._service,
                    self._energy),
            switches=self._switches, longest_session=self._frame_longest, moves=self._moves,
            hovers=self._events - self._moves, battery=self._battery, end_time=self._time)
        self.frames.append(row)
        self._reset_frame()
        return row
