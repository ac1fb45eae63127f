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
    SCENARIO_KEY,
    VERSION_KEY,
    bag_custom_data_of,
    bag_files,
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


def _open_bag(bag: str | Path, scenario: ScenarioConfig | None) -> _Bag:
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
            found = ", ".join(sorted(counts)) or "none"
            raise BagContentError(
                f"bag {p} has no {t} messages, which a data set needs (it has: {found}); "
                "record the graph's topics (unvail emulate --bag, or the recorder node)")
        if types.get(t) != topics.FLOAT64_MULTI_ARRAY:
            raise BagContentError(f"bag {p}: topic {t} has type {types.get(t)!r}, expected "
                                  f"{topics.FLOAT64_MULTI_ARRAY}")
    return _Bag(p, files, summaries, s, custom, counts[topics.X2], counts[topics.RELAY])


class _Columns:
    """Typed columns of one record topic, filled chunk by chunk (preallocated to the count
    the summary gives): ``key`` = run * 2**32 + event, then the fields a sample uses.

    Each column is named by its field in the record definition (``topics.Record``), never by
    a position: ``spec`` maps a column to ``(dtype, field)`` or, for a per-UE column,
    ``(dtype, "<prefix>_*")``: the fields ``<prefix>_0 .. <prefix>_<N-1>``
    (``topics.Record.span``)."""

    def __init__(self, count: int, record: topics.Record, ue_count: int,
                 spec: dict[str, tuple[Any, str]]) -> None:
        self.size = 0
        self._run, self._event = record.index("run"), record.index("event")
        self._at: dict[str, tuple[int, int]] = {}   # column -> (first value, width; 0 = 1-D)
        for name, (_, fld) in spec.items():
            if fld.endswith("_*"):
                span = record.span(fld[:-2], ue_count)
                self._at[name] = (span.start, ue_count)
            else:
                self._at[name] = (record.index(fld), 0)
        #: values per message the columns need (a prefix of the record's fields)
        self.columns = 1 + max(self._run, self._event,
                               *(at + max(w, 1) - 1 for at, w in self._at.values()))
        self.key = np.empty(count, np.int64)
        self.cols = {name: np.empty((count, self._at[name][1]) if self._at[name][1] else count,
                                    dtype) for name, (dtype, _) in spec.items()}

    def add(self, values: np.ndarray, where: str, topic: str) -> None:
        i, m = self.size, len(values)
        if i + m > len(self.key):
            raise BagReadError(f"{where} is corrupt: it holds more {topic} messages than its "
                               "summary counts")
        self.key[i:i + m] = ((values[:, self._run].astype(np.int64) << 32)
                             + values[:, self._event].astype(np.int64))
        for name, (at, w) in self._at.items():
            self.cols[name][i:i + m] = values[:, at:at + w] if w else values[:, at]
        self.size = i + m

    def keep_last_attempts(self) -> list[int]:
        """Keep only each run's last attempt; returns the runs that had earlier ones.

        The BS re-runs a run from its first event when a lost node came back (docs/faults.md),
        so a bag recorded meanwhile holds the aborted attempt too. Records are in the order
        the recorder got them (one writer per topic: DDS keeps its order), and every attempt
        starts with the run's event 0: a run's records before its last event 0 are dropped.
        """
        run, event = self.key >> 32, self.key & 0xFFFFFFFF
        starts = np.flatnonzero(event == 0)
        if len(starts) == len(np.unique(run[starts])):
            return []
        last: dict[int, int] = {}
        for i in starts.tolist():
            last[int(run[i])] = i
        keep = np.ones(len(self.key), bool)
        position = np.arange(len(self.key))
        runs = []
        for r, i in last.items():
            earlier = (run == r) & (position < i)
            if earlier.any():
                keep[earlier] = False
                runs.append(r)
        self.key = self.key[keep]
        self.cols = {name: v[keep] for name, v in self.cols.items()}
        self.size = len(self.key)
        return sorted(runs)


def _stream_bag(bag: _Bag, on_chunk: Callable[[int], None]) -> dict[str, np.ndarray]:
    """One bag's joined columns (arrays of its sample count)."""
    n = bag.scenario.ue_count
    x2_record = topics.Record(topics.X2, topics.x2_fields(n))
    relay_record = topics.Record(topics.RELAY, topics.RELAY_FIELDS)
    xc = _Columns(bag.x2_count, x2_record, n, {
        "run": (np.int32, "run"), "frame": (np.int32, "frame"), "event": (np.int32, "event"),
        "ue_count": (np.int16, "ue_count"), "queue_lengths": (np.int16, "queue_length_*"),
        "ue_sectors": (np.int8, "sector_*")})
    rc = _Columns(bag.relay_count, relay_record, n, {
        "frame": (np.int32, "frame"), "ue": (np.int8, "ue"), "move": (np.int8, "move"),
        "active_ue": (np.int8, "active_ue"), "uav_sector_before": (np.int8, "uav_sector_before")})
    x2 = _Layout(x2_record, xc.columns)
    relay = _Layout(relay_record, rc.columns)
    for path, summary in zip(bag.files, bag.summaries, strict=True):
        where = f"MCAP file {path}"
        wanted = [(cid, x2, xc) for cid in summary.channel_ids(topics.X2)]
        wanted += [(cid, relay, rc) for cid in summary.channel_ids(topics.RELAY)]
        ids = tuple(cid for cid, _, _ in wanted)
        try:
            with open(path, "rb") as f:
                for chunk in summary.chunks:
                    buf, offs, total = chunk_messages(f, chunk, ids, where)
                    for cid, layout, cols in wanted:
                        o = offs.get(cid)
                        if o is not None and o.size:
                            cols.add(layout.values(buf, o, where), where, layout.topic)
                    on_chunk(total)
        except OSError as err:
            raise BagReadError(f"cannot read {where}: {err.strerror}") from err
    if xc.size != len(xc.key) or rc.size != len(rc.key):
        raise BagReadError(f"bag {bag.path} is corrupt: its summary counts {len(xc.key)} "
                           f"{topics.X2} and {len(rc.key)} {topics.RELAY} messages, its chunks "
                           f"hold {xc.size} and {rc.size}")
    x_size, r_size = xc.size, rc.size
    x_runs, r_runs = xc.keep_last_attempts(), rc.keep_last_attempts()
    out = _join(bag, xc, rc)
    out["_aborted"] = np.array([x_size - xc.size, r_size - rc.size])
    out["_aborted_runs"] = np.array(sorted(set(x_runs) | set(r_runs)), np.int64)
    return out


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
    opened = [_open_bag(b, scenario) for b in bags]
    first = opened[0]
    for b in opened[1:]:
        for what in ("ue_count", "queue_limit", "sector_count"):
            if getattr(b.scenario, what) != getattr(first.scenario, what):
                raise BagContentError(
                    f"bags of different scenarios cannot make one data set: {first.path} has "
                    f"{what} = {getattr(first.scenario, what)}, {b.path} has "
                    f"{getattr(b.scenario, what)}; convert them separately")
    n = first.scenario.ue_count
    total = sum(min(b.x2_count, b.relay_count) for b in opened)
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
        for b in opened:
            cols = _stream_bag(b, bar.update)
            unmatched = cols.pop("_unmatched")
            aborted, aborted_runs = cols.pop("_aborted"), cols.pop("_aborted_runs")
            m = len(cols["run"])
            for name, arr in cols.items():
                out[name][at:at + m] = arr
            at += m
            demonstrated.append((m, bag_demonstrator_codes(b.files, b.summaries, cols["run"],
                                                            cols["event"])))
            src = b.provenance()
            src.update(samples=m, runs=sorted(int(r) for r in np.unique(cols["run"])),
                       x2_without_relay=int(unmatched[0]), relay_without_x2=int(unmatched[1]))
            if len(aborted_runs):  # a lost node made the BS re-run these runs
                src["aborted_attempts"] = {
                    "runs": [int(r) for r in aborted_runs], "x2_dropped": int(aborted[0]),
                    "relay_dropped": int(aborted[1]),
                    "kept": "the last attempt of each run (from its last event 0 on)"}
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
