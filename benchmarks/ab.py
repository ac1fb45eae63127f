"""The graph's speed on another revision (A) beside the working tree (B), in one run.

    python benchmarks/ab.py [--base REV] [--repeat 5] [--frames 4] [--process-frames 4]
                            [--config config/paper.yaml] [--bag]

A protocol change (a new field in every record, another check per answer) must not slow the
graph down; this measures by how much it does. ``REV`` (default ``HEAD~1``; any ``git``
revision) is exported with ``git archive`` into a temporary folder; each measurement is a child
process of this Python whose ``PYTHONPATH`` puts that tree's (or this tree's) packages first,
so both sides run with the same interpreter and the same installed dependencies. The two sides
alternate, A B A B ..., ``--repeat`` times each, and two things are measured per side:

- the in-process graph (``run_scenario(engine="graph")``: every node in one process), events/s
  of its running time (start-up excluded), with a recorder when ``--bag``;
- the separate-process graph (``unvail.system.launch``: one OS process per node, the
  colcon-built executables of that tree, as ``unvail launch``), events/s from the BS's
  ``summary.json`` (its start-up excluded).

It prints each side's median, minimum and maximum, the ratio of the medians B/A, and the median
of the ratios of each pair (B's measurement over the A measurement just before it: slow drift
of the machine cancels). The order alternates, A B B A A B ..., so neither side always runs
second. The machine may be loaded by other processes: both sides come from this run,
interleaved. Always exits 0
unless an argument is invalid or a side fails to run.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

#: Run in a child: one measurement of one side, printed as one JSON line.
CHILD = r"""
import json, sys, tempfile
from pathlib import Path
kind, config, frames, bag = sys.argv[1], Path(sys.argv[2]), int(sys.argv[3]), sys.argv[4] == "1"
from unvail_model import scenario_from_file
scenario = scenario_from_file(config).replace(runs=1, frames=frames)
with tempfile.TemporaryDirectory(prefix="unvail-ab-") as d:
    if kind == "inprocess":
        try:
            from unvail.runs.runner import run_scenario
        except ImportError:
            from unvail.experiments.runner import run_scenario  # a revision before the rooms
        r = run_scenario(scenario, engine="graph", policy="expert", isolated=True,
                         bag=Path(d) / "bag" if bag else None)
        print(json.dumps({"events_per_second": r.events_per_second, "events": r.events}))
    else:
        from unvail.system.launch import LaunchOptions, launch
        out = Path(d) / "out"
        res = launch(LaunchOptions(config=config, out=out, runs=1, frames=frames,
                                   bag=Path(d) / "bag" if bag else None, progress=False),
                     log=lambda line: None)
        s = json.loads((out / "summary.json").read_text())
        print(json.dumps({"events_per_second": s["events_per_second"], "events": s["events"],
                          "exit_code": res.exit_code}))
"""


def _export(rev: str, into: Path) -> Path:
    """``rev``'s tree exported into ``into`` (``git archive``); returns its root."""
    tree = into / "tree"
    tree.mkdir()
    archive = subprocess.run(["git", "-C", str(ROOT), "archive", "--format=tar", rev],
                             capture_output=True, check=False)
    if archive.returncode != 0:
        raise SystemExit(f"ab.py: git archive {rev} failed: "
                         f"{archive.stderr.decode(errors='replace').strip()}")
    subprocess.run(["tar", "-x", "-C", str(tree)], input=archive.stdout, check=True)
    return tree


def _pythonpath(tree: Path) -> str:
    return os.pathsep.join(str(p) for p in sorted((tree / "src").iterdir()) if p.is_dir())


def _measure(tree: Path, kind: str, config: Path, frames: int, bag: bool) -> float:
    env = {**os.environ, "PYTHONPATH": _pythonpath(tree)}
    env.pop("ROS_DOMAIN_ID", None)
    if kind == "inprocess":
        from unvail.system.dds import free_domain_id

        env["ROS_DOMAIN_ID"] = str(free_domain_id())
    done = subprocess.run([sys.executable, "-c", CHILD, kind, str(config), str(frames),
                           "1" if bag else "0"], env=env, capture_output=True, text=True,
                          cwd=tree, timeout=900, check=False)
    lines = [ln for ln in done.stdout.splitlines() if ln.startswith("{")]
    if done.returncode != 0 or not lines:
        raise SystemExit(f"ab.py: {kind} on {tree} failed (exit {done.returncode}):\n"
                         f"{done.stderr[-2000:]}")
    result = json.loads(lines[-1])
    if result.get("exit_code", 0) != 0:
        raise SystemExit(f"ab.py: the launch on {tree} exited {result['exit_code']}")
    return float(result["events_per_second"])


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--base", default="HEAD~1", help="git revision of side A (default HEAD~1)")
    p.add_argument("--repeat", type=int, default=5, help="measurements per side and kind")
    p.add_argument("--frames", type=int, default=4, help="frames of the in-process graph")
    p.add_argument("--process-frames", type=int, default=4,
                   help="frames of the separate-process graph")
    p.add_argument("--config", type=Path, default=ROOT / "config" / "paper.yaml")
    p.add_argument("--bag", action="store_true", help="record a bag on both sides")
    a = p.parse_args(argv)
    if a.repeat < 1 or a.frames < 1 or a.process_frames < 1:
        p.error("--repeat, --frames and --process-frames must be >= 1")
    config = a.config.resolve()
    with tempfile.TemporaryDirectory(prefix="unvail-ab-base-") as d:
        sides = {"A": _export(a.base, Path(d)), "B": ROOT}
        kinds = {"inprocess": a.frames, "processes": a.process_frames}
        got: dict[tuple[str, str], list[float]] = {(s, k): [] for s in sides for k in kinds}
        for i in range(a.repeat):
            for kind, frames in kinds.items():
                order = ("A", "B") if i % 2 == 0 else ("B", "A")
                for side in order:
                    tree = sides[side]
                    eps = _measure(tree, kind, config, frames, a.bag)
                    got[(side, kind)].append(eps)
                    print(f"repeat {i + 1}/{a.repeat} {kind:9s} {side}: {eps:8.0f} events/s",
                          flush=True)
    print(f"\nA = {a.base}, B = the working tree; paper scenario frames "
          f"{a.frames} (in-process) / {a.process_frames} (processes), "
          f"{'with' if a.bag else 'without'} a recorder; {a.repeat} runs each, interleaved")
    print(f"{'graph':10s} {'A median':>9s} {'(min-max)':>15s} {'B median':>9s} "
          f"{'(min-max)':>15s} {'B/A':>6s} {'pairs':>6s}")
    for kind in kinds:
        ma, mb = (statistics.median(got[(s, kind)]) for s in ("A", "B"))
        ra = f"{min(got[('A', kind)]):.0f}-{max(got[('A', kind)]):.0f}"
        rb = f"{min(got[('B', kind)]):.0f}-{max(got[('B', kind)]):.0f}"
        pairs = statistics.median(b / a for a, b in zip(got[("A", kind)], got[("B", kind)],
                                                        strict=True))
        print(f"{kind:10s} {ma:9.0f} {ra:>15s} {mb:9.0f} {rb:>15s} {mb / ma:6.3f} "
              f"{pairs:6.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
