"""The command line of each node of ``unvail launch`` (``LaunchOptions`` -> ``node_commands``):
the executable ``ros2 run`` starts, the parameter file, the overrides, and what a watched or
flown launch adds (a person's pace, the recorder's demonstration topics, the bridge).

The overrides of one node go to it by name (``-p uav:policy:=human``): a parameter file's own
section for the node (``config/paper.yaml`` has ``uav:``) keeps its values over a ``-p`` for
every node.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

from unvail_model.config import (
    WATCHED_REAL_TIME_FACTOR,
    ScenarioConfig,
    load_parameter_file,
    node_kind,
)

from .errors import LaunchError

__all__ = ["LaunchOptions", "node_commands", "uav_policy", "real_time_factor", "BAG_PATH",
           "VIEWER_TRANSPORTS", "GRACE_S", "graph_node_names", "expand_nodes", "check_split",
           "nodes_here", "session_watchers"]

#: Seconds a node gets to exit after SIGINT (the recorder: to close its bag) before SIGKILL.
GRACE_S = 10.0
#: The recorder's parameter that names its bag folder.
BAG_PATH = "bag_path"
#: With ``--transport shm`` (the nodes on Fast DDS's default transports), the Foxglove
#: bridge's process runs with Fast DDS's builtin transports set to UDPv4 (with the default
#: ``--transport udp`` it runs on the nodes' UDP-on-the-loopback profile). Under a
#: chaos run beside it (SIGSTOP and kill -9 of other graphs' processes: Fast DDS numbers its
#: shared-memory ports host-wide, and a port a stopped or killed process held can stop
#: delivering, eProsima/Fast-DDS#5469), the bridge's best-effort readers got nothing in 2 of 6
#: launch tests with the default transports and in 0 of 10 with this. How much it avoids is not
#: established: with LOCALHOST discovery rmw_fastrtps still maps one shared-memory segment and
#: port in that process (8 segments without it). A ``FASTDDS_BUILTIN_TRANSPORTS`` of the
#: user's is kept.
VIEWER_TRANSPORTS = {"FASTDDS_BUILTIN_TRANSPORTS": "UDPv4"}


@dataclass
class LaunchOptions:
    """What ``unvail launch`` starts. ``None`` keeps the parameter file's value."""

    config: Path
    out: Path
    runs: int | None = None
    frames: int | None = None
    seed: int | None = None
    bag: Path | None = None
    respawn: bool = False
    domain_id: int | None = None
    telemetry_period: int | None = None
    policy: str | None = None
    model: str | None = None
    #: BS parameters passed through as ``-p name:=value`` (response_timeout, rejoin_timeout,
    #: resume, discovery_timeout, ...).
    bs_parameters: dict[str, str] = field(default_factory=dict)
    install_base: Path | None = None
    grace: float = GRACE_S
    progress: bool = True
    #: serve the graph to Foxglove on this port (``unvail.live.foxglove_bridge``); None: no
    foxglove: int | None = None
    #: the BS's ``real_time_factor``; None: ``WATCHED_REAL_TIME_FACTOR`` when a person watches
    #: (``foxglove``) or flies (policy ``human``), else the parameter file's (0: flat out)
    real_time_factor: float | None = None
    #: the BS holds the graph before its first event until ``false`` on ``/bs/pause``
    start_paused: bool = False
    #: the nodes to start on this host (``expand_nodes``); None: the whole graph. The others
    #: are expected on other hosts, on the same ``ROS_DOMAIN_ID``.
    nodes: tuple[str, ...] | None = None
    #: the BS's host: a recorder records on another host (the BS waits for it)
    recorder_elsewhere: bool = False
    #: the BS's host: how many other hosts run ``unvail launch --nodes`` (the BS waits for
    #: each one's session watcher, so that each gets the end); None: 1 when part of the graph
    #: is elsewhere (``session_watchers``)
    other_hosts: int | None = None
    #: ``ROS_AUTOMATIC_DISCOVERY_RANGE`` (``LOCALHOST``, ``SUBNET``, ``OFF``,
    #: ``SYSTEM_DEFAULT``); None: the environment's, else LOCALHOST for the whole graph and
    #: SUBNET for part of it
    discovery_range: str | None = None
    #: ``ROS_STATIC_PEERS``: addresses of the other hosts (``;``-separated); None: the
    #: environment's (dropped for the whole graph on LOCALHOST by default)
    static_peers: str | None = None
    #: Fast DDS's transports for the nodes (``unvail.system.dds.choose_transport``): ``udp``
    #: (no shared memory; on the loopback for the whole graph here) or ``shm`` (Fast DDS's
    #: default); None: the environment's if it sets them, else ``udp``
    transport: str | None = None


def _ros_value(value: object) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    return str(value)


def node_commands(options: LaunchOptions, scenario: ScenarioConfig,
                  executables: dict[str, Path]) -> dict[str, list[str]]:
    """The command line of every node, keyed by node name (``ue_0`` .. , ``uav``, ``bs``,
    ``recorder``): the executable, the parameter file, the overrides."""
    common = ["--ros-args", "--params-file", str(options.config)]
    for name, value in (("runs", options.runs), ("frames", options.frames),
                        ("seed", options.seed)):
        if value is not None:
            common += ["-p", f"{name}:={value}"]
    telemetry = ([] if options.telemetry_period is None
                 else ["-p", f"telemetry_period:={options.telemetry_period}"])
    commands: dict[str, list[str]] = {}
    for i in range(scenario.ue_count):
        commands[f"ue_{i}"] = [str(executables["ue_node"]), *common, "-p", f"ue_id:={i}",
                               "-r", f"__node:=ue_{i}"]
    # the UAV's own parameters for the node by name: a file's `uav:` section (config/paper.yaml
    # has one) keeps its values over a `-p` for every node
    uav = [str(executables["uav_node"]), *common, "-r", "__node:=uav"]
    if options.telemetry_period is not None:
        uav += ["-p", f"uav:telemetry_period:={options.telemetry_period}"]
    if options.policy is not None:
        uav += ["-p", f"uav:policy:={options.policy}"]
    if options.model is not None:
        uav += ["-p", f"uav:model_path:={options.model}"]
    commands["uav"] = uav
    recorded = bool(options.bag or options.recorder_elsewhere)   # a unvail recorder records
    bs = [str(executables["bs_node"]), *common, *telemetry, "-r", "__node:=bs",
          "-p", f"output_dir:={options.out}",
          "-p", f"extra_subscribers:={1 if recorded else 0}",
          "-p", f"recorder:={'true' if recorded else 'false'}"]
    watchers = session_watchers(options, scenario.ue_count)
    if watchers:
        bs += ["-p", f"session_watchers:={watchers}"]
    policy = uav_policy(options)   # the parameter file read once
    pace = _pace(options, policy)
    if pace is not None:
        bs += ["-p", f"real_time_factor:={pace}"]
    if options.start_paused:
        bs += ["-p", "start_paused:=true"]
    for name, setting in options.bs_parameters.items():
        bs += ["-p", f"{name}:={_ros_value(setting)}"]
    commands["bs"] = bs
    if options.bag is not None:
        commands["recorder"] = [str(executables["recorder_node"]), *common,
                                "-r", "__node:=recorder", "-p", f"recording:={options.bag}",
                                "-p", f"{BAG_PATH}:={options.bag}"]
        if policy == "human":   # the person's commands and who decided
            commands["recorder"] += ["-p", "demonstration:=true"]
    if options.foxglove is not None:   # a viewer: no scenario parameters
        commands["foxglove"] = [str(executables["foxglove_node"]), "--ros-args",
                                "-r", "__node:=foxglove", "-p", f"port:={options.foxglove}"]
    here = nodes_here(options)
    if here is not None:   # only this host's (a viewer: wherever it is asked for)
        commands = {k: v for k, v in commands.items() if k in here or k == "foxglove"}
    return commands


def graph_node_names(ue_count: int) -> list[str]:
    """The lockstep graph's nodes, without the optional recorder."""
    return [*(f"ue_{i}" for i in range(ue_count)), "uav", "bs"]


def expand_nodes(names: str | tuple[str, ...] | list[str], ue_count: int) -> tuple[str, ...]:
    """``--nodes``: the node names (comma-separated or a sequence; ``ues``: every UE) checked
    against the graph, in the graph's order."""
    parts = names.split(",") if isinstance(names, str) else list(names)
    valid = [*graph_node_names(ue_count), "recorder"]
    chosen: set[str] = set()
    for raw in parts:
        name = raw.strip()
        if name == "ues":
            chosen.update(f"ue_{i}" for i in range(ue_count))
        elif name in valid:
            chosen.add(name)
        elif name:
            raise LaunchError(f"--nodes: {name!r} is not a node of this graph; its nodes are "
                              f"ue_0..ue_{ue_count - 1} (ues: every UE), uav, bs and recorder "
                              "(for example --nodes ues,bs)")
    if not chosen:
        raise LaunchError("--nodes names no node: give the nodes to start on this host, for "
                          "example --nodes uav")
    return tuple(n for n in valid if n in chosen)


def nodes_here(options: LaunchOptions) -> tuple[str, ...] | None:
    """The nodes this host starts: ``options.nodes`` and, with ``--bag``, the recorder; None:
    the whole graph."""
    if options.nodes is None:
        return None
    if options.bag is not None and "recorder" not in options.nodes:
        return (*options.nodes, "recorder")
    return options.nodes


def session_watchers(options: LaunchOptions, ue_count: int) -> int:
    """The BS's ``session_watchers``: ``--other-hosts``, else 1 when the BS's host starts only
    part of the graph (the two-host case; 0 for the whole graph here)."""
    if options.other_hosts is not None:
        return options.other_hosts
    here = nodes_here(options)
    if here is None or "bs" not in here:
        return 0
    elsewhere = [n for n in graph_node_names(ue_count) if n not in here]
    return 1 if elsewhere or options.recorder_elsewhere else 0


def check_split(options: LaunchOptions) -> None:
    """Refuse what cannot be right on a host that starts only part of the graph: the recorder
    without a bag, a BS's option on a host without the BS, a domain not named."""
    nodes = options.nodes
    if options.other_hosts is not None and options.other_hosts < 0:
        raise LaunchError(f"--other-hosts {options.other_hosts}: give the number of other "
                          "hosts that run unvail launch --nodes (0 or more)")
    if nodes is None:
        if options.other_hosts:
            raise LaunchError("--other-hosts is for the BS's host when it starts part of the "
                              "graph (--nodes ...,bs); this launch starts the whole graph")
        if options.recorder_elsewhere:
            raise LaunchError("--recorder-elsewhere is for a host that starts part of the graph "
                              "(--nodes); here the recorder is started with --bag")
        return
    if "recorder" in nodes and options.bag is None:
        raise LaunchError("--nodes names the recorder: give its bag with --bag PATH")
    if "bs" in nodes:
        if options.recorder_elsewhere and "recorder" in nodes:
            raise LaunchError("--recorder-elsewhere and a recorder in --nodes: one recorder "
                              "records the graph; drop one of them")
        return
    bs_only = [flag for flag, given in (
        ("--real-time-factor", options.real_time_factor is not None),
        ("--start-paused", options.start_paused),
        ("--recorder-elsewhere", options.recorder_elsewhere),
        ("--other-hosts", options.other_hosts is not None),
        *((f"--{k.replace('_', '-')}", True) for k in options.bs_parameters)) if given]
    if bs_only:
        raise LaunchError(f"{', '.join(bs_only)}: the BS's, and this host does not start it "
                          "(--nodes); give them on the host that starts the BS")


def uav_policy(options: LaunchOptions) -> str:
    """The UAV's policy: ``--policy``, else the parameter file's, else ``expert``."""
    if options.policy is not None:
        return options.policy
    policy = "expert"
    for node, params in load_parameter_file(options.config).items():
        if (node == "/**" or node_kind(node) == "uav") and "policy" in params:
            policy = str(params["policy"])
    return policy


def real_time_factor(options: LaunchOptions) -> float | None:
    """The BS's ``real_time_factor`` for the launch (``LaunchOptions.real_time_factor``);
    ``None`` keeps the parameter file's."""
    return _pace(options, uav_policy(options))


def _pace(options: LaunchOptions, policy: str) -> float | None:
    x = options.real_time_factor
    if x is not None:
        if not (math.isfinite(x) and x >= 0):
            raise LaunchError(f"--real-time-factor {x:g} is invalid: allowed >= 0 (0: as fast "
                              "as possible, 1: simulated seconds at wall speed, 10: ten times "
                              "faster)")
        return x
    if options.foxglove is not None or policy == "human":
        return WATCHED_REAL_TIME_FACTOR
    return None


def _with_parameter(command: list[str], name: str, value: object) -> list[str]:
    """``command`` with the ROS parameter ``name`` set to ``value``: its (last) ``-p name:=``
    argument replaced, or one appended."""
    prefix = f"{name}:="
    setting = f"{prefix}{_ros_value(value)}"
    for i in range(len(command) - 1, 0, -1):
        if command[i].startswith(prefix) and command[i - 1] in ("-p", "--param"):
            return [*command[:i], setting, *command[i + 1:]]
    return [*command, "-p", setting]
