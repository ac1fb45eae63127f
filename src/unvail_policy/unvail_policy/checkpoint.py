"""Checkpoints: a directory with ``weights.pt`` (a state dict) and ``config.json``.

``weights.pt`` is a plain ``state_dict`` of tensors saved by ``torch.save`` and read with
``torch.load(weights_only=True)``, which refuses pickled code (safetensors would do as well but
is not installed, and adding it buys nothing here). ``config.json`` carries what is needed to
rebuild and check the learner: the network sizes, the feature set and its layout, the
normalisation, ``ue_count``, ``queue_limit``, ``sector_count``, the training provenance, the
format version, and the SHA-256 of ``weights.pt``, so a config paired with other or damaged
weights is caught. Each file is written atomically (temp file in the directory, then
``os.replace``); ``config.json`` is written last, so a directory whose ``config.json`` names
matching weights is complete.
"""

from __future__ import annotations

import hashlib
import io
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from unvail_model.config import ScenarioConfig
from unvail_model.output import write_atomic

from .errors import CheckpointError, PolicyError
from .features import FEATURE_SETS, FeatureSpec, Featurizer, feature_spec
from .network import BcNetwork, NetworkConfig

__all__ = ["CHECKPOINT_FORMAT", "CHECKPOINT_VERSION", "WEIGHTS_FILE", "CONFIG_FILE",
           "TrainedModel", "save_checkpoint", "load_checkpoint"]

CHECKPOINT_FORMAT = "unvail-bc-checkpoint"
CHECKPOINT_VERSION = 2
WEIGHTS_FILE = "weights.pt"
CONFIG_FILE = "config.json"


@dataclass(frozen=True, eq=False)
class TrainedModel:
    """A trained learner: the network, its feature set and the scenario layout it fits."""

    network: BcNetwork
    features: FeatureSpec
    queue_limit: int
    sector_count: int
    provenance: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        cfg = self.network.config
        if cfg.input_dim != self.features.dim:
            raise PolicyError(f"network input_dim {cfg.input_dim} != feature set "
                              f"{self.features.name!r} width {self.features.dim}")
        if cfg.output_dim != self.features.ue_count:
            raise PolicyError(f"network output_dim {cfg.output_dim} != ue_count "
                              f"{self.features.ue_count}")

    @property
    def ue_count(self) -> int:
        return self.features.ue_count

    def featurizer(self) -> Featurizer:
        return Featurizer(self.features, queue_limit=self.queue_limit,
                          sector_count=self.sector_count)

    def config_dict(self) -> dict[str, Any]:
        """The content of ``config.json`` (without the weights' hash)."""
        return {"format": CHECKPOINT_FORMAT, "format_version": CHECKPOINT_VERSION,
                "network": self.network.config.to_dict(), "features": self.features.to_dict(),
                "normalisation": self.featurizer().normalisation(),
                "ue_count": self.ue_count, "queue_limit": self.queue_limit,
                "sector_count": self.sector_count, "provenance": self.provenance}

    def mismatches(self, scenario: ScenarioConfig) -> list[str]:
        """What keeps this learner from serving ``scenario`` (empty when it fits)."""
        out = []
        for what in ("ue_count", "queue_limit", "sector_count"):
            mine, theirs = getattr(self, what), getattr(scenario, what)
            if mine != theirs:
                out.append(f"{what}: checkpoint {mine}, scenario {theirs}")
        return out

    def check_fits(self, scenario: ScenarioConfig, *, source: str = "the checkpoint") -> None:
        """Raise ``CheckpointError`` naming ``source`` if the learner does not fit ``scenario``."""
        bad = self.mismatches(scenario)
        if bad:
            raise CheckpointError(
                f"{source} does not fit scenario '{scenario.name}': {'; '.join(bad)}. Train "
                "a model on data of this scenario, or run the scenario it was trained for")


def save_checkpoint(out_dir: str | Path, model: TrainedModel) -> Path:
    """Write ``weights.pt`` and ``config.json`` into ``out_dir`` (created); returns it."""
    d = Path(out_dir)
    state = {k: v.detach().cpu().contiguous().clone() for k, v in
             model.network.state_dict().items()}
    buf = io.BytesIO()
    torch.save(state, buf)
    weights = buf.getvalue()
    config = model.config_dict()
    config["weights_file"] = WEIGHTS_FILE
    config["weights_sha256"] = hashlib.sha256(weights).hexdigest()
    try:
        text = json.dumps(config, indent=2, sort_keys=True)
    except (TypeError, ValueError) as err:
        raise CheckpointError(f"cannot save checkpoint {d}: provenance is not "
                              f"JSON-serialisable ({err})") from err
    write_atomic(d / WEIGHTS_FILE, weights)
    write_atomic(d / CONFIG_FILE, (text + "\n").encode("utf-8"))
    return d


def _read_config(path: Path) -> dict[str, Any]:
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError as err:
        raise CheckpointError(f"checkpoint {path.parent} has no {CONFIG_FILE}; give the "
                              "directory written by 'unvail train' (--out)") from err
    except (OSError, UnicodeDecodeError) as err:
        raise CheckpointError(f"cannot read {path}: {err}") from err
    try:
        cfg = json.loads(text)
    except json.JSONDecodeError as err:
        raise CheckpointError(f"{path} is not valid JSON (corrupt or truncated): {err}; "
                              "retrain or restore the checkpoint") from err
    if not isinstance(cfg, dict) or cfg.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointError(f"{path} is not an unvail checkpoint config (format "
                              f"{cfg.get('format') if isinstance(cfg, dict) else None!r}, "
                              f"expected {CHECKPOINT_FORMAT!r})")
    return cfg


def load_checkpoint(path: str | Path, *, scenario: ScenarioConfig | None = None,
                    features: str | None = None) -> TrainedModel:
    """Load a checkpoint directory (or its ``config.json``).

    Raises ``CheckpointError`` naming the file for a missing or corrupt file, weights that do
    not match ``config.json``, and, when given, a ``scenario`` the learner does not fit (UE
    count, queue limit, sectors) or a ``features`` name other than the checkpoint's.
    """
    p = Path(path)
    d = p.parent if p.name == CONFIG_FILE or p.suffix == ".json" else p
    if not d.is_dir():
        raise CheckpointError(f"checkpoint directory {d} does not exist; give the directory "
                              "written by 'unvail train' (--out)")
    cfg_path = p if p.suffix == ".json" else d / CONFIG_FILE
    cfg = _read_config(cfg_path)
    version = cfg.get("format_version")
    if not isinstance(version, int) or version > CHECKPOINT_VERSION:
        raise CheckpointError(f"{cfg_path} has format version {version!r}; this version "
                              f"reads up to {CHECKPOINT_VERSION}; upgrade unvail")
    try:
        net_cfg = NetworkConfig.from_dict(cfg["network"])
        feat = cfg["features"]
        name, ue_count = str(feat["name"]), int(cfg["ue_count"])
        queue_limit, sector_count = int(cfg["queue_limit"]), int(cfg["sector_count"])
        layout = tuple(feat["layout"])
        weights_name = str(cfg.get("weights_file", WEIGHTS_FILE))
        digest = cfg.get("weights_sha256")
    except (KeyError, TypeError, ValueError, PolicyError) as err:
        raise CheckpointError(f"{cfg_path} is incomplete: {err}") from err
    if name not in FEATURE_SETS:
        raise CheckpointError(f"{cfg_path} uses feature set {name!r}, which this version "
                              f"does not know (known: {', '.join(FEATURE_SETS)})")
    try:
        spec = feature_spec(name, ue_count, queue_limit)
    except PolicyError as err:
        raise CheckpointError(f"{cfg_path} is inconsistent: {err}") from err
    if spec.layout != layout:
        raise CheckpointError(f"{cfg_path}: the checkpoint's {name!r} inputs ({len(layout)} "
                              f"columns) are not this version's ({spec.dim} columns; 'full' is "
                              "a thermometer code of the queue lengths since format 2); "
                              "retrain the model with this version")
    if features is not None and features != name:
        raise CheckpointError(f"{cfg_path} was trained on features {name!r}, not {features!r}")
    w_path = d / weights_name
    try:
        raw = w_path.read_bytes()
    except OSError as err:
        raise CheckpointError(f"checkpoint weights {w_path} are missing or unreadable "
                              f"({err.strerror}); the checkpoint is incomplete") from err
    if digest is not None and hashlib.sha256(raw).hexdigest() != digest:
        raise CheckpointError(f"checkpoint weights {w_path} do not match {cfg_path} (SHA-256 "
                              "differs): the file is corrupt or from another training")
    try:
        state = torch.load(io.BytesIO(raw), map_location="cpu", weights_only=True)
    except Exception as err:
        raise CheckpointError(f"checkpoint weights {w_path} cannot be read as a state dict "
                              f"(corrupt?): {err}") from err
    encoding = Featurizer(spec, queue_limit=queue_limit,
                          sector_count=sector_count).normalisation()
    if cfg.get("normalisation") != encoding:
        raise CheckpointError(f"{cfg_path}: the checkpoint's feature normalisation "
                              f"{cfg.get('normalisation')!r} differs from this version's "
                              f"{encoding!r}; retrain the model")
    network = BcNetwork(net_cfg)
    try:
        network.load_state_dict(state, strict=True)
    except (RuntimeError, TypeError, AttributeError) as err:
        raise CheckpointError(f"checkpoint weights {w_path} do not fit the network in "
                              f"{cfg_path}: {err}") from err
    network.eval()
    try:
        model = TrainedModel(network=network, features=spec, queue_limit=queue_limit,
                             sector_count=sector_count, provenance=cfg.get("provenance", {}))
    except PolicyError as err:
        raise CheckpointError(f"{cfg_path} is inconsistent: {err}") from err
    if scenario is not None:
        model.check_fits(scenario, source=f"checkpoint {d}")
    return model
