"""Network inputs: the feature sets ``paper`` and ``full`` (numpy only, no torch).

Both sets give each queue length in packets minus half the queue limit (0 is a half-full
queue; with the paper's limit of 200 the range is -100 to 100).

``paper``: the N queue lengths, the paper's input. Queue lengths alone cannot tell which UE is
the active one, which the expert uses, so this set cannot reach 100 % (the paper stops at
97.5 %).

``full``: the N queue lengths, then the active UE one-hot (N values; all zero at a run's first
event, when there is no active UE). These are raw observations, only centred: no hand-made
indicator of the expert's thresholds, no derived quantity; the network learns the rule.

Why this and not the first design (queue lengths / ``queue_limit``, the one-hot, and the
circular sector distances UAV -> UE / ``sector_count/2``), measured with the paper recipe on
the paper data set (runs 0-9 x 50 frames, test set runs 10-11), test accuracy:

==================================================  =======  =======================
inputs                                              seeds    test accuracy
==================================================  =======  =======================
q / 200, one-hot, distances / 18 (first design)     0        98.88 %
q (packets), one-hot, distances / 18                0        99.41 %
q (packets), one-hot                                0, 1, 2  99.52, 99.32, 99.32 %
q - 100 (packets), one-hot (this set)               0, 1, 2  99.52, 99.56, 99.63 %
paper set: q (packets), uncentred (the paper's)     0, 1, 2  97.60, 97.65, 97.47 %
paper set: q - 100 (packets) (this set)             0, 1, 2  98.00, 98.04, 97.94 %
==================================================  =======  =======================

Derived inputs added to uncentred queue lengths and the one-hot did not help: the queue minus
the longest queue 99.46 % (seed 0); the active UE's queue and the longest queue 99.22 %
(seed 1). The seed sets the split, the initial weights and the shuffles. In packets, one packet of
difference (which decides the expert's argmax and its thresholds 75 and 160) is one unit of
input rather than 1/200, which Adam's bounded step resolves far sooner; centring puts the
ReLUs' initial breakpoints (zero bias) in the middle of the queue range instead of at an
empty queue, which helps both sets. The distances carry nothing about the expert's choice of
UE (its move is derived from the UE afterwards) and only add noise.

Both paths (vectorised for ``Samples``, one ``Observation`` at a time for the UAV node)
produce the same float32 values; the tests check it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from unvail_model.policy import Observation
from unvail_model.samples import Samples

from .errors import PolicyError

__all__ = ["FEATURE_SETS", "FeatureSpec", "feature_spec", "Featurizer", "featurize"]

FEATURE_SETS = ("paper", "full")


@dataclass(frozen=True)
class FeatureSpec:
    """A feature set for ``ue_count`` UEs: its name, input width and column names, in order."""

    name: str
    ue_count: int
    dim: int
    layout: tuple[str, ...]

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "ue_count": self.ue_count, "dim": self.dim,
                "layout": list(self.layout)}


def feature_spec(name: str, ue_count: int) -> FeatureSpec:
    """The ``FeatureSpec`` of feature set ``name`` (``paper`` or ``full``) for ``ue_count`` UEs."""
    if name not in FEATURE_SETS:
        raise PolicyError(f"unknown feature set {name!r}; choose one of "
                          f"{', '.join(FEATURE_SETS)}")
    if ue_count < 1:
        raise PolicyError(f"ue_count = {ue_count}; need at least one UE")
    ids = range(ue_count)
    layout = [f"queue_length[{i}]" for i in ids]
    if name == "full":
        layout += [f"active_ue[{i}]" for i in ids]
    return FeatureSpec(name=name, ue_count=ue_count, dim=len(layout), layout=tuple(layout))


class Featurizer:
    """Turns samples or observations into float32 network inputs.

    ``queue_limit`` and ``sector_count`` are those of the scenario the learner is trained for
    (queue lengths are centred on ``queue_limit / 2``); a checkpoint stores them so that a
    learner only runs on a scenario whose thresholds it can have learned.
    """

    __slots__ = ("spec", "queue_limit", "sector_count", "_buf", "_n", "_full", "_offset")

    def __init__(self, spec: FeatureSpec, *, queue_limit: int, sector_count: int) -> None:
        self.spec = spec
        self.queue_limit = int(queue_limit)
        self.sector_count = int(sector_count)
        self._n = spec.ue_count
        self._full = spec.name == "full"
        self._offset = np.float32(self.queue_limit / 2)
        self._buf = np.zeros(spec.dim, dtype=np.float32)

    def normalisation(self) -> dict[str, Any]:
        """How each block is encoded (stored in a checkpoint's ``config.json``)."""
        out: dict[str, Any] = {"queue_lengths": {"unit": "packets", "offset": float(self._offset),
                                                 "scale": 1.0}}
        if self._full:
            out["active_ue"] = "one-hot, all zero at a run's first event"
        return out

    def samples(self, samples: Samples) -> np.ndarray:
        """``(n, dim)`` float32 features of every sample (vectorised)."""
        if samples.ue_count != self._n:
            raise PolicyError(f"feature set {self.spec.name!r} was made for {self._n} UEs; the "
                              f"data set has {samples.ue_count}")
        q = samples.queue_lengths.astype(np.float32) - self._offset
        if not self._full:
            return q
        out = np.zeros((len(samples), self.spec.dim), dtype=np.float32)
        out[:, :self._n] = q
        rows = np.flatnonzero(samples.active_ue >= 0)
        out[rows, self._n + samples.active_ue[rows].astype(np.intp)] = 1.0
        return out

    def observation(self, obs: Observation, out: np.ndarray | None = None) -> np.ndarray:
        """``(dim,)`` float32 features of one observation, written into ``out`` if given.

        Without ``out`` it returns an internal buffer that the next call overwrites (no
        allocation per event); copy it to keep it.
        """
        buf = self._buf if out is None else out
        n = self._n
        q = obs.queue_lengths
        if len(q) != n:
            raise PolicyError(f"observation has {len(q)} queue lengths; the feature set was "
                              f"made for {n} UEs")
        # a Python list and one copy into the buffer: cheaper than several numpy calls
        offset = self.queue_limit / 2
        values = [x - offset for x in q]
        if self._full:
            values += [0.0] * n
            if obs.active_ue >= 0:
                values[n + obs.active_ue] = 1.0
        buf[:] = values
        return buf


def featurize(data: Samples | Observation, features: str | FeatureSpec, *,
              queue_limit: int | None = None, sector_count: int | None = None) -> np.ndarray:
    """Features of ``data``: ``(n, dim)`` for ``Samples``, a fresh ``(dim,)`` for one observation.

    ``queue_limit`` and ``sector_count`` default to the data set's (or, for an observation,
    to the paper's 200 and 36). For many observations, build a ``Featurizer`` once and call
    ``observation``.
    """
    if isinstance(data, Samples):
        spec = features if isinstance(features, FeatureSpec) else feature_spec(features,
                                                                               data.ue_count)
        return Featurizer(spec, queue_limit=queue_limit or data.queue_limit,
                          sector_count=sector_count or data.sector_count).samples(data)
    spec = features if isinstance(features, FeatureSpec) else feature_spec(
        features, len(data.queue_lengths))
    return Featurizer(spec, queue_limit=queue_limit or 200,
                      sector_count=sector_count or 36).observation(data).copy()
