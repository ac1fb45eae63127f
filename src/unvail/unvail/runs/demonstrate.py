"""A human demonstration: the graph in this process, the UAV on policy ``human``, the teleop UI
in the foreground terminal, everything recorded into a bag.

The nodes are the emulator's (N UEs, the BS, the UAV with ``HumanPolicy``), a recorder (every
graph topic, plus the command topics and ``/uav/decision``, see
``unvail_ros.topics.demonstration_topics``) and the teleop node. The BS paces the events at
``real_time_factor``. The UI runs in the main thread (curses); the executor spins in a second
thread. ``q`` (or Ctrl-C) ends the run after the current event: the finished frames are in
``frames.csv``, the bag is closed, ``summary.json`` says ``"completed": false``.

A script (``script=``, see ``unvail_teleop.view.load_script``) presses keys at given events
from the executor's thread, so the same script and seed give the same decisions and the same
bag. Without a terminal a script runs headless; without both, the demonstration refuses.
While the UI is up, the nodes' log lines go to ``demonstrate.log`` in the output folder (they
would tear the screen).
"""

from __future__ import annotations

import contextlib
import json
import os
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from unvail_model import __version__
from unvail_model.config import WATCHED_REAL_TIME_FACTOR, ScenarioConfig
from unvail_model.errors import UnvailError
from unvail_model.metrics import FrameMetrics
from unvail_model.output import FramesWriter, write_json_atomic
from unvail_model.signals import stop_signals

__all__ = ["DemonstrationError", "DemonstrationResult", "run_demonstration",
           "evaluate_demonstration", "script_from_bag", "DEFAULT_REAL_TIME_FACTOR"]

#: A frame of about 185 simulated seconds takes about 18 s.
DEFAULT_REAL_TIME_FACTOR = WATCHED_REAL_TIME_FACTOR
_MATCH_TIMEOUT_S = 20.0


class DemonstrationError(UnvailError):
    """A demonstration cannot start (no terminal, bad script, graph not ready, ...)."""


@dataclass
class DemonstrationResult:
    """What a demonstration produced."""

    scenario: ScenarioConfig
    out_dir: Path
    bag: Path
    frames: list[FrameMetrics] = field(default_factory=list)
    runs: list[dict[str, Any]] = field(default_factory=list)
    decisions: dict[str, int] = field(default_factory=dict)
    commands: int = 0
    refused_commands: int = 0
    presses: list[tuple[int, str, str]] = field(default_factory=list)
    quit: bool = False
    completed: bool = False
    ui: bool = False
    wall_time: float = 0.0
    run_time: float = 0.0   # from the first event to the end (start-up excluded)

    @property
    def events(self) -> int:
        return sum(int(r["events"]) for r in self.runs)

    def summary(self, real_time_factor: float, script: Path | None) -> dict[str, Any]:
        f = self.frames
        n = len(f) or 1
        return {
            "engine": "graph",
            "policy": "human",
            "completed": self.completed,
            "interrupted": not self.completed,
            "quit": self.quit,
            "scenario": self.scenario.to_parameters(),
            "seed": self.scenario.seed,
            "runs": self.runs,
            "events": self.events,
            "totals": {"frames": len(f), "delivered": sum(r.delivered for r in f),
                       "dropped": sum(r.dropped for r in f),
                       "mean_edt": sum(r.edt for r in f) / n},
            "decisions": self.decisions,
            "commands": self.commands,
            "refused_commands": self.refused_commands,
            "key_presses": len(self.presses),
            "real_time_factor": real_time_factor,
            "script": str(script) if script is not None else None,
            "ui": self.ui,
            "bag": str(self.bag.resolve()),
            "wall_time": self.wall_time,
            "run_time": self.run_time,
            "versions": {"unvail": __version__},
        }


def _parameters(scenario: ScenarioConfig, **extra: Any) -> list[Any]:
    from rclpy.parameter import Parameter

    values = {"use_sim_time": True, **scenario.to_parameters(), **extra}
    return [Parameter(k, value=v) for k, v in values.items()]


def _wait_for_matches(checks: list[tuple[str, Any]], timeout: float) -> None:
    """Wait (bounded) until every ``(what, count() >= need)`` check holds."""
    deadline = time.monotonic() + timeout
    while True:
        missing = [what for what, ok in checks if not ok()]
        if not missing:
            return
        if time.monotonic() > deadline:
            raise DemonstrationError("the demonstration's topics were not matched after "
                                     f"{timeout:.0f} s: {'; '.join(missing)}")
        time.sleep(0.01)


@contextlib.contextmanager
def _stderr_to(path: Path | None) -> Iterator[None]:
    """Send fd 2 (rclpy's and Python's log lines) to ``path`` while the UI is up."""
    if path is None:
        yield
        return
    sys.stderr.flush()
    saved = os.dup(2)
    with open(path, "a", encoding="utf-8") as log:
        os.dup2(log.fileno(), 2)
        try:
            yield
        finally:
            sys.stderr.flush()
            os.dup2(saved, 2)
            os.close(saved)


def run_demonstration(scenario: ScenarioConfig, *, out_dir: str | Path, bag: str | Path,
                      frames: int | None = None, seed: int | None = None, first_run: int = 0,
                      script: str | Path | None = None,
                      real_time_factor: float = DEFAULT_REAL_TIME_FACTOR,
                      ui: bool | None = None, telemetry_period: int = 10,
                      force: bool = False, foxglove: int | None = None) -> DemonstrationResult:
    """Run one run of ``frames`` frames flown by a person (or a script); see the module doc.

    ``ui``: ``None`` shows the UI when stdin and stdout are a terminal; ``False`` runs
    headless (needs ``script``). ``script``: a script file, or a demonstration's bag folder to
    replay (``script_from_bag``). ``foxglove``: also serve the graph to Foxglove on this port
    (``unvail.live.foxglove_bridge``: watch it, and fly from its panels beside the terminal).
    An existing bag is refused, an earlier demonstration in ``out_dir`` too unless ``force``.
    Raises ``DemonstrationError`` for what cannot start.
    """
    import rclpy
    from rclpy.context import Context
    from rclpy.experimental import EventsExecutor
    from rclpy.signals import SignalHandlerOptions

    from unvail_bs.bs_node import BsNode
    from unvail_bs.pacing import check_factor
    from unvail_policy.human import HumanPolicy
    from unvail_ros import topics
    from unvail_ros.node_main import spin_until_done
    from unvail_teleop.teleop_node import TeleopNode, has_terminal
    from unvail_teleop.view import load_script
    from unvail_uav.uav_node import UavNode
    from unvail_ue.ue_node import UeNode

    from ..bags.recorder_node import BagRecorderNode

    try:
        factor = check_factor(real_time_factor)
    except UnvailError as err:
        raise DemonstrationError(str(err).replace("parameter 'real_time_factor'",
                                                  "--real-time-factor")) from None
    changes: dict[str, Any] = {"runs": 1}
    if frames is not None:
        changes["frames"] = frames
    if seed is not None:
        changes["seed"] = seed
    scenario = scenario.replace(**changes)
    n = scenario.ue_count
    script_path = Path(script) if script is not None else None
    if script_path is not None and script_path.is_dir():  # a recorded demonstration: replay
        entries = script_from_bag(script_path)
    else:
        entries = load_script(script_path, n) if script_path is not None else []
    show_ui = has_terminal() if ui is None else ui
    if show_ui and not has_terminal():
        raise DemonstrationError("the teleop UI needs a terminal (stdin and stdout are not a "
                                 "TTY); run it in a terminal, or play a script headless")
    if not show_ui and script_path is None:
        raise DemonstrationError("a demonstration needs a person at a terminal (stdin and "
                                 "stdout are not a TTY here), or --script FILE to play "
                                 "scripted key presses without one")
    if n > 10:
        raise DemonstrationError(f"the teleop's keys 0-9 choose a UE; this scenario has {n} "
                                 "UEs")
    out = Path(out_dir)
    bag_path = Path(bag)
    if bag_path.exists():
        raise DemonstrationError(f"bag {bag_path} exists; choose another --bag (a bag is "
                                 "never overwritten)")
    if (out / "summary.json").exists() and not force:
        raise DemonstrationError(f"{out} holds a demonstration already (summary.json); pass "
                                 "--force to overwrite its frames.csv and summary.json, or "
                                 "choose another --out")
    out.mkdir(parents=True, exist_ok=True)
    result = DemonstrationResult(scenario=scenario, out_dir=out, bag=bag_path, ui=show_ui)
    writer = FramesWriter(out / "frames.csv")
    policy = HumanPolicy(ue_count=n)
    context = Context()
    rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
    nodes: list[Any] = []
    executor = None
    recorder = None
    bridge = None
    uav = None
    teleop = None
    failure: list[BaseException] = []
    start = time.perf_counter()
    try:
        if foxglove is not None:   # first: a port that is taken stops it before any bag
            from ..live.foxglove_bridge import FoxgloveBridge

            bridge = FoxgloveBridge(port=foxglove, context=context)
            nodes.append(bridge)
        recorder = BagRecorderNode(bag_path, scenario=scenario, context=context,
                                   parameter_overrides=_parameters(scenario))
        nodes.append(recorder)
        common = {"telemetry_period": telemetry_period}
        uav = UavNode(context=context, policy=policy,
                      parameter_overrides=_parameters(scenario, **common))
        ues = [UeNode(node_name=f"ue_{i}", context=context,
                      parameter_overrides=_parameters(scenario, ue_id=i)) for i in range(n)]
        teleop = TeleopNode(context=context, script=entries, parameter_overrides=_parameters(
            scenario, real_time_factor=factor))
        bs = BsNode(context=context, parameter_overrides=_parameters(
            scenario, first_run=first_run, extra_subscribers=1, recorder=True,
            real_time_factor=factor,
            **common))
        nodes += [bs, uav, *ues, teleop]
        bs.drive_clocks([uav, *ues, recorder])
        for name, msgtype in topics.demonstration_topics().items():
            # after drive_clocks: the recorder's clock is the BS's, so these messages (whose
            # bytes carry no time) are logged at the simulated time of the event they came in
            recorder._record(name, msgtype, [])
        hook = uav._human
        assert hook is not None
        _wait_for_matches([
            (f"{topics.UAV_COMMAND}: UAV and recorder",
             lambda: teleop.command_pub.get_subscription_count() >= 2),
            (f"{topics.UAV_AUTOPILOT}: UAV and recorder",
             lambda: teleop.autopilot_pub.get_subscription_count() >= 2),
            (f"{topics.BS_PAUSE}: BS and recorder",
             lambda: teleop.pause_pub.get_subscription_count() >= 2),
            (f"{topics.BS_REAL_TIME_FACTOR}: BS and recorder",
             lambda: teleop.factor_pub.get_subscription_count() >= 2),
            (f"{topics.UAV_DECISION}: teleop and recorder",
             lambda: hook.decision_pub.get_subscription_count() >= 2),
        ], _MATCH_TIMEOUT_S)

        def frame_done(row: FrameMetrics) -> None:
            result.frames.append(row)
            writer.write(row)

        bs.on_frame = frame_done
        bs.on_run_end = lambda st: result.runs.append(st.as_dict())
        original_press = teleop.press

        def press(key: str) -> str:
            hint = original_press(key)
            if teleop.quit_requested.is_set():
                bs.request_stop()
            return hint

        teleop.press = press  # type: ignore[method-assign]
        executor = EventsExecutor(context=context)
        for node in nodes:
            executor.add_node(node)

        def spin() -> None:
            try:
                spin_until_done(executor, bs.done, poll=0.1)
            except BaseException as err:  # surfaced in the main thread
                failure.append(err)
                bs.request_stop()

        thread = threading.Thread(target=spin, name="demonstrate-executor", daemon=True)
        thread.start()

        def on_signal(signum: int, frame: object) -> None:
            # SIGTERM (and SIGINT without the UI, where curses makes it a KeyboardInterrupt)
            # end the run after the current event, as ``q`` does
            teleop.quit_requested.set()
            bs.request_stop()

        with stop_signals(on_signal):
            if show_ui:
                from unvail_teleop.screen import run_screen

                with _stderr_to(out / "demonstrate.log"):
                    try:
                        run_screen(teleop, finished=lambda: bs.done.done() or bool(failure))
                    except KeyboardInterrupt:
                        teleop.quit_requested.set()
            while thread.is_alive():  # headless: the run or a scripted q; else: the last event
                if teleop.quit_requested.is_set():
                    bs.request_stop()
                thread.join(timeout=0.1)
        if teleop.quit_requested.is_set():
            bs.request_stop()
        thread.join()
        if failure:
            raise failure[0]
        if bs.started_at is not None and bs.finished_at is not None:
            result.run_time = bs.finished_at - bs.started_at
        if bs.exit_code == 3:
            raise DemonstrationError("the in-process graph never became ready: "
                                     + "; ".join(bs.missing_matches()[:5]))
    finally:
        result.wall_time = time.perf_counter() - start
        if executor is not None:
            executor.shutdown()
        if recorder is not None:
            recorder.close()
        if bridge is not None:
            bridge.close()
        if uav is not None and uav._human is not None:
            result.commands, result.refused_commands = uav._human.commands, uav._human.refused
        if teleop is not None:
            result.presses = list(teleop.presses)
            result.quit = teleop.quit_requested.is_set()
        for node in nodes:
            node.destroy_node()
        rclpy.try_shutdown(context=context)
        writer.close()
        result.decisions = dict(policy.counts)
        result.completed = (len(result.runs) == 1 and
                            result.runs[0]["end_reason"] != "interrupted")
        write_json_atomic(out / "summary.json", result.summary(factor, script_path))
    return result


# -- replay ----------------------------------------------------------------------------------

def script_from_bag(bag: str | Path) -> list[tuple[int, str]]:
    """The key presses that replay a recorded demonstration: from its ``/uav/decision``
    records, a UE key at the event before the UE last commanded changed, ``a`` before the
    autopilot switched, and ``q`` at the last event if the person quit before the run's end.
    Played with the same scenario, the decisions (and so the data set) are the recorded ones.
    """
    from unvail_ros import topics

    from ..bags.files import bag_files
    from ..bags.mcap import read_mcap_summary
    from ..data.demonstrators import decided_records

    path = Path(bag)
    files = bag_files(path)
    records = decided_records(files, [read_mcap_summary(f) for f in files])
    if records is None or not len(records):
        raise DemonstrationError(f"bag {path} has no {topics.UAV_DECISION} records: it is "
                                 "not a demonstration's (unvail demonstrate --bag)")
    out: list[tuple[int, str]] = []
    event, commanded, autopilot = (records[:, i].astype(int) for i in range(3))
    if commanded[0] >= 0 or autopilot[0]:
        raise DemonstrationError(f"bag {path}: a command came before its first event; a "
                                 "script cannot replay that")
    for i in range(1, len(event)):
        if autopilot[i] != autopilot[i - 1]:
            out.append((int(event[i - 1]), "a"))
        if commanded[i] != commanded[i - 1]:
            out.append((int(event[i - 1]), str(commanded[i])))
    summary = path.parent / "summary.json"
    if summary.is_file() and json.loads(summary.read_text()).get("quit"):
        out.append((int(event[-1]), "q"))
    return out


# -- evaluation: the person, the learner of the person, the expert -------------------------------

def _read_frames(path: Path) -> list[dict[str, float]]:
    from unvail_model.output import read_frames_csv

    if not path.is_file():
        raise DemonstrationError(f"{path} is missing: give the --out folder of 'unvail "
                                 "demonstrate'")
    return read_frames_csv(path)


def evaluate_demonstration(demo_dir: str | Path, model_dir: str | Path, *,
                           bag: str | Path | None = None, engine: str = "graph",
                           out_dir: str | Path | None = None,
                           progress: bool = False) -> dict[str, Any]:
    """The person's own frames, the learner of the person and the expert side by side.

    The learner (checkpoint ``model_dir``) and the expert fly, in closed loop with ``engine``,
    the demonstration's run (its scenario, seed and run index, from ``summary.json``) for as
    many frames as the person finished; the person's frames are ``frames.csv``. From the
    demonstration's bag (``bag``, default the one ``summary.json`` names): where the person
    and the expert disagree on the person's states (``compare_with_expert``) and how often
    the learner chooses what the person chose on them. Writes ``demonstration.json`` into
    ``out_dir`` when given, and returns it.
    """
    from unvail_model.config import scenario_from_parameters
    from unvail_model.policy import ExpertPolicy
    from unvail_policy import evaluate_samples, load_checkpoint
    from unvail_policy.bc_policy import BcPolicy
    from unvail_policy.dagger import relabel_with_expert

    from ..data.convert import samples_from_bags
    from ..data.demonstrators import compare_with_expert
    from .evaluate import closed_loop

    demo = Path(demo_dir)
    summary_path = demo / "summary.json"
    try:
        summary = json.loads(summary_path.read_text())
    except (OSError, ValueError) as err:
        raise DemonstrationError(f"cannot read {summary_path} ({err}); give the --out folder "
                                 "of 'unvail demonstrate'") from err
    if summary.get("policy") != "human":
        raise DemonstrationError(f"{summary_path} is not a demonstration's (policy "
                                 f"{summary.get('policy')!r}, not 'human')")
    person = _read_frames(demo / "frames.csv")
    if not person:
        raise DemonstrationError(f"{demo / 'frames.csv'} has no finished frame to compare")
    scenario = scenario_from_parameters(summary["scenario"])
    run = int(summary["runs"][0]["run"]) if summary.get("runs") else 0
    frames = len(person)
    paired = scenario.replace(runs=1, frames=frames)
    expert = closed_loop(paired, ExpertPolicy(), engine=engine, first_run=run, out_dir=None,
                         progress=progress)
    learner = closed_loop(paired, BcPolicy.from_checkpoint(model_dir), engine=engine,
                          first_run=run, out_dir=None, progress=progress,
                          track_agreement=True)
    bag_path = Path(bag) if bag is not None else Path(summary["bag"])
    if bag is None and not bag_path.exists() and (demo / "bag").exists():
        bag_path = demo / "bag"  # the folder was moved: the bag beside frames.csv
    samples = samples_from_bags([bag_path])
    expert_choice = relabel_with_expert(samples, scenario).ue
    disagreement = compare_with_expert(
        samples, expert_choice, queue_limit=scenario.queue_limit,
        overflow_margin=scenario.overflow_margin, service_threshold=scenario.service_threshold)
    imitation = evaluate_samples(load_checkpoint(model_dir), samples)
    columns = ("edt", "dropped", "delivered", "energy", "switches")
    rows = []
    for i in range(frames):
        row: dict[str, Any] = {"frame": i}
        for name, frame in (("person", person[i]), ("learner", learner.frames[i].as_dict()),
                            ("expert", expert.frames[i].as_dict())):
            for c in columns:
                row[f"{c}_{name}"] = float(frame[c])
        rows.append(row)
    means = {who: {c: sum(r[f"{c}_{who}"] for r in rows) / frames for c in columns}
             for who in ("person", "learner", "expert")}
    result = {
        "demonstration": str(demo.resolve()),
        "bag": str(bag_path),
        "model": str(Path(model_dir).resolve()),
        "engine": engine,
        "scenario": scenario.to_parameters(),
        "seed": scenario.seed,
        "run": run,
        "frames": frames,
        "per_frame": rows,
        "means": means,
        "person_vs_expert": disagreement,
        "learner_vs_person": {"accuracy": float(imitation.accuracy),
                              "loss": float(imitation.loss),
                              "events": int(imitation.samples),
                              "what": "the learner's choice on the person's recorded states "
                                      "equals the person's"},
        "learner_vs_expert_closed_loop": learner.agreement_rate,
        "decisions": summary.get("decisions"),
    }
    if out_dir is not None:
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        write_json_atomic(out / "demonstration.json", result)
    return result
