"""The UAV: orbit sector, battery and energy, the active UE, and the service time of a relay."""

from __future__ import annotations

import numpy as np

from .config import ScenarioConfig
from .expert import NO_ACTIVE_UE
from .orbit import HOVER, MOVE_STEP, distance_penalty, sector_distance

__all__ = ["UavModel", "Action"]

_VALID_MOVES = frozenset(range(len(MOVE_STEP)))  # 0 ccw, 1 cw, 2 hover


class Action:
    """The outcome of steps 4-6 of an event (energy, move, distance)."""

    __slots__ = ("ue", "move", "sector_before", "sector", "distance", "energy", "switched")

    def __init__(self, ue: int, move: int, sector_before: int, sector: int, distance: int,
                 energy: float, switched: bool) -> None:
        self.ue, self.move, self.sector_before, self.sector = ue, move, sector_before, sector
        self.distance, self.energy, self.switched = distance, energy, switched


class UavModel:
    """The UAV of one run. The battery starts uniform in ``[battery_min, battery_max]``.

    The arithmetic of steps 4-7 lives in three tables built once here, which ``act`` and
    ``service_time`` read and which the direct engine's fast loop reads too (so this class stays
    the single source of truth):

    - ``energy_table[moved][switched]``: an event's energy, ``0.005 (+0.1) (+1.0)``, summed in
      that order;
    - ``distance_table[sector][ue]``: circular distance from ``sector`` to UE ``ue``'s sector;
    - ``penalty_table[d]``: the distance penalty ``1 + d / d_max``.
    """

    __slots__ = ("sector", "battery", "active_ue", "ue_sectors", "_cfg", "_half", "_n",
                 "_tx", "_mv", "_sw", "energy_table", "distance_table", "penalty_table")

    def __init__(self, *, scenario: ScenarioConfig, ue_sectors: tuple[int, ...],
                 rng: np.random.Generator) -> None:
        self._cfg = scenario
        self.ue_sectors = ue_sectors
        self.sector = scenario.uav_start_sector
        self.battery = float(rng.uniform(scenario.battery_min, scenario.battery_max))
        self.active_ue = NO_ACTIVE_UE
        n = self._n = scenario.sector_count
        self._half = n // 2
        self._tx = scenario.transmission_energy
        self._mv = scenario.move_energy
        self._sw = scenario.switch_energy
        self.energy_table = tuple(
            tuple(self._event_energy(moved, switched) for switched in (False, True))
            for moved in (False, True))
        self.distance_table = tuple(
            tuple(sector_distance(s, u, n) for u in ue_sectors) for s in range(n))
        self.penalty_table = tuple(distance_penalty(d, n) for d in range(self._half + 1))

    def _event_energy(self, moved: bool, switched: bool) -> float:
        """Step 4: transmission every event, plus the move, plus the switch (in this order)."""
        energy = self._tx
        if moved:
            energy += self._mv
        if switched:
            energy += self._sw
        return energy

    @property
    def depleted(self) -> bool:
        return self.battery <= 0.0

    def transition(self, sector: int, ue: int, move: int) -> tuple[int, int]:
        """Steps 5-6 without changing the UAV: ``(sector after move, distance to ue)``."""
        after = (sector + MOVE_STEP[move]) % self._n
        return after, self.distance_table[after][ue]

    def act(self, ue: int, move: int) -> Action:
        """Steps 4-6: charge the event's energy, move, and measure the distance to ``ue``."""
        if not 0 <= ue < len(self.ue_sectors):
            raise ValueError(f"policy chose UE {ue}; allowed 0..{len(self.ue_sectors) - 1}")
        if move not in _VALID_MOVES:
            raise ValueError(f"policy chose move {move!r}; allowed 0 (ccw), 1 (cw), 2 (hover)")
        switched = ue != self.active_ue
        row = self.energy_table[1] if move != HOVER else self.energy_table[0]
        energy = row[1] if switched else row[0]
        before = self.sector
        self.sector = (before + MOVE_STEP[move]) % self._n
        d = self.distance_table[self.sector][ue]
        self.battery = max(0.0, self.battery - energy)
        self.active_ue = ue
        return Action(ue, move, before, self.sector, d, energy, switched)

    def service_time(self, service_demand: float, distance: int) -> float:
        """Step 7: the service time ``s * (1 + d / d_max)`` of a relayed packet, for a distance
        ``0 <= d <= d_max`` as ``act`` returns it."""
        return service_demand * self.penalty_table[distance]
