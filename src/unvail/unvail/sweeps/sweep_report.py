"""Figures and ``report.md`` of a sweep folder, read back from its ``sweep.json`` and
``summary.csv`` (so a report can be rebuilt without running anything).

Figures: one PNG per metric (drops, mean and median EDT, energy, switches, agreement), one
panel per rates vector, the metric's mean over the paired runs against the load, one line per
policy with its 95 % t-interval as a band; the numbers drawn are written beside each PNG as a
CSV of the same name. Drawn with matplotlib's object-oriented API on the Agg canvas (no pyplot,
no display).
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from unvail_model.output import write_atomic

from .sweep_cells import SUMMARY_METRICS, SweepError, _parse

__all__ = ["POLICY_DESCRIPTIONS", "FIGURE_METRICS", "TARGETS", "write_sweep_report",
           "write_learner_curve", "read_sweep", "learner_targets", "within_relative"]

#: What each policy does, for the report (``make_policy`` names).
POLICY_DESCRIPTIONS: dict[str, str] = {
    "expert": "the paper's demonstrator (SPEC.md): stays with the active UE (a *session*) "
              "until its queue falls below the service threshold or another queue nears "
              "overflow, then serves the longest queue",
    "bc": "a behavioural-cloning learner (a trained network that imitates the expert)",
    "rl": "the reinforcement-learning baseline: PPO on unvail/Relay-v0 (its own reward, not "
          "the expert's choices; `unvail train-rl`)",
    "max_queue": "longest queue first, every event (the expert without sessions)",
    "round_robin": "the UEs in turn, one packet each (switches at almost every event)",
    "max_weight": "max-weight (Tassiulas–Ephremides): the largest queue length × channel "
                  "rate, q_i · r_i, with r_i = 1 / (1 + d_i/d_max) after the move",
    "nearest": "max C/I: the best channel, i.e. the nearest UE with a packet (ties to the "
               "longer queue); starves far UEs",
    "proportional_fair": "proportional fair (the LTE default): the largest r_i / R_i, R_i an "
                         "exponential moving average (100 events) of UE i's served rate",
}

#: The figures: metric -> (title, y label).
FIGURE_METRICS: dict[str, tuple[str, str]] = {
    "dropped": ("drops per frame", "packets dropped per frame"),
    "edt": ("mean EDT per frame", "EDT (mean over frames)"),
    "edt_median": ("median EDT per frame", "EDT (median over frames)"),
    "energy": ("energy per frame", "energy per frame"),
    "switches": ("switches per frame", "UE switches per frame"),
    "agreement": ("closed-loop agreement with the expert", "fraction of decisions"),
}

#: Issue 12's targets for learners: agreement >= 99 %, drops and median EDT within 2 %.
TARGETS = {"agreement": 0.99, "relative": 0.02}

_COLOURS = ("#1f77b4", "#d62728", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b", "#e377c2",
            "#7f7f7f", "#bcbd22", "#17becf")


def _read_summary(out: Path) -> list[dict[str, Any]]:
    path = out / "summary.csv"
    try:
        with open(path, newline="", encoding="utf-8") as f:
            return [{k: _parse(k, v) for k, v in row.items()} for row in csv.DictReader(f)]
    except FileNotFoundError as err:
        raise SweepError(f"{path} does not exist; run 'unvail sweep --out {out}' first") from err


def _read_manifest(out: Path) -> dict[str, Any]:
    path = out / "sweep.json"
    try:
        data: dict[str, Any] = json.loads(path.read_text(encoding="utf-8"))
        return data
    except (OSError, json.JSONDecodeError) as err:
        raise SweepError(f"{path} is missing or unreadable ({err}); rerun the sweep") from err


def _pct(v: float, digits: int = 2) -> str:
    return "–" if v is None or (isinstance(v, float) and math.isnan(v)) else \
        f"{100 * v:+.{digits}f} %"


def _num(v: float) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "–"
    a = abs(v)
    return f"{v:.3g}" if a < 1000 else f"{v:,.0f}"


def read_sweep(out_dir: str | Path) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """``(sweep.json, summary.csv rows)`` of the sweep in ``out_dir``."""
    out = Path(out_dir)
    return _read_manifest(out), _read_summary(out)


def write_learner_curve(out_dir: str | Path, learners: Sequence[str], *,
                        reference: tuple[float, str] | None = None) -> Path:
    """``figures/agreement_learners.png`` (+ ``.csv``): the learners' closed-loop agreement
    against the load, one panel per rates vector, with a dashed line at ``reference``
    (value, label), e.g. the paper's one number for changed rates."""
    out = Path(out_dir)
    manifest, rows = read_sweep(out)
    vectors = [v["label"] for v in manifest["vectors"]]
    return _figure(out, "agreement", rows, vectors, list(learners), reference=reference,
                   stem="agreement_learners")


def _figure(out: Path, metric: str, rows: list[dict[str, Any]], vectors: Sequence[str],
            policies: Sequence[str], *, reference: tuple[float, str] | None = None,
            stem: str | None = None) -> Path:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    title, ylabel = FIGURE_METRICS[metric]
    cols = min(4, len(vectors))
    nrows = math.ceil(len(vectors) / cols)
    height = 2.9 * nrows + 0.9
    fig = Figure(figsize=(3.6 * cols, height))
    FigureCanvasAgg(fig)
    axes = fig.subplots(nrows, cols, squeeze=False)
    table = []
    for idx, vec in enumerate(vectors):
        ax = axes[idx // cols][idx % cols]
        for j, pol in enumerate(policies):
            pts = sorted((r["load"], r["mean"], r["ci_low"], r["ci_high"]) for r in rows
                         if r["rates"] == vec and r["policy"] == pol and r["metric"] == metric)
            if not pts:
                continue
            x = [p[0] for p in pts]
            expert = pol == "expert"   # drawn on top, dashed: learners often lie under it
            colour = "black" if expert else _COLOURS[j % len(_COLOURS)]
            ax.plot(x, [p[1] for p in pts], marker="o", ms=3, lw=1.2, color=colour,
                    label=pol, ls="--" if expert else "-", zorder=5 if expert else 2)
            lo = [p[2] if not math.isnan(p[2]) else p[1] for p in pts]
            hi = [p[3] if not math.isnan(p[3]) else p[1] for p in pts]
            ax.fill_between(x, lo, hi, color=colour, alpha=0.18, lw=0)
            table += [{"rates": vec, "policy": pol, "load": p[0], "mean": p[1],
                       "ci_low": p[2], "ci_high": p[3]} for p in pts]
        if reference is not None:
            ax.axhline(reference[0], color="gray", ls=":", lw=1.2, label=reference[1])
        ax.set_title(vec, fontsize=9)
        ax.grid(alpha=0.3)
        if metric in ("edt", "edt_median"):
            ax.set_yscale("log")
        if idx % cols == 0:
            ax.set_ylabel(ylabel, fontsize=8)
        if idx + cols >= len(vectors):   # no panel below this one
            ax.set_xlabel("load (× every arrival rate)", fontsize=8)
        ax.tick_params(labelsize=7)
    for idx in range(len(vectors), nrows * cols):
        axes[idx // cols][idx % cols].set_visible(False)
    handles, labels = axes[0][0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=min(len(labels), 7), fontsize=8,
               frameon=False)
    fig.subplots_adjust(left=0.08 if cols > 1 else 0.2, right=0.98, top=1 - 0.6 / height,
                        bottom=0.75 / height + 0.35 / height * (len(labels) > 7),
                        wspace=0.25, hspace=0.35)
    fig.suptitle(f"{title}: mean over paired runs, 95 % t-interval bands", fontsize=10)
    path = out / "figures" / f"{stem or metric}.png"
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    fig.savefig(tmp, dpi=110, format="png")
    tmp.replace(path)
    buf = ["rates,policy,load,mean,ci_low,ci_high"]
    buf += [f"{t['rates']},{t['policy']},{t['load']!r},{t['mean']!r},{t['ci_low']!r},"
            f"{t['ci_high']!r}" for t in table]
    write_atomic(path.with_suffix(".csv"), "\n".join(buf) + "\n")
    return path


def _winners(rows: list[dict[str, Any]], metric: str, vectors: Sequence[str],
             loads: Sequence[float], policies: Sequence[str]) -> list[str]:
    """A markdown table: per rates vector and load, the policy with the best mean (``*``: its
    paired difference against the expert is significant), then the wins per policy."""
    more = SUMMARY_METRICS[metric]
    head = "| rates \\ load | " + " | ".join(f"{x:g}" for x in loads) + " |"
    lines = [head, "|---|" + "---|" * len(loads)]
    wins: dict[str, int] = {}
    for vec in vectors:
        cells = []
        for load in loads:
            cand = [r for r in rows if r["rates"] == vec and r["load"] == load
                    and r["metric"] == metric and r["policy"] in policies]
            if not cand:
                cells.append("–")
                continue
            best = max(r["mean"] for r in cand) if more else min(r["mean"] for r in cand)
            won = [r for r in cand if r["mean"] == best]
            for r in won:
                wins[r["policy"]] = wins.get(r["policy"], 0) + 1
            cells.append(", ".join(r["policy"] + ("*" if r["significant"] else "")
                                   for r in won))
        lines.append(f"| {vec} | " + " | ".join(cells) + " |")
    order = sorted(wins.items(), key=lambda kv: (-kv[1], policies.index(kv[0])))
    lines += ["", "Cells won: " + ", ".join(f"{p} {n}" for p, n in order) + " (`*`: the "
              "winner differs from the expert significantly, paired 95 % interval)."]
    return lines


def write_sweep_report(out_dir: str | Path) -> dict[str, Path]:
    """Figures and ``report.md`` of the sweep in ``out_dir``; returns the paths written."""
    out = Path(out_dir)
    manifest = _read_manifest(out)
    rows = _read_summary(out)
    settings = manifest["settings"]
    policies = [p["label"] for p in settings["policies"]]
    names = {p["label"]: p["name"] for p in settings["policies"]}
    models = {p["label"]: p.get("model_path") for p in settings["policies"]}
    vectors = [v["label"] for v in manifest["vectors"]]
    loads = manifest["loads"]
    files: dict[str, Path] = {}
    for metric in FIGURE_METRICS:
        files[f"figure_{metric}"] = _figure(out, metric, rows, vectors, policies)

    runs = settings["runs"]
    lines = ["# Sweep: every policy across loads and rate assignments", "",
             f"Scenario `{manifest.get('config') or 'embedded'}`; {len(vectors)} rates "
             f"vector(s) × {len(loads)} load(s) = {len(manifest['cells'])} cells; "
             f"{len(policies)} policies × {len(runs)} paired runs (runs {runs[0]}–{runs[-1]}) "
             f"× {settings['frames']} frames × "
             f"{settings['scenario']['events_per_frame']} events, {settings['engine']} engine. "
             "Every policy of a cell faces the same packets (paired runs); a difference "
             "against the expert is taken run by run, its 95 % interval is Student's t over "
             "the runs. Per-frame metrics are per-run means over frames, EDT median the "
             "per-run median over frames.", "",
             "## The rates vectors (before the load scales them)", "",
             "| rates | λ per UE | what |", "|---|---|---|"]
    lines += [f"| {v['label']} | {', '.join(f'{r:g}' for r in v['rates'])} | {v['source']} |"
              for v in manifest["vectors"]]
    lines += ["", "## The policies", "", "| policy | what it does |", "|---|---|"]
    for p in policies:
        what = POLICY_DESCRIPTIONS.get(names[p], "")
        if models[p]:
            what += f" (checkpoint `{models[p]}`)"
        lines.append(f"| {p} | {what} |")
    lines += ["", "## Who wins where", "",
              "The policy with the best mean in each cell (fewest drops, highest EDT, least "
              "energy, fewest switches); the expert is included.", ""]
    for metric in ("dropped", "edt", "edt_median", "energy", "switches"):
        lines += [f"### {FIGURE_METRICS[metric][0]}", "",
                  *_winners(rows, metric, vectors, loads, policies), "",
                  f"![{metric}](figures/{metric}.png)", ""]
    lines += ["### closed-loop agreement with the expert", "",
              "![agreement](figures/agreement.png)", ""]
    lines += _against_expert(rows, vectors, loads, policies)
    lines += _targets(rows, policies, names)
    text = "\n".join(lines) + "\n"
    files["report"] = out / "report.md"
    write_atomic(files["report"], text)
    return files


def _get(rows: list[dict[str, Any]], vec: str, load: float, pol: str,
         metric: str) -> dict[str, Any] | None:
    for r in rows:
        if (r["rates"] == vec and r["load"] == load and r["policy"] == pol
                and r["metric"] == metric):
            return r
    return None


def _against_expert(rows: list[dict[str, Any]], vectors: Sequence[str], loads: Sequence[float],
                    policies: Sequence[str]) -> list[str]:
    lines = ["## Against the expert, cell by cell", "",
             "Relative paired differences (policy − expert) / expert mean, with their 95 % "
             "intervals; agreement is the mean over runs of the fraction of decisions equal "
             "to the expert's on the same observation.", ""]
    for pol in policies:
        if pol == "expert":
            continue
        lines += [f"### {pol}", "",
                  "| rates | load | agreement [95 % CI] | drops | median EDT | mean EDT | "
                  "energy |", "|---|---|---|---|---|---|---|"]
        for vec in vectors:
            for load in loads:
                a = _get(rows, vec, load, pol, "agreement")
                if a is None:
                    continue
                cells = []
                for m in ("dropped", "edt_median", "edt", "energy"):
                    r = _get(rows, vec, load, pol, m)
                    cells.append("–" if r is None else _relative_cell(r))
                lines.append(f"| {vec} | {load:g} | {100 * a['mean']:.2f} % "
                             f"[{100 * a['ci_low']:.2f}, {100 * a['ci_high']:.2f}] | "
                             + " | ".join(cells) + " |")
        lines.append("")
    return lines


def _relative_cell(r: dict[str, Any]) -> str:
    """A summary row's relative difference and interval; where the expert's mean is 0 (a cell
    where it drops nothing), the policy's own mean instead: "none, as the expert" or how many."""
    if r["expert_mean"] == 0:
        return ("none, as the expert" if r["mean"] == 0 else
                f"{r['mean']:.3g} against none")
    return (f"{_pct(r['relative_difference'], 1)} [{_pct(r['relative_ci_low'], 1)}, "
            f"{_pct(r['relative_ci_high'], 1)}]")


def within_relative(r: dict[str, Any], limit: float) -> tuple[bool, bool]:
    """Whether a summary row's policy is within ``limit`` of the expert, by the mean and by the
    whole 95 % interval of the relative paired difference. Where the expert's mean is 0 (no
    drops in any of its runs: light load) a relative difference does not exist; the target is
    then the same, none in any run: the policy's mean 0 (with its interval [0, 0] for the
    second)."""
    if r["expert_mean"] == 0:
        none = r["mean"] == 0
        return none, none and r["ci_low"] == 0 and r["ci_high"] == 0
    rel, lo, hi = r["relative_difference"], r["relative_ci_low"], r["relative_ci_high"]
    point = not math.isnan(rel) and abs(rel) <= limit
    ci = not (math.isnan(lo) or math.isnan(hi)) and -limit <= lo and hi <= limit
    return point, ci


def learner_targets(rows: list[dict[str, Any]], policy: str) -> dict[str, Any]:
    """``policy``'s cells against ``TARGETS`` in the ``summary.csv`` rows: its agreement per
    cell, its lowest cell, and how many cells meet each target by the mean (``*_point``) and
    by the whole 95 % interval (``*_ci``)."""
    lim, mine = TARGETS["relative"], [r for r in rows if r["policy"] == policy]
    ag = [r for r in mine if r["metric"] == "agreement"]
    cells = [{"rates": r["rates"], "load": r["load"], "agreement": r["mean"],
              "ci_low": r["ci_low"], "ci_high": r["ci_high"]} for r in ag]
    out: dict[str, Any] = {
        "cells": cells, "lowest": min(cells, key=lambda c: c["agreement"]) if cells else None,
        "agreement_99_point": sum(1 for c in cells if c["agreement"] >= TARGETS["agreement"]),
        "agreement_99_ci": sum(1 for c in cells if not math.isnan(c["ci_low"])
                               and c["ci_low"] >= TARGETS["agreement"])}
    for metric, key in (("dropped", "dropped_2pct"), ("edt_median", "edt_median_2pct")):
        rs = [r for r in mine if r["metric"] == metric]
        met = [within_relative(r, lim) for r in rs]
        out[f"{key}_point"] = sum(1 for point, _ in met if point)
        out[f"{key}_ci"] = sum(1 for _, ci in met if ci)
    return out


def _targets(rows: list[dict[str, Any]], policies: Sequence[str],
             names: dict[str, str]) -> list[str]:
    learners = [p for p in policies if names[p] == "bc"]
    if not learners:
        return []
    lines = ["## Learners against issue 12's targets", "",
             "Agreement ≥ 99 % in every cell; drops and median EDT within 2 % of the "
             "expert's. *point*: the cells whose mean meets the target; *CI*: the cells "
             "where the whole 95 % interval does (agreement's lower bound ≥ 99 %, the "
             "relative difference's interval inside ±2 %). Where the expert drops nothing "
             "(light load), the drops target is none either, in every run.", "",
             "| learner | cells | agreement ≥ 99 % point / CI | lowest agreement | drops "
             "±2 % point / CI | median EDT ±2 % point / CI | worst cell (agreement) |",
             "|---|---|---|---|---|---|---|"]
    for pol in learners:
        t = learner_targets(rows, pol)
        worst = t["lowest"]
        lines.append(f"| {pol} | {len(t['cells'])} | {t['agreement_99_point']} / "
                     f"{t['agreement_99_ci']} | "
                     + (f"{100 * worst['agreement']:.2f} %" if worst else "–")
                     + f" | {t['dropped_2pct_point']} / {t['dropped_2pct_ci']} | "
                     f"{t['edt_median_2pct_point']} / {t['edt_median_2pct_ci']} | "
                     + (f"{worst['rates']} × {worst['load']:g}" if worst else "–") + " |")
    lines.append("")
    return lines
