"""A fast CPU training loop for small MLPs: hand-written backward pass and fused Adam.

Why not ``nn.Module`` + autograd + ``torch.optim.Adam``: the paper's recipe is about 500 000
optimizer steps on batches of 32, where each step is microseconds of arithmetic and the cost
is per-op overhead. Measured on the 2-core test machine (paper network, 15 inputs, batch 32):
autograd + ``Adam(fused=True)`` 1 150 us/step, this loop in eager Python 380 us/step, this loop
as TorchScript 250 us/step (about 200 us of it are the matrix products, at MKL's small-matrix
speed). One intra-op thread is fastest: with two, every small op pays an OpenMP hand-off
(800 us/step), and ``torch.compile`` was not faster (950 us/step) and takes 40 s to compile.

Layout: all weights and biases live in one flat tensor (so Adam is a single fused kernel); layer
``j`` is a view ``A[j]`` of shape ``(out, in + 1)`` whose last column is the bias, which is
exactly ``nn.Linear``'s ``weight`` beside its ``bias``. Activations are kept transposed,
``(features + 1, batch)``, with a constant row of ones, so each layer is one matrix product
with its bias and the bias gradient falls out of the weight gradient's product. The math is
the standard one (softmax cross-entropy, mean over the batch, ReLU); the tests compare a step
with autograd + ``torch.optim.Adam``.

TorchScript (``torch.jit.script``) is deprecated in torch 2.x; it is used because it runs the
loop without Python's per-op cost. If scripting fails, the identical Python function runs
eagerly (same numbers, about 1.5x slower).
"""

from __future__ import annotations

import itertools
import warnings
from collections.abc import Callable
from typing import Any, List  # noqa: UP035 - TorchScript needs typing.List

import torch

__all__ = ["FlatMlp", "train_chunk", "scripted_chunk"]


def train_chunk(XT: torch.Tensor, negY: torch.Tensor, logits: torch.Tensor,
                start: int, count: int, batch: int, flat: List[torch.Tensor],  # noqa: UP006
                grad: List[torch.Tensor], exp_avg: List[torch.Tensor],  # noqa: UP006
                exp_avg_sq: List[torch.Tensor], step_t: List[torch.Tensor],  # noqa: UP006
                A: List[torch.Tensor], AwT: List[torch.Tensor],  # noqa: UP006
                gA: List[torch.Tensor], HT: List[torch.Tensor],  # noqa: UP006
                HTs: List[torch.Tensor], HTT: List[torch.Tensor],  # noqa: UP006
                dT: List[torch.Tensor], delta: torch.Tensor,  # noqa: UP006
                lr0: float, decay: float, it0: int, beta1: float, beta2: float,
                eps: float) -> int:
    """``count`` optimizer steps on consecutive batches of ``batch`` columns of ``XT``.

    ``XT`` ``(in + 1, n)``: inputs transposed with a last row of ones. ``negY`` ``(n, out)``:
    minus the one-hot labels divided by ``batch``. Each step writes its batch's logits (before
    the update) into ``logits[start + k * batch ...]``; the learning rate of step ``it`` is
    ``lr0 / (1 + decay * it)`` with ``it = it0 + k``. The Adam tensors come as one-element
    lists made by the caller: TorchScript drops an in-place op on a list built inside the
    function as dead code, but keeps writes to its inputs.
    """
    last = len(A) - 1
    no_max: List[torch.Tensor] = []  # noqa: UP006
    inv_b = 1.0 / batch
    d_top = delta.t()
    w_top = A[last].t()
    for k in range(count):
        s = start + k * batch
        x_t = XT[:, s:s + batch]
        torch.mm(A[0], x_t, out=HTs[0]).relu_()
        for j in range(1, last):
            torch.mm(A[j], HT[j - 1], out=HTs[j]).relu_()
        z = torch.mm(HTT[last - 1], w_top, out=logits[s:s + batch])
        torch.add(negY[s:s + batch], torch.softmax(z, 1), alpha=inv_b, out=delta)
        torch.mm(d_top, HTT[last - 1], out=gA[last])
        d = torch.ops.aten.threshold_backward(torch.mm(AwT[last], d_top, out=dT[last - 1]),
                                              HTs[last - 1], 0.0)
        for j in range(last - 1, 0, -1):
            torch.mm(d, HTT[j - 1], out=gA[j])
            d = torch.ops.aten.threshold_backward(torch.mm(AwT[j], d, out=dT[j - 1]),
                                                  HTs[j - 1], 0.0)
        torch.mm(d, x_t.t(), out=gA[0])
        step_t[0].add_(1.0)
        lr = lr0 / (1.0 + decay * (it0 + k))
        torch._fused_adam_(flat, grad, exp_avg, exp_avg_sq, no_max, step_t, lr=lr,
                           beta1=beta1, beta2=beta2, weight_decay=0.0, eps=eps,
                           amsgrad=False, maximize=False)
    return count


_SCRIPTED: list[Callable[..., int]] = []


def scripted_chunk() -> tuple[Callable[..., int], str]:
    """``(function, engine)``: the TorchScript ``train_chunk``, or the eager one if scripting
    is unavailable (``engine`` says which: ``"torchscript"`` or ``"eager"``)."""
    if not _SCRIPTED:
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", DeprecationWarning)
                fn = torch.jit.script(train_chunk)
            _SCRIPTED.append(fn)
        except Exception:
            _SCRIPTED.append(train_chunk)
    fn = _SCRIPTED[0]
    return fn, "eager" if fn is train_chunk else "torchscript"


class _Buffers:
    """Activation and gradient scratch for one batch size."""

    def __init__(self, sizes: tuple[int, ...], batch: int) -> None:
        hidden = sizes[1:-1]
        self.HT = [torch.ones(h + 1, batch) for h in hidden]
        self.HTs = [t[:-1] for t in self.HT]
        self.HTT = [t.t() for t in self.HT]
        self.dT = [torch.empty(h, batch) for h in hidden]
        self.delta = torch.empty(batch, sizes[-1])


class FlatMlp:
    """The parameters and Adam state of an MLP in one flat tensor, and its training steps.

    ``sizes`` are the layer widths, input first (at least one hidden layer).
    """

    def __init__(self, sizes: tuple[int, ...], *, beta1: float = 0.9, beta2: float = 0.999,
                 eps: float = 1e-7) -> None:
        if len(sizes) < 3:
            raise ValueError("FlatMlp needs at least one hidden layer")
        self.sizes = sizes
        self.offsets: list[int] = []
        total = 0
        for a, b in itertools.pairwise(sizes):
            self.offsets.append(total)
            total += b * (a + 1)
        self.flat = torch.zeros(total)
        self.grad = torch.zeros(total)
        self.exp_avg = torch.zeros(total)
        self.exp_avg_sq = torch.zeros(total)
        self.step_t = torch.zeros(())
        self.A = self._views(self.flat)
        self.gA = self._views(self.grad)
        self.AwT = [a[:, :-1].t() for a in self.A]
        self.beta1, self.beta2, self.eps = beta1, beta2, eps
        self._buffers: dict[int, _Buffers] = {}
        self._adam = ([self.flat], [self.grad], [self.exp_avg], [self.exp_avg_sq],
                      [self.step_t])
        self.chunk, self.engine = scripted_chunk()

    def _views(self, t: torch.Tensor) -> list[torch.Tensor]:
        return [t[o:o + b * (a + 1)].view(b, a + 1)
                for o, (a, b) in zip(self.offsets, itertools.pairwise(self.sizes),
                                     strict=True)]

    @property
    def parameter_count(self) -> int:
        return int(self.flat.numel())

    def load_linear(self, layers: Any) -> None:
        """Copy weights from a sequence of ``nn.Linear`` (``BcNetwork.layers``)."""
        with torch.no_grad():
            for a, layer in zip(self.A, layers, strict=True):
                a[:, :-1].copy_(layer.weight)
                a[:, -1].copy_(layer.bias)

    def store_linear(self, layers: Any) -> None:
        """Copy the weights into a sequence of ``nn.Linear`` (fresh storage, not views)."""
        with torch.no_grad():
            for a, layer in zip(self.A, layers, strict=True):
                layer.weight.copy_(a[:, :-1])
                layer.bias.copy_(a[:, -1])

    def run(self, XT: torch.Tensor, negY: torch.Tensor, logits: torch.Tensor,
            start: int, count: int, batch: int, *, lr0: float, decay: float,
            iteration: int) -> int:
        """``count`` steps of batch ``batch`` from column ``start`` (see ``train_chunk``)."""
        buf = self._buffers.get(batch)
        if buf is None:
            buf = self._buffers[batch] = _Buffers(self.sizes, batch)
        with torch.no_grad():
            return self.chunk(XT, negY, logits, start, count, batch, self._adam[0],
                              self._adam[1], self._adam[2], self._adam[3], self._adam[4],
                              self.A, self.AwT,
                              self.gA, buf.HT, buf.HTs, buf.HTT, buf.dT, buf.delta, float(lr0),
                              float(decay), int(iteration), self.beta1, self.beta2, self.eps)

    @torch.no_grad()
    def logits(self, x: torch.Tensor, rows: int = 16_384) -> torch.Tensor:
        """Logits of ``x`` ``(n, in)`` with the current weights, in blocks of ``rows``."""
        out = torch.empty(x.shape[0], self.sizes[-1])
        last = len(self.A) - 1
        for s in range(0, x.shape[0], rows):
            h = x[s:s + rows]
            for j, a in enumerate(self.A):
                h = torch.addmm(a[:, -1], h, a[:, :-1].t())
                if j < last:
                    h.relu_()
            out[s:s + rows] = h
        return out
