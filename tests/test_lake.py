"""The Parquet lake: safe paths, atomic writes, readers."""

from __future__ import annotations

import os

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from ingest import lake
from ingest.align import align_recording
from ingest.types import RecordingData, TopicArrays
from schemas.lake import KINEMATICS_FILE, KINEMATICS_SCHEMA, LAKE_DIR
from schemas.topics import MEASURED_CP


def small_table(n: int = 5) -> pa.Table:
    t = 1_000_000_000 + np.arange(n, dtype=np.int64) * 10_000_000
    vals = {s: np.zeros(n) for s in ("x", "y", "z", "qx", "qy", "qz")}
    vals["qw"] = np.ones(n)
    vals["x"] = np.arange(n, dtype=float)
    topic = MEASURED_CP.topic("PSM1")
    recording = RecordingData("mem://x", "a" * 64, {}, {topic: TopicArrays(topic, t, vals)})
    return align_recording(recording, rate_hz=100.0).table


@pytest.mark.parametrize(
    "bad", ["../../etc", "..", ".", ".hidden", "a/b", "a\\b", "/abs", "x\x00y", "ü", "a b"]
)
def test_unsafe_names_are_sanitised_and_stay_inside(tmp_path, bad):
    safe = lake.safe_component(bad)
    assert safe != bad
    assert not safe.startswith(".")
    assert all(c.isalnum() and c.isascii() or c in "._-" for c in safe)
    p = lake.kinematics_path(tmp_path, bad, bad)
    assert p.resolve().is_relative_to((tmp_path / LAKE_DIR).resolve())


def test_traversal_write_does_not_escape(tmp_path):
    data = tmp_path / "data"
    path = lake.write_kinematics(data, "../../etc", "../../../passwd", small_table())
    assert path.resolve().is_relative_to((data / LAKE_DIR).resolve())
    # nothing was created outside the data root
    assert sorted(p.name for p in tmp_path.iterdir()) == ["data"]
    # the original names survive in the file and in the listings
    assert lake.list_tasks(data) == ["../../etc"]
    assert lake.list_procedures(data, "../../etc") == ["../../../passwd"]
    assert lake.read_kinematics(data, "../../etc", "../../../passwd").num_rows == 5


def test_safe_names_unchanged_and_distinct_names_never_collide():
    assert lake.safe_component("Suturing_B001") == "Suturing_B001"
    assert lake.safe_component("proc-1.v2") == "proc-1.v2"
    assert lake.safe_component("a/b") != lake.safe_component("a_b")
    assert lake.safe_component("a/b") != lake.safe_component("a:b")
    with pytest.raises(lake.UnsafePathError):
        lake.safe_component("")


def test_symlink_out_of_lake_refused(tmp_path):
    data = tmp_path / "data"
    outside = tmp_path / "outside"
    outside.mkdir()
    task_dir = data / LAKE_DIR / "kinematics" / "task=t"
    task_dir.mkdir(parents=True)
    os.symlink(outside, task_dir / "procedure_id=p")
    with pytest.raises(lake.UnsafePathError, match="outside the lake"):
        lake.kinematics_path(data, "t", "p")


def test_written_kinematics_read_back_unchanged_and_are_listed_with_their_sha256(tmp_path):
    tab = small_table()
    lake.write_kinematics(tmp_path, "suturing", "p2", tab, source_sha256="b" * 64)
    lake.write_kinematics(tmp_path, "suturing", "p1", tab)
    lake.write_kinematics(tmp_path, "knot_tying", "k1", tab)
    back = lake.read_kinematics(tmp_path, "suturing", "p2")
    assert back.schema.equals(KINEMATICS_SCHEMA, check_metadata=False)
    assert back.equals(tab)
    assert lake.list_procedures(tmp_path, "suturing") == ["p1", "p2"]
    assert lake.list_procedures(tmp_path, "nothing") == []
    assert lake.list_tasks(tmp_path) == ["knot_tying", "suturing"]
    assert lake.stored_sha256(lake.kinematics_path(tmp_path, "suturing", "p2")) == "b" * 64
    assert lake.stored_sha256(lake.kinematics_path(tmp_path, "suturing", "p1")) is None
    path = lake.kinematics_path(tmp_path, "suturing", "p1")
    assert path.name == KINEMATICS_FILE
    assert pq.ParquetFile(path).metadata.row_group(0).column(0).compression == "ZSTD"


def test_reading_some_columns_gives_them_as_the_full_read_does_and_names_a_wrong_one(tmp_path):
    tab = small_table()
    lake.write_kinematics(tmp_path, "suturing", "p1", tab)
    some = lake.read_kinematics(tmp_path, "suturing", "p1", columns=("gesture", "t_ns"))
    assert some.column_names == ["gesture", "t_ns"]
    assert some.equals(tab.select(["gesture", "t_ns"]))
    with pytest.raises(ValueError, match=r"p1.*kinematics.parquet: no kinematics column.*'x_y'"):
        lake.read_kinematics(tmp_path, "suturing", "p1", columns=("t_ns", "x_y"))


def test_a_lake_file_reads_as_the_dataset_reader_reads_it_without_partition_columns(tmp_path):
    tab = small_table()
    path = lake.write_kinematics(tmp_path, "suturing", "p1", tab)
    assert "task=suturing" in str(path)  # a Hive folder: the dataset reader adds its columns
    whole = lake.read_file(path)
    reference = pq.read_table(path)
    assert whole.equals(reference.select(tab.column_names))
    assert whole.schema.metadata == reference.schema.metadata  # the sha256 / id tags
    assert lake.read_file(path, ["t_ns", "gesture"]).equals(tab.select(["t_ns", "gesture"]))


def test_a_damaged_lake_file_keeps_its_error_type_and_names_the_file(tmp_path):
    path = lake.write_kinematics(tmp_path, "suturing", "p1", small_table())
    path.write_bytes(path.read_bytes()[:100])
    with pytest.raises(pa.ArrowInvalid, match=rf"^{path}: .*magic bytes"):
        lake.read_file(path)
    assert issubclass(pa.ArrowInvalid, lake.READ_ERRORS)  # what evaluate and report leave out
    with pytest.raises(FileNotFoundError, match="nothing.parquet"):
        lake.read_file(tmp_path / "nothing.parquet")


def test_a_read_error_whose_type_needs_more_than_a_message_is_still_named(tmp_path, monkeypatch):
    path = lake.write_kinematics(tmp_path, "suturing", "p1", small_table())

    def undecodable(_path):
        raise UnicodeDecodeError("utf-8", b"\xff", 0, 1, "invalid start byte")

    monkeypatch.setattr(lake.pq, "ParquetFile", undecodable)
    with pytest.raises(ValueError, match=rf"^{path}: 'utf-8' codec can't decode"):
        lake.read_file(path)


def test_read_missing_names_the_path(tmp_path):
    with pytest.raises(FileNotFoundError, match="procedure_id='nope'"):
        lake.read_kinematics(tmp_path, "suturing", "nope")


def test_a_table_not_matching_the_kinematics_schema_is_refused(tmp_path):
    with pytest.raises(ValueError, match="KINEMATICS_SCHEMA"):
        lake.write_kinematics(tmp_path, "t", "p", pa.table({"a": [1]}))


def test_atomic_write_leaves_no_partial_file_when_writing_raises(tmp_path, monkeypatch):
    target = lake.kinematics_path(tmp_path, "t", "p")
    lake.write_kinematics(tmp_path, "t", "p", small_table(5))
    before = target.read_bytes()

    real_write = pq.write_table

    def half_then_crash(table, where, **kw):
        real_write(table, where, **kw)  # bytes hit the temp file...
        raise OSError("disk full")  # ...then the write fails

    monkeypatch.setattr(lake.pq, "write_table", half_then_crash)
    with pytest.raises(OSError, match="disk full"):
        lake.write_kinematics(tmp_path, "t", "p", small_table(9))
    # The old file is intact and no temp file is left behind.
    assert target.read_bytes() == before
    assert sorted(p.name for p in target.parent.iterdir()) == [KINEMATICS_FILE]

    # A first write that fails leaves nothing under the real name.
    fresh = lake.kinematics_path(tmp_path, "t", "q")
    with pytest.raises(OSError):
        lake.write_kinematics(tmp_path, "t", "q", small_table(9))
    assert not fresh.exists()
    assert list(fresh.parent.iterdir()) == []


def test_atomic_write_interrupt_also_cleans_up(tmp_path, monkeypatch):
    def interrupted(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(lake.pq, "write_table", interrupted)
    with pytest.raises(KeyboardInterrupt):
        lake.atomic_write_table(pa.table({"a": [1]}), tmp_path / "f.parquet")
    assert list(tmp_path.iterdir()) == []


def test_exclusive_write_refuses_existing_file(tmp_path):
    lake.write_kinematics(tmp_path, "t", "p", small_table(5), source_sha256="1" * 64,
                          exclusive=True)
    target = lake.kinematics_path(tmp_path, "t", "p")
    before = target.read_bytes()
    with pytest.raises(FileExistsError):
        lake.write_kinematics(tmp_path, "t", "p", small_table(7), source_sha256="2" * 64,
                              exclusive=True)
    assert target.read_bytes() == before
    assert sorted(p.name for p in target.parent.iterdir()) == [KINEMATICS_FILE]
    # the non-exclusive write replaces
    lake.write_kinematics(tmp_path, "t", "p", small_table(7), source_sha256="2" * 64)
    assert lake.stored_sha256(target) == "2" * 64


def test_reading_a_damaged_lake_files_metadata_names_the_file(tmp_path):
    bad = lake.kinematics_path(tmp_path, "suturing", "p1")
    bad.parent.mkdir(parents=True)
    bad.write_bytes(b"PAR1 not a parquet file")
    for read in (lake.stored_sha256, lake.read_metadata):
        with pytest.raises(ValueError, match="Parquet") as info:
            read(bad)
        assert str(bad) in str(info.value)
    with pytest.raises(ValueError) as info:
        lake.list_procedures(tmp_path, "suturing")
    assert str(bad) in str(info.value)
