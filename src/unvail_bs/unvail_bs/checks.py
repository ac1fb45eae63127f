"""What the BS says when an answer cannot be right (the checks themselves stay inline in
``BsNode``'s callbacks, which run at every event; docs/faults.md, "Answers that cannot be
right")."""

from __future__ import annotations

__all__ = ["bsr_detail", "relay_detail"]


def bsr_detail(q: float, dropped: float, generated: float, sector: float, na: float,
               mirror: float, limit: float, expected_generated: float,
               expected_sector: float, t: float) -> str:
    """A BSR that contradicts the BS's mirror of the UE."""
    return (f"reported queue_length {q:g}, dropped {dropped:g}, generated {generated:g}, "
            f"sector {sector:g}, next_arrival {na:g}; the BS expected a queue of "
            f"{mirror:g}..{limit:g} (full if it drops), generated {expected_generated:g}, "
            f"sector {expected_sector:g}, next_arrival >= {t:g}")


def relay_detail(ue: float, delivered: float, demand: float, active: float, before: float,
                 battery: float, energy: float, buffer: float, last_ue: float | None,
                 last_sector: float, last_battery: float) -> str:
    """A relay that contradicts the mirror of the served UE's buffer or the UAV's last relay
    (``last_ue`` ``None``: the attempt's first relay, nothing to continue)."""
    first = last_ue is None
    return (f"relayed ue {ue:g} (delivered {delivered:g}, service_demand {demand:g}), "
            f"active_ue {active:g}, uav_sector_before {before:g}, battery {battery!r}, energy "
            f"{energy!r}; the BS expected a packet iff the buffer of {buffer:g} is not empty"
            + ("" if first else
               f", active_ue {last_ue:g}, uav_sector_before {last_sector:g}, battery "
               f"{max(0.0, last_battery - energy)!r}"))
