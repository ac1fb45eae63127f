"""Human demonstrations (issue 10): the ``human`` policy, the teleop's keys and screen, the
BS's pacing, ``unvail demonstrate`` in a real terminal (a pty read by the pyte terminal
emulator), and the round trip scripted demonstration -> bag -> data set -> training."""

from __future__ import annotations

import fcntl
import json
import os
import pty
import re
import select
import signal
import struct
import subprocess
import sys
import termios
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pyte
import pytest

from unvail_model.config import ScenarioConfig, scenario_from_file
from unvail_model.expert import argmax_lowest, expert_ue
from unvail_model.orbit import movement_rule
from unvail_model.policy import Observation
from unvail_policy import make_policy
from unvail_policy.human import CommandError, HumanPolicy
from unvail_teleop.view import (
    FACTORS,
    ScriptError,
    TeleopView,
    faster,
    key_action,
    load_script,
    render,
    slower,
)

UNVAIL = Path(sys.executable).parent / "unvail"


def _scenario(config: Path, **changes: object) -> ScenarioConfig:
    return scenario_from_file(config).replace(**changes)


def _obs(q: tuple[int, ...], active: int = 0, event: int = 1) -> Observation:
    return Observation(q, (27, 5, 22, 10, 25), 11, active, event)


# -- the policy -------------------------------------------------------------------------------


def test_human_policy_serves_the_longest_queue_until_the_first_command(
        tiny_config: Path) -> None:
    s = scenario_from_file(tiny_config)
    p = make_policy("human")
    assert isinstance(p, HumanPolicy)
    p.reset(s, s.ue_sectors)
    assert p.decide(_obs((5, 9, 9, 0, 1)))[0] == 1          # longest, ties to the lowest id
    assert p.last_decider == "default"
    p.command(3)
    ue, move = p.decide(_obs((5, 9, 9, 0, 1)))
    assert (ue, p.last_decider) == (3, "human")                # served even when empty
    assert move == movement_rule(11, 10, s.sector_count)
    assert p.decide(_obs((200, 0, 0, 0, 0)))[0] == 3           # held until the next command
    assert p.counts == {"default": 1, "human": 2, "autopilot": 0}


def test_human_policy_refuses_a_ue_that_does_not_exist(tiny_config: Path) -> None:
    s = scenario_from_file(tiny_config)
    p = HumanPolicy()
    p.reset(s, s.ue_sectors)
    p.command(2)
    for bad in (5, -1, 99):
        with pytest.raises(CommandError, match=rf"UE {bad} refused.*0\.\.4"):
            p.command(bad)
    assert p.commanded == 2


def test_autopilot_hands_the_decisions_to_the_expert(tiny_config: Path) -> None:
    s = scenario_from_file(tiny_config)
    p = HumanPolicy()
    p.reset(s, s.ue_sectors)
    p.command(0)
    p.set_autopilot(True)
    q = (10, 180, 50, 0, 0)
    assert p.decide(_obs(q, active=0)) == make_policy("expert").decide(_obs(q, active=0))
    assert p.last_decider == "autopilot"
    p.set_autopilot(False)
    assert p.decide(_obs(q))[0] == 0 and p.last_decider == "human"


# -- keys, scripts, the screen ------------------------------------------------------------------


def test_keys_map_to_actions_and_unknown_keys_do_nothing() -> None:
    assert key_action("3", 5).kind == "serve" and key_action("3", 5).ue == 3
    assert key_action("7", 5).kind == "unknown"                  # no UE 7 in this scenario
    assert [key_action(k, 5).kind for k in "a +-q"] == ["autopilot", "pause", "faster",
                                                        "slower", "quit"]
    assert key_action("x", 5).kind == "unknown"
    assert faster(10.0) == 20.0 and slower(10.0) == 5.0
    assert faster(FACTORS[-1]) == 0.0 and slower(0.0) == FACTORS[-1]  # 0: as fast as possible
    assert slower(FACTORS[0]) == FACTORS[0]


def test_script_lines_and_their_errors(tmp_path: Path) -> None:
    good = tmp_path / "s.txt"
    good.write_text("# a demonstration\n12: 3\n5, a\n12 x\n\n40: q  # quit\n")
    assert load_script(good, 5) == [(5, "a"), (12, "3"), (12, "x"), (40, "q")]
    for text, message in (("3\n", "not 'EVENT: KEY'"), ("4: space\n", "cannot pause"),
                          ("4: 12\n", "not one character")):
        bad = tmp_path / "bad.txt"
        bad.write_text(text)
        with pytest.raises(ScriptError, match=message):
            load_script(bad, 5)
    with pytest.raises(ScriptError, match="cannot read script"):
        load_script(tmp_path / "missing.txt", 5)


def test_screen_shows_bars_thresholds_ring_and_choices(tiny_config: Path) -> None:
    s = scenario_from_file(tiny_config)
    v = TeleopView.of(s, 10.0)
    v.on_x2(0, 0, 12, 33.2, [10, 80, 170, 0, 199], list(s.ue_sectors), 3)
    v.on_relay(0, 12, 2, 11, 45000.0)
    screen = "\n".join(render(v, 100, 30))
    for ue in range(5):
        assert re.search(rf"UE {ue}  sector +\d+  \[[#.|!]+\] +\d+", screen)
    bar = re.search(r"UE 1 .*\[([#.|!]+)\]", screen).group(1)
    assert bar.index("|") == int(75 * len(bar) / 200)           # the threshold, 75 packets
    assert bar.index("!") == int(160 * len(bar) / 200)          # 40 packets from full
    assert "drops so far in this frame: 3" in screen
    assert "served: UE 2   the expert would choose: UE 4" in screen
    assert "default: the longest queue, until you choose a UE" in screen
    assert "UAV in sector 11" in screen and "event 12" in screen
    small = render(v, 40, 10)
    assert small[0].startswith("terminal too small: 40x10, the teleop needs")


# -- the UAV node's command topic ---------------------------------------------------------------


@pytest.mark.ros
def test_command_for_a_missing_ue_is_refused_and_logged(
        ros_domain_id: int, tiny_config: Path, capfd: pytest.CaptureFixture[str]) -> None:
    import rclpy
    from rclpy.context import Context
    from rclpy.experimental import EventsExecutor
    from rclpy.node import Node
    from rclpy.parameter import Parameter
    from std_msgs.msg import Int32

    from unvail_ros import topics
    from unvail_uav.uav_node import UavNode

    s = scenario_from_file(tiny_config)
    context = Context()
    rclpy.init(context=context)
    try:
        policy = HumanPolicy()
        uav = UavNode(context=context, policy=policy, parameter_overrides=[
            Parameter(k, value=v) for k, v in s.to_parameters().items()])
        pub_node = Node("cmd", context=context)
        pub = pub_node.create_publisher(Int32, topics.UAV_COMMAND, 10)
        executor = EventsExecutor(context=context)
        executor.add_node(uav)
        executor.add_node(pub_node)
        deadline = time.monotonic() + 10
        while pub.get_subscription_count() < 1 and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        hook = uav._human
        assert hook is not None
        pub.publish(Int32(data=7))
        pub.publish(Int32(data=4))
        while hook.commands < 1 and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        assert (hook.refused, hook.commands, policy.commanded) == (1, 1, 4)
        executor.shutdown()
        uav.destroy_node()
        pub_node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)
    err = capfd.readouterr().err
    assert "command for UE 7 refused: no such UE (allowed 0..4)" in err


# -- the round trip -----------------------------------------------------------------------------


def _rule(q: tuple[int, ...], event: int) -> int:
    """The scripted person's rule: UE 2 once it holds 100 packets, else UE 4 (event 0: the
    policy's default, the longest queue)."""
    if event == 0:
        return argmax_lowest(q)
    return 2 if q[2] >= 100 else 4


class _RulePolicy:
    name = "rule"

    def reset(self, scenario: ScenarioConfig, ue_sectors: tuple[int, ...]) -> None:
        self.sectors = scenario.sector_count

    def decide(self, obs: Observation) -> tuple[int, int]:
        k = _rule(obs.queue_lengths, obs.event)
        return k, movement_rule(obs.uav_sector_before, obs.ue_sectors[k], self.sectors)


@pytest.mark.ros
def test_scripted_demonstration_round_trip(ros_domain_id: int, tiny_config: Path,
                                           tmp_path: Path) -> None:
    from unvail.cli import main as cli
    from unvail.data.demonstrators import demonstrator_per_sample
    from unvail.runs.demonstrate import run_demonstration
    from unvail.runs.runner import run_scenario
    from unvail_model.samples import load_samples

    s = _scenario(tiny_config, events_per_frame=200, frames=2, runs=1)
    # The script of a person following the rule: press the rule's UE at the event before it
    # changes (a key pressed at event E acts from E + 1), plus the autopilot for a while.
    ref = run_scenario(s, engine="direct", policy=_RulePolicy(), trace=True)
    wanted = [r.ue for r in ref.trace]
    lines = [f"{e - 1}: {wanted[e]}" for e in range(1, len(wanted)) if wanted[e] != wanted[e - 1]]
    script = tmp_path / "script.txt"
    script.write_text("\n".join([*lines, "300: x", "300: 9"]) + "\n")
    results = []
    for i in (1, 2):
        results.append(run_demonstration(
            s, out_dir=tmp_path / f"d{i}", bag=tmp_path / f"d{i}" / "bag", script=script,
            real_time_factor=0, ui=False))
    r = results[0]
    assert r.completed and r.events == 400 and len(r.frames) == 2
    assert r.decisions == {"default": 1, "human": 399, "autopilot": 0}
    assert [k for _, k, what in r.presses if what == "unknown"] == ["x", "9"]
    # the same script and seed: the same bag, byte for byte
    bag1 = (tmp_path / "d1" / "bag" / "bag.mcap").read_bytes()
    assert bag1 == (tmp_path / "d2" / "bag" / "bag.mcap").read_bytes()
    assert (tmp_path / "d1" / "frames.csv").read_text().count("\n") == 3
    summary = json.loads((tmp_path / "d1" / "summary.json").read_text())
    assert summary["completed"] and summary["policy"] == "human"
    assert summary["commands"] == len(lines)

    human, expert = tmp_path / "human.npz", tmp_path / "expert.npz"
    assert cli(["dataset", str(tmp_path / "d1" / "bag"), "--out", str(human), "--quiet"]) == 0
    assert cli(["dataset", str(tmp_path / "d1" / "bag"), "--out", str(expert), "--label",
                "expert", "--quiet"]) == 0
    h, e = load_samples(human), load_samples(expert)
    assert list(h.ue) == wanted                                  # labels: the person's choices
    who = demonstrator_per_sample(h)
    assert who is not None and who[0] == "default" and set(who[1:]) == {"human"}
    assert h.provenance["demonstrator"]["counts"] == {"default": 1, "human": 399,
                                                      "autopilot": 0}
    assert h.provenance["scenario"]["events_per_frame"] == 200
    expert_ues = [expert_ue(tuple(q), int(a)) for q, a in zip(h.queue_lengths, h.active_ue,
                                                              strict=True)]
    assert list(e.ue) == expert_ues and np.array_equal(e.queue_lengths, h.queue_lengths)
    assert e.provenance["demonstrator"] == h.provenance["demonstrator"]

    model = tmp_path / "bc"
    assert cli(["train", str(human), "--out", str(model), "--epochs", "20", "--quiet"]) == 0
    learner = run_scenario(s, engine="direct", policy="bc", model_path=str(model), trace=True)
    follows = np.mean([t.ue == _rule(t.queue_lengths, t.event) for t in learner.trace])
    assert follows >= 0.9, f"the learner follows the person's rule at {follows:.1%} of events"

    # mixed with expert data (here: the same states, labelled by the expert)
    mixed = tmp_path / "mixed"
    assert cli(["train", str(human), str(expert), "--out", str(mixed), "--epochs", "2",
                "--quiet"]) == 0
    assert json.loads((mixed / "metrics.json").read_text())["train"]["samples"] > len(h)

    # the person, the learner of the person and the expert side by side, and the report
    ev = tmp_path / "eval"
    assert cli(["evaluate", "--demonstration", str(tmp_path / "d1"), "--model", str(model),
                "--out", str(ev), "--engine", "direct", "--quiet"]) == 0
    data = json.loads((ev / "demonstration.json").read_text())
    assert data["frames"] == 2 and data["run"] == 0 and data["seed"] == s.seed
    assert [row["edt_person"] for row in data["per_frame"]] == [f.edt for f in r.frames]
    expert_run = run_scenario(s, engine="direct", policy="expert")
    assert [row["edt_expert"] for row in data["per_frame"]] == [f.edt for f in
                                                               expert_run.frames]
    pve = data["person_vs_expert"]
    assert pve["agreement"]["agreement"] == pytest.approx(np.mean(h.ue == e.ue))
    assert np.array(pve["confusion"]).sum() == 400
    assert np.trace(np.array(pve["confusion"])) == int(np.sum(h.ue == e.ue))
    assert data["learner_vs_person"]["accuracy"] >= 0.9
    report = (ev / "report.md").read_text()
    for text in ("the person", "learner of the person (BC)", "expert", "Confusion matrix",
                 "Agreement over the queue state", "demonstration_agreement.png"):
        assert text in report
    assert (ev / "demonstration_frames.png").stat().st_size > 1000


@pytest.mark.ros
def test_a_demonstration_served_to_foxglove_records_the_same_bag(
        ros_domain_id: int, tiny_config: Path, tmp_path: Path) -> None:
    import socket

    from unvail.runs.demonstrate import run_demonstration
    from unvail_model.errors import UnvailError

    s = _scenario(tiny_config, frames=1, runs=1)
    script = tmp_path / "s.txt"
    script.write_text("5: 2\n40: a\n60: a\n")
    plain = run_demonstration(s, out_dir=tmp_path / "a", bag=tmp_path / "a" / "bag",
                              script=script, real_time_factor=0, ui=False)
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        # WHEN the port is taken: refused, naming it and the way out
        with pytest.raises(UnvailError, match=rf"cannot serve Foxglove on 127\.0\.0\.1:{port}"):
            run_demonstration(s, out_dir=tmp_path / "b", bag=tmp_path / "b" / "bag",
                              script=script, real_time_factor=0, ui=False, foxglove=port)
        assert not (tmp_path / "b" / "bag").exists()   # stopped before any bag
    # WHEN served to Foxglove on a free port, THEN the same run and the same bag, byte for byte
    served = run_demonstration(s, out_dir=tmp_path / "c", bag=tmp_path / "c" / "bag",
                               script=script, real_time_factor=0, ui=False, foxglove=0)
    assert served.completed and served.decisions == plain.decisions
    assert (tmp_path / "c" / "bag" / "bag.mcap").read_bytes() == \
        (tmp_path / "a" / "bag" / "bag.mcap").read_bytes()


@pytest.mark.ros
def test_autopilot_events_are_marked_in_the_data_set(ros_domain_id: int, tiny_config: Path,
                                                     tmp_path: Path) -> None:
    from unvail.data.convert import samples_from_bags
    from unvail.data.demonstrators import demonstrator_per_sample
    from unvail.runs.demonstrate import run_demonstration

    s = _scenario(tiny_config, frames=1, runs=1)
    script = tmp_path / "s.txt"
    script.write_text("5: 2\n40: a\n60: a\n")
    r = run_demonstration(s, out_dir=tmp_path / "d", bag=tmp_path / "d" / "bag", script=script,
                          real_time_factor=0, ui=False)
    assert r.decisions == {"default": 6, "human": 74, "autopilot": 20}
    h = samples_from_bags([tmp_path / "d" / "bag"])
    who = demonstrator_per_sample(h)
    assert list(who[:6]) == ["default"] * 6 and set(who[6:41]) == {"human"}
    assert set(who[41:61]) == {"autopilot"} and set(who[61:]) == {"human"}
    assert set(h.ue[6:41]) == {2}
    from unvail.data.demonstrators import select_demonstrator

    mine = select_demonstrator(h, ["human"])
    assert len(mine) == 74 and set(demonstrator_per_sample(mine)) == {"human"}
    assert mine.provenance["demonstrator"]["selected"] == ["human"]
    q, a = h.queue_lengths[41:61], h.active_ue[41:61]
    assert list(h.ue[41:61]) == [expert_ue(tuple(x), int(y)) for x, y in zip(q, a, strict=True)]


@pytest.mark.ros
def test_pacing_follows_the_real_time_factor(ros_domain_id: int, tiny_config: Path,
                                            tmp_path: Path) -> None:
    from unvail.runs.demonstrate import DemonstrationError, run_demonstration

    s = _scenario(tiny_config, frames=1, runs=1)
    script = tmp_path / "s.txt"
    script.write_text("0: 1\n")
    runs = {}
    for x in (0.0, 10.0):
        r = run_demonstration(s, out_dir=tmp_path / f"p{x}", bag=tmp_path / f"p{x}" / "b",
                              script=script, real_time_factor=x, ui=False)
        runs[x] = (r.run_time, r.frames[0].end_time - s.start_time)
    simulated = runs[10.0][1]
    assert simulated > 10                                  # a frame of ~15 simulated seconds
    assert runs[10.0][0] >= 0.95 * simulated / 10, runs    # held to the factor
    assert runs[0.0][0] < 0.9 * simulated / 10, runs       # not held (a loaded machine: slack)
    with pytest.raises(DemonstrationError, match="--real-time-factor"):
        run_demonstration(s, out_dir=tmp_path / "bad", bag=tmp_path / "bad" / "b",
                          script=script, real_time_factor=-1, ui=False)


@pytest.mark.ros
def test_real_time_factor_parameter_is_checked(ros_domain_id: int, tiny_config: Path) -> None:
    import rclpy
    from rclpy.context import Context
    from rclpy.parameter import Parameter

    from unvail_bs.bs_node import BsNode
    from unvail_model.errors import ConfigError

    s = scenario_from_file(tiny_config)
    params = [Parameter(k, value=v) for k, v in s.to_parameters().items()]
    context = Context()
    rclpy.init(context=context)
    try:
        with pytest.raises(ConfigError, match=r"'real_time_factor' = -1.0 is invalid: allowed "
                                              r">= 0"):
            BsNode(context=context, parameter_overrides=[
                *params, Parameter("real_time_factor", value=-1.0)])
        bs = BsNode(context=context, parameter_overrides=params)
        assert bs._pacer.factor == 0.0                       # default: as fast as possible
        (bad,) = bs.set_parameters([Parameter("real_time_factor", value=-2.0)])
        assert not bad.successful and "allowed >= 0" in bad.reason
        (ok,) = bs.set_parameters([Parameter("real_time_factor", value=20.0)])
        assert ok.successful and bs._pacer.factor == 20.0
        bs.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)


def test_without_a_terminal_or_script_the_demonstration_says_so(tiny_config: Path,
                                                                tmp_path: Path) -> None:
    out = subprocess.run([str(UNVAIL), "demonstrate", "--config", str(tiny_config), "--out",
                          str(tmp_path / "d"), "--bag", str(tmp_path / "d" / "bag")],
                         stdin=subprocess.DEVNULL, capture_output=True, text=True, timeout=60,
                         check=False)
    assert out.returncode == 2
    assert "needs a person at a terminal" in out.stderr and "--script FILE" in out.stderr
    assert not (tmp_path / "d" / "bag").exists()
    teleop = subprocess.run([sys.executable, "-m", "unvail_teleop.teleop_node"],
                            stdin=subprocess.DEVNULL, capture_output=True, text=True,
                            timeout=60, check=False)
    assert teleop.returncode == 2 and "needs a terminal" in teleop.stderr


# -- a real terminal ----------------------------------------------------------------------------


class _Terminal:
    """A process on a pseudo-terminal, its screen rendered by pyte."""

    def __init__(self, args: list[str], columns: int, lines: int, env: dict[str, str]) -> None:
        self.master, slave = pty.openpty()
        self._size(slave, columns, lines)
        self.screen = pyte.Screen(columns, lines)
        self.stream = pyte.ByteStream(self.screen)
        self.proc = subprocess.Popen(args, stdin=slave, stdout=slave, stderr=slave, env=env,
                                     start_new_session=True)
        os.close(slave)

    @staticmethod
    def _size(fd: int, columns: int, lines: int) -> None:
        fcntl.ioctl(fd, termios.TIOCSWINSZ, struct.pack("HHHH", lines, columns, 0, 0))

    def resize(self, columns: int, lines: int) -> None:
        self._size(self.master, columns, lines)
        self.screen.resize(lines, columns)
        os.killpg(self.proc.pid, signal.SIGWINCH)

    def pump(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while True:
            left = end - time.monotonic()
            ready, _, _ = select.select([self.master], [], [], max(0.0, min(left, 0.05)))
            if ready:
                try:
                    data = os.read(self.master, 1 << 16)
                except OSError:  # the process closed the terminal
                    return
                self.stream.feed(data)
            if left <= 0:
                return

    @property
    def text(self) -> str:
        return "\n".join(self.screen.display)

    def wait_for(self, check: Callable[[str], bool], what: str, timeout: float = 30) -> str:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            self.pump(0.1)
            if check(self.text):
                return self.text
            if self.proc.poll() is not None:
                break
        raise AssertionError(f"the screen never showed {what}:\n{self.text}")

    def send(self, keys: str) -> None:
        os.write(self.master, keys.encode())

    def close(self) -> None:
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait(10)
        os.close(self.master)


def _event(text: str) -> int:
    m = re.search(r"event (\d+)", text)
    return int(m.group(1)) if m else -1


def _decisions(bag: Path) -> list[tuple[int, float, int, int, int]]:
    """(event, time, ue, decided_by, commanded) of each /uav/decision record, by rosbags."""
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    out = []
    with Reader(bag) as reader:
        conns = [c for c in reader.connections if c.topic == "/uav/decision"]
        for conn, _, raw in reader.messages(connections=conns):
            d = store.deserialize_cdr(raw, conn.msgtype).data
            out.append((int(d[3]), float(d[4]), int(d[5]), int(d[6]), int(d[7])))
    return out


def _commands(bag: Path, topic: str = "/uav/command") -> list[tuple[int, object]]:
    """(log time, data) of the messages of a std_msgs topic, by rosbags."""
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    with Reader(bag) as reader:
        conns = [c for c in reader.connections if c.topic == topic]
        return [(t, store.deserialize_cdr(raw, c.msgtype).data)
                for c, t, raw in reader.messages(connections=conns)]


@pytest.mark.ros
def test_flying_in_a_real_terminal(ros_domain_id: int, tiny_config: Path,
                                   tmp_path: Path) -> None:
    from unvail.data.convert import samples_from_bags

    out, bag = tmp_path / "me", tmp_path / "me" / "bag"
    env = dict(os.environ, TERM="xterm", LINES="", COLUMNS="")
    env.pop("LINES")
    env.pop("COLUMNS")
    term = _Terminal([str(UNVAIL), "demonstrate", "--config", str(tiny_config), "--frames",
                      "3", "--out", str(out), "--bag", str(bag), "--real-time-factor", "2"],
                     50, 12, env)
    try:
        term.wait_for(lambda t: "terminal too small: 50x12" in t, "the too-small message")
        term.resize(100, 30)
        screen = term.wait_for(lambda t: all(f"UE {i}  sector" in t for i in range(5)),
                               "every UE's queue after the resize")
        # the first decision is taken before any key (a command before it could not be
        # replayed from the bag: script_from_bag refuses it)
        screen = term.wait_for(lambda t: _event(t) >= 1, "the first events")
        assert "default: the longest queue, until you choose a UE" in screen
        assert "| 75 packets" in screen and "! 160 (40 from full)" in screen
        assert "drops so far in this frame" in screen and "the expert would choose" in screen
        term.send("x")
        term.wait_for(lambda t: "key 'x' does nothing" in t, "the unknown-key hint")
        term.send("3")
        term.wait_for(lambda t: "served: UE 3" in t and "you: UE 3" in t, "UE 3 served")
        term.send(" ")
        paused = _event(term.wait_for(lambda t: "PAUSED" in t, "the pause"))
        term.pump(0.6)
        assert _event(term.text) <= paused + 1                  # held (one event may finish)
        held = _event(term.text)
        term.send(" ")
        term.wait_for(lambda t: _event(t) > held + 2, "the events going on after the pause")
        term.send("+")
        term.wait_for(lambda t: "5x real time" in t, "the faster pace")
        term.send(" ")
        term.wait_for(lambda t: "PAUSED" in t, "the second pause")
        term.send("q")                                           # quit while paused
        assert term.proc.wait(30) == 0
    finally:
        term.close()
    frames = (out / "frames.csv").read_text().splitlines()
    assert frames[0].startswith("run,frame,events")
    assert json.loads((out / "summary.json").read_text())["quit"] is True
    samples = samples_from_bags([bag])                           # the bag is closed and readable
    assert len(samples) > 0
    decisions = _decisions(bag)
    first = next(i for i, d in enumerate(decisions) if d[4] == 3)
    _, _, ue, decided_by, _ = decisions[first]
    assert (ue, decided_by) == (3, 1)                            # the next decision is UE 3
    assert all(d[3] == 0 for d in decisions[:first])             # before: the longest queue
    from unvail_model.clock import ros_time_ns, run_span

    span = run_span(scenario_from_file(tiny_config))
    commands = _commands(bag)
    assert [c for _, c in commands] == [3]
    # paused while too small, resumed on the resize; then space, space, space (and q)
    assert [p for _, p in _commands(bag, "/bs/pause")] == [True, False, True, False, True]
    assert [x for _, x in _commands(bag, "/bs/real_time_factor")] == [5.0]

    # the recorded demonstration replayed (as fast as possible, headless): the same decisions
    from unvail.runs.demonstrate import run_demonstration

    replay = tmp_path / "replay"
    r = run_demonstration(scenario_from_file(tiny_config), out_dir=replay, bag=replay / "bag",
                          frames=3, script=bag, real_time_factor=0, ui=False)
    again = samples_from_bags([replay / "bag"])
    assert r.quit and np.array_equal(again.ue, samples.ue)
    assert np.array_equal(again.queue_lengths, samples.queue_lengths)
    assert (replay / "frames.csv").read_text() == (out / "frames.csv").read_text()
    # the command came in while the event before was on (or as this one began)
    assert ros_time_ns(0, decisions[first - 1][1], span) <= commands[0][0] <= \
        ros_time_ns(0, decisions[first][1], span)
