"""Where a sweep's cells run: in this process, in a local process pool, or as Ray tasks.

Every backend runs the same function (``sweep_cells.run_cell``) on the same picklable tasks
and hands each result to ``done`` in this process as the cell ends, so the stored cells (and
the tables built from them) do not depend on the backend; only the order cells end in and
their wall times do.

Ctrl-C: the pool's workers ignore SIGINT (a terminal sends it to the whole process group),
so only this process sees it; the backend then stops the workers (the cells they were running
are lost, every finished cell has been handed to ``done``) and re-raises KeyboardInterrupt.
"""

from __future__ import annotations

import multiprocessing
import signal
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from typing import Any, Protocol

from ..system.cpus import THREAD_VARIABLES, available_cpus, single_threaded_children
from .sweep_cells import CellResult, CellTask, SweepError, run_cell

__all__ = ["BACKENDS", "Backend", "SerialBackend", "LocalBackend", "RayBackend",
           "make_backend", "available_cpus"]

BACKENDS = ("local", "ray", "serial")



class Backend(Protocol):
    name: str

    def describe(self) -> str: ...

    def run(self, tasks: Sequence[CellTask], done: Callable[[CellResult], None]) -> None: ...


class SerialBackend:
    """One cell after another in this process (the reference the others are measured on)."""

    name = "serial"

    def describe(self) -> str:
        return "this process (serial)"

    def run(self, tasks: Sequence[CellTask], done: Callable[[CellResult], None]) -> None:
        for t in tasks:
            done(run_cell(t))


def _init_worker() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)


class LocalBackend:
    """A pool of ``workers`` processes (default: every CPU), started with ``spawn`` (no fork
    of a process that may hold threads: torch, DDS); each worker keeps its loaded policies
    from cell to cell."""

    name = "local"

    def __init__(self, workers: int | None = None) -> None:
        if workers is not None and workers < 1:
            raise SweepError(f"--workers {workers}: allowed >= 1")
        self.workers = workers or available_cpus()

    def describe(self) -> str:
        return f"a local pool of {self.workers} process(es)"

    def run(self, tasks: Sequence[CellTask], done: Callable[[CellResult], None]) -> None:
        workers = min(self.workers, len(tasks))
        if workers <= 1:
            SerialBackend().run(tasks, done)
            return
        # concurrent.futures rather than multiprocessing.Pool: a Pool whose worker dies (killed,
        # out of memory, a module that fails to import) silently replaces it and waits forever
        # for the lost cell; the executor raises BrokenProcessPool instead.
        with single_threaded_children():   # inherited by the workers, started on submit
            pool = ProcessPoolExecutor(workers, initializer=_init_worker,
                                       mp_context=multiprocessing.get_context("spawn"))
            futures = [pool.submit(run_cell, t) for t in tasks]
        try:
            for future in as_completed(futures):
                done(future.result())
        except BrokenProcessPool as err:
            _stop_workers(pool)
            raise SweepError(
                "a worker process of the local pool died (killed, or out of memory) before its "
                "cell ended; every finished cell is stored: run the same command again to "
                "continue") from err
        except BaseException:
            _stop_workers(pool)
            raise
        pool.shutdown(wait=True)


def _stop_workers(pool: ProcessPoolExecutor) -> None:
    """Cancel the cells not started and end the workers at once (their running cells are
    lost; a worker ignores SIGINT, so it is terminated)."""
    for child in multiprocessing.active_children():
        child.terminate()
    pool.shutdown(wait=True, cancel_futures=True)  # joins the manager thread and the workers


class RayBackend:
    """Each cell a Ray task (one CPU): on a local Ray instance started here (``num_cpus``
    CPUs, default all), or on the cluster at ``address`` (``auto``: the one ``ray start``
    runs on this machine). The cluster's nodes need this project installed (the same venv)
    and the checkpoints of ``bc`` policies at the same paths."""

    name = "ray"

    def __init__(self, address: str | None = None, num_cpus: int | None = None) -> None:
        self.address, self.num_cpus = address, num_cpus

    def describe(self) -> str:
        return (f"the Ray cluster at {self.address}" if self.address else
                f"a local Ray instance ({self.num_cpus or available_cpus()} CPUs)")

    def run(self, tasks: Sequence[CellTask], done: Callable[[CellResult], None]) -> None:
        try:
            import ray
        except ImportError as err:
            raise SweepError("--backend ray needs Ray: pip install '.[ray]' (or "
                             "make ray), or use --backend local") from err
        started = False
        if not ray.is_initialized():
            kwargs: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False,
                                      "runtime_env": {"env_vars": {
                                          k: "1" for k in THREAD_VARIABLES}}}
            if self.address:
                kwargs["address"] = self.address
            else:
                kwargs["num_cpus"] = self.num_cpus or available_cpus()
            try:
                ray.init(**kwargs)
            except ConnectionError as err:
                raise SweepError(f"cannot reach the Ray cluster at {self.address}: {err}; "
                                 "start it with 'ray start --head' or fix --address") from err
            started = True
        remote = ray.remote(num_cpus=1, max_retries=0)(run_cell)
        pending = [remote.remote(t) for t in tasks]
        try:
            while pending:
                ready, pending = ray.wait(pending, num_returns=1)
                done(ray.get(ready[0]))
        except BaseException:
            for ref in pending:
                ray.cancel(ref, force=True)
            raise
        finally:
            if started:
                ray.shutdown()


def make_backend(name: str, *, workers: int | None = None, address: str | None = None
                 ) -> Any:
    """The backend called ``name`` (``BACKENDS``)."""
    if name == "local":
        return LocalBackend(workers)
    if name == "serial":
        return SerialBackend()
    if name == "ray":
        return RayBackend(address=address, num_cpus=workers)
    raise SweepError(f"--backend {name!r}: choose one of {', '.join(BACKENDS)}")
