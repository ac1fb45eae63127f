"""``unvail sweep``: the grid, paired runs, the backends (serial, local pool, Ray) giving the
same table byte for byte, resuming, Ctrl-C, the statistics and the new baselines."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from unvail.sweeps.backends import LocalBackend, RayBackend, SerialBackend
from unvail.sweeps.stats import summarise, t_interval, t_quantile
from unvail.sweeps.sweep import build_spec, run_sweep
from unvail.sweeps.sweep_cells import (
    DEFAULT_LOADS,
    CellTask,
    PolicySpec,
    SweepError,
    parse_loads,
    parse_policies,
    rate_vectors,
    read_results,
    run_cell,
)
from unvail.sweeps.sweep_report import within_relative
from unvail_model.config import ScenarioConfig
from unvail_model.engine import run_direct
from unvail_model.expert import expert_ue
from unvail_model.policy import Observation
from unvail_policy import make_policy
from unvail_policy.baselines import MaxWeightPolicy, NearestPolicy, ProportionalFairPolicy

BASELINES = "expert,max_queue,round_robin,max_weight,nearest,proportional_fair"


def _spec(config: Path, *, loads: str = "0.5,1.5", permutations: int = 1, seeds: int = 2,
          frames: int = 1, policies: str = "expert,max_queue,proportional_fair",
          engine: str = "direct"):
    return build_spec(config=config, loads=loads, permutations=permutations,
                      policies=policies, seeds=seeds, frames=frames, engine=engine)


# -- statistics -------------------------------------------------------------------------------
@pytest.mark.parametrize(("p", "df", "want"), [
    (0.975, 1, 12.706204736174698), (0.975, 2, 4.302652729749464),
    (0.975, 5, 2.570581835636314), (0.975, 19, 2.093024054408263),
    (0.975, 30, 2.042272456301238), (0.975, 100, 1.983971518523552),
    (0.995, 10, 3.1692726726169507), (0.95, 4, 2.1318467863266495),
    (0.975, math.inf, 1.959963984540054), (0.025, 19, -2.093024054408263)])
def test_t_quantile_matches_tables(p: float, df: float, want: float) -> None:
    """Reference values: mpmath (30 digits), inverting the regularised incomplete beta."""
    assert t_quantile(p, df) == pytest.approx(want, rel=1e-9)


def test_t_interval_of_a_known_sample() -> None:
    mean, lo, hi = t_interval([1.0, 2.0, 3.0, 4.0, 5.0])
    half = 2.776445105197793 * math.sqrt(2.5) / math.sqrt(5)   # t(0.975, 4)
    assert (mean, lo, hi) == pytest.approx((3.0, 3.0 - half, 3.0 + half), rel=1e-9)
    assert math.isnan(t_interval([2.0])[1])


def test_summary_pairs_runs_against_the_expert() -> None:
    rows = [{"cell": "c", "rates": "r", "load": 1.0, "policy": pol, "run": run,
             "dropped": v, "agreement": 1.0}
            for pol, vals in (("expert", (10.0, 20.0, 30.0)), ("x", (11.0, 21.5, 32.0)))
            for run, v in zip((0, 1, 2), vals, strict=True)]
    out = summarise(rows, ["expert", "x"], metrics=("dropped",))
    x = next(r for r in out if r["policy"] == "x")
    d, lo, hi = t_interval([1.0, 1.5, 2.0])
    assert (x["difference"], x["difference_ci_low"], x["difference_ci_high"]) == (d, lo, hi)
    assert x["expert_mean"] == 20.0 and x["relative_difference"] == pytest.approx(0.075)
    assert x["significant"] == 1
    e = next(r for r in out if r["policy"] == "expert")
    assert e["difference"] == 0.0 and e["significant"] == 0


def _target_row(expert: list[float], mine: list[float]) -> dict[str, Any]:
    rows = [{"cell": "c", "rates": "paper", "load": 0.1, "policy": p, "run": i, "dropped": v}
            for p, vs in (("expert", expert), ("learner", mine)) for i, v in enumerate(vs)]
    return next(r for r in summarise(rows, ["expert", "learner"], ["dropped"])
                if r["policy"] == "learner")


def test_drops_target_where_the_expert_drops_nothing_is_none_either() -> None:
    """At light load the expert drops nothing: the relative difference does not exist, and the
    target is no drops in any run (not a cell that silently fails or passes)."""
    none = _target_row([0, 0, 0, 0], [0, 0, 0, 0])
    assert math.isnan(none["relative_difference"])
    assert within_relative(none, 0.02) == (True, True)
    one = _target_row([0, 0, 0, 0], [0, 0, 1, 0])          # one packet in one run
    assert within_relative(one, 0.02) == (False, False)
    # where the expert drops, the relative rule: +1 % by the mean, the interval past +2 %
    close = _target_row([100, 100, 100, 100], [99, 103, 100, 102])
    assert within_relative(close, 0.02) == (True, False)
    assert within_relative(_target_row([100, 100, 100], [100, 101, 100]), 0.02) == (True, True)


# -- the grid ---------------------------------------------------------------------------------
def test_loads_and_policies_parse() -> None:
    assert parse_loads("0.5:1.5:0.125") == (0.5, 0.625, 0.75, 0.875, 1.0, 1.125, 1.25, 1.375,
                                            1.5)
    assert parse_loads("1") == (1.0,)
    # ranges and numbers joined by commas: sorted, each load once (0.5 is in both ranges)
    assert parse_loads("1.5,0.1:0.5:0.2,0.5:1:0.25") == (0.1, 0.3, 0.5, 0.75, 1.0, 1.5)
    assert parse_loads(DEFAULT_LOADS) == (0.1, 0.15, 0.2, 0.25, 0.3, 0.35, 0.4, 0.45, 0.5,
                                          0.625, 0.75, 0.875, 1.0, 1.125, 1.25, 1.375, 1.5)
    for bad in ("1:0:0.1", "0.5:1.5:0", "a", "-1", "1:2", "0.1:0.5:0.1,x", ",", "0.5,0"):
        with pytest.raises(SweepError, match="--load"):
            parse_loads(bad)
    specs = parse_policies("max_queue,round_robin")
    assert [s.label for s in specs] == ["expert", "max_queue", "round_robin"]
    for bad in ("fastest", "human"):
        with pytest.raises(SweepError, match="not a policy a sweep can run"):
            parse_policies(f"expert,{bad}")
    with pytest.raises(SweepError, match="checkpoint"):
        parse_policies("bc")


def test_rate_vectors_are_deterministic_distinct_and_include_the_new_rates(
        tiny_config: Path) -> None:
    spec = _spec(tiny_config, permutations=4)
    labels = [v.label for v in spec.vectors]
    assert labels == ["paper", "perm1", "perm2", "perm3", "perm4", "new_rates_1",
                      "new_rates_2"]
    rates = [v.rates for v in spec.vectors]
    assert len(set(rates)) == len(rates)
    assert rates[0] == (3.0, 5.0, 10.0, 8.0, 7.0)
    assert rates[-1] == (14.0, 11.0, 4.0, 5.0, 3.0)
    for r in rates[1:5]:
        assert sorted(r) == sorted(rates[0])
    assert rates == [v.rates for v in _spec(tiny_config, permutations=4).vectors]
    other = rate_vectors(spec.scenario, 4, seed=spec.scenario.seed + 1)
    assert [v.rates for v in other] != rates[:5]
    cell = next(c for c in spec.cells() if c.vector.label == "new_rates_2" and c.load == 1.5)
    assert cell.rates == (21.0, 16.5, 6.0, 7.5, 4.5)
    with pytest.raises(SweepError, match="other distinct order"):
        rate_vectors(ScenarioConfig(ue_count=2, arrival_rates=(1.0, 1.0), ue_sectors=(0, 1)),
                     1)


# -- one cell ---------------------------------------------------------------------------------
class _Counting:
    """Counts a policy's decisions equal to the expert's (an independent agreement count)."""

    def __init__(self, inner: Any) -> None:
        self.inner, self.name = inner, inner.name
        self.agreed = self.decisions = 0

    def reset(self, sc: ScenarioConfig, sectors: tuple[int, ...]) -> None:
        self.inner.reset(sc, sectors)

    def decide(self, obs: Observation) -> tuple[int, int]:
        k, m = self.inner.decide(obs)
        self.agreed += k == expert_ue(obs.queue_lengths, obs.active_ue)
        self.decisions += 1
        return k, m


def test_cell_rows_are_paired_runs_with_the_engine_metrics(tiny_config: Path) -> None:
    spec = _spec(tiny_config, frames=2, policies=BASELINES)
    task = spec.tasks()[1]   # paper x 1.5
    result = run_cell(task)
    assert len(result.rows) == 6 * 2
    scenario = spec.scenario.replace(arrival_rates=task.cell.rates, frames=2)
    for row in result.rows:
        pol = make_policy(next(p.name for p in spec.policies if p.label == row["policy"]))
        # the row is the direct engine's run, and agreement is an independent count
        counting = _Counting(pol)
        r = run_direct(scenario, counting, row["run"], 2)
        assert row["events"] == r.events == counting.decisions
        assert row["dropped"] == sum(f.dropped for f in r.frames) / 2
        assert row["edt"] == math.fsum(f.edt for f in r.frames) / 2
        assert row["longest_session"] == r.longest_session
        assert row["agreed"] == counting.agreed
    expert = [r for r in result.rows if r["policy"] == "expert"]
    assert all(r["agreement"] == 1.0 for r in expert)
    rr = [r for r in result.rows if r["policy"] == "round_robin"]
    assert all(r["agreement"] < 0.9 for r in rr)


@pytest.mark.ros
def test_graph_engine_gives_the_direct_engine_rows(tiny_config: Path,
                                                   ros_domain_id: int) -> None:
    spec = _spec(tiny_config, policies="expert,max_queue", seeds=1)
    direct = run_cell(spec.tasks()[0])
    task = spec.tasks()[0]
    graph = run_cell(CellTask(task.cell, task.scenario, task.policies, task.runs, task.frames,
                              engine="graph"))
    assert graph.rows == direct.rows


def test_a_learner_runs_in_a_cell(tmp_path: Path, tiny_config: Path) -> None:
    from unvail_model.samples import expert_samples
    from unvail_policy.checkpoint import save_checkpoint
    from unvail_policy.train import TrainConfig, train

    spec = _spec(tiny_config)
    samples = expert_samples(spec.scenario.replace(frames=2), range(3), 2)
    model = train(samples, config=TrainConfig(epochs=1), progress=False).model
    save_checkpoint(tmp_path / "bc", model)
    specs = tuple(parse_policies(f"expert,bc:{tmp_path / 'bc'}"))
    assert specs[1] == PolicySpec("bc", "bc", str(tmp_path / "bc"))
    task = spec.tasks()[0]
    rows = run_cell(CellTask(task.cell, task.scenario, specs, task.runs, task.frames)).rows
    bc = [r for r in rows if r["policy"] == "bc"]
    assert len(bc) == 2 and all(0.0 < r["agreement"] <= 1.0 for r in bc)


# -- the sweep: backends, resuming ------------------------------------------------------------
def test_local_pool_writes_the_serial_table_byte_for_byte(tmp_path: Path,
                                                          tiny_config: Path) -> None:
    spec = _spec(tiny_config)
    serial = run_sweep(spec, tmp_path / "serial", backend=SerialBackend(), progress=False,
                       report=False)
    local = run_sweep(spec, tmp_path / "local", backend=LocalBackend(2), progress=False)
    assert serial.cells_total == local.cells_run == 4 * 2
    for name in ("results.csv", "summary.csv"):
        assert (tmp_path / "serial" / name).read_bytes() == (tmp_path / "local" /
                                                             name).read_bytes()
    rows = read_results(tmp_path / "local" / "results.csv")
    assert len(rows) == 8 * 3 * 2
    assert "wall_time" not in rows[0]
    walls = (tmp_path / "local" / "walls.csv").read_text().splitlines()
    assert walls[0] == "cell,wall_time,cpu_time,worker" and len(walls) == 9
    workers = {line.rsplit(":", 1)[1] for line in walls[1:]}
    assert str(os.getpid()) not in workers   # the cells ran in the pool's processes
    report = (tmp_path / "local" / "report.md").read_text()
    assert "## Who wins where" in report and "proportional fair" in report
    for metric in ("dropped", "edt", "edt_median", "energy", "switches", "agreement"):
        assert (tmp_path / "local" / "figures" / f"{metric}.png").stat().st_size > 1000


def test_a_killed_pool_worker_is_an_error_not_a_hang(tmp_path: Path,
                                                    tiny_config: Path) -> None:
    # GIVEN a sweep of 8 cells on a pool of 2 workers
    import multiprocessing

    tasks = _spec(tiny_config).tasks()
    assert len(tasks) == 8
    killed: list[int] = []

    def done(result: Any) -> None:
        # WHEN a worker is killed with SIGKILL after the first cell ends
        if not killed:
            for child in multiprocessing.active_children():
                os.kill(child.pid, signal.SIGKILL)
                killed.append(child.pid)

    # THEN the backend says so (and what to do) instead of waiting forever for the lost cells
    with pytest.raises(SweepError, match="worker process of the local pool died"):
        LocalBackend(2).run(tasks, done)
    assert killed
    assert not multiprocessing.active_children()


def test_a_rerun_skips_stored_cells_and_refuses_other_settings(tmp_path: Path,
                                                               tiny_config: Path) -> None:
    spec = _spec(tiny_config, permutations=0)
    out = tmp_path / "s"
    first = run_sweep(spec, out, backend=SerialBackend(), progress=False, report=False)
    table = (out / "results.csv").read_bytes()
    cells = sorted((out / "cells").glob("*.json"))
    assert len(cells) == first.cells_total == 6
    cells[2].unlink()
    again = run_sweep(spec, out, backend=SerialBackend(), progress=False, report=False)
    assert (again.cells_run, again.cells_reused) == (1, 5)
    assert (out / "results.csv").read_bytes() == table
    other = _spec(tiny_config, permutations=0, frames=2)
    with pytest.raises(SweepError, match="other settings"):
        run_sweep(other, out, backend=SerialBackend(), progress=False, report=False)
    forced = run_sweep(other, out, backend=SerialBackend(), progress=False, report=False,
                       force=True)
    assert forced.cells_run == 6


def test_ray_backend_writes_the_same_table(tmp_path: Path, tiny_config: Path) -> None:
    import ray  # the Ray extra: pip install '.[ray]' (make test installs it)

    spec = _spec(tiny_config, permutations=0, loads="1")
    run_sweep(spec, tmp_path / "serial", backend=SerialBackend(), progress=False, report=False)
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        result = run_sweep(spec, tmp_path / "ray", backend=RayBackend(), progress=False,
                           report=False)
    finally:
        ray.shutdown()
    assert result.cells_run == 3 and result.backend == "ray"
    assert (tmp_path / "ray" / "results.csv").read_bytes() == (
        tmp_path / "serial" / "results.csv").read_bytes()
    stored = json.loads(next((tmp_path / "ray" / "cells").glob("*.json")).read_text())
    assert stored["backend"] == "ray" and int(stored["worker"].rsplit(":", 1)[1]) != os.getpid()


def test_ctrl_c_keeps_finished_cells_and_a_rerun_completes(tmp_path: Path,
                                                          tiny_config: Path) -> None:
    """SIGINT to a real ``unvail sweep`` mid-way: exit 130, every finished cell kept; the
    rerun runs only the others and writes the uninterrupted run's table."""
    args = [sys.executable, "-m", "unvail.cli", "sweep", "--config", str(tiny_config),
            "--load", "0.5,0.75,1,1.25,1.5", "--permutations", "0", "--policies",
            "expert,proportional_fair,round_robin", "--seeds", "2", "--frames", "20",
            "--quiet", "--no-report", "--workers", "2"]
    out = tmp_path / "interrupted"
    proc = subprocess.Popen([*args, "--out", str(out)], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    cells = out / "cells"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None:
        if cells.is_dir() and any(cells.glob("*.json")):
            break
        time.sleep(0.05)
    proc.send_signal(signal.SIGINT)
    output, _ = proc.communicate(timeout=60)
    assert proc.returncode == 130, output
    kept = len(list(cells.glob("*.json")))
    assert 1 <= kept < 15, output
    assert "interrupted" in output and not (out / "results.csv").exists()
    for p in cells.iterdir():   # only finished cells, no temporary files
        json.loads(p.read_text())
    rerun = subprocess.run([*args, "--out", str(out)], capture_output=True, text=True,
                           timeout=300)
    assert rerun.returncode == 0, rerun.stdout + rerun.stderr
    assert f"{15 - kept} cell(s) run" in rerun.stdout and f"{kept} reused" in rerun.stdout
    ref = tmp_path / "reference"
    spec = build_spec(config=tiny_config, loads="0.5,0.75,1,1.25,1.5", permutations=0,
                      policies="expert,proportional_fair,round_robin", seeds=2, frames=20)
    run_sweep(spec, ref, backend=SerialBackend(), progress=False, report=False)
    assert (out / "results.csv").read_bytes() == (ref / "results.csv").read_bytes()


# -- the new baselines ------------------------------------------------------------------------
def _obs(q: tuple[int, ...], uav: int = 0, active: int = -1) -> Observation:
    return Observation(q, (0, 9, 18, 27, 4), uav, active, 0)


def test_channel_aware_baselines_choose_as_documented() -> None:
    sc = ScenarioConfig(ue_sectors=(0, 9, 18, 27, 4))
    nearest, mw = NearestPolicy(), MaxWeightPolicy()
    for p in (nearest, mw):
        p.reset(sc, sc.ue_sectors)
    # UAV in sector 0: UE 0 right below (rate 1), UE 4 four sectors away, UE 2 opposite
    assert nearest.decide(_obs((5, 50, 90, 50, 5)))[0] == 0
    assert nearest.decide(_obs((0, 50, 90, 50, 5)))[0] == 4   # the nearest with a packet
    assert nearest.decide(_obs((0, 0, 0, 0, 0)))[0] == 0
    # max-weight: q * r; UE 2 has 90 packets at rate 1/(1 + 17/18), UE 0 60 at rate 1
    assert mw.decide(_obs((60, 0, 90, 0, 0)))[0] == 0
    assert mw.decide(_obs((40, 0, 90, 0, 0)))[0] == 2
    assert mw.decide(_obs((0, 0, 0, 0, 0)))[0] == 0


def test_proportional_fair_shares_service_between_equal_ues() -> None:
    sc = ScenarioConfig(ue_sectors=(0, 9, 18, 27, 4))
    pf = ProportionalFairPolicy(window=10)
    pf.reset(sc, sc.ue_sectors)
    served = [pf.decide(_obs((100, 0, 0, 0, 100)))[0] for _ in range(200)]
    # UE 0 has the better channel, but its average grows until UE 4 gets a turn
    assert served[0] == 0 and 4 in served
    assert 0.3 < served.count(4) / len(served) < 0.7
    with pytest.raises(ValueError, match="window"):
        ProportionalFairPolicy(window=0.5)


def test_every_baseline_runs_a_whole_run() -> None:
    sc = ScenarioConfig(events_per_frame=200, frames=2)
    for name in ("max_weight", "nearest", "proportional_fair"):
        r = run_direct(sc, make_policy(name), 0, 2)
        assert r.events == 400 and r.end_reason == "completed"
