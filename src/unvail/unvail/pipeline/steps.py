"""A pipeline as a graph of steps, run one after another or on a pool of worker processes.

A ``Step`` is a call of a module-level function (workers receive it by reference, so it must
be importable: no lambdas, no closures) with picklable arguments. An argument ``Ref(name)``
(also inside lists, tuples and dicts) stands for the value step ``name`` returned; a step
starts when every step it refers to (and every name in ``after``) has ended. A step's value
therefore depends only on its own arguments, never on which worker ran it or in what order
the steps ended: ``run_steps`` with ``workers=1`` and with ``workers=N`` give the same values
(tests/test_pipeline_steps.py).

Scheduling: of the steps that are ready, the one with the longest chain of estimated ``cost``
to the end of the graph starts first (its "rank"), so the critical path (record -> training ->
the learner's closed loops) never waits behind steps that could run later.

Workers are ``spawn``-ed processes (no fork of a process holding torch or DDS threads) with
the math libraries limited to one thread each: the workers are the parallelism. They are not
daemonic, so a step may start processes of its own. They ignore SIGINT (a terminal sends it
to the whole process group); on Ctrl-C this process stops the workers (the steps they were
running are lost; the values of ended steps were handed to ``on_done``) and re-raises
``KeyboardInterrupt``.

Adding a step to a pipeline (a sweep cell, a generalist training): append
``Step("name", module_function, (arg, Ref("train_full")), cost=seconds)`` to the list the
pipeline builds; a step that combines others takes their ``Ref``\\ s as arguments.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import signal
import sys
import time
import traceback
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from multiprocessing.connection import Connection, wait
from typing import Any, cast

from unvail_model.errors import UnvailError

from ..system.cpus import THREAD_VARIABLES, available_cpus, single_threaded_children

__all__ = ["Ref", "Step", "StepResult", "StepError", "run_steps", "ranks", "simulate",
           "step_log", "available_cpus", "THREAD_VARIABLES", "single_threaded_children"]

#: The step this process is running (for ``step_log``).
_current_step: str | None = None


class StepError(UnvailError):
    """A step failed, or the graph of steps is malformed; the message names the step."""


@dataclass(frozen=True)
class Ref:
    """An argument of a step: the value the step ``name`` returned."""

    name: str


@dataclass(frozen=True)
class Step:
    """``fn(*args, **kwargs)`` once the steps it refers to have ended.

    ``cost``: an estimate of its seconds on one core, used only to order ready steps.
    ``after``: steps that must end first although no argument refers to them.
    """

    name: str
    fn: Callable[..., Any]
    args: tuple[Any, ...] = ()
    kwargs: Mapping[str, Any] = field(default_factory=dict)
    after: tuple[str, ...] = ()
    cost: float = 1.0

    def needs(self) -> set[str]:
        """The names of the steps this one waits for."""
        refs: set[str] = set()

        def collect(ref: Ref) -> Ref:
            refs.add(ref.name)
            return ref

        _walk((self.args, self.kwargs), collect)
        return refs | set(self.after)


def _walk(value: Any, on_ref: Callable[[Ref], Any]) -> Any:
    """``value`` with every ``Ref`` inside lists, tuples and dicts replaced by ``on_ref(ref)``."""
    if isinstance(value, Ref):
        return on_ref(value)
    if isinstance(value, (list, tuple)):
        return type(value)(_walk(v, on_ref) for v in value)
    if isinstance(value, dict):
        return {k: _walk(v, on_ref) for k, v in value.items()}
    return value


@dataclass
class StepResult:
    """What a step returned and when it ran (seconds from the start of ``run_steps``)."""

    name: str
    value: Any
    start: float
    end: float
    worker: int
    cpu: float = 0.0      # CPU seconds of the process that ran it, during the step

    @property
    def seconds(self) -> float:
        return self.end - self.start


def step_log(message: str) -> None:
    """Print ``message`` prefixed by the running step's name (one line, flushed, so lines of
    steps in several workers do not mix)."""
    prefix = f"  [{_current_step}] " if _current_step else "  "
    print(prefix + message, flush=True)


def ranks(steps: Sequence[Step]) -> dict[str, float]:
    """Each step's cost plus the largest rank of the steps that wait for it."""
    by_name = {s.name: s for s in steps}
    waiting: dict[str, list[str]] = {s.name: [] for s in steps}
    for s in steps:
        for n in s.needs():
            waiting[n].append(s.name)
    out: dict[str, float] = {}

    def rank(name: str, seen: tuple[str, ...] = ()) -> float:
        if name in out:
            return out[name]
        if name in seen:
            raise StepError(f"steps {' -> '.join((*seen, name))} form a cycle")
        r = by_name[name].cost + max((rank(w, (*seen, name)) for w in waiting[name]),
                                     default=0.0)
        out[name] = r
        return r

    for s in steps:
        rank(s.name)
    return out


def _check(steps: Sequence[Step]) -> None:
    names = [s.name for s in steps]
    dup = {n for n in names if names.count(n) > 1}
    if dup:
        raise StepError(f"step name(s) {', '.join(sorted(dup))} used twice; give each step "
                        "its own name")
    for s in steps:
        missing = s.needs() - set(names)
        if missing:
            raise StepError(f"step {s.name} waits for {', '.join(sorted(missing))}, which no "
                            "step is called")


def _resolve(step: Step, values: Mapping[str, Any]) -> tuple[tuple[Any, ...], dict[str, Any]]:
    def get(r: Ref) -> Any:
        return values[r.name]

    return _walk(tuple(step.args), get), _walk(dict(step.kwargs), get)


def _call(name: str, fn: Callable[..., Any], args: tuple[Any, ...],
          kwargs: dict[str, Any]) -> Any:
    global _current_step
    _current_step = name
    try:
        return fn(*args, **kwargs)
    finally:
        _current_step = None


def _worker(conn: Connection) -> None:
    """A worker's loop: receive ``(name, fn, args, kwargs)``, send back
    ``(name, ok, value or error text, exception or None, start, end)``."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    while True:
        try:
            job = conn.recv()
        except EOFError:
            return
        if job is None:
            return
        name, fn, args, kwargs = job
        start, cpu = time.time(), time.process_time()
        try:
            value = _call(name, fn, args, kwargs)
            reply: tuple[Any, ...] = (name, True, value, None, start, time.time(),
                                      time.process_time() - cpu)
        except BaseException as err:  # handed to the parent, which re-raises
            text = "".join(traceback.format_exception(err))
            reply = (name, False, text, err, start, time.time(), time.process_time() - cpu)
        try:
            conn.send(reply)
        except Exception as err:  # the value or exception does not pickle
            conn.send((name, False, f"step {name}: its result cannot be sent back: {err}",
                       None, start, time.time(), time.process_time() - cpu))
        sys.stdout.flush()


class _Pool:
    """``workers`` spawned processes, each fed one job at a time through its own pipe."""

    def __init__(self, workers: int) -> None:
        ctx = multiprocessing.get_context("spawn")
        self.procs: list[Any] = []
        self.conns: list[Connection] = []
        try:
            with single_threaded_children():   # the workers inherit one-thread settings
                self._start(ctx, workers)
        except BaseException:
            self.stop()
            raise

    def _start(self, ctx: Any, workers: int) -> None:
        for _ in range(workers):
            mine, theirs = ctx.Pipe()
            p = ctx.Process(target=_worker, args=(theirs,), name="unvail-step-worker")
            p.start()
            theirs.close()
            self.procs.append(p)
            self.conns.append(mine)

    def close(self) -> None:
        for c in self.conns:
            with contextlib.suppress(OSError):
                c.send(None)
        for p in self.procs:
            p.join(timeout=30)
        self.stop()

    def stop(self) -> None:
        for p in self.procs:
            if p.is_alive():
                p.terminate()
        for p in self.procs:
            p.join(timeout=10)
            if p.is_alive():
                p.kill()
                p.join()


def run_steps(steps: Sequence[Step], *, workers: int = 1,
              on_start: Callable[[Step, int], None] | None = None,
              on_done: Callable[[StepResult], None] | None = None) -> dict[str, StepResult]:
    """Run every step once its inputs exist; returns ``{name: StepResult}`` in ``steps``'
    order. ``workers=1`` runs them in this process; more start that many worker processes.
    ``on_start(step, worker)`` and ``on_done(result)`` are called in this process. A failing
    step stops the run: steps already running are stopped, and its exception is re-raised
    (a ``StepError`` with the worker's traceback when the exception does not pickle)."""
    _check(steps)
    rank = ranks(steps)
    order = {s.name: i for i, s in enumerate(steps)}
    pending = {s.name: s for s in steps}
    values: dict[str, Any] = {}
    results: dict[str, StepResult] = {}
    t0 = time.time()

    def ready() -> list[Step]:
        r = [s for s in pending.values() if s.needs() <= values.keys()]
        return sorted(r, key=lambda s: (-rank[s.name], order[s.name]))

    def finished(res: StepResult) -> None:
        values[res.name] = res.value
        results[res.name] = res
        if on_done is not None:
            on_done(res)

    if workers <= 1:
        while pending:
            s = ready()[0]
            del pending[s.name]
            if on_start is not None:
                on_start(s, 0)
            start, cpu = time.time() - t0, time.process_time()
            args, kwargs = _resolve(s, values)
            value = _call(s.name, s.fn, args, kwargs)
            finished(StepResult(s.name, value, start, time.time() - t0, 0,
                                time.process_time() - cpu))
        return {s.name: results[s.name] for s in steps}

    pool = _Pool(min(workers, len(steps)))
    idle = list(range(len(pool.conns)))
    running: dict[int, str] = {}
    old_term: Any = None
    with contextlib.suppress(ValueError):  # not the main thread: leave signals alone
        old_term = signal.signal(signal.SIGTERM, _interrupt)
    try:
        while pending or running:
            for s in ready():
                if not idle:
                    break
                w = idle.pop(0)
                del pending[s.name]
                args, kwargs = _resolve(s, values)
                pool.conns[w].send((s.name, s.fn, args, kwargs))
                running[w] = s.name
                if on_start is not None:
                    on_start(s, w)
            if not running:
                raise StepError("no step can start: " + ", ".join(sorted(pending)))
            # wait() returns some of the objects it was given: here Connections.
            for conn in cast("list[Connection]", wait([pool.conns[w] for w in running])):
                w = pool.conns.index(conn)
                try:
                    name, ok, value, err, start, end, cpu = conn.recv()
                except (EOFError, OSError):
                    pool.procs[w].join(timeout=5)
                    raise StepError(f"the worker running step {running[w]} died (exit code "
                                    f"{pool.procs[w].exitcode}); see the messages above") from None
                del running[w]
                idle.append(w)
                idle.sort()
                if not ok:
                    if isinstance(err, BaseException):
                        raise err from StepError(f"step {name} failed in worker {w}:\n{value}")
                    raise StepError(f"step {name} failed in worker {w}:\n{value}")
                finished(StepResult(name, value, start - t0, end - t0, w, cpu))
        pool.close()
    except BaseException:
        pool.stop()
        raise
    finally:
        if old_term is not None:
            signal.signal(signal.SIGTERM, old_term)
    return {s.name: results[s.name] for s in steps}


def _interrupt(signum: int, frame: object) -> None:
    """SIGTERM while the pool runs: stop as Ctrl-C does (the workers are stopped)."""
    raise KeyboardInterrupt


def simulate(steps: Sequence[Step], seconds: Mapping[str, float], workers: int) -> float:
    """The end time of ``steps`` list-scheduled as ``run_steps`` does on ``workers`` idle
    processes, each step taking ``seconds[name]`` (e.g. its measured CPU seconds)."""
    rank = ranks(steps)
    order = {s.name: i for i, s in enumerate(steps)}
    pending = {s.name: s for s in steps}
    end: dict[str, float] = {}
    free = [0.0] * max(1, workers)
    running: list[tuple[float, str]] = []
    now = 0.0
    while pending or running:
        ready = sorted((s for s in pending.values() if s.needs() <= end.keys()),
                       key=lambda s: (-rank[s.name], order[s.name]))
        for s in ready:
            w = min(range(len(free)), key=lambda i: free[i])
            if free[w] > now:
                break
            del pending[s.name]
            free[w] = now + seconds.get(s.name, 0.0)
            running.append((free[w], s.name))
        if not running:
            raise StepError("no step can start: " + ", ".join(sorted(pending)))
        running.sort()
        t, name = running.pop(0)
        end[name] = now = t
    return max(end.values(), default=0.0)
