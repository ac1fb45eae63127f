"""Network inputs: the feature sets ``paper`` and ``full`` (numpy only, no torch).

``paper``: the N queue lengths as floats, unscaled, exactly the paper's input. Queue lengths
alone cannot tell which UE is the active one, which the expert uses, so this set cannot reach
100 %.

``full``: raw quantities the expert's decision depends on, scaled to about [0, 1]:
queue lengths / ``queue_limit`` (N), the active UE one-hot (N; all zero at a run's first event),
and the circular sector distance from the UAV (before the move) to each UE / ``sector_count/2``
(N). No hand-made indicator of the expert's thresholds is included: the network has to learn
the rule from these raw inputs. (Distances do not affect the expert's choice of UE; they are
there so that a learner of other demonstrators could use them.)

Both paths (vectorised for ``Samples``, and one ``Observation`` at a time for the UAV node)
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
        layout += [f"active_ue[{i}]" for i in ids] + [f"distance[{i}]" for i in ids]
    return FeatureSpec(name=name, ue_count=ue_count, dim=len(layout), layout=tuple(layout))


class Featurizer:
    """Turns samples or observations into float32 network inputs for one scenario layout.

    ``queue_limit`` and ``sector_count`` fix the scales of the ``full`` set (the paper set
    ignores them); a checkpoint stores them so that the learner sees what it was trained on.
    """

    __slots__ = ("spec", "queue_limit", "sector_count", "_q_scale", "_buf", "_n",
                 "_half")

    def __init__(self, spec: FeatureSpec, *, queue_limit: int, sector_count: int) -> None:
        self.spec = spec
        self.queue_limit = int(queue_limit)
        self.sector_count = int(sector_count)
        self._n = spec.ue_count
        self._half = self.sector_count // 2
        full = spec.name == "full"
        self._q_scale = np.float32(1.0 / self.queue_limit) if full else np.float32(1.0)
        self._buf = np.zeros(spec.dim, dtype=np.float32)

    def normalisation(self) -> dict[str, Any]:
        """What the features are divided by (stored in a checkpoint's ``config.json``)."""
        if self.spec.name == "paper":
            return {"queue_lengths": 1.0}
        return {"queue_lengths": float(self.queue_limit), "active_ue": "one-hot",
                "distances": float(self._half)}

    def samples(self, samples: Samples) -> np.ndarray:
        """``(n, dim)`` float32 features of every sample (vectorised)."""
        if samples.ue_count != self._n:
            raise PolicyError(f"feature set {self.spec.name!r} was made for {self._n} UEs; the "
                              f"data set has {samples.ue_count}")
        n = len(samples)
        q = samples.queue_lengths.astype(np.float32) * self._q_scale
        if self.spec.name == "paper":
            return q
        out = np.zeros((n, self.spec.dim), dtype=np.float32)
        out[:, :self._n] = q
        rows = np.flatnonzero(samples.active_ue >= 0)
        out[rows, self._n + samples.active_ue[rows].astype(np.intp)] = 1.0
        d = samples.ue_sectors.astype(np.int16) - samples.uav_sector.astype(np.int16)[:, None]
        d = np.abs(d)
        d = np.where(d > self._half, self.sector_count - d, d)
        out[:, 2 * self._n:] = d * (1.0 / self._half)   # in float64, as the observation path
        return out

    def observation(self, obs: Observation) -> np.ndarray:
        """``(dim,)`` float32 features of one observation.

        Returns an internal buffer that the next call overwrites (no allocation per event);
        copy it to keep it.
        """
        buf = self._buf
        n = self._n
        q = obs.queue_lengths
        if len(q) != n:
            raise PolicyError(f"observation has {len(q)} queue lengths; the feature set was "
                              f"made for {n} UEs")
        buf[:n] = q
        if self.spec.name == "paper":
            return buf
        buf[:n] *= self._q_scale
        buf[n:2 * n] = 0.0
        if obs.active_ue >= 0:
            buf[n + obs.active_ue] = 1.0
        uav, half, count = obs.uav_sector, self._half, self.sector_count
        scale = 1.0 / half
        for i, s in enumerate(obs.ue_sectors):
            d = abs(s - uav)
            buf[2 * n + i] = (count - d if d > half else d) * scale
        return buf


def featurize(data: Samples | Observation, features: str | FeatureSpec, *,
              queue_limit: int | None = None, sector_count: int | None = None) -> np.ndarray:
    """Features of ``data``: ``(n, dim)`` for ``Samples``, a fresh ``(dim,)`` for one observation.

    For ``Samples`` the scales default to the data set's ``queue_limit`` and ``sector_count``;
    for an ``Observation`` pass them (they are not part of it). For many observations, build a
    ``Featurizer`` once and call ``observation``.
    """
    if isinstance(data, Samples):
        spec = features if isinstance(features, FeatureSpec) else feature_spec(features,
                                                                               data.ue_count)
        return Featurizer(spec, queue_limit=queue_limit or data.queue_limit,
                          sector_count=sector_count or data.sector_count).samples(data)
    if queue_limit is None or sector_count is None:
        raise PolicyError("featurize(observation) needs queue_limit and sector_count (the "
                          "scenario's); an Observation does not carry them")
    spec = features if isinstance(features, FeatureSpec) else feature_spec(
        features, len(data.queue_lengths))
    return Featurizer(spec, queue_limit=queue_limit,
                      sector_count=sector_count).observation(data).copy()
