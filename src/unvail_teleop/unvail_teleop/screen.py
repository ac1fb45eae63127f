"""The teleop's terminal UI, drawn with curses (the standard library's terminal-UI library).

``run_screen`` draws the node's view about ten times a second, reads keys without blocking the
graph, follows resizes (``KEY_RESIZE``) and returns when the person presses ``q`` or
``finished()`` becomes true. A terminal smaller than the view needs shows a message instead,
and the graph is paused until the terminal is large enough again (a person cannot fly blind).
"""

from __future__ import annotations

import contextlib
import curses
import os
import sys
from collections.abc import Callable
from typing import Any

from unvail_model.errors import UnvailError

from .view import min_size, render

__all__ = ["run_screen", "NoTerminalError"]

_REFRESH_MS = 100


class NoTerminalError(UnvailError):
    """The UI cannot start: no terminal, or one curses cannot drive."""


def _key_name(ch: Any) -> str | None:
    """A key from ``get_wch`` as the teleop's key string; ``None`` for keys to skip."""
    if isinstance(ch, str):
        if ch in ("\n", "\r"):
            return None
        return ch
    if ch == curses.KEY_RESIZE:
        return None
    if isinstance(ch, int) and 0 <= ch < 256:
        return chr(ch)
    return f"<{curses.keyname(ch).decode(errors='replace') if ch >= 0 else ch}>"


def _draw(stdscr: Any, node: Any) -> None:
    lines, columns = stdscr.getmaxyx()
    view = node.snapshot()
    stdscr.erase()
    for y, text in enumerate(render(view, columns, lines)):
        # the last column of the last line cannot take a character: stop one short
        with contextlib.suppress(curses.error):
            stdscr.addnstr(y, 0, text, max(0, columns - 1 if y == lines - 1 else columns),
                           curses.A_BOLD if y == 0 else curses.A_NORMAL)
    stdscr.refresh()


def _loop(stdscr: Any, node: Any, finished: Callable[[], bool]) -> str:
    with contextlib.suppress(curses.error):
        curses.curs_set(0)
    stdscr.timeout(_REFRESH_MS)
    stdscr.keypad(True)
    held = False  # the graph paused here because the screen is too small
    while True:
        lines, columns = stdscr.getmaxyx()
        need_c, need_l = min_size(node.view.ue_count)
        small = columns < need_c or lines < need_l
        if small and not held and not node.view.paused:
            node.hold(True, "paused while the terminal was too small")
            held = True
        elif not small and held:
            node.hold(False, "resumed: the terminal is large enough")
            held = False
        _draw(stdscr, node)
        if node.quit_requested.is_set():
            return "quit"
        if finished():
            return "finished"
        try:
            ch = stdscr.get_wch()
        except curses.error:  # timeout: no key
            continue
        if ch == curses.KEY_RESIZE:
            curses.update_lines_cols()
            continue
        key = _key_name(ch)
        if key is not None:
            node.press(key)


def run_screen(node: Any, *, finished: Callable[[], bool]) -> str:
    """Run the UI until ``q`` (returns ``"quit"``) or ``finished()`` (``"finished"``).

    ``node`` has ``snapshot()``, ``press(key)`` and ``quit_requested`` (``TeleopNode``).
    Raises ``NoTerminalError`` without a terminal curses can use.
    """
    if not (sys.stdin.isatty() and sys.stdout.isatty()):
        raise NoTerminalError("the teleop UI needs a terminal: stdin and stdout are not a "
                              "TTY")
    os.environ.setdefault("ESCDELAY", "25")
    try:
        return curses.wrapper(_loop, node, finished)
    except curses.error as err:
        raise NoTerminalError(f"curses cannot drive this terminal (TERM="
                              f"{os.environ.get('TERM', '')!r}): {err}") from err
