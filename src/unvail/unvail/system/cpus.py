"""The CPUs of this process and the math libraries' threads in the processes it starts: the
worker pools of the pipeline (``unvail.pipeline.steps``) and of the sweep's backends
(``unvail.sweeps.backends``) are the parallelism, so each worker runs on one thread."""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator

__all__ = ["THREAD_VARIABLES", "available_cpus", "single_threaded_children"]

#: Math libraries limited to one thread in each worker.
THREAD_VARIABLES = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


def available_cpus() -> int:
    """The CPUs this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


@contextlib.contextmanager
def single_threaded_children() -> Iterator[None]:
    """While inside: ``THREAD_VARIABLES`` set to 1, so that processes started here (pool
    workers) run their math libraries on one thread; the caller's values are restored."""
    saved = {k: os.environ.get(k) for k in THREAD_VARIABLES}
    os.environ.update({k: "1" for k in THREAD_VARIABLES})
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
