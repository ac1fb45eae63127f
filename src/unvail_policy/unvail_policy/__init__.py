"""UAV policies: the registry, baselines, and behavioural cloning (features, network, training,
checkpoints, the learner as a policy).

Importing this package does not import torch: ``make_policy("expert")`` and the baselines stay
light, and the torch-based names (``BcPolicy``, ``train_from_files``, ``load_checkpoint``, ...)
are loaded on first use. The training function itself is ``unvail_policy.train.train`` (the
package attribute ``train`` is that submodule).
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from .baselines import MaxQueuePolicy, RoundRobinPolicy
from .errors import CheckpointError, PolicyError
from .features import FEATURE_SETS, FeatureSpec, Featurizer, feature_spec, featurize
from .registry import POLICY_NAMES, make_policy

if TYPE_CHECKING:
    from .bc_policy import BcPolicy
    from .checkpoint import TrainedModel, load_checkpoint, save_checkpoint
    from .network import BcNetwork, NetworkConfig
    from .train import EvalResult, TrainConfig, TrainResult, evaluate_samples, train_from_files

_LAZY = {
    "BcPolicy": "bc_policy",
    "TrainedModel": "checkpoint", "load_checkpoint": "checkpoint",
    "save_checkpoint": "checkpoint",
    "BcNetwork": "network", "NetworkConfig": "network",
    "EvalResult": "train", "TrainConfig": "train", "TrainResult": "train",
    "evaluate_samples": "train", "train_from_files": "train",
}

__all__ = [
    "POLICY_NAMES", "make_policy", "MaxQueuePolicy", "RoundRobinPolicy", "PolicyError",
    "CheckpointError", "FEATURE_SETS", "FeatureSpec", "Featurizer", "feature_spec",
    "featurize",
    # loaded lazily (torch):
    "BcPolicy", "TrainedModel", "load_checkpoint", "save_checkpoint", "BcNetwork",
    "NetworkConfig", "EvalResult", "TrainConfig", "TrainResult", "evaluate_samples",
    "train_from_files",
]


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'unvail_policy' has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{module}", __name__), name)
    globals()[name] = value
    return value
