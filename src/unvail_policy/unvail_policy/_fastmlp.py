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

**The thermometer-coded first layer** (``FlatMlp(..., thermometer=(N, queue_limit))``, the
``full`` features). Its input is never built: UE ``i``'s ``queue_limit`` inputs
``queue_length[i]>=j`` only say which of the layer's columns add up, so its output for a state
is the bias, plus for each UE the sum of the first ``q_i`` columns of its block (a row of the
cumulative-sum table ``BcPolicy`` uses), plus the active UE's column. Within one batch, the
columns of UE ``i`` between two consecutive queue lengths of the batch are always added
together, so the layer works on these *segments*: ``seg`` maps each input row to its segment
(``ThermometerCode``), the forward pass sums the weight rows per segment (``embedding_bag``) and
multiplies the at most ``N * (b + 1) + N + 1`` segment sums by the batch's segment code (is
``q_i`` of the sample at least the segment's queue length; the active UE one-hot; a row of
ones for the bias), which sums exactly each state's table rows. The backward pass is the same
product transposed: the gradient of a segment, copied back to each of its rows
(``index_select``), is the dense layer's gradient of those rows, because they had equal inputs
in every sample of the batch; rows above the batch's longest queue get an exact zero. A plain
cumulative-sum table measured slower than even the dense product: ``torch.cumsum`` is a scalar
loop, and the backward pass needs a reverse cumulative sum as well. The layer's weights are
stored transposed, ``(in + 1, out)``, so segments are rows; ``A[0]`` is then a strided view
with ``nn.Linear``'s layout, and the checkpoint does not change. ``ThermometerCode.prepare``
builds the segments of a whole chunk of steps at once, outside the scripted loop (vectorised
numpy and torch ops, where inside the loop it would add about ten ops to every step).
Evaluation never builds the code either: ``table_logits`` sums one row of each UE's
cumulative-sum table per state (in float64, rounded once, as ``BcPolicy`` does), so it differs
from the dense product on the code only in float rounding.

What ``full`` still pays over ``paper`` per step, and why it stays: Adam updates 40 x 1 006
first-layer weights instead of 40 x 6 (an element-wise update; skipping the rows whose
gradient is zero would change the moments), and the first layer's four ops (segment sums,
the two small products, the gradient's copy to the rows), each reading or writing the
160 KB layer. Splitting Adam into a call per layer group (so that each group is updated while
its gradient is in cache), smaller chunks for ``prepare`` and other orders of the parameter
blocks gave the same weights but no faster step.

TorchScript and the fused Adam kernel are private or deprecated API of torch; they live in
``torch_compat``. Engines: ``"torchscript"`` (scripted loop, fused kernel), ``"eager"`` (the same
Python function unscripted, fused kernel) and ``"public"`` (eager, with
``torch.optim.Adam``; used when ``torch_compat.PRIVATE`` is false).
"""

from __future__ import annotations

import itertools
from collections.abc import Callable
from typing import Any, List  # noqa: UP035 - TorchScript needs typing.List

import numpy as np
import torch

from . import torch_compat
from .torch_compat import fused_adam_

__all__ = ["FlatMlp", "ThermometerCode", "ENGINES", "train_chunk", "thermometer_chunk",
           "scripted_chunk", "table_logits"]

ENGINES = ("auto", "torchscript", "eager", "public")


def upper_forward_backward(neg_y: torch.Tensor, z_out: torch.Tensor, inv_b: float,
                           A: List[torch.Tensor], AwT: List[torch.Tensor],  # noqa: UP006
                           gA: List[torch.Tensor], HT: List[torch.Tensor],  # noqa: UP006
                           HTs: List[torch.Tensor], HTT: List[torch.Tensor],  # noqa: UP006
                           dT: List[torch.Tensor],  # noqa: UP006
                           delta: torch.Tensor) -> torch.Tensor:
    """Everything above the first layer, whose ReLU output the caller put into ``HTs[0]``:
    forward, loss gradient and backward down to the first layer's pre-activation, whose
    gradient ``(out_0, b)`` is returned; the upper layers' gradients go into ``gA[1:]``."""
    last = len(A) - 1
    for j in range(1, last):
        torch.mm(A[j], HT[j - 1], out=HTs[j]).relu_()
    z = torch.mm(HTT[last - 1], A[last].t(), out=z_out)
    torch.add(neg_y, torch.softmax(z, 1), alpha=inv_b, out=delta)
    d_top = delta.t()
    torch.mm(d_top, HTT[last - 1], out=gA[last])
    d: torch.Tensor = torch.ops.aten.threshold_backward(
        torch.mm(AwT[last], d_top, out=dT[last - 1]), HTs[last - 1], 0.0)
    for j in range(last - 1, 0, -1):
        torch.mm(d, HTT[j - 1], out=gA[j])
        d = torch.ops.aten.threshold_backward(torch.mm(AwT[j], d, out=dT[j - 1]),
                                              HTs[j - 1], 0.0)
    return d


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
    torch.mm(A[0], x_t, out=HTs[0]).relu_()
    d = upper_forward_backward(neg_y, z_out, inv_b, A, AwT, gA, HT, HTs, HTT, dT, delta)
    torch.mm(d, x_t.t(), out=gA[0])
    return 0


def thermometer_forward_backward(seg: torch.Tensor, starts: torch.Tensor, code: torch.Tensor,
                                 w0t: torch.Tensor, g0t: torch.Tensor, rows: torch.Tensor,
                                 gs: torch.Tensor,
                                 neg_y: torch.Tensor, z_out: torch.Tensor, inv_b: float,
                                 A: List[torch.Tensor], AwT: List[torch.Tensor],  # noqa: UP006
                                 gA: List[torch.Tensor], HT: List[torch.Tensor],  # noqa: UP006
                                 HTs: List[torch.Tensor],  # noqa: UP006
                                 HTT: List[torch.Tensor],  # noqa: UP006
                                 dT: List[torch.Tensor],  # noqa: UP006
                                 delta: torch.Tensor) -> int:
    """``forward_backward`` with the thermometer-coded first layer on segments (module doc).

    ``seg`` ``(in + 1,)``: the segment of each input row and ``starts`` ``(slots,)`` the first
    row of each segment (``ThermometerCode``); ``code`` ``(slots, b)``: the batch's segment
    code; ``w0t``/``g0t`` ``(in + 1, out_0)``: the first layer's weights and gradient,
    transposed; ``rows``: ``arange(in + 1)``; ``gs`` ``(slots, out_0)``: scratch. The segment
    sums are an ``embedding_bag`` over consecutive rows (measured faster than ``index_add_``).
    """
    s = torch.nn.functional.embedding_bag(rows, w0t, starts, mode="sum")
    torch.mm(s.t(), code, out=HTs[0]).relu_()
    d = upper_forward_backward(neg_y, z_out, inv_b, A, AwT, gA, HT, HTs, HTT, dT, delta)
    torch.mm(code, d.t(), out=gs)
    torch.index_select(gs, 0, seg, out=g0t)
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
    Adam lists over the flat parameter tensor (``torch_compat.fused_adam_``).
    """
    inv_b = 1.0 / batch
    for k in range(count):
        s = start + k * batch
        forward_backward(XT.narrow(1, s, batch), negY.narrow(0, s, batch),
                         logits.narrow(0, s, batch), inv_b, A, AwT, gA, bufs[0], bufs[1],
                         bufs[2], bufs[3], bufs[4][0])
        fused_adam_(params, grads, exp_avgs, exp_avg_sqs, steps,
                    lr0 / (1.0 + decay * (it0 + k)), beta1, beta2, eps)
    return count


def thermometer_chunk(seg: torch.Tensor, starts: torch.Tensor, code: torch.Tensor,
                      negY: torch.Tensor, logits: torch.Tensor, start: int, count: int,
                      batch: int,
                      A: List[torch.Tensor], AwT: List[torch.Tensor],  # noqa: UP006
                      gA: List[torch.Tensor], first: List[torch.Tensor],  # noqa: UP006
                      bufs: List[List[torch.Tensor]],  # noqa: UP006
                      params: List[torch.Tensor], grads: List[torch.Tensor],  # noqa: UP006
                      exp_avgs: List[torch.Tensor],  # noqa: UP006
                      exp_avg_sqs: List[torch.Tensor],  # noqa: UP006
                      steps: List[torch.Tensor], lr0: float, decay: float,  # noqa: UP006
                      it0: int, beta1: float, beta2: float, eps: float) -> int:
    """``train_chunk`` for the thermometer-coded first layer: step ``k`` trains on the batch of
    ``seg[k]`` ``(in + 1,)``, ``starts[k]`` ``(slots,)`` and ``code[k]`` ``(slots, batch)``
    (``ThermometerCode.prepare``), with the labels and logits of rows ``start + k * batch ...``.
    ``first`` is ``[w0t, g0t, rows, gs]`` (``thermometer_forward_backward``)."""
    inv_b = 1.0 / batch
    for k in range(count):
        s = start + k * batch
        thermometer_forward_backward(seg[k], starts[k], code[k], first[0], first[1], first[2],
                                     first[3],
                                     negY.narrow(0, s, batch), logits.narrow(0, s, batch),
                                     inv_b, A, AwT, gA, bufs[0], bufs[1], bufs[2], bufs[3],
                                     bufs[4][0])
        fused_adam_(params, grads, exp_avgs, exp_avg_sqs, steps,
                    lr0 / (1.0 + decay * (it0 + k)), beta1, beta2, eps)
    return count


def scripted_chunk() -> tuple[Callable[..., int], str]:
    """``(function, engine)``: the TorchScript ``train_chunk``, or the eager one if scripting
    is unavailable (``engine`` says which: ``"torchscript"`` or ``"eager"``)."""
    fn = torch_compat.script(train_chunk, keep=("_fused_adam_",))
    return (fn, "torchscript") if fn is not None else (train_chunk, "eager")


class ThermometerCode:
    """Per-batch segments of the thermometer-coded first layer (``_fastmlp``'s module doc).

    For ``ue_count`` UEs whose queues hold ``queue_limit`` packets, input rows are ordered as
    ``features.feature_spec("full", ...)`` orders them, then the bias: row ``i * limit + j - 1``
    is ``queue_length[i]>=j``, rows ``N * limit + p`` the active UE one-hot, the last one the
    bias. A batch of ``b`` states has ``slots(b) = N * (b + 1) + N + 1`` segments: UE ``i``'s
    ``b + 1`` (segment ``k`` holds the rows ``j`` where exactly ``k`` of the batch's queue
    lengths are below ``j``; segment ``b``, above every queue length, is always zero), then one
    per active UE and one for the bias.
    """

    def __init__(self, ue_count: int, queue_limit: int) -> None:
        self.ue_count = int(ue_count)
        self.queue_limit = int(queue_limit)
        self.rows = self.ue_count * self.queue_limit + self.ue_count + 1
        self._buffers: dict[tuple[int, int], list[Any]] = {}

    def slots(self, batch: int) -> int:
        return self.ue_count * (batch + 1) + self.ue_count + 1

    def _buffer(self, count: int, batch: int) -> list[Any]:
        key = (count, batch)
        if key not in self._buffers:
            n, limit = self.ue_count, self.queue_limit
            base = n * (batch + 1)
            seg = torch.empty(count, self.rows, dtype=torch.int64)
            seg[:, n * limit:] = base + torch.arange(n + 1)    # active UE rows, the bias row
            starts = torch.empty(count, self.slots(batch), dtype=torch.int64)
            starts[:, base:] = n * limit + torch.arange(n + 1)
            ue_starts = starts.numpy()[:, :base].reshape(count, n, batch + 1)
            ue_starts[:, :, 0] = np.arange(n) * limit
            code = torch.zeros(count, self.slots(batch), batch)
            code[:, base + n] = 1.0                            # the bias's row of ones
            queue_f = torch.empty(count, n, batch)             # the batch's queue lengths
            ranked_f = torch.empty(count, n, batch)            # sorted per UE
            self._buffers[key] = [
                seg, starts, code, seg[:, :n * limit].view(count, n, limit), ue_starts[:, :, 1:],
                code[:, :base].view(count, n, batch + 1, batch)[:, :, :batch],
                code[:, base:base + n],
                torch.arange(count * n).view(count, n, 1) * (limit + 1),
                torch.arange(n).view(1, n, 1) * (batch + 1),
                queue_f, ranked_f, torch.arange(n, dtype=torch.float32).view(1, n, 1)]
        return self._buffers[key]

    def prepare(self, queue_lengths: np.ndarray, active_ue: np.ndarray, batch: int
                ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``(seg, starts, code)`` of consecutive batches of ``batch`` states: ``seg``
        ``(count, rows)`` int64 (each row's segment), ``starts`` ``(count, slots(batch))`` int64
        (each segment's first row; an empty segment starts where the next one does), ``code``
        ``(count, slots(batch), batch)`` float32, where ``count = len(queue_lengths) // batch``
        (``len`` must be a multiple of ``batch``). The tensors are reused by the next call with
        the same ``count`` and ``batch``."""
        q = np.asarray(queue_lengths)
        m, n, limit, b = len(q), self.ue_count, self.queue_limit, int(batch)
        count = m // b
        if q.ndim != 2 or q.shape[1] != n or count * b != m or count == 0:
            raise ValueError(f"queue lengths of shape {q.shape}: expected (k * {b}, {n})")
        (seg, starts, code, ue_seg, ue_starts, ue_code, active_code, bins0, seg0, queue_f,
         ranked_f, ue_ids) = self._buffer(count, b)
        qb = np.ascontiguousarray(np.clip(q, 0, limit).astype(np.int16, copy=False)
                                  .reshape(count, b, n).transpose(0, 2, 1))   # (count, N, b)
        ranked = np.sort(qb, axis=2)
        # segment k < b of UE i: is q_i of the sample at least the k-th shortest queue
        # (compared as float32 in torch, cheaper than numpy's cast of bool to float32)
        np.copyto(queue_f.numpy(), qb, casting="unsafe")
        np.copyto(ranked_f.numpy(), ranked, casting="unsafe")
        torch.ge(queue_f[:, :, None, :], ranked_f[:, :, :, None], out=ue_code)
        # segment k >= 1 of UE i starts at row j = (k-1)-th shortest queue + 1
        np.add(ranked, (np.arange(n) * limit).reshape(1, n, 1), out=ue_starts)
        torch.eq(torch.from_numpy(np.asarray(active_ue).reshape(count, 1, b)), ue_ids,
                 out=active_code)
        # segment of row (i, j): i * (b + 1) + how many of the batch's q_i are below j
        below = torch.bincount((torch.from_numpy(qb) + bins0).view(-1),
                               minlength=count * n * (limit + 1)).view(count, n, limit + 1)
        torch.add(torch.cumsum(below, 2)[:, :, :limit], seg0, out=ue_seg)
        return seg, starts, code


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

    ``sizes`` are the layer widths, input first (at least one hidden layer). ``thermometer =
    (ue_count, queue_limit)`` trains the first layer on the ``full`` features' thermometer code
    without building it (``run_states``; ``sizes[0]`` must be that code's width). ``engine``:
    one of ``ENGINES`` (``"auto"``: TorchScript if ``torch_compat`` allows it, else the best
    that does). Run it with one intra-op thread (``torch.set_num_threads(1)``).
    """

    def __init__(self, sizes: tuple[int, ...], *, beta1: float = 0.9, beta2: float = 0.999,
                 eps: float = 1e-7, thermometer: tuple[int, int] | None = None,
                 engine: str = "auto") -> None:
        if len(sizes) < 3:
            raise ValueError("FlatMlp needs at least one hidden layer")
        if engine not in ENGINES:
            raise ValueError(f"engine {engine!r}: choose one of {', '.join(ENGINES)}")
        self.sizes = sizes
        self.code: ThermometerCode | None = None
        if thermometer is not None:
            self.code = ThermometerCode(*thermometer)
            if self.code.rows != sizes[0] + 1:
                raise ValueError(f"a thermometer code of {thermometer[0]} UEs x "
                                 f"{thermometer[1]} packets has {self.code.rows - 1} inputs, "
                                 f"not {sizes[0]}")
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
        self._first: dict[int, list[torch.Tensor]] = {}
        self._adam = [[self.flat], [self.grad], [self.exp_avg], [self.exp_avg_sq], [self.step]]
        self._public: torch_compat.PublicAdam | None = None
        fn = train_chunk if self.code is None else thermometer_chunk
        scripted = (torch_compat.script(fn, keep=("_fused_adam_",))
                    if engine in ("auto", "torchscript") else None)
        if engine == "torchscript" and scripted is None:
            why = torch_compat.REASON or "scripting failed"
            raise RuntimeError(f"TorchScript is unavailable here ({why}); use engine='auto'")
        if scripted is not None:
            self.engine = "torchscript"
        elif engine == "eager" or (engine == "auto" and torch_compat.PRIVATE):
            self.engine = "eager"
        else:
            self.engine = "public"
            self._public = torch_compat.PublicAdam(self.flat, self.grad, beta1=beta1,
                                                   beta2=beta2, eps=eps)
        self.chunk: Callable[..., int] = scripted if scripted is not None else fn

    def _views(self, t: torch.Tensor) -> list[torch.Tensor]:
        views = []
        for j, (o, (a, b)) in enumerate(zip(self.offsets, itertools.pairwise(self.sizes),
                                             strict=True)):
            block = t[o:o + b * (a + 1)]
            # the thermometer layer is stored (in + 1, out): its segments are rows
            views.append(block.view(a + 1, b).t() if j == 0 and self.code is not None
                         else block.view(b, a + 1))
        return views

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

    def _scratch(self, batch: int) -> _Buffers:
        buf = self._buffers.get(batch)
        if buf is None:
            buf = self._buffers[batch] = _Buffers(self.sizes, batch)
        return buf

    def run(self, XT: torch.Tensor, negY: torch.Tensor, logits: torch.Tensor,
            start: int, count: int, batch: int, *, lr0: float, decay: float,
            iteration: int) -> int:
        """``count`` steps of batch ``batch`` from column ``start`` (see ``train_chunk``)."""
        if self.code is not None:
            raise RuntimeError("this FlatMlp trains a thermometer-coded layer: use run_states")
        buf = self._scratch(batch)
        with torch.no_grad():
            if self._public is None:
                return self.chunk(XT, negY, logits, start, count, batch, self.A, self.AwT,
                                  self.gA, buf.lists, *self._adam, float(lr0), float(decay),
                                  int(iteration), self.beta1, self.beta2, self.eps)
            h, inv_b = buf.lists, 1.0 / batch
            for k in range(count):
                s = start + k * batch
                forward_backward(XT.narrow(1, s, batch), negY.narrow(0, s, batch),
                                 logits.narrow(0, s, batch), inv_b, self.A, self.AwT, self.gA,
                                 h[0], h[1], h[2], h[3], h[4][0])
                self._public.step(lr0 / (1.0 + decay * (iteration + k)))
            return count

    def run_states(self, queue_lengths: np.ndarray, active_ue: np.ndarray,
                   negY: torch.Tensor, logits: torch.Tensor, batch: int, *, lr0: float,
                   decay: float, iteration: int) -> int:
        """Steps on consecutive batches of ``batch`` states (``queue_lengths`` ``(count *
        batch, N)``, ``active_ue`` ``(count * batch,)``, -1 for none) with the thermometer-
        coded first layer; ``negY`` and ``logits`` are those states' rows (``train_chunk``).
        Returns ``count``."""
        if self.code is None:
            raise RuntimeError("run_states needs FlatMlp(..., thermometer=(ue_count, limit))")
        seg, starts, code = self.code.prepare(queue_lengths, active_ue, batch)
        count = int(seg.shape[0])
        buf = self._scratch(batch)
        first = self._first.get(batch)
        if first is None:
            slots = self.code.slots(batch)
            first = self._first[batch] = [self.A[0].t(), self.gA[0].t(),
                                          torch.arange(self.code.rows),
                                          torch.empty(slots, self.sizes[1])]
        with torch.no_grad():
            if self._public is None:
                return self.chunk(seg, starts, code, negY, logits, 0, count, batch, self.A,
                                  self.AwT, self.gA, first, buf.lists, *self._adam, float(lr0),
                                  float(decay), int(iteration), self.beta1, self.beta2,
                                  self.eps)
            h, inv_b = buf.lists, 1.0 / batch
            w0t, g0t, rows, gs = first
            for k in range(count):
                s = k * batch
                thermometer_forward_backward(seg[k], starts[k], code[k], w0t, g0t, rows, gs,
                                             negY.narrow(0, s, batch),
                                             logits.narrow(0, s, batch), inv_b, self.A,
                                             self.AwT, self.gA, h[0], h[1], h[2], h[3],
                                             h[4][0])
                self._public.step(lr0 / (1.0 + decay * (iteration + k)))
            return count

    @torch.no_grad()
    def logits(self, x: torch.Tensor, rows: int = 16_384) -> torch.Tensor:
        """Logits of ``x`` ``(n, in)`` with the current weights, in blocks of ``rows``."""
        out = torch.empty(x.shape[0], self.sizes[-1])
        a = self.A[0]
        for s in range(0, x.shape[0], rows):
            out[s:s + rows] = _upper_logits(
                self.A, torch.addmm(a[:, -1], x[s:s + rows], a[:, :-1].t()).relu_())
        return out

    def state_logits(self, queue_lengths: np.ndarray, active_ue: np.ndarray,
                     rows: int = 16_384) -> torch.Tensor:
        """Logits of the states with the thermometer-coded first layer as table lookups
        (``table_logits``), in blocks of ``rows``."""
        if self.code is None:
            raise RuntimeError("state_logits needs FlatMlp(..., thermometer=(ue_count, limit))")
        return table_logits(self.A, self.code.ue_count, self.code.queue_limit, queue_lengths,
                            active_ue, rows)


def _upper_logits(A: list[torch.Tensor], h: torch.Tensor) -> torch.Tensor:
    last = len(A) - 1
    for j in range(1, last + 1):
        a = A[j]
        h = torch.addmm(a[:, -1], h, a[:, :-1].t())
        if j < last:
            h.relu_()
    return h


@torch.no_grad()
def table_logits(A: list[torch.Tensor], ue_count: int, queue_limit: int,
                 queue_lengths: np.ndarray, active_ue: np.ndarray,
                 rows: int = 16_384) -> torch.Tensor:
    """Logits of the states (``queue_lengths`` ``(n, ue_count)``, ``active_ue`` ``(n,)``, -1
    for none) of the network whose layers are ``A`` (``A[j]`` ``(out, in + 1)``, the bias
    last, as ``FlatMlp.A``) on the ``full`` features' thermometer code, without building the
    code: the first layer is a sum of table rows (the cumulative sums of each UE's columns,
    summed in float64 and rounded once, as ``BcPolicy`` does), in blocks of ``rows`` states.

    It differs from the dense layer on the built code only in float rounding (the dense
    product sums up to ``queue_limit`` float32 terms per UE).
    """
    n, limit = int(ue_count), int(queue_limit)
    w = A[0].t().double()   # (in + 1, out)
    if w.shape[0] != n * limit + n + 1:
        raise ValueError(f"a first layer of {w.shape[0] - 1} inputs is not the thermometer "
                         f"code of {n} UEs x {limit} packets")
    table = torch.zeros(n, limit + 1, w.shape[1], dtype=torch.float64)
    torch.cumsum(w[:n * limit].reshape(n, limit, -1), 1, out=table[:, 1:])
    active = torch.cat([w[n * limit:n * limit + n], torch.zeros(1, w.shape[1],
                                                                dtype=torch.float64)])
    active += w[-1]
    table32, active32 = table.reshape(n * (limit + 1), -1).float(), active.float()
    offsets = torch.arange(n) * (limit + 1)
    q_all = torch.from_numpy(np.clip(np.asarray(queue_lengths), 0, limit).astype(np.int64))
    p_all = torch.from_numpy(np.asarray(active_ue).astype(np.int64))
    out = torch.empty(len(q_all), A[-1].shape[0])
    for s in range(0, len(q_all), rows):
        q, p = q_all[s:s + rows], p_all[s:s + rows]
        h = active32[torch.where(p >= 0, p, n)]
        for i in range(n):
            h += table32[offsets[i] + q[:, i]]
        out[s:s + rows] = _upper_logits(A, h.relu_())
    return out
