"""The reinforcement-learning baseline: PPO (stable-baselines3) on ``unvail/Relay-v0``.

The agent sees ``RlFeatures`` (``unvail_policy.rl_policy``: queue fills, which queues hold a
packet, the sector distances, the active UE); the move follows the paper's rule, as for every
learner. Its actor is a plain MLP with ReLUs; after training its layers are saved as an RL
checkpoint (format version, SHA-256 of the weights) that ``RlPolicy`` runs with numpy alone:
in the direct engine, in the UAV node (``policy: rl`` with ``model_path``) and in
``unvail sweep`` (``rl:DIR``).

Training draws, at every episode, one scenario of the mix: each rates vector scaled by each
load (``RlConfig.loads``), one run of ``episode_frames`` frames. It stops at ``steps``
environment steps or once the process has used ``cpu_minutes`` of CPU time, whichever comes
first (checked after every rollout). stable-baselines3 is the optional extra ``rl``
(``pip install ".[rl]"``, ``requirements-rl.txt``); importing this module does not import it.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from unvail_model import ScenarioConfig
from unvail_model.output import write_atomic
from unvail_model.policy import Observation

from .env import RelayEnv
from .errors import PolicyError
from .rl_config import RlConfig
from .rl_policy import RlFeatures, RlPolicy, save_rl_checkpoint

__all__ = ["RlConfig", "RlResult", "FeatureObservation", "ScenarioMix", "train_ppo",
           "require_sb3", "TRAINER"]

TRAINER = "ppo"
CURVE_FILE = "curve.csv"
RESULT_FILE = "rl.json"
SB3_FILE = "ppo.zip"


def require_sb3() -> Any:
    """The ``stable_baselines3`` module, or a ``PolicyError`` that says how to install it."""
    try:
        import stable_baselines3
    except ImportError as err:
        raise PolicyError("the PPO baseline needs stable-baselines3, the optional extra 'rl': "
                          "pip install -r requirements-rl.txt (or make rl)") from err
    return stable_baselines3


@dataclass
class RlResult:
    """What a training run did: steps, CPU and wall seconds, and the curve (per rollout: steps
    so far, mean reward per step, episodes ended)."""

    steps: int = 0
    cpu_seconds: float = 0.0
    wall_seconds: float = 0.0
    stopped_by: str = ""
    curve: list[tuple[int, float]] = field(default_factory=list)
    checkpoint: str = ""


class ScenarioMix(gym.Wrapper[Any, Any, Any, Any]):
    """At every reset, one scenario of ``scenarios`` drawn with the environment's generator
    (a run index drawn too, so episodes differ)."""

    def __init__(self, env: RelayEnv, scenarios: Sequence[ScenarioConfig]) -> None:
        super().__init__(env)
        if not scenarios:
            raise PolicyError("the scenario mix is empty")
        self.scenarios = list(scenarios)

    def reset(self, *, seed: int | None = None,
              options: dict[str, Any] | None = None) -> tuple[Any, dict[str, Any]]:
        if seed is not None:
            self.env.reset(seed=seed)   # seeds the generator the draws below use
        rng = self.env.unwrapped.np_random
        i = int(rng.integers(len(self.scenarios)))
        run = int(rng.integers(1_000_000))
        return self.env.reset(options={**(options or {}), "scenario": self.scenarios[i],
                                       "run": run})


class FeatureObservation(gym.ObservationWrapper[np.ndarray, Any, Any]):
    """The ``RlFeatures`` of each observation, a float32 ``Box`` in [0, 1]."""

    def __init__(self, env: gym.Env[Any, Any], features: RlFeatures) -> None:
        super().__init__(env)
        self.features = features
        self._n = features.ue_count
        self.observation_space = gym.spaces.Box(0.0, 1.0, (features.dim,), np.float32)

    def observation(self, observation: Any) -> np.ndarray:
        active = int(observation["active_ue"])
        obs = Observation(tuple(int(q) for q in observation["queue_lengths"]),
                          tuple(int(s) for s in observation["ue_sectors"]),
                          int(observation["uav_sector"]), -1 if active >= self._n else active, 0)
        return self.features.observation(obs).copy()


def mix_of(scenario: ScenarioConfig, cfg: RlConfig) -> list[ScenarioConfig]:
    """The training scenarios: each rates vector (the scenario's if none) times each load."""
    vectors = cfg.rates or (tuple(scenario.arrival_rates),)
    out = []
    for rates in vectors:
        if len(rates) != scenario.ue_count:
            raise PolicyError(f"rates {list(rates)} have {len(rates)} entries; the scenario "
                              f"has {scenario.ue_count} UEs")
        for load in cfg.loads:
            out.append(scenario.replace(arrival_rates=tuple(load * r for r in rates)))
    return out


def make_env(scenario: ScenarioConfig, cfg: RlConfig) -> gym.Env[Any, Any]:
    """The training environment: the scenario mix, the learner's features."""
    features = RlFeatures(scenario.ue_count, scenario.queue_limit, scenario.sector_count)
    env = RelayEnv(scenario, frames=cfg.episode_frames, reward=cfg.reward, weights=cfg.weights)
    return FeatureObservation(ScenarioMix(env, mix_of(scenario, cfg)), features)


def train_ppo(scenario: ScenarioConfig, cfg: RlConfig, out: str | Path, *,
              progress: Callable[[int, int], None] | None = None) -> RlResult:
    """Train PPO on ``scenario``'s mix (``cfg``), save the actor as a learner checkpoint in
    ``out`` with ``curve.csv`` and ``rl.json``; returns what the run did."""
    require_sb3()
    import torch

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    threads = torch.get_num_threads()
    torch.set_num_threads(cfg.threads)
    try:
        return _train(scenario, cfg, out, progress)
    finally:
        torch.set_num_threads(threads)


def _train(scenario: ScenarioConfig, cfg: RlConfig, out: Path,
           progress: Callable[[int, int], None] | None) -> RlResult:
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.logger import Logger
    from stable_baselines3.common.utils import set_random_seed
    from stable_baselines3.common.vec_env import DummyVecEnv

    set_random_seed(cfg.seed)
    env = DummyVecEnv([lambda: make_env(scenario, cfg) for _ in range(cfg.n_envs)])
    env.seed(cfg.seed)   # copy i: seed + i
    model = PPO("MlpPolicy", env, n_steps=cfg.n_steps, batch_size=cfg.batch_size,
                learning_rate=cfg.learning_rate, gamma=cfg.gamma, ent_coef=cfg.ent_coef,
                seed=cfg.seed, device="cpu", verbose=0,
                policy_kwargs={"net_arch": {"pi": list(cfg.hidden), "vf": list(cfg.hidden)},
                               "activation_fn": torch.nn.ReLU})
    # no output formats: stable-baselines3's default logger makes an empty folder in the
    # temporary directory (SB3-<date>) at every learn(); the curve is ours (curve.csv)
    model.set_logger(Logger(folder=None, output_formats=[]))
    result = RlResult()
    cpu0, wall0 = time.process_time(), time.monotonic()
    budget = cfg.cpu_minutes * 60.0
    sums = [0.0, 0.0]   # rewards and steps of the rollout in progress

    class _Curve(BaseCallback):
        """The curve after each rollout, and the CPU budget looked at every 256 steps."""

        def _on_step(self) -> bool:
            # the environments' own rewards (the rollout buffer's get a value added at each
            # truncated episode's end: PPO's bootstrap, not a reward)
            sums[0] += float(np.sum(self.locals["rewards"]))
            sums[1] += len(self.locals["rewards"])
            if self.n_calls % 256 == 0 and time.process_time() - cpu0 >= budget:
                result.stopped_by = "cpu_minutes"
                return False   # ends learn(); the rollout in progress is not trained on
            return True

        def _on_rollout_end(self) -> None:
            result.curve.append((int(self.num_timesteps), sums[0] / max(sums[1], 1.0)))
            sums[:] = [0.0, 0.0]
            if progress is not None:
                progress(int(self.num_timesteps), cfg.steps)

    model.learn(total_timesteps=cfg.steps, callback=_Curve())
    result.steps = result.curve[-1][0] if result.curve else 0   # the steps trained on
    result.stopped_by = result.stopped_by or "steps"
    result.cpu_seconds = time.process_time() - cpu0
    result.wall_seconds = time.monotonic() - wall0
    trained = actor_policy(model, scenario, provenance={
        "trainer": TRAINER, "rl": cfg.to_dict(), "steps": result.steps,
        "cpu_seconds": round(result.cpu_seconds, 1), "scenario": scenario.name})
    save_rl_checkpoint(out, trained)
    model.save(out / SB3_FILE)   # stable-baselines3's own file: to go on training, or inspect
    result.checkpoint = str(out)
    lines = ["steps,mean_reward_per_step"] + [f"{s},{r!r}" for s, r in result.curve]
    write_atomic(out / CURVE_FILE, ("\n".join(lines) + "\n").encode())
    write_atomic(out / RESULT_FILE, (json.dumps(
        {"config": cfg.to_dict(), "steps": result.steps, "stopped_by": result.stopped_by,
         "cpu_seconds": result.cpu_seconds, "wall_seconds": result.wall_seconds},
        indent=2) + "\n").encode())
    return result


def actor_policy(model: Any, scenario: ScenarioConfig, provenance: dict[str, Any]) -> RlPolicy:
    """The PPO actor (``mlp_extractor.policy_net`` then ``action_net``) as an ``RlPolicy``:
    the same logits, so the same greedy choice."""
    import torch

    policy = model.policy
    linears = [m for m in policy.mlp_extractor.policy_net if isinstance(m, torch.nn.Linear)]
    linears.append(policy.action_net)
    layers = [(m.weight.detach().numpy().T.copy(), m.bias.detach().numpy().copy())
              for m in linears]
    return RlPolicy(layers, ue_count=scenario.ue_count, queue_limit=scenario.queue_limit,
                    sector_count=scenario.sector_count, provenance=provenance)
