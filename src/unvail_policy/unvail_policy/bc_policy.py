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
        self._featurizer.observation(obs, out=views[0])
        last = len(ext_w) - 1
        for j in range(last):
            v = views[j + 1]
            np.dot(ext_in[j], ext_w[j], out=v)
            np.maximum(v, zero, out=v)
        np.dot(ext_in[last], ext_w[last], out=self._out)
        return self._out

    def decide(self, obs: Observation) -> tuple[int, int]:
        k = int(self.logits(obs).argmax())
        return k, movement_rule(obs.uav_sector, obs.ue_sectors[k], self._sector_count)

    def logits_batch(self, x: np.ndarray) -> np.ndarray:
        """``(n, N)`` outputs of the numpy forward pass for feature rows ``x`` ``(n, dim)``."""
        h = np.asarray(x, dtype=np.float32)
        for w, b in self._hidden:
            h = np.maximum(h @ w + b, 0.0)
        return h @ self._w_out + self._b_out

    def decide_batch(self, samples: Samples) -> tuple[np.ndarray, np.ndarray]:
        """``(ue, move)`` int8 arrays of the decisions on every sample's state (offline checks).

        Uses the same numpy forward pass as ``decide``, vectorised.
        """
        if samples.ue_count != self.model.ue_count:
            raise PolicyError(f"{self.source} schedules {self.model.ue_count} UEs; the data "
                              f"set has {samples.ue_count}")
        ue = self.logits_batch(self._featurizer.samples(samples)).argmax(1).astype(np.int8)
        target = samples.ue_sectors[np.arange(len(samples)), ue]
        return ue, movement_rule_batch(samples.uav_sector, target, samples.sector_count)
