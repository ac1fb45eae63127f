"""The ``main()`` every node executable shares: init, build, spin, clean shutdown."""

from __future__ import annotations

import sys
from collections.abc import Callable

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.task import Future

from unvail_model.errors import UnvailError

__all__ = ["run_node", "spin_until_done"]


def spin_until_done(executor: object, future: object, poll: float = 0.25) -> None:
    """Spin until ``future`` is done. rclpy 7.1.6's EventsExecutor does not return from
    ``spin_until_future_complete`` without a timeout when a timer callback completes the
    future, so spin in bounded slices."""
    while not future.done():  # type: ignore[attr-defined]
        executor.spin_until_future_complete(future, timeout_sec=poll)  # type: ignore[attr-defined]


def run_node(factory: Callable[[], Node], args: list[str] | None = None) -> int:
    """Run one node until it finishes, Ctrl-C or SIGTERM; returns the exit code.

    A configuration error is printed as one line naming the parameter and what is allowed, and
    the process exits with code 2 (nothing else is started). SIGINT/SIGTERM set a flag checked
    between 0.25 s spin slices (rclpy installs no handler), so the context is still valid when
    the node's ``close()`` runs: it can still drain and publish (the recorder closes its bag).
    Never ``executor.spin()``: in rclpy 7.1.6 it busy-waits and ignores SIGINT/SIGTERM.
    """
    import signal

    from rclpy.experimental import EventsExecutor
    from rclpy.signals import SignalHandlerOptions

    stop: list[int] = []

    def on_signal(signum: int, frame: object) -> None:
        stop.append(signum)

    old = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
    # SIGUSR1 prints every thread's Python stack to stderr (the node's log) and goes on: what
    # a node that hangs is doing (the chaos runner sends it before it kills a hung trial).
    import faulthandler

    faulthandler.register(signal.SIGUSR1, all_threads=True)
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    node: Node | None = None
    code = 0
    try:
        try:
            node = factory()
            # Overrides no node reads (a typo) are refused, not ignored (unvail_ros.params).
            from .params import check_node_overrides

            check_node_overrides(node, sys.argv if args is None else args)
        except UnvailError as err:
            print(f"error: {err}", file=sys.stderr)
            return 2
        executor = EventsExecutor()
        executor.add_node(node)
        done = getattr(node, "done", None)
        future = done if done is not None else Future()
        while not stop and not future.done():
            executor.spin_until_future_complete(future, timeout_sec=0.25)
        code = 130 if stop else int(getattr(node, "exit_code", 0))
        executor.shutdown()
    except (KeyboardInterrupt, ExternalShutdownException):
        code = 130
    finally:
        if node is not None:
            close = getattr(node, "close", None)
            if close is not None:
                close()
            node.destroy_node()
        rclpy.try_shutdown()
        for sig, handler in old.items():
            signal.signal(sig, handler)
    return code
