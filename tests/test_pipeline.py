"""ingest_file: skip, conflict, rejections, rows with the warehouse's columns."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pytest

from ingest import lake, pipeline
from ingest.pipeline import file_sha256, ingest_file
from ingest.types import RecordingData, RecordingRejected, TopicArrays
from schemas.topics import GESTURE, MEASURED_CP
from schemas.warehouse import (
    PROCEDURE_DETAILS,
    PROCEDURES,
    REJECTED_RECORDINGS,
    REJECTION_REASONS,
)

T0 = 1_700_000_000_000_000_000


def fake_recording(path: Path, metadata: dict[str, str], n: int = 50) -> RecordingData:
    t = T0 + np.arange(n, dtype=np.int64) * 10_000_000
    vals = {s: np.zeros(n) for s in ("x", "y", "z", "qx", "qy", "qz")}
    vals["qw"] = np.ones(n)
    vals["x"] = np.linspace(0, 0.01, n)
    topic = MEASURED_CP.topic("PSM1")
    g = GESTURE.topic()
    topics = {
        topic: TopicArrays(topic, t, vals),
        g: TopicArrays(g, t[:1], {"gesture": np.array(["G1"], dtype=object)}),
    }
    return RecordingData(str(path), file_sha256(path), metadata, topics, n_messages=n + 1)


@pytest.fixture
def fake_reader(monkeypatch):
    """Reader stand-in: metadata comes from the file's text ("key=value;...")."""
    calls: list[Path] = []

    def read(path: Path, require_task: bool) -> RecordingData:
        calls.append(path)
        text = path.read_text()
        if text.startswith("RAISE:"):
            raise RuntimeError(text[6:])
        if text.startswith("OSERROR"):
            raise OSError("stale NFS handle")
        if text.startswith("WRAPPED"):
            try:
                raise OSError("input/output error")
            except OSError as e:
                raise RecordingRejected(str(path), "unreadable", f"read failed: {e}") from e
        if text == "":
            raise RecordingRejected(str(path), "empty", "the file is empty")
        md = dict(kv.split("=", 1) for kv in text.split(";") if kv)
        if require_task and "task" not in md:
            raise RecordingRejected(str(path), "missing_task", "no task in the metadata")
        return fake_recording(path, md)

    monkeypatch.setattr(pipeline, "_read", read)
    return calls


def write(tmp_path: Path, name: str, text: str) -> Path:
    p = tmp_path / "in" / name
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(text)
    return p


def test_ok_outcome_rows_have_exact_columns(tmp_path, fake_reader):
    src = write(tmp_path, "a.mcap", "procedure_id=p1;task=suturing;operator=B;skill=expert;site=X")
    out = ingest_file(src, tmp_path / "data", known_sha256s=set(), known_procedures={})
    assert out.status == "ok"
    assert out.sha256 == hashlib.sha256(src.read_bytes()).hexdigest()
    assert list(out.procedure_row) == PROCEDURES.column_names
    assert list(out.details_row) == PROCEDURE_DETAILS.column_names
    assert out.rejection_row is None
    row = out.procedure_row
    assert (row["procedure_id"], row["task"], row["operator"], row["skill"]) == (
        "p1", "suturing", "B", "expert")
    assert row["source_sha256"] == out.sha256 and row["status"] == "ok"
    assert row["start_ns"] == T0 and row["end_ns"] == T0 + 49 * 10_000_000
    assert row["n_frames"] == 15  # 490 ms at 30 Hz -> frames 0..14
    assert out.details_row["site"] == "X" and out.details_row["has_annotations"] is True
    assert out.details_row["n_messages"] == 51
    assert out.lake_path == lake.kinematics_path(tmp_path / "data", "suturing", "p1")
    assert lake.read_kinematics(tmp_path / "data", "suturing", "p1").num_rows == 15
    assert lake.stored_sha256(out.lake_path) == out.sha256


def test_same_sha_skipped_without_reading(tmp_path, fake_reader):
    src = write(tmp_path, "a.mcap", "procedure_id=p1;task=suturing")
    sha = file_sha256(src)
    out = ingest_file(src, tmp_path, known_sha256s={sha}, known_procedures={"p1": sha})
    assert out.status == "skipped" and out.procedure_row is None
    assert fake_reader == []  # no work


def test_same_procedure_different_bytes_is_conflict(tmp_path, fake_reader):
    data = tmp_path / "data"
    first = ingest_file(write(tmp_path, "a.mcap", "procedure_id=p1;task=s"), data,
                        known_sha256s=set(), known_procedures={})
    before = first.lake_path.read_bytes()
    src = write(tmp_path, "b.mcap", "procedure_id=p1;task=s;operator=Z")
    out = ingest_file(src, data, known_sha256s={first.sha256},
                      known_procedures={"p1": first.sha256})
    assert out.status == "rejected" and out.reason == "conflict"
    assert list(out.rejection_row) == REJECTED_RECORDINGS.column_names
    assert out.rejection_row["reason"] == "conflict"
    assert out.rejection_row["source_sha256"] == out.sha256
    assert first.sha256 in out.message and "b.mcap" in out.message
    assert first.lake_path.read_bytes() == before  # never silently overwritten
    # Even if the warehouse does not know it (crash before recording), the lake file's own
    # sha256 tag stops an overwrite by different bytes.
    out2 = ingest_file(src, data, known_sha256s=set(), known_procedures={})
    assert out2.reason == "conflict"
    assert first.lake_path.read_bytes() == before


def test_a_lake_file_an_interrupted_run_left_is_replaced_by_other_bytes_with_a_note(
        tmp_path, fake_reader):
    # A run killed after writing a lake file but before recording it; the next run (holding
    # the run lock since orphans_before) gets another recording with that procedure id.
    import os
    import time

    data = tmp_path / "data"
    left = ingest_file(write(tmp_path, "a.mcap", "procedure_id=p1;task=s"), data,
                       known_sha256s=set(), known_procedures={})
    old = time.time() - 3600
    os.utime(left.lake_path, (old, old))
    src = write(tmp_path, "b.mcap", "procedure_id=p1;task=s;operator=Z")
    kept = ingest_file(src, data, known_sha256s=set(), known_procedures={},
                       orphans=pipeline.OrphanRule(time.time(), frozenset({left.sha256})))
    assert kept.reason == "conflict"  # its own recording is in this run: it keeps the file
    out = ingest_file(src, data, known_sha256s=set(), known_procedures={},
                      orphans=pipeline.OrphanRule(time.time()))
    assert out.status == "ok" and lake.stored_sha256(out.lake_path) == out.sha256
    (note,) = [n for n in out.notes if "interrupted run" in n]
    assert left.sha256 in note
    # The same file written during this run (after orphans_before) is a same-run rival: a
    # conflict, never an overwrite.
    before = out.lake_path.read_bytes()
    third = ingest_file(write(tmp_path, "c.mcap", "procedure_id=p1;task=s;operator=Y"), data,
                        known_sha256s=set(), known_procedures={},
                        orphans=pipeline.OrphanRule(time.time() - 60))
    assert third.reason == "conflict" and out.lake_path.read_bytes() == before


def test_a_damaged_lake_file_nothing_refers_to_is_replaced_with_a_note(tmp_path, fake_reader):
    # A lake file the warehouse does not know and that cannot be read (a damaged disk, a
    # copied-in fragment): nothing refers to it, so the recording's kinematics replace it.
    data = tmp_path / "data"
    target = lake.kinematics_path(data, "suturing", "p1")
    target.parent.mkdir(parents=True)
    target.write_bytes(b"PAR1 not a parquet file")
    out = ingest_file(write(tmp_path, "a.mcap", "procedure_id=p1;task=suturing"), data,
                      known_sha256s=set(), known_procedures={})
    assert out.status == "ok"
    assert lake.stored_sha256(target) == out.sha256
    assert lake.read_kinematics(data, "suturing", "p1").num_rows == 15
    [note] = [n for n in out.notes if "damaged lake file" in n]
    assert str(target) in note
    assert str(target) in out.details_row["salvage_note"]


def test_reader_rejection_and_unexpected_exception(tmp_path, fake_reader):
    out = ingest_file(write(tmp_path, "e.mcap", ""), tmp_path, known_sha256s=set(),
                      known_procedures={})
    assert out.status == "rejected" and out.reason == "empty"
    assert out.rejection_row["message"] == "the file is empty"
    out = ingest_file(write(tmp_path, "bug.mcap", "RAISE:index out of range"), tmp_path,
                      known_sha256s=set(), known_procedures={})
    assert out.status == "rejected" and out.reason == "unreadable"
    assert "RuntimeError" in out.message and "index out of range" in out.message
    assert "bug.mcap" in out.message


def test_oserror_while_reading_propagates(tmp_path, fake_reader):
    with pytest.raises(OSError, match="stale NFS"):
        ingest_file(write(tmp_path, "x.mcap", "OSERROR"), tmp_path, known_sha256s=set(),
                    known_procedures={})
    with pytest.raises(OSError, match="input/output error"):
        ingest_file(write(tmp_path, "y.mcap", "WRAPPED"), tmp_path, known_sha256s=set(),
                    known_procedures={})
    with pytest.raises(FileNotFoundError):
        ingest_file(tmp_path / "missing.mcap", tmp_path, known_sha256s=set(),
                    known_procedures={})


def test_a_recording_without_a_task_is_rejected_unless_a_default_task_is_given(tmp_path,
                                                                              fake_reader):
    src = write(tmp_path, "stem_name.mcap", "operator=B")
    out = ingest_file(src, tmp_path / "d", known_sha256s=set(), known_procedures={})
    assert out.status == "rejected" and out.reason == "missing_task"
    out = ingest_file(src, tmp_path / "d", known_sha256s=set(), known_procedures={},
                      default_task="knot_tying")
    assert out.status == "ok"
    assert out.procedure_id == "stem_name"  # no procedure_id in metadata: the file stem
    assert out.task == "knot_tying"
    assert lake.list_procedures(tmp_path / "d", "knot_tying") == ["stem_name"]


def test_a_recording_that_names_its_task_keeps_it_whatever_the_default_task(tmp_path,
                                                                            fake_reader):
    # One --task on a folder of several tasks must not merge them into one model.
    src = write(tmp_path, "a.mcap", "procedure_id=p1;task=suturing")
    out = ingest_file(src, tmp_path / "d", known_sha256s=set(), known_procedures={},
                      default_task="knot_tying")
    assert out.status == "ok" and out.task == "suturing"
    assert out.procedure_row["task"] == "suturing"
    assert any("'suturing' from the recording" in n and "'knot_tying'" in n for n in out.notes)


def test_unknown_skill_kept_null_and_noted(tmp_path, fake_reader):
    src = write(tmp_path, "a.mcap", "procedure_id=p;task=t;skill=wizard")
    out = ingest_file(src, tmp_path, known_sha256s=set(), known_procedures={})
    assert out.procedure_row["skill"] is None
    assert "wizard" in out.details_row["salvage_note"]
    src = write(tmp_path, "b.mcap", "procedure_id=q;task=t;skill=Novice")
    assert ingest_file(src, tmp_path, known_sha256s=set(),
                       known_procedures={}).procedure_row["skill"] == "novice"


def test_traversal_ids_stay_in_lake(tmp_path, fake_reader):
    data = tmp_path / "data"
    src = write(tmp_path, "a.mcap", "procedure_id=../../../x;task=../../etc")
    out = ingest_file(src, data, known_sha256s=set(), known_procedures={})
    assert out.status == "ok"
    assert out.procedure_row["procedure_id"] == "../../../x"  # the id itself is kept
    assert out.lake_path.resolve().is_relative_to((data / "lake").resolve())
    assert sorted(p.name for p in tmp_path.iterdir()) == ["data", "in"]


def loop_over(folder: Path, data: Path, sha: set[str], procs: dict[str, str]) -> list[str]:
    """What a flow does: ingest each file, remember what was done."""
    statuses = []
    for f in sorted(folder.glob("*.mcap")):
        out = ingest_file(f, data, known_sha256s=sha, known_procedures=procs)
        statuses.append(out.status)
        sha.add(out.sha256)
        if out.ingested:
            procs[out.procedure_id] = out.sha256
    return statuses


def test_same_folder_twice_changes_nothing(tmp_path, fake_reader):
    write(tmp_path, "a.mcap", "procedure_id=p1;task=s")
    write(tmp_path, "b.mcap", "procedure_id=p2;task=s")
    write(tmp_path, "c.mcap", "RAISE:boom")
    data = tmp_path / "data"
    sha: set[str] = set()
    procs: dict[str, str] = {}
    assert loop_over(tmp_path / "in", data, sha, procs) == ["ok", "ok", "rejected"]
    snapshot = {p: p.stat().st_mtime_ns for p in data.rglob("*") if p.is_file()}
    n_reads = len(fake_reader)
    assert loop_over(tmp_path / "in", data, sha, procs) == ["skipped"] * 3
    assert len(fake_reader) == n_reads
    assert {p: p.stat().st_mtime_ns for p in data.rglob("*") if p.is_file()} == snapshot


def test_real_recordings_end_to_end(tmp_path):
    from ingest.writer import write_demo
    from tsc.synthetic import simulate_task

    demos = simulate_task("suturing", 2, seed=3)
    folder = tmp_path / "in"
    folder.mkdir()
    for d in demos:
        write_demo(folder / f"{d.procedure_id}.mcap", d)
    data = tmp_path / "data"
    sha: set[str] = set()
    procs: dict[str, str] = {}
    assert loop_over(folder, data, sha, procs) == ["ok", "ok"]
    assert loop_over(folder, data, sha, procs) == ["skipped", "skipped"]
    assert lake.list_procedures(data, "suturing") == sorted(d.procedure_id for d in demos)
    for d in demos:
        tab = lake.read_kinematics(data, "suturing", d.procedure_id)
        # ~ the demo's duration at 30 Hz, both patient arms present
        assert abs(tab.num_rows - d.t_s[-1] * 30) <= 3
        assert tab.column("psm1_x").null_count == 0 and tab.column("psm2_x").null_count == 0


CONFORMANCE = Path(__file__).resolve().parents[2] / "shared" / "fixtures" / "mcap-conformance"


@pytest.mark.skipif(not CONFORMANCE.is_dir(), reason=f"conformance fixtures absent: {CONFORMANCE}")
def test_conformance_files_never_escape_the_loop(tmp_path):
    files = sorted(CONFORMANCE.rglob("*.mcap"))
    assert files
    seen = set()
    for f in files:
        out = ingest_file(f, tmp_path, known_sha256s=set(), known_procedures={},
                          default_task="conformance")
        assert out.status in ("ok", "salvaged", "rejected"), f
        if out.status == "rejected":
            assert out.rejection_row["reason"] in REJECTION_REASONS, (f, out.rejection_row)
            assert out.rejection_row["message"], f
        seen.add(out.status)
    # none of them carries a dVRK pose topic
    assert seen == {"rejected"}


def _demo_streams(seed: int = 5):
    from ingest.writer import demo_metadata, demo_streams
    from tsc.synthetic import simulate_task

    d = simulate_task("suturing", 1, seed=seed)[0]
    return d, demo_metadata(d), demo_streams(d)


def test_nan_and_duplicate_samples_are_ok_and_counted(tmp_path):
    from ingest.writer import write_recording

    d, md, streams = _demo_streams()
    cp = streams[MEASURED_CP.topic("PSM1")]
    cp.values["x"][[10, 20, 30]] = np.nan
    cp.values["qw"][40] = np.inf
    t = cp.log_time_ns.copy()
    t[101:104] = t[100]  # three duplicates of the 100th timestamp
    cp.log_time_ns = t
    src = write_recording(tmp_path / "bad.mcap", md, streams)
    out = ingest_file(src, tmp_path / "data", known_sha256s=set(), known_procedures={})
    assert out.status == "ok"
    assert out.details_row["n_dropped_nonfinite"] == 4
    assert out.details_row["n_duplicate_timestamps"] == 3
    tab = lake.read_kinematics(tmp_path / "data", "suturing", d.procedure_id)
    assert tab.column("psm1_x").null_count == 0
    assert np.isfinite(tab.column("psm1_x").to_numpy()).all()


def test_truncated_is_salvaged_and_garbage_rejected(tmp_path):
    from ingest.writer import write_recording

    d, md, streams = _demo_streams()
    full = write_recording(tmp_path / "full.mcap", md, streams, chunk_size=64 * 1024)
    cut = tmp_path / "in" / "cut.mcap"
    cut.parent.mkdir()
    raw = full.read_bytes()
    cut.write_bytes(raw[: len(raw) // 2])
    (tmp_path / "in" / "junk.mcap").write_bytes(b"this is not an mcap file at all" * 10)
    (tmp_path / "in" / "empty.mcap").write_bytes(b"")
    data = tmp_path / "data"
    got = {f.name: ingest_file(f, data, known_sha256s=set(), known_procedures={})
           for f in sorted((tmp_path / "in").iterdir())}
    assert got["cut.mcap"].status == "salvaged"
    assert got["cut.mcap"].procedure_row["status"] == "salvaged"
    assert got["cut.mcap"].details_row["salvage_note"]
    n_cut = len(lake.read_kinematics(data, "suturing", d.procedure_id))
    assert 0 < n_cut < d.t_s[-1] * 30
    assert got["junk.mcap"].status == "rejected"
    assert got["junk.mcap"].reason == "not_mcap"
    assert got["empty.mcap"].reason == "empty"


def test_concurrent_same_id_different_bytes_one_wins(tmp_path, fake_reader):
    from concurrent.futures import ThreadPoolExecutor

    data = tmp_path / "data"
    files = [write(tmp_path, f"{i}.mcap", f"procedure_id=same;task=t;operator={i}")
             for i in range(6)]
    with ThreadPoolExecutor(6) as ex:
        outs = list(ex.map(lambda f: ingest_file(f, data, known_sha256s=set(),
                                                 known_procedures={}), files))
    ok = [o for o in outs if o.status == "ok"]
    assert len(ok) == 1
    assert all(o.reason == "conflict" for o in outs if o is not ok[0])
    assert lake.stored_sha256(ok[0].lake_path) == ok[0].sha256


def test_race_after_check_is_a_conflict_not_an_overwrite(tmp_path, fake_reader, monkeypatch):
    data = tmp_path / "data"
    other = ingest_file(write(tmp_path, "a.mcap", "procedure_id=p;task=t"), data,
                        known_sha256s=set(), known_procedures={})
    before = other.lake_path.read_bytes()
    real = lake.stored_sha256
    calls = []

    def stale_then_real(path):  # the pre-write check runs before the other writer finished
        calls.append(path)
        return None if len(calls) == 1 else real(path)

    monkeypatch.setattr(lake, "stored_sha256", stale_then_real)
    out = ingest_file(write(tmp_path, "b.mcap", "procedure_id=p;task=t;operator=X"), data,
                      known_sha256s=set(), known_procedures={})
    assert out.reason == "conflict" and other.sha256 in out.message
    assert other.lake_path.read_bytes() == before
