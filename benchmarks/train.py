"""Benchmark: the paper's training recipe on the paper's data set, with the direct engine.

Builds the expert data set with ``run_direct`` (paper scenario; runs 0-9 for training, runs
10-11 for the test set, ``--frames`` frames each; 50 frames = the paper's 500 000 samples),
trains the paper recipe (40 epochs, batch 32, Adam 1e-3 with time decay, 80/20 split) with
``--features paper``, ``full`` or ``both`` (the default: ``paper``, then ``full``, on the same
data in one process, then the ratio of their training times) and prints wall time, samples/s
and test / validation / training accuracy. ``--quick`` is a short measurement (5 frames per
run, 4 epochs); ``--repeat`` trains each set several times, alternating, and takes the best
time of each, which steadies the ratio on a loaded machine. Targets: training under 3 minutes
on 2 cores; test accuracy >= 99.5 % (full) and >= 97.5 % (paper); ``full`` at most 1.2x
``paper`` (issue 12). The thermometer code of ``full`` is never built: the first layer trains
on the queue lengths, and validation and the final train / validation / test metrics compute
it as table lookups (``unvail_policy._fastmlp``). What ``full`` still pays per step is Adam
over 40 x 1 006 first-layer weights instead of 40 x 6, the first layer's segment sums,
products and gradient copy, and building each chunk's segments (that module's doc says why
these stay).
``UNVAIL_TORCH_PRIVATE=0`` measures the public-API fallback (``unvail_policy.torch_compat``).

    python benchmarks/train.py                       # the paper recipe, both feature sets
    python benchmarks/train.py --quick --repeat 3    # a quick ratio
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
from typing import Any


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--features", choices=("paper", "full", "both"), default="both",
                    help="both: train paper, then full, and print the ratio of their times")
    ap.add_argument("--frames", type=int, default=None,
                    help="frames per run (default: the paper's 50; --quick: 5)")
    ap.add_argument("--train-runs", type=int, default=10, help="runs 0..N-1 for training")
    ap.add_argument("--test-runs", type=int, default=2, help="the next runs, for the test set")
    ap.add_argument("--epochs", type=int, default=None,
                    help="default: the paper's 40; --quick: 4")
    ap.add_argument("--quick", action="store_true",
                    help="a quick measurement: 5 frames per run (50 000 samples), 4 epochs")
    ap.add_argument("--repeat", type=int, default=1,
                    help="train each feature set this many times (alternating; best time)")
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
    args.frames = args.frames or (5 if args.quick else 50)
    args.epochs = args.epochs or (4 if args.quick else 40)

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
    for name, ids in (("train", train_runs), ("test", test_runs)):
        cached = (args.data_cache / f"paper_{name}_{ids[0]}-{ids[-1]}_{args.frames}f.npz"
                  if args.data_cache else None)
        if cached is not None and cached.exists():
            sets.append(load_samples(cached))
        else:
            s = expert_samples(PAPER, ids, args.frames)
            if cached is not None:
                save_samples(cached, s)
            sets.append(s)
    train_set, test_set = sets
    print(f"data: {len(train_set)} training samples (runs {train_runs[0]}-{train_runs[-1]}), "
          f"{len(test_set)} test samples (runs {test_runs[0]}-{test_runs[-1]}), "
          f"{args.frames} frames/run, built in {time.perf_counter() - t:.1f} s", flush=True)

    names = ("paper", "full") if args.features == "both" else (args.features,)
    # warm-up, not measured: TorchScript compiles and optimises a loop on its first calls
    warm = train_set.select(slice(0, min(len(train_set), 20_000)))
    for name in names:
        train(warm, config=TrainConfig(features=name, epochs=1, seed=args.seed), progress=False)
    runs: dict[str, list[dict[str, Any]]] = {name: [] for name in names}
    for rep in range(args.repeat):
        # alternate the order, so that a change in the machine's load hits both sides
        for name in (names if rep % 2 == 0 else names[::-1]):
            summary, result = _train(name, args, train_set, test_set, TrainConfig, train)
            runs[name].append(summary)
            print(json.dumps(summary, indent=2))
            print(f"test confusion (rows: expert, columns: learner):\n"
                  f"{result.metrics['test'].confusion}", flush=True)
            if args.out is not None and rep == 0:
                _save(args.out / name if len(names) > 1 else args.out, summary, result)
    if len(names) > 1:
        for key, what in (("train_seconds", "training wall time"),
                          ("cpu_seconds", "CPU time of train() (with its final evaluation)")):
            best = {name: min(float(r[key]) for r in runs[name]) for name in names}
            print(f"{what}, best of {args.repeat}: paper {best['paper']:.2f} s, full "
                  f"{best['full']:.2f} s; full / paper = {best['full'] / best['paper']:.2f}")
        print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs")
    return 0


def _train(features: str, args: argparse.Namespace, train_set: Any, test_set: Any,
           config_cls: Any, train: Any) -> tuple[dict[str, object], Any]:
    cfg = config_cls(features=features, epochs=args.epochs, batch_size=args.batch_size,
                     seed=args.seed)
    cpu0 = resource.getrusage(resource.RUSAGE_SELF)
    result = train(train_set, config=cfg, test_samples=test_set,
                   progress=not args.no_progress)
    cpu1 = resource.getrusage(resource.RUSAGE_SELF)
    cpu = (cpu1.ru_utime - cpu0.ru_utime) + (cpu1.ru_stime - cpu0.ru_stime)
    m = result.metrics
    n_train = m["train"].samples
    summary: dict[str, object] = {
        "features": features, "engine": result.engine, "threads": args.threads,
        "epochs": args.epochs, "batch_size": args.batch_size, "steps": result.steps,
        "train_seconds": round(result.seconds, 2), "cpu_seconds": round(cpu, 2),
        "samples_per_second": round(n_train * args.epochs / result.seconds),
        "us_per_step": round(1e6 * result.seconds / result.steps, 1),
        "test_accuracy": m["test"].accuracy, "validation_accuracy": m["validation"].accuracy,
        "train_accuracy": m["train"].accuracy, "test_loss": m["test"].loss,
        "validation_loss": m["validation"].loss, "train_loss": m["train"].loss,
        "load_average": os.getloadavg()[0],
    }
    return summary, result


def _save(out: Path, summary: dict[str, object], result: Any) -> None:
    from unvail_policy.checkpoint import save_checkpoint
    from unvail_policy.train import save_history

    save_checkpoint(out, result.model)
    save_history(out, result.history)
    (out / "metrics.json").write_text(json.dumps(
        {**summary, **result.metrics_dict()}, indent=2) + "\n", encoding="utf-8")
    print(f"checkpoint: {out}")


if __name__ == "__main__":
    sys.exit(main())
