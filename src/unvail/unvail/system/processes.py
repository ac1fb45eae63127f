"""The node processes of ``unvail launch``: each the leader of its own process group, with its
log, its restarts, and the kernel's SIGTERM when the launcher dies (``PR_SET_PDEATHSIG``)."""

from __future__ import annotations

import contextlib
import ctypes
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path

__all__ = ["NodeProcess", "describe_code", "stop_nodes", "LogLines", "POLL_S"]

POLL_S = 0.05
_LOG_TAIL_LINES = 25


def _pdeathsig() -> Callable[[], None] | None:
    """A ``preexec_fn`` that asks the kernel to SIGTERM the child when the launcher dies."""
    if not sys.platform.startswith("linux"):
        return None
    try:
        libc = ctypes.CDLL(None, use_errno=True)
    except OSError:
        return None
    prctl = libc.prctl

    def preexec() -> None:
        prctl(1, int(signal.SIGTERM), 0, 0, 0)  # PR_SET_PDEATHSIG

    return preexec


class NodeProcess:
    """One node's OS process (the leader of its own process group), its log and restarts."""

    def __init__(self, name: str, command: list[str], env: dict[str, str], log: Path) -> None:
        self.name, self.command, self.env, self.log = name, command, env, log
        self.popen: subprocess.Popen[bytes] | None = None
        self.starts = 0
        self.stopping = False
        self.started_at = 0.0
        self.quick_deaths = 0  # deaths in a row within QUICK_DEATH_S of a start

    def start(self) -> int:
        self.log.parent.mkdir(parents=True, exist_ok=True)
        with self.log.open("ab") as out:
            if self.starts:
                out.write(f"\n--- restarted by unvail launch ({self.starts}) ---\n".encode())
                out.flush()
            self.popen = subprocess.Popen(
                self.command, env=self.env, stdin=subprocess.DEVNULL, stdout=out,
                stderr=subprocess.STDOUT, process_group=0, preexec_fn=_pdeathsig())
        self.starts += 1
        self.stopping = False
        self.started_at = time.monotonic()
        return self.popen.pid

    @property
    def pid(self) -> int:
        assert self.popen is not None
        return self.popen.pid

    def poll(self) -> int | None:
        return None if self.popen is None else self.popen.poll()

    def signal(self, sig: int) -> None:
        """Send ``sig`` to the node's process group (nothing if it is gone)."""
        if self.popen is None:
            return
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(self.popen.pid, sig)

    def group_alive(self) -> bool:
        if self.popen is None:
            return False
        try:
            os.killpg(self.popen.pid, 0)
        except ProcessLookupError:
            return False
        except PermissionError:
            return True
        return True

    def tail(self, lines: int = _LOG_TAIL_LINES) -> str:
        try:
            text = self.log.read_text(errors="replace").splitlines()
        except OSError:
            return ""
        return "\n".join(f"  {line}" for line in text[-lines:])


def describe_code(code: int | None) -> str:
    if code is None:
        return "running"
    if code < 0:
        try:
            return f"killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"killed by signal {-code}"
    return f"exit code {code}"


def stop_nodes(nodes: Sequence[NodeProcess], grace: float, sig: int = signal.SIGINT) -> None:
    """Send ``sig`` to ``nodes`` and wait up to ``grace`` s for their groups to end; SIGKILL
    what is left."""
    for n in nodes:
        if n.poll() is None:
            n.stopping = True
            n.signal(sig)
    deadline = time.monotonic() + grace
    while time.monotonic() < deadline and any(n.poll() is None for n in nodes):
        time.sleep(POLL_S)
    for n in nodes:
        if n.poll() is None or n.group_alive():
            n.signal(signal.SIGKILL)
    for n in nodes:
        if n.popen is not None:
            with contextlib.suppress(subprocess.TimeoutExpired):
                n.popen.wait(timeout=grace)


class LogLines:
    """The complete lines a process appended to its log since the last call."""

    def __init__(self, path: Path) -> None:
        self.path, self._offset, self._partial = path, 0, b""

    def new(self) -> list[str]:
        try:
            with self.path.open("rb") as f:
                f.seek(self._offset)
                data = f.read()
        except OSError:
            return []
        self._offset += len(data)
        lines = (self._partial + data).split(b"\n")
        self._partial = lines.pop()
        return [line.decode(errors="replace") for line in lines]
