"""Every use of rclpy's private API, behind one door, each with a fallback on the public API.

The hooks were written against rclpy 7.1.6 (ROS 2 Jazzy; pinned exactly in pyproject.toml and
requirements.txt). Each capability is checked once, at import, by exercising it on objects
that need no context (a ``Clock``, a ``Time``, the pybind classes); one that is missing or
behaves otherwise is replaced by its public fallback, with one warning. Outputs are the same
either way (frames.csv and bags byte for byte; a test runs both), only slower.

===================  ===========================================  ===============================
capability           private hook (rclpy 7.1.6)                   public fallback
===================  ===========================================  ===============================
``raw_publish``      ``Publisher.handle.publish_raw(bytes)``      ``Publisher.publish(bytes)``
``raw_clock``        ``Node._time_source`` (its ``_clock_sub``,   rclpy's own ``TimeSource``:
                     ``_last_time_set``), ``Node._clock``,        every node subscribes
                     ``Clock.handle.set_ros_time_override``,      ``/clock`` and deserialises it;
                     ``rcl_time_point_t``, ``Time._time_handle``  the BS sets its clock with
                                                                  ``ROSClock.set_ros_time_override``
``take_message``     ``Subscription.handle.take_message``         spin the node in a fresh
                                                                  ``SingleThreadedExecutor``
                                                                  (ordinary callbacks)
``overrides``        ``Node._parameter_overrides``                a short-lived probe node with
                                                                  ``automatically_declare_...``
===================  ===========================================  ===============================

``UNVAIL_COMPAT_FALLBACK=1`` (or a comma list of capability names) forces fallbacks for a
process; ``forced_fallback()`` does so for a block of code (tests, benchmarks). Callers bind
what these functions return when they build a node, so a switch applies to nodes built inside
the block.
"""

from __future__ import annotations

import contextlib
import os
import struct
import warnings
from collections.abc import Callable, Iterable, Iterator, Sequence
from typing import Any

from rclpy.clock import Clock, ClockType, ROSClock
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.publisher import Publisher
from rclpy.subscription import Subscription
from rclpy.time import Time

__all__ = [
    "CAPABILITIES", "RCLPY_VERSION", "FALLBACK_ENV", "available", "active", "forced_fallback",
    "publisher_sender", "parameter_overrides", "drain_subscriptions", "clock_subscription",
    "raw_clock_subscription", "remove_clock_subscription", "ClockDriver", "rclpy_version",
]

#: The rclpy version the hooks were written and tested against.
RCLPY_VERSION = "7.1.6"
FALLBACK_ENV = "UNVAIL_COMPAT_FALLBACK"
CAPABILITIES = ("raw_publish", "raw_clock", "take_message", "overrides")

# A time point built from a plain int clock type costs half of one built from the enum.
_ROS_TIME_INT = int(ClockType.ROS_TIME)
_TIME_POINT: Any = getattr(_rclpy, "rcl_time_point_t", None)
_UNPACK_CLOCK = struct.Struct("<iI").unpack_from


def rclpy_version() -> str:
    """The installed rclpy's version ('unknown' if its distribution has no metadata)."""
    from importlib import metadata

    for dist in ("ros-jazzy-rclpy", "ros-rclpy", "rclpy"):
        try:
            return metadata.version(dist)
        except metadata.PackageNotFoundError:
            continue
    return "unknown"


# -- capability checks (run once, at import) -------------------------------------------------
def _check_raw_publish() -> None:
    if not callable(getattr(_rclpy.Publisher, "publish_raw", None)):
        raise AttributeError("_rclpy.Publisher has no publish_raw")
    if not isinstance(Publisher.__dict__.get("handle"), property):
        raise AttributeError("Publisher.handle is not a property")


def _check_raw_clock() -> None:
    point = _TIME_POINT(5, _ROS_TIME_INT)
    clock = ROSClock()
    clock.handle.set_ros_time_override(point)
    clock.handle.set_ros_time_override_is_enabled(True)
    if clock.now().nanoseconds != 5:
        raise ValueError("Clock.handle.set_ros_time_override did not set the time")
    t = Time(nanoseconds=0, clock_type=ClockType.ROS_TIME)
    t._time_handle = _TIME_POINT(7, _ROS_TIME_INT)
    if t.nanoseconds != 7:
        raise ValueError("Time._time_handle does not hold the time")
    from rclpy.time_source import TimeSource

    source = TimeSource()
    if source._clock_sub is not None or not isinstance(source._last_time_set, Time):
        raise AttributeError("TimeSource has no _clock_sub / _last_time_set")
    names = Node.__init__.__code__.co_names   # attributes the constructor sets
    if "_time_source" not in names or "_clock" not in names:
        raise AttributeError("Node has no _time_source / _clock")


def _check_take_message() -> None:
    if not callable(getattr(_rclpy.Subscription, "take_message", None)):
        raise AttributeError("_rclpy.Subscription has no take_message")


def _check_overrides() -> None:
    if "_parameter_overrides" not in Node.__init__.__code__.co_names:
        raise AttributeError("Node has no _parameter_overrides")


_CHECKS: dict[str, Callable[[], None]] = {
    "raw_publish": _check_raw_publish,
    "raw_clock": _check_raw_clock,
    "take_message": _check_take_message,
    "overrides": _check_overrides,
}


def _probe() -> frozenset[str]:
    ok = set()
    version = rclpy_version()
    for name, check in _CHECKS.items():
        try:
            check()
        except Exception as err:  # any failure means: do not use this hook
            warnings.warn(f"unvail_ros.compat: rclpy {version} lacks the private hook "
                          f"'{name}' ({err}); using the public fallback (slower, same results)",
                          RuntimeWarning, stacklevel=3)
            continue
        ok.add(name)
    return frozenset(ok)


def _forced_by_env() -> frozenset[str]:
    value = os.environ.get(FALLBACK_ENV, "").strip()
    if value in ("", "0"):
        return frozenset()
    if value in ("1", "all", "true"):
        return frozenset(CAPABILITIES)
    names = frozenset(v.strip() for v in value.split(",") if v.strip())
    unknown = names - set(CAPABILITIES)
    if unknown:
        raise ValueError(f"{FALLBACK_ENV}={value!r}: unknown capability "
                         f"{', '.join(sorted(unknown))}; use 1 or some of "
                         f"{', '.join(CAPABILITIES)}")
    return names


_AVAILABLE = _probe()
_forced: frozenset[str] = _forced_by_env()


def available() -> frozenset[str]:
    """The hooks that this rclpy provides (checked at import)."""
    return _AVAILABLE


def active(name: str) -> bool:
    """Whether the private hook ``name`` is in use (available and not forced off)."""
    if name not in _CHECKS:
        raise ValueError(f"unknown capability {name!r}; one of {', '.join(CAPABILITIES)}")
    return name in _AVAILABLE and name not in _forced


@contextlib.contextmanager
def forced_fallback(names: Iterable[str] = CAPABILITIES) -> Iterator[None]:
    """Use the public fallbacks of ``names`` (default: all) for nodes built in this block."""
    global _forced
    names = frozenset(names)
    unknown = names - set(CAPABILITIES)
    if unknown:
        raise ValueError(f"unknown capability {', '.join(sorted(unknown))}")
    old = _forced
    _forced = old | names
    try:
        yield
    finally:
        _forced = old


# -- publishing --------------------------------------------------------------------------------
def publisher_sender(publisher: Publisher) -> Callable[[bytes], None]:
    """``send(data)``: publish CDR bytes on ``publisher``.

    Hook: the C-level ``publish_raw``, which skips ``Publisher.publish``'s type check and handle
    guard (a microsecond or two of Python per message); callers publish only encoded bytes,
    from their executor's thread, while the publisher lives. Fallback: ``Publisher.publish``,
    which accepts ``bytes`` and publishes them raw.
    """
    if active("raw_publish"):
        return publisher.handle.publish_raw  # type: ignore[no-any-return]
    return publisher.publish


# -- parameter overrides ---------------------------------------------------------------------
def parameter_overrides(node: Node) -> dict[str, Any]:
    """Every parameter override ``node`` got, name -> value: from ``--params-file`` sections
    that match its name (``/**`` and its own), ``-p`` arguments and the constructor's
    ``parameter_overrides``. rclpy keeps them whether or not they are declared.

    Fallback (no hook): a probe node of the same name, namespace and context that declares
    its overrides automatically; it sees the command line's, not the constructor's.
    """
    if active("overrides"):
        got = getattr(node, "_parameter_overrides", None)
        if isinstance(got, dict):
            return {str(k): getattr(v, "value", v) for k, v in got.items()}
    probe = Node(node.get_name(), namespace=node.get_namespace(), context=node.context,
                 automatically_declare_parameters_from_overrides=True,
                 start_parameter_services=False, enable_rosout=False)
    try:
        # rclpy annotates the values as plain values; they are Parameter objects.
        params: dict[str, Any] = probe.get_parameters_by_prefix("")
        return {name: p.value for name, p in params.items()}
    finally:
        probe.destroy_node()


# -- subscriptions ---------------------------------------------------------------------------
def drain_subscriptions(node: Node, subscriptions: Sequence[Subscription]) -> int:
    """Hand every message that arrived on ``subscriptions`` but was not delivered yet (the
    executor stopped first) to its callback; returns how many.

    Hook: ``take_message`` per subscription, in order (per topic, after what was delivered).
    Fallback: spin ``node`` in a fresh ``SingleThreadedExecutor`` until nothing is ready; the
    node's other callbacks may run too, and topics interleave (per topic the order is kept).
    Raw subscriptions get bytes either way. A context already shut down drains nothing.
    """
    if active("take_message"):
        taken = 0
        for sub in subscriptions:
            callback = sub.callback
            try:
                with sub.handle:
                    while True:
                        got = sub.handle.take_message(sub.msg_type, sub.raw)
                        if got is None:
                            break
                        callback(got[0])
                        taken += 1
            except Exception:  # context already shut down: nothing to take
                continue
        return taken
    return _drain_by_spinning(node, subscriptions)


def _drain_by_spinning(node: Node, subscriptions: Sequence[Subscription]) -> int:
    from rclpy.executors import SingleThreadedExecutor

    if not node.context.ok():
        return 0
    count = [0]
    originals = [(sub, sub.callback) for sub in subscriptions]

    def counted(cb: Callable[[Any], None]) -> Callable[[Any], None]:
        def wrapper(msg: Any) -> None:
            count[0] += 1
            cb(msg)
        return wrapper

    for sub, cb in originals:
        sub.callback = counted(cb)
    executor = SingleThreadedExecutor(context=node.context)
    try:
        executor.add_node(node)
        while True:
            before = count[0]
            executor.spin_once(timeout_sec=0.0)
            if count[0] == before:
                executor.spin_once(timeout_sec=0.0)  # the iterator may hold a stale wait
                if count[0] == before:
                    break
    except Exception:  # context shut down meanwhile: keep what was drained
        pass
    finally:
        with contextlib.suppress(Exception):
            executor.remove_node(node)
        executor.shutdown(timeout_sec=0.0)
        for sub, cb in originals:
            sub.callback = cb
    return count[0]


# -- simulated time ----------------------------------------------------------------------------
def clock_subscription(node: Node) -> Subscription | None:
    """The ``/clock`` subscription of ``node``'s ``TimeSource`` (None: wall time, or the hook
    is off and rclpy's subscription is left alone)."""
    if not active("raw_clock"):
        return None
    return node._time_source._clock_sub


def remove_clock_subscription(node: Node) -> None:
    """Destroy the ``TimeSource``'s ``/clock`` subscription of ``node`` (hook only)."""
    source = node._time_source
    if source._clock_sub is not None:
        node.destroy_subscription(source._clock_sub)
        source._clock_sub = None


def _shared_last_time(nodes: Sequence[Node]) -> Time:
    """A ``Time`` that becomes every node's ``TimeSource._last_time_set`` and that the setters
    update in place (one attribute store per message instead of a new ``Time``), so a clock
    attached later starts from the last time, as with rclpy's own callback."""
    last = Time(nanoseconds=nodes[0]._time_source._last_time_set.nanoseconds,
                clock_type=ClockType.ROS_TIME)
    for n in nodes:
        n._time_source._last_time_set = last
    return last


def _clock_callback(clocks: Sequence[Clock], last: Time) -> Callable[[bytes], None]:
    """A raw ``/clock`` callback that sets every clock of ``clocks`` and keeps ``last``."""
    setters = tuple(c.handle.set_ros_time_override for c in clocks)
    point_t = _TIME_POINT
    unpack = _UNPACK_CLOCK
    ros_time = _ROS_TIME_INT
    if len(setters) == 1:
        (set_one,) = setters

        def on_clock(data: bytes) -> None:
            sec, nsec = unpack(data, 4)
            point = point_t(sec * 1_000_000_000 + nsec, ros_time)
            set_one(point)
            last._time_handle = point
    else:
        def on_clock(data: bytes) -> None:
            sec, nsec = unpack(data, 4)
            point = point_t(sec * 1_000_000_000 + nsec, ros_time)
            for set_ros_time in setters:
                set_ros_time(point)
            last._time_handle = point
    return on_clock


def raw_clock_subscription(nodes: Sequence[Node], msg_type: Any, topic: str) -> bool:
    """Replace ``nodes[0]``'s ``TimeSource`` subscription by a raw one that sets the clock of
    every node of ``nodes`` (the others' subscriptions are removed). ``False`` and nothing
    changed if the hook is off or ``nodes[0]`` does not subscribe ``/clock``."""
    if not active("raw_clock") or not nodes:
        return False
    node = nodes[0]
    source = node._time_source
    old = source._clock_sub
    if old is None:
        return False
    qos = old.qos_profile
    for n in nodes[1:]:
        remove_clock_subscription(n)
    node.destroy_subscription(old)
    callback = _clock_callback([n.get_clock() for n in nodes], _shared_last_time(nodes))
    source._clock_sub = node.create_subscription(msg_type, topic, callback, qos, raw=True)
    return True


class ClockDriver:
    """Sets a node's ROS clock to each time it publishes on ``/clock`` itself (the BS).

    Hook: the node's ``TimeSource`` subscription (a delivery per event to itself) is removed,
    the clock is set through its handle, and ``drive`` lets other nodes of the process share
    the very clock. Fallback: the subscription stays (rclpy sets the clock again on each
    delivery, to the same time), the clock is set with ``ROSClock.set_ros_time_override``,
    and ``drive`` leaves the other nodes on their own ``TimeSource``.
    """

    __slots__ = ("_node", "_set", "_last", "hooked")

    def __init__(self, node: Node) -> None:
        self._node = node
        self.hooked = active("raw_clock")
        clock = node.get_clock()
        # Takes an rcl time point (hook) or a Time (fallback); None: no ROSClock to set.
        self._set: Callable[[Any], None] | None
        if self.hooked:
            remove_clock_subscription(node)
            self._set = clock.handle.set_ros_time_override
            self._last: Time | None = _shared_last_time([node])
        else:
            self._set = clock.set_ros_time_override if isinstance(clock, ROSClock) else None
            self._last = None

    def drive(self, nodes: Sequence[Node]) -> bool:
        """Let ``nodes`` (same process and context) share this node's clock and drop their
        ``/clock`` subscriptions; ``False`` if the hook is off (nothing changed)."""
        if not self.hooked or not nodes:
            return False
        clock = self._node.get_clock()
        if not isinstance(clock, ROSClock):  # rclpy gives every node a ROSClock
            return False
        for n in nodes:
            remove_clock_subscription(n)
            n._clock = clock
        self._last = _shared_last_time([self._node, *nodes])
        return True

    def set_ns(self, ns: int) -> None:
        setter = self._set
        if setter is None:
            return
        if self.hooked:
            point = _TIME_POINT(ns, _ROS_TIME_INT)
            setter(point)
            self._last._time_handle = point  # type: ignore[union-attr]
        else:
            setter(Time(nanoseconds=ns, clock_type=ClockType.ROS_TIME))

