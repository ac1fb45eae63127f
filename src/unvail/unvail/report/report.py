"""Figures and ``report.md`` of an evaluation folder (what ``write_evaluation`` wrote).

Everything is read back from the folder's files (``metrics.json`` and the CSVs), so a report
can be rebuilt without running anything. Each figure is a PNG drawn with matplotlib's
object-oriented API on the Agg canvas (no pyplot, no display, no global backend change), and
the numbers drawn in it are written beside it as a CSV of the same name.

The paper's numbers (SPEC.md, "The paper's reported results") stand beside ours.
"""

from __future__ import annotations

import csv
import io
import json
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from unvail_model.errors import UnvailError
from unvail_model.output import write_atomic
from unvail_policy.dagger import round_of

from .tables import csv_text, fixed, markdown_table, number, pct, rel, run_ranges

__all__ = [
    "PAPER_RESULTS",
    "TARGETS",
    "ReportError",
    "render_figures",
    "report_sections",
    "write_report",
    "write_pipeline_report",
]

#: SPEC.md, "The paper's reported results".
PAPER_RESULTS: dict[str, Any] = {
    "train": {"accuracy": 0.9871, "loss": 0.0350},
    "validation": {"accuracy": 0.9847, "loss": 0.0391},
    "test": {"accuracy": 0.9752, "loss": 0.0937},
    "changed_rates": {"accuracy": 0.7944, "loss": 20.78},
    "longest_session": {"expert": 160, "learner": 158},
}

#: The issue's targets: test accuracy per feature set; closed-loop EDT and drops within 2 %.
TARGETS: dict[str, Any] = {"test_accuracy": {"full": 0.995, "paper": 0.975},
                           "closed_loop_relative": 0.02}

_METRIC_TITLES = {
    "edt": "EDT per frame", "dropped": "drops per frame", "energy": "energy per frame",
    "longest_session": "longest session per frame",
}
_EXPERT_STYLE = {"color": "#1f77b4", "label": "expert"}
_LEARNER_STYLE = {"color": "#d62728", "label": "learner (BC)"}


class ReportError(UnvailError):
    """The evaluation folder lacks what a report needs; the message names the file."""


# -- reading ----------------------------------------------------------------------------------
def _read_metrics(eval_dir: Path) -> dict[str, Any]:
    path = eval_dir / "metrics.json"
    try:
        data: dict[str, Any] = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError as err:
        raise ReportError(f"{path} does not exist; run 'unvail evaluate --out {eval_dir}' "
                          "first") from err
    except (OSError, json.JSONDecodeError) as err:
        raise ReportError(f"{path} is unreadable ({err}); rerun the evaluation") from err
    if data.get("format") != "unvail-evaluation":
        raise ReportError(f"{path} is not an unvail evaluation (format "
                          f"{data.get('format')!r})")
    return data


def _read_csv(path: Path) -> list[dict[str, str]]:
    try:
        with open(path, newline="", encoding="utf-8") as f:
            return list(csv.DictReader(f))
    except FileNotFoundError as err:
        raise ReportError(f"{path} does not exist; rerun the evaluation") from err


def _write_csv(path: Path, header: Sequence[str], rows: Sequence[Sequence[Any]]) -> Path:
    write_atomic(path, csv_text(header, rows))
    return path


def _figure(rows: int, cols: int, size: tuple[float, float]) -> tuple[Any, Any]:
    from matplotlib.figure import Figure

    fig = Figure(figsize=size, dpi=110, layout="constrained")
    axes = fig.subplots(rows, cols, squeeze=False)
    return fig, axes


def _integer_x(ax: Any) -> None:
    from matplotlib.ticker import MaxNLocator

    ax.xaxis.set_major_locator(MaxNLocator(integer=True))


def _save(fig: Any, path: Path) -> Path:
    png = io.BytesIO()
    fig.savefig(png, format="png")
    write_atomic(path, png.getvalue())
    return path


# -- figures ----------------------------------------------------------------------------------
def _training_figure(out: Path, history: list[dict[str, Any]]) -> list[Path]:
    if not history:
        return []
    cols = ("epoch", "loss", "val_loss", "accuracy", "val_accuracy", "learning_rate")
    csv_path = _write_csv(out / "training_curves.csv", cols,
                          [[h.get(c) for c in cols] for h in history])
    epochs = [int(h["epoch"]) for h in history]
    fig, ax = _figure(1, 2, (10, 3.8))
    a, b = ax[0]
    a.plot(epochs, [number(h["loss"]) for h in history], marker=".", label="training")
    a.plot(epochs, [number(h["val_loss"]) for h in history], marker=".", label="validation")
    a.axhline(PAPER_RESULTS["train"]["loss"], color="gray", ls="--", lw=1,
              label="paper, training (final)")
    a.set(xlabel="epoch", ylabel="cross-entropy loss", title="loss", yscale="log")
    _integer_x(a)
    _integer_x(b)
    a.grid(alpha=0.3)
    a.legend()
    b.plot(epochs, [100 * number(h["accuracy"]) for h in history], marker=".", label="training")
    b.plot(epochs, [100 * number(h["val_accuracy"]) for h in history], marker=".",
           label="validation")
    b.axhline(100 * PAPER_RESULTS["validation"]["accuracy"], color="gray", ls="--", lw=1,
              label="paper, validation (final)")
    b.set(xlabel="epoch", ylabel="accuracy (%)", title="accuracy")
    b.grid(alpha=0.3)
    b.legend(loc="lower right")
    return [_save(fig, out / "training_curves.png"), csv_path]


def _confusion_figure(out: Path, matrix: list[list[int]] | None, source: str | None
                      ) -> list[Path]:
    if not matrix:
        return []
    n = len(matrix)
    totals = [sum(r) or 1 for r in matrix]
    fig, ax = _figure(1, 1, (5.2, 4.4))
    a = ax[0][0]
    share = [[100.0 * v / totals[i] for v in row] for i, row in enumerate(matrix)]
    im = a.imshow(share, cmap="Blues", vmin=0, vmax=100)
    for i in range(n):
        for j in range(n):
            a.text(j, i, f"{matrix[i][j]}\n{share[i][j]:.1f}%", ha="center", va="center",
                   fontsize=8, color="white" if share[i][j] > 60 else "black")
    a.set(xticks=range(n), yticks=range(n), xlabel="learner's UE", ylabel="expert's UE",
          title=f"confusion matrix ({source or 'unknown set'})")
    a.title.set_fontsize(9)
    fig.colorbar(im, ax=a, label="share of the expert's row (%)")
    csv_path = out / "confusion.csv"  # written by write_evaluation; rewritten if absent
    if not csv_path.exists():
        _write_csv(csv_path, ("expert_ue", *[f"learner_ue_{j}" for j in range(n)]),
                   [(i, *row) for i, row in enumerate(matrix)])
    return [_save(fig, out / "confusion.png"), csv_path]


def _per_frame_means(rows: list[dict[str, str]], column: str) -> tuple[list[int], list[float]]:
    sums: dict[int, list[float]] = {}
    for r in rows:
        sums.setdefault(int(r["frame"]), []).append(number(r[column]))
    frames = sorted(sums)
    return frames, [sum(sums[f]) / len(sums[f]) for f in frames]


def _closed_loop_figure(out: Path, label: str, rows: list[dict[str, str]],
                        title: str) -> list[Path]:
    if not rows:
        return []
    runs = len({r["run"] for r in rows})
    fig, ax = _figure(2, 2, (11, 7))
    table: dict[str, list[float]] = {}
    frames: list[int] = []
    for a, metric in zip([ax[0][0], ax[0][1], ax[1][0], ax[1][1]], _METRIC_TITLES,
                         strict=True):
        frames, e = _per_frame_means(rows, f"expert_{metric}")
        _, lr = _per_frame_means(rows, f"learner_{metric}")
        table[f"expert_{metric}"], table[f"learner_{metric}"] = e, lr
        a.plot(frames, e, lw=1.8, **_EXPERT_STYLE)
        a.plot(frames, lr, lw=1.2, ls="--", **_LEARNER_STYLE)
        a.set(xlabel="frame", title=_METRIC_TITLES[metric])
        _integer_x(a)
        if metric == "edt" and min(e + lr) > 0:
            a.set_yscale("log")
        a.grid(alpha=0.3)
        a.legend(fontsize=8)
    fig.suptitle(f"{title}: expert vs learner, paired seeds"
                 + (f" (mean of {runs} runs)" if runs > 1 else ""))
    header = ["frame", *table]
    csv_path = _write_csv(out / f"closed_loop_{label}.csv", header,
                          [[f, *[table[k][i] for k in table]] for i, f in enumerate(frames)])
    return [_save(fig, out / f"closed_loop_{label}.png"), csv_path]


def _new_rates_figure(out: Path, scenarios: dict[str, Any]) -> list[Path]:
    if len(scenarios) < 2:
        return []
    labels = list(scenarios)
    panels = [("edt", "mean EDT per frame"), ("dropped", "mean drops per frame"),
              ("energy", "mean energy per frame"),
              ("longest_session_run", "longest session (run)")]
    fig, ax = _figure(1, 5, (17, 3.9))
    x = list(range(len(labels)))
    w = 0.38
    rows: list[tuple[str, str, float, float | None, Any]] = []
    for a, (metric, title) in zip(ax[0][:4], panels, strict=True):
        e = [number(scenarios[s]["comparison"][metric]["expert"]) for s in labels]
        lr = [number(scenarios[s]["comparison"][metric]["learner"]) for s in labels]
        a.bar([i - w / 2 for i in x], e, w, **_EXPERT_STYLE)
        a.bar([i + w / 2 for i in x], lr, w, **_LEARNER_STYLE)
        a.set(xticks=x, title=title)
        a.set_xticklabels(labels, rotation=15, fontsize=8)
        a.grid(alpha=0.3, axis="y")
        for i, s in enumerate(labels):
            rows.append((s, metric, e[i], lr[i],
                         scenarios[s]["comparison"][metric]["relative_difference"]))
    ax[0][0].legend(fontsize=8)
    a = ax[0][4]
    acc = [100 * number((scenarios[s].get("accuracy") or {}).get("accuracy")) for s in labels]
    agr = [100 * number(scenarios[s].get("agreement")) for s in labels]
    a.bar([i - w / 2 for i in x], acc, w, color="#2ca02c", label="offline accuracy")
    a.bar([i + w / 2 for i in x], agr, w, color="#9467bd", label="closed-loop agreement")
    a.axhline(100 * PAPER_RESULTS["changed_rates"]["accuracy"], color="gray", ls="--", lw=1,
              label="paper, changed rates")
    a.set(xticks=x, title="learner vs expert decisions (%)", ylim=(0, 150),
          yticks=range(0, 101, 20))
    a.set_xticklabels(labels, rotation=15, fontsize=8)
    a.grid(alpha=0.3, axis="y")
    a.legend(fontsize=7, loc="upper center")
    for i, s in enumerate(labels):
        rows.append((s, "offline_accuracy", acc[i] / 100, None, None))
        rows.append((s, "closed_loop_agreement", agr[i] / 100, None, None))
    fig.suptitle("the paper scenario and the new-rates scenarios")
    csv_path = _write_csv(out / "new_rates.csv",
                          ("scenario", "metric", "expert", "learner", "relative_difference"),
                          rows)
    return [_save(fig, out / "new_rates.png"), csv_path]


def render_figures(eval_dir: str | Path) -> list[Path]:
    """Draw every figure of ``eval_dir`` (and its CSV); returns the files written."""
    out = Path(eval_dir)
    m = _read_metrics(out)
    files = _training_figure(out, m.get("history") or [])
    conf = m.get("confusion") or {}
    files += _confusion_figure(out, conf.get("matrix"), conf.get("source"))
    for label, s in (m.get("scenarios") or {}).items():
        rates = ", ".join(f"{r:g}" for r in s["arrival_rates"])
        files += _closed_loop_figure(out, label, _read_csv(out / f"frames_{label}.csv"),
                                     f"{label} (λ = {rates})")
    files += _new_rates_figure(out, m.get("scenarios") or {})
    return files


# -- markdown ---------------------------------------------------------------------------------
def _img(prefix: str, name: str, alt: str, eval_dir: Path) -> str:
    return f"![{alt}]({prefix}{name})" if (eval_dir / name).exists() else ""


def _ok(flag: bool | None) -> str:
    return "–" if flag is None else ("yes" if flag else "**no**")


def dagger_section(summary: dict[str, Any] | None, h: str) -> list[str]:
    """Markdown lines on what DAgger did (empty without DAgger)."""
    if not summary or not summary.get("rounds"):
        return []
    cfg = summary.get("config") or {}
    rounds = summary["rounds"]
    trained = [r for r in rounds if r.get("total_samples")]
    out = ["", f"{h}# DAgger", "",
           f"After the behavioural cloning, {len(trained)} DAgger round(s) (Ross, Gordon & "
           f"Bagnell 2011): each ran the current learner in closed loop on {cfg.get('runs')} "
           f"fresh run(s) of {cfg.get('frames')} frame(s) (neither training, test nor "
           "evaluation runs; direct engine, recorded as bags), labelled every state it "
           "visited with the expert's decision (`unvail dataset --label expert`)"
           + (f", added {cfg['augment']} perturbed cop{'y' if cfg['augment'] == 1 else 'ies'}"
              " of each, labelled by the expert too (`unvail_policy.dagger.perturbed_states`: "
              "queue lengths moved by a few packets, the active UE kept or redrawn)"
              if cfg.get("augment") else "")
           + ", added them to all earlier data and retrained "
           + (f"({cfg.get('epochs')} epochs, warm-started from the previous weights"
              + (f", learning rate {cfg['learning_rate']:g}" if cfg.get("learning_rate")
                 else "") + ")." if cfg.get("warm_start", True) else
              "from scratch with the full recipe.")
           + " Row i's states were visited by the learner of row i − 1 (row 1's by the "
           "behavioural-cloning learner); its agreement is that learner's closed-loop agreement "
           "with the expert on the states it visited (the evaluation below uses other runs)."
           + (" The last row measures the final learner and is not trained on." if
              len(rounds) > len(trained) else ""), ""]
    bc = summary.get("behavioural_cloning") or {}
    demo = sum(int((bc.get(k) or {}).get("samples") or 0) for k in ("train", "validation"))
    rows = [[0, "–", "–", "–", "–", demo or "–",
             pct((bc.get("test") or {}).get("accuracy")), "behavioural cloning"]]
    for r in rounds:
        test = (r.get("metrics") or {}).get("test") or {}
        visited = r.get("states_visited") or r["samples_added"]
        copies = r["samples_added"] - visited
        rows.append([round_of(r), run_ranges(r.get("runs") or []) or "–",
                     visited, copies, pct(r.get("agreement")),
                     r.get("total_samples") or "–", pct(test.get("accuracy")),
                     f"{r['relabelled']} relabelled" + ("" if r.get("total_samples")
                                                        else "; final learner, not trained")])
    out += [markdown_table(("round", "runs", "states visited", "perturbed copies",
                    "closed-loop agreement", "trained on", "test accuracy", "note"), rows), ""]
    return out


def report_sections(eval_dir: str | Path, *, prefix: str = "", level: int = 2,
                    title: str | None = None) -> str:
    """The report of ``eval_dir`` as markdown; image links get ``prefix`` (a relative path
    from the document the text goes into to ``eval_dir``, ending in ``/``, or empty)."""
    d = Path(eval_dir)
    m = _read_metrics(d)
    h = "#" * level
    features = m.get("features") or "?"
    settings = m.get("settings") or {}
    scenarios: dict[str, Any] = m.get("scenarios") or {}
    history = m.get("history") or []
    parts = [f"{h} {title or f'Learner with {features!r} features'}", ""]
    parts.append(f"Checkpoint `{m.get('model')}`, features `{features}`; closed loop in the "
                 f"**{settings.get('engine')}** engine from run {settings.get('first_run')}.")
    if history:
        bc = [r for r in history if not r.get("dagger_round")]
        more = len(history) - len(bc)
        parts.append(f"Trained for {len(bc)} epochs"
                     + (" (the paper: 40)" if len(bc) != 40 else " (as the paper)")
                     + (f", then {more} epochs of DAgger retraining." if more else "."))
    parts.append("")

    # training
    training = m.get("training") or {}
    parts += [f"{h}# Accuracy and loss", ""]
    rows = []
    for name in ("train", "validation", "test"):
        t = training.get(name) or {}
        p = PAPER_RESULTS[name]
        rows.append([name, pct(t.get("accuracy")), fixed(t.get("loss")),
                     t.get("samples", "–") or "–", pct(p["accuracy"]), fixed(p["loss"])])
    parts += [markdown_table(("set", "accuracy", "loss", "samples", "paper accuracy",
                              "paper loss"), rows), ""]
    test_acc = (training.get("test") or {}).get("accuracy")
    target = TARGETS["test_accuracy"].get(features)
    if target is not None and test_acc is not None:
        parts.append(f"Target test accuracy for `{features}` features: {pct(target)} — "
                     f"reached: {_ok(test_acc >= target)}.")
    if not training.get("test"):
        parts.append("No test set was given: the test accuracy needs runs never trained on.")
    parts.append("Loss is the mean categorical cross-entropy (natural log).")
    info = settings.get("training") or {}
    if info.get("seconds") is not None:
        samples = (training.get("train") or {}).get("samples")
        parts.append(f"Training took {number(info['seconds']):.1f} s on the CPU"
                     + (f" for {samples} training samples" if samples else "")
                     + f" ({info.get('steps', '?')} steps); the paper: under 30 min on a GPU "
                     "for 28 h of expert data.")
    parts += dagger_section(info.get("dagger"), h)
    parts += ["", _img(prefix, "training_curves.png", "loss and accuracy over epochs", d),
              _img(prefix, "confusion.png", "confusion matrix", d), ""]

    # closed loop, per scenario
    for i, (label, s) in enumerate(scenarios.items()):
        c = s["comparison"]
        rates = ", ".join(f"{r:g}" for r in s["arrival_rates"])
        parts += [f"{h}# Closed loop: {label} (λ = {rates})", ""]
        parts.append(f"{s['runs']} run(s) × {s['frames']} frames × {s['events_per_frame']} "
                     f"events, seed {s['seed']}; expert and learner on the same arrivals "
                     f"({s['paired_frames']} paired frames). Means over frames.")
        parts.append("")
        rows = []
        names = {"edt": "EDT", "edt_median": "EDT (median over frames)",
                 "delivered": "delivered", "dropped": "drops",
                 "energy": "energy", "service_time": "service time (s)",
                 "switches": "switches", "longest_session": "longest session (frame)",
                 "moves": "moves", "longest_session_run": "longest session (run)"}
        for metric, name in names.items():
            v = c.get(metric)
            if v is None:
                continue
            paper = ""
            if metric == "longest_session_run" and i == 0:
                ls = PAPER_RESULTS["longest_session"]
                paper = f"{ls['expert']} / {ls['learner']}"
            rows.append([name, fixed(v["expert"], 2), fixed(v["learner"], 2),
                         fixed(v["difference"], 2), rel(v["relative_difference"]), paper])
        parts += [markdown_table(("metric", "expert", "learner", "difference", "relative",
                          "paper (expert / BC)"), rows), ""]
        if i == 0:
            parts += ["The mean EDT per frame is dominated by the first frames: with few or "
                      "no drops the factor (1 + drops) is about 1, so a single early drop "
                      "halves a frame's EDT. The median over frames is less sensitive.", ""]
        acc = s.get("accuracy") or {}
        agreement = s.get("agreement")
        parts.append(f"Closed-loop agreement (the learner's UE equals the expert's on the "
                     f"states the learner visits): {pct(agreement)}. Offline accuracy on the "
                     f"expert's states of these runs: {pct(acc.get('accuracy'))} (loss "
                     f"{fixed(acc.get('loss'))}, {acc.get('samples', '–')} samples).")
        if i == 0:
            lim = TARGETS["closed_loop_relative"]
            ok = [abs(number(c[k]["relative_difference"])) <= lim for k in ("edt", "dropped")
                  if c[k]["relative_difference"] is not None]
            parts.append(f"Target: EDT and drops per frame within {100 * lim:.0f} % of the "
                         f"expert's — reached: {_ok(all(ok) if ok else None)}.")
        parts += ["", _img(prefix, f"closed_loop_{label}.png", f"closed loop, {label}", d), ""]

    # new rates
    if len(scenarios) > 1:
        parts += [f"{h}# Generalisation: changed arrival rates", ""]
        pr = PAPER_RESULTS["changed_rates"]
        rows = []
        for label, s in scenarios.items():
            c, acc = s["comparison"], s.get("accuracy") or {}
            rows.append([label, ", ".join(f"{r:g}" for r in s["arrival_rates"]),
                         pct(acc.get("accuracy")), fixed(acc.get("loss")),
                         pct(s.get("agreement")), rel(c["edt"]["relative_difference"]),
                         rel(c["dropped"]["relative_difference"]),
                         rel(c["energy"]["relative_difference"])])
        parts += [markdown_table(("scenario", "λ", "accuracy", "loss", "closed-loop agreement",
                          "EDT rel.", "drops rel.", "energy rel."), rows), ""]
        parts.append(f"The paper reports {pct(pr['accuracy'])} accuracy (loss {pr['loss']}) "
                     "on slightly changed arrival rates, without saying which set; the first "
                     "set above changes one rate (3 → 6), the second all of them. \"rel.\" is "
                     "the learner's mean per frame relative to the expert's.")
        parts += ["", _img(prefix, "new_rates.png", "new-rates comparison", d), ""]
    parts += [f"{h}# Files", "",
              "`metrics.json` (everything), `training_metrics.csv`, `confusion.csv`, "
              "`comparison.csv`, `scenario_accuracy.csv`, `frames_<scenario>.csv` (paired "
              "per-frame metrics), and beside each figure the CSV of what it draws. A packet "
              "counts in the frame it was delivered or dropped in (the authors' simulator: "
              "generated in); run averages agree.", ""]
    return "\n".join(p for p in parts if p is not None)


def write_report(eval_dir: str | Path) -> Path:
    """Render the figures and write ``eval_dir/report.md``; returns its path."""
    d = Path(eval_dir)
    render_figures(d)
    text = "# UnVAIL-ROS evaluation report\n\n" + report_sections(d, level=2)
    path = d / "report.md"
    write_atomic(path, text)
    return path


def write_pipeline_report(out_dir: str | Path, eval_dirs: Sequence[Path], header: str, *,
                          render: bool = True) -> Path:
    """``out_dir/report.md``: ``header`` (markdown) then each evaluation's sections, with
    figure links relative to ``out_dir``. ``render``: draw each evaluation's figures first
    (skip it when ``write_report`` already did)."""
    out = Path(out_dir)
    parts = [header.rstrip(), ""]
    for d in eval_dirs:
        if render:
            render_figures(d)
        rel = os.path.relpath(d, out).replace(os.sep, "/")
        parts.append(report_sections(d, prefix=f"{rel}/", level=2))
    path = out / "report.md"
    write_atomic(path, "\n".join(parts))
    return path
