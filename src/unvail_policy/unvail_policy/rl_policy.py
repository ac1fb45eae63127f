"""The PPO baseline as a policy: its features, its checkpoint, and ``RlPolicy``.

Features (``RlFeatures``, 4 N inputs): per UE ``i`` its queue fill ``q_i / queue_limit``,
whether its queue holds a packet, its circular sector distance from the UAV before the move
``d_i / d_max``, and the active UE one-hot (all zero at a run's first event). Unlike the
learners' ``full`` set, which codes what the expert's rule reads, these also say where the UEs
are: a scheduler that weighs the distance penalty of the service time can use them.

Checkpoint: a folder with ``weights.npz`` (the actor's layers ``w0, b0, w1, b1, ...``, weights
``(in, out)``; numpy's format, read with ``allow_pickle=False``) and ``config.json`` (format
``unvail-rl-checkpoint``, its version, the features, the scenario layout it fits, the training
provenance and the SHA-256 of ``weights.npz``, so other or damaged weights are caught). Each
file is written atomically, ``config.json`` last. Reading one needs numpy only, not torch nor
stable-baselines3: the UAV node runs it as ``policy: rl`` with ``model_path``.
"""

from __future__ import annotations

import hashlib
import io
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from unvail_model.config import ScenarioConfig
from unvail_model.orbit import movement_rule
from unvail_model.output import write_atomic
from unvail_model.policy import Observation

from .errors import CheckpointError, PolicyError

__all__ = ["RL_FORMAT", "RL_VERSION", "RlFeatures", "RlPolicy", "save_rl_checkpoint"]

RL_FORMAT = "unvail-rl-checkpoint"
RL_VERSION = 1
WEIGHTS_FILE = "weights.npz"
CONFIG_FILE = "config.json"


class RlFeatures:
    """The 4 N float32 inputs of one observation (module docstring)."""

    __slots__ = ("ue_count", "queue_limit", "sector_count", "dim", "_half", "_buf")

    def __init__(self, ue_count: int, queue_limit: int, sector_count: int) -> None:
        self.ue_count, self.queue_limit, self.sector_count = ue_count, queue_limit, sector_count
        self.dim = 4 * ue_count
        self._half = sector_count // 2
        self._buf = np.zeros(self.dim, np.float32)

    @property
    def layout(self) -> list[str]:
        ids = range(self.ue_count)
        return ([f"queue_fill[{i}]" for i in ids] + [f"has_packet[{i}]" for i in ids]
                + [f"distance[{i}]/d_max" for i in ids] + [f"active_ue[{i}]" for i in ids])

    def observation(self, obs: Observation) -> np.ndarray:
        """The features of ``obs`` in an internal buffer (the next call overwrites it)."""
        n, limit, count, half = self.ue_count, self.queue_limit, self.sector_count, self._half
        q, sectors, uav = obs.queue_lengths, obs.ue_sectors, obs.uav_sector_before
        if len(q) != n:
            raise PolicyError(f"observation has {len(q)} queue lengths; the features were made "
                              f"for {n} UEs")
        row: list[float] = [x / limit for x in q]
        row += [1.0 if x > 0 else 0.0 for x in q]
        for s in sectors:
            d = abs(uav - s)
            row.append((count - d if d > half else d) / half)
        active = [0.0] * n
        if obs.active_ue >= 0:
            active[obs.active_ue] = 1.0
        self._buf[:] = row + active
        return self._buf


class RlPolicy:
    """The trained PPO actor, greedy: the UE of the largest logit; the move by the paper's
    rule (implements ``unvail_model.policy.Policy``)."""

    name = "rl"

    def __init__(self, layers: Sequence[tuple[np.ndarray, np.ndarray]], *, ue_count: int,
                 queue_limit: int, sector_count: int, provenance: dict[str, Any] | None = None,
                 source: str = "the model") -> None:
        self.layers = [(np.ascontiguousarray(w, np.float32), np.ascontiguousarray(b, np.float32))
                       for w, b in layers]
        self.features = RlFeatures(ue_count, queue_limit, sector_count)
        self.provenance = dict(provenance or {})
        self.source = source
        widths = [self.features.dim] + [w.shape[1] for w, _ in self.layers]
        for (w, b), width in zip(self.layers, widths, strict=False):
            if w.ndim != 2 or w.shape[0] != width or b.shape != (w.shape[1],):
                raise CheckpointError(f"{source}: layer shapes {w.shape} / {b.shape} do not "
                                      f"chain from {width} inputs")
        if widths[-1] != ue_count:
            raise CheckpointError(f"{source}: {widths[-1]} outputs for {ue_count} UEs")

    def reset(self, scenario: ScenarioConfig, ue_sectors: tuple[int, ...]) -> None:
        f = self.features
        for what, mine in (("ue_count", f.ue_count), ("queue_limit", f.queue_limit),
                           ("sector_count", f.sector_count)):
            if getattr(scenario, what) != mine:
                raise CheckpointError(f"{self.source} was trained for {what} {mine}; the "
                                      f"scenario has {getattr(scenario, what)}")

    def logits(self, obs: Observation) -> np.ndarray:
        h = self.features.observation(obs)
        last = len(self.layers) - 1
        for i, (w, b) in enumerate(self.layers):
            h = h @ w + b
            if i < last:
                h = np.maximum(h, np.float32(0.0))
        return h

    def decide(self, obs: Observation) -> tuple[int, int]:
        k = int(self.logits(obs).argmax())
        return k, movement_rule(obs.uav_sector_before, obs.ue_sectors[k],
                                self.features.sector_count)

    @classmethod
    def from_checkpoint(cls, path: str | Path) -> RlPolicy:
        d = Path(path)
        config_path = d / CONFIG_FILE
        try:
            config = json.loads(config_path.read_text())
        except FileNotFoundError:
            raise CheckpointError(f"{d} holds no RL checkpoint ({CONFIG_FILE} missing); "
                                  "write one with 'unvail train-rl --out DIR'") from None
        except (OSError, ValueError) as err:
            raise CheckpointError(f"{config_path} is not readable JSON ({err})") from err
        if config.get("format") != RL_FORMAT:
            what = config.get("format", "no format")
            raise CheckpointError(f"{d} is not a checkpoint of 'unvail train-rl' ({what}); a "
                                  "behavioural-cloning checkpoint runs as policy 'bc'")
        if config.get("format_version") != RL_VERSION:
            raise CheckpointError(f"{d}: RL checkpoint version {config.get('format_version')}; "
                                  f"this version reads {RL_VERSION}: train it again")
        try:
            data = (d / WEIGHTS_FILE).read_bytes()
        except OSError as err:
            raise CheckpointError(f"{d}: cannot read {WEIGHTS_FILE} ({err})") from err
        if hashlib.sha256(data).hexdigest() != config.get("weights_sha256"):
            raise CheckpointError(f"{d}: {WEIGHTS_FILE} does not match the SHA-256 in "
                                  f"{CONFIG_FILE} (damaged, or from another training)")
        with np.load(io.BytesIO(data), allow_pickle=False) as z:
            count = len(z.files) // 2
            layers = [(z[f"w{i}"], z[f"b{i}"]) for i in range(count)]
        try:
            return cls(layers, ue_count=int(config["ue_count"]),
                       queue_limit=int(config["queue_limit"]),
                       sector_count=int(config["sector_count"]),
                       provenance=config.get("provenance"), source=f"checkpoint {d}")
        except (KeyError, TypeError, ValueError) as err:
            raise CheckpointError(f"{config_path} is incomplete ({err})") from err


def save_rl_checkpoint(out: str | Path, policy: RlPolicy) -> Path:
    """Write ``weights.npz`` then ``config.json`` into ``out``; returns it."""
    d = Path(out)
    buf = io.BytesIO()
    arrays = {}
    for i, (w, b) in enumerate(policy.layers):
        arrays[f"w{i}"], arrays[f"b{i}"] = w, b
    np.savez(buf, **arrays)  # type: ignore[arg-type]
    data = buf.getvalue()
    f = policy.features
    config = {"format": RL_FORMAT, "format_version": RL_VERSION,
              "features": {"name": "rl", "dim": f.dim, "layout": f.layout},
              "hidden": [w.shape[1] for w, _ in policy.layers[:-1]],
              "ue_count": f.ue_count, "queue_limit": f.queue_limit,
              "sector_count": f.sector_count, "provenance": policy.provenance,
              "weights_file": WEIGHTS_FILE,
              "weights_sha256": hashlib.sha256(data).hexdigest()}
    write_atomic(d / WEIGHTS_FILE, data)
    write_atomic(d / CONFIG_FILE, json.dumps(config, indent=2, sort_keys=True) + "\n")
    return d
