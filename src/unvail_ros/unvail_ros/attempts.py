"""The attempt fence: which records of a run a node may act on (docs/faults.md).

Every protocol record carries ``run`` and ``attempt`` (``unvail_ros.topics.INDEX``). The BS
starts each run at attempt 1 and raises the attempt when it re-runs the run after a fault; a
resumed BS continues with a higher attempt than any it sent before (it keeps the attempt in
``summary.json``). A node acts only on the attempt it is in, and enters a new one only at the
attempt's first record (the run's event 0) and only if that attempt is not older than the
newest it has seen of the run. Everything else is stale: a stopped process that continues and
answers late, the transient-local history a restarted process is handed, a record of an
aborted attempt still on its way. Stale records are dropped and counted, never acted on, so a
re-run is right however soon it starts.
"""

from __future__ import annotations

from typing import Any

__all__ = ["AttemptFence"]


class AttemptFence:
    """The newest attempt of each run a node has seen, and how many stale records it dropped.

    Values are compared as decoded from the records (floats holding whole numbers).
    """

    __slots__ = ("_newest", "stale", "_stale_logged", "_logger", "_what")

    def __init__(self, logger: Any = None, what: str = "records") -> None:
        self._newest: dict[float, float] = {}
        self.stale = 0
        self._stale_logged = 0
        self._logger = logger
        self._what = what

    def newest(self, run: float) -> float:
        """The newest attempt of ``run`` seen here (0: none)."""
        return self._newest.get(run, 0.0)

    def enter(self, run: float, attempt: float, current: tuple[float, float]) -> bool:
        """A run's first record (event 0) of ``attempt``: whether the node starts it (rebuilds
        its state for the run from the seed), the node being in ``current`` (run, attempt).
        ``False`` (and counted stale) if a newer attempt of the run was seen, or if it is the
        attempt the node is in (its first record handed again: transient-local history a
        reader matched anew is given). The newest attempt of *another* run is entered again:
        a BS started anew on a graph that ran before sends attempt 1 of its first run."""
        if attempt < self._newest.get(run, 0.0) or (run, attempt) == current:
            self.stale += 1
            if self._logger is not None:
                self._logger.warning(
                    f"dropped the first record of run {int(run)} attempt {int(attempt)}: "
                    f"attempt {int(self._newest[run])} of that run was seen before (a late "
                    "record of an aborted attempt; if a BS was started anew on this graph "
                    "without resume, start it with resume:=true or restart this node)")
            return False
        self._newest[run] = attempt
        if self._logger is not None and (attempt > 1 or self.stale > self._stale_logged):
            self._logger.info(f"run {int(run)} attempt {int(attempt)}: state rebuilt from the "
                              f"seed; {self.stale - self._stale_logged} stale {self._what} "
                              "dropped since the last attempt began")
        self._stale_logged = self.stale
        return True

    def drop(self) -> None:
        """A record of another attempt than the current one (or of no attempt yet): stale."""
        self.stale += 1
