"""Data sets: validation, derived distances, npz round trips, atomic writes, errors."""

from __future__ import annotations

import zipfile
from pathlib import Path

import numpy as np
import pytest

from unvail_model import PAPER, ExpertPolicy, run_direct
from unvail_model.errors import UnvailError
from unvail_model.orbit import sector_distance
from unvail_model.samples import (
    ARRAY_FIELDS,
    DatasetError,
    SampleRecorder,
    Samples,
    concat_samples,
    expert_samples,
    load_samples,
    samples_from_records,
    save_samples,
    split_by_run,
)

SMALL = PAPER.replace(events_per_frame=200)


@pytest.fixture(scope="module")
def samples() -> Samples:
    return expert_samples(SMALL, [0, 1], 2)


def test_samples_from_records_match_the_events(samples: Samples) -> None:
    # GIVEN the records of the same runs, collected through run_direct's sink
    records = []
    for run in (0, 1):
        run_direct(SMALL, ExpertPolicy(), run, 2, sink=lambda rec, drops: records.append(rec))
    # WHEN they become samples
    s = samples_from_records(records, SMALL)
    # THEN every array holds the events' values with the fixed dtypes
    assert len(s) == len(records) == 800
    for name, (dtype, _) in ARRAY_FIELDS.items():
        assert getattr(s, name).dtype == dtype, name
    assert s.queue_lengths.tolist() == [list(r.queue_lengths) for r in records]
    assert s.active_ue.tolist() == [r.active_ue for r in records]
    assert s.uav_sector_before.tolist() == [r.uav_sector_before for r in records]
    assert s.ue.tolist() == [r.ue for r in records]
    assert s.move.tolist() == [r.move for r in records]
    assert s.event.tolist() == [r.event for r in records]
    assert (s.ue_sectors == np.array(SMALL.ue_sectors)).all()
    assert s.active_ue[s.event == 0].tolist() == [-1, -1]
    # the same content as the recorder path, apart from the provenance
    assert np.array_equal(s.queue_lengths, samples.queue_lengths)
    assert np.array_equal(s.ue, samples.ue)


def test_distances_are_sector_distance(samples: Samples) -> None:
    d = samples.distances()
    assert d.shape == (len(samples), samples.ue_count)
    for i in range(0, len(samples), 37):
        for u in range(samples.ue_count):
            assert d[i, u] == sector_distance(int(samples.uav_sector_before[i]),
                                              int(samples.ue_sectors[i, u]), 36)


def test_round_trip_through_a_file_is_exact(tmp_path: Path, samples: Samples) -> None:
    path = save_samples(tmp_path / "set.npz", samples)
    back = load_samples(path)
    assert back == samples
    for name in ARRAY_FIELDS:
        assert getattr(back, name).dtype == getattr(samples, name).dtype
    assert back.provenance == samples.provenance
    assert list(tmp_path.iterdir()) == [path]          # no temp file left behind


def test_failed_write_leaves_no_partial_file(tmp_path: Path, samples: Samples,
                                             monkeypatch: pytest.MonkeyPatch) -> None:
    # GIVEN an existing data set and a writer that dies half-way
    target = tmp_path / "set.npz"
    save_samples(target, samples)
    before = target.read_bytes()

    def broken_savez(fh: object, **arrays: object) -> None:
        fh.write(b"PK\x03\x04 half a zip")  # type: ignore[attr-defined]
        raise OSError("disk full")

    monkeypatch.setattr(np, "savez", broken_savez)
    # WHEN saving over it fails
    with pytest.raises(OSError, match=r"disk full"):
        save_samples(target, samples.select(slice(0, 10)))
    # THEN the old file is intact and no temp file remains
    assert target.read_bytes() == before
    assert list(tmp_path.iterdir()) == [target]
    with pytest.raises(OSError):
        save_samples(tmp_path / "new.npz", samples)
    assert not (tmp_path / "new.npz").exists()


def test_missing_and_corrupt_files_raise_dataset_error(tmp_path: Path,
                                                       samples: Samples) -> None:
    with pytest.raises(DatasetError, match=r"does not exist"):
        load_samples(tmp_path / "nope.npz")
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a zip at all")
    with pytest.raises(DatasetError, match=r"bad.npz.*corrupt"):
        load_samples(bad)
    good = save_samples(tmp_path / "good.npz", samples)
    truncated = tmp_path / "truncated.npz"
    truncated.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    with pytest.raises(DatasetError, match=r"truncated.npz"):
        load_samples(truncated)
    assert issubclass(DatasetError, UnvailError)


def test_missing_arrays_are_named(tmp_path: Path, samples: Samples) -> None:
    path = tmp_path / "partial.npz"
    np.savez(path, queue_lengths=samples.queue_lengths, ue=samples.ue)
    with pytest.raises(DatasetError, match=r"partial.npz lacks the arrays active_ue"):
        load_samples(path)


def test_newer_format_version_is_refused(tmp_path: Path, samples: Samples) -> None:
    path = save_samples(tmp_path / "set.npz", samples)
    with zipfile.ZipFile(path) as z:
        members = {n: z.read(n) for n in z.namelist()}
    import io
    import json
    meta = json.loads(np.load(io.BytesIO(members["metadata.npy"])).tobytes())
    meta["format_version"] = 99
    arrays = {n[:-4]: np.load(io.BytesIO(b)) for n, b in members.items()}
    arrays["metadata"] = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
    np.savez(path, **arrays)
    with pytest.raises(DatasetError, match=r"format version 99"):
        load_samples(path)


def test_format_version_1_still_loads(tmp_path: Path, samples: Samples) -> None:
    import json

    # GIVEN a data set as version 1 wrote it (the UAV's sector before the move as `uav_sector`)
    arrays = {name: getattr(samples, name) for name in ARRAY_FIELDS}
    arrays["uav_sector"] = arrays.pop("uav_sector_before")
    meta = {**samples.metadata(), "format_version": 1}
    arrays["metadata"] = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
    np.savez(tmp_path / "v1.npz", **arrays)
    # THEN it loads with today's names and values
    old = load_samples(tmp_path / "v1.npz")
    assert np.array_equal(old.uav_sector_before, samples.uav_sector_before)
    assert all(np.array_equal(getattr(old, f), getattr(samples, f)) for f in ARRAY_FIELDS)
    # AND today's files carry the new name and version 2
    with np.load(save_samples(tmp_path / "v2.npz", samples)) as npz:
        assert "uav_sector_before" in npz.files and "uav_sector" not in npz.files
        assert json.loads(npz["metadata"].tobytes())["format_version"] == 2


def test_validation_rejects_bad_shapes_and_values(samples: Samples) -> None:
    fields = {name: getattr(samples, name) for name in ARRAY_FIELDS}
    with pytest.raises(DatasetError, match=r"ue has 3 rows"):
        Samples(**{**fields, "ue": samples.ue[:3]}, queue_limit=200, sector_count=36)
    with pytest.raises(DatasetError, match=r"ue_sectors has 4 columns"):
        Samples(**{**fields, "ue_sectors": samples.ue_sectors[:, :4]}, queue_limit=200,
                sector_count=36)
    with pytest.raises(DatasetError, match=r"queue_lengths has value"):
        Samples(**fields, queue_limit=10, sector_count=36)
    with pytest.raises(DatasetError, match=r"move has value 3"):
        Samples(**{**fields, "move": np.full(len(samples), 3)}, queue_limit=200,
                sector_count=36)
    with pytest.raises(DatasetError, match=r"dtype float"):
        Samples(**{**fields, "ue": samples.ue.astype(float)}, queue_limit=200,
                sector_count=36)


def test_concat_and_split_by_run(samples: Samples) -> None:
    a, b = split_by_run(samples, [1])
    assert a.runs == (0,) and b.runs == (1,)
    assert len(a) + len(b) == len(samples)
    joined = concat_samples([a, b])
    assert np.array_equal(joined.queue_lengths, samples.queue_lengths)
    assert joined.provenance["source"] == "concat"
    with pytest.raises(DatasetError, match=r"runs \[7\] are not in the data set"):
        split_by_run(samples, [7])


def test_concat_refuses_different_ue_counts(samples: Samples) -> None:
    three = PAPER.replace(ue_count=3, arrival_rates=(3.0, 5.0, 10.0), ue_sectors=(27, 5, 22),
                          events_per_frame=50)
    other = expert_samples(three, [0], 1)
    with pytest.raises(DatasetError, match=r"different ue_count: part 0 has 5, part 1 has 3"):
        concat_samples([samples, other])


def test_recorder_is_an_event_sink() -> None:
    recorder = SampleRecorder(SMALL)
    run_direct(SMALL, ExpertPolicy(), 3, 1, sink=recorder)
    s = recorder.samples()
    assert len(s) == 200 and s.runs == (3,)
    assert s.provenance["scenario"]["seed"] == 0
