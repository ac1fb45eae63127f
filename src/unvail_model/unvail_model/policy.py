"""What a UAV policy is: an object that maps the observation of an event to ``(ue, move)``.

The UAV node and the direct engine only know this protocol; the expert lives here, learned and
baseline policies in ``unvail_policy`` (``unvail_policy.make_policy``).
"""

from __future__ import annotations

from typing import NamedTuple, Protocol, runtime_checkable

from .config import ScenarioConfig
from .expert import expert_ue
from .orbit import movement_rule

__all__ = ["Observation", "Policy", "ExpertPolicy"]


class Observation(NamedTuple):
    """What the UAV knows at step 2 of an event (through the neighbour BS and itself).

    ``uav_sector_before`` is the UAV's sector when it decides, before the event's move: the
    name ``EventRecord``, ``/uav/relay`` and ``Samples`` give it (their ``uav_sector`` is the
    sector after the move)."""

    queue_lengths: tuple[int, ...]
    ue_sectors: tuple[int, ...]
    uav_sector_before: int
    active_ue: int          # the UE served at the previous event; -1 at a run's first event
    event: int              # event index within the run


@runtime_checkable
class Policy(Protocol):
    """A scheduler for the UAV. ``reset`` is called at the start of every run."""

    name: str

    def reset(self, scenario: ScenarioConfig, ue_sectors: tuple[int, ...]) -> None: ...

    def decide(self, obs: Observation) -> tuple[int, int]:
        """Return ``(ue, move)`` with ``0 <= ue < ue_count`` and ``move`` in 0, 1, 2."""
        ...


class ExpertPolicy:
    """The paper's expert: SPEC.md's rule for the UE, the movement rule for the move."""

    name = "expert"

    def __init__(self) -> None:
        self._limit, self._margin, self._threshold, self._sectors = 200, 40, 75, 36

    def reset(self, scenario: ScenarioConfig, ue_sectors: tuple[int, ...]) -> None:
        self._limit = scenario.queue_limit
        self._margin = scenario.overflow_margin
        self._threshold = scenario.service_threshold
        self._sectors = scenario.sector_count

    def decide(self, obs: Observation) -> tuple[int, int]:
        k = expert_ue(obs.queue_lengths, obs.active_ue, self._limit, self._margin,
                      self._threshold)
        return k, movement_rule(obs.uav_sector_before, obs.ue_sectors[k], self._sectors)
