"""Benchmark: time per decision of ``BcPolicy.decide`` (p50, p99), and of a torch eager call.

Uses a checkpoint (``--model DIR``) or trains a small one on the fly, then replays the states
of an expert run through the policy; each call is timed with ``perf_counter_ns``. Target: p99
under 50 us for ``BcPolicy.decide``.

    python benchmarks/policy.py
    python benchmarks/policy.py --model /tmp/bc_full --events 20000
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path


def _percentiles(ns: list[int]) -> dict[str, float]:
    import numpy as np

    a = np.asarray(ns, dtype=np.float64) / 1000.0
    return {"p50_us": round(float(np.percentile(a, 50)), 2),
            "p99_us": round(float(np.percentile(a, 99)), 2),
            "mean_us": round(float(a.mean()), 2), "calls": len(ns)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", type=Path, default=None, help="checkpoint directory")
    ap.add_argument("--features", choices=("paper", "full"), default="full",
                    help="feature set of the model trained on the fly (without --model)")
    ap.add_argument("--events", type=int, default=20_000, help="decisions to time")
    ap.add_argument("--threads", type=int, default=1, help="torch intra-op threads")
    args = ap.parse_args(argv)

    import torch

    from unvail_model import PAPER
    from unvail_model.policy import Observation
    from unvail_model.samples import expert_samples
    from unvail_policy.bc_policy import BcPolicy
    from unvail_policy.checkpoint import load_checkpoint
    from unvail_policy.train import TrainConfig, train

    torch.set_num_threads(args.threads)
    frames = max(1, -(-args.events // PAPER.events_per_frame))
    states = expert_samples(PAPER, [10], frames)
    if args.model is not None:
        model = load_checkpoint(args.model, scenario=PAPER)
    else:
        small = expert_samples(PAPER, [0, 1], 2)
        model = train(small, config=TrainConfig(features=args.features, epochs=1),
                      progress=False).model
    policy = BcPolicy(model)
    policy.reset(PAPER, PAPER.ue_sectors)
    observations = [Observation(tuple(int(v) for v in states.queue_lengths[i]),
                                PAPER.ue_sectors, int(states.uav_sector_before[i]),
                                int(states.active_ue[i]), i)
                    for i in range(min(args.events, len(states)))]

    decide = policy.decide
    for obs in observations[:1000]:
        decide(obs)
    clock = time.perf_counter_ns
    times = []
    for obs in observations:
        t0 = clock()
        decide(obs)
        times.append(clock() - t0)
    numpy_stats = _percentiles(times)

    featurizer = model.featurizer()
    net = model.network.eval()
    torch_times = []
    with torch.inference_mode():
        for obs in observations[:1000]:
            int(net(torch.from_numpy(featurizer.observation(obs))).argmax())
        for obs in observations:
            t0 = clock()
            int(net(torch.from_numpy(featurizer.observation(obs))).argmax())
            torch_times.append(clock() - t0)
    torch_stats = _percentiles(torch_times)
    out = {"features": model.features.name, "bc_policy_decide": numpy_stats,
           "torch_eager_forward_argmax": torch_stats, "load_average": os.getloadavg()[0]}
    print(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
