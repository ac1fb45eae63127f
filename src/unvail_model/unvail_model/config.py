"""The scenario configuration: one frozen, validating dataclass, read from ROS parameter files.

Every field name here is also the ROS parameter name (one name per concept). Parameter files use
the ROS layout (``/**: ros__parameters: ...`` plus optional per-node sections); the in-process
runner reads the same files as ``--ros-args --params-file``.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from .errors import ConfigError

__all__ = [
    "ScenarioConfig",
    "load_parameter_file",
    "scenario_from_parameters",
    "scenario_from_file",
    "PAPER",
]


@dataclass(frozen=True)
class ScenarioConfig:
    """Everything that defines a scenario (SPEC.md, "the paper scenario", are the defaults)."""

    ue_count: int = 5
    arrival_rates: tuple[float, ...] = (3.0, 5.0, 10.0, 8.0, 7.0)
    ue_sectors: tuple[int, ...] = (27, 5, 22, 10, 25)
    placement: str = "fixed"
    uav_start_sector: int = 11
    sector_count: int = 36
    queue_limit: int = 200
    packets_per_frame: int = 220
    service_rate: float = 6.0
    packet_length: int = 100_000
    events_per_frame: int = 1000
    frames: int = 50
    runs: int = 10
    start_time: float = 5.0
    decision_delay: float = 0.015
    transmission_energy: float = 0.005
    move_energy: float = 0.1
    switch_energy: float = 1.0
    battery_min: float = 40_000.0
    battery_max: float = 50_000.0
    overflow_margin: int = 40
    service_threshold: int = 75
    orbit_radius: float = 50.0
    orbit_altitude: float = 50.0
    cell_radius: float = 100.0
    mobility_sigma: float = 0.5
    seed: int = 0
    name: str = field(default="paper", compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "arrival_rates", tuple(float(x) for x in self.arrival_rates))
        object.__setattr__(self, "ue_sectors", tuple(int(x) for x in self.ue_sectors))
        self._validate()

    # -- validation --------------------------------------------------------------------------
    def _validate(self) -> None:
        def need(ok: bool, name: str, value: Any, allowed: str) -> None:
            if not ok:
                raise ConfigError(
                    f"parameter '{name}' = {value!r} is invalid: {allowed}")

        need(isinstance(self.ue_count, int) and 1 <= self.ue_count <= 36, "ue_count",
             self.ue_count, "allowed: an integer from 1 to 36")
        need(self.sector_count >= 2 and self.sector_count % 2 == 0, "sector_count",
             self.sector_count, "allowed: an even integer >= 2")
        need(self.ue_count <= self.sector_count, "ue_count", self.ue_count,
             f"at most one UE per sector, so at most sector_count = {self.sector_count}")
        need(len(self.arrival_rates) == self.ue_count, "arrival_rates", list(self.arrival_rates),
             f"needs exactly ue_count = {self.ue_count} values; fix the list or ue_count")
        for i, rate in enumerate(self.arrival_rates):
            need(math.isfinite(rate) and rate > 0, f"arrival_rates[{i}]", rate,
                 "allowed: a rate > 0 packets/s")
        need(self.placement in ("fixed", "random"), "placement", self.placement,
             "allowed: 'fixed' (use ue_sectors) or 'random' (draw one sector per UE from seed)")
        if self.placement == "fixed":
            need(len(self.ue_sectors) == self.ue_count, "ue_sectors", list(self.ue_sectors),
                 f"needs exactly ue_count = {self.ue_count} values; fix the list or ue_count")
            for i, s in enumerate(self.ue_sectors):
                need(0 <= s < self.sector_count, f"ue_sectors[{i}]", s,
                     f"allowed: a sector from 0 to {self.sector_count - 1}")
            seen: dict[int, int] = {}
            for i, s in enumerate(self.ue_sectors):
                need(s not in seen, f"ue_sectors[{i}]", s,
                     f"UE {seen.get(s)} is already in sector {s}; at most one UE per sector")
                seen[s] = i
        need(0 <= self.uav_start_sector < self.sector_count, "uav_start_sector",
             self.uav_start_sector, f"allowed: a sector from 0 to {self.sector_count - 1}")
        for name in ("queue_limit", "packets_per_frame", "events_per_frame", "frames", "runs",
                     "packet_length"):
            v = getattr(self, name)
            need(isinstance(v, int) and v >= 1, name, v, "allowed: an integer >= 1")
        for name in ("service_rate", "decision_delay", "orbit_radius", "cell_radius"):
            v = getattr(self, name)
            need(math.isfinite(v) and v > 0, name, v, "allowed: a number > 0")
        for name in ("transmission_energy", "move_energy", "switch_energy", "start_time",
                     "mobility_sigma", "orbit_altitude"):
            v = getattr(self, name)
            need(math.isfinite(v) and v >= 0, name, v, "allowed: a number >= 0")
        need(0 < self.battery_min <= self.battery_max, "battery_min", self.battery_min,
             f"allowed: 0 < battery_min <= battery_max = {self.battery_max}")
        need(0 <= self.overflow_margin <= self.queue_limit, "overflow_margin",
             self.overflow_margin, f"allowed: 0 to queue_limit = {self.queue_limit}")
        need(0 <= self.service_threshold <= self.queue_limit, "service_threshold",
             self.service_threshold, f"allowed: 0 to queue_limit = {self.queue_limit}")
        need(isinstance(self.seed, int) and 0 <= self.seed < 2**63, "seed", self.seed,
             "allowed: an integer from 0 to 2**63 - 1")

    # -- derived ------------------------------------------------------------------------------
    def sectors_for_run(self, run: int) -> tuple[int, ...]:
        """The UE sectors of ``run``: the fixed list, or a draw from the seed (same every run)."""
        if self.placement == "fixed":
            return self.ue_sectors
        rng = np.random.default_rng(np.random.SeedSequence(self.seed, spawn_key=(7_000,)))
        return tuple(int(s) for s in rng.choice(self.sector_count, self.ue_count, replace=False))

    def replace(self, **changes: Any) -> ScenarioConfig:
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)

    def to_parameters(self) -> dict[str, Any]:
        """The configuration as a flat ROS parameter dictionary (lists, not tuples)."""
        out: dict[str, Any] = {}
        for f in fields(self):
            v = getattr(self, f.name)
            out[f.name] = list(v) if isinstance(v, tuple) else v
        return out


PAPER = ScenarioConfig()

_FIELD_TYPES = {f.name: f for f in fields(ScenarioConfig)}


def _coerce(name: str, value: Any) -> Any:
    default = getattr(PAPER, name)
    try:
        if isinstance(default, tuple):
            if not isinstance(value, (list, tuple)):
                raise TypeError
            return tuple(value)
        if isinstance(default, bool):
            return bool(value)
        if isinstance(default, int):
            if isinstance(value, float) and not value.is_integer():
                raise TypeError
            if isinstance(value, bool):
                raise TypeError
            return int(value)
        if isinstance(default, float):
            if isinstance(value, bool):
                raise TypeError
            return float(value)
        return str(value)
    except (TypeError, ValueError) as err:
        raise ConfigError(
            f"parameter '{name}' = {value!r} has the wrong type: expected "
            f"{type(default).__name__} like {default!r}") from err


def scenario_from_parameters(params: Mapping[str, Any], *, strict: bool = False,
                             **overrides: Any) -> ScenarioConfig:
    """Build a ``ScenarioConfig`` from a parameter mapping; unknown keys are ignored unless
    ``strict``. ``overrides`` win over ``params``."""
    values: dict[str, Any] = {}
    merged = {**params, **{k: v for k, v in overrides.items() if v is not None}}
    for key, value in merged.items():
        if key not in _FIELD_TYPES:
            if strict:
                raise ConfigError(f"unknown scenario parameter '{key}'; known: "
                                  f"{', '.join(sorted(_FIELD_TYPES))}")
            continue
        values[key] = _coerce(key, value)
    if "ue_count" not in values and "arrival_rates" in values:
        values["ue_count"] = len(values["arrival_rates"])
    return ScenarioConfig(**values)


def load_parameter_file(path: str | Path) -> dict[str, dict[str, Any]]:
    """Read a ROS parameter file: ``{node_name_or_'/**': {param: value}}``.

    Raises ``ConfigError`` naming the file for a missing file or a layout that is not the ROS
    one (``<node>: ros__parameters: {...}``).
    """
    import yaml

    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as err:
        raise ConfigError(f"cannot read parameter file {p}: {err.strerror}; "
                          "give a path to a YAML file such as config/paper.yaml") from err
    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError as err:
        raise ConfigError(f"parameter file {p} is not valid YAML: {err}") from err
    if not isinstance(doc, dict):
        raise ConfigError(f"parameter file {p} must map node names to "
                          "'ros__parameters:' sections")
    out: dict[str, dict[str, Any]] = {}
    for node, section in doc.items():
        if not isinstance(section, dict) or "ros__parameters" not in section:
            raise ConfigError(
                f"parameter file {p}: section '{node}' has no 'ros__parameters:' key; "
                "use the ROS layout '<node_name>: {ros__parameters: {...}}' or '/**:'")
        params = section["ros__parameters"] or {}
        if not isinstance(params, dict):
            raise ConfigError(f"parameter file {p}: '{node}.ros__parameters' must be a mapping")
        out[str(node)] = dict(params)
    return out


def scenario_from_file(path: str | Path, **overrides: Any) -> ScenarioConfig:
    """The scenario of a parameter file: its ``/**`` section (the shared scenario)."""
    sections = load_parameter_file(path)
    shared: dict[str, Any] = {}
    for key in ("/**", "**"):
        shared.update(sections.get(key, {}))
    if not shared:
        raise ConfigError(f"parameter file {path} has no '/**:' section with the scenario "
                          "parameters (ue_count, arrival_rates, ue_sectors, ...)")
    cfg = scenario_from_parameters(shared, **overrides)
    return dataclasses.replace(cfg, name=Path(path).stem) if "name" not in shared else cfg
