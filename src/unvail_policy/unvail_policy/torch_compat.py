"""The one door to torch's private and deprecated API (the training loop's two hooks).

- ``torch._fused_adam_``: the kernel behind ``torch.optim.Adam(fused=True)``, called directly so
  that one update of the flat parameter tensor is one op inside a TorchScript loop.
- ``torch.jit.script`` (TorchScript, deprecated in torch 2.x): runs the training loop without
  Python's per-op cost.

Checked at import: ``_fused_adam_`` must exist and give ``torch.optim.Adam(fused=True)``'s update
on a small probe. ``PRIVATE`` says whether the private path may be used and ``REASON`` why not.
Scripting is checked when a loop is first scripted (``script``: it must compile and keep the
ops named in ``keep`` in its graph, a guard against TorchScript dropping them as dead code);
failing that, ``script`` returns ``None``. Setting ``UNVAIL_TORCH_PRIVATE=0`` in the environment
before the import forces the public path, as the tests do.

The public path (``PublicAdam``) is the same loop in eager Python with ``torch.optim.Adam``:
``fused=True`` where torch supports it on the device (the same kernel, so the same numbers),
torch's default implementation elsewhere (the same update up to float rounding).
"""

from __future__ import annotations

import os
import warnings
from collections.abc import Callable
from typing import Any, List  # noqa: UP035 - TorchScript needs typing.List

import torch

__all__ = ["PRIVATE", "REASON", "ENV", "fused_adam_", "script", "PublicAdam", "capabilities"]

ENV = "UNVAIL_TORCH_PRIVATE"
"""Environment variable: ``0`` forces the public path (read once, at import)."""


def fused_adam_(params: List[torch.Tensor], grads: List[torch.Tensor],  # noqa: UP006
                exp_avgs: List[torch.Tensor], exp_avg_sqs: List[torch.Tensor],  # noqa: UP006
                steps: List[torch.Tensor], lr: float, beta1: float, beta2: float,  # noqa: UP006
                eps: float) -> int:
    """One Adam update with torch's fused kernel (private ``torch._fused_adam_``); scriptable.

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


class PublicAdam:
    """Adam over one flat parameter tensor with the public ``torch.optim.Adam``.

    ``grad`` is the tensor the loop writes the gradient into; it becomes ``flat.grad``, so a
    step costs no copy. ``step(lr)`` sets the learning rate, then updates ``flat``.
    """

    def __init__(self, flat: torch.Tensor, grad: torch.Tensor, *, beta1: float, beta2: float,
                 eps: float) -> None:
        flat.grad = grad
        kwargs: dict[str, Any] = {"lr": 1e-3, "betas": (beta1, beta2), "eps": eps}
        try:
            self.optimizer = torch.optim.Adam([flat], fused=True, **kwargs)
            self.fused = True
        except (RuntimeError, TypeError, ValueError):
            self.optimizer = torch.optim.Adam([flat], **kwargs)
            self.fused = False
        self._group = self.optimizer.param_groups[0]

    def step(self, lr: float) -> None:
        self._group["lr"] = lr
        self.optimizer.step()


def _reference_adam(p: torch.Tensor, g: torch.Tensor, lrs: tuple[float, ...], beta1: float,
                    beta2: float, eps: float) -> torch.Tensor:
    """Adam's update as torch documents it (``torch.optim.Adam``, no weight decay), in float64;
    building a ``torch.optim.Adam`` here would import ``torch._dynamo``, which is slow."""
    p, g = p.double(), g.double()
    m, v = torch.zeros_like(p), torch.zeros_like(p)
    for t, lr in enumerate(lrs, start=1):
        m = beta1 * m + (1 - beta1) * g
        v = beta2 * v + (1 - beta2) * g * g
        p = p - lr * (m / (1 - beta1 ** t)) / ((v / (1 - beta2 ** t)).sqrt() + eps)
    return p.float()


def _probe_fused_adam() -> str:
    """``""`` if ``torch._fused_adam_`` gives Adam's update on a probe, else why not."""
    if not hasattr(torch, "_fused_adam_"):
        return f"torch {torch.__version__} has no torch._fused_adam_"
    gen = torch.Generator().manual_seed(0)
    p0, g = torch.randn(8, generator=gen), torch.randn(8, generator=gen)
    mine = [p0.clone()], [g.clone()], [torch.zeros(8)], [torch.zeros(8)], [torch.zeros(())]
    lrs = (1e-2, 5e-3)
    try:
        for lr in lrs:
            fused_adam_(*mine, lr, 0.9, 0.999, 1e-7)
    except Exception as err:   # any failure of the private op means: do not use it
        return f"torch._fused_adam_ failed on a probe: {err}"
    if not torch.allclose(mine[0][0], _reference_adam(p0, g, lrs, 0.9, 0.999, 1e-7),
                          rtol=1e-5, atol=1e-6):
        return "torch._fused_adam_ disagrees with Adam's update on a probe"
    return ""


def _check() -> tuple[bool, str]:
    if os.environ.get(ENV, "1").strip().lower() in ("0", "false", "no", "off"):
        return False, f"{ENV}=0 in the environment"
    why = _probe_fused_adam()
    if not why and not hasattr(torch, "jit"):
        why = "torch.jit is missing"
    return not why, why


PRIVATE, REASON = _check()

_SCRIPTED: dict[Callable[..., Any], Callable[..., Any] | None] = {}


def script(fn: Callable[..., Any], *, keep: tuple[str, ...] = ()) -> Callable[..., Any] | None:
    """``fn`` compiled by TorchScript (cached), or ``None`` if the private path is off, scripting
    fails, or the compiled graph lost one of the ops named in ``keep``."""
    if not PRIVATE:
        return None
    if fn not in _SCRIPTED:
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", DeprecationWarning)
                compiled = torch.jit.script(fn)
            graph = str(compiled.inlined_graph)
            _SCRIPTED[fn] = compiled if all(op in graph for op in keep) else None
        except Exception:   # TorchScript refuses many things; then the eager loop runs
            _SCRIPTED[fn] = None
    return _SCRIPTED[fn]


def capabilities() -> dict[str, Any]:
    """What this torch offers (for provenance and reports)."""
    return {"torch": torch.__version__, "private": PRIVATE, "reason": REASON}
