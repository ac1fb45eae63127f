"""``report.md`` of a demonstration's evaluation: the person, their learner and the expert.

Read back from ``demonstration.json`` (``unvail.runs.demonstrate.evaluate_demonstration``)
so it can be rebuilt without running anything. Two figures (matplotlib, Agg canvas, no
pyplot): the per-frame EDT and drops of the three, and the person-vs-expert agreement over the
longest queue, with the numbers beside each as a CSV of the same name.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path
from typing import Any

from unvail_model.errors import UnvailError

from .tables import markdown_table, pct

__all__ = ["write_demonstration_report", "demonstration_sections"]

_WHO = (("person", "the person", "#2ca02c"), ("learner", "learner of the person (BC)",
                                               "#d62728"), ("expert", "expert", "#1f77b4"))


def _figure(rows: int, cols: int, size: tuple[float, float]) -> tuple[Any, Any]:
    from matplotlib.figure import Figure

    fig = Figure(figsize=size, dpi=110, layout="constrained")
    return fig, fig.subplots(rows, cols, squeeze=False)


def _csv(path: Path, header: list[str], rows: list[list[Any]]) -> None:
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(header)
        w.writerows(rows)


def _frames_figure(out: Path, data: dict[str, Any]) -> Path:
    rows = data["per_frame"]
    fig, axes = _figure(1, 2, (9.0, 3.4))
    x = [r["frame"] for r in rows]
    for ax, metric, title in ((axes[0][0], "edt", "EDT per frame"),
                              (axes[0][1], "dropped", "drops per frame")):
        for key, label, color in _WHO:
            ax.plot(x, [r[f"{metric}_{key}"] for r in rows], marker="o", color=color,
                    label=label)
        ax.set_title(title)
        ax.set_xlabel("frame")
        ax.set_xticks(x)
        if metric == "edt":
            ax.set_yscale("log")
    axes[0][0].legend(fontsize="small")
    path = out / "demonstration_frames.png"
    fig.savefig(path)
    header = ["frame"] + [f"{m}_{k}" for m in ("edt", "dropped") for k, _, _ in _WHO]
    _csv(path.with_suffix(".csv"), header, [[r[h] for h in header] for r in rows])
    return path


def _agreement_figure(out: Path, data: dict[str, Any]) -> Path:
    bins = data["person_vs_expert"]["by_longest_queue"]
    fig, axes = _figure(1, 1, (6.0, 3.2))
    ax = axes[0][0]
    labels = list(bins)
    values = [100 * (bins[b]["agreement"] or 0.0) for b in labels]
    ax.bar(range(len(labels)), values, color="#2ca02c")
    for i, b in enumerate(labels):  # how many events each bar is about
        ax.text(i, values[i] + 2, str(bins[b]["events"]), ha="center", fontsize="x-small")
    ax.set_xticks(range(len(labels)))
    ax.set_xticklabels(labels, rotation=45, ha="right", fontsize="small")
    ax.set_ylim(0, 110)
    ax.set_ylabel("% of events")
    ax.set_xlabel("longest queue (packets)")
    ax.set_title("the person chose what the expert would (numbers: events)")
    path = out / "demonstration_agreement.png"
    fig.savefig(path)
    _csv(path.with_suffix(".csv"), ["longest_queue", "events", "agreement"],
         [[b, bins[b]["events"], bins[b]["agreement"]] for b in labels])
    return path


def demonstration_sections(data: dict[str, Any], *, level: int = 2) -> list[str]:
    """The report's markdown lines (figures referenced by file name)."""
    h = "#" * level
    means = data["means"]
    pve = data["person_vs_expert"]
    lines = [f"{h} The person, the learner of the person and the expert", "",
             f"Run {data['run']} of the scenario (seed {data['seed']}), the {data['frames']} "
             f"frame(s) the person finished; the learner and the expert flew the same run "
             f"(same seed, same traffic) in closed loop ({data['engine']} engine).", ""]
    rows = [[label, f"{means[k]['edt']:.2f}", f"{means[k]['dropped']:.1f}",
             f"{means[k]['delivered']:.1f}", f"{means[k]['energy']:.1f}",
             f"{means[k]['switches']:.1f}"] for k, label, _ in _WHO]
    lines += [markdown_table(("who", "EDT / frame", "drops / frame", "delivered / frame",
                              "energy / frame", "switches / frame"), rows), "",
              "EDT is the energy/delay throughput L·D / ((1 + drops)·T·E): higher is better; "
              "a frame without drops weighs about a hundred times one with, so one early "
              "mistake moves the mean a lot.", "",
              "![per-frame EDT and drops](demonstration_frames.png)", ""]
    d = data.get("decisions") or {}
    lv = data["learner_vs_person"]
    lines += [f"Decisions of the demonstration: {d.get('human', 0)} by the person, "
              f"{d.get('autopilot', 0)} by the autopilot (the expert), {d.get('default', 0)} "
              "by the default (the longest queue, before the person's first choice).", "",
              f"The learner chooses the person's UE on {pct(lv['accuracy'])} of the person's "
              f"{lv['events']} recorded states; in its own closed loop it agrees with the "
              f"expert on {pct(data['learner_vs_expert_closed_loop'])} of its decisions.", "",
              f"{h}# Where the person and the expert disagree", "",
              f"On the person's states the expert would have chosen the same UE at "
              f"{pct(pve['agreement']['agreement'])} of {pve['events']} events.", ""]
    n = len(pve["confusion"])
    lines += ["Confusion matrix (rows: the UE the person served; columns: the UE the expert "
              "would have served on the same state):", "",
              markdown_table(["person \\ expert", *[f"UE {j}" for j in range(n)]],
                             [[f"UE {i}", *pve["confusion"][i]] for i in range(n)]), ""]
    t = pve["thresholds"]
    lines += [f"Agreement over the queue state, by the expert's rules (threshold "
              f"{t['service_threshold']} packets, near full: within {t['overflow_margin']} of "
              f"{t['queue_limit']}):", "",
              markdown_table(("state", "events", "agreement"),
                             [[k, v["events"], pct(v["agreement"])]
                              for k, v in pve["by_region"].items()]), ""]
    if pve.get("by_demonstrator"):
        lines += [markdown_table(("decided by", "events", "agreement with the expert"),
                                 [[k, v["events"], pct(v["agreement"])]
                                  for k, v in pve["by_demonstrator"].items()]), ""]
    lines += ["![agreement over the longest queue](demonstration_agreement.png)", ""]
    return lines


def write_demonstration_report(out_dir: str | Path) -> Path:
    """Figures and ``report.md`` from ``out_dir/demonstration.json``; returns the report."""
    out = Path(out_dir)
    src = out / "demonstration.json"
    try:
        data = json.loads(src.read_text())
    except (OSError, ValueError) as err:
        raise UnvailError(f"cannot read {src} ({err}); run 'unvail evaluate --demonstration "
                          "DIR --model M --out OUT' first") from err
    _frames_figure(out, data)
    _agreement_figure(out, data)
    report = out / "report.md"
    from unvail_model.output import write_atomic

    write_atomic(report, "\n".join(["# Demonstration report", "",
                                         *demonstration_sections(data)]) + "\n")
    return report
