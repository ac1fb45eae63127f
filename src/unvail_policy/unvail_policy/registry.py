"""``make_policy``: a UAV policy by name, as the ``policy`` ROS parameter and the CLI give it.

Only ``bc`` imports torch (to read the checkpoint), so a node running the expert starts fast.
"""

from __future__ import annotations

from pathlib import Path

from unvail_model.policy import ExpertPolicy, Policy

from .baselines import (
    MaxQueuePolicy,
    MaxWeightPolicy,
    NearestPolicy,
    ProportionalFairPolicy,
    RoundRobinPolicy,
)
from .errors import PolicyError

__all__ = ["POLICY_NAMES", "make_policy"]

#: The policies ``make_policy`` knows, in the order help texts list them.
POLICY_NAMES = ("expert", "bc", "rl", "max_queue", "round_robin", "max_weight", "nearest",
                "proportional_fair", "human")


def make_policy(name: str, *, model_path: str | Path | None = None) -> Policy:
    """The policy called ``name``.

    ``bc`` needs ``model_path``, a checkpoint directory written by ``unvail train``, and ``rl``
    one written by ``unvail train-rl`` (the PPO baseline, ``unvail_policy.rl_policy``); the
    other policies ignore it (so one parameter file can serve every policy). Raises
    ``PolicyError`` for an unknown name (listing the choices) and ``CheckpointError`` for a bad
    checkpoint.
    """
    if name == "expert":
        return ExpertPolicy()
    if name == "max_queue":
        return MaxQueuePolicy()
    if name == "round_robin":
        return RoundRobinPolicy()
    if name == "max_weight":
        return MaxWeightPolicy()
    if name == "nearest":
        return NearestPolicy()
    if name == "proportional_fair":
        return ProportionalFairPolicy()
    if name == "human":  # commands come from the UAV node's /uav/command (unvail_teleop)
        from .human import HumanPolicy

        return HumanPolicy()
    if name == "bc":
        if model_path is None or str(model_path) == "":
            raise PolicyError("policy 'bc' needs model_path: the checkpoint directory written "
                              "by 'unvail train --out DIR'")
        from .bc_policy import BcPolicy

        return BcPolicy.from_checkpoint(model_path)
    if name == "rl":
        if model_path is None or str(model_path) == "":
            raise PolicyError("policy 'rl' needs model_path: the checkpoint directory written "
                              "by 'unvail train-rl --out DIR'")
        from .rl_policy import RlPolicy

        return RlPolicy.from_checkpoint(model_path)
    raise PolicyError(f"unknown policy {name!r}; choose one of {', '.join(POLICY_NAMES)}")
