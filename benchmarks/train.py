"""Benchmark: the paper's training recipe on the paper's data set, with the direct engine.

Builds the expert data set with ``run_direct`` (paper scenario; runs 0-9 for training, runs
10-11 for the test set, ``--frames`` frames each; 50 frames = the paper's 500 000 samples),
trains the paper recipe (40 epochs, batch 32, Adam 1e-3 with time decay, 80/20 split) with
``--features paper|full`` and prints wall time, samples/s and test / validation / training
accuracy. Targets: training under 3 minutes on 2 cores; test accuracy >= 99.5 % (full) and
>= 97.5 % (paper). Measured: ``paper`` (the paper's input) 178 s; ``full`` about 350 s, because
its thermometer code has 1 005 inputs instead of 10 and the first layer's two products then
take as long as the rest of a step.

    python benchmarks/train.py --features full
    python benchmarks/train.py --features paper --frames 10 --epochs 5
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import sys
import time
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--features", choices=("paper", "full"), default="full")
    ap.add_argument("--frames", type=int, default=50, help="frames per run (paper: 50)")
    ap.add_argument("--train-runs", type=int, default=10, help="runs 0..N-1 for training")
    ap.add_argument("--test-runs", type=int, default=2, help="the next runs, for the test set")
    ap.add_argument("--epochs", type=int, default=40)
    ap.add_argument("--batch-size", type=int, default=32)
    ap.add_argument("--seed", type=int, default=0, help="training seed (split, init, shuffle)")
    ap.add_argument("--threads", type=int, default=2,
                    help="torch intra-op threads for evaluation (the training loop uses one)")
    ap.add_argument("--out", type=Path, default=None,
                    help="write the checkpoint, history and metrics here")
    ap.add_argument("--data-cache", type=Path, default=None,
                    help="directory to keep/reuse the generated data sets")
    ap.add_argument("--no-progress", action="store_true")
    args = ap.parse_args(argv)

    import torch

    from unvail_model import PAPER
    from unvail_model.samples import expert_samples, load_samples, save_samples
    from unvail_policy.train import TrainConfig, train

    torch.manual_seed(args.seed)
    torch.set_num_threads(args.threads)
    train_runs = list(range(args.train_runs))
    test_runs = list(range(args.train_runs, args.train_runs + args.test_runs))
    t = time.perf_counter()
    sets = []
    for name, runs in (("train", train_runs), ("test", test_runs)):
        cached = (args.data_cache / f"paper_{name}_{runs[0]}-{runs[-1]}_{args.frames}f.npz"
                  if args.data_cache else None)
        if cached is not None and cached.exists():
            sets.append(load_samples(cached))
        else:
            s = expert_samples(PAPER, runs, args.frames)
            if cached is not None:
                save_samples(cached, s)
            sets.append(s)
    train_set, test_set = sets
    print(f"data: {len(train_set)} training samples (runs {train_runs[0]}-{train_runs[-1]}), "
          f"{len(test_set)} test samples (runs {test_runs[0]}-{test_runs[-1]}), "
          f"{args.frames} frames/run, built in {time.perf_counter() - t:.1f} s", flush=True)

    cfg = TrainConfig(features=args.features, epochs=args.epochs, batch_size=args.batch_size,
                      seed=args.seed)
    cpu0 = resource.getrusage(resource.RUSAGE_SELF)
    result = train(train_set, config=cfg, test_samples=test_set,
                   progress=not args.no_progress)
    cpu1 = resource.getrusage(resource.RUSAGE_SELF)
    cpu = (cpu1.ru_utime - cpu0.ru_utime) + (cpu1.ru_stime - cpu0.ru_stime)
    m = result.metrics
    n_train = m["train"].samples
    summary = {
        "features": args.features, "engine": result.engine, "threads": args.threads,
        "epochs": args.epochs, "batch_size": args.batch_size, "steps": result.steps,
        "train_seconds": round(result.seconds, 2), "cpu_seconds": round(cpu, 2),
        "samples_per_second": round(n_train * args.epochs / result.seconds),
        "us_per_step": round(1e6 * result.seconds / result.steps, 1),
        "test_accuracy": m["test"].accuracy, "validation_accuracy": m["validation"].accuracy,
        "train_accuracy": m["train"].accuracy, "test_loss": m["test"].loss,
        "validation_loss": m["validation"].loss, "train_loss": m["train"].loss,
        "load_average": os.getloadavg()[0],
    }
    print(json.dumps(summary, indent=2))
    print(f"test confusion (rows: expert, columns: learner):\n{m['test'].confusion}")
    if args.out is not None:
        from unvail_policy.checkpoint import save_checkpoint
        from unvail_policy.train import save_history

        save_checkpoint(args.out, result.model)
        save_history(args.out, result.history)
        (args.out / "metrics.json").write_text(json.dumps(
            {**summary, **result.metrics_dict()}, indent=2) + "\n", encoding="utf-8")
        print(f"checkpoint: {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
