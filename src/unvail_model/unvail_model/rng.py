"""Explicit, named random streams: one ``np.random.Generator`` per (seed, run, stream).

Every random draw of a run comes from a stream named here, so the same seed gives the same run
whatever engine, process layout or node start order is used.
"""

from __future__ import annotations

import numpy as np

__all__ = ["stream", "TRAFFIC", "BATTERY", "MOBILITY", "SPLIT", "PERTURB"]

TRAFFIC = 0        # + ue_id: arrivals and service demands of UE i
BATTERY = 1_000    # the UAV's initial battery
MOBILITY = 2_000   # + ue_id: UE i's Brownian motion (positions only, never decisions)
SPLIT = 3_000      # train / validation split of data sets
PERTURB = 4_000    # + DAgger round: perturbed copies of the states a learner visited


def stream(seed: int, run: int, kind: int) -> np.random.Generator:
    """The generator of stream ``kind`` in run ``run`` of seed ``seed``."""
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence(seed,
                                                                      spawn_key=(run, kind))))
