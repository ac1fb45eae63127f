"""Training: the fast loop equals autograd + torch Adam; a short run learns; files written."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from unvail_model import PAPER
from unvail_model.samples import Samples, expert_samples, save_samples
from unvail_policy import PolicyError
from unvail_policy._fastmlp import FlatMlp, scripted_chunk, train_chunk
from unvail_policy.checkpoint import TrainedModel
from unvail_policy.features import feature_spec
from unvail_policy.network import BcNetwork, NetworkConfig, glorot_init_
from unvail_policy.train import (
    HISTORY_COLUMNS,
    TrainConfig,
    evaluate_samples,
    train,
    train_from_files,
)


@pytest.fixture(scope="module")
def data() -> tuple[Samples, Samples]:
    # 2 frames of 1000 events: runs 0-1 to train, run 2 to test
    return expert_samples(PAPER, [0, 1], 2), expert_samples(PAPER, [2], 2)


@pytest.mark.parametrize("engine", ["torchscript", "eager"])
def test_fast_step_equals_autograd_and_torch_adam(engine: str) -> None:
    # GIVEN the same network in the fast loop and as an nn.Module with torch.optim.Adam
    gen = torch.Generator().manual_seed(0)
    cfg = NetworkConfig(input_dim=7, output_dim=4, hidden=(6, 9))
    net = glorot_init_(BcNetwork(cfg), gen)
    with torch.no_grad():
        for layer in net.layers:
            layer.bias.uniform_(-0.5, 0.5, generator=gen)
    mlp = FlatMlp(cfg.sizes)
    if engine == "eager":
        mlp.chunk = train_chunk
    else:
        assert scripted_chunk()[1] == "torchscript"
    mlp.load_linear(net.layers)
    batch, steps = 8, 4
    x = torch.randn(batch * steps, 7, generator=gen)
    y = torch.randint(0, 4, (batch * steps,), generator=gen)
    xt = torch.ones(8, batch * steps)
    xt[:-1] = x.t()
    neg = -torch.nn.functional.one_hot(y, 4).float() / batch
    logits = torch.empty(batch * steps, 4)
    # WHEN both take 4 steps with a decaying learning rate
    mlp.run(xt, neg, logits, 0, steps, batch, lr0=0.01, decay=0.1, iteration=0)
    opt = torch.optim.Adam(net.parameters(), lr=0.01, eps=1e-7)
    ref = []
    for k in range(steps):
        for group in opt.param_groups:
            group["lr"] = 0.01 / (1 + 0.1 * k)
        z = net(x[k * batch:(k + 1) * batch])
        ref.append(z.detach())
        loss = torch.nn.functional.cross_entropy(z, y[k * batch:(k + 1) * batch])
        opt.zero_grad()
        loss.backward()
        opt.step()
    # THEN logits before each update and the final weights agree
    assert torch.allclose(torch.cat(ref), logits, atol=1e-5)
    copy = BcNetwork(cfg)
    mlp.store_linear(copy.layers)
    for a, b in zip(net.parameters(), copy.parameters(), strict=True):
        assert torch.allclose(a, b, atol=1e-6)


def test_short_training_learns_above_chance(data: tuple[Samples, Samples]) -> None:
    train_set, test_set = data
    result = train(train_set, config=TrainConfig(features="full", epochs=2, seed=0),
                   test_samples=test_set, progress=False)
    assert len(result.history) == 2
    assert set(HISTORY_COLUMNS) <= set(result.history[0])
    assert result.steps == 2 * 100          # 3200 training samples / 32
    # chance is 1/5 and always naming the most frequent UE scores about 1/4; 2 epochs on 4000
    # samples reach about 0.63 (seeds 0-2: 0.61-0.64)
    majority = np.bincount(test_set.ue).max() / len(test_set)
    assert majority < 0.3
    assert result.metrics["test"].accuracy > 0.5
    assert result.history[1]["loss"] < result.history[0]["loss"]
    conf = result.metrics["test"].confusion
    assert conf.shape == (5, 5) and conf.sum() == len(test_set)
    again = evaluate_samples(result.model, test_set)
    assert again.accuracy == result.metrics["test"].accuracy


def test_full_evaluation_uses_table_lookups_equal_to_the_dense_code(
        data: tuple[Samples, Samples]) -> None:
    # GIVEN a full-features learner (Glorot weights, random biases) and expert samples
    samples = data[1]
    spec = feature_spec("full", samples.ue_count, samples.queue_limit)
    net = glorot_init_(BcNetwork(NetworkConfig(spec.dim, spec.ue_count)),
                       torch.Generator().manual_seed(5))
    gen = torch.Generator().manual_seed(6)
    with torch.no_grad():
        for name, param in net.named_parameters():
            if name.endswith("bias"):
                param.uniform_(-0.5, 0.5, generator=gen)
    model = TrainedModel(network=net, features=spec, queue_limit=samples.queue_limit,
                         sector_count=samples.sector_count)
    # WHEN it is evaluated (table lookups, no thermometer code built)
    result = evaluate_samples(model, samples)
    # THEN loss, accuracy and confusion are those of the dense network on the built code
    x = torch.from_numpy(model.featurizer().encode(samples.queue_lengths, samples.active_ue))
    y = torch.from_numpy(samples.ue.astype(np.int64))
    with torch.no_grad():
        z = net(x)
    assert result.loss == pytest.approx(float(torch.nn.functional.cross_entropy(z, y)),
                                        rel=1e-5)
    pred = z.argmax(1)
    assert result.accuracy == float((pred == y).double().mean())
    assert np.array_equal(result.confusion.ravel(),
                          np.bincount((y * 5 + pred).numpy(), minlength=25))


def test_training_is_reproducible(data: tuple[Samples, Samples]) -> None:
    train_set = data[0].select(slice(0, 1000))
    cfg = TrainConfig(features="paper", epochs=1, seed=3)
    a = train(train_set, config=cfg, progress=False)
    b = train(train_set, config=cfg, progress=False)
    for pa, pb in zip(a.model.network.parameters(), b.model.network.parameters(),
                      strict=True):
        assert torch.equal(pa, pb)
    c = train(train_set, config=TrainConfig(features="paper", epochs=1, seed=4),
              progress=False)
    assert not torch.equal(a.model.network.layers[0].weight, c.model.network.layers[0].weight)


def test_partial_last_batch_is_trained(data: tuple[Samples, Samples]) -> None:
    part = data[0].select(slice(0, 1010))   # 808 training samples: 25 batches of 32 + 8
    result = train(part, config=TrainConfig(epochs=1), progress=False)
    assert result.steps == 26
    assert np.isfinite(result.history[0]["loss"])


def test_bad_options_are_named() -> None:
    with pytest.raises(PolicyError, match="features = 'raw'"):
        TrainConfig(features="raw")
    with pytest.raises(PolicyError, match="epochs = 0"):
        TrainConfig(epochs=0)
    assert TrainConfig().lr_decay == pytest.approx(1e-3 / 40)


def test_train_from_files_writes_the_checkpoint_dir(tmp_path: Path,
                                                    data: tuple[Samples, Samples]) -> None:
    train_path = save_samples(tmp_path / "train.npz", data[0].select(slice(0, 1000)))
    test_path = save_samples(tmp_path / "test.npz", data[1].select(slice(0, 500)))
    out = tmp_path / "model"
    result = train_from_files([train_path], [test_path], features="paper", out_dir=out,
                              epochs=2, progress=False)
    names = sorted(p.name for p in out.iterdir())
    assert names == ["config.json", "history.csv", "history.json", "metrics.json",
                     "weights.pt"]
    metrics = json.loads((out / "metrics.json").read_text())
    for split in ("train", "validation", "test"):
        assert 0.0 <= metrics[split]["accuracy"] <= 1.0
        assert len(metrics[split]["confusion"]) == 5
    assert metrics["test"]["accuracy"] == result.metrics["test"].accuracy
    rows = list(csv.DictReader((out / "history.csv").open()))
    assert [int(r["epoch"]) for r in rows] == [1, 2]
    assert float(rows[1]["loss"]) == result.history[1]["loss"]
    assert json.loads((out / "history.json").read_text()) == result.history
    config = json.loads((out / "config.json").read_text())
    assert config["provenance"]["train_files"] == [str(train_path)]
