"""Event bookkeeping of a run (run, frame and event indices, simulated time) and the run's
place on the ROS timeline.

Run ``r`` of a scenario occupies its own span of the ROS clock: ``ros_time = r * span + t``
(``t`` the run's own simulated time, which starts at ``start_time``), with ``span =
run_span(scenario)``, a whole number of hours that no run of the scenario can outlast (see
``run_span``). So one bag holds many runs in time order, one after the other, and a player's
time line shows "run 3" at 3 * span: for the paper scenario ``span`` is 5 h (a run lasts about
2.6 h), ten runs fill 50 h. Every message's time is a pure function of its run, its simulated
time and the scenario, so the same seed gives the same bag.
"""

from __future__ import annotations

import math
from functools import lru_cache

from .config import ScenarioConfig

__all__ = ["EventClock", "run_span", "ros_time_ns", "run_of_ros_time", "RUN_SPAN_UNIT",
           "RUN_SPAN_TAIL"]

#: Run spans are whole multiples of this many seconds (one hour: readable on a time line).
RUN_SPAN_UNIT = 3600
#: ``-ln`` of the probability that a run outlasts its span (e**-27.6 = 1e-12).
RUN_SPAN_TAIL = 27.6


@lru_cache(maxsize=64)
def run_span(scenario: ScenarioConfig) -> int:
    """Seconds of ROS time reserved for each run of ``scenario``: a whole number of hours.

    An event lasts either the decision delay or a service time ``s * (1 + d / d_max) <= 2 s``,
    and the service demands ``s`` of the packets served are independent ``Exponential(mu)``
    draws that no policy sees before serving (it sees queue lengths only). So a run of ``N``
    events ends before ``start_time + N * decision_delay + 2 * S``, with ``S`` a sum of ``N``
    exponentials, and the Chernoff bound ``P(S >= (1 + e) N / mu) <= exp(-N (e - ln(1 + e)))
    <= exp(-N e^2 / (2 (1 + e)))`` gives ``e`` for a tail of ``RUN_SPAN_TAIL``. Any policy,
    any seed: a run outlasts its span with probability below 1e-12 (``EventClock`` then
    stops the run with an error rather than overlap the next run). The bound rounded up to
    whole hours: 5 h for the paper scenario (50 000 events; a run lasts ~2.6 h).
    """
    n = scenario.frames * scenario.events_per_frame
    a = RUN_SPAN_TAIL / n
    eps = a + math.sqrt(a * a + 2.0 * a)
    bound = (scenario.start_time + n * scenario.decision_delay +
             2.0 * (1.0 + eps) * n / scenario.service_rate)
    return max(1, math.ceil(bound / RUN_SPAN_UNIT)) * RUN_SPAN_UNIT


def ros_time_ns(run: int, t: float, span: int) -> int:
    """ROS time, in integer nanoseconds, of simulated time ``t`` of run ``run``; ``span`` is
    ``run_span(scenario)`` (the run's offset is an exact integer: ``run * span`` seconds)."""
    return run * span * 1_000_000_000 + round(t * 1e9)


def run_of_ros_time(ns: int, span: int) -> tuple[int, float]:
    """``(run, t)`` of a ROS time ``ns`` (the inverse of ``ros_time_ns``, up to rounding)."""
    run, rest = divmod(ns, span * 1_000_000_000)
    return run, rest / 1e9


class EventClock:
    """Counts the events of one run and keeps its simulated time."""

    __slots__ = ("run", "event", "time", "events_per_frame", "total_events", "frame_start",
                 "span")

    def __init__(self, scenario: ScenarioConfig, run: int, frames: int) -> None:
        self.run = run
        self.event = 0
        self.time = scenario.start_time
        self.events_per_frame = scenario.events_per_frame
        self.total_events = frames * scenario.events_per_frame
        self.frame_start = 0.0
        self.span = run_span(scenario)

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
        if self.time >= self.span:
            raise OverflowError(
                f"run {self.run} reached simulated time {self.time:.0f} s, beyond the "
                f"{self.span} s each run of this scenario has on the ROS clock "
                "(unvail_model.clock.run_span); run at most the scenario's 'frames' frames")
