"""The MCAP project's conformance files (../shared/fixtures/mcap-conformance, each .mcap beside
a .json listing its records) all go through the reader: read or rejected with a reason, never
an uncaught exception; what the reader found matches the record listing."""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path

import pytest

from ingest.reader import read_recording, scan_recording
from ingest.types import RecordingRejected
from schemas.warehouse import REJECTION_REASONS

ROOT = Path(__file__).resolve().parents[1] / ".." / "shared" / "fixtures" / "mcap-conformance"
FILES = sorted(ROOT.rglob("*.mcap")) if ROOT.is_dir() else []
needs_fixtures = pytest.mark.skipif(
    not FILES, reason=f"conformance fixtures not found at {ROOT.resolve()}"
)


def _listing(mcap: Path) -> list[dict]:
    spec = mcap.with_suffix(".json")
    records = json.loads(spec.read_text())["records"]
    return [{"type": r["type"], **dict(r["fields"])} for r in records]


def _read_or_reject(path: Path) -> str:
    try:
        recording = read_recording(path)
    except RecordingRejected as e:
        assert e.reason in REJECTION_REASONS, e
        assert e.message
        return e.reason
    assert recording.status in ("ok", "salvaged")
    return recording.status


@needs_fixtures
def test_fixture_folder_is_complete():
    missing = [p.name for p in FILES if not p.with_suffix(".json").exists()]
    assert not missing, f"conformance files without their .json: {missing}"
    assert len(FILES) > 100


@needs_fixtures
@pytest.mark.parametrize("path", FILES, ids=[p.stem for p in FILES])
def test_a_conformance_file_scans_as_its_listing_says_and_is_rejected_for_lacking_poses(path):
    records = _listing(path)
    outcome = _read_or_reject(path)
    # none of these files carries a dVRK pose topic
    assert outcome in ("no_pose_topics", "no_messages")
    scan = scan_recording(path)
    assert scan.damage == [], scan.damage
    want = Counter(int(r["channel_id"]) for r in records if r["type"] == "Message")
    assert scan.message_counts == dict(want)
    assert outcome == ("no_messages" if not want else "no_pose_topics")
    header = next(r for r in records if r["type"] == "Header")
    assert (scan.profile, scan.library) == (header["profile"], header["library"])
    assert scan.metadata_names == [r["name"] for r in records if r["type"] == "Metadata"]
    topics = {int(r["id"]): r["topic"] for r in records if r["type"] == "Channel"}
    assert {cid: ch.topic for cid, ch in scan.channels.items()} == topics
    assert scan.footer and not scan.truncated


def _largest_per_folder() -> list[Path]:
    best: dict[Path, Path] = {}
    for p in FILES:
        if p.parent not in best or p.stat().st_size > best[p.parent].stat().st_size:
            best[p.parent] = p
    return sorted(best.values())


@needs_fixtures
@pytest.mark.parametrize("path", _largest_per_folder(), ids=lambda p: p.stem)
def test_every_truncation_of_a_conformance_file(tmp_path, path):
    """Cut the file at every byte: always read or rejected, never more messages than whole."""
    data = path.read_bytes()
    full = scan_recording(path).n_read
    cut = tmp_path / "cut.mcap"
    for n in range(len(data)):
        cut.write_bytes(data[:n])
        outcome = _read_or_reject(cut)
        assert outcome in REJECTION_REASONS
        if n >= 8:
            assert scan_recording(cut).n_read <= full
