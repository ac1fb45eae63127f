"""``unvail reproduce``: the whole pipeline at the paper's scale (``make reproduce``).

10 expert training runs x 50 frames x 1000 events and 2 test runs (other run indices, so other
random streams), recorded with the direct engine (the graph's bags, byte for byte; ``--engine
graph`` records through the ROS graph); 40 epochs for both feature sets, then 4 DAgger rounds
for the ``full`` learner (docs/dagger.md); closed loop on the paper scenario and both
new-rates scenarios, 30 runs of 50 frames per policy in the direct engine, with 95 %
intervals of the paired differences, and the headline (paper scenario, ``full`` learner and
expert) on its first 5 runs in the ROS graph too, checked equal to the direct engine's frames
(``--graph-runs``; ``--eval-engine graph`` runs every closed loop in the graph).

Independent steps run at once on ``--workers`` processes (default: every CPU): the two
recordings, the two trainings, the expert's closed loops beside the trainings, the learners'
closed loops in stretches of ``--eval-chunk-runs`` runs. The numbers do not depend on the
number of workers (tests/test_pipeline_steps.py); ``pipeline.json`` has each step's start,
end and worker.
"""

from __future__ import annotations

import argparse

from ..pipeline.pipeline import REPRODUCE
from .demo import add_pipeline_arguments, run_with

__all__ = ["add_arguments", "run"]


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_pipeline_arguments(p, REPRODUCE)


def run(args: argparse.Namespace) -> int:
    return run_with(args, REPRODUCE)
