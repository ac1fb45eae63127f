"""`unvail launch`: the separate-process graph from one command, as a real process.

Its frames equal the direct engine's; its nodes talk UDP on the loopback only by default (no
shared memory, no socket on another address); SIGINT and SIGTERM are forwarded and leave no
process and no Fast DDS shared-memory file behind; a recorder killed mid-run leaves a bag that
the launcher recovers and every reader opens."""

from __future__ import annotations

import contextlib
import os
import re
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

import pytest

from unvail.runs.runner import run_scenario
from unvail.system.dds import shm_files, shm_files_of, shm_leftovers
from unvail_model import ExpertPolicy, scenario_from_file

pytestmark = [pytest.mark.ros, pytest.mark.slow]

SEED = 5


class Launcher:
    """``unvail launch`` as a child process, its stdout collected line by line."""

    def __init__(self, args: list[str], install: Path, domain_id: int) -> None:
        env = dict(os.environ)
        env.pop("ROS_AUTOMATIC_DISCOVERY_RANGE", None)  # the launcher sets it for its nodes
        self.shm_before = shm_files()
        self.shared_memory = "--transport" in args and \
            args[args.index("--transport") + 1] == "shm"
        self._aligned = False
        self.shm_of_nodes: set[str] = set()
        self.shm_inodes: dict[str, set[int]] = {}
        self.install, self.domain_arg = str(install), f"ROS_DOMAIN_ID={domain_id}"
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "unvail.cli", "launch", *args, "--seed", str(SEED),
             "--domain-id", str(domain_id), "--install-base", str(install), "--grace", "10"],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)
        self.lines: list[str] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.append(line.rstrip("\n"))

    def wait_for(self, pattern: str, timeout: float = 90.0) -> str:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for line in self.lines:
                if re.search(pattern, line):
                    return line
            if self.proc.poll() is not None and not self._reader.is_alive():
                break
            time.sleep(0.05)
        raise AssertionError(f"no line matching {pattern!r}; output:\n" + self.output())

    def pids(self) -> dict[str, int]:
        line = self.wait_for(r"^launched \d+ node processes")
        pids = {m[1]: int(m[2]) for m in re.finditer(r"(\w+) pid (\d+)", line)}
        if not self._aligned:
            # The launcher takes its own listing a moment after this process took
            # shm_before (its Python start-up): a file another graph's process created in
            # between is, for the launcher, not one of its nodes' to clean. Once the nodes
            # run, count such files as there before, unless this launch's processes use them.
            self._aligned = True
            now = shm_files()
            ours = shm_files_of([self.proc.pid, *pids.values()])
            self.shm_before |= {n for n in now - self.shm_before if n not in ours}
        return pids

    def note_shm(self, pids: dict[str, int]) -> None:
        """Note the shared-memory files the nodes use (other processes on this machine
        create and leave their own: only the nodes' count)."""
        used = shm_files_of(list(pids.values()))
        self.shm_of_nodes |= used
        for name in used:   # which file: a name another process re-creates later is not it
            with contextlib.suppress(FileNotFoundError):
                ino = (Path("/dev/shm") / name).stat().st_ino
                self.shm_inodes.setdefault(name, set()).add(ino)

    def shm_left(self) -> list[str]:
        """The shared-memory files the nodes used and left: unused now, and not kept by the
        launcher because another process used them when it cleaned up (port files are shared
        by every domain on the host: a process of another graph, say a chaos trial, may map
        one the nodes used, and leave it when it is killed after the launcher ended)."""
        if not self.shared_memory:   # UDP only (the default): none to leave
            assert not self.shm_of_nodes, f"a UDP-only launch's nodes mapped {self.shm_of_nodes}"
            return []
        assert self.shm_of_nodes, "the nodes used no shared memory?"
        kept: set[str] = set()
        for line in self.lines:
            if m := re.match(r"^kept \d+ new Fast DDS shared-memory files other processes "
                             r"still use: (.*)$", line):
                kept |= set(m[1].split())
        return [n for n in shm_leftovers(self.shm_before, among=self.shm_of_nodes)
                if n not in kept and self._same_file(n)]

    def _same_file(self, name: str) -> bool:
        """Whether ``name`` is still the file the nodes used (its inode): port numbers are
        shared host-wide, and a process of another graph may create a removed port file
        again after this launch ended, and leave it when it is killed."""
        try:
            ino = (Path("/dev/shm") / name).stat().st_ino
        except FileNotFoundError:
            return False
        return ino in self.shm_inodes.get(name, {ino})

    def finish(self, timeout: float = 120.0) -> int:
        try:
            code = self.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            raise AssertionError(f"the launcher did not end in {timeout:.0f} s; output:\n"
                                 + self.output()) from None
        self._reader.join(timeout=10)
        return code

    def output(self) -> str:
        return "\n".join(self.lines)

    def node_pids(self) -> set[int]:
        """Every node process the launcher said it started or restarted."""
        pids: set[int] = set()
        for line in list(self.lines):
            if line.startswith("launched "):
                pids |= {int(m[1]) for m in re.finditer(r"\w+ pid (\d+)", line)}
            pids |= {int(m[1]) for m in re.finditer(r"restarted as pid (\d+)", line)}
        return pids

    def stop_everything(self) -> None:
        """A test that failed mid-launch: stop the launcher as Ctrl-C would (it stops its
        nodes), and if it does not end, kill it and every node's process group: no node
        may outlive its test (each node leads its own group)."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        for pid in self.node_pids():
            try:   # still one of this launch's nodes (a pid is reused once it is gone)
                cmdline = Path(f"/proc/{pid}/cmdline").read_bytes()
            except OSError:
                continue
            if self.domain_arg.encode() in cmdline or self.install.encode() in cmdline:
                for kill in (os.killpg, os.kill):
                    with contextlib.suppress(ProcessLookupError, PermissionError):
                        kill(pid, signal.SIGKILL)


def _udp_addresses(pid: int) -> set[str]:
    """The local addresses of the UDP sockets process ``pid`` has open."""
    inodes = set()
    for fd in Path(f"/proc/{pid}/fd").iterdir():
        with contextlib.suppress(OSError):
            if (m := re.match(r"socket:\[(\d+)\]$", os.readlink(fd))) is not None:
                inodes.add(m[1])
    addresses = set()
    for line in Path(f"/proc/{pid}/net/udp").read_text().splitlines()[1:]:
        cols = line.split()
        if cols[9] in inodes:
            ip = bytes.fromhex(cols[1].split(":")[0])[::-1]
            addresses.add(".".join(str(b) for b in ip))
    return addresses


def _gone(pid: int) -> bool:
    """The process and its process group (each node leads its own) no longer exist."""
    for probe in (os.kill, os.killpg):
        try:
            probe(pid, 0)
        except ProcessLookupError:
            continue
        return False
    return True


@pytest.fixture
def launch(colcon_install: Path, ros_domain_id: int,
           tiny_config: Path) -> Callable[..., Launcher]:
    started: list[Launcher] = []

    def start(*args: str, config: Path = tiny_config) -> Launcher:
        launcher = Launcher(["--config", str(config), *args], colcon_install, ros_domain_id)
        started.append(launcher)
        return launcher

    yield start
    for launcher in started:  # a failed test still leaves nothing behind
        launcher.stop_everything()


def test_launch_equals_direct_engine(launch: Callable[..., Launcher], tiny_config: Path,
                                     tmp_path: Path) -> None:
    # WHEN `unvail launch` runs six frames of the paper scenario
    out = tmp_path / "launch"
    launcher = launch("--runs", "1", "--frames", "6", "--out", str(out))
    pids = launcher.pids()
    launcher.wait_for(r"^run 0 frame 0:")
    launcher.note_shm(pids)
    # THEN its nodes talk UDP on the loopback only: no Fast DDS shared memory, no socket on
    # another address (a node restarted after SIGKILL gets what is sent to its ports)
    addresses = {name: _udp_addresses(pid) for name, pid in pids.items()}
    assert all(a == {"127.0.0.1"} for a in addresses.values()), addresses
    assert launcher.shm_of_nodes == set()
    assert (out / "fastdds_profile.xml").is_file()
    assert "UDP on the loopback only" in launcher.output()
    code = launcher.finish()
    # AND it exits with the BS's code, printed one line per frame
    assert code == 0, launcher.output()
    assert sorted(pids) == sorted(["bs", "uav", *(f"ue_{i}" for i in range(5))])
    assert len([ln for ln in launcher.lines if re.match(r"run 0 frame \d+:", ln)]) == 6
    # AND its frames equal the direct engine's, byte for byte
    direct = tmp_path / "direct"
    run_scenario(scenario_from_file(tiny_config), engine="direct", runs=1, frames=6, seed=SEED,
                 policy=ExpertPolicy(), out_dir=direct)
    assert (out / "frames.csv").read_bytes() == (direct / "frames.csv").read_bytes()
    # AND nothing is left: no node process, no shared-memory file of its nodes
    assert all(_gone(pid) for pid in pids.values()), pids
    assert launcher.shm_left() == []


@pytest.mark.parametrize(("sig", "transport"), [(signal.SIGINT, "shm"), (signal.SIGTERM, "udp")],
                         ids=["SIGINT-shm", "SIGTERM-udp"])
def test_signal_is_forwarded_and_nothing_is_left(launch: Callable[..., Launcher],
                                                 tmp_path: Path, sig: int,
                                                 transport: str) -> None:
    # GIVEN a launch far from its end (with Fast DDS's shared memory, or UDP only)
    out = tmp_path / "out"
    launcher = launch("--runs", "5", "--frames", "50", "--out", str(out),
                      "--transport", transport)
    pids = launcher.pids()
    launcher.wait_for(r"^run 0 frame 1:")
    launcher.note_shm(pids)
    # WHEN the launcher gets the signal (as from Ctrl-C or `kill`)
    launcher.proc.send_signal(sig)
    code = launcher.finish(timeout=60)
    # THEN the BS stopped after its current event, with its code (130), and wrote its summary
    assert code == 130, launcher.output()
    import json

    summary = json.loads((out / "summary.json").read_text())
    assert summary["completed"] is False
    assert len((out / "frames.csv").read_text().splitlines()) >= 3  # header + 2 frames
    # AND every node and its process group is gone, and so are their shared-memory files
    assert all(_gone(pid) for pid in pids.values()), pids
    assert launcher.shm_left() == []


def _read_bag(bag: Path) -> int:
    """Messages of a closed bag, read with the mcap library's index and with rosbags."""
    from mcap.reader import make_reader
    from rosbags.highlevel import AnyReader

    (mcap,) = bag.glob("*.mcap")
    with open(mcap, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        count = sum(1 for _ in reader.iter_messages())
    assert count == summary.statistics.message_count
    with AnyReader([bag]) as rosbags_reader:
        assert sum(1 for _ in rosbags_reader.messages()) == count
    return count


def test_recorder_killed_mid_run_is_respawned_and_its_bag_recovered(
        launch: Callable[..., Launcher], tiny_config: Path, tmp_path: Path) -> None:
    # GIVEN a launch that records a bag: the recorder has flushed chunks by frame 8, and the
    # run is far from its end (the BS notices the loss before the run could end)
    out, bag = tmp_path / "out", tmp_path / "bag"
    launcher = launch("--runs", "1", "--frames", "40", "--out", str(out), "--bag", str(bag),
                      "--respawn", "--response-timeout", "3")
    pids = launcher.pids()
    launcher.wait_for(r"^run 0 frame 8:")
    launcher.note_shm(pids)
    # WHEN the recorder is killed with SIGKILL mid-run
    os.kill(pids["recorder"], signal.SIGKILL)
    code = launcher.finish()
    # THEN the launcher restarts it into a new bag and recovers the torn one: closed, indexed,
    # the torn original beside it; the BS re-runs the run, so the frames are undisturbed
    assert code == 0, launcher.output()
    log = launcher.output()
    assert re.search(r"recorder \(pid \d+\) ended with killed by SIGKILL; restarted", log), log
    assert f"recovered the torn bag {bag}" in log, log
    assert (bag / "metadata.yaml").is_file() and (bag / "bag.mcap.torn").is_file()
    assert _read_bag(bag) > 0 and _read_bag(tmp_path / "bag_1") > 0
    # AND both bags say they are one recording, named by the first bag
    from unvail.bags.files import RECORDING_KEY, bag_custom_data_of

    for b in (bag, tmp_path / "bag_1"):
        assert bag_custom_data_of(b).get(RECORDING_KEY) == str(bag), b
    direct = tmp_path / "direct"
    run_scenario(scenario_from_file(tiny_config), engine="direct", runs=1, frames=40,
                 seed=SEED, policy=ExpertPolicy(), out_dir=direct)
    assert (out / "frames.csv").read_bytes() == (direct / "frames.csv").read_bytes()
    # AND `unvail dataset` converts the recovered bag (the launcher stored the scenario in
    # it; bag_1 holds the rest of the aborted attempt and the re-run: keeping only the last
    # attempt of a run is the data set's business, not tested here)
    done = subprocess.run([sys.executable, "-m", "unvail.cli", "dataset", str(bag), "--out",
                           str(tmp_path / "d.npz"), "--quiet"],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert all(_gone(pid) for pid in [*pids.values(), *launcher.pids().values()])
    assert launcher.shm_left() == []


def test_a_node_failing_before_the_start_stops_the_launch(
        launch: Callable[..., Launcher], tiny_config: Path, tmp_path: Path) -> None:
    # GIVEN a parameter file whose section for UE 2 gives it an invalid sector
    bad = tmp_path / "bad.yaml"
    bad.write_text(tiny_config.read_text() + "ue_2:\n  ros__parameters:\n    sector: 99\n")
    launcher = launch("--runs", "1", "--frames", "2", "--out", str(tmp_path / "out"),
                      "--discovery-timeout", "120", config=bad)
    pids = launcher.pids()
    # WHEN it runs, THEN it stops at once (not after the BS's discovery timeout) with the
    # node's parameter-error code and the node's error, and leaves no process
    code = launcher.finish(timeout=60)
    assert code == 2, launcher.output()
    assert "parameter 'sector' = 99 is invalid" in launcher.output()
    assert all(_gone(pid) for pid in pids.values()), pids


def test_killed_bs_is_restarted_with_resume(launch: Callable[..., Launcher], tiny_config: Path,
                                            tmp_path: Path) -> None:
    # GIVEN a launch with --respawn in its second run (run 0 finished: summary.json has it)
    out = tmp_path / "out"
    runs, frames = 2, 30
    launcher = launch("--runs", str(runs), "--frames", str(frames), "--out", str(out),
                      "--respawn")
    pids = launcher.pids()
    launcher.wait_for(r"^run 1 frame 0:")
    launcher.note_shm(pids)
    # WHEN the BS is killed with SIGKILL mid-run
    os.kill(pids["bs"], signal.SIGKILL)
    # THEN the launcher restarts it with resume, and the launch ends with the new BS's code
    line = launcher.wait_for(r"^bs \(pid \d+\) ended with")
    match = re.fullmatch(r"bs \(pid (\d+)\) ended with killed by SIGKILL; restarted as pid "
                         r"(\d+) with resume", line)
    assert match is not None and int(match[1]) == pids["bs"], launcher.output()
    restarted = int(match[2])
    launcher.note_shm({"bs": restarted})
    code = launcher.finish()
    assert code == 0, launcher.output()
    bs_log = (out / "logs" / "bs.log").read_text()
    assert "resume: 1 finished run(s) kept" in bs_log, bs_log[-3000:]
    # AND the frames equal the direct engine's, byte for byte (run 1 was run again from its
    # first event by the resumed BS)
    direct = tmp_path / "direct"
    run_scenario(scenario_from_file(tiny_config), engine="direct", runs=runs, frames=frames,
                 seed=SEED, policy=ExpertPolicy(), out_dir=direct)
    assert (out / "frames.csv").read_bytes() == (direct / "frames.csv").read_bytes()
    import json

    summary = json.loads((out / "summary.json").read_text())
    assert summary["completed"] and summary["resumed_runs"] == [0]
    # AND nothing is left
    assert all(_gone(pid) for pid in [*pids.values(), restarted]), pids
    assert launcher.shm_left() == []


def test_a_watched_or_flown_launch_is_paced_for_a_person(tiny_config: Path,
                                                         tmp_path: Path) -> None:
    from unvail.system.errors import LaunchError
    from unvail.system.launch import LaunchOptions, node_commands, real_time_factor

    exes = {name: Path(f"/x/{name}") for name in ("ue_node", "uav_node", "bs_node",
                                                   "recorder_node", "foxglove_node")}
    scenario = scenario_from_file(tiny_config)

    def commands(**kw: object) -> dict[str, list[str]]:
        options = LaunchOptions(config=tiny_config, out=tmp_path / "out",
                                bag=tmp_path / "bag", **kw)  # type: ignore[arg-type]
        return node_commands(options, scenario, exes)

    # GIVEN nobody watching: the file's pace, no demonstration topics
    plain = commands()
    assert not any(a.startswith("real_time_factor:=") for a in plain["bs"])
    assert "demonstration:=true" not in plain["recorder"]
    # WHEN watched from Foxglove or flown by a person: paced at 10, the person's topics
    # recorded, the UAV's policy given for the node by name (the file's `uav:` section
    # would keep its own over a -p for every node)
    watched = commands(foxglove=8765)
    assert watched["bs"][-2:] == ["-p", "real_time_factor:=10.0"]
    flown = commands(policy="human", start_paused=True)
    assert "real_time_factor:=10.0" in flown["bs"] and "start_paused:=true" in flown["bs"]
    assert flown["uav"][-2:] == ["-p", "uav:policy:=human"]
    assert flown["recorder"][-2:] == ["-p", "demonstration:=true"]
    # AND --real-time-factor wins, 0 too; a negative one is refused before any node starts
    assert "real_time_factor:=0.0" in commands(foxglove=1, real_time_factor=0.0)["bs"]
    with pytest.raises(LaunchError, match=r"--real-time-factor -1 is invalid: allowed >= 0"):
        real_time_factor(LaunchOptions(config=tiny_config, out=tmp_path,
                                       real_time_factor=-1.0))


def test_parameter_rewrite_and_recording_of_every_recorder(tiny_config: Path,
                                                           tmp_path: Path) -> None:
    # GIVEN the node commands of a launch with a bag
    from unvail.system.launch import LaunchOptions, _with_parameter, node_commands

    bag = tmp_path / "bag"
    options = LaunchOptions(config=tiny_config, out=tmp_path / "out", bag=bag)
    exes = {name: Path(f"/x/{name}") for name in ("ue_node", "uav_node", "bs_node",
                                                   "recorder_node")}
    commands = node_commands(options, scenario_from_file(tiny_config), exes)
    recorder = commands["recorder"]
    # THEN the recorder names the recording (the first bag) and its bag
    i = recorder.index(f"recording:={bag}")
    assert recorder[i - 1] == "-p" and recorder[-2:] == ["-p", f"bag_path:={bag}"]
    # WHEN its bag_path is set again (a respawned recorder), wherever the argument stands
    ros_args = recorder.index("--ros-args") + 1
    moved = [*recorder[:ros_args], *recorder[-2:], *recorder[ros_args:-2]]
    for command in (recorder, moved):
        new = _with_parameter(command, "bag_path", tmp_path / "bag_1")
        # THEN only that argument changes; the recording stays the first bag
        assert new.count(f"bag_path:={tmp_path / 'bag_1'}") == 1
        assert f"bag_path:={bag}" not in new and f"recording:={bag}" in new
        assert len(new) == len(command)
    # AND a parameter not given yet is appended
    assert _with_parameter(commands["bs"], "resume", True)[-2:] == ["-p", "resume:=true"]
