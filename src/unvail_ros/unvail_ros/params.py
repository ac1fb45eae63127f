"""ROS parameters: every scenario field declared once, with a description and a range, then
copied into the frozen, validating ``ScenarioConfig``."""

from __future__ import annotations

from dataclasses import fields
from typing import Any

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, ParameterType
from rclpy.node import Node

from unvail_model.config import PAPER, ScenarioConfig, scenario_from_parameters

__all__ = ["DESCRIPTIONS", "declare_scenario", "declare", "get"]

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
        node.declare_parameter(f.name, default, _descriptor(f.name, default))
        v = node.get_parameter(f.name)
        if v.type_ == ParameterType.PARAMETER_NOT_SET:
            continue
        values[f.name] = get(node, f.name)
    return scenario_from_parameters(values, **overrides)
