"""The graph split over three "hosts" (network namespaces on a bridge, unvail.system.netns),
each node the colcon-built executable ``ros2 run`` starts: the UEs on one, the UAV on a
second, the BS and the recorder on a third. Everything between them crosses the links."""

from __future__ import annotations

import json
import signal
import subprocess
import threading
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from test_processes import _exe

from unvail.system import netns

pytestmark = [pytest.mark.ros, pytest.mark.slow,
              pytest.mark.skipif(netns.available() is not None,
                                 reason=f"network namespaces: {netns.available()}")]

OVERRIDES = {"runs": 1, "frames": 2, "events_per_frame": 150, "seed": 11}


def _ros_args(params: str, overrides: dict[str, object]) -> list[str]:
    """The ``--ros-args`` of every node: the parameter file, then the overrides."""
    args = ["--ros-args", "--params-file", params]
    for k, v in overrides.items():
        args += ["-p", f"{k}:={v}"]
    return args


class StderrLines:
    """A process's stderr collected line by line (a thread), to wait for a line."""

    def __init__(self, proc: subprocess.Popen[bytes]) -> None:
        self.proc, self.lines = proc, []   # type: ignore[var-annotated]
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        assert self.proc.stderr is not None
        for raw in self.proc.stderr:
            self.lines.append(raw.decode(errors="replace").rstrip("\n"))

    def wait_for(self, text: str, timeout: float = 120.0) -> str:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for line in list(self.lines):
                if text in line:
                    return line
            if self.proc.poll() is not None:
                break
            time.sleep(0.02)
        raise AssertionError(f"no line with {text!r}; the BS said:\n" +
                             "\n".join(self.lines[-40:]))


class Graph:
    """The nodes on the testbed's hosts: the UEs on ``ue_host(i)``, the UAV on ``uav``, the BS
    (and a recorder) on ``bs``. ``nodes``: name -> (host, argv, process)."""

    def __init__(self, bed: netns.Testbed, install: Path, ros_args: list[str],
                 env: dict[str, str], out: Path, bag: Path | None = None,
                 bs_extra: tuple[str, ...] = (), ue_host: Callable[[int], str] = lambda i: "ues"
                 ) -> None:
        self.bed, self.env = bed, env
        self.nodes: dict[str, tuple[str, list[str], subprocess.Popen[bytes]]] = {}
        for i in range(5):
            self.start(f"ue_{i}", ue_host(i), [
                _exe(install, "unvail_ue", "ue_node"), *ros_args, "-p", f"ue_id:={i}",
                "-r", f"__node:=ue_{i}"])
        self.start("uav", "uav", [_exe(install, "unvail_uav", "uav_node"), *ros_args,
                                  "-r", "__node:=uav"])
        if bag is not None:
            self.start("recorder", "bs", [
                _exe(install, "unvail", "recorder_node"), *ros_args, "-r",
                "__node:=recorder", "-p", f"bag_path:={bag}"])
        self.bs = bed.popen("bs", [
            _exe(install, "unvail_bs", "bs_node"), *ros_args, "-p", f"output_dir:={out}",
            "-p", f"extra_subscribers:={1 if bag is not None else 0}",
            "-p", f"recorder:={'true' if bag is not None else 'false'}",
            "-p", "discovery_timeout:=90.0", *bs_extra], env=env, stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE)
        self.log = StderrLines(self.bs)

    def start(self, name: str, host: str, argv: list[str]) -> None:
        proc = self.bed.popen(host, argv, env=self.env, stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL)
        self.nodes[name] = (host, argv, proc)

    def restart(self, name: str) -> None:
        host, argv, _ = self.nodes[name]
        self.start(name, host, argv)

    def stop(self) -> None:
        for _host, _argv, proc in self.nodes.values():
            if proc.poll() is None:
                proc.send_signal(signal.SIGINT)


def _frames_done(out: Path, bs: subprocess.Popen[bytes], log: StderrLines, n: int) -> None:
    """Wait until frames.csv has ``n`` frames (an event of the run, with a deadline)."""
    frames = out / "frames.csv"
    deadline = time.monotonic() + 120
    while not (frames.exists() and frames.read_text().count("\n") >= n + 1):
        assert time.monotonic() < deadline and bs.poll() is None, "\n".join(log.lines)
        time.sleep(0.02)


def _for(seconds: float) -> None:
    """A fault's duration (what is tested), not a wait for an event."""
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        time.sleep(0.05)


def _direct_frames(params: str, overrides: dict[str, object], tmp: Path) -> bytes:
    from unvail.runs.runner import run_scenario
    from unvail_model import ExpertPolicy, scenario_from_file

    run_scenario(scenario_from_file(params).replace(**overrides), engine="direct",
                 policy=ExpertPolicy(), out_dir=tmp)
    return (tmp / "frames.csv").read_bytes()


def test_ues_uav_and_bs_on_three_hosts_give_the_direct_engines_bytes(
        colcon_install: Path, colcon_env: Callable[..., dict[str, str]], repo_root: Path,
        tmp_path: Path) -> None:
    from unvail.data.convert import samples_from_bags
    from unvail.runs.runner import run_scenario
    from unvail_model import ExpertPolicy, scenario_from_file
    from unvail_model.samples import ARRAY_FIELDS

    params = str(repo_root / "config" / "paper.yaml")
    ros_args = _ros_args(params, OVERRIDES)
    env = colcon_env()
    out, bag = tmp_path / "out", tmp_path / "bag"
    with netns.Testbed(["ues", "uav", "bs"]) as bed:
        graph = Graph(bed, colcon_install, ros_args, env, out, bag)
        try:
            code = graph.bs.wait(timeout=300)
        except subprocess.TimeoutExpired:
            code = None
        assert code == 0, (code, "\n".join(graph.log.lines[-40:]))
        # AND no node talked through shared memory (/dev/shm is every namespace's): the
        # UAV maps no Fast DDS shared-memory file
        maps = (Path("/proc") / str(graph.nodes["uav"][2].pid) / "maps").read_text()
        assert "/dev/shm/fastrtps" not in maps
        # the recorder closes its bag on SIGINT, the others stop
        graph.stop()
        assert graph.nodes["recorder"][2].wait(timeout=60) in (0, 130)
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


@pytest.mark.parametrize("cut_s, rejoin_timeout", [(3.0, 30.0), (None, 4.0)],
                         ids=["back-in-time", "longer-than-rejoin_timeout"])
def test_the_uav_host_cut_off_mid_run(
        colcon_install: Path, colcon_env: Callable[..., dict[str, str]], repo_root: Path,
        tmp_path: Path, cut_s: float | None, rejoin_timeout: float) -> None:
    overrides = {"runs": 1, "frames": 4, "events_per_frame": 300, "seed": 12}
    params = str(repo_root / "config" / "paper.yaml")
    ros_args = _ros_args(params, overrides)
    out = tmp_path / "out"
    with netns.Testbed(["ues", "uav", "bs"]) as bed:
        # GIVEN the graph on three hosts, paced (50x: 1200 events last at least 4 s, so the
        # cut after the first frame lands mid-run)
        graph = Graph(bed, colcon_install, ros_args, colcon_env(), out, bs_extra=(
            "-p", "real_time_factor:=50.0", "-p", f"rejoin_timeout:={rejoin_timeout}",
            "-p", "response_timeout:=1.0"))
        bs, log = graph.bs, graph.log
        frames = out / "frames.csv"
        _frames_done(out, bs, log, 1)
        # WHEN the UAV's host is cut off
        bed.cut("uav")
        # THEN the BS notices, names the node, and holds the graph
        line = log.wait_for("It holds the graph")
        assert "the UAV" in line or "uav" in line
        if cut_s is not None:
            # WHEN the link is back within rejoin_timeout, THEN it re-runs the run and ends
            # with the undisturbed bytes
            _for(cut_s)
            bed.restore("uav")
            log.wait_for("re-running run 0 from its first event")
            assert bs.wait(timeout=300) == 0, "\n".join(log.lines[-40:])
            assert frames.read_bytes() == _direct_frames(params, overrides, tmp_path / "d")
        else:
            # WHEN it stays cut beyond rejoin_timeout, THEN the documented exit code and an
            # honest summary.json naming the lost node
            assert bs.wait(timeout=300) == 4, "\n".join(log.lines[-40:])
            failure = json.loads((out / "summary.json").read_text())["failure"]
            assert failure["reason"] == "node_lost" and "uav" in failure["node"]
    assert netns.leftovers() == []


def test_a_ue_host_cut_while_a_ue_on_another_host_is_killed(
        colcon_install: Path, colcon_env: Callable[..., dict[str, str]], repo_root: Path,
        tmp_path: Path) -> None:
    overrides = {"runs": 1, "frames": 4, "events_per_frame": 300, "seed": 13}
    params = str(repo_root / "config" / "paper.yaml")
    ros_args = _ros_args(params, overrides)
    out = tmp_path / "out"
    with netns.Testbed(["ues_a", "ues_b", "uav", "bs"]) as bed:
        # GIVEN UEs 0-2 on one host, UEs 3-4 on another (paced, as above)
        graph = Graph(bed, colcon_install, ros_args, colcon_env(), out, bs_extra=(
            "-p", "real_time_factor:=50.0", "-p", "response_timeout:=1.0"),
            ue_host=lambda i: "ues_a" if i < 3 else "ues_b")
        _frames_done(out, graph.bs, graph.log, 1)
        # WHEN the first UE host is cut off and, on the other, UE 4 is killed
        bed.cut("ues_a")
        graph.nodes["ue_4"][2].send_signal(signal.SIGKILL)
        graph.log.wait_for("It holds the graph")
        # AND UE 4 is started again and the link comes back
        graph.restart("ue_4")
        _for(2.0)
        bed.restore("ues_a")
        # THEN the BS re-runs the run once every node is back, and ends with the undisturbed
        # bytes
        graph.log.wait_for("re-running run 0 from its first event")
        assert graph.bs.wait(timeout=300) == 0, "\n".join(graph.log.lines[-40:])
        assert (out / "frames.csv").read_bytes() == _direct_frames(params, overrides,
                                                                   tmp_path / "d")
        graph.stop()
    assert netns.leftovers() == []


class HostLaunch:
    """``unvail launch --nodes ...`` on one of the testbed's hosts, its output line by line."""

    def __init__(self, bed: netns.Testbed, host: str, args: list[str], install: Path,
                 domain_id: int, seed: int) -> None:
        import os
        import sys

        env = dict(os.environ)
        env.pop("ROS_DOMAIN_ID", None)   # the hosts share the one given as --domain-id
        self.proc = bed.popen(host, [
            sys.executable, "-m", "unvail.cli", "launch", *args, "--seed", str(seed),
            "--domain-id", str(domain_id), "--install-base", str(install), "--grace", "10"],
            env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
        self.lines: list[str] = []
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for raw in self.proc.stdout:
            self.lines.append(raw.decode(errors="replace").rstrip("\n"))

    def wait(self, timeout: float = 300.0) -> int:
        try:
            return self.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            raise AssertionError("the launch did not end:\n" + "\n".join(self.lines)) from None

    def text(self) -> str:
        return "\n".join(self.lines)


def test_two_hosts_each_with_unvail_launch_give_the_direct_engines_bytes(
        colcon_install: Path, ros_domain_id: int, tmp_path: Path) -> None:
    from unvail.data.convert import samples_from_bags
    from unvail.runs.runner import run_scenario
    from unvail.runs.scenarios import default_config
    from unvail_model import ExpertPolicy, scenario_from_file
    from unvail_model.samples import ARRAY_FIELDS

    out_a, out_b, bag = tmp_path / "a", tmp_path / "b", tmp_path / "bag"
    # (2 frames, about 5 s: before the BS waited for the other host's session watcher, that
    # host missed the end in 2 of about 10 such runs and ran on until Ctrl-C)
    common = ["--runs", "1", "--frames", "2"]
    with netns.Testbed(["uav", "pc"]) as bed:
        # GIVEN the UAV's host: `unvail launch --nodes uav`, started first
        a = HostLaunch(bed, "uav", ["--nodes", "uav", "--out", str(out_a), *common],
                       colcon_install, ros_domain_id, 11)
        # AND the PC: the UEs, the BS and the recorder
        b = HostLaunch(bed, "pc", ["--nodes", "ues,bs", "--bag", str(bag), "--out",
                                   str(out_b), *common], colcon_install, ros_domain_id, 11)
        # THEN both end with the BS's exit code 0
        assert b.wait() == 0, b.text()
        assert a.wait() == 0, a.text()
    assert netns.leftovers() == []
    # AND each host said what it started and what it expects elsewhere, on SUBNET discovery
    # (the testbed's environment: netns.UDP_ONLY)
    assert "launched 1 node processes" in a.text() and "uav pid" in a.text()
    assert "SUBNET discovery (the environment's)" in a.text()
    assert "expected on other hosts" in a.text() and "ue_0, ue_1, ue_2, ue_3, ue_4, bs" in \
        a.text()
    assert "bs is on the domain" in a.text()
    assert "the BS ended the session with exit code 0" in a.text()
    assert "expected on other hosts" in b.text() and ": uav; the BS waits" in b.text()
    assert "the session watchers of 1 other host(s)" in b.text()
    assert "ue_0 pid" in b.text() and "recorder pid" in b.text() and "uav pid" not in b.text()
    # AND frames.csv is the direct engine's, byte for byte; the bag converts to its data set
    scenario = scenario_from_file(default_config()).replace(runs=1, frames=2, seed=11)
    direct = tmp_path / "direct"
    run_scenario(scenario, engine="direct", policy=ExpertPolicy(), out_dir=direct,
                 bag=direct / "bag")
    assert (out_b / "frames.csv").read_bytes() == (direct / "frames.csv").read_bytes()
    assert not (out_a / "frames.csv").exists()
    got, want = samples_from_bags([bag]), samples_from_bags([direct / "bag"])
    for name in ARRAY_FIELDS:
        assert np.array_equal(np.asarray(getattr(got, name)),
                              np.asarray(getattr(want, name))), name


def test_a_host_without_the_bs_ends_with_the_bs_exit_code_or_on_ctrl_c(
        colcon_install: Path, ros_domain_id: int, tmp_path: Path) -> None:
    import re

    with netns.Testbed(["ues", "pc", "uav"]) as bed:
        # GIVEN UE 4 on one host and UEs 0-3 with the BS on another, and no UAV anywhere:
        # the BS never gets its graph
        a = HostLaunch(bed, "ues", ["--nodes", "ue_4", "--out", str(tmp_path / "a")],
                       colcon_install, ros_domain_id, 3)
        b = HostLaunch(bed, "pc", ["--nodes", "ue_0,ue_1,ue_2,ue_3,bs", "--discovery-timeout",
                                   "8", "--out", str(tmp_path / "b")], colcon_install,
                       ros_domain_id, 3)
        # THEN the BS exits 3 (the graph never became ready), and so does the UE's host, with
        # the BS's code
        assert b.wait() == 3, b.text()
        assert a.wait() == 3, a.text()
        assert "the BS ended the session with exit code 3" in a.text()
        assert "this host's nodes stopped" in a.text() and "with exit code 3" in a.text()
        # GIVEN a host that starts the UAV, and no BS on the domain now
        c = HostLaunch(bed, "uav", ["--nodes", "uav", "--out", str(tmp_path / "c")],
                       colcon_install, ros_domain_id, 3)
        deadline = time.monotonic() + 120
        while not any("uav pid" in line for line in c.lines):
            assert time.monotonic() < deadline and c.proc.poll() is None, c.text()
            time.sleep(0.05)
        pid = int(re.search(r"uav pid (\d+)", c.text()).group(1))   # type: ignore[union-attr]
        # WHEN it gets Ctrl-C (SIGINT)
        c.proc.send_signal(signal.SIGINT)
        # THEN it stops its node and exits 130
        assert c.wait() == 130, c.text()
        assert "stopping this host's nodes" in c.text()
        assert not Path(f"/proc/{pid}").exists() or \
            Path(f"/proc/{pid}/stat").read_text().split()[2] == "Z"
    assert netns.leftovers() == []
