"""The scenario configuration: one frozen, validating dataclass, read from ROS parameter files.

Every field name here is also the ROS parameter name (one name per concept). Parameter files use
the ROS layout (``/**: ros__parameters: ...`` plus optional per-node sections); the in-process
runner reads the same files as ``--ros-args --params-file``.
"""

from __future__ import annotations

import dataclasses
import difflib
import fnmatch
import math
import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from .errors import ConfigError

__all__ = [
    "ScenarioConfig",
    "WATCHED_REAL_TIME_FACTOR",
    "load_parameter_file",
    "scenario_from_parameters",
    "scenario_from_file",
    "check_parameter_file",
    "check_parameters",
    "parse_parameter_arguments",
    "unknown_parameter_error",
    "node_kind",
    "section_parameters",
    "graph_parameter_names",
    "is_standard_parameter",
    "NODE_PARAMETERS",
    "SCENARIO_PARAMETERS",
    "STANDARD_PARAMETERS",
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


def _wrong_type(name: str, value: Any, expected: str, example: Any) -> ConfigError:
    return ConfigError(f"parameter '{name}' = {value!r} has the wrong type: expected "
                       f"{expected} like {example!r}")


def _check_type(name: str, value: Any, example: Any) -> Any:
    """``value`` as the type of ``example`` (bool, int, float, str, or a tuple of one of
    them), or ``ConfigError``. Nothing is guessed: a string is never a number, a number never
    a string, a bool never a number; an int may stand for a float, and a float with an integral
    value for an int (ROS writes ``5.0`` as a double)."""
    if isinstance(example, tuple):
        if not isinstance(value, (list, tuple)):
            raise _wrong_type(name, value, "a list", list(example))
        item = example[0] if example else 0.0
        return tuple(_check_type(f"{name}[{i}]", v, item) for i, v in enumerate(value))
    if isinstance(example, bool):
        if not isinstance(value, bool):
            raise _wrong_type(name, value, "true or false", example)
        return value
    if isinstance(example, int):
        if isinstance(value, float) and value.is_integer():
            return int(value)
        if not isinstance(value, int) or isinstance(value, bool):
            raise _wrong_type(name, value, "an integer", example)
        return value
    if isinstance(example, float):
        if not isinstance(value, (int, float)) or isinstance(value, bool):
            raise _wrong_type(name, value, "a number", example)
        return float(value)
    if not isinstance(value, str):
        raise _wrong_type(name, value, "a string", example)
    return value


def _coerce(name: str, value: Any) -> Any:
    return _check_type(name, value, getattr(PAPER, name))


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


# -- what each node of the graph reads -----------------------------------------------------------
SCENARIO_PARAMETERS: frozenset[str] = frozenset(_FIELD_TYPES)

#: Each node's own parameters besides the scenario, as the node declares them: name -> an
#: example of the type (its default; a tuple for a list). A test checks this table against
#: what the nodes declare: a node that gets a new parameter gets it here too.
NODE_PARAMETERS: dict[str, dict[str, Any]] = {
    "bs": {"output_dir": "", "discovery_timeout": 60.0, "extra_subscribers": 0,
           "first_run": 0, "telemetry_period": 10, "real_time_factor": 0.0,
           "response_timeout": 5.0, "rejoin_timeout": 30.0, "resume": False,
           "max_attempts": 10, "start_paused": False, "session_watchers": 0,
           "recorder": False},
    "uav": {"policy": "expert", "model_path": "", "telemetry_period": 10},
    "ue": {"ue_id": 0, "arrival_rate": 0.0, "sector": -1},
    "recorder": {"bag_path": "", "topics": ("",), "all_topics": False,
                 "discovery_period": 0.1, "status_period": 0.0, "recording": "",
                 "demonstration": False},
}

#: The BS's ``real_time_factor`` for a run a person watches or flies (``unvail demonstrate``,
#: ``unvail launch --foxglove`` or ``--policy human``): ten simulated seconds per wall second.
#: An event of the paper scenario lasts about 0.17 simulated s, so about 57 events a second, a
#: frame of 1000 events in about 17 s: the queues and the UAV's moves can be followed by eye.
WATCHED_REAL_TIME_FACTOR = 10.0

#: Parameters rclpy itself declares or reads on every node (accepted everywhere, not checked).
STANDARD_PARAMETERS: frozenset[str] = frozenset({"use_sim_time", "start_type_description_service"})
_STANDARD_PREFIXES = ("qos_overrides.",)

# Node names (last part of a section name) of each kind, as the executables, the README's
# `ros2 run` loop, `unvail launch` and the in-process runner name the nodes.
_KIND_NAMES: dict[str, tuple[str, ...]] = {
    "bs": ("bs", "bs_node"),
    "uav": ("uav", "uav_node"),
    "ue": ("ue_node", "ue_0", "ue_1", "ue_9", "ue_35"),
    "recorder": ("recorder", "recorder_node"),
}
_UE_NAME = re.compile(r"ue_\d+|ue_node")


def is_standard_parameter(name: str) -> bool:
    """Whether rclpy handles ``name`` on every node (``use_sim_time``, ``qos_overrides.*``)."""
    return name in STANDARD_PARAMETERS or name.startswith(_STANDARD_PREFIXES)


def graph_parameter_names() -> frozenset[str]:
    """Every parameter some node of the graph reads (scenario and nodes' own)."""
    names = set(SCENARIO_PARAMETERS)
    for table in NODE_PARAMETERS.values():
        names.update(table)
    return frozenset(names)


def node_kind(node_name: str) -> str | None:
    """``bs``, ``uav``, ``ue`` or ``recorder`` for a node name of the graph (``/ue_3`` is a
    UE), ``None`` for any other name."""
    base = node_name.rstrip("/").rsplit("/", 1)[-1]
    if _UE_NAME.fullmatch(base):
        return "ue"
    for kind, names in _KIND_NAMES.items():
        if base in names:
            return kind
    return None


def _section_kinds(section: str) -> list[str]:
    """The node kinds a parameter-file section applies to (``/**`` all; none: another
    tool's section)."""
    base = section.rstrip("/").rsplit("/", 1)[-1] or "*"
    if "*" not in base and "?" not in base:
        kind = node_kind(base)
        return [kind] if kind else []
    return [kind for kind, names in _KIND_NAMES.items()
            if any(fnmatch.fnmatchcase(n, base) for n in names)]


def section_parameters(section: str) -> dict[str, Any] | None:
    """name -> type example of every parameter a section of a parameter file may set; ``None``
    for a section of another tool's node (accepted as it is)."""
    kinds = _section_kinds(section)
    if not kinds:
        return None
    allowed: dict[str, Any] = {f: getattr(PAPER, f) for f in _FIELD_TYPES}
    for kind in kinds:
        allowed.update(NODE_PARAMETERS[kind])
    return allowed


def unknown_parameter_error(name: str, where: str, known: Iterable[str]) -> ConfigError:
    """"unknown parameter 'x' in WHERE; did you mean 'y'?" (the nearest known name)."""
    known = sorted(set(known))
    near = difflib.get_close_matches(name, known, n=1, cutoff=0.6)
    hint = f"did you mean '{near[0]}'?" if near else f"known parameters: {', '.join(known)}"
    return ConfigError(f"unknown parameter '{name}' in {where}; {hint}")


def check_parameters(params: Mapping[str, Any], allowed: Mapping[str, Any],
                     where: str) -> dict[str, Any]:
    """``params`` with every value checked against the type of ``allowed[name]``; raises
    ``ConfigError`` for a name not in ``allowed`` (with the nearest one) or a wrong type.
    rclpy's standard parameters pass unchecked."""
    out: dict[str, Any] = {}
    for name, value in params.items():
        if is_standard_parameter(name):
            out[name] = value
            continue
        if name not in allowed:
            raise unknown_parameter_error(name, where, allowed)
        try:
            out[name] = _check_type(name, value, allowed[name])
        except ConfigError as err:
            raise ConfigError(f"{err}; in {where}") from None
    return out


def _shared(sections: Mapping[str, Mapping[str, Any]]) -> dict[str, Any]:
    shared: dict[str, Any] = {}
    for key in ("/**", "**"):
        shared.update(sections.get(key, {}))
    return shared


def check_parameter_file(path: str | Path, *, node: str | None = None,
                         overrides: Mapping[str, Any] | None = None,
                         ) -> dict[str, dict[str, Any]]:
    """Read a parameter file and refuse what the graph's nodes would not use as meant.

    Every section that applies to a node of the graph (``/**``, ``bs``, ``uav``, ``ue_3``,
    ``recorder``, wildcards like ``ue_*``) may hold the scenario parameters, that node's own
    (``/**``: any node's) and rclpy's standard ones (``use_sim_time``, ``qos_overrides.*``);
    a section of another node name belongs to another tool and is not looked at. Raises
    ``ConfigError`` naming the file, the section, the parameter and the nearest valid name,
    or the value and the type expected; and for the scenario the ``/**`` section makes
    (with the sections that match ``node``, and ``overrides``, when given), what
    ``ScenarioConfig`` refuses (lists of the wrong length, ...). Returns the sections.
    """
    sections = load_parameter_file(path)
    for section, params in sections.items():
        allowed = section_parameters(section)
        if allowed is not None:
            check_parameters(params, allowed, f"{path} (section {section})")
    merged = _shared(sections)
    where = f"{path} (section /**)"
    if node is not None:
        base = node.rstrip("/").rsplit("/", 1)[-1]
        for section, params in sections.items():
            name = section.rstrip("/").rsplit("/", 1)[-1]
            if name not in ("**", "*") and fnmatch.fnmatchcase(base, name):
                merged.update(params)
                where = f"{path} (sections /** and {section})"
    if merged or overrides:
        values = {k: v for k, v in merged.items() if k in _FIELD_TYPES}
        if overrides:
            where += " with " + ", ".join(f"{k}={v!r}" for k, v in overrides.items())
        try:
            scenario_from_parameters(values, **dict(overrides or {}))
        except ConfigError as err:
            raise ConfigError(f"{err}; in {where}") from None
    return sections


def parse_parameter_arguments(args: Sequence[str], *,
                              allowed: Mapping[str, Any] | None = None,
                              what: str = "-p") -> dict[str, Any]:
    """``["name:=value", ...]`` (``-p`` arguments, values in YAML as ROS reads them) as a
    checked ``{name: value}``; ``allowed`` defaults to the scenario parameters. Raises
    ``ConfigError`` naming the argument, the parameter and the nearest valid name."""
    import yaml

    allowed = allowed if allowed is not None else {f: getattr(PAPER, f) for f in _FIELD_TYPES}
    out: dict[str, Any] = {}
    for arg in args:
        name, sep, text = arg.partition(":=")
        name = name.strip()
        if not sep or not name:
            raise ConfigError(f"{what} {arg!r}: expected NAME:=VALUE, e.g. "
                              f"{what} arrival_rates:=[3.0,5.0,10.0,8.0,7.0]")
        try:
            value = yaml.safe_load(text) if text.strip() else ""
        except yaml.YAMLError:
            value = text
        if name not in allowed and name in graph_parameter_names():
            raise ConfigError(f"parameter '{name}' in {what} {arg} is a node's parameter, not "
                              "one this command sets with -p; use the command's own option")
        out.update(check_parameters({name: value}, allowed, f"{what} {arg}"))
    return out


def scenario_from_file(path: str | Path, **overrides: Any) -> ScenarioConfig:
    """The scenario of a parameter file: its ``/**`` section (the shared scenario). The whole
    file is checked first (``check_parameter_file``): an unknown parameter or a wrong type in
    any of the graph's sections is an error, not a default."""
    sections = load_parameter_file(path)
    shared = _shared(sections)
    if not shared:
        raise ConfigError(f"parameter file {path} has no '/**:' section with the scenario "
                          "parameters (ue_count, arrival_rates, ue_sectors, ...)")
    given = {k: v for k, v in overrides.items() if v is not None}
    check_parameter_file(path, overrides=given)
    try:
        cfg = scenario_from_parameters(shared, **given)
    except ConfigError as err:
        where = f"{path} (section /**)"
        if given:
            where += " with " + ", ".join(f"{k}={v!r}" for k, v in given.items())
        raise ConfigError(f"{err}; in {where}") from None
    return dataclasses.replace(cfg, name=Path(path).stem) if "name" not in shared else cfg
