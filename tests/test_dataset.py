"""Bags -> data sets: the expert's decisions, provenance, streaming, and every bad input."""

from __future__ import annotations

import hashlib
import shutil
import tracemalloc
from pathlib import Path

import numpy as np
import pytest

from unvail.bags.errors import BagContentError, BagReadError
from unvail.bags.files import bag_custom_data
from unvail.bags.writer import BagWriter
from unvail.data.convert import OutputExistsError, convert_bags, samples_from_bags
from unvail.runs.runner import run_scenario
from unvail_model import PAPER, ExpertPolicy, ScenarioConfig
from unvail_model.expert import expert_ue
from unvail_model.orbit import movement_rule
from unvail_model.samples import ARRAY_FIELDS, load_samples, samples_from_records
from unvail_ros import topics

CFG = PAPER.replace(events_per_frame=150, frames=2, runs=2)
THREE = PAPER.replace(events_per_frame=120, frames=2, runs=1, ue_count=3,
                      arrival_rates=(9.0, 6.0, 12.0), placement="random", seed=8)


def record(bag: Path, cfg: ScenarioConfig, **kw: object):  # type: ignore[no-untyped-def]
    return run_scenario(cfg, engine="direct", policy=ExpertPolicy(), bag=bag, trace=True,
                        **kw)


@pytest.fixture(scope="module")
def bags(tmp_path_factory: pytest.TempPathFactory) -> dict[str, object]:
    base = tmp_path_factory.mktemp("bags")
    out: dict[str, object] = {}
    out["train"] = record(base / "train", CFG)
    out["test"] = record(base / "test", CFG.replace(runs=1), first_run=2)
    out["three"] = record(base / "three", THREE)
    out["base"] = base
    return out


def _arrays_equal(a: object, b: object) -> bool:
    return all(np.array_equal(getattr(a, f), getattr(b, f)) for f in ARRAY_FIELDS)


@pytest.mark.parametrize("name", ["train", "three"])
def test_samples_rederive_the_expert_on_every_sample(bags: dict, name: str) -> None:
    # GIVEN a bag of the expert, WHEN it is converted
    cfg = CFG if name == "train" else THREE
    s = samples_from_bags([bags["base"] / name])
    assert len(s) == cfg.runs * cfg.frames * cfg.events_per_frame
    # THEN every sample's state gives the recorded action under the expert's rule
    agree = 0
    for q, active, sector, sectors, ue, move in zip(
            s.queue_lengths.tolist(), s.active_ue.tolist(), s.uav_sector_before.tolist(),
            s.ue_sectors.tolist(), s.ue.tolist(), s.move.tolist(), strict=True):
        k = expert_ue(q, active, cfg.queue_limit, cfg.overflow_margin, cfg.service_threshold)
        agree += k == ue and movement_rule(sector, sectors[k], cfg.sector_count) == move
    assert agree == len(s)
    # AND the states are exactly what the engine observed
    assert _arrays_equal(s, samples_from_records(bags[name].trace, cfg))
    assert s.queue_limit == cfg.queue_limit and s.sector_count == cfg.sector_count


def test_convert_writes_a_dataset_with_its_provenance(bags: dict, tmp_path: Path) -> None:
    base = bags["base"]
    out = tmp_path / "train.npz"
    s = convert_bags([base / "train", base / "test"], out)
    loaded = load_samples(out)
    assert loaded == s
    assert loaded.runs == (0, 1, 2)
    assert list(loaded.run[:3]) == [0, 0, 0] and loaded.run[-1] == 2  # bags in order given
    prov = loaded.provenance
    assert prov["source"] == "bags" and prov["seeds"] == [0] and prov["runs"] == [0, 1, 2]
    assert prov["scenario"]["ue_count"] == 5 and prov["scenario"]["arrival_rates"] == [
        3.0, 5.0, 10.0, 8.0, 7.0]
    assert set(prov["layout"]) >= set(ARRAY_FIELDS)
    assert "0.1.0" in prov["created_by"]
    first = prov["sources"][0]
    assert first["path"] == str((base / "train").resolve())
    assert first["metadata_sha256"] == hashlib.sha256(
        (base / "train/metadata.yaml").read_bytes()).hexdigest()
    assert first["topic_message_counts"][topics.X2] == 600
    assert first["samples"] == 600 and first["engine"] == "direct"
    assert first["files"][0]["bytes"] == (base / "train/train.mcap").stat().st_size


def test_a_bare_mcap_file_carries_its_scenario(bags: dict) -> None:
    # The rosbag2 metadata record inside the .mcap holds custom_data too.
    s = samples_from_bags([bags["base"] / "three/three.mcap"])
    assert s.ue_count == 3 and s.provenance["sources"][0]["scenario_from"] == "bag"


def test_reencoded_mcap_zstd_lz4_crc_no_indexes(bags: dict, tmp_path: Path) -> None:
    from mcap.reader import make_reader
    from mcap.writer import CompressionType, IndexType, Writer

    src = bags["base"] / "train/train.mcap"
    want = samples_from_bags([src])
    for compression, index in ((CompressionType.ZSTD, IndexType.ALL),
                               (CompressionType.LZ4, IndexType.CHUNK),
                               (CompressionType.NONE, IndexType.CHUNK)):
        # GIVEN the same messages written by another MCAP writer (CRCs on, maybe no
        # message indexes and no statistics)
        dst = tmp_path / f"{compression.name}_{index.name}.mcap"
        with open(src, "rb") as f, open(dst, "wb") as g:
            reader = make_reader(f)
            writer = Writer(g, compression=compression, index_types=index,
                            use_statistics=index == IndexType.ALL, enable_data_crcs=True,
                            chunk_size=64 * 1024)
            writer.start(profile="ros2", library="test")
            ids: dict[int, int] = {}
            for schema, channel, message in reader.iter_messages(log_time_order=False):
                if channel.id not in ids:
                    sid = writer.register_schema(schema.name, schema.encoding, schema.data)
                    ids[channel.id] = writer.register_channel(channel.topic, "cdr", sid)
                writer.add_message(ids[channel.id], message.log_time, message.data,
                                   message.publish_time)
            for record in reader.iter_metadata():
                writer.add_metadata(record.name, record.metadata)
            writer.finish()
        # THEN the converter reads the same samples
        assert _arrays_equal(samples_from_bags([dst]), want), dst.name


def test_memory_does_not_grow_with_messages(tmp_path: Path) -> None:
    # GIVEN bags of the same 600 events with and without telemetry, and of 3000 and 6000
    cfg = CFG.replace(runs=1, frames=4)
    few, many = tmp_path / "few", tmp_path / "many"
    big, bigger = tmp_path / "big", tmp_path / "bigger"
    record(few, cfg, telemetry_period=0)
    record(many, cfg, telemetry_period=1)
    record(big, cfg.replace(frames=20), telemetry_period=1)
    record(bigger, cfg.replace(frames=40), telemetry_period=1)

    def peak(bag: Path) -> tuple[int, int, int]:
        tracemalloc.start()
        try:
            s = samples_from_bags([bag])
            _, top = tracemalloc.get_traced_memory()
        finally:
            tracemalloc.stop()
        return top, s.provenance["sources"][0]["message_count"], len(s)

    peak(few)  # first use: imports and caches
    peak_few, msgs_few, n_few = peak(few)
    peak_many, msgs_many, n_many = peak(many)
    # THEN more messages for the same events cost no memory beyond a chunk (1 MB)
    assert n_few == n_many == 600 and msgs_many > 1.5 * msgs_few
    assert peak_many - peak_few < 2**20
    # AND each further event costs a fixed number of bytes, far below the bytes of its
    # messages in the bag (~17 kB with telemetry at every event): its columns and samples,
    # measured 123 to 128 bytes (the bound was 128 and failed at 128.4)
    peak_big, _, n_big = peak(big)
    peak_bigger, _, n_bigger = peak(bigger)
    assert (n_big, n_bigger) == (3000, 6000)
    per_sample = (peak_bigger - peak_big) / (n_bigger - n_big)
    bag_per_sample = sum(f.stat().st_size for f in bigger.glob("*.mcap")) / n_bigger
    assert per_sample < 160 and bag_per_sample > 20 * per_sample


def test_progress_bar_counts_every_message(bags: dict,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    import re

    s = samples_from_bags([bags["base"] / "test"], progress=True)
    err = capsys.readouterr().err
    total = s.provenance["sources"][0]["message_count"]
    assert "bags -> samples" in err and "100%" in err
    done, of = re.findall(r"([\d.]+k)/([\d.]+k) \[", err)[-1]
    assert done == of == f"{total / 1000:.3g}k"


# -- bad input ------------------------------------------------------------------------------------

def test_missing_bag(tmp_path: Path) -> None:
    with pytest.raises(BagReadError, match=r"bag .*nope does not exist"):
        samples_from_bags([tmp_path / "nope"])
    (tmp_path / "empty").mkdir()
    with pytest.raises(BagReadError, match=r"bag folder .*empty has no \.mcap file"):
        samples_from_bags([tmp_path / "empty"])


def test_truncated_mcap(bags: dict, tmp_path: Path) -> None:
    bag = tmp_path / "bag"
    shutil.copytree(bags["base"] / "test", bag)
    mcap = bag / "test.mcap"
    data = mcap.read_bytes()
    mcap.write_bytes(data[: len(data) // 2])
    with pytest.raises(BagReadError, match=rf"{mcap} is truncated.*did not close it"):
        samples_from_bags([bag])


def test_not_an_mcap(tmp_path: Path) -> None:
    f = tmp_path / "x.mcap"
    f.write_bytes(b"SQLite format 3\x00" + bytes(100))
    with pytest.raises(BagReadError, match=rf"{f} is not an MCAP file"):
        samples_from_bags([f])


def test_corrupt_chunk_and_corrupt_record(bags: dict, tmp_path: Path) -> None:
    from unvail.bags.mcap import read_mcap_summary

    src = bags["base"] / "test/test.mcap"
    summary = read_mcap_summary(src)
    data = bytearray(src.read_bytes())
    # a damaged chunk header
    bad = tmp_path / "chunk.mcap"
    broken = bytearray(data)
    broken[summary.chunks[0].start] = 0x42
    bad.write_bytes(bytes(broken))
    with pytest.raises(BagReadError, match=rf"{bad} is corrupt: no chunk record"):
        samples_from_bags([bad])
    # a damaged X2 record (its label)
    label = b"queue_length_0"
    at = data.index(label, summary.chunks[0].start)
    broken = bytearray(data)
    broken[at:at + len(label)] = b"queue_length_X"
    bad2 = tmp_path / "label.mcap"
    bad2.write_bytes(bytes(broken))
    with pytest.raises(BagContentError, match=r"/x2/scheduling messages do not have the field"):
        samples_from_bags([bad2])
    # a summary pointing outside the file
    broken = bytearray(data)
    broken[-8 - 20:-8 - 12] = (len(data) * 2).to_bytes(8, "little")
    bad3 = tmp_path / "summary.mcap"
    bad3.write_bytes(bytes(broken))
    with pytest.raises(BagReadError, match=rf"{bad3} is corrupt: summary offset"):
        samples_from_bags([bad3])


def test_bag_without_the_needed_topics(tmp_path: Path) -> None:
    bag = tmp_path / "clock_only"
    with BagWriter(bag, custom_data=bag_custom_data(PAPER, engine="test")) as w:
        c = w.add_topic(topics.CLOCK, topics.CLOCK_TYPE)
        w.write(c, 1, b"\x00\x01\x00\x00" + bytes(8))
    with pytest.raises(BagContentError, match=rf"bag {bag} has no /x2/scheduling messages.*"
                                              r"it has: /clock"):
        samples_from_bags([bag])


def test_bags_of_different_ue_counts(bags: dict) -> None:
    base = bags["base"]
    with pytest.raises(BagContentError, match=r"train has ue_count = 5, .*three has 3; "
                                              r"convert them separately"):
        samples_from_bags([base / "train", base / "three"])


def test_bag_without_a_scenario_needs_one(bags: dict, tmp_path: Path) -> None:
    from rosbags.highlevel import AnyReader

    # GIVEN the protocol topics re-recorded by a tool that does not store the scenario
    bag = tmp_path / "foreign"
    with AnyReader([bags["base"] / "test"]) as reader, BagWriter(bag) as w:
        conns = {c.topic: w.add_topic(c.topic, c.msgtype) for c in reader.connections}
        for conn, ns, raw in reader.messages():
            w.write(conns[conn.topic], ns, raw)
    with pytest.raises(BagContentError, match=r"does not say which scenario.*--config"):
        samples_from_bags([bag])
    s = samples_from_bags([bag], scenario=CFG)
    assert _arrays_equal(s, samples_from_bags([bags["base"] / "test"]))
    assert s.provenance["sources"][0]["scenario_from"] == "argument"


def test_output_exists_is_refused_unless_force(bags: dict, tmp_path: Path) -> None:
    out = tmp_path / "set.npz"
    out.write_bytes(b"keep me")
    with pytest.raises(OutputExistsError, match=rf"output {out} exists; pass --force"):
        convert_bags([bags["base"] / "test"], out)
    assert out.read_bytes() == b"keep me"
    convert_bags([bags["base"] / "test"], out, force=True)
    assert len(load_samples(out)) == 300


def test_failed_conversion_leaves_no_file(bags: dict, tmp_path: Path) -> None:
    # GIVEN a good bag then a truncated one
    bad = tmp_path / "bad.mcap"
    bad.write_bytes((bags["base"] / "test/test.mcap").read_bytes()[:5000])
    out = tmp_path / "out" / "set.npz"
    out.parent.mkdir()
    with pytest.raises(BagReadError):
        convert_bags([bags["base"] / "test", bad], out)
    # THEN neither the output nor a temporary file is left behind
    assert list(out.parent.iterdir()) == []
    # AND an existing output stays untouched when a forced conversion fails
    out.write_bytes(b"old")
    with pytest.raises(BagReadError):
        convert_bags([bad], out, force=True)
    assert out.read_bytes() == b"old" and list(out.parent.iterdir()) == [out]


def test_cli_dataset(bags: dict, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from unvail.cli import main

    out = tmp_path / "set.npz"
    assert main(["dataset", str(bags["base"] / "train"), str(bags["base"] / "test"),
                 "--out", str(out), "--quiet"]) == 0
    assert len(load_samples(out)) == 900
    assert main(["dataset", str(bags["base"] / "test"), "--out", str(out)]) == 2
    assert "exists; pass --force" in capsys.readouterr().err
    assert main(["dataset", str(bags["base"] / "test"), "--out", str(out), "--force"]) == 0
    printed = capsys.readouterr().out
    assert "300 samples of 5 UEs from 1 bag(s), runs [2]" in printed
    assert main(["dataset", str(tmp_path / "missing"), "--out", str(tmp_path / "x.npz")]) == 2
    assert "missing does not exist" in capsys.readouterr().err


def test_columns_take_positions_from_the_record_definition() -> None:
    from unvail.data.convert import _Columns

    # GIVEN a record whose fields sit elsewhere than in today's X2 layout (a field added)
    fields = ("run", "frame", "event", "time", "new_field", "ue_count", "queue_length_0",
              "queue_length_1", "sector_0", "sector_1", "dropped")
    record = topics.Record(topics.X2, fields)
    cols = _Columns(2, record, 2, {"run": (np.int32, "run"), "event": (np.int32, "event"),
                                   "queue_lengths": (np.int16, "queue_length_*"),
                                   "ue_sectors": (np.int8, "sector_*")})
    values = np.array([[3, 0, 7, 0.5, 99, 2, 10, 11, 20, 21, 0],
                       [3, 0, 8, 0.6, 99, 2, 12, 13, 22, 23, 0]], dtype=np.float64)
    cols.add(values, "test", topics.X2)
    # THEN every column is read from its field, whatever its position
    assert cols.columns == 10
    assert cols.cols["queue_lengths"].tolist() == [[10, 11], [12, 13]]
    assert cols.cols["ue_sectors"].tolist() == [[20, 21], [22, 23]]
    assert cols.key.tolist() == [(3 << 32) + 7, (3 << 32) + 8]
    # AND per-UE fields that do not follow each other are refused
    with pytest.raises(ValueError, match="follow each other"):
        topics.Record(topics.X2, ("queue_length_0", "x", "queue_length_1")).span(
            "queue_length", 2)
