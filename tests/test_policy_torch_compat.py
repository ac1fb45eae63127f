"""torch's private hooks (``torch_compat``): forcing the public fallback gives the same training.

The fallback is forced the way a torch without the hooks would see it: a fresh interpreter with
``UNVAIL_TORCH_PRIVATE=0``, so the import-time check turns the private path off.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest
import torch

from unvail_policy import torch_compat
from unvail_policy._fastmlp import FlatMlp

_TRAIN = """
import json, sys
from unvail_model import PAPER
from unvail_model.samples import expert_samples
from unvail_policy import torch_compat
from unvail_policy.train import TrainConfig, train

data = expert_samples(PAPER, [0], 2).select(slice(0, 1000))
out = {"private": torch_compat.PRIVATE, "reason": torch_compat.REASON}
for features in ("paper", "full"):
    r = train(data, config=TrainConfig(features=features, epochs=2, seed=1), progress=False)
    out[features] = {"engine": r.engine, "loss": [h["loss"] for h in r.history],
                     "val_loss": [h["val_loss"] for h in r.history],
                     "weight": r.model.network.layers[0].weight.sum().item()}
json.dump(out, sys.stdout)
"""


def _train_in_subprocess(private: bool) -> dict:
    env = {**os.environ, torch_compat.ENV: "1" if private else "0"}
    done = subprocess.run([sys.executable, "-c", _TRAIN], env=env, capture_output=True,
                          text=True, timeout=300, check=False)
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout)


def test_public_fallback_trains_the_same() -> None:
    # GIVEN one training with the private hooks and one with them forced off
    private, public = _train_in_subprocess(True), _train_in_subprocess(False)
    # THEN the check at import saw the switch, and each ran its engine
    assert private["private"] and not public["private"]
    assert torch_compat.ENV in public["reason"]
    for features in ("paper", "full"):
        assert private[features]["engine"] == "torchscript"
        assert public[features]["engine"] == "public"
        # AND the loss trajectories and the weights agree to float rounding
        for key in ("loss", "val_loss"):
            assert np.allclose(private[features][key], public[features][key], rtol=1e-4), key
        assert private[features]["weight"] == pytest.approx(public[features]["weight"],
                                                            rel=1e-4, abs=1e-4)


def test_engines_take_the_same_steps() -> None:
    # GIVEN one network in the three engines
    sizes = (7, 6, 9, 4)
    gen = torch.Generator().manual_seed(0)
    engines = {e: FlatMlp(sizes, engine=e) for e in ("torchscript", "eager", "public")}
    init = torch.randn(engines["eager"].flat.shape, generator=gen) * 0.3
    batch, steps = 8, 5
    xt = torch.ones(8, batch * steps)
    xt[:-1] = torch.randn(7, batch * steps, generator=gen)
    y = torch.randint(0, 4, (batch * steps,), generator=gen)
    neg = -torch.nn.functional.one_hot(y, 4).float() / batch
    out = {}
    # WHEN each takes 5 steps
    for name, mlp in engines.items():
        mlp.flat.copy_(init)
        logits = torch.empty(batch * steps, 4)
        mlp.run(xt, neg, logits, 0, steps, batch, lr0=0.01, decay=0.1, iteration=0)
        out[name] = logits, mlp.flat.clone()
    # THEN they agree: the public path is torch.optim.Adam on the same gradients
    for name in ("eager", "public"):
        assert torch.allclose(out[name][0], out["torchscript"][0], atol=1e-6)
        assert torch.allclose(out[name][1], out["torchscript"][1], atol=1e-6)


def test_capabilities_are_reported() -> None:
    caps = torch_compat.capabilities()
    assert caps["torch"] == torch.__version__
    assert caps["private"] is torch_compat.PRIVATE
    assert (caps["reason"] == "") is torch_compat.PRIVATE
