"""The expert (demonstrator) rule of the paper, exactly as SPEC.md states it.

Two forms of the one rule: ``expert_ue`` for one state (the UAV node calls it every event) and
``expert_ue_batch`` for arrays of states (relabelling a data set; tests check that the two agree
on random states, ties and first events included).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

__all__ = ["NO_ACTIVE_UE", "argmax_lowest", "expert_ue", "expert_ue_batch"]

#: Value of ``active_ue`` before the first event of a run (no UE served yet).
NO_ACTIVE_UE = -1


def argmax_lowest(values: Sequence[int]) -> int:
    """Index of the largest value; ties go to the lowest index."""
    top = values[0]
    for v in values:
        if v > top:
            top = v
    try:
        return values.index(top)  # the first occurrence: the lowest index on ties
    except AttributeError:  # a sequence without .index (a numpy array, say)
        for i, v in enumerate(values):
            if v == top:
                return i
        raise ValueError("argmax of values that compare unequal to their maximum") from None


def expert_ue(queue_lengths: Sequence[int], active_ue: int, queue_limit: int = 200,
              overflow_margin: int = 40, service_threshold: int = 75) -> int:
    """The UE the expert serves next.

    ``active_ue`` is the UE served at the previous event, or ``NO_ACTIVE_UE`` at the first
    event of a run. Rules, in order (``q`` the queue lengths, ``p`` the active UE):

    0. first event: ``argmax q``;
    1. some UE close to overflow (``queue_limit - q_i < overflow_margin``): ``argmax q``,
       else ``p``;
    2. ``q_k < service_threshold``: ``argmax q``;
    3. every ``q_i < service_threshold``: ``p`` (stay);
    4. ``q_k == 0``: ``argmax q``.
    """
    # argmax_lowest, inlined, as this runs every event (a loop beats max() for a few UEs)
    top = queue_lengths[0]
    for q in queue_lengths:
        if q > top:
            top = q
    try:
        best = queue_lengths.index(top)
    except AttributeError:  # no .index (a numpy array, say)
        best = argmax_lowest(queue_lengths)
    if active_ue < 0:
        return best
    k = best if queue_limit - top < overflow_margin else active_ue
    if queue_lengths[k] < service_threshold:
        k = best
    if top < service_threshold:
        k = active_ue
    if queue_lengths[k] == 0:
        k = best
    return k


def expert_ue_batch(queue_lengths: np.ndarray, active_ue: np.ndarray, *, queue_limit: int,
                    overflow_margin: int, service_threshold: int) -> np.ndarray:
    """``expert_ue`` for arrays: the expert's UE (int8) for every row of ``queue_lengths``
    ``(n, N)`` with the active UE ``active_ue`` ``(n,)`` (``NO_ACTIVE_UE``: first event).

    numpy's ``argmax`` returns the first maximum, which is the rule's tie-break (lowest id).
    """
    q = np.asarray(queue_lengths)
    p = np.asarray(active_ue).astype(np.intp)
    rows = np.arange(len(q))
    best = q.argmax(axis=1) if len(q) else np.zeros(0, np.intp)
    top = q[rows, best]
    first = p < 0
    stay = np.where(first, best, p)
    k = np.where(queue_limit - top < overflow_margin, best, stay)      # rule 1
    k = np.where(q[rows, k] < service_threshold, best, k)              # rule 2
    k = np.where(top < service_threshold, stay, k)                     # rule 3
    k = np.where(q[rows, k] == 0, best, k)                             # rule 4
    return np.where(first, best, k).astype(np.int8)
