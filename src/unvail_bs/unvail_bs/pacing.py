"""Pacing of the lockstep graph by the BS: a real-time factor and a pause.

``real_time_factor`` (BS parameter): 0, the default, starts each event as soon as the last one
ended (as fast as the graph goes); ``x > 0`` starts the event at simulated time ``t`` no earlier
than ``(t - t0) / x`` wall seconds after the pacing's anchor (1.0: simulated seconds at wall
speed; 10: ten times faster). A graph slower than that runs as fast as it can; more than a
quarter of a second behind, the anchor moves up (no burst to catch up).

Changed live by ``ros2 param set /bs real_time_factor X`` or a ``std_msgs/Float64`` on
``/bs/real_time_factor``; ``std_msgs/Bool`` on ``/bs/pause`` (``true``) holds the graph before
its next event until ``false``; ``start_paused`` (BS parameter, default false) holds it before
its first event until then. Holding uses one steady-clock timer, started only while an event
waits; at factor 0 and not paused the next event is published at once, with no timer.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Any

from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.parameter import Parameter

from unvail_model.errors import ConfigError
from unvail_ros import topics
from unvail_ros.params import declare, get
from unvail_ros.qos import COMMAND_QOS

__all__ = ["Pacer", "PARAMETER"]

PARAMETER = "real_time_factor"
_BEHIND_S = 0.25   # re-anchor when the graph is this far behind the paced schedule
_TICK_S = 0.05     # while paused (or a long wait): look at pause and stop this often


def check_factor(value: Any) -> float:
    """``value`` as a real-time factor, or ``ConfigError`` naming what is allowed."""
    try:
        x = float(value)
    except (TypeError, ValueError):
        x = math.nan
    if not math.isfinite(x) or x < 0:
        raise ConfigError(f"parameter '{PARAMETER}' = {value!r} is invalid: allowed >= 0 "
                          "(0: as fast as possible, 1: simulated seconds at wall speed, "
                          "10: ten times faster)")
    return x


class Pacer:
    """Decides when the BS publishes its next event. ``publish`` starts the next event;
    ``interrupt`` ends the run (a stop requested while an event was held); ``sim_time`` is the
    simulated time of the next event; ``stopping`` says whether a stop was requested."""

    def __init__(self, node: Node, *, publish: Callable[[], None],
                 interrupt: Callable[[], None], sim_time: Callable[[], float],
                 stopping: Callable[[], bool]) -> None:
        declare(node, PARAMETER, 0.0, "0: as fast as possible; x > 0: x simulated seconds per "
                "wall second (1: real time)")
        self.node = node
        declare(node, "start_paused", False, "hold the graph before its first event until "
                "false on /bs/pause (time to connect a viewer)")
        self.factor = check_factor(get(node, PARAMETER))
        self.paused = bool(get(node, "start_paused"))
        self._publish, self._interrupt = publish, interrupt
        self._sim_time, self._stopping = sim_time, stopping
        self._anchor: tuple[float, float] | None = None   # (wall, simulated) seconds
        self._held = False
        self._timer = node.create_timer(_TICK_S, self._tick, autostart=False,
                                        clock=Clock(clock_type=ClockType.STEADY_TIME))
        node.add_on_set_parameters_callback(self._on_parameters)
        qos = COMMAND_QOS
        node.create_subscription(topics.msg_class(topics.BOOL), topics.BS_PAUSE,
                                 self._on_pause, qos)
        node.create_subscription(topics.msg_class(topics.FLOAT64), topics.BS_REAL_TIME_FACTOR,
                                 self._on_factor, qos)

    # -- inputs ------------------------------------------------------------------------------
    def _on_parameters(self, params: list[Parameter]) -> SetParametersResult:
        for p in params:
            if p.name == PARAMETER:
                try:
                    x = check_factor(p.value)
                except ConfigError as err:
                    return SetParametersResult(successful=False, reason=str(err))
                self._set_factor(x)
        return SetParametersResult(successful=True)

    def _on_factor(self, msg: Any) -> None:
        try:
            self.node.set_parameters([Parameter(PARAMETER, value=float(msg.data))])
        except Exception as err:  # rclpy raises on a refused value; keep running
            self.node.get_logger().warning(f"{topics.BS_REAL_TIME_FACTOR}: {err}")
        if self.factor != float(msg.data):
            self.node.get_logger().warning(
                f"{topics.BS_REAL_TIME_FACTOR} = {msg.data} refused: allowed >= 0")

    def _set_factor(self, x: float) -> None:
        self.factor = x
        self._anchor = None
        if self._held:
            self._tick()

    def _on_pause(self, msg: Any) -> None:
        self.paused = bool(msg.data)
        self._anchor = None
        if self._held and not self.paused:
            self._tick()

    @property
    def holding(self) -> bool:
        """Whether the next event waits for the end of a pause (it is not published yet)."""
        return self._held and self.paused

    # -- the next event ----------------------------------------------------------------------
    def first_event(self) -> None:
        """Publish a run's first event now, or hold it while paused (the pace starts anew)."""
        self._anchor = None
        self.next_event()

    def next_event(self) -> None:
        """Publish the next event now, or hold it until its paced time or the end of a pause."""
        if not self.factor and not self.paused:
            self._publish()
            return
        self._held = True
        self._tick()

    def _tick(self) -> None:
        self._timer.cancel()
        if self._stopping():
            self._held = False
            self._interrupt()
            return
        if self.paused:
            self._wait(_TICK_S)
            return
        if self.factor:
            now, t = time.monotonic(), self._sim_time()
            a = self._anchor
            if a is None or t < a[1]:
                a = self._anchor = (now, t)
            delay = a[0] + (t - a[1]) / self.factor - now
            if delay < -_BEHIND_S:
                self._anchor = (now, t)
            elif delay > 0.0005:
                self._wait(min(delay, _TICK_S))
                return
        self._held = False
        self._publish()

    def _wait(self, seconds: float) -> None:
        self._timer.timer_period_ns = max(1, int(seconds * 1e9))
        self._timer.reset()
