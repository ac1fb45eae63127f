"""What the Gymnasium environment and the PPO baseline are configured with, without importing
Gymnasium or stable-baselines3: the reward names and weights (``unvail_policy.env``) and
``RlConfig`` (``unvail_policy.rl``). The CLI builds its arguments from these, so a command
line never needs the RL packages to start."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

from .errors import PolicyError

__all__ = ["REWARDS", "RewardWeights", "RlConfig"]

REWARDS = ("weighted", "delivered", "drops", "energy", "edt")


@dataclass(frozen=True)
class RewardWeights:
    """The weights of the ``"weighted"`` reward: ``delivered * [packet relayed] - drops *
    dropped - energy * energy - time * service time``."""

    delivered: float = 1.0
    drops: float = 1.0
    energy: float = 0.5
    time: float = 1.0



@dataclass(frozen=True)
class RlConfig:
    """What ``train_ppo`` trains on and for how long."""

    loads: tuple[float, ...] = (0.1, 0.25, 0.5, 0.75, 1.0, 1.25, 1.5)
    rates: tuple[tuple[float, ...], ...] = ()   # empty: the scenario's own rates only
    episode_frames: int = 2
    steps: int = 2_000_000
    cpu_minutes: float = 15.0
    seed: int = 0
    reward: str = "weighted"
    weights: RewardWeights = field(default_factory=RewardWeights)
    hidden: tuple[int, ...] = (64, 64)
    n_envs: int = 8         # environments stepped together (one batched forward per step)
    n_steps: int = 256      # steps per environment and rollout
    batch_size: int = 256
    learning_rate: float = 3e-4
    gamma: float = 0.99
    ent_coef: float = 0.01
    threads: int = 1        # torch threads: small layers; more threads only spin (measured)

    def __post_init__(self) -> None:
        if not self.loads or any(not (x > 0) for x in self.loads):
            raise PolicyError(f"loads {list(self.loads)}: give one or more loads > 0")
        if self.episode_frames < 1 or self.steps < 1 or not self.cpu_minutes > 0:
            raise PolicyError("episode_frames and steps must be >= 1 and cpu_minutes > 0")
        if self.n_envs < 1 or self.n_steps < 1 or self.batch_size > self.n_envs * self.n_steps:
            raise PolicyError(f"batch_size {self.batch_size} is larger than a rollout "
                              f"(n_envs x n_steps = {self.n_envs * self.n_steps})")

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["weights"] = asdict(self.weights)
        return d
