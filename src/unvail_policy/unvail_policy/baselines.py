"""Baseline schedulers to compare the expert and the learner with (no learning, no torch).

Each chooses a UE by a fixed rule and derives the move with the movement rule, as the expert
does. ``max_queue`` and ``round_robin`` look at the queues only; ``max_weight``, ``nearest``
(max C/I) and ``proportional_fair``, the classic LTE MAC schedulers, also weigh the channel:
a relayed packet's service time is its demand times ``1 + d / d_max`` (``d`` the sector
distance after the move), so the rate of serving UE ``i`` now is ``r_i = 1 / (1 + d_i/d_max)``.
"""

from __future__ import annotations

from unvail_model.config import ScenarioConfig
from unvail_model.expert import argmax_lowest
from unvail_model.orbit import apply_move, distance_penalty, movement_rule, sector_distance
from unvail_model.policy import Observation

from .errors import PolicyError

__all__ = ["MaxQueuePolicy", "RoundRobinPolicy", "MaxWeightPolicy", "NearestPolicy",
           "ProportionalFairPolicy"]


class MaxQueuePolicy:
    """Always serve the longest queue (ties to the lowest id): the expert without sessions."""

    name = "max_queue"

    def __init__(self) -> None:
        self._sectors = 36

    def reset(self, scenario: ScenarioConfig, ue_sectors: tuple[int, ...]) -> None:
        self._sectors = scenario.sector_count

    def decide(self, obs: Observation) -> tuple[int, int]:
        k = argmax_lowest(obs.queue_lengths)
        return k, movement_rule(obs.uav_sector_before, obs.ue_sectors[k], self._sectors)


class RoundRobinPolicy:
    """Serve the UEs in turn, one packet each: the next id after the active UE whose queue is
    not empty (the next id if all are empty); UE 0 first at a run's first event. It switches
    at almost every event, so it shows what sessions save."""

    name = "round_robin"

    def __init__(self) -> None:
        self._sectors = 36

    def reset(self, scenario: ScenarioConfig, ue_sectors: tuple[int, ...]) -> None:
        self._sectors = scenario.sector_count

    def decide(self, obs: Observation) -> tuple[int, int]:
        q = obs.queue_lengths
        n = len(q)
        first = (obs.active_ue + 1) % n
        k = first
        for step in range(n):
            i = (first + step) % n
            if q[i] > 0:
                k = i
                break
        return k, movement_rule(obs.uav_sector_before, obs.ue_sectors[k], self._sectors)


def _rate_table(scenario: ScenarioConfig, ue_sectors: tuple[int, ...]) -> list[list[float]]:
    """``table[uav_sector][ue]``: the channel quality of serving ``ue`` now, ``1 / penalty``
    of the distance after the move the movement rule makes toward it (service rate relative to
    a UE right below the UAV: 1 at distance 0, 1/2 half a circle away)."""
    n = scenario.sector_count
    table = []
    for sector in range(n):
        row = []
        for ue_sector in ue_sectors:
            after = apply_move(sector, movement_rule(sector, ue_sector, n), n)
            row.append(1.0 / distance_penalty(sector_distance(after, ue_sector, n), n))
        table.append(row)
    return table


class _ChannelAware:
    """Shared by the channel-aware schedulers: the rate table and the sector count."""

    name = "channel_aware"

    def __init__(self) -> None:
        self._sectors = 36
        self._rates: list[list[float]] = []

    def reset(self, scenario: ScenarioConfig, ue_sectors: tuple[int, ...]) -> None:
        self._sectors = scenario.sector_count
        self._rates = _rate_table(scenario, ue_sectors)

    def _move(self, obs: Observation, k: int) -> tuple[int, int]:
        return k, movement_rule(obs.uav_sector_before, obs.ue_sectors[k], self._sectors)


class MaxWeightPolicy(_ChannelAware):
    """Max-weight (Tassiulas & Ephremides): serve the UE with the largest queue length times
    channel rate, ``q_i * r_i`` (``r_i`` as in ``NearestPolicy``); ties to the lowest id. The
    throughput-optimal classic; ``max_queue`` is its special case with equal rates."""

    name = "max_weight"

    def decide(self, obs: Observation) -> tuple[int, int]:
        rates = self._rates[obs.uav_sector_before]
        q = obs.queue_lengths
        best, top = 0, -1.0
        for i, v in enumerate(q):
            w = v * rates[i]
            if w > top:
                best, top = i, w
        return self._move(obs, best)


class NearestPolicy(_ChannelAware):
    """Max C/I: serve the UE with the best channel, here the nearest one (the shortest
    distance after the move, so the highest rate ``r_i = 1 / (1 + d / d_max)``), among UEs
    with a packet; ties to the longer queue, then the lowest id; all queues empty: UE 0. It
    maximises the rate of each packet and starves far UEs."""

    name = "nearest"

    def decide(self, obs: Observation) -> tuple[int, int]:
        rates = self._rates[obs.uav_sector_before]
        q = obs.queue_lengths
        best, key = 0, (-1.0, -1)
        for i, v in enumerate(q):
            if v > 0 and (rates[i], v) > key:
                best, key = i, (rates[i], v)
        return self._move(obs, best)


class ProportionalFairPolicy(_ChannelAware):
    """Proportional fair (the LTE MAC default): serve the UE with a packet that has the
    largest ratio of its current rate ``r_i`` (as ``NearestPolicy``) to its average served
    rate ``R_i``, an exponential moving average over ``window`` events
    (``R_i <- (1 - 1/window) R_i + r_i / window`` if served, else without the last term;
    every ``R_i`` starts at ``initial``). Ties to the lowest id; all queues empty: UE 0."""

    name = "proportional_fair"

    def __init__(self, window: float = 100.0, initial: float = 1.0) -> None:
        super().__init__()
        if not window >= 1.0:
            raise PolicyError(f"proportional fair window = {window!r}: allowed >= 1 event")
        self.window, self.initial = float(window), float(initial)
        self._average: list[float] = []

    def reset(self, scenario: ScenarioConfig, ue_sectors: tuple[int, ...]) -> None:
        super().reset(scenario, ue_sectors)
        self._average = [self.initial] * len(ue_sectors)

    def decide(self, obs: Observation) -> tuple[int, int]:
        rates = self._rates[obs.uav_sector_before]
        avg = self._average
        q = obs.queue_lengths
        best, top = -1, -1.0
        for i, v in enumerate(q):
            if v > 0:
                ratio = rates[i] / avg[i]
                if ratio > top:
                    best, top = i, ratio
        keep = 1.0 - 1.0 / self.window
        for i in range(len(avg)):
            avg[i] *= keep
        if best < 0:
            best = 0
        else:
            avg[best] += rates[best] / self.window
        return self._move(obs, best)
