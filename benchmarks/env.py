"""Steps per second of the Gymnasium environment, beside the direct engine's events/s, one run.

    python benchmarks/env.py [--frames 10] [--repeat 3] [--envs 4] [--config config/paper.yaml]

Measured, each the best of ``--repeat`` (CPU time of this process where the work is in it):

- ``RelayEnv`` alone, the expert's actions (``env.expert_action()``), ``--frames`` frames;
- ``gymnasium.vector.SyncVectorEnv`` and ``AsyncVectorEnv`` of ``--envs`` copies, fixed
  actions (steps of all copies per second of wall time; Async: a process per copy);
- the direct engine on the same frames: its fast expert loop and its step-by-step loop
  (``RunStepper`` with ``ExpertPolicy`` deciding, what the environment steps).

Target (issue 18): a single environment at least 100 000 steps/s with the expert's actions.
Prints a table and the ratio of the environment to the step-by-step loop. Always exits 0.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import gymnasium as gym
import numpy as np

from unvail_model import ExpertPolicy, ScenarioConfig, run_direct, scenario_from_file
from unvail_policy.env import RelayEnv

ROOT = Path(__file__).resolve().parent.parent
TARGET = 100_000


class _Stepping(ExpertPolicy):
    """The expert, but not the fast loop's (run_direct takes that one for ExpertPolicy only)."""


def _env_single(cfg: ScenarioConfig, frames: int) -> tuple[int, float]:
    env = RelayEnv(cfg, frames=frames)
    env.reset(seed=cfg.seed)
    step, expert = env.step, env.expert_action
    n = 0
    t0 = time.process_time()
    while True:
        _, _, terminated, truncated, _ = step(expert())
        n += 1
        if terminated or truncated:
            return n, time.process_time() - t0


def _env_vector(cfg: ScenarioConfig, frames: int, copies: int, kind: str) -> tuple[int, float]:
    make = gym.vector.SyncVectorEnv if kind == "sync" else gym.vector.AsyncVectorEnv
    envs = make([lambda: RelayEnv(cfg, frames=frames) for _ in range(copies)])
    try:
        envs.reset(seed=[cfg.seed + i for i in range(copies)])
        actions = np.arange(copies) % cfg.ue_count
        steps = frames * cfg.events_per_frame
        t0 = time.perf_counter()
        for _ in range(steps):
            envs.step(actions)
        return steps * copies, time.perf_counter() - t0
    finally:
        envs.close()


def _direct(cfg: ScenarioConfig, frames: int, stepping: bool) -> tuple[int, float]:
    t0 = time.process_time()
    r = run_direct(cfg, _Stepping() if stepping else ExpertPolicy(), 0, frames)
    return r.events, time.process_time() - t0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--frames", type=int, default=10)
    p.add_argument("--repeat", type=int, default=3)
    p.add_argument("--envs", type=int, default=4, help="copies in the vector environments")
    p.add_argument("--config", type=Path, default=ROOT / "config" / "paper.yaml")
    a = p.parse_args(argv)
    if a.frames < 1 or a.repeat < 1 or a.envs < 1:
        p.error("--frames, --repeat and --envs must be >= 1")
    cfg = scenario_from_file(a.config)
    cases = {
        "env, expert actions": lambda: _env_single(cfg, a.frames),
        f"SyncVectorEnv x{a.envs}": lambda: _env_vector(cfg, max(1, a.frames // 5), a.envs,
                                                          "sync"),
        f"AsyncVectorEnv x{a.envs}": lambda: _env_vector(cfg, max(1, a.frames // 5), a.envs,
                                                           "async"),
        "direct, step-by-step loop": lambda: _direct(cfg, a.frames, stepping=True),
        "direct, fast expert loop": lambda: _direct(cfg, a.frames, stepping=False),
    }
    best: dict[str, float] = {}
    for _ in range(a.repeat):   # interleaved: each repeat measures every case once
        for name, case in cases.items():
            n, seconds = case()
            best[name] = max(best.get(name, 0.0), n / max(seconds, 1e-9))
    print(f"paper scenario ({a.config.name}), {a.frames} frames, best of {a.repeat}")
    print(f"{'case':28s} {'per second':>12s}")
    for name, rate in best.items():
        print(f"{name:28s} {rate:12,.0f}")
    env, loop = best["env, expert actions"], best["direct, step-by-step loop"]
    print(f"\nenv / step-by-step loop: {env / loop:.2f}; target {TARGET:,} steps/s: "
          f"{'met' if env >= TARGET else 'NOT met'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
