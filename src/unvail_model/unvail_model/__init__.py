"""UnVAIL's model of the world, free of ROS: traffic, queues, orbit, energy, the expert, metrics.

The same objects drive the ROS 2 node graph (``unvail_ue``, ``unvail_bs``, ``unvail_uav``) and
the direct engine (``unvail_model.engine``).
"""

from __future__ import annotations

from .clock import EventClock, ros_time_ns, run_span
from .config import PAPER, ScenarioConfig, load_parameter_file, scenario_from_file
from .engine import RunResult, run_direct
from .errors import ConfigError, UnvailError
from .expert import NO_ACTIVE_UE, expert_ue
from .metrics import FRAME_COLUMNS, EventRecord, FrameMetrics, RunMetrics, edt
from .orbit import HOVER, MOVE_CCW, MOVE_CW, movement_rule, sector_distance
from .policy import ExpertPolicy, Observation, Policy
from .uav import UavModel
from .ue import UeMobility, UeModel

__all__ = [
    "run_span", "EventClock", "ros_time_ns", "PAPER", "ScenarioConfig",
    "load_parameter_file", "scenario_from_file", "RunResult", "run_direct", "ConfigError",
    "UnvailError", "NO_ACTIVE_UE", "expert_ue", "FRAME_COLUMNS", "EventRecord",
    "FrameMetrics", "RunMetrics", "edt", "HOVER", "MOVE_CCW", "MOVE_CW", "movement_rule",
    "sector_distance", "ExpertPolicy", "Observation", "Policy", "UavModel", "UeMobility",
    "UeModel",
]
from .version import __version__ as __version__
