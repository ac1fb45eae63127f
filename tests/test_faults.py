"""Faults in the separate-process graph (docs/faults.md): a node killed or stopped mid-run is
detected and named; a node that comes back makes the BS re-run the interrupted run, so the
frames equal an undisturbed run's byte for byte; one that does not gives exit code 4 and an
honest summary; a killed BS resumes after its last completed run.

Every node is its own OS process, started from the colcon-built executables as ``ros2 run``
starts them. Waits are bounded and on conditions (rows of frames.csv, lines of the BS's log).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest

from unvail.runs.runner import run_scenario
from unvail_bs.faults import EXIT_NODE_LOST
from unvail_model import ExpertPolicy, scenario_from_file

pytestmark = [pytest.mark.ros, pytest.mark.slow]

OVERRIDES = {"runs": 2, "frames": 8, "events_per_frame": 200, "seed": 7}
RESPONSE_TIMEOUT = 1.0
REJOIN_TIMEOUT = 20.0
STARTUP_S = 90.0   # seven Python processes on a loaded machine


class Graph:
    """The UE, UAV and BS processes of one test; ``close`` stops whatever still runs."""

    def __init__(self, install: Path, env: dict[str, str], params: Path, out: Path,
                 n: int = 5) -> None:
        self.install, self.env, self.out, self.n = install, env, out, n
        self.params = params
        self.overrides(OVERRIDES)
        self.logs = out.parent / f"{out.name}_logs"
        self.logs.mkdir(parents=True, exist_ok=True)
        self.ues: list[subprocess.Popen[bytes]] = []
        self.uav: subprocess.Popen[bytes] | None = None
        self.bs: subprocess.Popen[bytes] | None = None
        self.recorder: subprocess.Popen[bytes] | None = None
        self._all: list[subprocess.Popen[bytes]] = []

    def overrides(self, values: dict[str, int]) -> None:
        """The parameters every node gets (the parameter file, then ``values``)."""
        self.ros_args = ["--ros-args", "--params-file", str(self.params)]
        for k, v in values.items():
            self.ros_args += ["-p", f"{k}:={v}"]

    def _exe(self, pkg: str, name: str) -> str:
        path = self.install / pkg / "lib" / pkg / name
        assert os.access(path, os.X_OK), f"{path} missing or not executable"
        return str(path)

    def _start(self, cmd: list[str], log: str) -> subprocess.Popen[bytes]:
        with (self.logs / log).open("ab") as f:
            p = subprocess.Popen(cmd, env=self.env, stdout=f, stderr=subprocess.STDOUT)
        self._all.append(p)
        return p

    def start_ue(self, i: int) -> subprocess.Popen[bytes]:
        p = self._start([self._exe("unvail_ue", "ue_node"), *self.ros_args, "-p",
                         f"ue_id:={i}", "-r", f"__node:=ue_{i}"], f"ue_{i}.log")
        if i < len(self.ues):
            self.ues[i] = p
        else:
            self.ues.append(p)
        return p

    def start_uav(self) -> None:
        self.uav = self._start([self._exe("unvail_uav", "uav_node"), *self.ros_args, "-r",
                                "__node:=uav"], "uav.log")

    def start_recorder(self, bag: Path) -> None:
        self.recorder = self._start([self._exe("unvail", "recorder_node"), *self.ros_args, "-p",
                                     f"bag_path:={bag}"], "recorder.log")

    def start_bs(self, *extra: str) -> None:
        self.bs = self._start(
            [self._exe("unvail_bs", "bs_node"), *self.ros_args, "-p", f"output_dir:={self.out}",
             "-p", f"response_timeout:={RESPONSE_TIMEOUT}", "-p",
             f"rejoin_timeout:={REJOIN_TIMEOUT}", *extra], "bs.log")

    def start(self, *bs_args: str) -> None:
        for i in range(self.n):
            self.start_ue(i)
        self.start_uav()
        self.start_bs(*bs_args)

    def bs_log(self) -> str:
        return (self.logs / "bs.log").read_text(errors="replace")

    def rows(self) -> int:
        f = self.out / "frames.csv"
        return max(0, len(f.read_text().splitlines()) - 1) if f.exists() else 0

    def wait_bs(self, timeout: float) -> int:
        assert self.bs is not None
        try:
            return self.bs.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            pytest.fail(f"the BS did not finish in {timeout:.0f} s; its log:\n"
                        f"{self.bs_log()[-3000:]}")

    def close(self) -> None:
        for p in self._all:
            if p.poll() is None:
                p.send_signal(signal.SIGCONT)
                p.send_signal(signal.SIGINT)
        for p in self._all:
            try:
                p.wait(timeout=15)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        fastdds = Path(os.environ.get("VIRTUAL_ENV", "")) / "bin" / "fastdds"
        if fastdds.exists():
            subprocess.run([str(fastdds), "shm", "clean"], capture_output=True, check=False)


def wait_for(condition: Callable[[], bool], timeout: float, what: str,
             graph: Graph | None = None) -> None:
    """Poll ``condition`` until it holds; fail after ``timeout`` seconds naming ``what``."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if condition():
            return
        time.sleep(0.02)
    log = f"; BS log:\n{graph.bs_log()[-3000:]}" if graph is not None else ""
    pytest.fail(f"timed out after {timeout:.0f} s waiting for {what}{log}")


@pytest.fixture
def graph(colcon_install: Path, colcon_env: Callable[..., dict[str, str]], repo_root: Path,
          tmp_path: Path) -> Iterator[Graph]:
    g = Graph(colcon_install, colcon_env(transport="udp"), repo_root / "config" / "paper.yaml",
              tmp_path / "out")
    try:
        yield g
    finally:
        g.close()


@pytest.fixture(scope="module")
def undisturbed_dir(repo_root: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """frames.csv and a bag of the same runs without any fault (the direct engine: the graph
    equals it byte for byte, tests/test_graph.py and tests/test_processes.py)."""
    out = tmp_path_factory.mktemp("undisturbed")
    scenario = scenario_from_file(repo_root / "config" / "paper.yaml").replace(**OVERRIDES)
    run_scenario(scenario, engine="direct", policy=ExpertPolicy(), out_dir=out,
                 bag=out / "bag")
    return out


@pytest.fixture(scope="module")
def undisturbed(undisturbed_dir: Path) -> bytes:
    return (undisturbed_dir / "frames.csv").read_bytes()


def _summary(graph: Graph) -> dict:
    return json.loads((graph.out / "summary.json").read_text())


def _mid_run_0(graph: Graph) -> None:
    """Wait until run 0 has finished two of its frames (the graph runs, mid-run 0)."""
    wait_for(lambda: graph.rows() >= 2, STARTUP_S, "two frames of run 0", graph)
    assert graph.rows() < OVERRIDES["frames"], "run 0 ended before the fault: make it longer"


def test_ue_killed_and_restarted_run_is_rerun(graph: Graph, undisturbed: bytes,
                                              undisturbed_dir: Path) -> None:
    # GIVEN the graph running run 0, recorded by a recorder process
    bag = graph.out.parent / "bag"
    graph.start_recorder(bag)
    graph.start("-p", "extra_subscribers:=1", "-p", "recorder:=true")
    _mid_run_0(graph)
    # WHEN UE 2 is killed (-9) mid-run
    graph.ues[2].kill()
    graph.ues[2].wait()
    killed = time.monotonic()
    # THEN the BS notices within the liveliness lease / response timeout and names it
    wait_for(lambda: "holds the graph" in graph.bs_log(), 10, "the BS to hold the graph",
             graph)
    assert time.monotonic() - killed < 10
    log = graph.bs_log()
    assert "UE 2" in log and "/ue_2/alive" in log and "run 0 attempt 1 frame" in log
    # WHEN UE 2 is started again
    graph.start_ue(2)
    # THEN the BS re-runs run 0, finishes both runs and the frames are the undisturbed ones
    assert graph.wait_bs(120) == 0, graph.bs_log()[-3000:]
    assert "re-running run 0 from its first event as attempt 2" in graph.bs_log()
    assert (graph.out / "frames.csv").read_bytes() == undisturbed
    summary = _summary(graph)
    assert summary["completed"] and summary["failure"] is None
    assert [r["attempts"] for r in summary["runs"]] == [2, 1]
    assert summary["totals"]["frames"] == OVERRIDES["runs"] * OVERRIDES["frames"]
    # AND the bag holds the aborted attempt too, but its data set keeps the last attempt of
    # each run only (it equals the undisturbed run's) and says so in its provenance
    assert graph.recorder is not None
    graph.recorder.send_signal(signal.SIGINT)
    assert graph.recorder.wait(timeout=30) in (0, 130)
    from unvail.data.convert import samples_from_bags

    got, want = samples_from_bags([bag]), samples_from_bags([undisturbed_dir / "bag"])
    for name in ("queue_lengths", "ue_sectors", "active_ue", "uav_sector_before", "ue", "move",
                 "run", "frame", "event"):
        assert np.array_equal(getattr(got, name), getattr(want, name)), name
    aborted = got.provenance["sources"][0]["aborted_attempts"]
    assert aborted["runs"] == [0] and aborted["relay_dropped"] > 0


def test_uav_killed_gives_documented_failure(graph: Graph, undisturbed: bytes) -> None:
    # GIVEN the graph running run 0, with a BS that waits only 3 s for a lost node
    for i in range(graph.n):
        graph.start_ue(i)
    graph.start_uav()
    graph.start_bs("-p", "rejoin_timeout:=3.0")
    _mid_run_0(graph)
    # WHEN the UAV is killed (-9) and nothing restarts it
    assert graph.uav is not None
    graph.uav.kill()
    graph.uav.wait()
    killed = time.monotonic()
    # THEN the BS exits with the documented code within a bounded time
    code = graph.wait_bs(60)
    waited = time.monotonic() - killed
    assert code == EXIT_NODE_LOST, graph.bs_log()[-3000:]
    assert waited < 3.0 + 15, waited
    # AND the summary names the failure and counts only what really ran
    summary = _summary(graph)
    assert not summary["completed"] and summary["exit_code"] == EXIT_NODE_LOST
    failure = summary["failure"]
    assert failure["reason"] == "node_lost" and failure["node"] == "uav"
    assert failure["topic"] == "/uav/relay" and failure["run"] == 0
    (run,) = summary["runs"]
    assert run["end_reason"] == "node_lost" and run["events"] == summary["events"] > 0
    assert failure["event"] == run["events"]
    assert failure["frame"] == run["frames"] == summary["totals"]["frames"] == graph.rows()
    # AND every finished frame is there, as the undisturbed run has it
    lines = (graph.out / "frames.csv").read_bytes().splitlines(keepends=True)
    assert len(lines) == 1 + run["frames"] >= 3
    assert undisturbed.startswith(b"".join(lines))
    assert "the UAV" in graph.bs_log() and "exit code 4" in graph.bs_log()


def test_ue_stopped_then_continued(graph: Graph, undisturbed: bytes) -> None:
    # GIVEN the graph running run 0
    graph.start()
    _mid_run_0(graph)
    # WHEN UE 1 is stopped (SIGSTOP: every thread, DDS's too)
    graph.ues[1].send_signal(signal.SIGSTOP)
    # THEN the BS notices and holds the graph
    wait_for(lambda: "holds the graph" in graph.bs_log(), 10, "the BS to hold the graph",
             graph)
    # WHEN it continues
    graph.ues[1].send_signal(signal.SIGCONT)
    # THEN the interrupted run is re-run and every frame is the undisturbed one
    assert graph.wait_bs(120) == 0, graph.bs_log()[-3000:]
    assert "UE 1" in graph.bs_log()
    assert (graph.out / "frames.csv").read_bytes() == undisturbed
    assert _summary(graph)["completed"]


def test_recorder_killed_is_detected(graph: Graph, tmp_path: Path) -> None:
    # GIVEN the graph running run 0 with a recorder the BS waits for (a lost recorder does
    # not stop the lockstep: the run is long enough to outlast the liveliness lease)
    graph.overrides({**OVERRIDES, "frames": 40})
    graph.start_recorder(tmp_path / "bag")
    graph.start("-p", "extra_subscribers:=1", "-p", "recorder:=true", "-p", "rejoin_timeout:=2.0")
    _mid_run_0(graph)
    # WHEN the recorder is killed (-9) and nothing restarts it
    assert graph.recorder is not None
    graph.recorder.kill()
    graph.recorder.wait()
    # THEN the BS notices (the recorder's liveliness), names it and exits with code 4
    assert graph.wait_bs(60) == EXIT_NODE_LOST, graph.bs_log()[-3000:]
    failure = _summary(graph)["failure"]
    assert failure["node"] == "recorder" and failure["topic"] == "/recorder/alive"
    assert "the recorder" in graph.bs_log()


def test_killed_bs_resumes_after_last_completed_run(graph: Graph, undisturbed: bytes) -> None:
    # GIVEN the graph in run 1 (run 0 finished: summary.json lists it)
    graph.start()

    def in_run_1() -> bool:
        path = graph.out / "summary.json"
        return path.exists() and graph.rows() > OVERRIDES["frames"] + 1
    wait_for(in_run_1, STARTUP_S + 30, "run 1 to be under way", graph)
    # WHEN the BS is killed (-9) and started again on the same output_dir with resume
    assert graph.bs is not None
    graph.bs.kill()
    graph.bs.wait()
    assert graph.rows() < OVERRIDES["runs"] * OVERRIDES["frames"], "run 1 ended: longer run"
    graph.start_bs("-p", "resume:=true")
    # THEN it continues at run 1 and the frames are the undisturbed ones
    assert graph.wait_bs(120) == 0, graph.bs_log()[-3000:]
    assert (graph.out / "frames.csv").read_bytes() == undisturbed
    summary = _summary(graph)
    assert summary["completed"] and summary["resumed_runs"] == [0]
    assert [r["run"] for r in summary["runs"]] == [0, 1]
    assert summary["events"] == OVERRIDES["runs"] * OVERRIDES["frames"] * \
        OVERRIDES["events_per_frame"]
