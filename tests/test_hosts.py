"""The graph split over three "hosts" (network namespaces on a bridge, unvail.system.netns),
each node the colcon-built executable ``ros2 run`` starts: the UEs on one, the UAV on a
second, the BS and the recorder on a third. Everything between them crosses the links."""

from __future__ import annotations

import signal
import subprocess
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from unvail.system import netns

pytestmark = [pytest.mark.ros, pytest.mark.slow,
              pytest.mark.skipif(netns.available() is not None,
                                 reason=f"network namespaces: {netns.available()}")]

OVERRIDES = {"runs": 1, "frames": 2, "events_per_frame": 150, "seed": 11}


def _exe(install: Path, pkg: str, name: str) -> str:
    return str(install / pkg / "lib" / pkg / name)


def test_ues_uav_and_bs_on_three_hosts_give_the_direct_engines_bytes(
        colcon_install: Path, colcon_env: Callable[..., dict[str, str]], repo_root: Path,
        tmp_path: Path) -> None:
    from unvail.data.convert import samples_from_bags
    from unvail.runs.runner import run_scenario
    from unvail_model import ExpertPolicy, scenario_from_file
    from unvail_model.samples import ARRAY_FIELDS

    params = str(repo_root / "config" / "paper.yaml")
    ros_args = ["--ros-args", "--params-file", params]
    for k, v in OVERRIDES.items():
        ros_args += ["-p", f"{k}:={v}"]
    env = colcon_env()
    out, bag = tmp_path / "out", tmp_path / "bag"
    with netns.Testbed(["ues", "uav", "bs"]) as bed:
        others = []
        for i in range(5):
            others.append(bed.popen("ues", [
                _exe(colcon_install, "unvail_ue", "ue_node"), *ros_args, "-p", f"ue_id:={i}",
                "-r", f"__node:=ue_{i}"], env=env, stdout=subprocess.DEVNULL,
                stderr=subprocess.PIPE))
        others.append(bed.popen("uav", [
            _exe(colcon_install, "unvail_uav", "uav_node"), *ros_args, "-r", "__node:=uav"],
            env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE))
        recorder = bed.popen("bs", [
            _exe(colcon_install, "unvail", "recorder_node"), *ros_args, "-r",
            "__node:=recorder", "-p", f"bag_path:={bag}"], env=env,
            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        bs = bed.popen("bs", [
            _exe(colcon_install, "unvail_bs", "bs_node"), *ros_args, "-p",
            f"output_dir:={out}", "-p", "extra_subscribers:=1", "-p",
            "discovery_timeout:=90.0"], env=env, stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE)
        try:
            code = bs.wait(timeout=300)
        except subprocess.TimeoutExpired:
            code = None
        assert code == 0, (code, bs.stderr.read().decode()[-3000:] if bs.stderr else "")
        # AND no node talked through shared memory (/dev/shm is every namespace's): the
        # UAV maps no Fast DDS shared-memory file
        maps = (Path("/proc") / str(others[-1].pid) / "maps").read_text()
        assert "/dev/shm/fastrtps" not in maps
        # the recorder closes its bag on SIGINT, the others stop
        for p in [recorder, *others]:
            p.send_signal(signal.SIGINT)
        assert recorder.wait(timeout=60) in (0, 130)
    assert netns.leftovers() == []
    # THEN frames.csv is the direct engine's, byte for byte, and the bag converts to its
    # data set
    scenario = scenario_from_file(params).replace(**OVERRIDES)
    direct = tmp_path / "direct"
    run_scenario(scenario, engine="direct", policy=ExpertPolicy(), out_dir=direct,
                 bag=direct / "bag")
    assert (out / "frames.csv").read_bytes() == (direct / "frames.csv").read_bytes()
    got, want = samples_from_bags([bag]), samples_from_bags([direct / "bag"])
    for name in ARRAY_FIELDS:
        assert np.array_equal(np.asarray(getattr(got, name)),
                              np.asarray(getattr(want, name))), name
