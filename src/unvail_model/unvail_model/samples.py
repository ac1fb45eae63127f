"""Behavioural-cloning data sets: one sample ``(state, action)`` per event, stored as ``.npz``.

A sample is what step 2 of an event observed (queue lengths, the active UE, the UAV's sector
before the move, the UE sectors) and what the expert did (the chosen UE, the label, and the
move), plus where it came from (run, frame, event). The bag converter and the direct engine
both produce ``Samples``; training reads them.

File format: one uncompressed ``.npz`` (a zip of ``.npy`` arrays) holding the nine arrays under
their field names and a ``metadata`` array with UTF-8 JSON (``format``, ``format_version``,
``queue_limit``, ``sector_count``, ``provenance``). Why npz: it needs numpy only (no new
dependency), keeps exact dtypes, loads without pickle (``allow_pickle=False``), carries arrays and
JSON metadata in one file, and stores members uncompressed and contiguous so they could be
memory-mapped by offset. ``np.load`` itself reads npz members into memory, which is fine at this
scale (31 bytes per sample: the paper's 500 000 samples are 15 MB). Writes are atomic: a temp
file in the target's directory, fsync, then ``os.replace``, so a crash never leaves a partial
data set under the target name.
"""

from __future__ import annotations

import json
import os
import tempfile
import zipfile
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .config import ScenarioConfig
from .errors import UnvailError
from .metrics import EventRecord

__all__ = [
    "FORMAT",
    "FORMAT_VERSION",
    "ARRAY_FIELDS",
    "DatasetError",
    "Samples",
    "SampleRecorder",
    "samples_from_records",
    "expert_samples",
    "save_samples",
    "load_samples",
    "concat_samples",
    "split_by_run",
]

FORMAT = "unvail-samples"
#: 2: ``uav_sector`` renamed ``uav_sector_before`` (as in ``EventRecord`` and ``/uav/relay``,
#: where ``uav_sector`` is the sector after the move); version 1 files still load.
FORMAT_VERSION = 2
#: Array names of older format versions -> today's.
_RENAMED = {"uav_sector": "uav_sector_before"}

#: Array fields, their dtypes and whether they are per-UE (shape ``(n, N)``) or per-sample.
ARRAY_FIELDS: dict[str, tuple[np.dtype[Any], bool]] = {
    "queue_lengths": (np.dtype(np.int16), True),
    "active_ue": (np.dtype(np.int8), False),
    "uav_sector_before": (np.dtype(np.int8), False),
    "ue_sectors": (np.dtype(np.int8), True),
    "ue": (np.dtype(np.int8), False),
    "move": (np.dtype(np.int8), False),
    "run": (np.dtype(np.int32), False),
    "frame": (np.dtype(np.int32), False),
    "event": (np.dtype(np.int32), False),
}


class DatasetError(UnvailError, ValueError):
    """A data set is missing, corrupt, or inconsistent; the message names the file or field."""


def _as_field(name: str, value: Any, n: int | None, ue_count: int | None) -> np.ndarray:
    dtype, per_ue = ARRAY_FIELDS[name]
    arr = np.asarray(value)
    if arr.dtype != dtype:
        if arr.size and arr.dtype.kind not in "iub":
            raise DatasetError(f"Samples.{name} has dtype {arr.dtype}; expected integers "
                               f"({dtype})")
        info = np.iinfo(dtype)
        if arr.size and (arr.min() < info.min or arr.max() > info.max):
            raise DatasetError(f"Samples.{name} has values outside {dtype} "
                               f"[{info.min}, {info.max}]")
        arr = arr.astype(dtype)
    want_ndim = 2 if per_ue else 1
    if arr.ndim != want_ndim:
        raise DatasetError(f"Samples.{name} has shape {arr.shape}; expected "
                           f"{'(n, ue_count)' if per_ue else '(n,)'}")
    if n is not None and arr.shape[0] != n:
        raise DatasetError(f"Samples.{name} has {arr.shape[0]} rows; the other fields have {n}")
    if per_ue and ue_count is not None and arr.shape[1] != ue_count:
        raise DatasetError(f"Samples.{name} has {arr.shape[1]} columns; queue_lengths has "
                           f"{ue_count} (one per UE)")
    return arr


def _check_range(name: str, arr: np.ndarray, low: int, high: int) -> None:
    if arr.size and (int(arr.min()) < low or int(arr.max()) > high):
        bad = arr[(arr < low) | (arr > high)].ravel()[0]
        raise DatasetError(f"Samples.{name} has value {int(bad)}; allowed {low} to {high}")


@dataclass(frozen=True, eq=False)
class Samples:
    """``n`` behavioural-cloning samples of a scenario with ``N`` UEs.

    Arrays are converted to their fixed dtypes (``ARRAY_FIELDS``) and checked for shape and
    range. The dataclass is frozen, the arrays are not copied: do not mutate them in place.
    ``active_ue`` is -1 at a run's first event; ``uav_sector_before`` is the UAV's sector when
    it decides, before the move (the name ``EventRecord`` and ``/uav/relay`` give it).
    """

    queue_lengths: np.ndarray
    active_ue: np.ndarray
    uav_sector_before: np.ndarray
    ue_sectors: np.ndarray
    ue: np.ndarray
    move: np.ndarray
    run: np.ndarray
    frame: np.ndarray
    event: np.ndarray
    queue_limit: int
    sector_count: int
    provenance: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        q = _as_field("queue_lengths", self.queue_lengths, None, None)
        n, ue_count = q.shape
        if ue_count < 1:
            raise DatasetError("Samples.queue_lengths has no UE column; expected (n, ue_count)")
        object.__setattr__(self, "queue_lengths", q)
        for name in ARRAY_FIELDS:
            if name != "queue_lengths":
                object.__setattr__(self, name,
                                   _as_field(name, getattr(self, name), n, ue_count))
        if not isinstance(self.queue_limit, (int, np.integer)) or self.queue_limit < 1:
            raise DatasetError(f"Samples.queue_limit = {self.queue_limit!r}; expected an "
                               "integer >= 1")
        if (not isinstance(self.sector_count, (int, np.integer)) or self.sector_count < 2
                or self.sector_count % 2):
            raise DatasetError(f"Samples.sector_count = {self.sector_count!r}; expected an "
                               "even integer >= 2")
        object.__setattr__(self, "queue_limit", int(self.queue_limit))
        object.__setattr__(self, "sector_count", int(self.sector_count))
        if not isinstance(self.provenance, dict):
            raise DatasetError("Samples.provenance must be a dict (JSON-serialisable)")
        _check_range("queue_lengths", self.queue_lengths, 0, self.queue_limit)
        _check_range("active_ue", self.active_ue, -1, ue_count - 1)
        _check_range("uav_sector_before", self.uav_sector_before, 0, self.sector_count - 1)
        _check_range("ue_sectors", self.ue_sectors, 0, self.sector_count - 1)
        _check_range("ue", self.ue, 0, ue_count - 1)
        _check_range("move", self.move, 0, 2)

    # -- sizes ------------------------------------------------------------------------------
    def __len__(self) -> int:
        return int(self.queue_lengths.shape[0])

    @property
    def ue_count(self) -> int:
        return int(self.queue_lengths.shape[1])

    @property
    def runs(self) -> tuple[int, ...]:
        """The distinct run ids, sorted."""
        return tuple(int(r) for r in np.unique(self.run))

    # -- derived ----------------------------------------------------------------------------
    def distances(self) -> np.ndarray:
        """``(n, N)`` int8: circular sector distance from ``uav_sector_before`` to each UE's
        sector.

        Same semantics as ``unvail_model.orbit.sector_distance`` (``0 <= d <= sector_count/2``),
        measured from the UAV's sector before the move.
        """
        d: np.ndarray = np.abs(self.ue_sectors.astype(np.int16)
                               - self.uav_sector_before.astype(np.int16)[:, None])
        d = np.where(d > self.sector_count // 2, self.sector_count - d, d)
        return d.astype(np.int8)

    def select(self, index: np.ndarray | slice) -> Samples:
        """The samples at ``index`` (a boolean mask, an index array or a slice)."""
        return Samples(**{name: getattr(self, name)[index] for name in ARRAY_FIELDS},
                       queue_limit=self.queue_limit, sector_count=self.sector_count,
                       provenance=dict(self.provenance))

    def metadata(self) -> dict[str, Any]:
        """The JSON metadata stored beside the arrays."""
        return {"format": FORMAT, "format_version": FORMAT_VERSION,
                "queue_limit": self.queue_limit, "sector_count": self.sector_count,
                "ue_count": self.ue_count, "samples": len(self),
                "provenance": self.provenance}

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Samples):
            return NotImplemented
        return (self.queue_limit == other.queue_limit
                and self.sector_count == other.sector_count
                and self.provenance == other.provenance
                and all(getattr(self, f).dtype == getattr(other, f).dtype
                        and np.array_equal(getattr(self, f), getattr(other, f))
                        for f in ARRAY_FIELDS))

    __hash__ = None  # type: ignore[assignment]


def _layout() -> dict[str, str]:
    return {name: f"{dtype.name}{'[n,N]' if per_ue else '[n]'}"
            for name, (dtype, per_ue) in ARRAY_FIELDS.items()}


class SampleRecorder:
    """An ``EventSink`` for ``run_direct`` that keeps only what a sample needs (no records).

    ``recorder = SampleRecorder(scenario); run_direct(..., sink=recorder);
    samples = recorder.samples()``. Column lists keep memory low (the paper's 500 000 events
    would be about 150 MB as ``EventRecord`` objects).
    """

    def __init__(self, scenario: ScenarioConfig) -> None:
        self.scenario = scenario
        self._q: list[tuple[int, ...]] = []
        self._cols: list[list[int]] = [[] for _ in range(7)]
        self._sectors: dict[int, tuple[int, ...]] = {}
        self._sector_rows: list[tuple[int, ...]] = []

    def __len__(self) -> int:
        return len(self._q)

    def __call__(self, record: EventRecord, drops: tuple[int, ...] = ()) -> None:
        self.add(record)

    def add(self, record: EventRecord) -> None:
        sectors = self._sectors.get(record.run)
        if sectors is None:
            sectors = self._sectors[record.run] = self.scenario.sectors_for_run(record.run)
        if len(record.queue_lengths) != self.scenario.ue_count:
            raise DatasetError(f"event {record.event} of run {record.run} has "
                               f"{len(record.queue_lengths)} queue lengths; the scenario has "
                               f"ue_count = {self.scenario.ue_count}")
        self._q.append(record.queue_lengths)
        self._sector_rows.append(sectors)
        c = self._cols
        c[0].append(record.active_ue)
        c[1].append(record.uav_sector_before)
        c[2].append(record.ue)
        c[3].append(record.move)
        c[4].append(record.run)
        c[5].append(record.frame)
        c[6].append(record.event)

    def samples(self, provenance: dict[str, Any] | None = None) -> Samples:
        """The recorded events as ``Samples`` (``provenance`` defaults to the scenario's)."""
        n, ue_count = len(self._q), self.scenario.ue_count
        c = self._cols
        prov = dict(provenance) if provenance is not None else {
            "source": "run_direct", "scenario": self.scenario.to_parameters(),
            "scenario_name": self.scenario.name, "seed": self.scenario.seed,
            "runs": sorted(self._sectors)}
        prov.setdefault("format_version", FORMAT_VERSION)
        prov.setdefault("layout", _layout())
        return Samples(
            queue_lengths=np.array(self._q, dtype=np.int16).reshape(n, ue_count),
            active_ue=np.array(c[0], dtype=np.int8),
            uav_sector_before=np.array(c[1], dtype=np.int8),
            ue_sectors=np.array(self._sector_rows, dtype=np.int8).reshape(n, ue_count),
            ue=np.array(c[2], dtype=np.int8), move=np.array(c[3], dtype=np.int8),
            run=np.array(c[4], dtype=np.int32), frame=np.array(c[5], dtype=np.int32),
            event=np.array(c[6], dtype=np.int32),
            queue_limit=self.scenario.queue_limit, sector_count=self.scenario.sector_count,
            provenance=prov)


def samples_from_records(records: Iterable[EventRecord], scenario: ScenarioConfig, *,
                         provenance: dict[str, Any] | None = None) -> Samples:
    """``Samples`` from ``EventRecord``s (what ``run_direct``'s sink and the BS node trace).

    UE sectors come from ``scenario.sectors_for_run(record.run)``: records do not carry them.
    """
    recorder = SampleRecorder(scenario)
    for record in records:
        recorder.add(record)
    return recorder.samples(provenance)


def expert_samples(scenario: ScenarioConfig, runs: Sequence[int], frames: int) -> Samples:
    """Run the expert with the direct engine on ``runs`` and return its samples.

    The quick path for tests and benchmarks; the project's main path records bags through the
    ROS graph and converts them.
    """
    from .engine import run_direct
    from .policy import ExpertPolicy

    recorder = SampleRecorder(scenario)
    policy = ExpertPolicy()
    for run in runs:
        run_direct(scenario, policy, run, frames, sink=recorder)
    return recorder.samples({"source": "run_direct", "policy": "expert",
                             "scenario": scenario.to_parameters(),
                             "scenario_name": scenario.name, "seed": scenario.seed,
                             "runs": [int(r) for r in runs], "frames": frames})


# -- files ------------------------------------------------------------------------------------
def _umask() -> int:
    """The process umask, read without changing it (Linux); 0o022 where it cannot be read."""
    try:
        with open("/proc/self/status", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    return 0o022


def save_samples(path: str | Path, samples: Samples) -> Path:
    """Write ``samples`` to ``path`` (an ``.npz``) atomically; returns the path.

    The path is used as given (no suffix is added). On any error the target is untouched and
    the temp file removed.
    """
    target = Path(path)
    try:
        meta = json.dumps(samples.metadata(), sort_keys=True)
    except (TypeError, ValueError) as err:
        raise DatasetError(f"cannot save {target}: provenance is not JSON-serialisable "
                           f"({err})") from err
    arrays = {name: getattr(samples, name) for name in ARRAY_FIELDS}
    arrays["metadata"] = np.frombuffer(meta.encode("utf-8"), dtype=np.uint8)
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(dir=target.parent, prefix=f".{target.name}.",
                                    suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            np.savez(fh, **arrays)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp_name, 0o666 & ~_umask())
        os.replace(tmp_name, target)
    except BaseException:
        Path(tmp_name).unlink(missing_ok=True)
        raise
    return target


def load_samples(path: str | Path) -> Samples:
    """Read a data set written by ``save_samples``.

    Raises ``DatasetError`` naming the file when it is missing, not a readable npz (corrupt or
    truncated), lacks arrays or metadata, has a newer format version, or fails validation.
    """
    p = Path(path)
    if not p.is_file():
        raise DatasetError(f"data set {p} does not exist (or is not a file); build one with "
                           "'unvail dataset' or unvail_model.samples.save_samples")
    try:
        with np.load(p, allow_pickle=False) as npz:
            present = set(npz.files)
            present |= {new for old, new in _RENAMED.items() if old in present}
            missing = [name for name in (*ARRAY_FIELDS, "metadata") if name not in present]
            if missing:
                raise DatasetError(f"data set {p} lacks the arrays {', '.join(missing)}; it "
                                   "was not written by save_samples or is damaged")
            old = {new: old for old, new in _RENAMED.items() if old in npz.files}
            arrays = {name: npz[old.get(name, name)] for name in ARRAY_FIELDS}
            raw = npz["metadata"]
    except DatasetError:
        raise
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, KeyError) as err:
        raise DatasetError(f"data set {p} is not a readable npz file (corrupt or truncated): "
                           f"{err}; rebuild it") from err
    try:
        meta = json.loads(raw.tobytes().decode("utf-8"))
        if meta.get("format") != FORMAT:
            raise ValueError(f"format is {meta.get('format')!r}, expected {FORMAT!r}")
        version = int(meta["format_version"])
        queue_limit, sector_count = int(meta["queue_limit"]), int(meta["sector_count"])
        provenance = meta.get("provenance", {})
    except (ValueError, KeyError, TypeError, AttributeError, UnicodeDecodeError) as err:
        raise DatasetError(f"data set {p} has unreadable metadata: {err}") from err
    if version > FORMAT_VERSION:
        raise DatasetError(f"data set {p} has format version {version}; this version of "
                           f"unvail reads up to {FORMAT_VERSION}; upgrade unvail")
    try:
        return Samples(**arrays, queue_limit=queue_limit, sector_count=sector_count,
                       provenance=provenance)
    except DatasetError as err:
        raise DatasetError(f"data set {p} is inconsistent: {err}") from err


def concat_samples(parts: Sequence[Samples]) -> Samples:
    """One data set from several, in order. All must share UE count, queue limit and sectors.

    The provenance becomes ``{"source": "concat", "parts": [each part's provenance]}``.
    """
    if not parts:
        raise DatasetError("concat_samples needs at least one data set")
    first = parts[0]
    for i, s in enumerate(parts[1:], start=1):
        for what in ("ue_count", "queue_limit", "sector_count"):
            if getattr(s, what) != getattr(first, what):
                raise DatasetError(
                    f"cannot concatenate data sets with different {what}: part 0 has "
                    f"{getattr(first, what)}, part {i} has {getattr(s, what)}; use data sets "
                    "of the same scenario")
    if len(parts) == 1:
        return first
    return Samples(**{name: np.concatenate([getattr(s, name) for s in parts])
                      for name in ARRAY_FIELDS},
                   queue_limit=first.queue_limit, sector_count=first.sector_count,
                   provenance={"source": "concat", "format_version": FORMAT_VERSION,
                               "parts": [s.provenance for s in parts]})


def split_by_run(samples: Samples, held_out_runs: Iterable[int]) -> tuple[Samples, Samples]:
    """``(kept, held_out)``: the samples of runs not in ``held_out_runs``, and of those runs.

    Use it to keep whole runs out of training (a test set that training never saw). Raises
    ``DatasetError`` when a requested run is not in the data set.
    """
    held = sorted({int(r) for r in held_out_runs})
    present = set(samples.runs)
    absent = [r for r in held if r not in present]
    if absent:
        raise DatasetError(f"runs {absent} are not in the data set; it has runs "
                           f"{sorted(present)}")
    mask = np.isin(samples.run, np.array(held, dtype=np.int32))
    return samples.select(~mask), samples.select(mask)
