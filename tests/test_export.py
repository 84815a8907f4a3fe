"""Foxglove export: original records unchanged, new channels valid for Foxglove."""

from __future__ import annotations

import json
from pathlib import Path

import jsonschema
import pytest
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer
from mcap_ros2._dynamic import serialize_dynamic

from reports.export import (
    ExportError,
    SegmentMark,
    TransitionMark,
    pose_frame_ids,
    write_export,
)
from schemas import foxglove as fg
from schemas.topics import (
    CDR_ENCODING,
    MEASURED_CP,
    PROCEDURE_METADATA_NAME,
    PROFILE,
    ROS2MSG_DEFINITIONS,
    ROS2MSG_SCHEMA_ENCODING,
)

T0 = 1_735_689_600_000_000_000
POSE = MEASURED_CP.ros_type


def _pose_bytes(enc, t_ns: int, frame: str, x: float) -> bytes:
    sec, nsec = divmod(t_ns, 1_000_000_000)
    return enc({
        "header": {"stamp": {"sec": sec, "nanosec": nsec}, "frame_id": frame},
        "pose": {"position": {"x": x, "y": 0.0, "z": 0.1},
                 "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}},
    })


def _write_source(path: Path, *, truncate: bool = False) -> None:
    enc = serialize_dynamic(POSE, ROS2MSG_DEFINITIONS[POSE])[POSE]
    with open(path, "wb") as fh:
        w = Writer(fh, compression=CompressionType.LZ4, chunk_size=2048)
        w.start(profile=PROFILE, library="test-recorder 1.0")
        sid = w.register_schema(POSE, ROS2MSG_SCHEMA_ENCODING, ROS2MSG_DEFINITIONS[POSE].encode())
        ch1 = w.register_channel(MEASURED_CP.topic("PSM1"), CDR_ENCODING, sid, {"qos": "x"})
        ch2 = w.register_channel(MEASURED_CP.topic("PSM2"), CDR_ENCODING, sid)
        raw = w.register_channel("/camera/raw", "application/octet-stream", 0)
        w.add_metadata(PROCEDURE_METADATA_NAME, {"procedure_id": "p1", "task": "suturing"})
        for i in range(300):
            t = T0 + i * 10_000_000
            # out-of-order log times and publish_time != log_time must survive the copy
            if i % 50 == 7:
                t -= 25_000_000
            w.add_message(ch1, t, _pose_bytes(enc, t, "PSM1_base", i * 1e-3), t - 5, i)
            w.add_message(ch2, t + 3, _pose_bytes(enc, t, "PSM2_base", -i * 1e-3), t, 1000 + i)
            if i % 30 == 0:
                w.add_message(raw, t + 7, bytes([i % 256]) * 17, t + 7, 0)
        w.add_attachment(T0, T0 + 1, "calib.yaml", "application/yaml", b"fx: 1\n")
        w.add_metadata("extra", {"k": "v"})
        w.finish()
    if truncate:
        data = path.read_bytes()
        path.write_bytes(data[: len(data) // 2])


def _read_all(path: Path):
    with open(path, "rb") as fh:
        r = make_reader(fh)
        msgs = [(s, c, m) for s, c, m in r.iter_messages(log_time_order=False)]
        meta = [(m.name, dict(m.metadata)) for m in r.iter_metadata()]
        atts = [(a.name, a.media_type, a.data, a.log_time, a.create_time)
                for a in r.iter_attachments()]
        header = r.get_header()
    return msgs, meta, atts, header


SEGMENTS = [
    SegmentMark(0, T0, T0 + 1_000_000_000, None, 4, 1.0),
    SegmentMark(1, T0 + 1_000_000_000, T0 + 2_000_000_000, 4, 2, 1.0),
    SegmentMark(2, T0 + 2_000_000_000, T0 + 3_000_000_000, 2, None, 1.0),
]
TRANSITIONS = [
    TransitionMark(T0 + 1_000_000_000, 4, frame=30, t_s=1.0,
                   positions={"PSM1": (0.1, 0.0, 0.1), "PSM2": (-0.1, 0.0, 0.1)}),
    TransitionMark(T0 + 2_000_000_000, 2, frame=60, t_s=2.0,
                   positions={"PSM1": (0.2, 0.0, 0.1), "PSM2": (float("nan"), 0.0, 0.1)}),
    TransitionMark(T0 + 1_500_000_000, None, frame=45, status="pruned",
                   positions={"PSM1": (0.0, 0.0, 0.0)}),
]


def test_export_copies_every_original_record_and_adds_foxglove_channels(tmp_path: Path):
    src, dst = tmp_path / "rec.mcap", tmp_path / "out" / "export.mcap"
    dst.parent.mkdir()
    _write_source(src)
    summary = write_export(src, dst, SEGMENTS, TRANSITIONS, model_id="m-1")
    assert summary.source_note == ""
    assert summary.n_segment_logs == 3
    assert summary.n_transition_updates == 2  # the pruned transition is not shown

    orig, orig_meta, orig_att, orig_header = _read_all(src)
    got, meta, att, header = _read_all(dst)
    key = lambda scm, ch, m: (  # noqa: E731
        ch.topic, ch.message_encoding, dict(ch.metadata), scm.name if scm else None,
        scm.data if scm else None, m.log_time, m.publish_time, m.sequence, m.data,
    )
    copied = [key(*x) for x in got if not x[1].topic.startswith("/tsc/")]
    assert sorted(copied) == sorted(key(*x) for x in orig)
    assert len(copied) == summary.n_messages_copied == 300 * 2 + 10
    assert meta == orig_meta and att == orig_att
    assert header.profile == orig_header.profile and header.library == orig_header.library
    assert not list(dst.parent.glob(".*tmp*")), "temporary file left behind"

    logs = [(s, c, m) for s, c, m in got if c.topic == fg.TSC_SEGMENTS_TOPIC]
    scenes = [(s, c, m) for s, c, m in got if c.topic == fg.TSC_TRANSITIONS_TOPIC]
    assert len(logs) == 3 and len(scenes) == 2
    for scm, ch, m in logs:
        assert scm.name == "foxglove.Log" and scm.encoding == "jsonschema"
        assert ch.message_encoding == "json"
        msg = json.loads(m.data)
        jsonschema.validate(msg, json.loads(scm.data))
        assert set(msg) == set(fg.LOG_FIELDS)
        assert msg["timestamp"]["sec"] * 10**9 + msg["timestamp"]["nsec"] == m.log_time
    assert [json.loads(m.data)["line"] for _, _, m in logs] == [0, 1, 2]
    assert "transition cluster 4" in json.loads(logs[1][2].data)["message"]

    first = json.loads(scenes[0][2].data)
    for scm, ch, m in scenes:
        assert scm.name == "foxglove.SceneUpdate" and ch.message_encoding == "json"
        jsonschema.validate(json.loads(m.data), json.loads(scm.data))
    assert set(first) == set(fg.SCENE_UPDATE_FIELDS)
    ents = {e["id"]: e for e in first["entities"]}
    assert len(ents) == 2
    for e in ents.values():
        assert set(e) == set(fg.SCENE_ENTITY_FIELDS)
        assert set(e["spheres"][0]) == {"pose", "size", "color"}
        assert set(e["spheres"][0]["color"]) == {"r", "g", "b", "a"}
    psm1 = next(e for e in ents.values() if e["frame_id"] == "PSM1_base")
    psm2 = next(e for e in ents.values() if e["frame_id"] == "PSM2_base")
    assert psm1["spheres"][0]["pose"]["position"] == {"x": 0.1, "y": 0.0, "z": 0.1}
    assert psm2["spheres"][0]["pose"]["position"]["x"] == -0.1
    assert psm1["spheres"][0]["color"] == psm2["spheres"][0]["color"]  # same cluster
    # the second update has no PSM2 sphere: its position was NaN
    assert [e["frame_id"] for e in json.loads(scenes[1][2].data)["entities"]] == ["PSM1_base"]
    assert json.loads(scenes[1][2].data)["entities"][0]["spheres"][0]["color"] != \
        psm1["spheres"][0]["color"]


def test_frame_ids_come_from_the_pose_headers(tmp_path: Path):
    src = tmp_path / "rec.mcap"
    _write_source(src)
    assert pose_frame_ids(src, ["PSM1", "PSM2", "PSM3"]) == {
        "PSM1": "PSM1_base", "PSM2": "PSM2_base",
    }


def test_export_of_a_truncated_recording_keeps_what_was_readable(tmp_path: Path):
    src, dst = tmp_path / "cut.mcap", tmp_path / "export.mcap"
    _write_source(src, truncate=True)
    summary = write_export(src, dst, SEGMENTS, TRANSITIONS)
    assert summary.source_note.startswith("source read stopped early")
    assert 0 < summary.n_messages_copied < 610
    got, _, _, _ = _read_all(dst)  # the export itself is a complete, indexed file
    assert sum(c.topic == fg.TSC_SEGMENTS_TOPIC for _, c, _ in got) == 3


def test_export_rejects_bad_inputs_with_the_file_named(tmp_path: Path):
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"this is not an mcap file at all")
    with pytest.raises(ExportError, match="junk.mcap: not a readable MCAP"):
        write_export(junk, tmp_path / "o.mcap", SEGMENTS, [])
    assert not (tmp_path / "o.mcap").exists()
    with pytest.raises(ExportError, match="missing.mcap: original recording not found"):
        write_export(tmp_path / "missing.mcap", tmp_path / "o.mcap", SEGMENTS, [])
    src = tmp_path / "rec.mcap"
    _write_source(src)
    with pytest.raises(ExportError, match="overwrite the original"):
        write_export(src, src, SEGMENTS, [])
    with pytest.raises(ExportError, match="output directory does not exist"):
        write_export(src, tmp_path / "nope" / "o.mcap", SEGMENTS, [])


def test_export_procedure_from_the_warehouse_and_the_cli(tmp_path: Path, capsys):
    from sample_root import sample_root_copy

    import warehouse
    from flows.cli import main
    from reports.export import export_procedure
    from warehouse import reads

    s = sample_root_copy(tmp_path / "data")
    with warehouse.reader(s.data_root) as con:
        pid = reads.segmented_procedures(con, s.model_id)[0]["procedure_id"]
        proc = reads.procedure_row(con, pid)
        segs = reads.model_segments(con, s.model_id, pid)
        kept = [t for t in reads.model_transitions(con, s.model_id, pid)
                if t["status"] == "kept"]
    out = tmp_path / "export.mcap"
    summary = export_procedure(pid, out, s.data_root)
    assert summary.n_segment_logs == len(segs)
    assert summary.n_transition_updates == len(kept)
    orig, orig_meta, _, _ = _read_all(Path(proc["source_uri"]))
    got, meta, _, _ = _read_all(out)
    key = lambda ch, m: (ch.topic, m.log_time, m.data)  # noqa: E731
    assert sorted(key(c, m) for _, c, m in got if not c.topic.startswith("/tsc/")) == \
        sorted(key(c, m) for _, c, m in orig)
    assert meta == orig_meta
    logs = [json.loads(m.data) for _, c, m in got if c.topic == fg.TSC_SEGMENTS_TOPIC]
    assert [log["line"] for log in logs] == list(range(len(segs)))
    assert all(log["file"] == s.model_id for log in logs)
    scenes = [(m.log_time, json.loads(m.data)) for _, c, m in got
              if c.topic == fg.TSC_TRANSITIONS_TOPIC]
    assert [t for t, _ in scenes] == sorted(t["t_ns"] for t in kept)
    frames = {e["frame_id"] for _, sc in scenes for e in sc["entities"]}
    assert frames == {"PSM1_base", "PSM2_base"}  # the pose topics' frames, per arm

    out2 = tmp_path / "cli.mcap"
    assert main(["export", pid, "--out", str(out2), "--data", str(s.data_root)]) == 0
    assert "foxglove.Log" in capsys.readouterr().out and out2.is_file()
    assert main(["export", "nope", "--out", str(out2), "--data", str(s.data_root)]) == 2
    assert "procedure 'nope' is not in the warehouse" in capsys.readouterr().err


def test_an_output_inside_the_pipelines_own_folders_is_refused(tmp_path: Path, capsys):
    from sample_root import sample_root_copy

    from flows.cli import main

    s = sample_root_copy(tmp_path / "data")
    root = Path(s.data_root)
    lake_file = next((root / "lake").rglob("*.parquet"))
    before = lake_file.read_bytes()
    for out in (lake_file, root / "models" / "x.mcap", root / "warehouse.duckdb",
                root / ".run.lock"):
        assert main(["export", "p", "--out", str(out), "--data", str(root)]) == 2
        err = capsys.readouterr().err
        assert str(out) in err and "write it somewhere else" in err
    assert main(["report", "--task", s.task, "--data", str(root), "--out",
                 str(root / "lake" / "report")]) == 2
    assert "inside the data root's lake/ folder" in capsys.readouterr().err
    assert lake_file.read_bytes() == before and not (root / "lake" / "report").exists()
    beside = root / "reports" / "page"  # a folder of the user's inside the data root is fine
    assert main(["report", "--task", s.task, "--data", str(root), "--out", str(beside)]) == 0
    assert (beside / "index.html").is_file()

