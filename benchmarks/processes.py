"""The separate-process graph beside the in-process graph and the direct engine, in one run,
and where an event's time goes between processes.

    python benchmarks/processes.py [--frames 3] [--direct-frames 50] [--round-trips 3000]
                                   [--repeat 3] [--config config/paper.yaml]
                                   [--telemetry-period 10] [--delays 0]

Five measurements on the same scenario (default: the paper's, expert, default telemetry):

1. the direct engine (``run_direct``, no ROS);
2. the in-process graph (``run_scenario(engine="graph")``: every node in this process);
3. the separate-process graph (``unvail.system.launch``: every node in its own process, the
   colcon-built executables, as ``unvail launch``); events/s from the BS's ``summary.json``
   (its start-up excluded);
4. lockstep round trips between two processes (this one and an echo process started by this
   script with the same QoS, executor and raw CDR publishing as the nodes): the cost of one
   cross-process hop, measured while nothing else of this benchmark runs;
5. the separate-process graph across three hosts (network namespaces on a bridge: the UEs,
   the UAV and the BS, each started by its own ``unvail launch --nodes``, UDP only), with each
   one-way delay of ``--delays`` added between the hosts (``tc`` netem). With the hops per
   event, a table of the events/s predicted for one-way latencies of 0.1, 1, 5 and 20 ms
   beside the measured ones.

Then the account: an event is a chain of messages each waiting for the one before, across
processes. The BS mirrors every UE's queue from each frame's announced arrivals
(``unvail_bs.mirror``), so it waits for X2 -> UAV and relay -> BS (2 hops, every event) and,
at a frame's first event, for poll -> UE and arrivals -> BS (2 more). The BS counts the hops
it waits for (``summary.json``: ``lockstep``); that count is the figure used here. Beside it,
the chain of the protocol before (poll + BSR on the events whose buffers could have changed,
then X2, grant, uplink, relay: 4 + 2 x that fraction, counted from a direct-engine bag of the
same run). ``/clock`` (which no node process subscribes), poses, battery, frame metrics, the
BSRs and the uplinks (checks, not waits) are not waited for. Hops per event x one-way latency
(half a round trip) is the time an event cannot go below with this protocol; the rest is the
nodes' work. Per node process: CPU per event split into its main Python thread, Fast DDS's
receive threads and its timer thread (``/proc/<pid>/task``), context switches, and the
messages it takes and publishes per event (from the same bag), so CPU per message handled.
The machine may be loaded by other processes: both sides of every ratio come from this run.
Always exits 0 unless an argument is invalid.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

PING, PONG = "/bench/ping", "/bench/pong"
#: the BS's count of the hops it waited for (summary.json ``lockstep``), by measurement
LOCKSTEP: dict[str, dict[str, int]] = {}


# -- the two-process round trip ----------------------------------------------------------------

def _qos() -> Any:
    from unvail_ros.qos import PROTOCOL_QOS

    return PROTOCOL_QOS


def echo_main(count: int) -> int:
    """The echo side: publish every ``/bench/ping`` payload back on ``/bench/pong``."""
    import rclpy
    from rclpy.experimental import EventsExecutor
    from rclpy.task import Future

    from unvail_ros import topics
    from unvail_ros.codec import raw_publish

    rclpy.init()
    node = rclpy.create_node("bench_echo")
    fma = topics.msg_class(topics.FLOAT64_MULTI_ARRAY)
    pub = node.create_publisher(fma, PONG, _qos())
    send = raw_publish(pub)
    done: Future = Future()
    seen = [0]

    def on_ping(data: bytes) -> None:
        send(data)
        seen[0] += 1
        if seen[0] >= count:
            done.set_result(True)

    node.create_subscription(fma, PING, on_ping, _qos(), raw=True)
    executor = EventsExecutor()
    executor.add_node(node)
    deadline = time.monotonic() + 120
    while not done.done() and time.monotonic() < deadline:
        executor.spin_until_future_complete(done, timeout_sec=0.25)
    time.sleep(0.2)  # let the last pong leave
    executor.shutdown()
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


def measure_round_trips(count: int, domain_id: int) -> tuple[float, str]:
    """Lockstep round trips per second between this process and an echo process."""
    import rclpy
    from rclpy.context import Context
    from rclpy.experimental import EventsExecutor
    from rclpy.signals import SignalHandlerOptions
    from rclpy.task import Future

    from unvail_ros import topics
    from unvail_ros.codec import RecordCodec, raw_publish

    env = {**os.environ, "ROS_DOMAIN_ID": str(domain_id),
           "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
    old = {k: os.environ.get(k) for k in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE")}
    os.environ.update({k: env[k] for k in old})
    warmup = 200
    echo = subprocess.Popen([sys.executable, __file__, "--echo", str(count + warmup)], env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    context = Context()
    rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
    try:
        node = rclpy.create_node("bench_ping", context=context)
        fma = topics.msg_class(topics.FLOAT64_MULTI_ARRAY)
        # an X2-sized record: the largest message of the chain
        payload = RecordCodec(topics.Record(topics.X2, topics.x2_fields(5))).encode(
            [0.0] * len(topics.x2_fields(5)))
        pub = node.create_publisher(fma, PING, _qos())
        send = raw_publish(pub)
        done: Future = Future()
        state = {"n": 0, "t0": 0.0}

        def on_pong(data: bytes) -> None:
            state["n"] += 1
            if state["n"] == warmup:
                state["t0"] = time.perf_counter()
                state["cpu0"] = time.process_time()
                state["echo0"] = _cpu_seconds(echo.pid)
            if state["n"] >= warmup + count:
                state["cpu"] = time.process_time() - state["cpu0"]
                state["echo"] = _cpu_seconds(echo.pid) - state["echo0"]
                done.set_result(time.perf_counter() - state["t0"])
                return
            send(payload)

        sub = node.create_subscription(fma, PONG, on_pong, _qos(), raw=True)
        executor = EventsExecutor(context=context)
        executor.add_node(node)
        deadline = time.monotonic() + 60
        while (pub.get_subscription_count() < 1 or sub.get_publisher_count() < 1) and \
                time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        if pub.get_subscription_count() < 1:
            return 0.0, "not measured: the echo process never matched"
        send(payload)
        while not done.done() and time.monotonic() < deadline + 60:
            executor.spin_until_future_complete(done, timeout_sec=0.25)
        executor.shutdown()
        node.destroy_node()
        if not done.done():
            return 0.0, "not measured: round trips stalled"
        seconds = done.result()
        return count / seconds, (f"CPU per round trip: echo process (take + publish) "
                                 f"{1e6 * state['echo'] / count:.0f} us, this process "
                                 f"{1e6 * state['cpu'] / count:.0f} us")
    finally:
        rclpy.try_shutdown(context=context)
        try:
            echo.wait(timeout=20)
        except subprocess.TimeoutExpired:
            echo.kill()
            echo.wait()
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


# -- the engines ---------------------------------------------------------------------------------

def measure_direct(scenario: Any, frames: int) -> tuple[int, float]:
    from unvail_model import ExpertPolicy, run_direct

    start = time.perf_counter()
    events = run_direct(scenario, ExpertPolicy(), 0, frames).events
    return events, time.perf_counter() - start


def measure_in_process(scenario: Any, frames: int, telemetry: int) -> tuple[int, float] | str:
    from unvail.runs.runner import run_scenario

    try:
        r = run_scenario(scenario, engine="graph", runs=1, frames=frames, isolated=True,
                         telemetry_period=telemetry)
    except Exception as err:  # a benchmark reports a broken graph and goes on
        return f"not measured: {type(err).__name__}: {err}"
    return r.events, r.run_time or r.wall_time


def _cpu_seconds(pid: int) -> float:
    """User + system CPU seconds of a live process (``/proc/<pid>/stat``), 0 if it is gone."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return 0.0
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _thread_cpu(pid: int) -> dict[str, float]:
    """CPU seconds of each live thread of a process, keyed ``"<kind>:<tid>"`` by kind of
    thread: ``python`` (the main thread: the executor and every callback), ``dds`` (Fast DDS's
    receive threads, ``dds.shm.*``, ``dds.udp.*``), ``events`` (``dds.ev.*``: its timers,
    woken on every reliable write), ``other``; and ``switches``, the process's context
    switches (voluntary and not)."""
    out: dict[str, float] = {}
    tick = os.sysconf("SC_CLK_TCK")
    try:
        tids = os.listdir(f"/proc/{pid}/task")
        status = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return out
    out["switches"] = float(sum(int(line.split()[1]) for line in status.splitlines()
                                if "ctxt_switches" in line))
    for tid in tids:
        try:
            stat = Path(f"/proc/{pid}/task/{tid}/stat").read_text()
        except OSError:
            continue
        name = stat[stat.index("(") + 1:stat.rindex(")")]
        fields = stat.rsplit(")", 1)[1].split()
        kind = ("python" if tid == str(pid) else "events" if name.startswith("dds.ev")
                else "dds" if name.startswith("dds.") else "other")
        out[f"{kind}:{tid}"] = (int(fields[11]) + int(fields[12])) / tick
    return out


class CpuSampler:
    """Samples every node process's CPU time at each frame line of a launch: the CPU per
    event of each node while the graph runs (start-up and shutdown excluded)."""

    def __init__(self) -> None:
        self.pids: dict[str, int] = {}
        self.samples: list[tuple[float, dict[str, float]]] = []
        self.threads: list[dict[str, dict[str, float]]] = []
        self.lines: list[str] = []

    def __call__(self, line: str) -> None:
        import re

        self.lines.append(line)
        if line.startswith("launched "):
            self.pids = {m[1]: int(m[2]) for m in re.finditer(r"(\w+) pid (\d+)", line)}
        elif re.match(r"run \d+ frame \d+:", line):
            self.samples.append((time.perf_counter(),
                                 {n: _cpu_seconds(pid) for n, pid in self.pids.items()}))
            self.threads.append({n: _thread_cpu(pid) for n, pid in self.pids.items()})

    def per_event(self, events_per_frame: int) -> tuple[dict[str, float], float] | None:
        """(CPU seconds per event of each node, wall seconds per event) between the first
        and the last frame line, or ``None`` with fewer than two."""
        if len(self.samples) < 2:
            return None
        (t0, c0), (t1, c1) = self.samples[0], self.samples[-1]
        events = events_per_frame * (len(self.samples) - 1)
        return {n: (c1[n] - c0[n]) / events for n in c0 if n in c1}, (t1 - t0) / events

    def threads_per_event(self, events_per_frame: int) -> dict[str, dict[str, float]]:
        """``_thread_cpu`` of each node per event, between the first and the last frame."""
        if len(self.threads) < 2:
            return {}
        a, b = self.threads[0], self.threads[-1]
        events = events_per_frame * (len(self.threads) - 1)
        out: dict[str, dict[str, float]] = {}
        for n in a:
            if n not in b:
                continue
            kinds = dict.fromkeys(("python", "dds", "events", "other", "switches"), 0.0)
            for key, value in b[n].items():   # threads alive at the end (new ones from 0)
                kinds[key.split(":")[0]] += (value - a[n].get(key, 0.0)) / events
            out[n] = kinds
        return out


def measure_processes(config: Path, frames: int, telemetry: int, work: Path,
                      domain_id: int, sampler: CpuSampler | None = None,
                      ) -> tuple[int, float, str] | str:
    """Events and BS wall time of a launch (``sampler``: CPU samples at each frame)."""
    from unvail.system.launch import LaunchOptions, launch

    out = work / "launch"
    log = sampler if sampler is not None else CpuSampler()
    try:
        result = launch(LaunchOptions(config=config, out=out, runs=1, frames=frames,
                                      domain_id=domain_id, telemetry_period=telemetry,
                                      progress=True), log=log)
    except Exception as err:
        return f"not measured: {type(err).__name__}: {err}"
    if result.exit_code != 0:
        return (f"not measured: the BS exited with {result.exit_code}: "
                + " | ".join(log.lines[-3:]))
    summary = json.loads((out / "summary.json").read_text())
    LOCKSTEP["one host"] = summary["lockstep"]
    return summary["events"], summary["wall_time"], "BS start-up excluded"


def measure_hosts(config: Path, frames: int, telemetry: int, work: Path, domain_id: int,
                  delay_ms: float) -> tuple[int, float, str] | str:
    """The separate-process graph across three hosts (network namespaces on a bridge,
    ``unvail.system.netns``): the UEs, the UAV and the BS each started by its own ``unvail
    launch --nodes`` on its host, UDP only, every packet between hosts delayed by
    ``delay_ms`` one way (``tc`` netem). Events and the BS's wall time from its summary."""
    from unvail.system import netns
    from unvail.system.colcon import SOURCE_ROOT, cached_install
    from unvail.system.errors import LaunchError

    why = netns.available()
    if why is not None:
        return f"not measured: network namespaces: {why}"
    install = cached_install(SOURCE_ROOT)
    env = {k: v for k, v in os.environ.items() if k != "ROS_DOMAIN_ID"}
    deadline = 120 + frames * 1000 * (0.002 + 6 * delay_ms / 1000)
    with netns.Testbed(["ues", "uav", "bs"]) as bed:
        for host in bed.hosts:
            if delay_ms:
                try:
                    bed.delay(host, delay_ms)
                except LaunchError as err:
                    return f"not measured: {err}"
        procs = {}
        for host in ("ues", "uav", "bs"):
            procs[host] = bed.popen(host, [
                sys.executable, "-m", "unvail.cli", "launch", "--nodes", host,
                "--config", str(config), "--runs", "1", "--frames", str(frames),
                "--telemetry-period", str(telemetry), "--domain-id", str(domain_id),
                "--install-base", str(install), "--out", str(work / host), "--quiet",
                *(["--other-hosts", "2"] if host == "bs" else [])],
                env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        codes = {}
        for host, proc in procs.items():
            try:
                codes[host] = proc.wait(timeout=deadline)
            except subprocess.TimeoutExpired:
                codes[host] = None
    if any(code != 0 for code in codes.values()):
        return f"not measured: exit codes {codes}"
    summary = json.loads((work / "bs" / "summary.json").read_text())
    LOCKSTEP[_hosts_name(delay_ms)] = summary["lockstep"]
    return summary["events"], summary["wall_time"], \
        f"3 namespaces, {delay_ms:g} ms one way" if delay_ms else "3 namespaces"


def node_messages(scenario: Any, per_topic: dict[str, float]) -> dict[str, tuple[float, float]]:
    """(messages taken, messages published) per event of each node process, from the
    messages per event of each topic. Counted as a launch without a recorder runs: nothing
    subscribes ``/clock``, ``/scene`` or ``/diagnostics`` then (the BS does not encode the
    last two; ``/clock`` goes to no reader), the poses and the battery are published to no
    reader but published."""
    from unvail_ros import topics

    n = scenario.ue_count
    get = per_topic.get
    out: dict[str, tuple[float, float]] = {}
    for i in range(n):
        out[f"ue_{i}"] = (get(topics.poll_topic(i), 0.0) + get(topics.grant_topic(i), 0.0),
                          get(topics.bsr_topic(i), 0.0) + get(topics.uplink_topic(i), 0.0)
                          + get(topics.ue_pose_topic(i), 0.0))
    out["uav"] = (get(topics.X2, 0.0) + sum(get(topics.uplink_topic(i), 0.0) for i in range(n)),
                  sum(get(topics.grant_topic(i), 0.0) for i in range(n)) + get(topics.RELAY, 0.0)
                  + get(topics.UAV_POSE, 0.0) + get(topics.UAV_BATTERY, 0.0))
    out["bs"] = (sum(get(topics.bsr_topic(i), 0.0) for i in range(n)) + get(topics.RELAY, 0.0),
                 sum(get(topics.poll_topic(i), 0.0) for i in range(n)) + get(topics.X2, 0.0)
                 + get(topics.FRAME_METRICS, 0.0) + get(topics.CLOCK, 0.0))
    return out


def poll_fraction(scenario: Any, frames: int, telemetry: int,
                  work: Path) -> tuple[float, float, dict[str, float]]:
    """The fraction of events on which the BS waits for a BSR (poll + BSR on the chain: a
    frame's first event, or a polled UE whose last ``next_arrival`` has passed; at the other
    telemetry events the UEs are polled for their positions but not waited for), the messages
    per event of all topics, and of each topic, counted in the direct engine's bag of the same
    run (the same messages as the graph's, tested)."""
    from mcap.reader import make_reader

    from unvail.runs.runner import run_scenario
    from unvail_ros import topics
    from unvail_ros.codec import RecordCodec

    bag = work / "bag"
    r = run_scenario(scenario, engine="direct", runs=1, frames=frames, bag=bag,
                     telemetry_period=telemetry)
    n, epf = scenario.ue_count, scenario.events_per_frame
    unpack_poll = RecordCodec(topics.Record(topics.poll_topic(0), topics.POLL_FIELDS)
                              ).unpacker(("run", "event", "time"))
    unpack_bsr = RecordCodec(topics.Record(topics.bsr_topic(0), topics.BSR_FIELDS)
                             ).unpacker(("run", "event", "next_arrival"))
    names = {topics.poll_topic(i): ("poll", i) for i in range(n)}
    names.update({topics.bsr_topic(i): ("bsr", i) for i in range(n)})
    # per UE: (run, event) -> poll time, and -> its BSR's next arrival
    polls: list[dict[tuple[float, float], float]] = [{} for _ in range(n)]
    bsrs: list[dict[tuple[float, float], float]] = [{} for _ in range(n)]
    (mcap,) = bag.glob("*.mcap")
    with open(mcap, "rb") as f:
        reader = make_reader(f)
        for _s, channel, message in reader.iter_messages(topics=sorted(names)):
            kind, i = names[channel.topic]
            if kind == "poll":
                run, event, t = unpack_poll(bytes(message.data))
                polls[i][(run, event)] = t
            else:
                run, event, na = unpack_bsr(bytes(message.data))
                bsrs[i][(run, event)] = na
        summary = reader.get_summary()
        stats = summary.statistics
        per_topic = {summary.channels[c].topic: count
                     for c, count in stats.channel_message_counts.items()}
    waited: set[tuple[float, float]] = set()
    for i in range(n):
        last_na = 0.0
        for key in sorted(polls[i]):
            if key[1] % epf == 0 or last_na < polls[i][key]:
                waited.add(key)
            last_na = bsrs[i].get(key, last_na)
    if not r.events:
        return 0.0, 0.0, {}
    return (len(waited) / r.events, stats.message_count / r.events,
            {t: c / r.events for t, c in per_topic.items()})


def _hosts_name(delay_ms: float) -> str:
    return "across 3 hosts" + (f" ({delay_ms:g} ms one way)" if delay_ms else "")


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--frames", type=int, default=3,
                        help="frames of the two graphs (default 3; CPU is sampled between "
                             "the first and the last frame)")
    parser.add_argument("--direct-frames", type=int, default=50,
                        help="frames of the direct engine (default 50)")
    parser.add_argument("--round-trips", type=int, default=3000,
                        help="round trips between two processes (default 3000)")
    parser.add_argument("--telemetry-period", type=int, default=10,
                        help="telemetry period of the graphs (default 10, the default)")
    parser.add_argument("--config", type=Path, default=None,
                        help="ROS parameter file (default: config/paper.yaml)")
    parser.add_argument("--repeat", type=int, default=3,
                        help="rounds of all measurements; the best of each counts (default 3)")
    parser.add_argument("--delays", default="0",
                        help="also across three hosts (network namespaces, one unvail launch "
                             "--nodes each), with these one-way delays in ms (tc netem) "
                             "between them, comma-separated; 'none': not (default 0; a "
                             "delay needs the kernel's sch_netem)")
    parser.add_argument("--echo", type=int, default=None, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.echo is not None:
        return echo_main(args.echo)
    for name in ("frames", "direct_frames", "round_trips", "repeat"):
        if getattr(args, name) < 1:
            parser.error(f"--{name.replace('_', '-')} must be >= 1")
    try:
        delays = [] if args.delays == "none" else [float(d) for d in args.delays.split(",")]
    except ValueError:
        parser.error(f"--delays {args.delays!r}: give milliseconds, for example 0,1, or none")
    if any(not 0 <= d <= 100 for d in delays):
        parser.error("--delays: each delay must be 0..100 ms")

    from unvail.system.dds import free_domain_id
    from unvail_model import scenario_from_file

    config = args.config or Path(__file__).resolve().parents[1] / "config" / "paper.yaml"
    scenario = scenario_from_file(config).replace(runs=1)
    tel = args.telemetry_period
    print(f"scenario {scenario.name}: {scenario.ue_count} UEs, {scenario.events_per_frame} "
          f"events/frame, expert, telemetry every {tel} events; CPython "
          f"{platform.python_version()}, {os.cpu_count()} CPUs, load average "
          f"{', '.join(f'{x:.1f}' for x in os.getloadavg())} (other processes share them)")
    periods = [tel] if tel == 0 else [tel, 0]
    cpu: tuple[dict[str, float], float] | None = None
    threads: dict[str, dict[str, float]] = {}
    best: dict[str, tuple[int, float, str]] = {}
    failures: dict[str, str] = {}

    def keep(name: str, got: tuple[int, float, str] | str) -> None:
        if isinstance(got, str):
            failures.setdefault(name, got)
        elif got[1] > 0 and (name not in best or got[0] / got[1] >
                             best[name][0] / best[name][1]):
            best[name] = got

    with tempfile.TemporaryDirectory(prefix="unvail-bench-") as tmp:
        work = Path(tmp)
        domain_id = free_domain_id()
        # Rounds interleave the measurements, so that load from other processes spreads over
        # all of them; the best round of each counts.
        for r in range(args.repeat):
            keep("direct engine", (*measure_direct(scenario, args.direct_frames), ""))
            inproc = measure_in_process(scenario, args.frames, tel)
            keep("in-process graph", inproc if isinstance(inproc, str) else (*inproc, ""))
            for period in periods:
                name = f"separate processes (telemetry {period or 'off'})"
                sampler = CpuSampler()
                got = measure_processes(config, args.frames, period, work / f"{r}-{period}",
                                        domain_id, sampler)
                keep(name, got)
                if period == tel and best.get(name) is got:
                    cpu = sampler.per_event(scenario.events_per_frame)
                    threads = sampler.threads_per_event(scenario.events_per_frame)
            for delay in delays:
                keep(_hosts_name(delay), measure_hosts(
                    config, args.frames, tel, work / f"{r}-hosts-{delay:g}", domain_id, delay))
            rate, note = measure_round_trips(args.round_trips, domain_id)
            keep("2-process round trips", (args.round_trips, args.round_trips / rate, note)
                 if rate else note)
        fraction, per_event, per_topic = poll_fraction(scenario, args.frames, tel, work)
    rows: list[tuple[str, str]] = []
    names = ["direct engine", "in-process graph",
             *(f"separate processes (telemetry {p or 'off'})" for p in periods),
             *(_hosts_name(d) for d in delays), "2-process round trips"]
    rates: dict[str, float] = {}
    for name in names:
        if name not in best:
            rows.append((name, failures.get(name, "not measured")))
            continue
        n, seconds, note = best[name]
        rates[name] = n / seconds
        unit = "round trips" if "round" in name else "events"
        rows.append((name, f"{n:>9,} {unit} in {seconds:7.3f} s = {rates[name]:>9,.0f} /s"
                           + (f" ({note})" if note else "")))
    direct = rates.get("direct engine", 0.0)
    in_rate = rates.get("in-process graph", 0.0)
    proc_rate = rates.get(f"separate processes (telemetry {tel or 'off'})", 0.0)
    rtt_rate = rates.get("2-process round trips", 0.0)
    print(f"best of {args.repeat} interleaved rounds:")
    width = max(len(n) for n, _ in rows)
    for name, text in rows:
        print(f"{name:<{width}}  {text}")
    if proc_rate and in_rate:
        print(f"ratio in-process / separate processes: {in_rate / proc_rate:.1f}x; "
              f"direct / separate processes: {direct / proc_rate:,.0f}x")
    if proc_rate and rtt_rate:
        hop_us = 1e6 / rtt_rate / 2
        counted = LOCKSTEP.get("one host", {})
        hops = counted["sequential_hops"] / counted["events"] if counted.get("events") else 0.0
        event_us = 1e6 / proc_rate
        floor_us = hops * hop_us
        print(f"\nwhere an event's time goes (separate processes, {event_us:.0f} us/event):")
        print(f"  sequential cross-process hops per event, counted by the BS: {hops:.3f} "
              f"({counted.get('sequential_hops', 0):,} over {counted.get('events', 0):,} "
              "events: X2 and relay at every event, poll and arrivals at a frame's first); "
              f"the protocol before: 4 (X2, grant, uplink, relay) + 2 (poll, BSR) on the "
              f"{100 * fraction:.0f} % of events that waited for a BSR = "
              f"{4 + 2 * fraction:.2f}")
        print(f"  one hop (half a measured round trip): {hop_us:.0f} us -> {floor_us:.0f} us "
              f"per event in hops = {100 * floor_us / event_us:.0f} % of the event; "
              f"the protocol's ceiling {1e6 / floor_us:,.0f} events/s")
        print(f"  the rest, {max(0.0, event_us - floor_us):.0f} us: the nodes' own work on "
              f"the chain and the {per_event - hops:.1f} other messages per event (of "
              f"{per_event:.1f} in the bag: /clock (no node process reads it), telemetry, "
              "frame metrics, polls of other UEs); in one process an event costs "
              + (f"{1e6 / in_rate:.0f} us in all" if in_rate else "?"))
        if cpu is not None:
            nodes, wall = cpu
            total = sum(nodes.values())
            ues = [v for k, v in nodes.items() if k.startswith("ue_")]
            print(f"  CPU of the node processes while the graph runs: {1e6 * total:.0f} us per "
                  f"event in all (BS {1e6 * nodes.get('bs', 0):.0f}, UAV "
                  f"{1e6 * nodes.get('uav', 0):.0f}, each UE {1e6 * sum(ues) / len(ues):.0f} "
                  f"on average) over {1e6 * wall:.0f} us of wall time: "
                  f"{total / wall:.2f} of the {os.cpu_count()} cores busy")
        if threads:
            handled = node_messages(scenario, per_topic)
            print("  per node and event: CPU us (main Python thread / Fast DDS receive threads "
                  "/ its timer thread), context switches, messages taken + published, CPU per "
                  "message handled:")
            for name in sorted(threads, key=lambda k: (k.startswith("ue_"), k)):
                th = threads[name]
                taken, sent = handled.get(name, (0.0, 0.0))
                total = th["python"] + th["dds"] + th["events"] + th["other"]
                per_msg = f"{1e6 * total / (taken + sent):.0f} us" if taken + sent else "-"
                print(f"    {name:<5} {1e6 * total:4.0f} us ({1e6 * th['python']:.0f} / "
                      f"{1e6 * th['dds']:.0f} / {1e6 * th['events']:.0f}), "
                      f"{th['switches']:.1f} switches, {taken:.2f} + {sent:.2f} messages, "
                      f"{per_msg} per message")
        across = rates.get(_hosts_name(0.0), 0.0)
        if across:
            print(f"\nacross hosts (3 namespaces, UDP only): {across:,.0f} events/s with no "
                  f"added delay; with a one-way latency L between hosts an event costs "
                  f"{1e6 / across:.0f} us + {hops:.2f} x L (predicted; measured where a "
                  "delay was run):")
            print("  one-way L   events/s predicted   measured   paper data set (600 000 "
                  "events)")
            for ms in sorted({0.1, 1.0, 5.0, 20.0, *(d for d in delays if d)}):
                predicted = 1 / (1 / across + hops * ms / 1000)
                got = rates.get(_hosts_name(ms))
                print(f"  {ms:6g} ms   {predicted:18,.0f}   "
                      + (f"{got:8,.0f}" if got else "       -")
                      + f"   {600_000 / (got or predicted) / 60:,.0f} min")
        print(f"  3 000 events/s needs <= {1e6 / 3000 / hop_us:.1f} hops per event at this "
              f"hop latency, and <= {1e6 / 3000 * (os.cpu_count() or 1):.0f} us of node CPU "
              f"per event on {os.cpu_count()} idle cores")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
