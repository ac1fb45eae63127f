"""``BcPolicy``: the behavioural-cloning learner as a UAV policy.

The network chooses the UE (argmax of its outputs; the softmax does not change the argmax, so
it is skipped); the move comes from the movement rule, as in the paper. Decisions run a numpy
float32 forward pass on weights copied from the torch network once, which costs a few
microseconds per event where a torch call costs tens (``benchmarks/policy.py`` measures both).
The numpy and torch forward passes sum in different orders, so their logits can differ in the
last float32 bits; decisions differ only at exact near-ties (the tests compare them).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from unvail_model.config import ScenarioConfig
from unvail_model.orbit import movement_rule, movement_rule_batch
from unvail_model.policy import Observation
from unvail_model.samples import Samples

from .checkpoint import TrainedModel, load_checkpoint
from .errors import PolicyError

__all__ = ["BcPolicy", "movement_rule_batch"]


class BcPolicy:
    """A trained learner that schedules the UAV (implements ``unvail_model.policy.Policy``)."""

    name = "bc"

    def __init__(self, model: TrainedModel, *, source: str = "the model") -> None:
        self.model = model
        self.source = source
        self._featurizer = model.featurizer()
        layers = model.network.numpy_layers()
        self._hidden = layers[:-1]
        self._w_out, self._b_out = layers[-1]
        # decide(): each layer's input with a constant 1 appended, and the bias as the weight
        # matrix's last row, so one np.dot per layer does the affine map
        self._ext_w = [np.ascontiguousarray(np.vstack([w, b[None, :]]), dtype=np.float32)
                       for w, b in layers]
        self._ext_in = [np.ones(w.shape[0], dtype=np.float32) for w in self._ext_w]
        self._in_views = [a[:-1] for a in self._ext_in]
        self._out = np.empty(self._w_out.shape[1], dtype=np.float32)
        self._zero = np.float32(0.0)   # a float32 scalar spares np.maximum a conversion
        self._sector_count = model.sector_count
        self._table = False
        if model.features.name == "full":
            self._build_tables(*layers[0])

    def _build_tables(self, w: np.ndarray, b: np.ndarray) -> None:
        """The first layer on the thermometer code as lookups (``features``): UE ``i``'s
        columns ``queue_length[i]>=j`` add up to ``sum_{j <= q_i} w[j]``, a row of a table, so
        a sum of N rows replaces a product with ``N * queue_limit + N`` inputs. UE 0's table
        also holds the bias and the active UE's column (one block of rows per active UE, and
        one for none), so an event adds exactly N rows.

        Rows of ``self._rows``: UE 0 with queue length ``q`` and active UE ``p`` (``N``: none)
        at ``p * (limit + 1) + q``; UE ``i >= 1`` at ``(N + i) * (limit + 1) + q``. Sums are
        taken in float64 and rounded once to float32."""
        n, limit = self.model.ue_count, self.model.queue_limit
        per_ue = w[:n * limit].astype(np.float64).reshape(n, limit, -1)
        table = np.zeros((n, limit + 1, w.shape[1]), dtype=np.float64)
        np.cumsum(per_ue, axis=1, out=table[:, 1:])
        active = np.vstack([w[n * limit:].astype(np.float64), np.zeros((1, w.shape[1]))])
        ue0 = table[0][None, :, :] + active[:, None, :] + b.astype(np.float64)
        rows = np.vstack([ue0.reshape(-1, w.shape[1]),
                          table[1:].reshape(-1, w.shape[1])]).astype(np.float32)
        self._rows = rows
        self._row_list = list(rows)   # indexing a list of rows is cheaper than the array
        self._table = True
        self._limit = limit
        self._stride = limit + 1
        self._ue_base = [0] + [(n + i) * (limit + 1) for i in range(1, n)]

    def _first_layer(self, queue_lengths: tuple[int, ...], active_ue: int,
                     out: np.ndarray) -> None:
        rows, limit, base = self._row_list, self._limit, self._ue_base
        p = active_ue if active_ue >= 0 else self.model.ue_count
        v = queue_lengths[0]
        h = rows[p * self._stride + (v if v < limit else limit)].copy()
        for i in range(1, len(queue_lengths)):
            v = queue_lengths[i]
            h += rows[base[i] + (v if v < limit else limit)]
        np.maximum(h, self._zero, out=out)

    @classmethod
    def from_checkpoint(cls, path: str | Path) -> BcPolicy:
        """Load the checkpoint directory ``path`` (raises ``CheckpointError`` if it is bad)."""
        return cls(load_checkpoint(path), source=f"checkpoint {path}")

    def reset(self, scenario: ScenarioConfig, ue_sectors: tuple[int, ...]) -> None:
        """Start a run; raises ``CheckpointError`` if the learner does not fit ``scenario``."""
        self.model.check_fits(scenario, source=self.source)
        if len(ue_sectors) != self.model.ue_count:
            raise PolicyError(f"{self.source} schedules {self.model.ue_count} UEs; the run has "
                              f"{len(ue_sectors)} UE sectors")
        self._sector_count = scenario.sector_count

    def logits(self, obs: Observation) -> np.ndarray:
        """The network's outputs before the softmax for one observation (internal buffer)."""
        ext_in, views, ext_w, zero = self._ext_in, self._in_views, self._ext_w, self._zero
        last = len(ext_w) - 1
        first = 0
        if self._table:
            if len(obs.queue_lengths) != self.model.ue_count:
                raise PolicyError(f"observation has {len(obs.queue_lengths)} queue lengths; "
                                  f"{self.source} schedules {self.model.ue_count} UEs")
            self._first_layer(obs.queue_lengths, obs.active_ue, views[1])
            first = 1
        else:
            self._featurizer.observation(obs, out=views[0])
        for j in range(first, last):
            v = views[j + 1]
            np.dot(ext_in[j], ext_w[j], out=v)
            np.maximum(v, zero, out=v)
        np.dot(ext_in[last], ext_w[last], out=self._out)
        return self._out

    def decide(self, obs: Observation) -> tuple[int, int]:
        k = int(self.logits(obs).argmax())
        return k, movement_rule(obs.uav_sector_before, obs.ue_sectors[k], self._sector_count)

    def logits_batch(self, x: np.ndarray) -> np.ndarray:
        """``(n, N)`` outputs of the numpy forward pass for feature rows ``x`` ``(n, dim)``."""
        h = np.asarray(x, dtype=np.float32)
        for w, b in self._hidden:
            h = np.maximum(h @ w + b, 0.0)
        out: np.ndarray = h @ self._w_out + self._b_out
        return out

    def decide_batch(self, samples: Samples) -> tuple[np.ndarray, np.ndarray]:
        """``(ue, move)`` int8 arrays of the decisions on every sample's state (offline checks).

        Uses the same numpy forward pass as ``decide``, vectorised.
        """
        if samples.ue_count != self.model.ue_count:
            raise PolicyError(f"{self.source} schedules {self.model.ue_count} UEs; the data "
                              f"set has {samples.ue_count}")
        ue = np.empty(len(samples), dtype=np.int8)
        rows = 16_384   # the ``full`` code is queue_limit times wider than the states
        for s in range(0, len(samples), rows):
            q, p = samples.queue_lengths[s:s + rows], samples.active_ue[s:s + rows]
            if not self._table:
                ue[s:s + rows] = self.logits_batch(self._featurizer.encode(q, p)).argmax(1)
                continue
            # the first layer as decide() computes it: the same rows, added in the same order
            n_ue = q.shape[1]
            qc = np.minimum(q, self._limit).astype(np.intp)
            pa = np.where(p >= 0, p.astype(np.intp), n_ue)
            h = self._rows[pa * self._stride + qc[:, 0]]
            for i in range(1, n_ue):
                h += self._rows[self._ue_base[i] + qc[:, i]]
            h = np.maximum(h, 0.0)
            for w, b in self._hidden[1:]:
                h = np.maximum(h @ w + b, 0.0)
            ue[s:s + rows] = (h @ self._w_out + self._b_out).argmax(1)
        target = samples.ue_sectors[np.arange(len(samples)), ue]
        return ue, movement_rule_batch(samples.uav_sector_before, target,
                                       samples.sector_count)
