"""Network inputs: the feature sets ``paper`` and ``full`` (numpy only, no torch).

``paper``: the N queue lengths, the paper's input, each in packets minus half the queue limit
(0 is a half-full queue; with the paper's limit of 200 the range is -100 to 100). Queue
lengths alone cannot tell which UE is the active one, which the expert uses, so this set
cannot reach 100 % (the paper stops at 97.5 %).

``full``: each queue length as a **thermometer code** (Buckman et al., *Thermometer Encoding:
One Hot Way To Resist Adversarial Examples*, ICLR 2018), then the active UE one-hot. UE ``i``'s
queue length ``q`` gives ``queue_limit`` inputs ``queue_length[i]>=j`` for ``j = 1 ..
queue_limit``, 1 where ``q >= j`` and 0 elsewhere (their sum is ``q``, so the code holds the
queue length itself); the one-hot has N values, all zero at a run's first event, when there is
no active UE. With the paper's 5 UEs and limit 200 that is 1 005 inputs. These are raw
observations: no indicator of the expert's thresholds (every threshold 1..200 has its input),
no derived quantity; the network learns the rule.

Why a thermometer code. The expert's decisions turn on exact integers: ``q_p < 75``, ``200 -
q_i < 40`` and ties of the longest queue going to the lowest id. With queue lengths as numbers
a ReLU network has to place a boundary between 74 and 75 by the balance of its weights, and
gradient descent leaves it a packet or two off; in closed loop the learner then stays one
packet too long, the queues go where the expert never takes them, and the mean EDT per frame
moves by tens of per cent (``docs/dagger.md``). With the thermometer code every threshold is
one input, so a boundary falls between two integers by construction. The first dense layer on
this code is the same as adding one learnt vector per queue length (``sum_i
cumsum(W_i)[q_i]``), so the learner keeps the sharing between neighbouring queue lengths that a
one-hot code of the values would lose. Measured with the paper recipe on the paper data set
(runs 0-9 x 50 frames; test set runs 10-11; seed 0):

==================================================  =========  ==============================
inputs                                              test acc.  closed loop, BC alone
==================================================  =========  ==============================
q - 100 (packets), one-hot (the previous ``full``)  99.52 %    agreement 94.4 %, EDT -70.5 %,
                                                               drops +8.4 %
thermometer code, one-hot (this ``full``)           99.88 %    agreement 99.4 %, EDT -0.85 %,
                                                               drops +0.82 %
paper set: q - 100 (packets)                        98.00 %    --
==================================================  =========  ==============================

(Closed loop: the learner against the expert on runs 1000-1004 x 50 frames, direct engine,
mean per frame relative to the expert; ``docs/dagger.md`` has DAgger on top.) The cost is the
width, 1 005 inputs instead of 10, and mostly hidden: the UAV node turns the first layer into
a sum of table rows (``BcPolicy``), and training never builds the code (the first layer trains
on the batch's queue lengths, ``_fastmlp``); what remains is Adam on 40 x 1 006 weights
instead of 40 x 11 (``benchmarks/train.py`` measures both sets side by side).

Earlier designs (test accuracy, paper recipe): q / 200 with the one-hot and the sector
distances / 18, 98.88 %; q in packets with the one-hot, 99.52 / 99.32 / 99.32 % (seeds 0-2);
centred, 99.52 / 99.56 / 99.63 %. The sector distances carry nothing about the expert's choice
of UE (its move is derived from the UE afterwards) and only added noise. For the paper set,
centring the queue lengths puts the ReLUs' initial breakpoints (zero bias) in the middle of the
queue range instead of at an empty queue: 98.00 / 98.04 / 97.94 % against 97.60 / 97.65 /
97.47 % uncentred.

Both paths (vectorised for ``Samples`` and arrays, one ``Observation`` at a time for the UAV
node) produce the same float32 values; the tests check it. A thermometer-coded data set is
``queue_limit`` times wider than its queue lengths, so evaluation codes it a chunk at a time
(``Featurizer.encode``) instead of holding the whole matrix.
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
    """A feature set for ``ue_count`` UEs and queues of ``queue_limit`` packets: its name,
    input width and column names, in order."""

    name: str
    ue_count: int
    dim: int
    layout: tuple[str, ...]
    queue_limit: int = 200

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "ue_count": self.ue_count, "queue_limit": self.queue_limit,
                "dim": self.dim, "layout": list(self.layout)}


def feature_spec(name: str, ue_count: int, queue_limit: int = 200) -> FeatureSpec:
    """The ``FeatureSpec`` of feature set ``name`` (``paper`` or ``full``) for ``ue_count`` UEs
    whose queues hold ``queue_limit`` packets (the width of ``full``'s thermometer code)."""
    if name not in FEATURE_SETS:
        raise PolicyError(f"unknown feature set {name!r}; choose one of "
                          f"{', '.join(FEATURE_SETS)}")
    if ue_count < 1:
        raise PolicyError(f"ue_count = {ue_count}; need at least one UE")
    if queue_limit < 1:
        raise PolicyError(f"queue_limit = {queue_limit}; need at least one packet")
    ids = range(ue_count)
    if name == "full":
        layout = [f"queue_length[{i}]>={j}" for i in ids for j in range(1, queue_limit + 1)]
        layout += [f"active_ue[{i}]" for i in ids]
    else:
        layout = [f"queue_length[{i}]" for i in ids]
    return FeatureSpec(name=name, ue_count=ue_count, dim=len(layout), layout=tuple(layout),
                       queue_limit=int(queue_limit))


class Featurizer:
    """Turns samples or observations into float32 network inputs.

    ``queue_limit`` and ``sector_count`` are those of the scenario the learner is trained for
    (``paper`` centres queue lengths on ``queue_limit / 2``; ``full`` codes 1..``queue_limit``);
    a checkpoint stores them so that a learner only runs on a scenario whose thresholds it can
    have learned.
    """

    __slots__ = ("spec", "queue_limit", "sector_count", "_buf", "_n", "_full", "_offset",
                 "_levels")

    def __init__(self, spec: FeatureSpec, *, queue_limit: int, sector_count: int) -> None:
        if spec.name == "full" and spec.queue_limit != int(queue_limit):
            raise PolicyError(f"feature set 'full' was made for queues of {spec.queue_limit} "
                              f"packets, not {queue_limit}; build it with feature_spec(..., "
                              f"queue_limit={queue_limit})")
        self.spec = spec
        self.queue_limit = int(queue_limit)
        self.sector_count = int(sector_count)
        self._n = spec.ue_count
        self._full = spec.name == "full"
        self._offset = np.float32(self.queue_limit / 2)
        self._levels = np.arange(1, self.queue_limit + 1, dtype=np.int16)
        self._buf = np.zeros(spec.dim, dtype=np.float32)

    def normalisation(self) -> dict[str, Any]:
        """How each block is encoded (stored in a checkpoint's ``config.json``)."""
        if not self._full:
            return {"queue_lengths": {"unit": "packets", "offset": float(self._offset),
                                      "scale": 1.0}}
        return {"queue_lengths": {"code": "thermometer", "levels": [1, self.queue_limit],
                                  "what": "queue_length[i]>=j is 1.0 if UE i's queue holds "
                                          "at least j packets, else 0.0"},
                "active_ue": "one-hot, all zero at a run's first event"}

    def encode(self, queue_lengths: np.ndarray, active_ue: np.ndarray | None = None
               ) -> np.ndarray:
        """``(n, dim)`` float32 features of the states ``queue_lengths`` ``(n, N)`` with the
        active UEs ``active_ue`` ``(n,)`` (-1: a run's first event; ignored by ``paper``).

        The rows are ``encode_transposed``'s columns, copied row-major (one coding path)."""
        q = np.asarray(queue_lengths)
        if q.ndim != 2 or q.shape[1] != self._n:
            raise PolicyError(f"feature set {self.spec.name!r} was made for {self._n} UEs; the "
                              f"states have shape {q.shape}")
        if self._full and active_ue is None:
            raise PolicyError("feature set 'full' needs the active UE of every state")
        out = np.empty((self.spec.dim, len(q)), dtype=np.float32)
        return np.ascontiguousarray(self.encode_transposed(q, active_ue, out).T)

    def encode_transposed(self, queue_lengths: np.ndarray, active_ue: np.ndarray | None,
                          out: np.ndarray) -> np.ndarray:
        """``encode`` transposed, written into ``out`` ``(dim, n)`` float32: the training
        loop's column layout, and the one coding path (``encode`` returns its transpose;
        writing columns is three times faster than coding rows and transposing them)."""
        q = np.asarray(queue_lengths)
        n = len(q)
        if out.shape != (self.spec.dim, n):
            raise PolicyError(f"out has shape {out.shape}; expected {(self.spec.dim, n)}")
        if not self._full:
            np.subtract(q.T, self._offset, out=out, casting="unsafe")
            return out
        limit, levels = self.queue_limit, self._levels[:, None]
        qt = q.T
        for i in range(self._n):
            np.less_equal(levels, qt[i][None, :], out=out[i * limit:(i + 1) * limit],
                          casting="unsafe")
        onehot = out[self._n * limit:]
        onehot[:] = 0.0
        p = np.asarray(active_ue).astype(np.intp)
        cols = np.flatnonzero(p >= 0)
        onehot[p[cols], cols] = 1.0
        return out

    def samples(self, samples: Samples) -> np.ndarray:
        """``(n, dim)`` float32 features of every sample (vectorised; for a large data set
        with ``full``, ``encode`` slices of it instead)."""
        if samples.ue_count != self._n:
            raise PolicyError(f"feature set {self.spec.name!r} was made for {self._n} UEs; the "
                              f"data set has {samples.ue_count}")
        return self.encode(samples.queue_lengths, samples.active_ue)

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
        if self._full:
            limit = self.queue_limit
            buf[:] = 0.0
            for i, v in enumerate(q):
                if v > 0:
                    start = i * limit
                    buf[start:start + min(v, limit)] = 1.0
            if obs.active_ue >= 0:
                buf[n * limit + obs.active_ue] = 1.0
            return buf
        # a Python list and one copy into the buffer: cheaper than several numpy calls
        offset = self.queue_limit / 2
        buf[:] = [x - offset for x in q]
        return buf


def featurize(data: Samples | Observation, features: str | FeatureSpec, *,
              queue_limit: int | None = None, sector_count: int | None = None) -> np.ndarray:
    """Features of ``data``: ``(n, dim)`` for ``Samples``, a fresh ``(dim,)`` for one observation.

    ``queue_limit`` and ``sector_count`` default to the data set's (or, for an observation,
    to the paper's 200 and 36). For many observations, build a ``Featurizer`` once and call
    ``observation``.
    """
    if isinstance(data, Samples):
        limit = queue_limit or data.queue_limit
        spec = features if isinstance(features, FeatureSpec) else feature_spec(
            features, data.ue_count, limit)
        return Featurizer(spec, queue_limit=limit,
                          sector_count=sector_count or data.sector_count).samples(data)
    limit = queue_limit or 200
    spec = features if isinstance(features, FeatureSpec) else feature_spec(
        features, len(data.queue_lengths), limit)
    return Featurizer(spec, queue_limit=limit,
                      sector_count=sector_count or 36).observation(data).copy()
