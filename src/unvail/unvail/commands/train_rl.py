"""``unvail train-rl``: the reinforcement-learning baseline, PPO on ``unvail/Relay-v0``.

    unvail train-rl --out models/rl [--cpu-minutes 15] [--loads 0.1,0.25,...,1.5]

Trains PPO (stable-baselines3, the optional extra ``rl``) on the configured scenario's three
rates vectors (its own and ``new_rates_1.yaml`` / ``new_rates_2.yaml`` next to it) times the
loads, one run of ``--episode-frames`` frames per episode, until ``--steps`` steps or
``--cpu-minutes`` of CPU time. Writes the checkpoint (``weights.npz``, ``config.json``:
``policy: rl`` runs it), ``curve.csv`` (the mean reward per step of each rollout),
``rl.json`` and stable-baselines3's own ``ppo.zip`` into ``--out``. Compare it with the others
in closed loop with ``unvail sweep --policies expert,rl:DIR,...`` or
``unvail evaluate --model DIR``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from unvail_model.errors import UnvailError

from ..report.tables import format_table
from ..runs.scenarios import default_config
from .train import check_out_dir

__all__ = ["add_arguments", "run"]


def add_arguments(p: argparse.ArgumentParser) -> None:
    from unvail_policy.rl_config import REWARDS, RlConfig

    d = RlConfig()
    p.add_argument("--out", type=Path, required=True, help="checkpoint folder to write")
    p.add_argument("--config", type=Path, default=None,
                   help="scenario parameter file (default: config/paper.yaml)")
    p.add_argument("--loads", default=",".join(f"{x:g}" for x in d.loads),
                   help="loads that scale each rates vector, comma-separated or START:STOP:STEP "
                        f"(default {','.join(f'{x:g}' for x in d.loads)})")
    p.add_argument("--no-new-rates", action="store_true",
                   help="train on the configured rates only (not new_rates_1/2.yaml)")
    p.add_argument("--cpu-minutes", type=float, default=d.cpu_minutes,
                   help=f"CPU-time budget in minutes (default {d.cpu_minutes:g})")
    p.add_argument("--steps", type=int, default=d.steps,
                   help=f"at most this many environment steps (default {d.steps:,})")
    p.add_argument("--episode-frames", type=int, default=d.episode_frames,
                   help=f"frames per episode (default {d.episode_frames})")
    p.add_argument("--reward", choices=REWARDS, default=d.reward,
                   help=f"reward (default {d.reward}; docs/env.md)")
    p.add_argument("--seed", type=int, default=d.seed, help="seed (default 0)")
    p.add_argument("--force", action="store_true",
                   help="overwrite a checkpoint already in --out")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    from unvail_model.config import scenario_from_file
    from unvail_policy.rl import require_sb3, train_ppo
    from unvail_policy.rl_config import RlConfig

    from ..sweeps.sweep_cells import new_rates_vectors, parse_loads

    require_sb3()
    check_out_dir(args.out, args.force)
    config = args.config or default_config()
    scenario = scenario_from_file(config)
    vectors = [tuple(scenario.arrival_rates)]
    if not args.no_new_rates:
        vectors += [v.rates for v in new_rates_vectors(Path(config))]
    try:
        cfg = RlConfig(loads=parse_loads(args.loads), rates=tuple(vectors),
                       episode_frames=args.episode_frames, steps=args.steps,
                       cpu_minutes=args.cpu_minutes, seed=args.seed, reward=args.reward)
    except ValueError as err:
        raise UnvailError(str(err)) from err
    bar = None
    if not args.quiet:
        from tqdm import tqdm

        bar = tqdm(total=cfg.steps, unit="step", desc="PPO", unit_scale=True)

    def progress(done: int, total: int) -> None:
        if bar is not None:
            bar.update(done - bar.n)

    try:
        result = train_ppo(scenario, cfg, args.out, progress=progress)
    finally:
        if bar is not None:
            bar.close()
    curve = result.curve
    rows = [[f"{s:,}", f"{r:.4f}"] for s, r in (curve[:1] + curve[len(curve) // 2:][:1]
                                                 + curve[-1:])] if curve else []
    print(format_table(("steps", "mean reward per step"), rows,
                       title=f"PPO on {len(vectors)} rates vector(s) x {len(cfg.loads)} loads, "
                             f"reward {cfg.reward}: {result.steps:,} steps, "
                             f"{result.cpu_seconds / 60:.1f} CPU min (stopped by "
                             f"{result.stopped_by})"))
    print(f"wrote checkpoint {args.out} (weights.npz, config.json, curve.csv, "
          f"rl.json, ppo.zip); compare it: unvail sweep --policies expert,rl:{args.out}")
    return 0
