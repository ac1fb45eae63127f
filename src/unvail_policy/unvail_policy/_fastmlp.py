"""A fast CPU training loop for small MLPs: hand-written backward pass and fused Adam.

Why not ``nn.Module`` + autograd + ``torch.optim.Adam``: the paper's recipe is about 500 000
optimizer steps on batches of 32, where each step is microseconds of arithmetic and the cost
is per-op overhead. Measured on the 2-core test machine (paper network, batch 32, one step):
autograd + ``Adam(fused=True)`` about 1 150 us, this loop in eager Python about 450 us, this
loop as TorchScript about 300 us, of which about 85 us are per-op overhead (measured with
2-unit layers), about 45 us the fused Adam kernel and the rest MKL's small matrix products.
One intra-op thread is fastest: with two, small ops pay OpenMP/MKL hand-offs (354 vs 302 us);
splitting each batch over two cores with ``torch.jit.fork`` was slower still (525 vs 350 us:
waking the other thread costs more than half a step saves), and ``torch.compile`` was not
faster (950 us) and compiles for 40 s.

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


def forward_backward(x_t: torch.Tensor, neg_y: torch.Tensor, z_out: torch.Tensor,
                     inv_b: float, A: List[torch.Tensor],  # noqa: UP006
                     AwT: List[torch.Tensor], gA: List[torch.Tensor],  # noqa: UP006
                     HT: List[torch.Tensor], HTs: List[torch.Tensor],  # noqa: UP006
                     HTT: List[torch.Tensor], dT: List[torch.Tensor],  # noqa: UP006
                     delta: torch.Tensor) -> int:
    """Forward and backward pass of one batch; the gradient (summed over the batch, times
    ``inv_b``) goes into ``gA``, the logits into ``z_out``.

    ``x_t`` ``(in + 1, b)``: inputs transposed with a last row of ones. ``neg_y`` ``(b, out)``:
    minus the one-hot labels times ``inv_b``. ``HT``/``HTs``/``HTT``/``dT``/``delta`` are
    scratch buffers for this batch size (``_Buffers``).
    """
    last = len(A) - 1
    torch.mm(A[0], x_t, out=HTs[0]).relu_()
    for j in range(1, last):
        torch.mm(A[j], HT[j - 1], out=HTs[j]).relu_()
    z = torch.mm(HTT[last - 1], A[last].t(), out=z_out)
    torch.add(neg_y, torch.softmax(z, 1), alpha=inv_b, out=delta)
    d_top = delta.t()
    torch.mm(d_top, HTT[last - 1], out=gA[last])
    d = torch.ops.aten.threshold_backward(torch.mm(AwT[last], d_top, out=dT[last - 1]),
                                          HTs[last - 1], 0.0)
    for j in range(last - 1, 0, -1):
        torch.mm(d, HTT[j - 1], out=gA[j])
        d = torch.ops.aten.threshold_backward(torch.mm(AwT[j], d, out=dT[j - 1]),
                                              HTs[j - 1], 0.0)
    torch.mm(d, x_t.t(), out=gA[0])
    return 0


def adam_step(params: List[torch.Tensor], grads: List[torch.Tensor],  # noqa: UP006
              exp_avgs: List[torch.Tensor], exp_avg_sqs: List[torch.Tensor],  # noqa: UP006
              steps: List[torch.Tensor], lr: float, beta1: float, beta2: float,  # noqa: UP006
              eps: float) -> int:
    """One fused Adam update (torch's ``Adam(fused=True)`` kernel).

    The one-element lists must come from the caller as they are: TorchScript drops an in-place
    op on a list built, or taken out of a nested list, inside the function as dead code; it
    keeps writes to lists that are arguments of the scripted function.
    """
    no_max: List[torch.Tensor] = []  # noqa: UP006
    steps[0].add_(1.0)
    torch._fused_adam_(params, grads, exp_avgs, exp_avg_sqs, no_max, steps, lr=lr,
                       beta1=beta1, beta2=beta2, weight_decay=0.0, eps=eps, amsgrad=False,
                       maximize=False)
    return 0


def train_chunk(XT: torch.Tensor, negY: torch.Tensor, logits: torch.Tensor,
                start: int, count: int, batch: int,
                A: List[torch.Tensor], AwT: List[torch.Tensor],  # noqa: UP006
                gA: List[torch.Tensor], bufs: List[List[torch.Tensor]],  # noqa: UP006
                params: List[torch.Tensor], grads: List[torch.Tensor],  # noqa: UP006
                exp_avgs: List[torch.Tensor], exp_avg_sqs: List[torch.Tensor],  # noqa: UP006
                steps: List[torch.Tensor], lr0: float, decay: float, it0: int,  # noqa: UP006
                beta1: float, beta2: float, eps: float) -> int:
    """``count`` optimizer steps on consecutive batches of ``batch`` columns of ``XT``.

    ``XT`` ``(in + 1, n)``: inputs transposed with a last row of ones. ``negY`` ``(n, out)``:
    minus the one-hot labels divided by ``batch``. Each step writes its batch's logits (before
    the update) into ``logits[start + k * batch ...]``; the learning rate of step ``it`` is
    ``lr0 / (1 + decay * it)`` with ``it = it0 + k``. ``params .. steps`` are the one-element
    Adam lists over the flat parameter tensor (see ``adam_step``).
    """
    inv_b = 1.0 / batch
    for k in range(count):
        s = start + k * batch
        forward_backward(XT.narrow(1, s, batch), negY.narrow(0, s, batch),
                         logits.narrow(0, s, batch), inv_b, A, AwT, gA, bufs[0], bufs[1],
                         bufs[2], bufs[3], bufs[4][0])
        adam_step(params, grads, exp_avgs, exp_avg_sqs, steps,
                  lr0 / (1.0 + decay * (it0 + k)), beta1, beta2, eps)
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
            # guard against the dead-code pitfall above: the Adam update must survive
            if "_fused_adam_" not in str(fn.inlined_graph):
                raise RuntimeError("TorchScript dropped the Adam update")
            _SCRIPTED.append(fn)
        except Exception:
            _SCRIPTED.append(train_chunk)
    fn = _SCRIPTED[0]
    return fn, "eager" if fn is train_chunk else "torchscript"


class _Buffers:
    """Activation and gradient scratch for one batch size, as ``forward_backward`` takes it:
    ``[HT, HTs, HTT, dT, [delta]]``."""

    def __init__(self, sizes: tuple[int, ...], batch: int) -> None:
        hidden = sizes[1:-1]
        ht = [torch.ones(h + 1, batch) for h in hidden]
        self.lists = [ht, [t[:-1] for t in ht], [t.t() for t in ht],
                      [torch.empty(h, batch) for h in hidden],
                      [torch.empty(batch, sizes[-1])]]


class FlatMlp:
    """The parameters and Adam state of an MLP in one flat tensor, and its training steps.

    ``sizes`` are the layer widths, input first (at least one hidden layer). Run it with one
    intra-op thread (``torch.set_num_threads(1)``).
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
        self.step = torch.zeros(())
        self.A = self._views(self.flat)
        self.gA = self._views(self.grad)
        self.AwT = [a[:, :-1].t() for a in self.A]
        self.beta1, self.beta2, self.eps = beta1, beta2, eps
        self._buffers: dict[int, _Buffers] = {}
        self._adam = [[self.flat], [self.grad], [self.exp_avg], [self.exp_avg_sq], [self.step]]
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
            return self.chunk(XT, negY, logits, start, count, batch, self.A, self.AwT, self.gA,
                              buf.lists, *self._adam, float(lr0), float(decay), int(iteration),
                              self.beta1, self.beta2, self.eps)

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
