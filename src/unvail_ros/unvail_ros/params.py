"""ROS parameters: every scenario field declared once, with a description and a range, then
copied into the frozen, validating ``ScenarioConfig``; and the refusal of parameters a node
does not know (rclpy, with ``automatically_declare_parameters_from_overrides=False``, ignores
them without a word: a typo would run the defaults)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import fields
from typing import Any

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, ParameterType
from rclpy.exceptions import InvalidParameterValueException
from rclpy.node import Node

from unvail_model.config import (
    PAPER,
    ScenarioConfig,
    check_parameter_file,
    check_parameters,
    graph_parameter_names,
    is_standard_parameter,
    scenario_from_parameters,
    unknown_parameter_error,
)
from unvail_model.errors import ConfigError

from . import compat

__all__ = ["DESCRIPTIONS", "declare_scenario", "declare", "get", "check_node_overrides",
           "check_parameter_file"]

DESCRIPTIONS: dict[str, str] = {
    "ue_count": "number of UEs N in the cell",
    "arrival_rates": "packet arrival rate lambda_i of each UE, packets/s (N values > 0)",
    "ue_sectors": "sector of each UE, 0..sector_count-1, at most one UE per sector",
    "placement": "'fixed' (ue_sectors) or 'random' (one sector per UE drawn from seed)",
    "uav_start_sector": "the UAV's sector at the start of a run",
    "sector_count": "number of sectors of the orbit (36 sectors of 10 degrees)",
    "queue_limit": "FIFO queue limit Q of each UE, packets (tail drop beyond)",
    "packets_per_frame": "packets each UE generates per frame",
    "service_rate": "rate mu of the exponential service demand, 1/s",
    "packet_length": "packet length L in bytes, for the EDT",
    "events_per_frame": "events (UAV decisions) per frame",
    "frames": "frames per run",
    "runs": "runs per data set / emulation",
    "start_time": "simulated time of a run's first event, s",
    "decision_delay": "time an event takes when the chosen UE's queue is empty, s",
    "transmission_energy": "energy charged every event",
    "move_energy": "extra energy when the UAV moves one sector",
    "switch_energy": "extra energy when the served UE changes",
    "battery_min": "lower bound of the UAV's initial battery (uniform draw)",
    "battery_max": "upper bound of the UAV's initial battery (uniform draw)",
    "overflow_margin": "expert: a UE is close to overflow when queue_limit - q < this",
    "service_threshold": "expert: queue length below which a UE is not worth staying on",
    "orbit_radius": "radius of the UAV's circular orbit, m",
    "orbit_altitude": "altitude of the UAV, m",
    "cell_radius": "radius of the disk the UEs lie in, m",
    "mobility_sigma": "UE Brownian motion, m per sqrt(s) (positions only, not decisions)",
    "seed": "seed of every random stream of the emulation",
    "name": "scenario name, for reports",
}


def _descriptor(name: str, default: Any) -> ParameterDescriptor:
    d = ParameterDescriptor(description=DESCRIPTIONS.get(name, name), dynamic_typing=True)
    if isinstance(default, bool):
        return d
    if isinstance(default, int):
        d.integer_range = [IntegerRange(from_value=0, to_value=2**62, step=1)]
    elif isinstance(default, float):
        d.floating_point_range = [FloatingPointRange(from_value=0.0, to_value=1e12, step=0.0)]
    return d


def declare(node: Node, name: str, default: Any, description: str) -> None:
    """Declare one node-specific parameter (dynamically typed: values are validated by the
    config dataclass, which gives better messages than rclpy's type errors)."""
    node.declare_parameter(name, default,
                           ParameterDescriptor(description=description, dynamic_typing=True))
    example = tuple(default) if isinstance(default, list) else default
    check_parameters({name: get(node, name)}, {name: example},
                     f"the parameters of node {node.get_fully_qualified_name()}")


def get(node: Node, name: str) -> Any:
    value = node.get_parameter(name).value
    return list(value) if isinstance(value, (list, tuple)) or hasattr(value, "tolist") \
        else value


def declare_scenario(node: Node, **overrides: Any) -> ScenarioConfig:
    """Declare every ``ScenarioConfig`` field as a parameter and return the validated config.

    Raises ``unvail_model.ConfigError`` naming the parameter, its value and what is allowed.
    """
    values: dict[str, Any] = {}
    for f in fields(ScenarioConfig):
        default = getattr(PAPER, f.name)
        if isinstance(default, tuple):
            default = list(default)
        if node.has_parameter(f.name):
            values[f.name] = get(node, f.name)
            continue
        try:
            node.declare_parameter(f.name, default, _descriptor(f.name, default))
        except InvalidParameterValueException as err:  # outside the descriptor's range
            raise ConfigError(f"parameter '{f.name}' is invalid: {err}; in the parameters of "
                              f"node {node.get_fully_qualified_name()}") from None
        v = node.get_parameter(f.name)
        if v.type_ == ParameterType.PARAMETER_NOT_SET:
            continue
        values[f.name] = get(node, f.name)
    try:
        return scenario_from_parameters(values, **overrides)
    except ConfigError as err:
        raise ConfigError(f"{err}; in the parameters of node "
                          f"{node.get_fully_qualified_name()}") from None


def ros_parameter_arguments(args: Sequence[str]) -> list[tuple[str, str]]:
    """The ``-p NAME:=VALUE`` / ``--param NAME:=VALUE`` of the ``--ros-args`` parts of a
    command line, as ``(name, value text)`` in order."""
    out: list[tuple[str, str]] = []
    in_ros = False
    it = iter(args)
    for arg in it:
        if arg == "--ros-args":
            in_ros = True
        elif arg == "--":
            in_ros = False
        elif in_ros and arg in ("-p", "--param"):
            item = next(it, "")
            name, sep, text = item.partition(":=")
            if sep and name:
                out.append((name, text))
    return out


def _same_value(text: str, value: Any) -> bool:
    """Whether ``-p name:=text`` gives ``value``. Only a clear difference counts (rcl's YAML
    and Python's differ in corners): a number that is another number or no number, a bool
    that is not that bool, a string that is another string, a list of another length."""
    import yaml

    try:
        parsed = yaml.safe_load(text) if text.strip() else ""
    except yaml.YAMLError:
        return True
    if isinstance(value, bool):
        return isinstance(parsed, bool) and parsed == value
    if isinstance(value, (int, float)):
        try:
            return float(text) == float(value)
        except ValueError:
            return False
    if isinstance(value, str):
        return parsed == value if isinstance(parsed, str) else text == value
    if isinstance(value, (list, tuple)) or hasattr(value, "tolist"):
        items = list(value)
        if not isinstance(parsed, list) or len(parsed) != len(items):
            return False
        return all(_same_value(str(a), b) for a, b in zip(parsed, items, strict=True))
    return True


def check_node_overrides(node: Node, args: Sequence[str] | None = None) -> None:
    """Refuse a parameter override ``node`` got (``--params-file`` or ``-p``) that no node of
    the graph reads: ``ConfigError`` naming it and the nearest valid name. Call it once every
    parameter is declared (``run_node`` does, for every node executable).

    Accepted: what ``node`` declared, rclpy's standard parameters (``use_sim_time``,
    ``qos_overrides.*``), and the parameters of the graph's other nodes, which a ``/**``
    section or a launcher's shared ``-p`` gives every node.

    With the command line ``args``, a ``-p`` the node did not get is refused too: rcl keeps a
    parameter file's value over a ``-p`` before the file or of another type, without a word.
    """
    declared = set(node.get_parameters_by_prefix(""))
    known = declared | graph_parameter_names()
    overrides = compat.parameter_overrides(node)
    where = f"the overrides of node {node.get_fully_qualified_name()} (--params-file or -p)"
    for name in overrides:
        if name in known or is_standard_parameter(name):
            continue
        raise unknown_parameter_error(name, where, known)
    last: dict[str, tuple[str, str]] = {}   # name -> (the argument's name, value text)
    for arg, text in ros_parameter_arguments(args or ()):
        target, sep, name = arg.rpartition(":")   # `-p node:name:=value`: that node's only
        if sep and target.lstrip("/") not in (node.get_name(),
                                              node.get_fully_qualified_name().lstrip("/")):
            continue
        last[name] = (arg, text)
    for name, (arg, text) in last.items():
        if name in overrides and not _same_value(text, overrides[name]):
            raise ConfigError(
                f"-p {arg}:={text} did not take effect on node "
                f"{node.get_fully_qualified_name()}: it has {name} = {overrides[name]!r} from "
                "--params-file, which rcl keeps over a -p given before the file, over a -p for "
                "every node when the file sets it in the node's own section, or with a value "
                f"of another type; give -p {node.get_name()}:{name}:=VALUE after "
                "--params-file, with a value of the file's type")
