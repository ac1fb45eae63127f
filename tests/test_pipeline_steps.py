"""The pipeline's step runner: the same values on one process and on a pool of workers, in any
order steps end; and the whole pipeline (tiny) giving the same numbers serially and in
parallel, with the headline closed loop checked in the ROS graph."""

from __future__ import annotations

import json
import math
import operator
from pathlib import Path
from typing import Any

import pytest

from unvail.pipeline.grid_steps import GridPlan
from unvail.pipeline.pipeline import REPRODUCE, run_pipeline
from unvail.pipeline.steps import Ref, Step, StepError, ranks, run_steps, simulate


def _graph() -> list[Step]:
    # GIVEN a small graph: two independent sums, a product of both, and a step that takes a
    # nested list of results (the order of 'c' and 'a' in the list is not the order they end)
    return [Step("a", operator.add, (1, 2), cost=5),
            Step("b", math.fsum, ([0.1] * 10,), cost=1),
            Step("c", operator.mul, (Ref("a"), Ref("b")), cost=1),
            Step("d", sorted, ([Ref("c"), Ref("a"), -1.0],), kwargs={"reverse": True}),
            Step("e", max, (Ref("a"), 0), after=("d",))]


def test_serial_and_pool_give_the_same_values() -> None:
    serial = run_steps(_graph(), workers=1)
    pooled = run_steps(_graph(), workers=2)
    # THEN the values are the same, in the order of the steps
    assert {k: r.value for k, r in serial.items()} == {k: r.value for k, r in pooled.items()}
    assert list(pooled) == ["a", "b", "c", "d", "e"]
    assert pooled["d"].value == [3.0, 3, -1.0] and pooled["e"].value == 3
    # AND the pool really used two workers, and every step started after its inputs ended
    assert {r.worker for r in pooled.values()} == {0, 1}
    assert pooled["c"].start >= max(pooled["a"].end, pooled["b"].end)
    assert pooled["e"].start >= pooled["d"].end


def test_ranks_put_the_critical_path_first() -> None:
    r = ranks(_graph())
    # a (5) -> c (1) -> d (1) -> e (1): 8; b (1) -> c -> d -> e: 4
    assert r["a"] == 8 and r["b"] == 4 and r["e"] == 1
    started: list[str] = []
    run_steps(_graph(), workers=1, on_start=lambda s, w: started.append(s.name))
    assert started == ["a", "b", "c", "d", "e"]
    # AND the schedule of given step times: serial, the sum; on two workers, b beside a
    seconds = {"a": 5.0, "b": 1.0, "c": 1.0, "d": 1.0, "e": 1.0}
    assert simulate(_graph(), seconds, 1) == 9.0 and simulate(_graph(), seconds, 2) == 8.0


def test_a_failing_step_raises_its_error_and_bad_graphs_are_refused() -> None:
    bad = [Step("ok", operator.add, (1, 1)), Step("boom", int, ("not a number",)),
           Step("later", operator.neg, (Ref("boom"),))]
    for workers in (1, 2):
        with pytest.raises(ValueError, match="not a number"):
            run_steps(bad, workers=workers)
    with pytest.raises(StepError, match="no step is called"):
        run_steps([Step("x", operator.neg, (Ref("missing"),))])
    with pytest.raises(StepError, match="cycle"):
        run_steps([Step("x", operator.neg, (Ref("y"),)), Step("y", operator.neg, (Ref("x"),))])
    with pytest.raises(StepError, match="used twice"):
        run_steps([Step("x", operator.neg, (1,)), Step("x", operator.neg, (2,))])


_TIMES = {"wall_time", "events_per_second", "seconds", "record_seconds", "convert_seconds",
          "run_time", "timings", "steps", "step_seconds", "workers", "out_dir", "command",
          "report", "versions", "bag", "dataset", "model", "test", "source",
          "idle_estimate"}


def _numbers(x: Any) -> Any:
    """``x`` without wall times and paths (what may differ between two runs)."""
    if isinstance(x, dict):
        return {k: _numbers(v) for k, v in x.items()
                if k not in _TIMES and not k.endswith("seconds")}
    if isinstance(x, list):
        return [_numbers(v) for v in x]
    return x


@pytest.mark.ros
def test_pipeline_parallel_equals_serial(tmp_path: Path, tiny_config: Path,
                                         ros_domain_id: int) -> None:
    # GIVEN reproduce's pipeline, tiny: two learners, three closed-loop runs in stretches of
    # one run (so several steps per scenario), the headline's first run also in the ROS graph
    cfg = REPRODUCE.replace(train_runs=1, test_runs=1, frames=2, epochs=1, eval_runs=3,
                            eval_frames=2, new_rates=False, dagger_rounds=1, dagger_runs=1,
                            dagger_frames=1, dagger_epochs=1, eval_chunk_runs=1,
                            graph_runs=1,
                            grid=GridPlan(runs=2, dagger_rounds=1, dagger_runs=2,
                                          sweep_loads=(0.5, 1.0), sweep_seeds=2,
                                          sweep_frames=1))
    results = {}
    for workers in (1, 2):
        out = tmp_path / f"w{workers}"
        out.mkdir()
        # WHEN it runs in this process and on two workers
        results[workers] = run_pipeline(cfg, out, config_file=tiny_config, progress=False,
                                        log=lambda _m: None, workers=workers)
    # THEN every number is the same: pipeline.json, each evaluation, each checkpoint's
    # metrics, the frames of every closed loop
    for rel in ("pipeline.json", "eval_full/metrics.json", "eval_paper/metrics.json",
                "model_full/metrics.json", "data/record.json"):
        a, b = (json.loads((tmp_path / f"w{w}" / rel).read_text()) for w in (1, 2))
        assert _numbers(a) == _numbers(b), rel
    for rel in ("eval_full/frames_paper.csv", "eval_paper/comparison.csv",
                "eval_full/runs/paper/learner/frames.csv", "data/train_bag/train_bag.mcap",
                "model_full/weights.pt", "model_generalist/weights.pt", "sweep/results.csv",
                "sweep/summary.csv"):
        assert ((tmp_path / "w1" / rel).read_bytes() == (tmp_path / "w2" / rel).read_bytes()), rel
    # AND the merged stretches hold all three runs, with agreement counted per frame
    s = results[2].evaluations["full"].scenarios[0]
    assert sorted({f.run for f in s.learner.frames}) == [1000, 1001, 1002]
    assert len(s.learner.agreement or {}) == 6
    # AND the headline's graph run (expert and the learner in the UAV node) equals the direct
    # engine's frames
    g = results[2].graph_check
    assert set(g) == {"expert", "learner"}
    assert all(c["identical"] and c["runs"] == [1000] for c in g.values())
    # AND the report has the intervals and the graph check; pipeline.json each step's times
    report = (tmp_path / "w2" / "report.md").read_text()
    assert "95 % t-interval" in report and "frames identical" in report
    p = json.loads((tmp_path / "w2" / "pipeline.json").read_text())
    assert p["workers"] == 2 and {"record_train", "train_full", "evaluate_full"} <= set(p["steps"])
    assert "intervals" in p["headline"]["full"]["scenarios"]["paper"]
