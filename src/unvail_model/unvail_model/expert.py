"""The expert (demonstrator) rule of the paper, exactly as SPEC.md states it."""

from __future__ import annotations

from collections.abc import Sequence

__all__ = ["NO_ACTIVE_UE", "argmax_lowest", "expert_ue"]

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
