"""One run-status record and one summary.json schema for every engine; frames.csv rewrites."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from unvail.runs.runner import run_scenario
from unvail_model import PAPER, ExpertPolicy, FrameMetrics, RunResult
from unvail_model.output import FramesWriter, frame_from_row, frames_csv_text, read_frames_csv
from unvail_model.summary import Failure, RunStatus, summary_dict

SMALL = {"runs": 2, "frames": 2, "events_per_frame": 50, "seed": 3}


def _row(run: int, frame: int) -> FrameMetrics:
    return FrameMetrics(run=run, frame=frame, events=50, delivered=49, dropped=1,
                        service_time=0.1 + 0.2, energy=1 / 3, edt=123.456789, switches=2,
                        longest_session=7, moves=3, hovers=47, battery=99.99, end_time=1e-7)


def test_run_status_is_the_engines_run_result_and_round_trips() -> None:
    assert RunResult is RunStatus
    status = RunStatus(run=4, frames=[_row(4, 0)], events=50, end_reason="node_lost",
                       longest_session=7, end_time=12.5, attempts=2)
    row = status.as_dict()
    assert row == {"run": 4, "events": 50, "end_reason": "node_lost", "longest_session": 7,
                   "end_time": 12.5, "frames": 1, "attempts": 2}
    back = RunStatus.from_dict(json.loads(json.dumps(row)))
    assert back.as_dict() == {**row, "frames": 0} and not back.finished


def test_frames_writer_rewrite_gives_the_bytes_of_the_rows(tmp_path: Path) -> None:
    rows = [_row(0, 0), _row(0, 1), _row(1, 0)]
    path = tmp_path / "frames.csv"
    # GIVEN a frames.csv with an aborted attempt's row of run 1
    with FramesWriter(path) as w:
        for r in rows:
            w.write(r)
        # WHEN the run is re-run: its rows dropped, then written again
        w.rewrite(rows[:2])
        w.write(rows[2])
    # THEN the file is exactly as if it had been written once
    assert path.read_bytes() == frames_csv_text(rows).encode()
    # AND reading it back gives the same rows (floats round-trip)
    assert [frame_from_row(r) for r in read_frames_csv(path)] == rows
    # AND a writer that starts from kept rows (a resumed BS) appends after them
    with FramesWriter(path, rows=rows[:1]) as w:
        w.write(rows[1])
    assert path.read_bytes() == frames_csv_text(rows[:2]).encode()


@pytest.mark.ros
def test_summary_schema_is_the_same_for_every_engine(tmp_path: Path,
                                                     ros_domain_id: int) -> None:
    # GIVEN the same runs by the direct engine and the in-process graph
    scenario = PAPER.replace(**SMALL)
    keys = {}
    runs = {}
    for engine in ("direct", "graph"):
        out = tmp_path / engine
        run_scenario(scenario, engine=engine, policy=ExpertPolicy(), out_dir=out)
        summary = json.loads((out / "summary.json").read_text())
        keys[engine] = set(summary)
        runs[engine] = summary["runs"]
        assert summary["failure"] is None and summary["exit_code"] == 0
        assert summary["events"] == SMALL["runs"] * SMALL["frames"] * SMALL["events_per_frame"]
        assert summary["totals"]["frames"] == SMALL["runs"] * SMALL["frames"]
    # THEN both have the keys of the one summary writer, and the same runs
    reference = set(summary_dict(engine="x", policy="expert", scenario=scenario, runs=[],
                                 frames=[], wall_time=0.0, completed=True, interrupted=False))
    assert keys["direct"] == keys["graph"] == reference
    assert runs["direct"] == runs["graph"]


def test_failure_is_recorded_in_the_summary() -> None:
    failure = Failure(reason="node_lost", node="uav", topic="/uav/relay", run=0, frame=2,
                      event=423, waited=8.1, message="the UAV did not come back")
    status = RunStatus(run=0, frames=[_row(0, 0), _row(0, 1)], events=423,
                       end_reason="node_lost")
    summary = summary_dict(engine="graph-processes", policy="expert", scenario=PAPER,
                           runs=[status], frames=status.frames, wall_time=10.0,
                           completed=False, interrupted=False, failure=failure, exit_code=4)
    assert summary["failure"]["node"] == "uav" and summary["exit_code"] == 4
    assert summary["events"] == 423 and summary["totals"]["frames"] == 2
