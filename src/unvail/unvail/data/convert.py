"""Bags -> behavioural-cloning data sets: one sample per event, streamed, decoded with numpy.

A sample joins, by ``(run, frame, event)``, two protocol records of the event:

- ``/x2/scheduling`` (step 2, the observation): every UE's queue length and sector;
- ``/uav/relay`` (steps 3-6, the decision): the chosen UE, the move, the active UE and the UAV's
  sector before the move.

Reading goes through the fast MCAP index reader (``unvail.bags.mcap``): only those two channels'
message offsets are looked at; their values sit at a fixed byte offset of each record
(``RecordCodec.data_offset``), at the positions the record definitions give
(``unvail_ros.topics.Record.index``), and are gathered for a whole chunk at once with numpy.
Memory holds one chunk and one bag's columns, never a list of messages; the output arrays are
preallocated from the summary's message counts.

With ``label="expert"`` the action is not the recorded one but the expert's decision on the
recorded state (``unvail.data.labels``). The scenario (UE count, queue limit, sectors, seed)
comes from the bag's ``custom_data`` (``unvail.bags.files``), or from ``scenario=`` for a bag
recorded by other tools.
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from unvail_model import __version__
from unvail_model.config import ScenarioConfig
from unvail_model.samples import FORMAT_VERSION, DatasetError, Samples, save_samples
from unvail_ros import topics
from unvail_ros.codec import RecordCodec

from ..bags.errors import BagContentError, BagReadError
from ..bags.files import (
    ENGINE_KEY,
    RECORDING_KEY,
    SCENARIO_KEY,
    VERSION_KEY,
    bag_custom_data_of,
    bag_files,
    recording_groups,
    scenario_from_custom_data,
)
from ..bags.mcap import (
    MESSAGE_HEADER_SIZE,
    OP_MESSAGE,
    McapSummary,
    chunk_messages,
    read_mcap_summary,
)
from .demonstrators import bag_demonstrator_codes, demonstrator_entry
from .labels import check_label, label_samples

__all__ = ["OutputExistsError", "FEATURE_LAYOUT", "samples_from_bags", "convert_bags"]


#: Where each array of a converted data set comes from (stored in its provenance).
FEATURE_LAYOUT: dict[str, str] = {
    "queue_lengths": "int16[n, N]: /x2/scheduling queue_length_<i>, every UE's queue after "
                     "the event's arrivals (step 2 observation)",
    "ue_sectors": "int8[n, N]: /x2/scheduling sector_<i>",
    "active_ue": "int8[n]: /uav/relay active_ue, the UE served at the previous event, -1 at a "
                 "run's first event",
    "uav_sector_before": "int8[n]: /uav/relay uav_sector_before, the UAV's sector before the "
                         "move",
    "ue": "int8[n]: /uav/relay ue, the chosen UE (the label)",
    "move": "int8[n]: /uav/relay move (0 ccw, 1 cw, 2 hover)",
    "run": "int32[n]", "frame": "int32[n]", "event": "int32[n]: event index within the run",
    "join": "/x2/scheduling and /uav/relay records joined on (run, frame, event)",
}


class OutputExistsError(DatasetError, FileExistsError):
    """The output data set exists and ``force`` was not given."""



class _Layout:
    """Where a record topic's values sit, and a check that messages have its layout."""

    def __init__(self, record: topics.Record, columns: int) -> None:
        codec = RecordCodec(record)
        self.topic = record.topic
        # the MCAP record's length field
        self.record_length = MESSAGE_HEADER_SIZE - 9 + codec.size
        self.data_at = MESSAGE_HEADER_SIZE + codec.data_offset
        self.prefix = np.frombuffer(codec.encode([0.0] * codec.n)[:codec.data_offset],
                                    dtype=np.uint8)
        self.columns = columns
        self._cols = np.arange(8 * columns)
        self._prefix_cols = np.arange(len(self.prefix))

    def matches(self, buf: np.ndarray, offsets: np.ndarray) -> bool:
        """Whether the first message at ``offsets`` has this layout (length and label)."""
        o = int(offsets[0])
        if o < 0 or o + 9 > buf.size:
            return False
        length = int(buf[o + 1:o + 9].view("<u8")[0])
        if not 0 <= length - self.record_length <= 3:
            return False
        head = buf[o + MESSAGE_HEADER_SIZE:o + MESSAGE_HEADER_SIZE + len(self.prefix)]
        return bool(head.size == self.prefix.size and np.array_equal(head, self.prefix))

    def values(self, buf: np.ndarray, offsets: np.ndarray, where: str) -> np.ndarray:
        """``(m, columns)`` float64: the first ``columns`` values of every message."""
        if int(offsets.min()) < 0 or int(offsets.max()) + 9 > buf.size:
            raise BagReadError(f"{where} is corrupt: a {self.topic} message index points "
                               "outside its chunk")
        ops = buf[offsets]
        lengths = buf[offsets[:, None] + np.arange(1, 9)].view("<u8")[:, 0].astype(np.int64)
        # A payload that crossed DDS between processes may carry up to 3 padding bytes.
        extra = lengths - self.record_length
        bad = (ops != OP_MESSAGE) | (extra < 0) | (extra > 3)
        if bad.any():
            i = int(np.argmax(bad))
            if ops[i] != OP_MESSAGE:
                raise BagReadError(f"{where} is corrupt: a {self.topic} message index does "
                                   "not point at a message record")
            raise BagContentError(
                f"{where}: a {self.topic} message ({int(lengths[i]) - 22} bytes) does not "
                f"have the layout of this scenario's {self.topic} records "
                f"({self.record_length - 22} bytes): a different UE count, or not a record "
                "of this project")
        if int((offsets + lengths).max()) + 9 > buf.size:
            raise BagReadError(f"{where} is corrupt: a {self.topic} message runs past its "
                               "chunk")
        ends = offsets[[0, -1]]
        head = buf[ends[:, None] + (MESSAGE_HEADER_SIZE + self._prefix_cols)]
        if not np.array_equal(head, np.broadcast_to(self.prefix, head.shape)):
            raise BagContentError(f"{where}: {self.topic} messages do not have the field "
                                  f"layout {self.topic} records have here (their label or "
                                  "dimensions differ)")
        raw = buf[offsets[:, None] + (self.data_at + self._cols)]
        return raw.view("<f8")



@dataclass
class _Bag:
    path: Path
    files: list[Path]
    summaries: list[McapSummary]
    scenario: ScenarioConfig
    custom_data: dict[str, str]
    x2_count: int
    relay_count: int

    @property
    def message_count(self) -> int:
        return sum(s.message_count for s in self.summaries)

    def provenance(self) -> dict[str, Any]:
        counts: dict[str, int] = {}
        for s in self.summaries:
            for t, n in s.topic_counts().items():
                counts[t] = counts.get(t, 0) + n
        meta = self.path / "metadata.yaml"
        return {
            "path": str(self.path.resolve()),
            "files": [{"name": f.name, "bytes": s.size}
                      for f, s in zip(self.files, self.summaries, strict=True)],
            "metadata_sha256": (hashlib.sha256(meta.read_bytes()).hexdigest()
                                if self.path.is_dir() and meta.is_file() else None),
            "message_count": self.message_count,
            "topic_message_counts": dict(sorted(counts.items())),
            "engine": self.custom_data.get(ENGINE_KEY),
            "recorded_by_version": self.custom_data.get(VERSION_KEY),
            "scenario_from": "bag" if SCENARIO_KEY in self.custom_data else "argument",
            "scenario": self.scenario.to_parameters(),
            "seed": self.scenario.seed,
        }


def _open_bag(bag: str | Path, scenario: ScenarioConfig | None, *,
              may_be_empty: bool = False) -> _Bag:
    p = Path(bag)
    files = bag_files(p)
    summaries = [read_mcap_summary(f) for f in files]
    custom = bag_custom_data_of(p, summaries)
    recorded = scenario_from_custom_data(custom, f"bag {p}")
    if recorded is None and scenario is None:
        raise BagContentError(f"bag {p} does not say which scenario it recorded (no "
                              f"custom_data '{SCENARIO_KEY}'); pass its parameter file "
                              "(unvail dataset --config FILE)")
    s = recorded if recorded is not None else scenario
    assert s is not None
    counts: dict[str, int] = {}
    types: dict[str, str] = {}
    for summary in summaries:
        for t, n in summary.topic_counts().items():
            counts[t] = counts.get(t, 0) + n
        for ch in summary.channels.values():
            types[ch.topic] = ch.schema
    for t in (topics.X2, topics.RELAY):
        if counts.get(t, 0) == 0:
            if may_be_empty:   # one bag of a recording: the recording must have it
                continue
            found = ", ".join(sorted(counts)) or "none"
            raise BagContentError(
                f"bag {p} has no {t} messages, which a data set needs (it has: {found}); "
                "record the graph's topics (unvail emulate --bag, or the recorder node)")
        if types.get(t) != topics.FLOAT64_MULTI_ARRAY:
            raise BagContentError(f"bag {p}: topic {t} has type {types.get(t)!r}, expected "
                                  f"{topics.FLOAT64_MULTI_ARRAY}")
    return _Bag(p, files, summaries, s, custom, counts.get(topics.X2, 0),
                counts.get(topics.RELAY, 0))


class _Columns:
    """Typed columns of one record topic, filled chunk by chunk (preallocated to the count
    the summary gives): ``key`` = run * 2**32 + event, ``attempt``, then the fields a sample
    uses.

    Each column is named by its field in the record definition (``topics.Record``), never by
    a position: ``spec`` maps a column to ``(dtype, field)`` or, for a per-UE column,
    ``(dtype, "<prefix>_*")``: the fields ``<prefix>_0 .. <prefix>_<N-1>``
    (``topics.Record.span``). A record without an ``attempt`` field (a bag recorded before
    it existed) counts as attempt 0."""

    def __init__(self, count: int, record: topics.Record, ue_count: int,
                 spec: dict[str, tuple[Any, str]]) -> None:
        self.size = 0
        self.read = 0            # records read (before any was dropped)
        self.restarted: set[int] = set()   # runs with an attempt begun twice (one bag)
        self._run, self._event = record.index("run"), record.index("event")
        self._attempt = record.index("attempt") if "attempt" in record.fields else None
        self._at: dict[str, tuple[int, int]] = {}   # column -> (first value, width; 0 = 1-D)
        for name, (_, fld) in spec.items():
            if fld.endswith("_*"):
                span = record.span(fld[:-2], ue_count)
                self._at[name] = (span.start, ue_count)
            else:
                self._at[name] = (record.index(fld), 0)
        #: values per message the columns need (a prefix of the record's fields)
        self.columns = 1 + max(self._run, self._event, self._attempt or 0,
                               *(at + max(w, 1) - 1 for at, w in self._at.values()))
        self.key = np.empty(count, np.int64)
        self.attempt = np.zeros(count, np.int32)
        self.cols = {name: np.empty((count, self._at[name][1]) if self._at[name][1] else count,
                                    dtype) for name, (dtype, _) in spec.items()}

    def add(self, values: np.ndarray, where: str, topic: str) -> None:
        i, m = self.size, len(values)
        if i + m > len(self.key):
            raise BagReadError(f"{where} is corrupt: it holds more {topic} messages than its "
                               "summary counts")
        self.key[i:i + m] = ((values[:, self._run].astype(np.int64) << 32)
                             + values[:, self._event].astype(np.int64))
        if self._attempt is not None:
            self.attempt[i:i + m] = values[:, self._attempt]
        for name, (at, w) in self._at.items():
            self.cols[name][i:i + m] = values[:, at:at + w] if w else values[:, at]
        self.size = i + m
        self.read = self.size

    def _keep(self, keep: np.ndarray) -> None:
        self.key, self.attempt = self.key[keep], self.attempt[keep]
        self.cols = {name: v[keep] for name, v in self.cols.items()}
        self.size = len(self.key)

    def drop_repeated_starts(self) -> None:
        """One bag: an attempt whose first event (event 0) was recorded more than once (a BS
        started anew on the same graph, or a bag from before the attempt field, where every
        re-run shows only as a new event 0) keeps its records from its last event 0 on.
        Records are in the order the recorder got them (one writer per topic: DDS keeps
        its order)."""
        run, event = self.key >> 32, self.key & 0xFFFFFFFF
        starts = np.flatnonzero(event == 0)
        ra = (run << 20) + self.attempt
        if len(starts) == len(np.unique(ra[starts])):
            return
        last: dict[int, int] = {}
        for i in starts.tolist():
            last[int(ra[i])] = i
        keep = np.ones(len(self.key), bool)
        position = np.arange(len(self.key))
        for r, i in last.items():
            earlier = (ra == r) & (position < i)
            if earlier.any():
                keep[earlier] = False
                self.restarted.add(r >> 20)
        self._keep(keep)

    @staticmethod
    def merged(parts: list[_Columns]) -> _Columns:
        """The columns of the bags of one recording, in bag order."""
        if len(parts) == 1:
            return parts[0]
        out = parts[0]
        out.read = sum(p.read for p in parts)
        out.restarted = set().union(*(p.restarted for p in parts))
        out.key = np.concatenate([p.key for p in parts])
        out.attempt = np.concatenate([p.attempt for p in parts])
        out.cols = {name: np.concatenate([p.cols[name] for p in parts]) for name in out.cols}
        out.size = len(out.key)
        return out

    def keep_last_attempts(self, merged: bool = False) -> list[int]:
        """Keep only each run's last attempt (by its attempt number), each record once;
        returns the runs that had earlier attempts.

        The BS re-runs a run from its first event when a lost node came back, as the run's
        next attempt (docs/faults.md), so a bag recorded meanwhile holds the aborted attempt
        too; a restarted recorder's next bag may hold again records the bag before it has
        (transient-local history)."""
        run = self.key >> 32
        runs, inverse = np.unique(run, return_inverse=True)
        newest = np.full(len(runs), -1, np.int32)
        np.maximum.at(newest, inverse, self.attempt)
        keep = self.attempt == newest[inverse]
        aborted = [int(r) for r in np.unique(run[~keep])]
        if not keep.all():
            self._keep(keep)
        if merged:   # one recording in several bags: a record may be in two of them
            _, first = np.unique(self.key, return_index=True)
            if len(first) < len(self.key):
                self._keep(np.sort(first))
        return aborted

    def check_complete(self, where: str, topic: str) -> None:
        """Every kept run must hold its events from 0 on, with no gap (a recorder that fell
        behind or was stopped and lost records would otherwise give another data set)."""
        if not self.size:
            return
        run, event = self.key >> 32, self.key & 0xFFFFFFFF
        order = np.lexsort((event, run))
        r, e = run[order], event[order]
        first = np.r_[True, r[1:] != r[:-1]]
        step = np.r_[0, np.diff(e)]
        bad = (first & (e != 0)) | (~first & (step != 1))
        if bad.any():
            i = int(np.argmax(bad))
            before = -1 if first[i] else int(e[i - 1])
            a = int(self.attempt[order][i])
            raise BagContentError(
                f"{where}: run {int(r[i])} (attempt {a}) misses its {topic} records of events "
                f"{before + 1}..{int(e[i]) - 1}: the recorder lost them (it fell behind or "
                "was stopped); record the run again, or convert bags without it")


def _stream_bag(bag: _Bag, on_chunk: Callable[[int], None]) -> tuple[_Columns, _Columns]:
    """One bag's X2 and relay columns (its repeated attempt starts dropped)."""
    n = bag.scenario.ue_count
    x2_record, relay_record = (topics.Record(topics.X2, topics.x2_fields(n)),
                               topics.Record(topics.RELAY, topics.RELAY_FIELDS))
    x2_spec = {"run": (np.int32, "run"), "frame": (np.int32, "frame"),
               "event": (np.int32, "event"), "ue_count": (np.int16, "ue_count"),
               "queue_lengths": (np.int16, "queue_length_*"),
               "ue_sectors": (np.int8, "sector_*")}
    relay_spec = {"frame": (np.int32, "frame"), "ue": (np.int8, "ue"),
                  "move": (np.int8, "move"), "active_ue": (np.int8, "active_ue"),
                  "uav_sector_before": (np.int8, "uav_sector_before")}
    # the layouts of this bag's records: today's, or an older bag's: X2 without the head
    # demands and poll counts (before the lookahead), and without the attempt (before that)
    before = topics.Record(topics.X2, topics.x2_fields_before_lookahead(n))
    choices = {topics.X2: (bag.x2_count, x2_spec, (x2_record, before, _legacy(before))),
               topics.RELAY: (bag.relay_count, relay_spec,
                              (relay_record, _legacy(relay_record)))}
    chosen: dict[str, tuple[_Layout, _Columns]] = {}
    for path, summary in zip(bag.files, bag.summaries, strict=True):
        where = f"MCAP file {path}"
        wanted = [(cid, t) for t in (topics.X2, topics.RELAY) for cid in summary.channel_ids(t)]
        ids = tuple(cid for cid, _ in wanted)
        try:
            with open(path, "rb") as f:
                for chunk in summary.chunks:
                    buf, offs, total = chunk_messages(f, chunk, ids, where)
                    for cid, t in wanted:
                        o = offs.get(cid)
                        if o is None or not o.size:
                            continue
                        if t not in chosen:
                            count, spec, records = choices[t]
                            record = _choose_record(records, buf, o)
                            cols = _Columns(count, record, n, spec)
                            chosen[t] = _Layout(record, cols.columns), cols
                        layout, cols = chosen[t]
                        cols.add(layout.values(buf, o, where), where, layout.topic)
                    on_chunk(total)
        except OSError as err:
            raise BagReadError(f"cannot read {where}: {err.strerror}") from err
    for t, (count, spec, records) in choices.items():
        if t not in chosen:   # (the summary counts messages its chunks do not hold)
            cols = _Columns(count, records[0], n, spec)
            chosen[t] = _Layout(records[0], cols.columns), cols
    xc, rc = chosen[topics.X2][1], chosen[topics.RELAY][1]
    if xc.size != len(xc.key) or rc.size != len(rc.key):
        raise BagReadError(f"bag {bag.path} is corrupt: its summary counts {len(xc.key)} "
                           f"{topics.X2} and {len(rc.key)} {topics.RELAY} messages, its chunks "
                           f"hold {xc.size} and {rc.size}")
    xc.drop_repeated_starts()
    rc.drop_repeated_starts()
    return xc, rc


def _legacy(record: topics.Record) -> topics.Record:
    """``record`` as bags recorded before the ``attempt`` field have it."""
    return topics.Record(record.topic, tuple(f for f in record.fields if f != "attempt"),
                         record.msgtype)


def _choose_record(records: tuple[topics.Record, ...], buf: np.ndarray,
                   offsets: np.ndarray) -> topics.Record:
    """The record (today's, or older) the bag's first message of a topic has, else today's."""
    for record in records:
        if _Layout(record, 1).matches(buf, offsets):
            return record
    return records[0]


def _attempt_of_runs(cols: _Columns) -> dict[int, int]:
    """The attempt each run kept (0: a bag from before the attempt field)."""
    runs, first = np.unique(cols.key >> 32, return_index=True)
    return dict(zip(runs.tolist(), cols.attempt[first].tolist(), strict=True))


def _order(key: np.ndarray, where: str, topic: str) -> np.ndarray | None:
    """The permutation that sorts ``key`` (``None``: sorted already); duplicates are errors."""
    order = np.argsort(key, kind="stable") if np.any(key[1:] < key[:-1]) else None
    k = key if order is None else key[order]
    dup = k[1:] == k[:-1]
    if dup.any():
        i = int(np.argmax(dup))
        raise BagContentError(f"{where}: event {int(k[i] & 0xFFFFFFFF)} of run "
                              f"{int(k[i] >> 32)} has two {topic} records (one bag holds "
                              "each run once; was a run recorded twice?)")
    return order


def _join(bag: _Bag, xc: _Columns, rc: _Columns) -> dict[str, np.ndarray]:
    """X2 and relay columns joined on (run, event); the frame must agree too."""
    where = f"bag {bag.path}"
    n = bag.scenario.ue_count
    counts = xc.cols.pop("ue_count")
    if np.any(counts != n):
        bad = int(counts[np.argmax(counts != n)])
        raise BagContentError(f"{where}: /x2/scheduling says ue_count = {bad}, the bag's "
                              f"scenario has {n}")
    ox, orr = _order(xc.key, where, topics.X2), _order(rc.key, where, topics.RELAY)
    kx = xc.key if ox is None else xc.key[ox]
    kr = rc.key if orr is None else rc.key[orr]
    if len(kx) == len(kr) and np.array_equal(kx, kr):
        ix, ir = ox, orr
        matched = len(kx)
    else:  # e.g. an interrupted graph run: its last X2 may have no relay
        _, ax, ar = np.intersect1d(kx, kr, assume_unique=True, return_indices=True)
        ix = ax if ox is None else ox[ax]
        ir = ar if orr is None else orr[ar]
        matched = len(ax)
    out = {k: (v if ix is None else v[ix]) for k, v in xc.cols.items()}
    relay = {k: (v if ir is None else v[ir]) for k, v in rc.cols.items()}
    if not np.array_equal(out["frame"], relay.pop("frame")):
        raise BagContentError(f"{where}: /x2/scheduling and /uav/relay disagree on the frame "
                              "of an event")
    out.update(relay)
    out["_unmatched"] = np.array([len(kx) - matched, len(kr) - matched])
    return out


def _progress(total: int, enabled: bool) -> Any:
    from tqdm import tqdm

    return tqdm(total=total, unit="msg", unit_scale=True, desc="bags -> samples",
                dynamic_ncols=True, disable=not enabled, leave=True)


def samples_from_bags(bags: Sequence[str | Path], *, scenario: ScenarioConfig | None = None,
                      progress: bool = False, label: str = "recorded") -> Samples:
    """One data set from the events of ``bags`` (in the order given, each bag in its order).

    ``scenario`` is used for bags that do not record theirs. ``label`` (``LABELS``):
    ``recorded`` keeps the bag's decisions as the labels; ``expert`` replaces them by the
    expert's decisions on the recorded states (``unvail.data.labels``). Raises ``BagReadError``
    or ``BagContentError`` naming the bag and the problem: missing/truncated/corrupt files, bags
    without the needed topics, bags of different UE counts (or queue limits, sector counts).
    """
    check_label(label)
    if not bags:
        raise BagContentError("no bag given; give one or more bag folders or .mcap files")
    # The records a data set needs (X2 and relays) are looked for in each recording, not in
    # each of its bags: a bag of a recording may hold nothing (a recorder killed before it
    # wrote anything, its bag recovered empty), or only relays (a recorder restarted after
    # the last run: the transient-local history it was handed); it is merged with the others
    # of its recording, each record once.
    opened = [_open_bag(b, scenario, may_be_empty=True) for b in bags]
    for group in recording_groups([b.custom_data for b in opened]):
        members = [opened[i] for i in group]
        for t, count in ((topics.X2, "x2_count"), (topics.RELAY, "relay_count")):
            if not any(getattr(m, count) for m in members):
                if len(members) == 1:   # the error of one bag, naming what it has
                    _open_bag(members[0].path, scenario)
                raise BagContentError(
                    "bags " + ", ".join(str(m.path) for m in members) + f" (one recording) "
                    f"have no {t} messages, which a data set needs; record the graph's "
                    "topics (unvail emulate --bag, or the recorder node)")
    opened = [b for b in opened if b.x2_count or b.relay_count]
    first = opened[0]
    for b in opened[1:]:
        for what in ("ue_count", "queue_limit", "sector_count"):
            if getattr(b.scenario, what) != getattr(first.scenario, what):
                raise BagContentError(
                    f"bags of different scenarios cannot make one data set: {first.path} has "
                    f"{what} = {getattr(first.scenario, what)}, {b.path} has "
                    f"{getattr(b.scenario, what)}; convert them separately")
    n = first.scenario.ue_count
    total = sum(min(sum(opened[i].x2_count for i in group),
                    sum(opened[i].relay_count for i in group))
                for group in recording_groups([b.custom_data for b in opened]))
    out: dict[str, np.ndarray] = {"queue_lengths": np.empty((total, n), np.int16),
                                  "ue_sectors": np.empty((total, n), np.int8)}
    for name in ("active_ue", "uav_sector_before", "ue", "move"):
        out[name] = np.empty(total, np.int8)
    for name in ("run", "frame", "event"):
        out[name] = np.empty(total, np.int32)
    sources = []
    demonstrated: list[tuple[int, np.ndarray | None]] = []  # who decided (issue 10)
    at = 0
    bar = _progress(sum(b.message_count for b in opened), progress)
    try:
        for group in recording_groups([b.custom_data for b in opened]):
            members = [opened[i] for i in group]
            streamed = [_stream_bag(b, bar.update) for b in members]
            xc = _Columns.merged([x for x, _ in streamed])
            rc = _Columns.merged([r for _, r in streamed])
            merged = len(members) > 1
            aborted_runs = sorted(set(xc.keep_last_attempts(merged)) |
                                  set(rc.keep_last_attempts(merged)) | xc.restarted |
                                  rc.restarted)
            where = (f"bag {members[0].path}" if len(members) == 1 else
                     "bags " + ", ".join(str(b.path) for b in members) + " (one recording)")
            xc.check_complete(where, topics.X2)
            attempts = _attempt_of_runs(xc)
            cols = _join(members[0], xc, rc)
            unmatched = cols.pop("_unmatched")
            m = len(cols["run"])
            for name, arr in cols.items():
                out[name][at:at + m] = arr
            at += m
            demonstrated.append((m, bag_demonstrator_codes(
                [f for b in members for f in b.files],
                [x for b in members for x in b.summaries], cols["run"], cols["event"])))
            src = members[0].provenance()
            if len(members) > 1:
                src["recording"] = members[0].custom_data.get(RECORDING_KEY)
                src["bags"] = [b.provenance() for b in members]
            src.update(samples=m, runs=sorted(int(r) for r in np.unique(cols["run"])),
                       x2_without_relay=int(unmatched[0]), relay_without_x2=int(unmatched[1]))
            if aborted_runs:  # faults made the BS re-run these runs (or a recorder repeat)
                src["aborted_attempts"] = {
                    "runs": aborted_runs, "x2_dropped": int(xc.read - xc.size),
                    "relay_dropped": int(rc.read - rc.size),
                    "attempts": {str(r): attempts.get(r, 0) for r in aborted_runs},
                    "kept": "the last attempt of each run (by its attempt number), each "
                            "record once"}
            sources.append(src)
    finally:
        bar.close()
    # The scenario common to every bag; `runs` is per recording (the runs are listed below).
    scenarios = [{k: v for k, v in s["scenario"].items() if k != "runs"} for s in sources]
    provenance = {
        "source": "bags",
        "created_by": f"unvail {__version__} (unvail.data.convert.samples_from_bags)",
        "format_version": FORMAT_VERSION,
        "sources": sources,
        "scenario": scenarios[0] if all(s == scenarios[0] for s in scenarios) else None,
        "seeds": sorted({int(s["seed"]) for s in sources}),
        "runs": [r for s in sources for r in s["runs"]],
        "layout": FEATURE_LAYOUT,
    }
    demonstrator = demonstrator_entry(demonstrated, out["run"][:at], out["event"][:at])
    if demonstrator is not None:
        provenance["demonstrator"] = demonstrator
    samples = Samples(**{k: v[:at] for k, v in out.items()},
                      queue_limit=first.scenario.queue_limit,
                      sector_count=first.scenario.sector_count, provenance=provenance)
    return label_samples(samples, label, first.scenario)


def convert_bags(bags: Sequence[str | Path], out: str | Path, *, force: bool = False,
                 scenario: ScenarioConfig | None = None, progress: bool = False,
                 label: str = "recorded") -> Samples:
    """``samples_from_bags`` written to ``out`` (atomically: never a partial file there).

    Refuses an existing ``out`` unless ``force`` (checked before any bag is read).
    """
    target = Path(out)
    if target.exists() and not force:
        raise OutputExistsError(f"output {target} exists; pass --force to overwrite it, or "
                                "choose another --out")
    if target.is_dir():
        raise OutputExistsError(f"output {target} is a folder; give a file name such as "
                                f"{target / 'train.npz'}")
    samples = samples_from_bags(bags, scenario=scenario, progress=progress, label=label)
    save_samples(target, samples)
    return samples
