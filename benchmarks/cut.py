"""How long the graph across hosts takes to recover after a host is cut off, and whether it
ends right.

    python benchmarks/cut.py [--trials 5] [--cut 3] [--host uav] [--frames 4]
                             [--events-per-frame 300] [--real-time-factor 50] [--seed 12]

Each trial builds three hosts (network namespaces on a bridge, UDP only,
``unvail.system.netns``): the UEs, the UAV and the BS, each started by its own ``unvail
launch --nodes`` (the BS's paced by ``--real-time-factor``, so that a run lasts long enough
to be cut mid-run), cuts ``--host``'s link for ``--cut`` seconds after the first frame, then
restores it. Times are read from the BS's log (its own clock, steady): from the cut to the
BS holding the graph (detection), and from the restore to the BS re-running the run
(recovery: "fault -> graph running again", as ``benchmarks/chaos.py`` counts it), and
``frames.csv`` is compared with the direct engine's. Prints one line per trial and the median
and maximum of each time. Exits 1 if a trial ended with other bytes than the direct engine's
(the outcome that must never happen), 0 otherwise; a trial that fails honestly (a non-zero
exit) is counted and shown.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def _wait_line(logs: list[tuple[object, list[str]]], text: str, deadline: float,
               procs: list[subprocess.Popen[bytes]]) -> float | None:
    """The monotonic time at which a line with ``text`` appeared in one of the logs."""
    while time.monotonic() < deadline:
        for tail, seen in logs:
            seen.extend(tail.new())   # type: ignore[attr-defined]
            if any(text in line for line in seen):
                return time.monotonic()
        if any(p.poll() is not None for p in procs):
            return None
        time.sleep(0.01)
    return None


def trial(i: int, args: argparse.Namespace, work: Path, install: Path) -> dict[str, object]:
    from unvail.system import netns
    from unvail.system.processes import LogLines

    out = {h: work / f"t{i}" / h for h in ("ues", "uav", "bs")}
    env = {k: v for k, v in os.environ.items() if k != "ROS_DOMAIN_ID"}
    common = ["--config", str(config(args, work)), "--runs", "1", "--frames", str(args.frames),
              "--seed", str(args.seed + i), "--domain-id", str(args.domain_id),
              "--install-base", str(install), "--quiet"]
    result: dict[str, object] = {"trial": i}
    with netns.Testbed(["ues", "uav", "bs"]) as bed:
        procs = {}
        for host in ("ues", "uav", "bs"):
            extra = ["--other-hosts", "2", "--real-time-factor", str(args.real_time_factor),
                     "--response-timeout", "1", "--rejoin-timeout", "30"] \
                if host == "bs" else []
            procs[host] = bed.popen(host, [
                sys.executable, "-m", "unvail.cli", "launch", "--nodes", host, *common,
                "--out", str(out[host]), *extra], env=env,
                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        bs_log = [(LogLines(out["bs"] / "logs" / "bs.log"), [])]
        deadline = time.monotonic() + 180
        plist = list(procs.values())
        frames = out["bs"] / "frames.csv"
        while not (frames.exists() and frames.read_text().count("\n") >= 2):
            if time.monotonic() > deadline or any(p.poll() is not None for p in plist):
                break
            time.sleep(0.02)
        cut_at = time.monotonic()
        bed.cut(args.host)
        held = _wait_line(bs_log, "It holds the graph", cut_at + 60, plist)
        while time.monotonic() < cut_at + args.cut:   # the cut's duration (what is tested)
            time.sleep(0.02)
        restored = time.monotonic()
        bed.restore(args.host)
        rerun = _wait_line(bs_log, "re-running run 0", restored + 120, plist)
        codes = {}
        for host, proc in procs.items():
            try:
                codes[host] = proc.wait(timeout=300)
            except subprocess.TimeoutExpired:
                proc.kill()
                codes[host] = None
        result["detected_s"] = None if held is None else round(held - cut_at, 2)
        result["recovered_s"] = None if rerun is None else round(rerun - restored, 2)
        result["codes"] = codes
    result["equal"] = frames.exists() and frames.read_bytes() == direct_bytes(args, i, work)
    return result


def config(args: argparse.Namespace, work: Path) -> Path:
    """``--config`` with ``events_per_frame`` set to ``--events-per-frame``."""
    path = work / "scenario.yaml"
    if not path.exists():
        lines = [f"    events_per_frame: {args.epf}" if line.strip().startswith(
            "events_per_frame:") else line for line in args.config.read_text().splitlines()]
        path.write_text("\n".join(lines) + "\n")
    return path


def direct_bytes(args: argparse.Namespace, i: int, work: Path) -> bytes:
    from unvail.runs.runner import run_scenario
    from unvail_model import ExpertPolicy, scenario_from_file

    s = scenario_from_file(args.config).replace(runs=1, frames=args.frames,
                                                events_per_frame=args.epf, seed=args.seed + i)
    d = work / f"direct{i}"
    run_scenario(s, engine="direct", policy=ExpertPolicy(), out_dir=d)
    return (d / "frames.csv").read_bytes()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--trials", type=int, default=5)
    p.add_argument("--cut", type=float, default=3.0, help="seconds the link is down")
    p.add_argument("--host", default="uav", choices=("ues", "uav"))
    p.add_argument("--frames", type=int, default=4)
    p.add_argument("--events-per-frame", dest="epf", type=int, default=300)
    p.add_argument("--real-time-factor", type=float, default=50.0)
    p.add_argument("--seed", type=int, default=12)
    p.add_argument("--domain-id", type=int, default=77)
    p.add_argument("--config", type=Path, default=ROOT / "config" / "paper.yaml")
    args = p.parse_args(argv)
    from unvail.system import netns
    from unvail.system.colcon import SOURCE_ROOT, cached_install

    why = netns.available()
    if why is not None:
        print(f"not measured: network namespaces: {why}")
        return 0
    install = cached_install(SOURCE_ROOT)
    wrong = 0
    rows = []
    with tempfile.TemporaryDirectory(prefix="unvail-cut-") as tmp:
        for i in range(args.trials):
            r = trial(i, args, Path(tmp), install)
            rows.append(r)
            ok = all(c == 0 for c in r["codes"].values())   # type: ignore[attr-defined]
            kind = ("ok" if r["equal"] else "WRONG") if ok else "honest failure"
            wrong += kind == "WRONG"
            print(f"trial {i}: {kind}; cut {args.host} {args.cut:g} s: held after "
                  f"{r['detected_s']} s, running again {r['recovered_s']} s after the link "
                  f"was back; exit codes {r['codes']}", flush=True)
    for key, what in (("detected_s", "cut -> graph held"),
                      ("recovered_s", "link back -> graph running again")):
        got = [float(r[key]) for r in rows if r[key] is not None]   # type: ignore[arg-type]
        if got:
            print(f"{what}: median {statistics.median(got):.2f} s, max {max(got):.2f} s "
                  f"over {len(got)} trials")
    return 1 if wrong else 0


if __name__ == "__main__":
    raise SystemExit(main())
