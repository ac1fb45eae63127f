"""The ``main()`` every node executable shares: init, build, spin, clean shutdown."""

from __future__ import annotations

import sys
from collections.abc import Callable

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from unvail_model.errors import UnvailError

__all__ = ["run_node"]


def run_node(factory: Callable[[], Node], args: list[str] | None = None) -> int:
    """Run one node until it finishes, Ctrl-C or SIGTERM; returns the exit code.

    A configuration error is printed as one line naming the parameter and what is allowed, and
    the process exits with code 2 (nothing else is started).
    """
    from rclpy.experimental import EventsExecutor

    rclpy.init(args=args)
    node: Node | None = None
    code = 0
    try:
        try:
            node = factory()
        except UnvailError as err:
            print(f"error: {err}", file=sys.stderr)
            return 2
        executor = EventsExecutor()
        executor.add_node(node)
        done = getattr(node, "done", None)
        if done is not None:
            executor.spin_until_future_complete(done)
            code = int(getattr(node, "exit_code", 0))
        else:
            executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        code = 130
    finally:
        if node is not None:
            close = getattr(node, "close", None)
            if close is not None:
                close()
            node.destroy_node()
        rclpy.try_shutdown()
    return code
