"""One run-status record and one ``summary.json`` for every engine.

The direct engine, the in-process graph and the separate-process BS all describe a run with
``RunStatus`` and write ``summary.json`` with ``summary_dict`` / ``write_summary``, so the file
has the same keys whoever wrote it:

``engine``, ``policy``, ``completed``, ``interrupted``, ``failure`` (``null``, or what stopped
the emulation: see ``Failure``), ``exit_code``, ``scenario``, ``seed``, ``runs`` (one
``RunStatus.as_dict`` per run that ran, the last one possibly unfinished), ``totals`` (over the
frames of ``frames.csv``), ``events`` (events of those runs, i.e. of the frames kept plus the
unfinished tail of an interrupted run), ``wall_time``, ``run_time``, ``events_per_second``,
``versions``, and whatever an engine adds under ``extra`` keys.

Only frames and events that really ran are counted: an attempt of a run that a lost node cut
short and that was then re-run is not (its count is ``attempts - 1`` in the run's row).
"""

from __future__ import annotations

import json
import platform
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from .config import ScenarioConfig
from .metrics import FrameMetrics
from .output import write_json_atomic

__all__ = ["RunStatus", "Failure", "END_REASONS", "totals", "summary_dict", "write_summary",
           "read_summary"]

#: How a run can end: all its events; the UAV's battery ran out; a stop (Ctrl-C, SIGTERM)
#: ended it early; a node stopped answering and did not come back (separate processes).
END_REASONS = ("completed", "battery_depleted", "interrupted", "node_lost", "inconsistent")


@dataclass
class RunStatus:
    """How one run ended (``frames``: its rows, in order; not part of ``as_dict``)."""

    run: int
    frames: list[FrameMetrics] = field(default_factory=list)
    events: int = 0
    end_reason: str = "completed"
    longest_session: int = 0
    end_time: float = 0.0
    attempts: int = 1

    @property
    def finished(self) -> bool:
        """Whether the run ran to its end (every event, or an empty battery)."""
        return self.end_reason in ("completed", "battery_depleted")

    def as_dict(self) -> dict[str, Any]:
        """The run's row of ``summary.json``."""
        return {"run": self.run, "events": self.events, "end_reason": self.end_reason,
                "longest_session": self.longest_session, "end_time": self.end_time,
                "frames": len(self.frames), "attempts": self.attempts}

    @classmethod
    def from_dict(cls, row: Mapping[str, Any]) -> RunStatus:
        """A row of ``summary.json`` back (without its frames)."""
        return cls(run=int(row["run"]), events=int(row["events"]),
                   end_reason=str(row["end_reason"]),
                   longest_session=int(row["longest_session"]),
                   end_time=float(row["end_time"]), attempts=int(row.get("attempts", 1)))


@dataclass(frozen=True)
class Failure:
    """What stopped an emulation early: ``reason`` (``node_lost``: a node stopped answering
    and did not come back within ``rejoin_timeout``; ``inconsistent``: answers that cannot be
    right, in ``max_attempts`` attempts of a run; ``not_ready``: the graph never became
    ready), the ``node`` and ``topic`` the BS waited for, where (``run``, ``frame``, ``event``;
    -1 before the first event), how long it waited (wall seconds) and a sentence for people."""

    reason: str
    node: str
    topic: str
    run: int
    frame: int
    event: int
    waited: float
    message: str

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def totals(frames: Sequence[FrameMetrics], runs: Sequence[RunStatus | Mapping[str, Any]],
           ) -> dict[str, float]:
    """Sums and means over ``frames`` (the rows of ``frames.csv``)."""
    n = len(frames) or 1

    def longest(r: RunStatus | Mapping[str, Any]) -> int:
        return int(r.longest_session if isinstance(r, RunStatus) else r["longest_session"])

    return {
        "frames": len(frames),
        "delivered": sum(r.delivered for r in frames),
        "dropped": sum(r.dropped for r in frames),
        "energy": sum(r.energy for r in frames),
        "service_time": sum(r.service_time for r in frames),
        "switches": sum(r.switches for r in frames),
        "moves": sum(r.moves for r in frames),
        "mean_edt": sum(r.edt for r in frames) / n,
        "mean_dropped_per_frame": sum(r.dropped for r in frames) / n,
        "mean_energy_per_frame": sum(r.energy for r in frames) / n,
        "longest_session": max((longest(r) for r in runs), default=0),
    }


def summary_dict(*, engine: str, policy: str, scenario: ScenarioConfig,
                 runs: Sequence[RunStatus | Mapping[str, Any]],
                 frames: Sequence[FrameMetrics], wall_time: float, run_time: float = 0.0,
                 completed: bool, interrupted: bool, failure: Failure | None = None,
                 exit_code: int = 0, extra: Mapping[str, Any] | None = None,
                 ) -> dict[str, Any]:
    """The content of ``summary.json`` (see the module docstring for the keys)."""
    from .version import __version__

    rows = [r.as_dict() if isinstance(r, RunStatus) else dict(r) for r in runs]
    events = sum(int(r["events"]) for r in rows)
    t = run_time or wall_time
    out: dict[str, Any] = {
        "engine": engine,
        "policy": policy,
        "completed": completed,
        "interrupted": interrupted,
        "failure": failure.as_dict() if failure is not None else None,
        "exit_code": exit_code,
        "scenario": scenario.to_parameters(),
        "seed": scenario.seed,
        "runs": rows,
        "totals": totals(frames, rows),
        "events": events,
        "wall_time": wall_time,
        "run_time": run_time,
        "events_per_second": events / t if t > 0 else 0.0,
        "versions": {"unvail": __version__, "python": platform.python_version()},
    }
    if extra:
        out.update(extra)
    return out


def write_summary(path: str | Path, **kwargs: Any) -> dict[str, Any]:
    """``summary_dict(**kwargs)`` written atomically to ``path``; returns it."""
    content = summary_dict(**kwargs)
    write_json_atomic(path, content)
    return content


def read_summary(path: str | Path) -> dict[str, Any]:
    """A ``summary.json`` back (``ValueError`` if it is not a JSON object)."""
    with open(path, encoding="utf-8") as f:
        content = json.load(f)
    if not isinstance(content, dict):
        raise ValueError(f"{path} is not a summary (not a JSON object)")
    return content
