"""The separate-process graph's speed with Fast DDS's default transports (shared memory and
UDP, ``unvail launch --transport shm``) against UDP on the loopback only (``--transport udp``,
the default), side by side in one run.

    python benchmarks/transports.py [--repeat 6] [--frames 4] [--config config/paper.yaml]

Each measurement is ``unvail.system.launch`` (one OS process per node, as ``unvail launch``)
in a child process, events/s from the BS's ``summary.json`` (its start-up excluded). The two
alternate, the order reversed every other repeat; it prints each one's median and range and the
median of the pair ratios (UDP only over the default of the same repeat). Always exits 0
unless a launch fails.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

CHILD = r"""
import json, sys, tempfile
from pathlib import Path
from unvail.system.launch import LaunchOptions, launch
with tempfile.TemporaryDirectory(prefix="unvail-transports-") as d:
    out = Path(d) / "out"
    res = launch(LaunchOptions(config=Path(sys.argv[1]), out=out, runs=1,
                               frames=int(sys.argv[2]), progress=False,
                               transport=sys.argv[3]), log=lambda line: None)
    s = json.loads((out / "summary.json").read_text())
    print(json.dumps({"events_per_second": s["events_per_second"], "exit_code": res.exit_code}))
"""
KINDS = {"shm": "shm", "udp": "udp"}


def _measure(kind: str, config: Path, frames: int) -> float:
    env = dict(os.environ)
    env.pop("ROS_DOMAIN_ID", None)
    done = subprocess.run([sys.executable, "-c", CHILD, str(config), str(frames), KINDS[kind]],
                          env=env,
                          capture_output=True, text=True, timeout=900, check=False)
    lines = [ln for ln in done.stdout.splitlines() if ln.startswith("{")]
    if done.returncode != 0 or not lines or json.loads(lines[-1])["exit_code"] != 0:
        raise SystemExit(f"transports.py: the {kind} launch failed (exit {done.returncode}):\n"
                         f"{done.stderr[-2000:]}")
    return float(json.loads(lines[-1])["events_per_second"])


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--repeat", type=int, default=6)
    p.add_argument("--frames", type=int, default=4)
    p.add_argument("--config", type=Path, default=ROOT / "config" / "paper.yaml")
    a = p.parse_args(argv)
    if a.repeat < 1 or a.frames < 1:
        p.error("--repeat and --frames must be >= 1")
    got: dict[str, list[float]] = {k: [] for k in KINDS}
    for i in range(a.repeat):
        for kind in (list(KINDS) if i % 2 == 0 else list(reversed(KINDS))):
            got[kind].append(_measure(kind, a.config.resolve(), a.frames))
            print(f"repeat {i + 1}/{a.repeat} {kind:9s} {got[kind][-1]:8.0f} events/s",
                  flush=True)
    print(f"\nseparate-process graph, {a.config.name}, {a.frames} frames, {a.repeat} runs "
          "each, interleaved")
    for kind, values in got.items():
        print(f"{kind:9s} median {statistics.median(values):8.0f} "
              f"({min(values):.0f}-{max(values):.0f})")
    pairs = statistics.median(u / d for d, u in zip(got["shm"], got["udp"], strict=True))
    print(f"udp / shm, median of pair ratios: {pairs:.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
