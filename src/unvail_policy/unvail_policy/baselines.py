"""Baseline schedulers to compare the expert and the learner with (no learning, no torch).

Both choose a UE by a fixed rule and derive the move with the movement rule, as the expert does.
"""

from __future__ import annotations

from unvail_model.config import ScenarioConfig
from unvail_model.expert import argmax_lowest
from unvail_model.orbit import movement_rule
from unvail_model.policy import Observation

__all__ = ["MaxQueuePolicy", "RoundRobinPolicy"]


class MaxQueuePolicy:
    """Always serve the longest queue (ties to the lowest id): the expert without sessions."""

    name = "max_queue"

    def __init__(self) -> None:
        self._sectors = 36

    def reset(self, scenario: ScenarioConfig, ue_sectors: tuple[int, ...]) -> None:
        self._sectors = scenario.sector_count

    def decide(self, obs: Observation) -> tuple[int, int]:
        k = argmax_lowest(obs.queue_lengths)
        return k, movement_rule(obs.uav_sector, obs.ue_sectors[k], self._sectors)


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
        return k, movement_rule(obs.uav_sector, obs.ue_sectors[k], self._sectors)
