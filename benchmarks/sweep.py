"""A sweep's wall time on one process and on the local pool, side by side, from one run.

    python benchmarks/sweep.py [--loads 0.5:1.5:0.25] [--seeds 8] [--frames 20] [--workers N]
                               [--policies expert,max_queue,proportional_fair] [--repeat 2]
                               [--ray]

Runs the same grid (the paper's rates, one permutation and the two new-rates vectors, times
the loads) with ``SerialBackend`` and ``LocalBackend`` (every CPU by default), alternating the
two ``--repeat`` times (the best of each counts, so both sides see the same drift of the
machine's load), checks that they wrote the same ``results.csv`` byte for byte, and prints
both wall times and their ratio. It also prints the CPU time the cells got (``walls.csv``)
per second of wall time on each side, and the load average: on a machine other processes
share, a worker gets less than a core, and the speed-up is the ratio of the CPU the machine
gave each side. With ``--ray``, also a local Ray instance (its start-up printed apart).
Target (issue 12): the local pool at least 1.8x faster than serial on 2 cores. Always exits 0.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

from unvail.runs.scenarios import default_config
from unvail.sweeps.backends import LocalBackend, RayBackend, SerialBackend, available_cpus
from unvail.sweeps.sweep import build_spec, run_sweep

TARGET = 1.8


def _cells(out: Path, column: int) -> float:
    """The sum of one column of ``walls.csv`` (1: wall time, 2: CPU time of the cells)."""
    lines = (out / "walls.csv").read_text().splitlines()[1:]
    return sum(float(line.split(",")[column]) for line in lines)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--config", type=Path, default=None)
    p.add_argument("--loads", default="0.5:1.5:0.25")
    p.add_argument("--seeds", type=int, default=8)
    p.add_argument("--frames", type=int, default=20)
    p.add_argument("--workers", type=int, default=None)
    p.add_argument("--policies", default="expert,max_queue,proportional_fair")
    p.add_argument("--repeat", type=int, default=2, help="alternated repeats (best counts)")
    p.add_argument("--ray", action="store_true", help="also time a local Ray instance")
    args = p.parse_args()
    spec = build_spec(config=args.config or default_config(), loads=args.loads,
                      permutations=1, policies=args.policies, seeds=args.seeds,
                      frames=args.frames)
    workers = args.workers or available_cpus()
    cells = len(spec.cells())
    events = cells * len(spec.policies) * len(spec.runs) * spec.frames * \
        spec.scenario.events_per_frame
    print(f"grid: {cells} cells x {len(spec.policies)} policies x {len(spec.runs)} runs x "
          f"{spec.frames} frames = {events:,} events; {workers} worker(s); load average "
          f"before: {', '.join(f'{x:.1f}' for x in os.getloadavg())} on {os.cpu_count()} CPUs")
    with tempfile.TemporaryDirectory(prefix="unvail-bench-sweep-") as tmp:
        root = Path(tmp)
        walls: dict[str, list[float]] = {"serial": [], "local": []}
        cpus: dict[str, list[float]] = {"serial": [], "local": []}
        for rep in range(args.repeat):   # alternated, so both sides see the same load drift
            for name, backend in (("serial", SerialBackend()), ("local", LocalBackend(workers))):
                out = root / f"{name}{rep}"
                t = time.perf_counter()
                run_sweep(spec, out, backend=backend, progress=False, report=False)
                walls[name].append(time.perf_counter() - t)
                cpus[name].append(_cells(out, 2))
        same = all((root / f"serial{r}" / "results.csv").read_bytes()
                   == (root / f"local{r}" / "results.csv").read_bytes()
                   for r in range(args.repeat))
        serial, local = min(walls["serial"]), min(walls["local"])
        cs, cl = min(cpus["serial"]), min(cpus["local"])
        print(f"serial (one process):      {serial:8.2f} s wall (best of {args.repeat}: "
              + ", ".join(f"{w:.2f}" for w in walls["serial"]) + f"); cells' CPU {cs:.2f} s, "
              f"i.e. {cs / serial:.2f} CPU per second of wall")
        print(f"local pool ({workers} processes): {local:8.2f} s wall (best of {args.repeat}: "
              + ", ".join(f"{w:.2f}" for w in walls["local"]) + f"); cells' CPU {cl:.2f} s, "
              f"i.e. {cl / local:.2f} CPU per second of wall")
        print(f"speed-up {serial / local:.2f}x (target >= {TARGET}x); the CPU the machine gave "
              f"each side accounts for it: {cl / local:.2f} / {cs / serial:.2f} = "
              f"{(cl / local) / (cs / serial):.2f}x")
        print(f"results.csv equal byte for byte: {same}")
        if args.ray:
            import ray

            t = time.perf_counter()
            ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False)
            started = time.perf_counter() - t
            try:
                t = time.perf_counter()
                run_sweep(spec, root / "ray", backend=RayBackend(), progress=False,
                          report=False)
                on_ray = time.perf_counter() - t
            finally:
                ray.shutdown()
            same = (root / "serial0" / "results.csv").read_bytes() == (
                root / "ray" / "results.csv").read_bytes()
            print(f"ray ({workers} CPUs):           {on_ray:8.2f} s   speed-up "
                  f"{serial / on_ray:.2f}x (+ {started:.1f} s to start Ray); same table: "
                  f"{same}")
    print(f"load average after: {', '.join(f'{x:.1f}' for x in os.getloadavg())}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
