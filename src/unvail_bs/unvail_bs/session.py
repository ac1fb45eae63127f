"""What a BS keeps of its session on disk and asks of the graph: a resumed BS's finished runs
and the attempt its predecessor had begun (``summary.json``, ``frames.csv``), and the UAV's
policy name for the summary, and the session's end announced to the other hosts
(``SessionEnd``). ROS-free but for the parameter client and that publisher."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from unvail_model.config import ScenarioConfig
from unvail_model.errors import ConfigError
from unvail_model.metrics import FrameMetrics
from unvail_model.output import frame_from_row, read_frames_csv
from unvail_model.summary import RunStatus, read_summary

__all__ = ["Restored", "restore", "ask_policy", "session_record", "SessionEnd",
           "SESSION_END_ACK_S"]

#: Wall seconds at most that the BS waits, when it ends, for every reader of
#: ``/bs/session_end`` to acknowledge it (liveness only: a reader cut off is not waited for
#: longer; its host's nodes are then stopped by hand).
SESSION_END_ACK_S = 3.0


@dataclass
class Restored:
    """What a resumed BS keeps: the finished runs (with their frames), the rows of
    ``frames.csv`` they own, the run to continue at, and the attempt its predecessor had begun
    of that run (0: none; the BS re-runs it above)."""

    runs: list[RunStatus] = field(default_factory=list)
    rows: list[FrameMetrics] = field(default_factory=list)
    next_run: int = 0
    attempt_begun: int = 0
    note: str = ""
    found: bool = True   # whether out had a summary.json


def restore(out: Path, scenario: ScenarioConfig, first_run: int) -> Restored:
    """``resume``: the finished runs of ``out`` (``summary.json``) and their rows of
    ``frames.csv``; the next run is the one after them. Raises ``ConfigError`` for an
    ``out`` of another scenario."""
    summary_path, frames_path = out / "summary.json", out / "frames.csv"
    if not summary_path.exists():
        return Restored(next_run=first_run, found=False,
                        note=f"{summary_path} does not exist (no run had finished); starting "
                             f"at run {first_run}")
    summary = read_summary(summary_path)
    if summary.get("scenario") != scenario.to_parameters():
        raise ConfigError(f"resume: {summary_path} is of another scenario than this BS's "
                          "parameters; use the same parameter file, or another output_dir")
    done: list[RunStatus] = []
    for row in summary.get("runs", []):
        status = RunStatus.from_dict(row)
        if not status.finished or status.run != first_run + len(done):
            break
        done.append(status)
    runs = {s.run for s in done}
    rows = [frame_from_row(r) for r in read_frames_csv(frames_path)
            if int(r["run"]) in runs] if frames_path.exists() else []
    for status in done:
        status.frames = [r for r in rows if r.run == status.run]
    next_run = first_run + len(done)
    begun = summary.get("attempt_begun") or {}
    # the run the BS was in when it was killed: its records of those attempts may still
    # reach a node; the resumed BS re-runs it above them
    attempt = int(begun.get("attempt", 0)) if begun.get("run") == next_run else 0
    return Restored(done, rows, next_run, attempt,
                    f"{len(done)} finished run(s) kept ({len(rows)} frames); continuing at run "
                    f"{next_run}" + (f", attempt {attempt + 1}" if attempt else ""))


def session_record(run: int, attempt: int, stale: dict[str, int],
                   faults: list[tuple[str, str, str, str]],
                   resumed_runs: list[int] | None) -> dict[str, Any]:
    """What the separate-process BS adds to ``summary.json`` (docs/faults.md): the attempt in
    progress (on disk before its first record goes out, so a resumed BS goes above it), the
    answers it dropped as not awaited, the faults it detected, and a resumed BS's kept runs."""
    out: dict[str, Any] = {
        "attempt_begun": {"run": run, "attempt": attempt},
        "stale_records": dict(stale),
        "faults": [{"kind": k, "node": n, "topic": t, "where": w} for k, n, t, w in faults]}
    if resumed_runs is not None:
        out["resumed_runs"] = resumed_runs
    return out


def ask_policy(node: Any, topic: str, on_name: Any) -> Any:
    """Ask the node that publishes ``topic`` (the UAV's relay) for its ``policy`` parameter;
    ``on_name(name)`` gets it. Returns the parameter client (keep it alive), or ``None``.
    Informative only: a failure leaves the summary's "unknown"."""
    try:
        from rclpy.parameter_client import AsyncParameterClient

        infos = node.get_publishers_info_by_topic(topic)
        if not infos:
            return None
        info = infos[0]
        client = AsyncParameterClient(node, f"{info.node_namespace.rstrip('/')}/"
                                            f"{info.node_name}")
        future = client.get_parameters(["policy"])
    except Exception as err:
        node.get_logger().debug(f"could not ask the UAV for its policy: {err}")
        return None

    def done(f: Any) -> None:
        try:
            values = f.result().values
            if values and values[0].string_value:
                on_name(values[0].string_value)
        except Exception:
            pass
    future.add_done_callback(done)
    return client


class SessionEnd:
    """``/bs/session_end`` (``unvail_ros.topics.SESSION_END``): created with the BS, so that the
    readers of other hosts are matched long before the end (the BS waits for ``watchers`` of
    them before its first event: ``missing``); ``announce(code)`` publishes the exit code once
    and waits until every matched reader has it (``SESSION_END_ACK_S`` at most)."""

    def __init__(self, node: Any, watchers: int = 0) -> None:
        from std_msgs.msg import Int32

        from unvail_ros import topics
        from unvail_ros.qos import SESSION_END_QOS

        self._node, self._msg, self._watchers = node, Int32, watchers
        self._pub = node.create_publisher(Int32, topics.SESSION_END, SESSION_END_QOS)
        self.announced: int | None = None

    def missing(self) -> list[str]:
        """Before the first event: the session watchers not matched yet (``watchers``: the
        other hosts that run ``unvail launch --nodes``; each then gets the end)."""
        matched = self._pub.get_subscription_count()
        if matched >= self._watchers:
            return []
        return [f"/bs/session_end: {matched} of {self._watchers} session watcher(s) matched "
                "(one per other host that runs unvail launch --nodes: --other-hosts)"]

    def announce(self, code: int) -> None:
        if self.announced is not None:
            return
        self.announced = code
        self._pub.publish(self._msg(data=int(code)))
        readers = self._pub.get_subscription_count()
        if readers:
            from rclpy.duration import Duration

            if not self._pub.wait_for_all_acked(Duration(seconds=SESSION_END_ACK_S)):
                self._node.get_logger().warning(
                    f"not every reader of /bs/session_end ({readers}) acknowledged the end "
                    f"within {SESSION_END_ACK_S:g} s: stop the nodes of a host that is cut off "
                    "by hand (Ctrl-C)")
