"""Figures and report.md from an evaluation folder: files exist, links resolve, data beside."""

from __future__ import annotations

import csv
import json
import re
from pathlib import Path

import pytest

from unvail.report.report import PAPER_RESULTS, ReportError, render_figures, write_report
from unvail.runs.evaluate import evaluate_model, write_evaluation
from unvail_model import PAPER
from unvail_model.samples import expert_samples, save_samples

PNG = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def eval_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from unvail_policy import train_from_files

    d = tmp_path_factory.mktemp("report")
    sc = PAPER.replace(events_per_frame=200, frames=3, runs=1)
    save_samples(d / "train.npz", expert_samples(sc, range(2), 3))
    save_samples(d / "test.npz", expert_samples(sc, [2], 3))
    train_from_files([d / "train.npz"], [d / "test.npz"], features="paper", out_dir=d / "m",
                     epochs=2, progress=False)
    scenarios = [sc, sc.replace(arrival_rates=(14.0, 11.0, 4.0, 5.0, 3.0), name="new_rates_2")]
    ev = evaluate_model(d / "m", scenarios, engine="direct", progress=False)
    write_evaluation(ev, d / "eval")
    return d / "eval"


def test_report_writes_figures_with_their_data(eval_dir: Path) -> None:
    # WHEN the report is written
    report = write_report(eval_dir)
    # THEN every figure is a PNG with a CSV of what it draws
    for stem in ("training_curves", "closed_loop_paper", "closed_loop_new_rates_2",
                 "new_rates", "confusion"):
        png = eval_dir / f"{stem}.png"
        assert png.read_bytes()[:8] == PNG and png.stat().st_size > 10_000, stem
        assert (eval_dir / f"{stem}.csv").exists(), stem
    with open(eval_dir / "training_curves.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert [r["epoch"] for r in rows] == ["1", "2"]
    with open(eval_dir / "closed_loop_paper.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 3 and {"expert_edt", "learner_edt", "expert_dropped",
                               "learner_longest_session"} <= set(rows[0])
    # AND report.md has our numbers next to the paper's, and every image link resolves
    text = report.read_text()
    assert "97.52 %" in text and "79.44 %" in text and "160 / 158" in text
    metrics = json.loads((eval_dir / "metrics.json").read_text())
    ours = 100 * metrics["training"]["test"]["accuracy"]
    assert f"{ours:.2f} %" in text
    assert "Trained for 2 epochs (the paper: 40)" in text
    links = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", text)
    assert len(links) == 5
    assert all((eval_dir / link).exists() for link in links)


def test_paper_numbers_are_spec_values() -> None:
    assert PAPER_RESULTS["test"] == {"accuracy": 0.9752, "loss": 0.0937}
    assert PAPER_RESULTS["changed_rates"]["accuracy"] == 0.7944


def test_report_without_metrics_is_a_clear_error(tmp_path: Path) -> None:
    with pytest.raises(ReportError, match=r"metrics\.json does not exist"):
        render_figures(tmp_path)
    (tmp_path / "metrics.json").write_text("{not json")
    with pytest.raises(ReportError, match="unreadable"):
        write_report(tmp_path)


def test_run_ranges_compress_consecutive_runs() -> None:
    from unvail.report.tables import run_ranges

    assert run_ranges([0, 1, 2, 5, *range(100, 150)]) == "0-2, 5, 100-149"
    assert run_ranges([7]) == "7" and run_ranges([]) == ""
