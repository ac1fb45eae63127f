"""The fast loop's thermometer-coded first layer equals the dense layer on the thermometer code.

Reference: the same weights in ``BcNetwork`` (``nn.Linear``) on the features ``Featurizer``
builds, with autograd (forward values and gradients of the mean cross-entropy) and
``torch.optim.Adam`` (updates).
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from unvail_policy._fastmlp import FlatMlp, ThermometerCode, table_logits
from unvail_policy.features import Featurizer, feature_spec
from unvail_policy.network import BcNetwork, NetworkConfig, glorot_init_

UES, LIMIT = 3, 7
SIZES = (UES * LIMIT + UES, 6, 5, UES)


def _states(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    q = rng.integers(0, LIMIT + 1, size=(n, UES)).astype(np.int16)
    edges = np.array([[0, 0, 0], [LIMIT, LIMIT, LIMIT], [3, 3, 3], [0, LIMIT, 2]])   # ties
    q[:len(edges)] = edges[:n]
    p = rng.integers(-1, UES, size=n).astype(np.int8)
    p[0] = -1                                                            # no active UE
    return q, p


def _network(seed: int) -> BcNetwork:
    gen = torch.Generator().manual_seed(seed)
    net = glorot_init_(BcNetwork(NetworkConfig(SIZES[0], SIZES[-1], SIZES[1:-1])), gen)
    with torch.no_grad():
        for layer in net.layers:
            layer.bias.uniform_(-0.5, 0.5, generator=gen)
    return net


def _dense_inputs(q: np.ndarray, p: np.ndarray) -> torch.Tensor:
    spec = feature_spec("full", UES, LIMIT)
    return torch.from_numpy(Featurizer(spec, queue_limit=LIMIT, sector_count=36).encode(q, p))


def _neg(y: torch.Tensor, batch: int) -> torch.Tensor:
    return -torch.nn.functional.one_hot(y, UES).float() / batch


@pytest.mark.parametrize("engine", ["torchscript", "eager", "public"])
@pytest.mark.parametrize("batch", [8, 5, 1])
def test_thermometer_step_equals_dense_layer_with_autograd(engine: str, batch: int) -> None:
    # GIVEN random states (with empty and full queues, ties, no active UE) and labels
    rng = np.random.default_rng(batch)
    q, p = _states(rng, batch)
    y = torch.from_numpy(rng.integers(0, UES, size=batch))
    net = _network(batch)
    mlp = FlatMlp(SIZES, thermometer=(UES, LIMIT), engine=engine)
    assert mlp.engine == engine
    mlp.load_linear(net.layers)
    # WHEN the fast loop takes one step (lr 0: the gradient stays in mlp.grad, weights stay)
    logits = torch.empty(batch, UES)
    mlp.run_states(q, p, _neg(y, batch), logits, batch, lr0=0.0, decay=0.0, iteration=0)
    # THEN its logits and gradients are autograd's on the dense thermometer code
    x = _dense_inputs(q, p)
    z = net(x)
    torch.nn.functional.cross_entropy(z, y).backward()
    assert torch.allclose(logits, z.detach(), atol=1e-5)
    for ga, layer in zip(mlp.gA, net.layers, strict=True):
        assert torch.allclose(ga[:, :-1], layer.weight.grad, atol=1e-6)
        assert torch.allclose(ga[:, -1], layer.bias.grad, atol=1e-6)
    # inputs that are 0 in every state (queue lengths above the batch's) get an exact zero
    unused = torch.from_numpy(~x.numpy().any(axis=0))
    assert unused.any()
    assert torch.all(mlp.gA[0][:, :-1][:, unused] == 0.0)


def test_thermometer_training_equals_dense_training() -> None:
    # GIVEN the same weights in the dense loop (on the built code) and the thermometer loop
    rng = np.random.default_rng(7)
    batch, steps = 8, 6
    q, p = _states(rng, batch * steps)
    y = torch.from_numpy(rng.integers(0, UES, size=batch * steps))
    net = _network(3)
    dense, therm = FlatMlp(SIZES), FlatMlp(SIZES, thermometer=(UES, LIMIT))
    dense.load_linear(net.layers)
    therm.load_linear(net.layers)
    xt = torch.ones(SIZES[0] + 1, batch * steps)
    xt[:-1] = _dense_inputs(q, p).t()
    neg = _neg(y, batch)
    z_dense, z_therm = torch.empty(batch * steps, UES), torch.empty(batch * steps, UES)
    # WHEN both take 6 Adam steps with a decaying learning rate
    dense.run(xt, neg, z_dense, 0, steps, batch, lr0=0.01, decay=0.1, iteration=0)
    therm.run_states(q, p, neg, z_therm, batch, lr0=0.01, decay=0.1, iteration=0)
    # THEN the logits before each update and the final weights agree to float rounding
    assert torch.allclose(z_dense, z_therm, atol=1e-5)
    for a, b in zip(dense.A, therm.A, strict=True):
        assert torch.allclose(a, b, atol=1e-5)
    # and the dense and table logits of the trained weights agree
    x = xt[:-1].t().contiguous()
    assert torch.allclose(therm.state_logits(q, p), dense.logits(x), atol=1e-5)


def test_thermometer_code_segments() -> None:
    # GIVEN one batch of 3 states of 3 UEs with queues of 7 packets
    code = ThermometerCode(UES, LIMIT)
    q = np.array([[2, 0, 7], [5, 0, 7], [2, 0, 1]])
    seg, starts, c = code.prepare(q, np.array([1, -1, 0]), 3)
    seg, starts, c = seg[0].numpy(), starts[0].numpy(), c[0].numpy()
    # each segment starts at its first row (an empty one where the next one starts)
    assert starts.tolist() == [0, 2, 2, 5, 7, 7, 7, 7, 14, 15, 21, 21, 21, 22, 23, 24]
    assert all(seg[starts[k]] == k for k in range(len(starts))
               if k + 1 == len(starts) or starts[k + 1] > starts[k])
    assert c.shape == (code.slots(3), 3) == (3 * 4 + 4, 3)
    # UE 0 (queue lengths 2, 5, 2): rows j = 1-2 -> segment 0, 3-5 -> 2, 6-7 -> 3 (zero)
    assert seg[:7].tolist() == [0, 0, 2, 2, 2, 3, 3]
    assert c[0].tolist() == [1, 1, 1] and c[2].tolist() == [0, 1, 0] and not c[3].any()
    # UE 1 (all empty): every row above all queue lengths
    assert seg[7:14].tolist() == [4 + 3] * 7
    # the active UE one-hot and the bias row
    assert seg[21:].tolist() == [12, 13, 14, 15]
    assert c[12].tolist() == [0, 0, 1] and c[13].tolist() == [1, 0, 0]
    assert not c[14].any() and c[15].tolist() == [1, 1, 1]
    with pytest.raises(ValueError, match="expected"):
        code.prepare(q[:2], np.array([1, -1]), 3)


def _reference_segments(q: np.ndarray, p: np.ndarray, batch: int, limit: int
                        ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``ThermometerCode.prepare`` written out plainly, one batch and one UE at a time."""
    n = q.shape[1]
    count, slots, rows = len(q) // batch, n * (batch + 1) + n + 1, n * limit + n + 1
    seg = np.zeros((count, rows), np.int64)
    starts = np.zeros((count, slots), np.int64)
    code = np.zeros((count, slots, batch), np.float32)
    for c in range(count):
        qb, pb = np.clip(q[c * batch:(c + 1) * batch], 0, limit), p[c * batch:(c + 1) * batch]
        for i in range(n):
            ranked = sorted(qb[:, i])
            for k in range(batch + 1):
                starts[c, i * (batch + 1) + k] = i * limit + (ranked[k - 1] if k else 0)
                if k < batch:
                    code[c, i * (batch + 1) + k] = qb[:, i] >= ranked[k]
            for j in range(1, limit + 1):
                seg[c, i * limit + j - 1] = i * (batch + 1) + int((qb[:, i] < j).sum())
        for k in range(n + 1):                      # the active UE one-hot, then the bias
            seg[c, n * limit + k] = n * (batch + 1) + k
            starts[c, n * (batch + 1) + k] = n * limit + k
            code[c, n * (batch + 1) + k] = (pb == k) if k < n else 1.0
    return seg, starts, code


@pytest.mark.parametrize(("ues", "limit", "batch", "count"),
                         [(UES, LIMIT, 8, 3), (UES, LIMIT, 1, 4), (1, 1, 5, 2), (5, 200, 32, 2)])
def test_thermometer_code_equals_the_plain_construction(ues: int, limit: int, batch: int,
                                                        count: int) -> None:
    # GIVEN random states with empty and full queues, ties and no active UE
    rng = np.random.default_rng(ues * 1000 + batch)
    q = rng.integers(0, limit + 1, size=(batch * count, ues)).astype(np.int16)
    q[0], q[-1] = 0, limit
    q[1:3] = q[4 % len(q)]
    p = rng.integers(-1, ues, size=batch * count).astype(np.int8)
    code = ThermometerCode(ues, limit)
    # WHEN the batches are prepared twice (the second call reuses the buffers)
    code.prepare(q[::-1].copy(), p[::-1].copy(), batch)
    got = code.prepare(q, p, batch)
    # THEN they equal the plain construction exactly
    for mine, ref in zip(got, _reference_segments(q, p, batch, limit), strict=True):
        assert np.array_equal(mine.numpy(), ref)


def test_table_logits_equal_the_dense_layer_on_paper_sized_codes() -> None:
    # GIVEN a network on the thermometer code of 5 UEs x 200 packets and random states
    ues, limit = 5, 200
    rng = np.random.default_rng(11)
    q = rng.integers(0, limit + 1, size=(300, ues)).astype(np.int16)
    p = rng.integers(-1, ues, size=300).astype(np.int8)
    gen = torch.Generator().manual_seed(2)
    net = glorot_init_(BcNetwork(NetworkConfig(ues * limit + ues, ues, (12, 7))), gen)
    layers = [torch.from_numpy(np.hstack([w.T, b[:, None]])) for w, b in net.numpy_layers()]
    # WHEN the logits are computed as table lookups, in blocks smaller than the data
    got = table_logits(layers, ues, limit, q, p, rows=128)
    # THEN they are the dense network's on the built code, to float rounding
    spec = feature_spec("full", ues, limit)
    x = torch.from_numpy(Featurizer(spec, queue_limit=limit, sector_count=36).encode(q, p))
    with torch.no_grad():
        assert torch.allclose(got, net(x), atol=1e-5)
    with pytest.raises(ValueError, match="thermometer code"):
        table_logits(layers, ues, limit - 1, q, p)
