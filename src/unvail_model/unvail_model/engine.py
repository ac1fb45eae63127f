"""The direct engine: the model objects of one run wired by plain calls, without ROS.

The ROS graph runs the very same objects (``UeModel`` in the UE nodes, ``UavModel`` and the
policy in the UAV node, ``EventClock`` and ``RunMetrics`` in the BS node); this module only
calls them in the order of SPEC.md's event.

It has two loops that give identical runs (tests/test_model_engine_reference.py holds both to
stored hashes): ``_run_steps``, which calls the objects' public methods event by event as the
nodes do (any policy, and any sink), and ``_run_expert``, the fast loop (``ExpertPolicy``, no
sink: about 5x faster), which reads the UAV's arithmetic from ``UavModel``'s tables, the
expert's rule from ``expert_ue`` and the UEs' queues through ``UeModel``, and keeps the rest in
local variables.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Protocol, cast

from . import rng as rngs
from .clock import EventClock
from .config import ScenarioConfig
from .expert import expert_ue
from .metrics import EventRecord, FrameMetrics, RunMetrics
from .orbit import HOVER, movement_rule
from .policy import ExpertPolicy, Observation, Policy
from .summary import END_REASONS, RunStatus
from .uav import UavModel
from .ue import UeModel

__all__ = [
    "RunResult", "EventSink", "RunStepper", "make_ues", "make_uav", "run_direct", "END_REASONS",
]

#: What one run produced: the run-status record every engine shares (``unvail_model.summary``).
RunResult = RunStatus


class EventSink(Protocol):
    """Receives every event of the direct engine (a trace list, a bag writer, ...)."""

    def __call__(self, record: EventRecord, drops: tuple[int, ...], /) -> None: ...


def make_ues(scenario: ScenarioConfig, run: int, ue_sectors: tuple[int, ...]) -> list[UeModel]:
    """The UEs of ``run``, each with its own traffic stream."""
    return [UeModel(ue_id=i, arrival_rate=scenario.arrival_rates[i], sector=ue_sectors[i],
                    queue_limit=scenario.queue_limit,
                    packets_per_frame=scenario.packets_per_frame,
                    service_rate=scenario.service_rate,
                    rng=rngs.stream(scenario.seed, run, rngs.TRAFFIC + i))
            for i in range(scenario.ue_count)]


def make_uav(scenario: ScenarioConfig, run: int, ue_sectors: tuple[int, ...]) -> UavModel:
    return UavModel(scenario=scenario, ue_sectors=ue_sectors,
                    rng=rngs.stream(scenario.seed, run, rngs.BATTERY))


def run_direct(scenario: ScenarioConfig, policy: Policy, run: int, frames: int, *,
               sink: EventSink | None = None,
               on_frame: Callable[[FrameMetrics], None] | None = None,
               should_stop: Callable[[], bool] | None = None) -> RunResult:
    """Run one run of ``frames`` frames; ``sink`` sees every event, ``on_frame`` every frame.

    ``should_stop`` is polled once per frame (at the start of every frame but the first, after
    the UEs have generated its packets); when it returns true the run ends with
    ``end_reason = "interrupted"``. A run whose battery reaches zero ends after that event with
    ``end_reason = "battery_depleted"``.

    Two loops give the same run, event for event: the step-by-step loop calls the model objects
    exactly as the ROS nodes do (``UeModel.advance_to``/``serve``, ``policy.decide``,
    ``UavModel.act``/``service_time``, ``RunMetrics.add_event``); the fast loop, taken for the
    ``ExpertPolicy`` without a ``sink``, reads the same rules from tables the model objects build
    (see ``_expert_steps``) and hands ``RunMetrics`` a frame's sums at once.
    """
    if sink is None and type(policy) is ExpertPolicy:
        sectors = scenario.sectors_for_run(run)
        ues = make_ues(scenario, run, sectors)
        uav = make_uav(scenario, run, sectors)
        metrics = RunMetrics(run, scenario.packet_length)
        total = EventClock(scenario, run, frames).total_events
        policy.reset(scenario, sectors)
        event, t, reason = _run_expert(scenario, ues, uav, metrics, total, on_frame,
                                       should_stop)
    else:
        stepper = RunStepper(scenario, run, frames, records=sink is not None)
        metrics = stepper.metrics
        policy.reset(scenario, stepper.sectors)
        event, t, reason = _run_steps(stepper, policy, sink, on_frame, should_stop)
    result = RunResult(run=run)
    result.end_reason = reason
    last = metrics.close_frame()
    if last is not None and on_frame is not None:
        on_frame(last)
    result.frames = metrics.frames
    result.events = event
    result.longest_session = metrics.longest_session
    result.end_time = t
    return result


class RunStepper:
    """One run of SPEC.md's event, one decision at a time, for a caller that decides (a
    Gymnasium environment, a person, the step-by-step loop below).

    ``observation`` is what step 2 observes at the current event (its arrivals, steps 0-1,
    are done); ``step(ue, move)`` runs steps 3-7 of it with that decision, then the next
    event's arrivals, and returns the frame row the event closed (or ``None``). ``done`` once
    the run completed or the battery is empty (``end_reason``). The same model objects as the
    nodes, called in the same order: ``_run_steps`` is this loop with a policy deciding.
    ``records``: keep each event's ``EventRecord`` and the UEs' drops in ``record``/``drops``.
    """

    __slots__ = ("scenario", "run", "sectors", "ues", "uav", "metrics", "total", "t", "event",
                 "frame", "end_reason", "records", "record", "record_drops", "drops", "dropped",
                 "queue_lengths", "new_frame", "delivered", "service_time", "energy", "_q",
                 "_next_arrival", "_no_drops", "_epf", "_delay")

    def __init__(self, scenario: ScenarioConfig, run: int, frames: int,
                 records: bool = False) -> None:
        self.scenario, self.run = scenario, run
        self.sectors = scenario.sectors_for_run(run)
        self.ues = make_ues(scenario, run, self.sectors)
        self.uav = make_uav(scenario, run, self.sectors)
        self.metrics = RunMetrics(run, scenario.packet_length)
        self.total = EventClock(scenario, run, frames).total_events
        self.t = scenario.start_time
        self.event = self.frame = 0
        self.end_reason: str | None = None if self.total else "completed"
        self.records = records
        self.record: EventRecord | None = None
        self.record_drops: tuple[int, ...] = ()
        self._no_drops = (0,) * len(self.ues)
        self.drops, self.dropped = self._no_drops, 0
        #: what the last step did: a packet delivered, its service time, the event's energy
        self.delivered, self.service_time, self.energy = False, 0.0, 0.0
        self.new_frame = False   # whether the current event starts a frame
        self._epf, self._delay = scenario.events_per_frame, scenario.decision_delay
        self._q = [len(ue.queue) for ue in self.ues]   # queue lengths, kept up to date
        self._next_arrival = math.inf   # the earliest pending arrival of any UE
        self.queue_lengths: tuple[int, ...] = tuple(self._q)
        if self.end_reason is None:
            self._arrivals()

    @property
    def done(self) -> bool:
        return self.end_reason is not None

    @property
    def observation(self) -> Observation:
        """What the UAV observes at the current event (step 2)."""
        uav = self.uav
        return Observation(self.queue_lengths, self.sectors, uav.sector, uav.active_ue,
                           self.event)

    def _arrivals(self) -> None:
        """Steps 0-1 of the current event: a new frame's packets, the arrivals before ``t``."""
        ues, t = self.ues, self.t
        self.new_frame = self.event % self._epf == 0
        if self.new_frame:
            self.frame = frame = self.event // self._epf
            start = 0.0 if frame == 0 else t
            for ue in ues:
                ue.start_frame(frame, start)
            self._next_arrival = min([ue.next_arrival for ue in ues])
        if self._next_arrival < t:
            self.drops = drops = tuple([ue.advance_to(t) for ue in ues])
            self._next_arrival = min([ue.next_arrival for ue in ues])
            self._q = [len(ue.queue) for ue in ues]
            self.queue_lengths = tuple(self._q)
            self.dropped = sum(drops)
        else:  # no UE has a packet arriving before t: step 1 would change nothing
            self.drops, self.dropped = self._no_drops, 0

    def step(self, ue: int, move: int) -> FrameMetrics | None:
        """Steps 3-7 of the current event with the decision ``(ue, move)`` (``UavModel.act``
        checks it), then the next event's arrivals; the frame row this event closed."""
        if self.end_reason is not None:
            raise RuntimeError(f"run {self.run} is over ({self.end_reason}): start another")
        uav, t, event = self.uav, self.t, self.event
        observed, active = self.queue_lengths, uav.active_ue
        action = uav.act(ue, move)
        demand = self.ues[ue].serve()
        if demand is None:
            service = 0.0
            dt = self._delay
        else:
            service = dt = uav.service_time(demand, action.distance)
            self._q[ue] -= 1
            self.queue_lengths = tuple(self._q)
        if self.records:
            self.record = EventRecord(
                self.run, self.frame, event, t, observed, active, action.sector_before, ue,
                move, action.sector, action.distance, demand is not None,
                demand if demand is not None else 0.0, service, action.energy, uav.battery,
                self.dropped)
            self.record_drops = self.drops
        self.delivered, self.service_time, self.energy = demand is not None, service, \
            action.energy
        self.t = t = t + dt
        self.event = event = event + 1
        closed = self.metrics.add_event(self.frame, self.dropped, demand is not None, service,
                                        action.energy, action.switched, move != HOVER,
                                        uav.battery, t)
        if uav.battery <= 0.0:
            self.end_reason = "battery_depleted"
        elif event >= self.total:
            self.end_reason = "completed"
        elif event % self._epf == 0 or self._next_arrival < t:
            self._arrivals()
        else:  # the common event: no frame starts, no UE has a packet arriving before t
            self.new_frame = False
            self.drops, self.dropped = self._no_drops, 0
        return closed


def _run_steps(stepper: RunStepper, policy: Policy, sink: EventSink | None,
               on_frame: Callable[[FrameMetrics], None] | None,
               should_stop: Callable[[], bool] | None) -> tuple[int, float, str]:
    """The step-by-step loop (any policy, any sink): ``RunStepper`` with ``policy`` deciding.
    Returns ``(events, end time, end reason)``."""
    decide, step = policy.decide, stepper.step
    while stepper.end_reason is None:
        if stepper.new_frame and stepper.event and should_stop is not None and should_stop():
            return stepper.event, stepper.t, "interrupted"
        closed = step(*decide(stepper.observation))
        if sink is not None:
            sink(stepper.record, stepper.record_drops)  # type: ignore[arg-type]
        if closed is not None and on_frame is not None:
            on_frame(closed)
    return stepper.event, stepper.t, stepper.end_reason


def _expert_steps(scenario: ScenarioConfig, uav: UavModel,
                  ) -> tuple[tuple[tuple[int, float, float, float, bool], ...], ...]:
    """Steps 3-7 of the expert, tabulated: ``steps[sector][ue]`` is ``(sector after the move,
    distance penalty, energy if staying, energy if switching, moved)``.

    The move is the expert's (``movement_rule``, as ``ExpertPolicy.decide``); sector, distance,
    energy and penalty are ``UavModel``'s (``transition``, ``energy_table``, ``penalty_table``),
    so the fast loop computes nothing these do not.
    """
    n = scenario.sector_count
    steps = []
    for sector in range(n):
        row = []
        for ue, ue_sector in enumerate(uav.ue_sectors):
            move = movement_rule(sector, ue_sector, n)
            after, distance = uav.transition(sector, ue, move)
            stay, switch = uav.energy_table[1 if move != HOVER else 0]
            row.append((after, uav.penalty_table[distance], stay, switch, move != HOVER))
        steps.append(tuple(row))
    return tuple(steps)


def _run_expert(scenario: ScenarioConfig, ues: list[UeModel], uav: UavModel,
                metrics: RunMetrics, total: int,
                on_frame: Callable[[FrameMetrics], None] | None,
                should_stop: Callable[[], bool] | None) -> tuple[int, float, str]:
    """The fast loop: the expert, no sink. The same events as ``_run_steps`` with
    ``ExpertPolicy`` (a test holds them to it), without per-event objects: UAV state in locals
    (written back at the end), queue lengths in a list, arrivals looked at only when some UE
    has a packet arriving before ``t``, and a frame's sums handed to ``RunMetrics.add_frame``.
    Returns ``(events, end time, end reason)``."""
    steps = _expert_steps(scenario, uav)
    limit, margin = scenario.queue_limit, scenario.overflow_margin
    threshold = scenario.service_threshold
    delay = scenario.decision_delay
    epf = scenario.events_per_frame
    add_frame = metrics.add_frame
    # `serves[k]()` is called only when q[k] > 0, so it never returns None.
    serves = cast("list[Callable[[], float]]", [ue.serve for ue in ues])
    order = range(len(ues))
    inf = math.inf
    q = [len(ue.queue) for ue in ues]
    sector, active, battery = uav.sector, uav.active_ue, uav.battery
    t = scenario.start_time
    event, frame, reason = 0, -1, "completed"
    closed: FrameMetrics | None = None
    while event < total:
        frame += 1
        start = 0.0 if frame == 0 else t
        for ue in ues:
            ue.start_frame(frame, start)
        next_arrival = min([ue.next_arrival for ue in ues])
        if should_stop is not None and event and should_stop():
            reason = "interrupted"
            break
        if closed is not None and on_frame is not None:
            on_frame(closed)  # after should_stop, as the step-by-step loop does
        first = event
        stop = min(event + epf, total)
        idle = dropped = moves = 0  # idle: events that found the chosen queue empty
        service_sum = energy_sum = 0.0
        switches: list[int] = []  # the events that switched UE
        for event in range(first, stop):  # event is read after the loop
            # 1. arrivals
            if next_arrival < t:
                next_arrival = inf
                for i in order:
                    ue = ues[i]
                    if ue.next_arrival < t:
                        dropped += ue.advance_to(t)
                        q[i] = len(ue.queue)
                    if ue.next_arrival < next_arrival:
                        next_arrival = ue.next_arrival
            # 2-3. observation, decision
            k = expert_ue(q, active, limit, margin, threshold)
            # 4-6. energy, move, distance
            after, penalty, stay, switch, moved = steps[sector][k]
            if k != active:
                energy = switch
                switches.append(event)
            else:
                energy = stay
            battery -= energy
            if moved:
                moves += 1
            sector, active = after, k
            # 7. service
            if q[k]:
                service = serves[k]() * penalty
                q[k] -= 1
                service_sum += service
                t += service
            else:
                idle += 1
                t += delay
            energy_sum += energy
            if battery <= 0.0:  # max(0.0, battery - energy) as UavModel.act, then the end
                battery = 0.0
                reason = "battery_depleted"
                break
        event += 1
        closed = add_frame(frame, events=event - first, delivered=event - first - idle,
                           dropped=dropped, service_time=service_sum, energy=energy_sum,
                           switch_offsets=[e - first for e in switches], moves=moves,
                           battery=battery, time=t)
        if reason != "completed":
            break
    if closed is not None and on_frame is not None:
        on_frame(closed)
    uav.sector, uav.active_ue, uav.battery = sector, active, battery
    return event, t, reason
