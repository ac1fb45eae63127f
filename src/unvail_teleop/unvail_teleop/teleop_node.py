"""The teleop node: a person flies the UAV (policy ``human``) from a terminal UI.

It subscribes to what it shows (``/x2/scheduling``, ``/uav/relay``, ``/uav/decision``,
``/uav/battery``, ``/bs/frame_metrics``) and publishes what the keys say: ``/uav/command``
(``std_msgs/Int32``, the UE to serve), ``/uav/autopilot`` (``std_msgs/Bool``), ``/bs/pause``
(``std_msgs/Bool``) and ``/bs/real_time_factor`` (``std_msgs/Float64``). A script
(``script=``: ``(event, key)`` pairs) presses keys as the events come, in the executor's
thread, so a scripted demonstration is deterministic: a key pressed at event E reaches the UAV
before its decision of event E + 1.

    ros2 run unvail_teleop teleop_node --ros-args --params-file config/paper.yaml
"""

from __future__ import annotations

import sys
import threading
from collections.abc import Callable, Sequence
from typing import Any

from rclpy.context import Context
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile

from unvail_ros import topics
from unvail_ros.codec import RecordCodec
from unvail_ros.graph_node import GraphNode
from unvail_ros.params import declare, declare_scenario, get
from unvail_ros.qos import COMMAND_QOS, PROTOCOL_QOS

from .view import TeleopView, faster, key_action, slower

__all__ = ["TeleopNode", "main"]



class TeleopNode(GraphNode):
    """Shows the graph in a ``TeleopView`` and turns key presses into commands.

    ``press`` may be called from any thread (the UI's); the view is guarded by ``lock``.
    ``on_event`` is called in the executor's thread after each X2 message.
    """

    def __init__(self, *, node_name: str = "teleop", context: Context | None = None,
                 parameter_overrides: list[Parameter] | None = None,
                 script: Sequence[tuple[int, str]] = (), **kwargs: Any) -> None:
        super().__init__(node_name, context=context, parameter_overrides=parameter_overrides,
                         automatically_declare_parameters_from_overrides=False, **kwargs)
        declare(self, "real_time_factor", 10.0,
                "the BS's real_time_factor at the start (shown; + and - step from it)")
        self.scenario = s = declare_scenario(self)
        self.n = n = s.ue_count
        self.lock = threading.Lock()
        self.view = TeleopView.of(s, float(get(self, "real_time_factor")))
        self.quit_requested = threading.Event()
        self.script = list(script)
        self._script_at = 0
        self._script_run = -1
        self.presses: list[tuple[int, str, str]] = []   # (event, key, what it did)
        fma = topics.msg_class(topics.FLOAT64_MULTI_ARRAY)
        x2 = topics.Record(topics.X2, topics.x2_fields(n))
        self._unpack_x2 = RecordCodec(x2).unpacker()
        self._x2_queues, self._x2_sectors = x2.span("queue_length", n), x2.span("sector", n)
        self._unpack_relay = RecordCodec(topics.Record(topics.RELAY, topics.RELAY_FIELDS)
                                         ).unpacker(("run", "event", "ue", "uav_sector",
                                                     "battery"))
        self._unpack_decision = RecordCodec(topics.Record(
            topics.UAV_DECISION, topics.DECISION_FIELDS)).unpacker(
                ("decided_by", "commanded", "autopilot"))
        deep = QoSProfile(depth=PROTOCOL_QOS.depth)  # reliable, volatile, no message lost
        self.create_subscription(fma, topics.X2, self._on_x2, deep, raw=True)
        self.create_subscription(fma, topics.RELAY, self._on_relay, deep, raw=True)
        self.create_subscription(fma, topics.UAV_DECISION, self._on_decision, deep, raw=True)
        self.create_subscription(topics.msg_class(topics.BATTERY_STATE), topics.UAV_BATTERY,
                                 self._on_battery, 10)
        self.create_subscription(fma, topics.FRAME_METRICS, self._on_frame, deep, raw=True)
        self.command_pub = self.create_publisher(topics.msg_class(topics.INT32),
                                                 topics.UAV_COMMAND, COMMAND_QOS)
        self.autopilot_pub = self.create_publisher(topics.msg_class(topics.BOOL),
                                                   topics.UAV_AUTOPILOT, COMMAND_QOS)
        self.pause_pub = self.create_publisher(topics.msg_class(topics.BOOL),
                                               topics.BS_PAUSE, COMMAND_QOS)
        self.factor_pub = self.create_publisher(topics.msg_class(topics.FLOAT64),
                                                topics.BS_REAL_TIME_FACTOR, COMMAND_QOS)
        self.on_event: Callable[[TeleopView], None] | None = None

    # -- records -----------------------------------------------------------------------------
    def _on_x2(self, data: bytes) -> None:
        v = self._unpack_x2(data)
        q, sec = self._x2_queues, self._x2_sectors
        run, event = int(v[0]), int(v[3])
        with self.lock:
            self.view.on_x2(run, int(v[2]), event, v[4], [int(x) for x in v[q]],
                            [int(x) for x in v[sec]], int(v[sec.stop]))
        if self.script:
            self._play(run, event)
        if self.on_event is not None:
            self.on_event(self.view)

    def _play(self, run: int, event: int) -> None:
        if run != self._script_run:
            self._script_run, self._script_at = run, 0
        script, i = self.script, self._script_at
        while i < len(script) and script[i][0] <= event:
            self.press(script[i][1])
            i += 1
        self._script_at = i

    def _on_relay(self, data: bytes) -> None:
        run, event, ue, sector, battery = self._unpack_relay(data)
        with self.lock:
            self.view.on_relay(int(run), int(event), int(ue), int(sector), battery)

    def _on_decision(self, data: bytes) -> None:
        decided_by, commanded, autopilot = self._unpack_decision(data)
        with self.lock:
            self.view.on_decision(int(decided_by), int(commanded), autopilot > 0.5)

    def _on_battery(self, msg: Any) -> None:
        with self.lock:
            self.view.battery_percentage = float(msg.percentage)

    def _on_frame(self, data: bytes) -> None:
        with self.lock:
            self.view.frames_done += 1

    # -- keys --------------------------------------------------------------------------------
    def press(self, key: str) -> str:
        """Do what ``key`` says; returns the hint shown (also for an unknown key)."""
        msg_class = topics.msg_class
        act = key_action(key, self.n)
        with self.lock:
            v = self.view
            if act.kind == "serve":
                self.command_pub.publish(msg_class(topics.INT32)(data=act.ue))
                v.commanded = act.ue
                hint = f"serving UE {act.ue} from the next event"
                if v.autopilot:
                    hint += " (the autopilot is on: a hands control back to you)"
            elif act.kind == "autopilot":
                on = not v.autopilot
                self.autopilot_pub.publish(msg_class(topics.BOOL)(data=on))
                v.autopilot = on
                hint = ("autopilot on: the expert decides (a again: you)" if on else
                        "autopilot off: you decide"
                        + ("" if v.commanded >= 0 else "; the longest queue until you choose"))
            elif act.kind == "pause":
                v.paused = not v.paused
                self.pause_pub.publish(msg_class(topics.BOOL)(data=v.paused))
                hint = "paused: space resumes" if v.paused else "resumed"
            elif act.kind in ("faster", "slower"):
                x = (faster if act.kind == "faster" else slower)(v.real_time_factor)
                v.real_time_factor = x
                self.factor_pub.publish(msg_class(topics.FLOAT64)(data=float(x)))
                hint = ("as fast as possible" if x == 0 else f"{x:g}x real time")
            elif act.kind == "quit":
                self.quit_requested.set()
                hint = "quitting: the current frame is dropped, the bag is closed"
            else:
                shown = "space" if key == " " else repr(key)
                hint = (f"key {shown} does nothing: 0-{self.n - 1} serve a UE, a autopilot, "
                        "space pause, +/- speed, q quit")
            v.hint = hint
            self.presses.append((v.event, key, act.kind))
        return hint

    def hold(self, paused: bool, hint: str) -> None:
        """Pause (``True``) or resume the graph without a key (the screen too small)."""
        with self.lock:
            self.view.paused = paused
            self.view.hint = hint
            self.pause_pub.publish(topics.msg_class(topics.BOOL)(data=paused))

    def snapshot(self) -> TeleopView:
        """A copy of the view (for drawing outside the lock)."""
        import copy

        with self.lock:
            return copy.deepcopy(self.view)


def has_terminal() -> bool:
    """Whether stdin and stdout are a terminal (the UI needs one)."""
    return sys.stdin.isatty() and sys.stdout.isatty()


def main(args: list[str] | None = None) -> None:
    """``ros2 run unvail_teleop teleop_node``: the UI until ``q`` (or Ctrl-C)."""
    import rclpy
    from rclpy.experimental import EventsExecutor
    from rclpy.signals import SignalHandlerOptions

    from unvail_model.errors import UnvailError

    from .screen import NoTerminalError, run_screen

    if not has_terminal():
        print("teleop_node: needs a terminal (stdin and stdout are not a TTY); run it in a "
              "terminal window", file=sys.stderr)
        raise SystemExit(2)
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    node: TeleopNode | None = None
    code = 0
    try:
        try:
            node = TeleopNode()
        except UnvailError as err:
            print(f"error: {err}", file=sys.stderr)
            raise SystemExit(2) from None
        executor = EventsExecutor()
        executor.add_node(node)
        stop = threading.Event()

        def spin() -> None:
            while not stop.is_set():
                executor.spin_once(timeout_sec=0.1)

        thread = threading.Thread(target=spin, name="teleop-executor", daemon=True)
        thread.start()
        try:
            run_screen(node, finished=lambda: False)
        except NoTerminalError as err:
            print(f"teleop_node: {err}", file=sys.stderr)
            code = 2
        except KeyboardInterrupt:
            code = 130
        stop.set()
        thread.join(timeout=5)
        executor.shutdown()
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    raise SystemExit(code)


if __name__ == "__main__":
    main()

