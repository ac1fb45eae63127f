"""``unvail launch``: every node in its own OS process (the executables ``ros2 run`` starts)."""

from __future__ import annotations

import argparse
from pathlib import Path

from ..system.launch import LaunchOptions, launch

__all__ = ["add_arguments", "run"]


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", type=Path, default=None,
                   help="ROS parameter file of the scenario (default: config/paper.yaml)")
    p.add_argument("--runs", type=int, default=None, help="number of runs (default: config)")
    p.add_argument("--frames", type=int, default=None, help="frames per run (default: config)")
    p.add_argument("--seed", type=int, default=None, help="seed (default: config)")
    p.add_argument("--out", type=Path, required=True,
                   help="the BS writes frames.csv and summary.json here; node logs in "
                        "OUT/logs")
    p.add_argument("--bag", type=Path, default=None,
                   help="start the recorder node too, recording a rosbag2/MCAP bag here")
    p.add_argument("--respawn", action="store_true",
                   help="restart a UE, UAV or recorder process that dies, at once, with the "
                        "same arguments (a recorder into BAG_1, BAG_2, ...), and a BS killed "
                        "by a signal with resume (it continues after its last completed run)")
    p.add_argument("--foxglove", type=int, default=None, nargs="?", const=8765, metavar="PORT",
                   help="serve every topic to Foxglove on ws://127.0.0.1:PORT (default 8765): "
                        "the foxglove_node, docs/viewers.md")
    p.add_argument("--real-time-factor", type=float, default=None, metavar="X",
                   help="the BS's pace: X simulated seconds per wall second, 0: as fast as it "
                        "goes (default: 10 with --foxglove or --policy human, else config)")
    p.add_argument("--start-paused", action="store_true",
                   help="hold the graph before its first event until false on /bs/pause "
                        "(time to connect Foxglove)")
    p.add_argument("--domain-id", type=int, default=None,
                   help="ROS_DOMAIN_ID of the nodes (default: the environment's ROS_DOMAIN_ID "
                        "if set, else one no process here uses)")
    p.add_argument("--nodes", default=None, metavar="NAMES",
                   help="start only these nodes here, comma-separated: ue_0.. (ues: every "
                        "UE), uav, bs, recorder; the others run on other hosts on the same "
                        "domain (docs/hosts.md). Needs --domain-id or ROS_DOMAIN_ID")
    p.add_argument("--recorder-elsewhere", action="store_true",
                   help="with --nodes ...,bs: a recorder records the graph on another host "
                        "(the BS waits for it and ends a run only once it holds all of it)")
    p.add_argument("--other-hosts", type=int, default=None, metavar="N",
                   help="with --nodes ...,bs: how many other hosts run unvail launch --nodes "
                        "(the BS waits for each before its first event, so each gets the end; "
                        "default 1 when nodes are elsewhere; 0 when they run ros2 run)")
    p.add_argument("--discovery-range", default=None, metavar="RANGE",
                   help="ROS_AUTOMATIC_DISCOVERY_RANGE of the nodes: localhost, subnet, "
                        "system_default (default: the environment's, else localhost for the "
                        "whole graph and subnet with --nodes)")
    p.add_argument("--static-peers", default=None, metavar="ADDRS",
                   help="ROS_STATIC_PEERS of the nodes: the other hosts' addresses, "
                        "comma-separated (default: the environment's)")
    p.add_argument("--transport", default=None, choices=("udp", "shm"),
                   help="Fast DDS transports of the nodes: udp (UDP only; on the loopback "
                        "for the whole graph here) or shm (Fast DDS's default: shared memory "
                        "and UDP; a node killed with SIGKILL and restarted can stop getting "
                        "data, docs/faults.md). Default: the environment's if it sets "
                        "FASTRTPS_DEFAULT_PROFILES_FILE or FASTDDS_BUILTIN_TRANSPORTS, else udp")
    p.add_argument("--policy", default=None, help="the UAV's policy (default: config)")
    p.add_argument("--model", default=None, help="checkpoint folder for --policy bc or rl")
    p.add_argument("--telemetry-period", type=int, default=None,
                   help="poses and battery every N events, 0: off (default: config, else 10)")
    p.add_argument("--response-timeout", type=float, default=None,
                   help="BS parameter response_timeout: seconds before a silent node counts "
                        "as gone")
    p.add_argument("--rejoin-timeout", type=float, default=None,
                   help="BS parameter rejoin_timeout: seconds the BS waits for a node to "
                        "come back")
    p.add_argument("--resume", action="store_true",
                   help="BS parameter resume: continue after the last completed run in OUT")
    p.add_argument("--discovery-timeout", type=float, default=None,
                   help="BS parameter discovery_timeout: seconds to wait for every node")
    p.add_argument("--install-base", type=Path, default=None,
                   help="a colcon install of this project to take the executables from "
                        "(default: build the checkout's src/ once into ~/.cache/unvail)")
    p.add_argument("--grace", type=float, default=10.0,
                   help="seconds a node gets to exit after SIGINT before SIGKILL")
    p.add_argument("--quiet", action="store_true", help="no line per frame")


def run(args: argparse.Namespace) -> int:
    from ..runs.scenarios import default_config

    bs: dict[str, str] = {}
    for name in ("response_timeout", "rejoin_timeout", "discovery_timeout"):
        value = getattr(args, name)
        if value is not None:
            bs[name] = str(value)
    if args.resume:
        bs["resume"] = "true"
    options = LaunchOptions(
        config=args.config or default_config(), out=args.out, runs=args.runs,
        frames=args.frames, seed=args.seed, bag=args.bag, respawn=args.respawn,
        foxglove=args.foxglove, real_time_factor=args.real_time_factor,
        start_paused=args.start_paused,
        domain_id=args.domain_id, telemetry_period=args.telemetry_period, policy=args.policy,
        model=args.model, bs_parameters=bs,
        nodes=None if args.nodes is None else tuple(args.nodes.split(",")),
        recorder_elsewhere=args.recorder_elsewhere, other_hosts=args.other_hosts,
        discovery_range=args.discovery_range, static_peers=args.static_peers,
        transport=args.transport, install_base=args.install_base, grace=args.grace,
        progress=not args.quiet)
    return launch(options).exit_code
