"""Event bookkeeping of a run: run, frame and event indices and the simulated time.

The ROS clock of run ``r`` is ``r * RUN_EPOCH + t`` (``t`` the run's own simulated time, which
starts at ``start_time``), so that one bag can hold many runs in time order and every message's
time is a pure function of its (run, time) fields.
"""

from __future__ import annotations

from .config import ScenarioConfig

__all__ = ["EventClock", "RUN_EPOCH", "ros_time_ns"]

RUN_EPOCH = 1_000_000.0  # seconds of ROS time reserved for each run


def ros_time_ns(run: int, t: float) -> int:
    """ROS time, in integer nanoseconds, of simulated time ``t`` of run ``run``."""
    return round((run * RUN_EPOCH + t) * 1e9)


class EventClock:
    """Counts the events of one run and keeps its simulated time."""

    __slots__ = ("run", "event", "time", "events_per_frame", "total_events", "frame_start")

    def __init__(self, scenario: ScenarioConfig, run: int, frames: int) -> None:
        self.run = run
        self.event = 0
        self.time = scenario.start_time
        self.events_per_frame = scenario.events_per_frame
        self.total_events = frames * scenario.events_per_frame
        self.frame_start = 0.0

    @property
    def frame(self) -> int:
        return self.event // self.events_per_frame

    @property
    def done(self) -> bool:
        return self.event >= self.total_events

    @property
    def starts_frame(self) -> bool:
        """Whether the current event is the first of its frame."""
        return self.event % self.events_per_frame == 0

    def advance(self, dt: float) -> None:
        """End the current event; the next one happens ``dt`` seconds later."""
        self.time += dt
        self.event += 1
        if self.event % self.events_per_frame == 0:
            self.frame_start = self.time
        if self.time >= RUN_EPOCH:
            raise OverflowError(
                f"run {self.run} reached simulated time {self.time:.0f} s, beyond the "
                f"{RUN_EPOCH:.0f} s each run has on the ROS clock; use fewer frames or events")
