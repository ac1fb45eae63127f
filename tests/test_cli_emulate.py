"""`unvail emulate` end to end: outputs, config errors, and clean shutdown on SIGINT/SIGTERM."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from unvail.cli import main

REPO = Path(__file__).resolve().parents[1]
COLUMNS = ["run", "frame", "delivered", "dropped", "service_time", "energy", "edt", "switches",
           "longest_session", "moves"]


def _rows(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def test_emulate_direct_writes_frames_and_summary(tmp_path: Path) -> None:
    out = tmp_path / "out"
    code = main(["emulate", "--engine", "direct", "--config", str(REPO / "config/paper.yaml"),
                 "--runs", "2", "--frames", "3", "--seed", "4", "--out", str(out), "--quiet"])
    assert code == 0
    rows = _rows(out / "frames.csv")
    assert len(rows) == 6
    assert set(COLUMNS) <= set(rows[0])
    assert [(r["run"], r["frame"]) for r in rows] == [
        (str(r), str(f)) for r in range(2) for f in range(3)]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["completed"] is True and summary["seed"] == 4
    assert summary["scenario"]["arrival_rates"] == [3.0, 5.0, 10.0, 8.0, 7.0]
    assert summary["events"] == 6000 and summary["events_per_second"] > 0
    assert summary["totals"]["delivered"] == sum(int(r["delivered"]) for r in rows)


def test_emulate_same_seed_same_output(tmp_path: Path) -> None:
    for name in ("a", "b"):
        assert main(["emulate", "--engine", "direct", "--runs", "1", "--frames", "2",
                     "--seed", "9", "--out", str(tmp_path / name), "--quiet"]) == 0
    assert (tmp_path / "a/frames.csv").read_bytes() == (tmp_path / "b/frames.csv").read_bytes()


def test_emulate_bad_config_names_parameter(tmp_path: Path, capsys: pytest.CaptureFixture[str]
                                            ) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text((REPO / "config/paper.yaml").read_text().replace(
        "queue_limit: 200", "queue_limit: 0"))
    code = main(["emulate", "--engine", "direct", "--config", str(bad), "--quiet"])
    assert code == 2
    err = capsys.readouterr().err
    assert "queue_limit' = 0" in err and "integer >= 1" in err
    missing = main(["emulate", "--config", str(tmp_path / "nope.yaml"), "--quiet"])
    assert missing == 2
    assert "cannot read parameter file" in capsys.readouterr().err


@pytest.mark.parametrize(("engine", "sig"), [("graph", signal.SIGINT),
                                             ("direct", signal.SIGTERM)])
def test_interrupt_keeps_frames_and_marks_summary_incomplete(
        tmp_path: Path, engine: str, sig: int, ros_domain_id: int) -> None:
    # GIVEN a long emulation running in its own process
    out = tmp_path / "out"
    frames = "50" if engine == "graph" else "4000"
    cmd = [sys.executable, "-m", "unvail.cli", "emulate", "--engine", engine, "--runs", "3",
           "--frames", frames, "--out", str(out), "--quiet"]
    proc = subprocess.Popen(cmd, env={**os.environ, "ROS_AUTOMATIC_DISCOVERY_RANGE": "OFF"},
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        # WHEN, after it finished at least one frame, it gets the signal
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            if (out / "frames.csv").exists() and len(_rows(out / "frames.csv")) >= 1:
                break
            if proc.poll() is not None:
                pytest.fail(f"emulate ended early: {proc.communicate()}")
            time.sleep(0.05)
        else:
            pytest.fail("no frame finished within 60 s")
        proc.send_signal(sig)
        _stdout, stderr = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    # THEN it stops promptly and cleanly, keeping the finished frames
    assert proc.returncode == 130, stderr.decode()
    summary = json.loads((out / "summary.json").read_text())
    assert summary["completed"] is False and summary["interrupted"] is True
    rows = _rows(out / "frames.csv")
    assert len(rows) >= 1
    assert all(int(r["events"]) == 1000 for r in rows)
    assert sum(r["events"] for r in summary["runs"]) >= len(rows) * 1000
