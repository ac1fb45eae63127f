"""``unvail reproduce``: the whole pipeline at the paper's scale (``make reproduce``).

10 expert training runs x 50 frames x 1000 events and 2 test runs (other run indices, so other
random streams), recorded through the ROS graph (``--engine direct`` writes the same bags
much faster); 40 epochs for both feature sets, then 4 DAgger rounds for the ``full`` learner
(docs/dagger.md); closed loop on the paper scenario and both new-rates scenarios, each three
runs of 50 frames per policy. Measured on the 2-core machine before DAgger and with one
closed-loop run: 16 min in the graph (record 415 s, training 177 + 172 s, closed loop 116 +
62 s, report 10 s); with ``--engine direct`` the recording took 87 s instead.
"""

from __future__ import annotations

import argparse

from ..experiments.pipeline import REPRODUCE
from .demo import add_pipeline_arguments, run_with

__all__ = ["add_arguments", "run"]


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_pipeline_arguments(p, REPRODUCE)


def run(args: argparse.Namespace) -> int:
    return run_with(args, REPRODUCE)
