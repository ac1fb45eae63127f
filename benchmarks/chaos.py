"""Random fault schedules on the separate-process graph: every trial must end in the
undisturbed bytes or an honest failure (issue 16).

    python benchmarks/chaos.py [--trials 5] [--faults 2:3] [--seed 0] [--runs 2] [--frames 6]
                               [--config config/paper.yaml] [--out DIR] [--load K] [--jobs 1]
                               [--deadline 480] [--domain-ids LO:HI] [--install-base DIR]
                               [--keep-bags] [--verbose]

Per trial, a fault schedule is drawn from a ``numpy`` Generator seeded by ``(seed, trial)``,
with the trial's scenario seed. ``unvail launch --respawn --bag B`` runs the graph as a child
process (the executables of a colcon build of this checkout, or ``--install-base``; a fresh
``ROS_DOMAIN_ID`` per trial), and the runner applies the faults to the node processes named
in the launcher's output ("launched ... NAME pid P", "... restarted as pid M"):

- the faults: ``kill -9``, or SIGSTOP for 0.5-6 s then SIGCONT;
- the targets: a UE, the UAV, the recorder or the BS (drawn by kind first, then the UE);
- the timing of the first fault: after a random frame line of the launcher (plus 0-0.5 s);
  of each later one, one of: ``close`` (0-3 s after the fault before), ``hold`` (right after
  the BS logs that it "holds the graph" after the fault before), ``rerun`` (right after
  the BS logs "re-running run", in the re-run's first events) or ``frame`` (1-3 frame lines
  after the fault before). After a fault of the BS (which neither holds nor re-runs) only
  ``close`` or ``frame``, and so after a SIGSTOP shorter than ``NOTICED_STOP_S``. A fault
  whose moment never comes (the launch ended first) or whose target is not running for
  ``TARGET_WAIT_S`` is counted as missed, not applied.

Each trial ends as one of:

- ``ok``: exit 0, ``frames.csv`` byte-equal to the direct engine's for the same seed, runs and
  frames, and the launch's bags (``B``, ``B_1``, ...) converting
  (``unvail.data.convert.samples_from_bags``) to the same samples as the direct engine's bag
  (every array of ``unvail_model.samples.ARRAY_FIELDS``);
- ``honest failure``: a non-zero exit, and ``summary.json`` has a ``failure`` with its
  ``reason`` and ``node`` and the launch's exit code;
- ``WRONG``: anything else: exit 0 with other bytes or another data set, a non-zero exit
  without an honest summary, or no exit within ``--deadline`` s. It must never happen.

Time to recover (fault -> graph running again), from the fault (a SIGSTOP's duration is part
of it): to the BS's last "re-running run" line before the launcher's next frame line after
the fault's hold (the BS's first "holds the graph" within ``HOLD_WINDOW_S`` of the fault: a
dead recorder does not stop the lockstep at once; and a lost node can make the BS re-run more
than once before the graph runs on); with no re-run, to that frame line (a killed BS: the
resumed BS's first frame; a fault the BS did not notice: the frame it was in).

One line per trial, then a tally (outcomes, faults by kind and target, recovery median and
maximum). ``OUT/chaos.json`` holds every trial (rewritten after each). ``--load K`` runs K busy
processes beside it for the whole run. Everything started (launchers, nodes, busy processes)
is killed at the end, also on Ctrl-C, SIGTERM or an error; Fast DDS shared-memory files left
are removed. The bags of ``ok`` trials are deleted unless ``--keep-bags``. Exits 0 iff no
trial was WRONG (130 when interrupted).
"""

from __future__ import annotations

import argparse
import contextlib
import ctypes
import json
import os
import re
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ThreadPoolExecutor, wait
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from unvail.system.processes import LogLines

REPO_ROOT = Path(__file__).resolve().parents[1]

KINDS = ("kill", "stop")
TARGET_KINDS = ("ue", "uav", "recorder", "bs")
TIMINGS = ("frame", "close", "hold", "rerun")
#: SIGSTOP lasts this long, uniformly drawn (seconds).
STOP_S = (0.5, 6.0)
#: ``close``: seconds after the fault before.
CLOSE_S = (0.0, 3.0)
#: Seconds a fault waits for its target to run (a node being restarted) before it is missed.
TARGET_WAIT_S = 10.0
#: A hold logged this soon after a fault counts as the fault's (for the time to recover).
HOLD_WINDOW_S = 5.0
#: A SIGSTOP at least this long is surely noticed (the heartbeat lease is 2 s): the BS
#: holds the graph and re-runs, so a ``hold`` or ``rerun`` timing may follow it.
NOTICED_STOP_S = 2.5
#: A trial that has not exited after this long is a hang. It must be longer than the BS's own
#: bound on one run, or an honest end would be counted as a hang: ``max_attempts`` (10)
#: attempts, each ending at worst with a node that does not answer for ``response_timeout`` +
#: ``rejoin_timeout`` (5 + 30 s), is 350 s beside the runs' own time (a trial of seed 2424
#: on a956a0b was cut at 300 s in its 10th attempt).
DEADLINE_S = 480.0
OK, HONEST, WRONG = "ok", "honest failure", "WRONG"
_POLL_S = 0.02

FRAME_LINE = re.compile(r"^run \d+ frame \d+:")
LAUNCHED_LINE = re.compile(r"^launched \d+ node processes")
RESTART_LINE = re.compile(r"^(\w+) \(pid (\d+)\) ended with (.*?); restarted as pid (\d+)")
HOLD_LINE = re.compile(r"holds the graph")
RERUN_LINE = re.compile(r"re-running run")
_BS_PATTERNS = {"hold": HOLD_LINE, "rerun": RERUN_LINE}


# -- schedules ----------------------------------------------------------------------------------

@dataclass
class Fault:
    """One fault of a schedule, and (once run) what became of it. Times are seconds since
    the trial's launcher started."""

    kind: str            # "kill" or "stop"
    target: str          # "ue_3", "uav", "recorder", "bs"
    timing: str          # "frame", "close", "hold", "rerun"
    delay: float         # seconds after the trigger
    after: int = 0       # timing "frame": frame lines after the fault before (or the start)
    stop_s: float = 0.0  # kind "stop": seconds until SIGCONT
    applied_at: float | None = None
    pid: int | None = None
    missed: str | None = None
    recovery: float | None = None

    def describe(self) -> str:
        what = "kill" if self.kind == "kill" else f"stop {self.stop_s:.1f}s"
        when = {"frame": f"@frame+{self.after}", "close": "@close", "hold": "@hold",
                "rerun": "@rerun"}[self.timing]
        return f"{what} {self.target} {when}+{self.delay:.2f}s"


@dataclass
class Plan:
    """One trial: its number, its scenario seed and its fault schedule."""

    trial: int
    seed: int
    faults: list[Fault]


def draw_plan(seed: int, trial: int, *, faults: tuple[int, int], ue_count: int,
              total_frames: int) -> Plan:
    """The trial's scenario seed and schedule, from a Generator seeded by ``(seed, trial)``;
    ``faults``: the least and most faults (inclusive)."""
    rng = np.random.default_rng([seed, trial])
    scenario_seed = int(rng.integers(0, 1000))
    count = int(rng.integers(faults[0], faults[1] + 1))
    schedule: list[Fault] = []
    for i in range(count):
        kind = KINDS[int(rng.integers(len(KINDS)))]
        target = TARGET_KINDS[int(rng.integers(len(TARGET_KINDS)))]
        if target == "ue":
            target = f"ue_{int(rng.integers(ue_count))}"
        stop_s = float(rng.uniform(*STOP_S)) if kind == "stop" else 0.0
        if i == 0:
            timing = "frame"
        elif schedule[-1].target == "bs" or (schedule[-1].kind == "stop"
                                             and schedule[-1].stop_s < NOTICED_STOP_S):
            # a BS fault neither holds the graph nor re-runs; a short stop may pass unnoticed
            timing = ("close", "frame")[int(rng.integers(2))]
        else:
            timing = TIMINGS[int(rng.integers(len(TIMINGS)))]
        after, delay = 0, 0.0
        if timing == "frame":
            after = (int(rng.integers(1, max(2, total_frames))) if i == 0
                     else int(rng.integers(1, 4)))
            delay = float(rng.uniform(0.0, 0.5))
        elif timing == "close":
            delay = float(rng.uniform(*CLOSE_S))
        elif timing == "hold":
            delay = float(rng.uniform(0.0, 0.3))
        else:
            delay = float(rng.uniform(0.0, 0.2))
        schedule.append(Fault(kind=kind, target=target, timing=timing, delay=round(delay, 3),
                              after=after, stop_s=round(stop_s, 3)))
    return Plan(trial=trial, seed=scenario_seed, faults=schedule)


# -- the undisturbed reference --------------------------------------------------------------------

@dataclass
class Reference:
    """The direct engine's ``frames.csv`` and data set for one seed."""

    seed: int
    frames_csv: bytes
    samples: Any  # unvail_model.samples.Samples


class References:
    """The direct engine's runs, computed once per distinct seed (thread-safe)."""

    def __init__(self, config: Path, runs: int, frames: int, folder: Path) -> None:
        self.config, self.runs, self.frames, self.folder = config, runs, frames, folder
        self._cache: dict[int, Reference] = {}
        self._lock = threading.Lock()

    def get(self, seed: int) -> Reference:
        with self._lock:
            if seed not in self._cache:
                self._cache[seed] = self._compute(seed)
            return self._cache[seed]

    def _compute(self, seed: int) -> Reference:
        from unvail.data.convert import samples_from_bags
        from unvail.runs.runner import run_scenario
        from unvail_model import ExpertPolicy, scenario_from_file

        out = self.folder / f"seed_{seed}"
        if out.exists():
            shutil.rmtree(out)
        run_scenario(scenario_from_file(self.config), engine="direct", runs=self.runs,
                     frames=self.frames, seed=seed, policy=ExpertPolicy(), out_dir=out,
                     bag=out / "bag")
        return Reference(seed=seed, frames_csv=(out / "frames.csv").read_bytes(),
                         samples=samples_from_bags([out / "bag"]))


# -- processes ----------------------------------------------------------------------------------

def _pdeathsig(sig: int) -> Callable[[], None] | None:
    """A ``preexec_fn``: the kernel sends ``sig`` to the child when this process dies."""
    if not sys.platform.startswith("linux"):
        return None
    prctl = ctypes.CDLL(None, use_errno=True).prctl

    def preexec() -> None:
        prctl(1, int(sig), 0, 0, 0)  # PR_SET_PDEATHSIG

    return preexec


def _proc_stat(pid: int) -> tuple[str, int] | None:
    """(state, parent pid) of a process, ``None`` if it is gone."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = text[text.rindex(")") + 2:].split()
    return fields[0], int(fields[1])


def _running_child(pid: int, parent: int) -> bool:
    """Whether ``pid`` is a live (maybe stopped) child of ``parent`` (not a zombie)."""
    stat = _proc_stat(pid)
    return stat is not None and stat[0] not in ("Z", "X") and stat[1] == parent


def _signal(pid: int, sig: int, group: bool = False) -> None:
    with contextlib.suppress(ProcessLookupError, PermissionError):
        (os.killpg if group else os.kill)(pid, sig)


def _domain_processes(domain_id: int, marker: str, since: float) -> list[int]:
    """Processes of this user with ``ROS_DOMAIN_ID=domain_id`` whose command line contains
    ``marker`` (the install base) and that started after ``since`` (seconds since boot):
    the nodes of one trial, whatever became of its launcher."""
    found = []
    ticks = os.sysconf("SC_CLK_TCK")
    want = f"ROS_DOMAIN_ID={domain_id}".encode()
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit() or int(entry.name) == os.getpid():
            continue
        try:
            if marker.encode() not in (entry / "cmdline").read_bytes():
                continue
            if want not in (entry / "environ").read_bytes().split(b"\0"):
                continue
            stat = (entry / "stat").read_text()
        except OSError:
            continue
        started = int(stat[stat.rindex(")") + 2:].split()[19]) / ticks
        if started >= since:
            found.append(int(entry.name))
    return found


def _uptime() -> float:
    return float(Path("/proc/uptime").read_text().split()[0])


def fastdds_shm_clean() -> None:
    """``fastdds shm clean`` (the venv's), as tests/test_faults.py's ``Graph.close``."""
    fastdds = Path(sys.executable).parent / "fastdds"
    if fastdds.exists():
        subprocess.run([str(fastdds), "shm", "clean"], capture_output=True, check=False,
                       timeout=60)


@contextlib.contextmanager
def busy_load(count: int) -> Iterator[list[subprocess.Popen[bytes]]]:
    """``count`` busy processes (``while True: pass``) for the length of the block."""
    procs: list[subprocess.Popen[bytes]] = []
    try:
        for _ in range(count):
            procs.append(subprocess.Popen([sys.executable, "-c", "while True: pass"],
                                          stdin=subprocess.DEVNULL, process_group=0,
                                          preexec_fn=_pdeathsig(signal.SIGKILL)))
        yield procs
    finally:
        for p in procs:
            _signal(p.pid, signal.SIGKILL, group=True)
        for p in procs:
            with contextlib.suppress(subprocess.TimeoutExpired):
                p.wait(timeout=10)


#: The runner's domain ids: above the test suite's (tests/conftest.py: 1..100), so a chaos run
#: beside ``make test`` never shares a domain with a test (both draw ids free at the moment they
#: look, and a test's id is taken only when it starts).
DEFAULT_DOMAIN_IDS = (150, 230)


class DomainIds:
    """A fresh ``ROS_DOMAIN_ID`` per trial: the next id of ``span`` (round robin) that no
    running trial holds and no process on this host uses, or with no span one no process
    uses (``unvail.system.dds.free_domain_id``)."""

    def __init__(self, span: tuple[int, int] | None = None) -> None:
        self.span = span
        self._next = 0
        self._held: set[int] = set()
        self._lock = threading.Lock()

    def acquire(self) -> int:
        from unvail.system.dds import domain_in_use, free_domain_id

        with self._lock:
            if self.span is None:
                for _ in range(200):
                    domain_id = free_domain_id()
                    if domain_id not in self._held:
                        break
                else:
                    raise RuntimeError("no free ROS domain id; give --domain-ids")
            else:
                ids = list(range(self.span[0], self.span[1] + 1))
                for k in range(len(ids)):
                    domain_id = ids[(self._next + k) % len(ids)]
                    if domain_id not in self._held and not domain_in_use(domain_id):
                        self._next = (self._next + k + 1) % len(ids)
                        break
                else:
                    raise RuntimeError(f"every ROS domain id of --domain-ids "
                                       f"{self.span[0]}:{self.span[1]} is in use")
            self._held.add(domain_id)
            return domain_id

    def release(self, domain_id: int) -> None:
        with self._lock:
            self._held.discard(domain_id)


# -- one trial ----------------------------------------------------------------------------------

@dataclass
class TrialResult:
    """What one trial did and how it ended (JSON-able with ``asdict``)."""

    trial: int
    seed: int
    domain_id: int
    faults: list[Fault]
    outcome: str = WRONG
    detail: str = ""
    exit_code: int | None = None
    failure: dict[str, Any] | None = None
    wall_s: float = 0.0
    bags: list[str] = field(default_factory=list)
    respawns: list[str] = field(default_factory=list)
    leftovers: list[int] = field(default_factory=list)
    folder: str = ""

    def line(self) -> str:
        schedule = "; ".join(f.describe() + (f" (missed: {f.missed})" if f.missed else "")
                             for f in self.faults)
        recovery = ", ".join("-" if f.recovery is None else f"{f.recovery:.1f}"
                             for f in self.faults if f.applied_at is not None)
        detail = f" [{self.detail}]" if self.detail and self.outcome != OK else ""
        return (f"trial {self.trial:3d} seed {self.seed:3d}: {schedule} -> {self.outcome}"
                f"{detail}; recover s: {recovery or '-'} ({self.wall_s:.0f} s)")


class Trial:
    """One launch under one fault schedule: start, poll until it ends, kill what is left."""

    def __init__(self, plan: Plan, *, config: Path, runs: int, frames: int, folder: Path,
                 install: Path, domain_id: int, deadline: float = DEADLINE_S,
                 extra_args: Sequence[str] = (), say: Callable[[str], None] | None = None,
                 stop: threading.Event | None = None) -> None:
        self.plan, self.folder, self.install, self.domain_id = plan, folder, install, domain_id
        self.deadline, self.say, self.stop = deadline, say, stop or threading.Event()
        self.out, self.bag = folder / "out", folder / "bag"
        self.launch_log = folder / "launch.log"
        self.command = [sys.executable, "-m", "unvail.cli", "launch", "--respawn",
                        "--config", str(config), "--bag", str(self.bag), "--runs", str(runs),
                        "--frames", str(frames), "--seed", str(plan.seed), "--out",
                        str(self.out), "--domain-id", str(domain_id), "--install-base",
                        str(install), *extra_args]
        self.proc: subprocess.Popen[bytes] | None = None
        self.t0 = 0.0
        self.boot_t0 = 0.0
        self.launch_lines: list[tuple[float, str]] = []
        self.bs_lines: list[tuple[float, str]] = []
        self.frame_times: list[float] = []
        self.pids: dict[str, int] = {}
        self.seen: set[int] = set()
        self.respawns: list[str] = []
        self.bags: list[Path] = [self.bag]
        self._conts: list[tuple[float, int]] = []  # (when, pid) of pending SIGCONTs
        self._tails: tuple[LogLines, LogLines] | None = None
        self._next = 0          # the next fault of the schedule
        self._anchor = (0.0, 0, 0)  # the fault before: (time, frame lines, bs lines)
        self._fire_at: float | None = None

    def _now(self) -> float:
        return time.monotonic() - self.t0

    def start(self) -> None:
        if self.folder.exists():
            shutil.rmtree(self.folder)
        self.folder.mkdir(parents=True)
        env = dict(os.environ)
        env.pop("ROS_AUTOMATIC_DISCOVERY_RANGE", None)  # the launcher sets it for its nodes
        env["PYTHONUNBUFFERED"] = "1"
        self.boot_t0 = _uptime() - 1.0
        with self.launch_log.open("wb") as log:
            self.proc = subprocess.Popen(self.command, stdin=subprocess.DEVNULL, stdout=log,
                                         stderr=subprocess.STDOUT, env=env, process_group=0,
                                         cwd=REPO_ROOT, preexec_fn=_pdeathsig(signal.SIGTERM))
        self.t0 = time.monotonic()
        self._tails = (LogLines(self.launch_log), LogLines(self.out / "logs" / "bs.log"))

    # -- reading ------------------------------------------------------------------------------
    def _read(self) -> None:
        assert self._tails is not None
        now = self._now()
        for line in self._tails[0].new():
            self.launch_lines.append((now, line))
            if FRAME_LINE.match(line):
                self.frame_times.append(now)
            elif LAUNCHED_LINE.match(line):
                for m in re.finditer(r"(\w+) pid (\d+)", line):
                    self.pids[m[1]] = int(m[2])
                    self.seen.add(int(m[2]))
            elif (restart := RESTART_LINE.match(line)) is not None:
                self.pids[restart[1]] = int(restart[4])
                self.seen.add(int(restart[4]))
                self.respawns.append(f"{restart[1]}: {restart[3]}")
                if (bag := re.search(r"recording into (\S+)$", line)) is not None:
                    self.bags.append(Path(bag[1]))
        for line in self._tails[1].new():
            self.bs_lines.append((now, line))

    # -- faults -------------------------------------------------------------------------------
    def _trigger(self, fault: Fault) -> float | None:
        """When the fault is due (trial seconds), ``None`` while its trigger has not come."""
        t, frames_seen, bs_seen = self._anchor
        if fault.timing == "close":
            return t + fault.delay
        if fault.timing == "frame":
            k = frames_seen + fault.after
            return self.frame_times[k - 1] + fault.delay if len(self.frame_times) >= k else None
        pattern = _BS_PATTERNS[fault.timing]
        for when, line in self.bs_lines[bs_seen:]:
            if pattern.search(line):
                return when + fault.delay
        return None

    def _apply(self, fault: Fault, now: float) -> bool:
        """Signal the fault's target; ``False`` if it is not running (yet)."""
        assert self.proc is not None
        pid = self.pids.get(fault.target)
        if pid is None or not _running_child(pid, self.proc.pid):
            return False
        if fault.kind == "kill":
            _signal(pid, signal.SIGKILL)
        else:
            _signal(pid, signal.SIGSTOP)
            self._conts.append((now + fault.stop_s, pid))
        fault.applied_at, fault.pid = round(now, 3), pid
        self._anchor = (now, len(self.frame_times), len(self.bs_lines))
        if self.say is not None:
            self.say(f"  trial {self.plan.trial} t={now:.1f}s: {fault.describe()} (pid {pid})")
        return True

    def _faults(self, now: float) -> None:
        for when, pid in [c for c in self._conts if c[0] <= now]:
            _signal(pid, signal.SIGCONT)
            self._conts.remove((when, pid))
        while self._next < len(self.plan.faults):
            fault = self.plan.faults[self._next]
            if self._fire_at is None:
                self._fire_at = self._trigger(fault)
            if self._fire_at is None or now < self._fire_at:
                return
            if not self._apply(fault, now):
                if now - self._fire_at < TARGET_WAIT_S:
                    return
                fault.missed = f"{fault.target} not running for {TARGET_WAIT_S:.0f} s"
            self._next += 1
            self._fire_at = None

    def _missed(self, why: str) -> None:
        for fault in self.plan.faults[self._next:]:
            fault.missed = why
        self._next = len(self.plan.faults)

    # -- the whole trial ----------------------------------------------------------------------
    def run(self) -> tuple[int | None, str]:
        """Run until the launcher exits; ``(exit code, "")``, or ``(None, why)`` after the
        deadline or a stop request (then everything is killed)."""
        self.start()
        assert self.proc is not None
        try:
            while True:
                self._read()
                now = self._now()
                code = self.proc.poll()
                if code is not None:
                    self._read()
                    break
                if self.stop.is_set() or now > self.deadline:
                    self._missed("the trial was stopped first")
                    if self.stop.is_set():
                        return None, "interrupted"
                    self._dump_stacks()
                    return None, f"hang: no exit within {self.deadline:.0f} s"
                self._faults(now)
                time.sleep(_POLL_S)
            self._missed("the launch ended first")
            return code, ""
        finally:
            if self.proc.poll() is None:  # a hang, a stop request or an exception
                self.kill()

    def _dump_stacks(self) -> None:
        """A hung trial: ask every node for its threads' Python stacks (SIGUSR1,
        ``unvail_ros.node_main``), which land in its log, before it is killed."""
        for pid in _domain_processes(self.domain_id, str(self.install), self.boot_t0):
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.kill(pid, signal.SIGCONT)
                os.kill(pid, signal.SIGUSR1)
        time.sleep(1.0)   # (not synchronisation: time for the dumps before the kill)

    def kill(self) -> list[int]:
        """Kill the launcher (if it still runs) and every node process of this trial (found
        by its domain id, install base and start time, so a pid reused by another process is
        never hit). Returns the nodes that were still there after the launcher had ended on
        its own (leftovers: there should be none)."""
        ended_alone = self.proc is not None and self.proc.poll() is not None
        if self.proc is not None and not ended_alone:
            _signal(self.proc.pid, signal.SIGKILL, group=True)
            with contextlib.suppress(subprocess.TimeoutExpired):
                self.proc.wait(timeout=10)
        self._conts.clear()
        ours = [pid for pid in _domain_processes(self.domain_id, str(self.install),
                                                 self.boot_t0)
                if (stat := _proc_stat(pid)) is not None and stat[0] != "Z"]
        for pid in ours:
            _signal(pid, signal.SIGCONT)
            _signal(pid, signal.SIGKILL, group=True)
            _signal(pid, signal.SIGKILL)
        end = time.monotonic() + 10.0
        while time.monotonic() < end and any(
                (stat := _proc_stat(pid)) is not None and stat[0] != "Z" for pid in ours):
            time.sleep(_POLL_S)
        return sorted(ours) if ended_alone else []

    # -- after it ended -----------------------------------------------------------------------
    def recovery_times(self) -> None:
        """Each applied fault's time to recover (see the module docstring)."""
        for fault in self.plan.faults:
            if fault.applied_at is None:
                continue
            t = fault.applied_at
            hold = next((w for w, line in self.bs_lines
                         if t <= w <= t + HOLD_WINDOW_S and HOLD_LINE.search(line)), t)
            frame = next((w for w in self.frame_times if w > hold), None)
            last = frame if frame is not None else float("inf")
            reruns = [w for w, line in self.bs_lines
                      if hold <= w < last and RERUN_LINE.search(line)]
            end = reruns[-1] if reruns else frame
            fault.recovery = None if end is None else round(end - t, 3)


def _honest(summary_path: Path, code: int) -> tuple[dict[str, Any] | None, str]:
    """The summary's failure if it names one (reason, node) for this exit code."""
    try:
        summary = json.loads(summary_path.read_text())
    except (OSError, ValueError) as err:
        return None, f"exit {code} and no readable summary.json ({err})"
    failure = summary.get("failure")
    if not isinstance(failure, dict) or not failure.get("reason") or "node" not in failure:
        return None, f"exit {code} and summary.json names no failure ({failure!r})"
    if summary.get("exit_code") != code:
        return failure, (f"exit {code} but summary.json says exit_code "
                         f"{summary.get('exit_code')!r}")
    return failure, ""


def _first_difference(a: bytes, b: bytes) -> int:
    n = min(len(a), len(b))
    return next((i for i in range(n) if a[i] != b[i]), n)


def compare_samples(got: Any, want: Any) -> str:
    """"" if every array of ``ARRAY_FIELDS`` is equal, else which one differs."""
    from unvail_model.samples import ARRAY_FIELDS

    for name in ARRAY_FIELDS:
        a, b = np.asarray(getattr(got, name)), np.asarray(getattr(want, name))
        if a.shape != b.shape:
            return f"data set field {name}: shape {a.shape} against {b.shape}"
        if not np.array_equal(a, b):
            where = int(np.argwhere(a != b)[0][0])
            return f"data set field {name} differs first at sample {where}"
    return ""


def classify(code: int | None, why: str, out: Path, bags: Sequence[Path],
             reference: Reference) -> tuple[str, str, dict[str, Any] | None]:
    """(outcome, detail, failure) of a trial that ended with ``code`` (``None``: ``why``)."""
    if code is None:
        return WRONG, why, None
    if code != 0:
        failure, problem = _honest(out / "summary.json", code)
        return (WRONG, problem, failure) if problem else (HONEST, "", failure)
    frames = out / "frames.csv"
    got = frames.read_bytes() if frames.exists() else b""
    if got != reference.frames_csv:
        return (WRONG, f"exit 0 but frames.csv differs from the direct engine's at byte "
                       f"{_first_difference(got, reference.frames_csv)}", None)
    from unvail.data.convert import samples_from_bags

    try:
        samples = samples_from_bags([b for b in bags if b.exists()])
    except Exception as err:  # any failure to convert is a wrong result of an exit 0
        return WRONG, f"exit 0 but the bags do not convert: {type(err).__name__}: {err}", None
    problem = compare_samples(samples, reference.samples)
    return (WRONG, f"exit 0 but {problem}", None) if problem else (OK, "", None)


def run_trial(plan: Plan, *, config: Path, runs: int, frames: int, folder: Path,
              install: Path, domain_id: int, reference: Reference,
              deadline: float = DEADLINE_S, extra_args: Sequence[str] = (),
              keep_bags: bool = True, say: Callable[[str], None] | None = None,
              stop: threading.Event | None = None) -> TrialResult:
    """Launch, apply the plan's faults, classify. Kills everything it started."""
    trial = Trial(plan, config=config, runs=runs, frames=frames, folder=folder,
                  install=install, domain_id=domain_id, deadline=deadline,
                  extra_args=extra_args, say=say, stop=stop)
    start = time.monotonic()
    result = TrialResult(trial=plan.trial, seed=plan.seed, domain_id=domain_id,
                         faults=plan.faults, folder=str(folder))
    try:
        code, why = trial.run()
    finally:
        result.leftovers = trial.kill()
    fastdds_shm_clean()
    result.wall_s = round(time.monotonic() - start, 1)
    result.exit_code, result.respawns = code, trial.respawns
    result.bags = [str(b) for b in trial.bags]
    trial.recovery_times()
    if why == "interrupted":
        result.outcome, result.detail = "interrupted", why
        return result
    result.outcome, result.detail, result.failure = classify(code, why, trial.out, trial.bags,
                                                             reference)
    if result.leftovers:
        result.detail += f" (left running after the launch: pids {result.leftovers})"
    if result.outcome == OK and not keep_bags:
        for bag in trial.bags:
            shutil.rmtree(bag, ignore_errors=True)
    return result


# -- the tally ----------------------------------------------------------------------------------

def tally(results: Sequence[TrialResult]) -> dict[str, Any]:
    """Outcomes, faults by kind and target, timings and recovery times."""
    outcomes = Counter(r.outcome for r in results)
    faults = [f for r in results for f in r.faults]
    applied = [f for f in faults if f.applied_at is not None]
    by_target: dict[str, dict[str, int]] = {}
    for f in faults:
        kind = "ue" if f.target.startswith("ue_") else f.target
        row = by_target.setdefault(kind, {"kill": 0, "stop": 0, "missed": 0})
        row["missed" if f.applied_at is None else f.kind] += 1
    recovery = [f.recovery for f in applied if f.recovery is not None]

    def stats(values: list[float]) -> dict[str, float | int | None]:
        return {"count": len(values),
                "median": round(statistics.median(values), 2) if values else None,
                "max": round(max(values), 2) if values else None}

    return {
        "trials": len(results),
        "outcomes": {k: outcomes.get(k, 0) for k in (OK, HONEST, WRONG)}
        | {k: v for k, v in outcomes.items() if k not in (OK, HONEST, WRONG)},
        "honest_failures": dict(Counter(
            f"{(r.failure or {}).get('reason')} ({(r.failure or {}).get('node')})"
            for r in results if r.outcome == HONEST)),
        "faults": {"drawn": len(faults), "applied": len(applied), "by_target": by_target,
                   "timings": dict(Counter(f.timing for f in applied))},
        "recovery_s": stats(recovery)
        | {kind: stats([f.recovery for f in applied if f.kind == kind
                        and f.recovery is not None]) for kind in KINDS},
    }


def tally_text(t: dict[str, Any]) -> str:
    lines = [f"{'outcome':<16}{'trials':>7}"]
    lines += [f"{k:<16}{v:>7}" for k, v in t["outcomes"].items()]
    for what, n in t["honest_failures"].items():
        lines.append(f"  {what}: {n}")
    lines.append("")
    lines.append(f"{'faults':<10}{'kill':>6}{'stop':>6}{'missed':>8}")
    for target in TARGET_KINDS:
        row = t["faults"]["by_target"].get(target, {"kill": 0, "stop": 0, "missed": 0})
        lines.append(f"{target:<10}{row['kill']:>6}{row['stop']:>6}{row['missed']:>8}")
    lines.append(f"applied {t['faults']['applied']} of {t['faults']['drawn']}; timing: "
                 + ", ".join(f"{k} {v}" for k, v in sorted(t["faults"]["timings"].items())))

    def fmt(s: dict[str, Any]) -> str:
        if not s["count"]:
            return "-"
        return f"median {s['median']:.1f} s, max {s['max']:.1f} s over {s['count']}"

    r = t["recovery_s"]
    lines.append(f"time to recover (fault -> graph running again): {fmt(r)}; "
                 f"kill: {fmt(r['kill'])}; stop: {fmt(r['stop'])}")
    return "\n".join(lines)


# -- main -----------------------------------------------------------------------------------------

def _span(text: str) -> tuple[int, int]:
    lo, _, hi = text.partition(":")
    a, b = int(lo), int(hi or lo)
    if a < 0 or b < a:
        raise argparse.ArgumentTypeError(f"{text!r}: give N or LO:HI with 0 <= LO <= HI")
    return a, b


def _write_json(path: Path, args: argparse.Namespace, results: Sequence[TrialResult]) -> None:
    from unvail_model.output import write_atomic

    data = {"arguments": {k: str(v) if isinstance(v, Path) else v
                          for k, v in vars(args).items()},
            "trials": [asdict(r) for r in results], "tally": tally(results)}
    write_atomic(path, json.dumps(data, indent=1) + "\n")


def _sigterm(signum: int, frame: object) -> None:
    raise KeyboardInterrupt


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--trials", type=int, default=5)
    p.add_argument("--faults", type=_span, default=(2, 3), help="N or LO:HI faults per trial")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--runs", type=int, default=2)
    p.add_argument("--frames", type=int, default=6)
    p.add_argument("--config", type=Path, default=REPO_ROOT / "config" / "paper.yaml")
    p.add_argument("--out", type=Path, default=None,
                   help="folder of the trials and chaos.json (default: a new temporary one); "
                        "trial folders of an earlier run there are replaced")
    p.add_argument("--load", type=int, default=0, help="busy processes beside the trials")
    p.add_argument("--jobs", type=int, default=1, help="trials at once")
    p.add_argument("--deadline", type=float, default=DEADLINE_S,
                   help="seconds a launch may take before the trial counts as a hang")
    p.add_argument("--domain-ids", type=_span, default=DEFAULT_DOMAIN_IDS,
                   help="LO:HI ROS domain ids to use, one per trial in turn (default: "
                        f"{DEFAULT_DOMAIN_IDS[0]}:{DEFAULT_DOMAIN_IDS[1]}, above the test "
                        "suite's 1..100, so chaos and make test can run at once)")
    p.add_argument("--install-base", type=Path, default=None,
                   help="colcon install of the nodes (default: a cached build of src/)")
    p.add_argument("--keep-bags", action="store_true", help="keep the bags of ok trials")
    p.add_argument("--verbose", action="store_true", help="a line per fault applied")
    args = p.parse_args(argv)
    if args.trials < 1 or args.jobs < 1 or args.runs < 1 or args.frames < 1 or args.load < 0:
        p.error("--trials, --jobs, --runs, --frames must be >= 1 and --load >= 0")

    from unvail.system.colcon import cached_install
    from unvail.system.dds import clean_shm, shm_files
    from unvail_model import scenario_from_file

    config = args.config.resolve()
    scenario = scenario_from_file(config)
    out = (args.out or Path(tempfile.mkdtemp(prefix="unvail_chaos_"))).resolve()
    out.mkdir(parents=True, exist_ok=True)
    install = (args.install_base or cached_install()).resolve()
    references = References(config, args.runs, args.frames, out / "reference")
    domains = DomainIds(args.domain_ids)
    stop = threading.Event()
    results: list[TrialResult] = []
    say = (lambda line: print(line, flush=True)) if args.verbose else None
    print(f"chaos: {args.trials} trials of {args.faults[0]}-{args.faults[1]} faults, seed "
          f"{args.seed}, {args.runs} runs x {args.frames} frames of {config.name}, load "
          f"{args.load}, jobs {args.jobs}; out {out}", flush=True)

    def one(trial: int) -> TrialResult:
        plan = draw_plan(args.seed, trial, faults=args.faults, ue_count=scenario.ue_count,
                         total_frames=args.runs * args.frames)
        reference = references.get(plan.seed)
        domain_id = domains.acquire()
        try:
            return run_trial(plan, config=config, runs=args.runs, frames=args.frames,
                             folder=out / f"trial_{trial:03d}", install=install,
                             domain_id=domain_id, reference=reference,
                             deadline=args.deadline, keep_bags=args.keep_bags, say=say,
                             stop=stop)
        finally:
            domains.release(domain_id)

    def done(result: TrialResult) -> None:
        results.append(result)
        print(result.line(), flush=True)
        _write_json(out / "chaos.json", args, sorted(results, key=lambda r: r.trial))

    shm_before = shm_files()
    previous = signal.signal(signal.SIGTERM, _sigterm)
    interrupted = False
    try:
        with busy_load(args.load):
            if args.jobs == 1:
                for trial in range(args.trials):
                    done(one(trial))
            else:
                with ThreadPoolExecutor(max_workers=args.jobs) as pool:
                    pending: set[Future[TrialResult]] = {pool.submit(one, t)
                                                         for t in range(args.trials)}
                    try:
                        while pending:
                            finished, pending = wait(pending, timeout=0.5,
                                                     return_when=FIRST_COMPLETED)
                            for f in finished:
                                done(f.result())
                    except BaseException:
                        stop.set()
                        for f in pending:
                            f.cancel()
                        raise
    except KeyboardInterrupt:
        interrupted = True
        stop.set()
        print("chaos: interrupted; every process it started is killed", flush=True)
    finally:
        signal.signal(signal.SIGTERM, previous)
        fastdds_shm_clean()
        clean_shm(shm_before)
    results.sort(key=lambda r: r.trial)
    _write_json(out / "chaos.json", args, results)
    summary = tally(results)
    print()
    print(tally_text(summary))
    print(f"trials in {out}; every trial in {out / 'chaos.json'}")
    if interrupted:
        return 130
    return 1 if summary["outcomes"][WRONG] else 0


if __name__ == "__main__":
    sys.exit(main())
