"""A UE: per-frame Poisson traffic into a FIFO queue with tail drop (SPEC.md, "Traffic")."""

from __future__ import annotations

import math
from bisect import bisect_left
from collections import deque

import numpy as np

__all__ = ["UeModel", "UeMobility"]


class UeModel:
    """One UE's traffic source and FIFO queue.

    Each frame the UE generates ``packets_per_frame`` packets whose exponential inter-arrival
    times (rate ``arrival_rate``) count from the frame's start time, each with a service demand
    ``~ Exponential(service_rate)``. ``advance_to(t)`` enqueues, in arrival order, every packet
    that arrived before ``t``; a packet that finds the queue full is dropped.
    """

    __slots__ = ("ue_id", "arrival_rate", "sector", "queue_limit", "packets_per_frame",
                 "service_rate", "_rng", "queue", "_times", "_demands", "_cursor",
                 "next_arrival", "generated", "dropped", "frame")

    def __init__(self, *, ue_id: int, arrival_rate: float, sector: int, queue_limit: int,
                 packets_per_frame: int, service_rate: float,
                 rng: np.random.Generator | None) -> None:
        self.ue_id = ue_id
        self.arrival_rate = arrival_rate
        self.sector = sector
        self.queue_limit = queue_limit
        self.packets_per_frame = packets_per_frame
        self.service_rate = service_rate
        self._rng = rng
        self.queue: deque[float] = deque()
        self._times: list[float] = []
        self._demands: list[float] = []
        self._cursor = 0
        self.next_arrival = math.inf
        self.generated = 0
        self.dropped = 0
        self.frame = -1

    @property
    def queue_length(self) -> int:
        return len(self.queue)

    def start_frame(self, frame: int, frame_start: float) -> None:
        """Generate frame ``frame``'s packets, arriving from ``frame_start`` on."""
        rng = self._rng
        if rng is None:
            raise ValueError(f"UE {self.ue_id}: a mirror (rng None) follows announced packets "
                             "(follow); it does not generate them")
        n = self.packets_per_frame
        times = np.cumsum(rng.exponential(1.0 / self.arrival_rate, n)) + frame_start
        demands = rng.exponential(1.0 / self.service_rate, n)
        pending = len(self._times) - self._cursor
        if pending:
            # Packets of an earlier frame that have not arrived yet: merge, by arrival time,
            # earlier frame first on ties.
            all_t = np.concatenate([np.asarray(self._times[self._cursor:]), times])
            all_d = np.concatenate([np.asarray(self._demands[self._cursor:]), demands])
            order = np.argsort(all_t, kind="stable")
            times, demands = all_t[order], all_d[order]
        self._times = times.tolist()
        self._demands = demands.tolist()
        self._cursor = 0
        self.next_arrival = self._times[0] if self._times else math.inf
        self.generated += n
        self.frame = frame

    def pending(self) -> tuple[list[float], list[float]]:
        """The arrival times and service demands of the packets generated that have not
        arrived yet, in arrival order (after ``start_frame``: what a UE announces to the BS,
        ``follow`` on the BS's mirror)."""
        return self._times[self._cursor:], self._demands[self._cursor:]

    def follow(self, frame: int, times: list[float], demands: list[float]) -> None:
        """Frame ``frame`` starts with the pending packets another ``UeModel`` announced
        (``pending`` after its ``start_frame``) in place of generating them: a mirror of that
        UE, exact as long as it is served exactly as the UE is."""
        if len(times) != len(demands):
            raise ValueError(f"{len(times)} arrival times and {len(demands)} demands")
        self._times, self._demands, self._cursor = list(times), list(demands), 0
        self.next_arrival = self._times[0] if self._times else math.inf
        self.generated += self.packets_per_frame
        self.frame = frame

    @property
    def head_demand(self) -> float:
        """The service demand of the head packet; 0.0 if the queue is empty."""
        return self.queue[0] if self.queue else 0.0

    def advance_to(self, t: float) -> int:
        """Enqueue every packet that arrived before ``t``; return how many were dropped."""
        if self.next_arrival >= t:
            return 0
        times, queue, i = self._times, self.queue, self._cursor
        j = bisect_left(times, t, i)  # times[i:j] < t <= times[j]: the packets that arrived
        room = self.queue_limit - len(queue)
        if j - i <= room:
            queue.extend(self._demands[i:j])
            drops = 0
        else:  # the queue fills up: the first `room` packets get in, the rest are tail-dropped
            queue.extend(self._demands[i:i + room])
            drops = j - i - room
            self.dropped += drops
        self._cursor = j
        self.next_arrival = times[j] if j < len(times) else math.inf
        return drops

    def serve(self) -> float | None:
        """Remove the head packet and return its service demand; ``None`` if the queue is
        empty."""
        return self.queue.popleft() if self.queue else None


class UeMobility:
    """Brownian motion of a UE inside its own sector and the cell disk (positions only).

    The walk never leaves the sector's wedge (a step that would is not taken), so it changes
    what a map shows, never a decision.
    """

    __slots__ = ("sector", "sector_count", "cell_radius", "sigma", "_rng", "x", "y", "_lo",
                 "_hi", "_time", "_normals")

    #: Standard normals drawn from the stream at once (the same values, in the same order, as
    #: two per step: a step costs a list pop instead of a numpy call).
    _BATCH = 256

    def __init__(self, *, sector: int, sector_count: int, cell_radius: float, sigma: float,
                 rng: np.random.Generator, time: float = 0.0) -> None:
        self.sector, self.sector_count = sector, sector_count
        self.cell_radius, self.sigma, self._rng = cell_radius, sigma, rng
        width = 2.0 * math.pi / sector_count
        self._lo, self._hi = sector * width, (sector + 1) * width
        angle = self._lo + width * (0.1 + 0.8 * float(rng.random()))
        radius = cell_radius * math.sqrt(0.05 + 0.9 * float(rng.random()))
        self.x, self.y = radius * math.cos(angle), radius * math.sin(angle)
        self._time = time
        self._normals: list[float] = []

    def _inside(self, x: float, y: float) -> bool:
        r = math.hypot(x, y)
        if r >= self.cell_radius or r <= 1e-9:
            return False
        a = math.atan2(y, x) % (2.0 * math.pi)
        return self._lo <= a < self._hi

    def advance_to(self, t: float) -> tuple[float, float]:
        """Move by a Brownian step for the time since the last call; return (x, y)."""
        dt = t - self._time
        if dt > 0 and self.sigma > 0:
            s = self.sigma * math.sqrt(dt)
            normals = self._normals
            if not normals:
                # reversed, so that pop() hands them out in the order they were drawn
                normals.extend(self._rng.standard_normal(self._BATCH).tolist()[::-1])
            nx, ny = self.x + s * normals.pop(), self.y + s * normals.pop()
            if self._inside(nx, ny):
                self.x, self.y = nx, ny
        self._time = max(self._time, t)
        return self.x, self.y
