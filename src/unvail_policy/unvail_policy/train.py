"""Behavioural cloning with the paper's recipe, and evaluation of a learner on a data set.

The recipe (SPEC.md): categorical cross-entropy; Adam with learning rate 1e-3 and time decay;
40 epochs; batches of 32; an 80 % / 20 % train / validation split drawn by a seeded generator;
a test set from runs never used in training, passed separately.

Details settled here:

- Time decay is Keras' (the paper's framework) legacy ``decay`` argument: the learning rate of
  optimizer step ``t`` (0, 1, 2, ... over the whole training) is ``lr / (1 + decay * t)``, with
  ``decay = lr / epochs`` (1e-3 / 40 = 2.5e-5), so the last step runs at 7.4 % of ``lr``.
- Adam uses ``beta1 = 0.9``, ``beta2 = 0.999`` and Keras' ``epsilon = 1e-7``, with torch's
  bias correction (epsilon added to the bias-corrected root), which differs from Keras only in
  where the tiny epsilon sits.
- Batches are drawn from a fresh permutation of the training split every epoch; the last
  batch may be smaller (as Keras does). Training loss and accuracy in the history are the
  running means over the epoch's batches, each taken before its update (as Keras reports
  them); validation numbers use the weights at the end of the epoch.
- Seeds: the split comes from ``rng`` (default ``unvail_model.rng.stream(seed, 0, SPLIT)``);
  initialisation and shuffles from their own ``torch.Generator``\\ s derived from ``seed``. No
  global seeding here; ``train_from_files`` (an entry point) also calls
  ``torch.manual_seed(seed)``.
- Speed: the loop is ``_fastmlp`` (one flat parameter tensor, hand-written backward, fused
  Adam, TorchScript) on one intra-op thread, which measured fastest for batches of 32 (see
  that module). With ``full`` it trains the first layer on the queue lengths, never building
  the thermometer code (``FlatMlp.run_states``); validation, the final metrics and
  ``evaluate_samples`` compute its first layer as table lookups, as ``BcPolicy`` does
  (``_fastmlp.table_logits``). Validation and evaluation use the caller's thread count (an
  entry point may set ``torch.set_num_threads(2)``). Denormal floats are flushed to zero
  while training (about 5 % faster; values below 1e-38 do not matter here) and the default
  restored afterwards.
"""

from __future__ import annotations

import csv
import json
import math
import platform
import time
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, cast

import numpy as np
import torch
from torch import nn
from tqdm import tqdm

from unvail_model import rng as rngs
from unvail_model.output import write_atomic
from unvail_model.samples import Samples, concat_samples, load_samples

from ._fastmlp import FlatMlp, table_logits
from .checkpoint import TrainedModel, save_checkpoint
from .errors import PolicyError
from .features import FEATURE_SETS, Featurizer, feature_spec
from .network import PAPER_HIDDEN, BcNetwork, NetworkConfig, glorot_init_

__all__ = ["TrainConfig", "EvalResult", "TrainResult", "train", "evaluate_samples",
           "save_history", "train_from_files", "HISTORY_COLUMNS", "TrainingData",
           "load_training_data", "load_samples_files", "write_training"]

HISTORY_COLUMNS = ("epoch", "loss", "accuracy", "val_loss", "val_accuracy", "learning_rate",
                   "seconds")
_INIT_STREAM = 3_100      # torch generator of the initial weights
_SHUFFLE_STREAM = 3_200   # torch generator of the per-epoch permutations


def _torch_seed(seed: int, kind: int) -> int:
    state = np.random.SeedSequence(seed, spawn_key=(kind,)).generate_state(1, np.uint64)
    return int(state[0] & np.uint64(2**63 - 1))


@dataclass(frozen=True)
class TrainConfig:
    """How to train (defaults: the paper's recipe with the ``full`` features)."""

    features: str = "full"
    epochs: int = 40
    batch_size: int = 32
    learning_rate: float = 1e-3
    decay: float | None = None          # None: learning_rate / epochs (Keras idiom)
    validation_fraction: float = 0.2
    hidden: tuple[int, ...] = PAPER_HIDDEN
    seed: int = 0
    chunk_steps: int = 250              # steps per call into the compiled loop

    def __post_init__(self) -> None:
        object.__setattr__(self, "hidden", tuple(int(h) for h in self.hidden))

        def need(ok: bool, name: str, allowed: str) -> None:
            if not ok:
                raise PolicyError(f"training option {name} = {getattr(self, name)!r} is "
                                  f"invalid: {allowed}")

        need(self.features in FEATURE_SETS, "features", f"one of {', '.join(FEATURE_SETS)}")
        need(isinstance(self.epochs, int) and self.epochs >= 1, "epochs", "an integer >= 1")
        need(isinstance(self.batch_size, int) and self.batch_size >= 1, "batch_size",
             "an integer >= 1")
        need(math.isfinite(self.learning_rate) and self.learning_rate > 0, "learning_rate",
             "a number > 0")
        need(self.decay is None or (math.isfinite(self.decay) and self.decay >= 0), "decay",
             "a number >= 0, or None for learning_rate / epochs")
        need(0.0 <= self.validation_fraction < 1.0, "validation_fraction", "0 <= f < 1")
        need(isinstance(self.chunk_steps, int) and self.chunk_steps >= 1, "chunk_steps",
             "an integer >= 1")
        NetworkConfig(input_dim=1, output_dim=1, hidden=self.hidden)

    @property
    def lr_decay(self) -> float:
        return self.learning_rate / self.epochs if self.decay is None else self.decay

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["hidden"] = list(self.hidden)
        d["lr_decay"] = self.lr_decay
        return d


@dataclass(frozen=True)
class EvalResult:
    """Accuracy, mean cross-entropy (natural log) and confusion matrix (rows: expert's UE,
    columns: learner's UE) of a learner on some samples."""

    accuracy: float
    loss: float
    confusion: np.ndarray
    samples: int

    def to_dict(self) -> dict[str, Any]:
        return {"accuracy": self.accuracy, "loss": self.loss, "samples": self.samples,
                "confusion": self.confusion.tolist()}


@dataclass
class TrainResult:
    """What ``train`` produced."""

    model: TrainedModel
    config: TrainConfig
    history: list[dict[str, float]]
    metrics: dict[str, EvalResult] = field(default_factory=dict)
    seconds: float = 0.0
    steps: int = 0
    engine: str = ""

    def metrics_dict(self) -> dict[str, Any]:
        return {name: r.to_dict() for name, r in self.metrics.items()}


# -- evaluation --------------------------------------------------------------------------------
def _metrics(logits: torch.Tensor, y: torch.Tensor, classes: int) -> EvalResult:
    n = int(y.shape[0])
    if n == 0:
        return EvalResult(accuracy=float("nan"), loss=float("nan"),
                          confusion=np.zeros((classes, classes), dtype=np.int64), samples=0)
    loss = float(torch.nn.functional.cross_entropy(logits, y, reduction="mean"))
    pred = logits.argmax(1)
    confusion = torch.bincount(y * classes + pred, minlength=classes * classes)
    return EvalResult(accuracy=float((pred == y).double().mean()), loss=loss,
                      confusion=confusion.reshape(classes, classes).numpy().astype(np.int64),
                      samples=n)


@torch.no_grad()
def _encoded_logits(forward: Any, featurizer: Featurizer, queue_lengths: np.ndarray,
                    active_ue: np.ndarray, outputs: int, rows: int = 16_384) -> torch.Tensor:
    """``forward`` (feature block -> logits) over the states, coding ``rows`` at a time (a
    thermometer-coded data set of the paper's size would take gigabytes at once)."""
    n = len(queue_lengths)
    out = torch.empty(n, outputs)
    for s in range(0, n, rows):
        x = torch.from_numpy(featurizer.encode(queue_lengths[s:s + rows], active_ue[s:s + rows]))
        out[s:s + rows] = forward(x)
    return out


@torch.no_grad()
def _model_logits(model: TrainedModel, queue_lengths: np.ndarray,
                  active_ue: np.ndarray) -> torch.Tensor:
    """``model``'s logits on the states; ``full`` as table lookups (``table_logits``: the
    thermometer code is never built), ``paper`` on its features."""
    if model.features.name == "full":
        linears = cast("Iterable[nn.Linear]", model.network.layers)
        layers = [torch.cat([layer.weight, layer.bias[:, None]], 1) for layer in linears]
        return table_logits(layers, model.ue_count, model.features.queue_limit, queue_lengths,
                            active_ue)
    model.network.eval()
    return _encoded_logits(model.network, model.featurizer(), queue_lengths, active_ue,
                           model.ue_count)


def evaluate_samples(model: TrainedModel, samples: Samples) -> EvalResult:
    """Accuracy, loss and confusion matrix of ``model`` on ``samples`` (expert labels).

    With ``full`` the first layer is a sum of table rows, as ``BcPolicy`` computes it; it can
    differ from the dense layer on the built code in the last float32 bits, so a decision can
    differ only at an exact near-tie of two logits."""
    if samples.ue_count != model.ue_count:
        raise PolicyError(f"the model chooses among {model.ue_count} UEs; the data set has "
                          f"{samples.ue_count}")
    logits = _model_logits(model, samples.queue_lengths, samples.active_ue)
    return _metrics(logits, torch.from_numpy(samples.ue.astype(np.int64)), model.ue_count)


# -- training ----------------------------------------------------------------------------------
def train(train_samples: Samples, *, config: TrainConfig | None = None,
          test_samples: Samples | None = None, rng: np.random.Generator | None = None,
          progress: bool = True, provenance: dict[str, Any] | None = None,
          init: TrainedModel | None = None) -> TrainResult:
    """Train a learner on ``train_samples`` (split 80/20 into train / validation).

    ``test_samples`` (other runs, never trained on) are only evaluated at the end. Returns the
    model, the per-epoch history and train / validation / test ``EvalResult``\\ s, where the
    train numbers are those of the final weights on the whole training split.

    ``init`` (warm start, as DAgger's retraining uses it) starts from that model's weights
    instead of the Glorot initialisation; its feature set, layer sizes and scenario layout must
    be those of ``config`` and the samples. The optimizer starts afresh (Adam moments zero,
    the learning-rate schedule from step 0).
    """
    cfg = config or TrainConfig()
    n_all = len(train_samples)
    if n_all < 2:
        raise PolicyError(f"cannot train on {n_all} samples; record more expert events")
    spec = feature_spec(cfg.features, train_samples.ue_count, train_samples.queue_limit)
    featurizer = Featurizer(spec, queue_limit=train_samples.queue_limit,
                            sector_count=train_samples.sector_count)
    if test_samples is not None and (test_samples.ue_count, test_samples.queue_limit,
                                     test_samples.sector_count) != (
            train_samples.ue_count, train_samples.queue_limit, train_samples.sector_count):
        raise PolicyError("the test set's ue_count / queue_limit / sector_count differ from "
                          "the training set's; use data of the same scenario")
    split_rng = rng if rng is not None else rngs.stream(cfg.seed, 0, rngs.SPLIT)
    order = split_rng.permutation(n_all)
    n_val = round(n_all * cfg.validation_fraction)
    n_val = min(n_val, n_all - 1)
    val_idx, tr_idx = np.sort(order[:n_val]), np.sort(order[n_val:])

    # states, not features: the ``full`` code is coded a chunk of steps at a time
    q_all, p_all = train_samples.queue_lengths, train_samples.active_ue
    y_all = train_samples.ue.astype(np.int64)
    q_tr, p_tr, y_tr = q_all[tr_idx], p_all[tr_idx], torch.from_numpy(y_all[tr_idx])
    q_val, p_val, y_val = q_all[val_idx], p_all[val_idx], torch.from_numpy(y_all[val_idx])
    n, classes = len(tr_idx), spec.ue_count
    net_cfg = NetworkConfig(input_dim=spec.dim, output_dim=classes, hidden=cfg.hidden)

    threads = torch.get_num_threads()
    torch.set_flush_denormal(True)   # denormal Adam moments slow the loop by about 5 %
    try:
        network = BcNetwork(net_cfg)
        if init is None:
            glorot_init_(network,
                         torch.Generator().manual_seed(_torch_seed(cfg.seed, _INIT_STREAM)))
        else:
            _check_init(init, net_cfg, spec, train_samples)
            network.load_state_dict(init.network.state_dict())
        # ``full``: the thermometer code is never built; the first layer trains on segments
        thermometer = spec.name == "full"
        mlp = FlatMlp(net_cfg.sizes, thermometer=(spec.ue_count, spec.queue_limit)
                      if thermometer else None)
        mlp.load_linear(network.layers)
        shuffle = torch.Generator().manual_seed(_torch_seed(cfg.seed, _SHUFFLE_STREAM))
        chunk_cols = cfg.chunk_steps * cfg.batch_size
        xt_ext = torch.ones(spec.dim + 1, 0 if thermometer else min(n, chunk_cols))  # + ones
        xt_np = xt_ext.numpy()
        onehot = torch.nn.functional.one_hot(y_tr, classes).float()
        b = cfg.batch_size
        full_steps, rem = divmod(n, b)
        steps_per_epoch = full_steps + (1 if rem else 0)
        lr0, decay = cfg.learning_rate, cfg.lr_decay
        history: list[dict[str, float]] = []
        logits = torch.empty(n, classes)
        iteration = 0
        t0 = time.perf_counter()
        for epoch in range(1, cfg.epochs + 1):
            te = time.perf_counter()
            perm = torch.randperm(n, generator=shuffle)
            perm_np = perm.numpy()
            yp = y_tr[perm]
            neg = onehot[perm].mul_(-1.0 / b)
            if rem:
                neg[full_steps * b:] *= b / rem
            loss_sum, correct, seen = 0.0, 0, 0
            torch.set_num_threads(1)   # OpenMP hand-offs cost more than they give at batch 32
            bar = tqdm(total=steps_per_epoch, desc=f"epoch {epoch}/{cfg.epochs}", unit="step",
                       disable=not progress, leave=True, mininterval=0.5)
            step = 0
            while step < steps_per_epoch:
                if step < full_steps:
                    count, size = min(cfg.chunk_steps, full_steps - step), b
                    rows = slice(step * b, (step + count) * b)
                else:
                    count, size = 1, rem
                    rows = slice(full_steps * b, n)
                idx = perm_np[rows]
                m = len(idx)
                if thermometer:
                    mlp.run_states(q_tr[idx], p_tr[idx], neg[rows], logits[rows], size,
                                   lr0=lr0, decay=decay, iteration=iteration)
                else:
                    featurizer.encode_transposed(q_tr[idx], p_tr[idx], xt_np[:-1, :m])
                    mlp.run(xt_ext, neg[rows], logits[rows], 0, count, size, lr0=lr0,
                            decay=decay, iteration=iteration)
                step += count
                iteration += count
                z, y = logits[rows], yp[rows]
                loss_sum += float(torch.nn.functional.cross_entropy(z, y, reduction="sum"))
                correct += int((z.argmax(1) == y).sum())
                seen += int(y.shape[0])
                bar.update(count)
                bar.set_postfix(loss=f"{loss_sum / seen:.4f}", acc=f"{correct / seen:.4f}",
                                refresh=False)
            torch.set_num_threads(threads)
            val = _metrics(mlp.state_logits(q_val, p_val) if thermometer else
                           _encoded_logits(mlp.logits, featurizer, q_val, p_val, classes),
                           y_val, classes) if n_val else None
            row = {"epoch": epoch, "loss": loss_sum / seen, "accuracy": correct / seen,
                   "val_loss": val.loss if val else float("nan"),
                   "val_accuracy": val.accuracy if val else float("nan"),
                   "learning_rate": lr0 / (1.0 + decay * iteration),
                   "seconds": time.perf_counter() - te}
            history.append(row)
            bar.set_postfix(loss=f"{row['loss']:.4f}", acc=f"{row['accuracy']:.4f}",
                            val_loss=f"{row['val_loss']:.4f}",
                            val_acc=f"{row['val_accuracy']:.4f}")
            bar.close()
        seconds = time.perf_counter() - t0
        mlp.store_linear(network.layers)
        network.eval()
        prov = {"trainer": "unvail_policy.train", "config": cfg.to_dict(),
                "init": "glorot" if init is None else "warm start from a trained model",
                "validation_split": ("rng argument" if rng is not None else
                                     f"unvail_model.rng.stream({cfg.seed}, 0, SPLIT)")
                + f".permutation({n_all}): the first {n_val} for validation",
                "training_engine": mlp.engine, "steps": iteration, "seconds": seconds,
                "samples": {"train": n, "validation": n_val,
                            "test": len(test_samples) if test_samples is not None else 0},
                "train_data": train_samples.provenance,
                "test_data": test_samples.provenance if test_samples is not None else None,
                "torch": torch.__version__, "numpy": np.__version__,
                "python": platform.python_version()}
        if provenance:
            prov.update(provenance)
        model = TrainedModel(network=network, features=spec,
                             queue_limit=train_samples.queue_limit,
                             sector_count=train_samples.sector_count, provenance=prov)
        metrics = {"train": _metrics(_model_logits(model, q_tr, p_tr), y_tr, classes),
                   "validation": _metrics(_model_logits(model, q_val, p_val), y_val, classes)}
        if test_samples is not None:
            metrics["test"] = evaluate_samples(model, test_samples)
    finally:
        torch.set_num_threads(threads)
        torch.set_flush_denormal(False)   # torch's default
    return TrainResult(model=model, config=cfg, history=history, metrics=metrics,
                       seconds=seconds, steps=iteration, engine=mlp.engine)


def _check_init(init: TrainedModel, net_cfg: NetworkConfig, spec: Any,
                samples: Samples) -> None:
    theirs = (init.network.config.sizes, init.features.name, init.queue_limit,
              init.sector_count)
    mine = (net_cfg.sizes, spec.name, samples.queue_limit, samples.sector_count)
    if theirs != mine:
        raise PolicyError(f"cannot warm-start from a model with (layer sizes, features, "
                          f"queue_limit, sector_count) = {theirs}; the training has {mine}")


# -- files -------------------------------------------------------------------------------------
def save_history(out_dir: str | Path, history: Sequence[dict[str, float]]) -> tuple[Path, Path]:
    """Write ``history.json`` and ``history.csv`` (columns ``HISTORY_COLUMNS``, then any other
    key the rows have, in order of appearance: DAgger adds ``dagger_round``) atomically."""
    d = Path(out_dir)
    j, c = d / "history.json", d / "history.csv"
    write_atomic(j, (json.dumps(list(history), indent=2) + "\n").encode("utf-8"))
    import io

    text = io.StringIO()
    extra = dict.fromkeys(k for r in history for k in r if k not in HISTORY_COLUMNS)
    columns = HISTORY_COLUMNS + tuple(extra)
    w = csv.DictWriter(text, fieldnames=columns, extrasaction="ignore", lineterminator="\n")
    w.writeheader()
    for row in history:
        w.writerow({k: (repr(v) if isinstance(v, float) else v) for k, v in row.items()})
    write_atomic(c, text.getvalue().encode("utf-8"))
    return j, c


def load_samples_files(paths: Sequence[str | Path]) -> Samples:
    """The data sets ``paths``, concatenated in order."""
    return concat_samples([load_samples(p) for p in paths])


@dataclass
class TrainingData:
    """What an entry point trains on: the data sets read from files, and the recipe."""

    train: Samples
    test: Samples | None
    config: TrainConfig
    files: dict[str, list[str]]   # provenance: train_files, test_files


def load_training_data(train_paths: Sequence[str | Path], test_paths: Sequence[str | Path], *,
                       features: str, epochs: int = 40, batch_size: int = 32, seed: int = 0,
                       threads: int = 2, hidden: Sequence[int] = PAPER_HIDDEN) -> TrainingData:
    """Read the data sets and set up torch as an entry point does: ``torch.manual_seed(seed)``
    and ``threads`` intra-op threads for loading and evaluation (the loop itself runs on one)."""
    if not train_paths:
        raise PolicyError("training needs at least one training data set")
    torch.manual_seed(seed)
    torch.set_num_threads(threads)
    train_set = load_samples_files(train_paths)
    test_set = load_samples_files(test_paths) if test_paths else None
    cfg = TrainConfig(features=features, epochs=epochs, batch_size=batch_size, seed=seed,
                      hidden=tuple(hidden))
    files = {"train_files": [str(p) for p in train_paths],
             "test_files": [str(p) for p in test_paths]}
    return TrainingData(train_set, test_set, cfg, files)


def write_training(out_dir: str | Path, result: TrainResult,
                   history: Sequence[dict[str, Any]] | None = None,
                   extra_metrics: dict[str, Any] | None = None) -> Path:
    """Write a training's checkpoint, ``history.json`` / ``history.csv`` (``history``, default
    the result's) and ``metrics.json`` (features, seconds, steps, ``training_engine`` (the
    training loop's: torchscript, eager, ...), the sets' metrics, then
    ``extra_metrics``, which may override them) into ``out_dir``; returns it."""
    out = Path(out_dir)
    save_checkpoint(out, result.model)
    save_history(out, result.history if history is None else history)
    metrics: dict[str, Any] = {"features": result.config.features, "seconds": result.seconds,
                               "steps": result.steps, "training_engine": result.engine,
                               **result.metrics_dict()}
    metrics.update(extra_metrics or {})
    write_atomic(out / "metrics.json", (json.dumps(metrics, indent=2) + "\n").encode("utf-8"))
    return out


def train_from_files(train_paths: Sequence[str | Path], test_paths: Sequence[str | Path], *,
                     features: str, out_dir: str | Path, epochs: int = 40,
                     batch_size: int = 32, seed: int = 0, progress: bool = True,
                     threads: int = 2, hidden: Sequence[int] = PAPER_HIDDEN) -> TrainResult:
    """Train on the data sets ``train_paths``, test on ``test_paths``, write a checkpoint.

    ``out_dir`` receives ``weights.pt``, ``config.json``, ``history.json``, ``history.csv`` and
    ``metrics.json`` (train / validation / test accuracy, loss and confusion matrix). As an
    entry point it seeds torch (``load_training_data``). DAgger after the behavioural cloning
    is ``unvail_policy.dagger.dagger_from_files``, which composes this module's pieces.
    """
    data = load_training_data(train_paths, test_paths, features=features, epochs=epochs,
                              batch_size=batch_size, seed=seed, threads=threads, hidden=hidden)
    result = train(data.train, config=data.config, test_samples=data.test, progress=progress,
                   provenance=data.files)
    write_training(out_dir, result)
    return result
