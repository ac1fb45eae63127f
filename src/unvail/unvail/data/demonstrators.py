"""Who decided each event of a human demonstration, from the bag's ``/uav/decision`` records.

A bag recorded by ``unvail demonstrate`` has one ``/uav/decision`` record per event
(``unvail_ros.topics.DECISION_FIELDS``): ``decided_by`` is 0 (default: the longest queue,
before the person's first command), 1 (the person) or 2 (the autopilot, i.e. the expert). A
data set converted from such bags keeps it in its provenance, run-length coded
(``provenance["demonstrator"]["segments"]``: ``[run, first_event, last_event, who]``), and
``demonstrator_per_sample`` expands it back to one value per sample. Bags without the topic
(the expert's, a learner's) have no such entry.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from unvail_model.samples import ARRAY_FIELDS, DatasetError, Samples
from unvail_ros import topics
from unvail_ros.codec import RecordCodec

from ..bags.errors import BagReadError
from ..bags.mcap import MESSAGE_HEADER_SIZE, McapSummary, chunk_messages

__all__ = ["DEMONSTRATORS", "UNKNOWN", "decisions_of_bag", "decided_records",
           "demonstrator_codes",
           "bag_demonstrator_codes", "demonstrator_entry",
           "demonstrator_provenance", "demonstrator_per_sample", "select_demonstrator",
           "REGIONS", "state_regions", "compare_with_expert"]

#: ``decided_by`` codes of ``/uav/decision``, in code order.
DEMONSTRATORS = ("default", "human", "autopilot")
#: A sample whose event has no ``/uav/decision`` record.
UNKNOWN = -1


def _decision_columns(files: Sequence[Path], summaries: Sequence[McapSummary],
                      names: Sequence[str]) -> np.ndarray | None:
    """``(m, len(names))`` float64 values of every ``/uav/decision`` record of a bag, in file
    order, or ``None`` if the bag has no such topic."""
    # today's record, and the one of bags recorded before the attempt field
    layouts = []
    for fields in (topics.DECISION_FIELDS,
                   tuple(f for f in topics.DECISION_FIELDS if f != "attempt")):
        codec = RecordCodec(topics.Record(topics.UAV_DECISION, fields))
        layouts.append((codec, MESSAGE_HEADER_SIZE + codec.data_offset,
                        np.concatenate([8 * fields.index(n) + np.arange(8) for n in names])))
    parts: list[np.ndarray] = []
    found = False
    for path, summary in zip(files, summaries, strict=True):
        ids = tuple(summary.channel_ids(topics.UAV_DECISION))
        if not ids:
            continue
        found = True
        where = f"MCAP file {path}"
        try:
            with open(path, "rb") as f:
                for chunk in summary.chunks:
                    buf, offs, _ = chunk_messages(f, chunk, ids, where)
                    for cid in ids:
                        o = offs.get(cid)
                        if o is None or not o.size:
                            continue
                        length = int(buf[int(o[0]) + 1:int(o[0]) + 9].view("<u8")[0])
                        codec, at, cols = next(
                            (x for x in layouts
                             if 0 <= length - (x[1] - 9 + 8 * x[0].n) <= 3), layouts[0])
                        if int(o.max()) + at + 8 * codec.n > buf.size:
                            raise BagReadError(f"{where} is corrupt: a {topics.UAV_DECISION} "
                                               "message runs past its chunk")
                        parts.append(buf[o[:, None] + (at + cols)].view("<f8"))
        except OSError as err:
            raise BagReadError(f"cannot read {where}: {err.strerror}") from err
    if not found:
        return None
    return np.concatenate(parts) if parts else np.zeros((0, len(names)))


def decisions_of_bag(files: Sequence[Path], summaries: Sequence[McapSummary]
                     ) -> tuple[np.ndarray, np.ndarray] | None:
    """``(key, decided_by)`` of every ``/uav/decision`` record of a bag (``key`` = run·2³² +
    event, as the converter joins), or ``None`` if the bag has no such topic."""
    v = _decision_columns(files, summaries, ("run", "event", "decided_by"))
    if v is None:
        return None
    return (v[:, 0].astype(np.int64) << 32) + v[:, 1].astype(np.int64), v[:, 2].astype(np.int8)


def decided_records(files: Sequence[Path], summaries: Sequence[McapSummary]
                    ) -> np.ndarray | None:
    """``(event, commanded, autopilot)`` of every ``/uav/decision`` record (first run of the
    bag, in event order), or ``None`` if the bag has no such topic."""
    v = _decision_columns(files, summaries, ("run", "event", "commanded", "autopilot"))
    if v is None:
        return None
    if len(v):
        v = v[v[:, 0] == v[:, 0].min()]
        v = v[np.argsort(v[:, 1], kind="stable")]
    return v[:, 1:]


def demonstrator_codes(decisions: tuple[np.ndarray, np.ndarray], run: np.ndarray,
                       event: np.ndarray) -> np.ndarray:
    """``decided_by`` for each sample ``(run, event)`` (``UNKNOWN`` where no record)."""
    key, who = decisions
    want = (run.astype(np.int64) << 32) + event.astype(np.int64)
    order = np.argsort(key, kind="stable")
    k, w = key[order], who[order]
    # an event decided in several attempts of its run (re-runs after faults): the last one
    i = np.clip(np.searchsorted(k, want, side="right") - 1, 0, max(len(k) - 1, 0))
    out = np.full(len(want), UNKNOWN, np.int8)
    if len(k):
        hit = k[i] == want
        out[hit] = w[i[hit]]
    return out


def bag_demonstrator_codes(files: Sequence[Path], summaries: Sequence[McapSummary],
                           run: np.ndarray, event: np.ndarray) -> np.ndarray | None:
    """``decided_by`` for one bag's samples, or ``None`` if the bag is no demonstration."""
    decisions = decisions_of_bag(files, summaries)
    return None if decisions is None else demonstrator_codes(decisions, run, event)


def demonstrator_entry(parts: Sequence[tuple[int, np.ndarray | None]], run: np.ndarray,
                       event: np.ndarray) -> dict[str, Any] | None:
    """The provenance entry of a data set made of bags whose ``(samples, codes)`` are
    ``parts`` (codes ``None`` for a bag without decisions: its samples are ``unknown``), or
    ``None`` if no bag is a demonstration."""
    if all(codes is None for _, codes in parts):
        return None
    codes = np.concatenate([np.full(m, UNKNOWN, np.int8) if c is None else c
                            for m, c in parts])
    return demonstrator_provenance(codes, run, event)


def demonstrator_provenance(codes: np.ndarray, run: np.ndarray,
                            event: np.ndarray) -> dict[str, Any]:
    """The provenance entry: counts per demonstrator and run-length segments."""
    names = {i: n for i, n in enumerate(DEMONSTRATORS)} | {UNKNOWN: "unknown"}
    segments: list[list[Any]] = []
    for j in range(len(codes)):
        r, e, c = int(run[j]), int(event[j]), int(codes[j])
        last = segments[-1] if segments else None
        if last is not None and last[0] == r and last[2] == e - 1 and last[3] == names[c]:
            last[2] = e
        else:
            segments.append([r, e, e, names[c]])
    counts = {names[c]: int(np.count_nonzero(codes == c)) for c in (*range(3), UNKNOWN)}
    return {
        "what": "who decided each event (/uav/decision decided_by): default = the longest "
                "queue before the person's first command, human = the person, autopilot = "
                "the expert; segments are [run, first_event, last_event, who] in sample order",
        "counts": {k: v for k, v in counts.items() if v or k != "unknown"},
        "segments": segments,
    }


def demonstrator_per_sample(samples: Samples) -> np.ndarray | None:
    """The demonstrator of every sample as a string array, or ``None`` if the data set does
    not come from a demonstration."""
    entry = samples.provenance.get("demonstrator")
    if not entry:
        return None
    out = np.empty(len(samples), dtype=object)
    at = 0
    for _, first, last, who in entry["segments"]:
        m = last - first + 1
        out[at:at + m] = who
        at += m
    if at != len(samples):
        raise DatasetError(f"the data set's demonstrator segments cover {at} samples, it has "
                           f"{len(samples)}")
    return out.astype(str)


def select_demonstrator(samples: Samples, who: Sequence[str]) -> Samples:
    """Only the samples decided by one of ``who`` (e.g. ``["human"]``)."""
    per = demonstrator_per_sample(samples)
    if per is None:
        raise DatasetError("the data set does not come from a demonstration (no "
                           "/uav/decision in its bags); it has no demonstrator to select by")
    bad = sorted(set(who) - set(DEMONSTRATORS))
    if bad:
        raise DatasetError(f"demonstrator {bad[0]!r}; choose from {', '.join(DEMONSTRATORS)}")
    keep = np.isin(per, list(who))
    picked = samples.select(np.flatnonzero(keep))
    prov = dict(picked.provenance)
    prov["demonstrator"] = demonstrator_provenance(
        np.array([DEMONSTRATORS.index(w) for w in per[keep]], np.int8), picked.run,
        picked.event)
    prov["demonstrator"]["selected"] = list(who)
    return Samples(**{name: getattr(picked, name) for name in ARRAY_FIELDS},
                   queue_limit=picked.queue_limit, sector_count=picked.sector_count,
                   provenance=prov)


#: The states of the expert's rules, in the order ``state_regions`` tests them.
REGIONS = ("first event", "a queue near full", "every queue below the threshold",
           "served UE below the threshold", "served UE at the threshold or above")


def state_regions(queue_lengths: np.ndarray, active_ue: np.ndarray, *, queue_limit: int,
                  overflow_margin: int, service_threshold: int) -> np.ndarray:
    """Which of ``REGIONS`` (index) each state is in, as the expert's rules see it: a run's
    first event; some queue within ``overflow_margin`` of full (rule 1: serve the longest);
    every queue below ``service_threshold`` (rule 3: stay); the UE served last below it (rule
    2: switch to the longest); else at or above it (stay)."""
    q = np.asarray(queue_lengths, dtype=np.int64)
    p = np.asarray(active_ue, dtype=np.int64)
    rows = np.arange(len(q))
    top = q.max(axis=1) if len(q) else np.zeros(0, np.int64)
    served = q[rows, np.clip(p, 0, None)] if len(q) else np.zeros(0, np.int64)
    region = np.full(len(q), 4, np.int8)
    region[served < service_threshold] = 3
    region[top < service_threshold] = 2
    region[queue_limit - top < overflow_margin] = 1
    region[p < 0] = 0
    return region


def compare_with_expert(samples: Samples, expert: np.ndarray, *, queue_limit: int,
                        overflow_margin: int, service_threshold: int,
                        queue_bin: int = 25) -> dict[str, Any]:
    """Where the recorded choices (``samples.ue``: the person's) and ``expert`` (the expert's
    choice on the same states) disagree: the confusion matrix (rows: the person's UE,
    columns: the expert's), agreement overall, per demonstrator, per region of the expert's
    rules (``REGIONS``) and per bin of the longest queue (``queue_bin`` packets)."""
    ue = samples.ue.astype(np.int64)
    ex = np.asarray(expert, dtype=np.int64)
    n = samples.ue_count
    confusion = np.zeros((n, n), np.int64)
    np.add.at(confusion, (ue, ex), 1)
    same = ue == ex

    def rate(mask: np.ndarray) -> dict[str, Any]:
        m = int(mask.sum())
        return {"events": m, "agreement": float(same[mask].mean()) if m else None}

    out: dict[str, Any] = {"events": len(ue), "agreement": rate(np.ones(len(ue), bool)),
                           "confusion": confusion.tolist(),
                           "confusion_axes": "rows: the recorded (person's) UE, columns: the "
                                             "expert's UE on the same state"}
    who = demonstrator_per_sample(samples)
    if who is not None:
        out["by_demonstrator"] = {w: rate(who == w) for w in DEMONSTRATORS
                                  if np.any(who == w)}
    region = state_regions(samples.queue_lengths, samples.active_ue, queue_limit=queue_limit,
                           overflow_margin=overflow_margin,
                           service_threshold=service_threshold)
    out["by_region"] = {name: rate(region == i) for i, name in enumerate(REGIONS)
                        if np.any(region == i)}
    top = samples.queue_lengths.max(axis=1) if len(ue) else np.zeros(0)
    bins = {}
    for lo in range(0, queue_limit + 1, queue_bin):
        mask = (top >= lo) & (top < lo + queue_bin)
        if mask.any():
            hi = min(lo + queue_bin - 1, queue_limit)
            bins[f"{lo}-{hi}" if hi > lo else f"{lo}"] = rate(mask)
    out["by_longest_queue"] = bins
    out["thresholds"] = {"queue_limit": queue_limit, "overflow_margin": overflow_margin,
                         "service_threshold": service_threshold}
    return out
