"""``unvail launch``: the graph as separate OS processes, one per node, from one command.

Every node runs the colcon-built executable ``ros2 run`` would start
(``<install>/<pkg>/lib/<pkg>/<exe>``, see ``unvail.system.colcon``): the UEs, the UAV, the BS
and, with a bag, the recorder. ``launch`` (the ROS 2 launch system) is not installable here;
this module is the launcher, and it adds what a plain ``&`` loop lacks:

- isolation: ``ROS_DOMAIN_ID`` (a domain no process on this host uses, or the one asked for)
  and discovery on this host only (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``, as the tests
  set it);
- transports: UDP only by default (``--transport udp``: for the whole graph here, on the
  loopback, a Fast DDS profile in ``<out>/fastdds_profile.xml``), not Fast DDS's shared memory,
  which can leave a restarted node deaf to some writers (``unvail.system.dds.choose_transport``);
- progress: one line per finished frame, read from the BS's ``frames.csv`` as it grows;
- signals: SIGINT or SIGTERM goes to the BS first (it finishes the current event and writes
  ``summary.json``), then the other nodes are stopped; a second signal sends SIGTERM to every
  node, a third SIGKILL. The exit code is the last BS's (128 + N if it died of signal N);
  when a node fails before the graph started (the BS would wait for it until its
  ``discovery_timeout``), the launch stops at once with 2 (a node's parameter error) or 3;
- no leftovers: each node is the leader of its own process group, and a group still alive
  after a grace period is killed with SIGKILL; the nodes get SIGTERM if the launcher itself
  dies (``PR_SET_PDEATHSIG``); Fast DDS shared-memory files that the nodes created and left
  behind (a node killed with SIGKILL leaves all of its own, a clean exit some port files) are
  removed at the end, the ones a live process maps or locks are kept (``shm_leftovers``);
- respawn: a UE, UAV or recorder that dies is started again at once with the same arguments
  (the recorder into a new bag, ``<bag>_1``, ``<bag>_2``, ...), so that the BS, waiting for
  the node to rejoin, can re-run the interrupted run (the BS's side: parameters
  ``response_timeout``, ``rejoin_timeout``). A BS killed by a signal the launcher did not
  send (SIGKILL, SIGSEGV, ...) is started again with ``resume:=true``: it continues
  ``output_dir`` after its last completed run; a BS that exits (any exit code) ends the
  launch. A node that dies within ``QUICK_DEATH_S`` of its start ``RESPAWN_LIMIT`` times in a
  row is given up. Without respawn a dead node is reported and the BS decides (it exits with
  its "node lost" code after ``rejoin_timeout``);
- one recording: every recorder (the first and the respawned ones) gets
  ``recording:=<the first bag>``, which it stores in its bag's ``custom_data``, so the data
  set converter knows that ``<bag>``, ``<bag>_1``, ... are one recording;
- torn bags: the bag of a recorder that died without closing it is recovered in place
  (``unvail.bags.recover``, with the scenario in its ``custom_data``, which a torn bag lacks),
  at once when the recorder is respawned, else when the launch ends.

The executables: those of ``--install-base`` when given; else, in a checkout, a colcon build
of its ``src/`` kept in ``~/.cache/unvail/colcon/<digest of src>`` (built on first use, about
5 s, rebuilt when a file changes), so the processes run the code of this checkout, exactly as
``ros2 run`` would after ``colcon build``; else (an installed ``unvail`` without sources) the
ones ``ros2 run`` finds through a sourced ``AMENT_PREFIX_PATH``. ``python -m`` of the entry
points would skip the build but would not be what ``ros2 run`` starts.

Each node's output goes to ``<out>/logs/<node>.log``; a node that fails has its last lines
printed.
"""

from __future__ import annotations

import os
import signal
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from unvail_model.config import ScenarioConfig, scenario_from_file
from unvail_model.errors import UnvailError
from unvail_model.signals import stop_signals

from .colcon import cached_install, executable, find_sourced, install_env
from .dds import (
    TRANSPORT_VARIABLES,
    apply_settings,
    choose_discovery,
    choose_domain_id,
    choose_transport,
    clean_shm,
    shm_files,
)
from .errors import LaunchError
from .node_commands import (
    BAG_PATH,
    VIEWER_TRANSPORTS,
    LaunchOptions,
    _with_parameter,
    check_split,
    expand_nodes,
    graph_node_names,
    node_commands,
    nodes_here,
    real_time_factor,
    session_watchers,
)
from .processes import POLL_S, LogLines, NodeProcess, describe_code, stop_nodes
from .progress import FramesFollower, frame_line
from .session_watch import ENDED, GONE, SEEN

__all__ = [
    "LaunchError",
    "LaunchOptions",
    "LaunchResult",
    "NodeProcess",
    "launch",
    "node_commands",
]

#: The BS's exit code for a graph that never became ready (``unvail_bs.faults``).
EXIT_NOT_READY = 3
#: A node that dies this soon after its start, ``RESPAWN_LIMIT`` times in a row, is not
#: restarted again (it fails on its own: a bad parameter, an existing bag path).
QUICK_DEATH_S = 5.0
RESPAWN_LIMIT = 3
#: The nodes' Fast DDS profile with ``--transport udp`` for the whole graph here, in ``--out``
#: (``unvail.system.dds.UDP_LOOPBACK_PROFILE``).
TRANSPORT_PROFILE = "fastdds_profile.xml"


@dataclass
class LaunchResult:
    """How a launch ended."""

    exit_code: int
    bs_code: int | None
    domain_id: int
    frames: int = 0
    interrupted: bool = False
    deaths: list[str] = field(default_factory=list)
    respawns: int = 0
    bags: list[Path] = field(default_factory=list)
    shm_removed: int = 0
    #: new shared-memory files kept at the end because a live process (not a node of this
    #: launch: they are gone by then) still used them
    shm_kept: tuple[str, ...] = ()
    pids: dict[str, int] = field(default_factory=dict)
    #: set when a node failed before the graph started (2: its parameters; 3: otherwise)
    early_failure: int | None = None


# -- the launcher ---------------------------------------------------------------------------------

def _check_parameter_file(path: Path, overrides: dict[str, Any]) -> ScenarioConfig:
    """The scenario of ``path`` with the overrides. ``scenario_from_file`` checks the whole
    file first (``unvail_model.config.check_parameter_file``): an unknown parameter or a wrong
    type in any section of the graph's nodes is refused here, before a node starts."""
    if not path.is_file():
        raise LaunchError(f"parameter file {path} does not exist")
    return scenario_from_file(path, **overrides)


def _executables(options: LaunchOptions, log: Callable[[str], None]) -> tuple[
        dict[str, Path], dict[str, str]]:
    """The node executables and the environment they run in (see module docstring)."""
    from .colcon import EXECUTABLES, SOURCE_ROOT

    names = [n for n in EXECUTABLES if n != "foxglove_node" or options.foxglove is not None]
    if options.install_base is not None:
        install = options.install_base
        return {name: executable(install, name) for name in names}, install_env(install)
    if (SOURCE_ROOT / "unvail_bs" / "package.xml").is_file():
        install = cached_install(SOURCE_ROOT)
        return {name: executable(install, name) for name in names}, install_env(install)
    sourced = find_sourced()
    if sourced is None:
        raise LaunchError("no colcon install of the nodes found: build one with `colcon build "
                          "--base-paths src` and give it with --install-base, or source its "
                          "install/setup.bash")
    return sourced, dict(os.environ)


def launch(options: LaunchOptions, *, log: Callable[[str], None] | None = None) -> LaunchResult:
    """Run the separate-process graph until the BS exits or a signal stops it."""
    say = log or (lambda line: print(line, flush=True))
    overrides = {k: v for k, v in (("runs", options.runs), ("frames", options.frames),
                                   ("seed", options.seed)) if v is not None}
    scenario = _check_parameter_file(options.config, overrides)
    options.config = options.config.resolve()
    options.out = options.out.resolve()
    if options.bag is not None:
        options.bag = options.bag.resolve()
        if options.bag.exists():
            raise LaunchError(f"bag {options.bag} exists; give a new path (bags are never "
                              "overwritten)")
    for name, value in (("runs", options.runs), ("frames", options.frames)):
        if value is not None and value < 1:
            raise LaunchError(f"--{name} {value} is invalid: allowed >= 1")
    if options.nodes is not None:
        options.nodes = expand_nodes(options.nodes, scenario.ue_count)
    check_split(options)
    here = nodes_here(options)
    pace = real_time_factor(options)   # an invalid --real-time-factor: refused before any node
    if here is not None and options.domain_id is None and \
            not os.environ.get("ROS_DOMAIN_ID", "").strip():
        raise LaunchError("--nodes: the hosts must share a ROS domain; give the same "
                          "--domain-id N on every host (or set ROS_DOMAIN_ID)")
    domain_id, domain_from = choose_domain_id(options.domain_id, os.environ)
    discovery, discovery_phrase = choose_discovery(
        options.discovery_range, options.static_peers, os.environ, whole_graph=here is None)
    transport, transport_phrase = choose_transport(
        options.transport, discovery, os.environ, options.out.resolve() / TRANSPORT_PROFILE)
    executables, env = _executables(options, say)
    env = {**env, "ROS_DOMAIN_ID": str(domain_id), "PYTHONUNBUFFERED": "1"}
    apply_settings(env, {**discovery, **transport})
    options.out.mkdir(parents=True, exist_ok=True)
    frames_csv = options.out / "frames.csv"
    if frames_csv.exists() and "resume" not in options.bs_parameters and \
            (here is None or "bs" in here):
        frames_csv.unlink()  # a stale file would be shown as progress until the BS replaces it
    logs = options.out / "logs"
    commands = node_commands(options, scenario, executables)
    # the viewer on shared memory only when the nodes are (then UDPv4, see VIEWER_TRANSPORTS)
    shared = not any(env.get(k) for k in TRANSPORT_VARIABLES)
    viewer_env = {**VIEWER_TRANSPORTS, **env} if shared else env
    nodes = {name: NodeProcess(name, cmd, viewer_env if name == "foxglove" else env,
                               logs / f"{name}.log")
             for name, cmd in commands.items()}
    bs = nodes.get("bs")
    others = [n for n in nodes.values() if n.name not in ("bs", "recorder")]
    elsewhere = [] if here is None else [
        n for n in graph_node_names(scenario.ue_count) if n not in here]
    watcher = None if bs is not None else NodeProcess(
        "session", [sys.executable, "-m", "unvail.system.session_watch",
                    "--expect", ",".join(elsewhere)], env, logs / "session.log")
    recorder = nodes.get("recorder")
    watchers = session_watchers(options, scenario.ue_count)
    result = LaunchResult(exit_code=0, bs_code=None, domain_id=domain_id)
    if options.bag is not None:
        result.bags.append(options.bag)
    signals: list[int] = []

    def on_signal(signum: int, frame: object) -> None:
        signals.append(signum)

    shm_before = shm_files()
    follower = FramesFollower(frames_csv)
    total = scenario.runs * scenario.frames
    start = time.monotonic()
    handled = 0
    with stop_signals(on_signal):
        try:
            if watcher is not None:   # first: it must be matched when the BS ends
                watcher.start()
            for n in [*others, *([recorder] if recorder else []), *([bs] if bs else [])]:
                result.pids[n.name] = n.start()
            say(f"launched {len(nodes)} node processes on ROS_DOMAIN_ID={domain_id} "
                f"({domain_from}; {discovery_phrase}; {transport_phrase}): "
                + ", ".join(f"{k} pid {v}" for k, v in result.pids.items()))
            if elsewhere or options.recorder_elsewhere:
                expected = [*elsewhere, *(["recorder"] if options.recorder_elsewhere else [])]
                say(f"expected on other hosts, on ROS_DOMAIN_ID={domain_id}: "
                    + ", ".join(expected)
                    + (f"; the BS waits for them, and for the session watchers of {watchers} "
                       "other host(s) (discovery_timeout)" if bs is not None else
                       "; this host's nodes run until the BS ends the session (Ctrl-C: stop "
                       "them)"))
            if watcher is not None:
                say(f"logs in {logs}")
                _without_bs(watcher, nodes, options, scenario, result, signals, say)
            elif bs is not None:
                say(f"logs in {logs}; frames in {frames_csv}")
                if options.foxglove is not None:
                    say(f"Foxglove: open ws://127.0.0.1:{options.foxglove} (docs/viewers.md); "
                        "anyone who reaches the port can watch and fly")
                if pace:
                    why = "" if options.real_time_factor is not None else \
                        " for a person watching (--real-time-factor 0: as fast as it goes)"
                    say(f"paced at real_time_factor {pace:g}{why}")
                if options.start_paused:
                    say("paused before the first event: publish false on /bs/pause to start "
                        "(Foxglove's Publish panel, or ros2 topic pub --once /bs/pause "
                        "std_msgs/msg/Bool '{data: false}')")
                while True:
                    if bs.poll() is not None and not _respawn_bs(bs, options, result, say):
                        break
                    if len(signals) > handled:
                        handled = _escalate(len(signals), handled, bs, nodes, say)
                        result.interrupted = True
                    _progress(follower, result, options.progress, total, start, say)
                    for n in nodes.values():
                        if n is bs or n.stopping or n.poll() is None:
                            continue
                        given_up = not _on_death(n, options, scenario, result, say)
                        if given_up and not frames_csv.exists() and not bs.stopping:
                            # The graph never started and cannot now: do not wait for the BS's
                            # discovery_timeout.
                            say(f"{n.name} failed before the graph started; stopping the launch")
                            failed = n.poll()
                            result.early_failure = 2 if failed == 2 else EXIT_NOT_READY
                            bs.stopping = True
                            bs.signal(signal.SIGINT)
                    time.sleep(POLL_S)
                result.bs_code = bs.poll()
                _progress(follower, result, options.progress, total, start, say)
        finally:
            follower.close()
            forced = len(signals) > 2
            grace = 0.0 if forced else options.grace
            sig = signal.SIGKILL if forced else signal.SIGINT
            if bs is not None and bs.poll() is None:  # the loop was left by an exception
                stop_nodes([bs], grace, sig)
            stop_nodes([*others, *([watcher] if watcher else [])], grace, sig)
            if recorder is not None:  # last: it may still take the nodes' last messages
                stop_nodes([recorder], grace, sig)
            if recorder is not None and result.bags and result.bags[-1].is_dir() and \
                    not (result.bags[-1] / "metadata.yaml").exists():
                say(f"recorder ended with {describe_code(recorder.poll())} without closing "
                    f"its bag {result.bags[-1]}")
                _recover_quietly(result.bags[-1], scenario, options.bag, say)
            cleanup = clean_shm(shm_before)
            result.shm_removed, result.shm_kept = len(cleanup.removed), cleanup.kept
    if bs is None:
        return _ended_without_bs(result, start, say)
    code = result.bs_code
    result.exit_code = 128 - code if code is not None and code < 0 else (code or 0)
    if result.early_failure is not None:
        result.exit_code = result.early_failure
    stopped = result.interrupted or result.early_failure is not None
    if code not in (0, None) and not (stopped and code in (130, -signal.SIGINT)):
        say(f"bs ended with {describe_code(code)}; last lines of {bs.log}:\n{bs.tail()}")
    say(f"bs ended with {describe_code(code)} after {result.frames} of {total} frames "
        f"({time.monotonic() - start:.1f} s)"
        + (f"; removed {result.shm_removed} Fast DDS shared-memory files the nodes left"
           if result.shm_removed else ""))
    if result.shm_kept:
        say(f"kept {len(result.shm_kept)} new Fast DDS shared-memory files other processes "
            f"still use: {' '.join(result.shm_kept)}")
    return result


def _without_bs(watcher: NodeProcess, nodes: dict[str, NodeProcess], options: LaunchOptions,
                scenario: ScenarioConfig, result: LaunchResult, signals: list[int],
                say: Callable[[str], None]) -> None:
    """A host without the BS (``--nodes``): its nodes run until the BS, on another host, ends
    the session (``/bs/session_end``, reported by the session watcher: ``result.bs_code``) or
    a signal stops them. A node that dies is reported and, with respawn, started again: the
    BS, waiting for it to rejoin, re-runs the run. A node that refuses its parameters (exit 2)
    stops the launch at once: it would fail again."""
    lines = LogLines(watcher.log)
    while True:
        for line in lines.new():
            kind, _, rest = line.partition(" ")
            if line.startswith(ENDED):
                result.bs_code = int(line.rsplit(" ", 1)[1])
                say(f"the BS ended the session with exit code {result.bs_code}")
                return
            if kind == SEEN:
                say(f"{rest} is on the domain")
            elif kind == GONE:
                say(f"{rest} left the domain")
        if signals:
            result.interrupted = True
            say("stopping this host's nodes (signal again to force)")
            return
        if watcher.poll() is not None:
            what = f"the session watcher ended with {describe_code(watcher.poll())}"
            if not _may_restart(watcher, what, say):
                result.early_failure = EXIT_NOT_READY
                return
            say(f"{what}; restarted as pid {watcher.start()}")
        for n in nodes.values():
            if n.stopping or n.poll() is None:
                continue
            if not _on_death(n, options, scenario, result, say) and n.poll() == 2:
                say(f"{n.name} refused its parameters; stopping this host's nodes")
                result.early_failure = 2
                return
        time.sleep(POLL_S)


def _ended_without_bs(result: LaunchResult, start: float,
                      say: Callable[[str], None]) -> LaunchResult:
    """The exit code of a host without the BS: the BS's (from its session end), 130 when a
    signal stopped it first, 2 or 3 when this host failed first."""
    if result.early_failure is not None:
        result.exit_code = result.early_failure
    elif result.bs_code is not None:
        result.exit_code = result.bs_code
    elif result.interrupted:
        result.exit_code = 130
    say(f"this host's nodes stopped after {time.monotonic() - start:.1f} s with exit code "
        f"{result.exit_code}" + (f"; {len(result.deaths)} node deaths" if result.deaths else "")
        + (f"; removed {result.shm_removed} Fast DDS shared-memory files the nodes left"
           if result.shm_removed else ""))
    return result


def _progress(follower: FramesFollower, result: LaunchResult, enabled: bool, total: int,
              start: float, say: Callable[[str], None]) -> None:
    """One line per new row of frames.csv; a rewritten file (a run is re-run) is announced,
    and its rows at that moment (the finished frames the BS kept) are counted, not shown."""
    rows = follower.rows()
    if follower.replaced:
        result.frames = len(rows)
        say(f"frames.csv rewritten by the BS (a run is re-run from its first event); "
            f"{len(rows)} finished frames kept")
        return
    for row in rows:
        result.frames += 1
        if enabled:
            say(frame_line(row, result.frames, total, time.monotonic() - start))


def _escalate(count: int, handled: int, bs: NodeProcess, nodes: dict[str, NodeProcess],
              say: Callable[[str], None]) -> int:
    """React to the ``count``-th launcher signal: 1 stops the BS (after its current event),
    2 sends SIGTERM to every node, 3 or more SIGKILL."""
    if count == 1:
        say("stopping: the BS finishes the current event and writes summary.json "
            "(signal again to force)")
        bs.stopping = True
        bs.signal(signal.SIGINT)
    elif count == 2:
        say("stopping every node with SIGTERM (signal again to kill)")
        for n in nodes.values():
            n.stopping = True
            n.signal(signal.SIGTERM)
    else:
        say("killing every node (SIGKILL)")
        for n in nodes.values():
            n.stopping = True
            n.signal(signal.SIGKILL)
    return count


def _on_death(node: NodeProcess, options: LaunchOptions, scenario: ScenarioConfig,
              result: LaunchResult, say: Callable[[str], None]) -> bool:
    """A node other than the BS ended on its own: report it and, with ``respawn``, start it
    again (a recorder into a new bag, its torn bag recovered after). Returns whether it was
    restarted."""
    code = node.poll()
    what = f"{node.name} (pid {node.pid}) ended with {describe_code(code)}"
    result.deaths.append(what)
    if not options.respawn:
        node.stopping = True  # reported once; the BS decides what happens to the run
        say(f"{what}; not restarted (no --respawn); last lines of {node.log}:\n{node.tail(8)}")
        return False
    if not _may_restart(node, what, say):
        return False
    torn = None
    if node.name == "recorder" and result.bags[-1].exists():  # else: it died before creating it
        torn = result.bags[-1]
        k = len(result.bags)
        while Path(f"{options.bag}_{k}").exists():
            k += 1
        new_bag = Path(f"{options.bag}_{k}")
        node.command = _with_parameter(node.command, BAG_PATH, new_bag)
        result.bags.append(new_bag)
    pid = node.start()
    result.respawns += 1
    result.pids[node.name] = pid
    say(f"{what}; restarted as pid {pid}" + (f", recording into {result.bags[-1]}"
                                             if node.name == "recorder" else ""))
    if torn is not None and not (torn / "metadata.yaml").exists():
        _recover_quietly(torn, scenario, options.bag, say)  # after the restart: the BS waits
    return True


def _may_restart(node: NodeProcess, what: str, say: Callable[[str], None]) -> bool:
    """Whether ``node``, which just ended (``what``), may be started again: not after
    ``RESPAWN_LIMIT`` deaths in a row within ``QUICK_DEATH_S`` of a start (then it is marked
    stopping and its log's tail is shown). Kills what the node left in its process group."""
    node.signal(signal.SIGKILL)  # anything the node left in its group
    quick = time.monotonic() - node.started_at < QUICK_DEATH_S
    node.quick_deaths = node.quick_deaths + 1 if quick else 0
    if node.quick_deaths >= RESPAWN_LIMIT:
        node.stopping = True
        say(f"{what}; it died {node.quick_deaths} times within {QUICK_DEATH_S:.0f} s of its "
            f"start: not restarted again; last lines of {node.log}:\n{node.tail(8)}")
        return False
    return True


def _respawn_bs(bs: NodeProcess, options: LaunchOptions, result: LaunchResult,
                say: Callable[[str], None]) -> bool:
    """The BS ended: with ``respawn``, a BS killed by a signal that the launcher did not send
    is started again with ``resume:=true`` (it continues ``output_dir`` after its last
    completed run). Returns whether it was restarted (else the launch ends)."""
    code = bs.poll()
    if not options.respawn or bs.stopping or code is None or code >= 0:
        return False
    what = f"bs (pid {bs.pid}) ended with {describe_code(code)}"
    result.deaths.append(what)
    if not _may_restart(bs, what, say):
        _record_bs_lost(options.out, what, code)
        return False
    bs.command = _with_parameter(bs.command, "resume", True)
    pid = bs.start()
    result.respawns += 1
    result.pids[bs.name] = pid
    say(f"{what}; restarted as pid {pid} with resume")
    return True


def _record_bs_lost(out: Path, what: str, code: int) -> None:
    """The BS died again and again and is given up: say so in ``summary.json`` (the last BS
    could not), so that the run's record names the failure: reason ``bs_lost``."""
    from unvail_model.output import write_json_atomic
    from unvail_model.summary import read_summary

    path = out / "summary.json"
    try:
        summary = read_summary(path) if path.exists() else {}
    except (OSError, ValueError):
        summary = {}
    begun = summary.get("attempt_begun") or {}
    summary.update(
        completed=False, exit_code=128 - code if code < 0 else code,
        failure={"reason": "bs_lost", "node": "bs", "topic": "",
                 "run": begun.get("run", -1), "frame": -1, "event": -1, "waited": 0.0,
                 "message": f"{what}, {RESPAWN_LIMIT} times within {QUICK_DEATH_S:.0f} s of "
                            "its start: the launcher gave it up"})
    write_json_atomic(path, summary)


def _recover_quietly(bag: Path, scenario: ScenarioConfig, recording: Path | None,
                     say: Callable[[str], None]) -> None:
    """Recover the bag of a recorder that died, with the scenario the recorder stored (a torn
    bag has no custom_data: rosbag2 writes it on closing) and the recording it belongs to
    (the launch's first bag)."""
    from ..bags.files import bag_custom_data
    from ..bags.recover import recover_bag

    custom_data = bag_custom_data(scenario, engine="graph",
                                  recording=None if recording is None else str(recording))
    try:
        report = recover_bag(bag, custom_data=custom_data)
        say(f"recovered the torn bag {bag}: {report.summary_line()}")
    except UnvailError as err:
        say(f"could not recover the torn bag {bag}: {err}")
