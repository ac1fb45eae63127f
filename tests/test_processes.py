"""The graph as separate OS processes, started from the colcon-built executables the way
``ros2 run`` starts them, gives the same frames.csv as the in-process graph, and waits for
two sequential hops an event (four at a frame's first)."""

from __future__ import annotations

import os
import signal
import subprocess
from collections.abc import Callable
from pathlib import Path

import pytest

from unvail.runs.runner import run_scenario
from unvail_model import ExpertPolicy, scenario_from_file

pytestmark = [pytest.mark.ros, pytest.mark.slow]

OVERRIDES = {"runs": 1, "frames": 2, "events_per_frame": 200, "seed": 5}


def _exe(install: Path, pkg: str, name: str) -> str:
    path = install / pkg / "lib" / pkg / name
    assert os.access(path, os.X_OK), f"{path} missing or not executable"
    return str(path)


def test_separate_processes_match_in_process_graph(
        colcon_install: Path, colcon_env: Callable[..., dict[str, str]], repo_root: Path,
        tmp_path: Path) -> None:
    # GIVEN the paper parameter file and a few overrides, as a user would pass them
    params = str(repo_root / "config" / "paper.yaml")
    ros_args = ["--ros-args", "--params-file", params]
    for k, v in OVERRIDES.items():
        ros_args += ["-p", f"{k}:={v}"]
    env = colcon_env()
    out = tmp_path / "processes"
    n = 5
    others: list[subprocess.Popen[bytes]] = []
    try:
        # WHEN every node runs in its own process (UEs and the UAV first, the BS last)
        for i in range(n):
            others.append(subprocess.Popen(
                [_exe(colcon_install, "unvail_ue", "ue_node"), *ros_args, "-p", f"ue_id:={i}",
                 "-r", f"__node:=ue_{i}"], env=env, stdout=subprocess.DEVNULL,
                stderr=subprocess.PIPE))
        others.append(subprocess.Popen(
            [_exe(colcon_install, "unvail_uav", "uav_node"), *ros_args, "-r", "__node:=uav"],
            env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE))
        bs = subprocess.run(
            [_exe(colcon_install, "unvail_bs", "bs_node"), *ros_args, "-p",
             f"output_dir:={out}", "-p", "discovery_timeout:=60.0"],
            env=env, capture_output=True, timeout=240, check=False)
        assert bs.returncode == 0, bs.stderr.decode()[-2000:]
    finally:
        # THEN the other nodes stop cleanly on SIGINT (no stray processes)
        for p in others:
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        codes = []
        for p in others:
            try:
                codes.append(p.wait(timeout=20))
            except subprocess.TimeoutExpired:
                p.kill()
                codes.append("hung")
    assert all(c in (0, 130, -signal.SIGINT) for c in codes), codes
    # AND the frames equal the in-process graph's, byte for byte
    scenario = scenario_from_file(params).replace(**OVERRIDES)
    in_process = tmp_path / "in_process"
    run_scenario(scenario, engine="graph", policy=ExpertPolicy(), out_dir=in_process)
    assert (out / "frames.csv").read_bytes() == (in_process / "frames.csv").read_bytes()
    # AND the BS waited for 2 sequential hops an event (X2, relay) and 2 more at each frame's
    # first (poll, arrivals): its count, as benchmarks/processes.py reports it
    import json

    lockstep = json.loads((out / "summary.json").read_text())["lockstep"]
    events = OVERRIDES["frames"] * OVERRIDES["events_per_frame"]
    assert lockstep == {"events": events, "sequential_hops": 2 * events
                        + 2 * OVERRIDES["frames"]}
