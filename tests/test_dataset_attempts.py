"""Data sets from bags with re-run attempts (docs/faults.md, "Bags and data sets"): each run's
last attempt is kept by its attempt number, not by where its records sit; bags recorded before
the attempt field still convert (their re-runs told by a new event 0); the bags of one
recording (a restarted recorder) make one data set, each record once; a run with records
missing is refused, never converted into another data set.

The bags are real files: written from a direct-engine bag's own messages, reordered, altered or
stripped of the attempt field as a recorder would have seen them.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from unvail.bags.errors import BagContentError
from unvail.bags.files import bag_custom_data
from unvail.bags.writer import BagWriter, offered_qos
from unvail.data.convert import samples_from_bags
from unvail.runs.runner import run_scenario
from unvail_model import PAPER, ExpertPolicy
from unvail_model.samples import ARRAY_FIELDS, Samples
from unvail_ros import topics
from unvail_ros.codec import RecordCodec

CFG = PAPER.replace(events_per_frame=120, frames=2, runs=2, seed=4)
Message = tuple[str, str, int, bytes]   # topic, type, log time, CDR bytes


@pytest.fixture(scope="module")
def direct(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[Message]]:
    """An undisturbed bag and its messages, in file order."""
    from mcap.reader import make_reader

    bag = tmp_path_factory.mktemp("direct") / "bag"
    run_scenario(CFG, engine="direct", policy=ExpertPolicy(), bag=bag)
    (mcap,) = bag.glob("*.mcap")
    with open(mcap, "rb") as f:
        out = [(ch.topic, sc.name, m.log_time, bytes(m.data))
               for sc, ch, m in make_reader(f).iter_messages(log_time_order=False)]
    return bag, out


def _write(path: Path, messages: list[Message], *, recording: str | None = None) -> Path:
    types = {t: ty for t, ty, _, _ in messages}
    with BagWriter(path, custom_data=bag_custom_data(CFG, engine="graph",
                                                     recording=recording)) as w:
        conn = {t: w.add_topic(t, ty, offered_qos(t, CFG.ue_count)) for t, ty in types.items()}
        for t, _, ns, data in messages:
            w.write(conn[t], ns, data)
    return path


def _records() -> dict[str, RecordCodec]:
    return {r.topic: RecordCodec(r) for r in topics.protocol_topics(CFG.ue_count)
            if "attempt" in r.fields}


def _edit(messages: list[Message], change: Callable[[str, list[float]], list[float] | None]
          ) -> list[Message]:
    """``messages`` with each protocol record's values passed through ``change`` (``None``
    drops the message); other messages as they are."""
    codecs = _records()
    out = []
    for t, ty, ns, data in messages:
        c = codecs.get(t)
        if c is None:
            out.append((t, ty, ns, data))
            continue
        values = change(t, list(c.decode(data)))
        if values is not None:
            out.append((t, ty, ns, c.encode(values)))
    return out


#: the fields a bag recorded before the lookahead (issue 17) does not have
_LOOKAHEAD = {"granted", "polled", *(f"{p}_{i}" for p in ("head_demand", "polled")
                                      for i in range(CFG.ue_count))}


def _before_lookahead(messages: list[Message], dropped: frozenset[str] = frozenset()
                      ) -> list[Message]:
    """The messages as a bag recorded before the lookahead has them (no /ue_<i>/arrivals,
    no head demands and poll counts in the X2, no fences in polls and grants), without the
    fields ``dropped`` too."""
    out = []
    for t, ty, ns, data in messages:
        if t.endswith("/arrivals"):
            continue
        c = _records().get(t)
        if c is None:
            out.append((t, ty, ns, data))
            continue
        gone = _LOOKAHEAD | dropped
        fields = c.record.fields
        old = RecordCodec(topics.Record(t, tuple(f for f in fields if f not in gone)))
        values = [v for f, v in zip(fields, c.decode(data), strict=True) if f not in gone]
        out.append((t, ty, ns, old.encode(values)))
    return out


def _legacy(messages: list[Message]) -> list[Message]:
    """The messages as a bag recorded before the attempt field has them."""
    return _before_lookahead(messages, frozenset({"attempt"}))


def _field(t: str, name: str) -> int:
    return _records()[t].record.index(name)


def _aborted_attempt(messages: list[Message], run: int, events: int,
                     attempt: float) -> list[Message]:
    """The first ``events`` events of ``run`` as an aborted attempt would have them: other
    decisions (every relay serves UE 4) and the given attempt number."""
    def change(t: str, v: list[float]) -> list[float] | None:
        if v[0] != run or v[_field(t, "event")] >= events:
            return None
        v[1] = attempt
        if t == topics.RELAY:
            v[_field(t, "ue")] = 4.0
        return v
    return _edit(messages, change)


def _with_attempt(messages: list[Message], run: int, attempt: float) -> list[Message]:
    def change(t: str, v: list[float]) -> list[float]:
        if v[0] == run:
            v[1] = attempt
        return v
    return _edit(messages, change)


def _equal(a: Samples, b: Samples) -> bool:
    return all(np.array_equal(getattr(a, f), getattr(b, f)) for f in ARRAY_FIELDS)


def test_last_attempt_is_kept_by_its_number_not_its_place(direct, tmp_path: Path) -> None:
    bag, messages = direct
    want = samples_from_bags([bag])
    # GIVEN a bag where run 0 ran twice: an aborted attempt 1 (other decisions), then
    # attempt 2, and one record of attempt 1 that arrived late, after attempt 2 began
    aborted = _aborted_attempt(messages, run=0, events=50, attempt=1.0)
    rerun = _with_attempt(messages, run=0, attempt=2.0)
    late = [m for m in aborted if m[0] == topics.RELAY][-1]
    first_of_rerun = next(i for i, m in enumerate(rerun) if m[0] == topics.RELAY)
    recorded = [m for m in aborted if m is not late] + rerun[:first_of_rerun + 1] + [late] + \
        rerun[first_of_rerun + 1:]
    got = samples_from_bags([_write(tmp_path / "rerun", recorded)])
    # THEN its data set is the undisturbed one, and says what it dropped
    assert _equal(got, want)
    src = got.provenance["sources"][0]["aborted_attempts"]
    assert src["runs"] == [0] and src["attempts"] == {"0": 2}
    assert src["relay_dropped"] == 50 and src["x2_dropped"] == 50


def test_bag_from_before_the_attempt_field_still_converts(direct, tmp_path: Path) -> None:
    bag, messages = direct
    want = samples_from_bags([bag])
    # GIVEN the same runs in the old layout (no attempt), plain and with a re-run of run 1
    plain = _write(tmp_path / "old", _legacy(messages))
    aborted = _legacy(_aborted_attempt(messages, run=1, events=30, attempt=1.0))
    kept = [m for m in messages if not m[0].endswith("/arrivals")]   # as _legacy keeps them
    cut = next(i for i, m in enumerate(kept) if m[0] in _records() and
               _records()[m[0]].decode(m[3])[0] == 1)   # run 1's first record
    rerun = _legacy(messages)
    old_rerun = _write(tmp_path / "old_rerun", rerun[:cut] + aborted + rerun[cut:])
    # THEN both convert to the undisturbed data set (a re-run told by its new event 0)
    assert _equal(samples_from_bags([plain]), want)
    got = samples_from_bags([old_rerun])
    assert _equal(got, want)
    dropped = got.provenance["sources"][0]["aborted_attempts"]
    assert dropped["runs"] == [1] and dropped["attempts"] == {"1": 0}   # 0: no attempt field
    assert dropped["x2_dropped"] == dropped["relay_dropped"] == 30


def test_bag_from_before_the_lookahead_still_converts(direct, tmp_path: Path) -> None:
    bag, messages = direct
    # GIVEN the same runs as recorded before the X2 carried head demands and poll counts
    old = _write(tmp_path / "old", _before_lookahead(messages))
    (mcap,) = old.glob("*.mcap")
    assert b"head_demand_0" not in mcap.read_bytes()
    # THEN it converts to the same data set
    assert _equal(samples_from_bags([old]), samples_from_bags([bag]))


def test_bags_of_one_recording_make_one_data_set(direct, tmp_path: Path) -> None:
    bag, messages = direct
    want = samples_from_bags([bag])
    # GIVEN a recorder killed in run 1's attempt 1 and restarted into a second bag: the first
    # bag has run 0 and the start of run 1; the second, transient-local history (the end of
    # run 0 and of attempt 1 again), then the re-run of run 1 as attempt 2
    x2_run1 = [i for i, m in enumerate(messages) if m[0] == topics.X2 and
               _records()[topics.X2].decode(m[3])[0] == 1]
    cut = x2_run1[40]
    first = messages[:cut]
    history = messages[cut - 300:cut]
    rerun = [m for m in _with_attempt(messages, run=1, attempt=2.0)
             if m[0] not in _records() or _records()[m[0]].decode(m[3])[0] == 1]
    a = _write(tmp_path / "bag", first, recording="rec")
    b = _write(tmp_path / "bag_1", history + rerun, recording="rec")
    # THEN together they convert to the undisturbed data set, each record once
    got = samples_from_bags([a, b])
    assert _equal(got, want)
    assert got.provenance["sources"][0]["recording"] == "rec"
    assert len(got.provenance["sources"]) == 1
    # AND without the recording name they are two recordings: run 0 twice (no silent merge)
    c = _write(tmp_path / "plain_1", history + rerun)
    assert len(samples_from_bags([a, c])) > len(want)


def test_run_with_missing_records_is_refused(direct, tmp_path: Path) -> None:
    _, messages = direct
    # GIVEN a bag that lost 20 X2 records in the middle of run 1 (a recorder that fell behind)
    x2 = [i for i, m in enumerate(messages) if m[0] == topics.X2]
    lost = set(x2[150:170])
    torn = _write(tmp_path / "gap", [m for i, m in enumerate(messages) if i not in lost])
    # THEN the data set is refused, naming the run and the events
    with pytest.raises(BagContentError, match=r"run 0 \(attempt 1\) misses its "
                                              r"/x2/scheduling records of events 150\.\.169"):
        samples_from_bags([torn])


def test_a_recorder_killed_before_it_wrote_anything(direct, tmp_path: Path) -> None:
    from unvail.bags.recover import recover_bag

    bag, messages = direct
    want = samples_from_bags([bag])
    # GIVEN a recording of three bags whose middle one's recorder was killed at once: its
    # .mcap is empty (not even the magic reached the file)
    first = _write(tmp_path / "bag", messages[:len(messages) // 2], recording="rec")
    empty = tmp_path / "bag_1"
    empty.mkdir()
    (empty / "bag_1.mcap").write_bytes(b"")
    last = _write(tmp_path / "bag_2", _with_attempt(messages, run=1, attempt=2.0),
                  recording="rec")
    # WHEN it is recovered as the launcher does (with the recording's custom_data)
    report = recover_bag(empty, custom_data=bag_custom_data(CFG, engine="graph",
                                                            recording="rec"))
    # THEN it is a closed bag of no message, its torn original kept beside it
    assert report.messages == 0 and (empty / "metadata.yaml").is_file()
    assert (empty / "bag_1.mcap.torn").is_file()
    # AND the three convert to the undisturbed data set (the empty one adds nothing)
    assert _equal(samples_from_bags([first, empty, last]), want)
    # AND alone it is refused, saying what it lacks
    with pytest.raises(BagContentError, match="has no /x2/scheduling messages"):
        samples_from_bags([empty])


def test_a_recorder_restarted_after_the_last_run(direct, tmp_path: Path) -> None:
    # GIVEN a recording whose recorder was killed after the last run was confirmed, and the
    # restarted recorder's bag: only the transient-local history it was handed (relays and
    # other records of the finished runs, no X2), as chaos trial 49 of seed 57 left it
    bag, messages = direct
    want = samples_from_bags([bag])
    first = _write(tmp_path / "bag", messages, recording="rec")
    history = [m for m in messages if m[0] != topics.X2][-300:]
    assert any(m[0] == topics.RELAY for m in history)
    late = _write(tmp_path / "bag_1", history, recording="rec")
    # THEN the two convert to the undisturbed data set (the late one adds no record)
    assert _equal(samples_from_bags([first, late]), want)
    # AND a recording with no X2 in any of its bags is refused, naming its bags
    with pytest.raises(BagContentError, match=r"one recording\) have no /x2/scheduling"):
        samples_from_bags([late, _write(tmp_path / "bag_2", history[:10], recording="rec")])
    # AND the late bag alone is refused as before, saying what it lacks
    with pytest.raises(BagContentError, match="has no /x2/scheduling messages"):
        samples_from_bags([late])
