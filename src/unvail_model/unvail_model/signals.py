"""SIGINT and SIGTERM routed to one handler for the length of a ``with`` block.

Every long-running entry point (the in-process runner, a demonstration, the launcher) stops
cleanly on Ctrl-C or SIGTERM the same way: the handler asks for a stop, the work finishes
its current step, and the previous handlers come back at the end. Outside the main thread
signals cannot be set, so they are left alone there.
"""

from __future__ import annotations

import contextlib
import signal
from collections.abc import Callable, Iterator
from typing import Any

__all__ = ["stop_signals"]


@contextlib.contextmanager
def stop_signals(handler: Callable[[int, Any], None]) -> Iterator[None]:
    """Call ``handler(signum, frame)`` on SIGINT and SIGTERM inside the block."""
    old = {}
    for sig in (signal.SIGINT, signal.SIGTERM):
        with contextlib.suppress(ValueError):  # not the main thread: leave signals alone
            old[sig] = signal.signal(sig, handler)
    try:
        yield
    finally:
        for sig, previous in old.items():
            signal.signal(sig, previous)
