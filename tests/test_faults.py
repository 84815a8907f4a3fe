"""Faults: bad recordings never stop a run, transient I/O is retried, a run killed (SIGKILL)
during training or publishing leaves the previous models and the lake readable, and the next
run completes the work."""

from __future__ import annotations

import os
import queue
import shutil
import signal
import subprocess
import sys
import threading
from pathlib import Path

import pytest

from ingest.inbox import find_recordings
from tests.conftest import TEST_RATE_HZ, run_flows, sql_rows

pytestmark = pytest.mark.slow




def _current(data) -> dict[str, str]:
    return dict(sql_rows(data, "SELECT task, model_id FROM models WHERE is_current"))


def _bad_folder(tmp_path: Path, good: Path) -> Path:
    """One good recording and several that must be rejected, each for its own reason."""
    from ingest.writer import demo_metadata, demo_streams, write_recording
    from tsc.synthetic import simulate_task

    folder = tmp_path / "incoming"
    folder.mkdir()
    shutil.copy(good, folder / good.name)
    (folder / "empty.mcap").write_bytes(b"")
    (folder / "text.mcap").write_text("not a recording\n")
    (demo,) = simulate_task("circle_cutting", 1, seed=5)
    meta = demo_metadata(demo)
    del meta["task"]
    write_recording(folder / "no_task.mcap", meta, demo_streams(demo))
    return folder


def test_rejected_recordings_never_stop_the_run(prefect_harness, sim_recordings, tmp_path):
    good = next((sim_recordings / "circle_cutting").glob("*.mcap"))
    folder = _bad_folder(tmp_path, good)
    data = tmp_path / "data"
    s = run_flows([folder], data)
    assert s.ok and s.ingested == [good.stem]
    assert sorted((Path(r.source_uri).name, r.reason) for r in s.rejected) == [
        ("empty.mcap", "empty"), ("no_task.mcap", "missing_task"), ("text.mcap", "not_mcap")]
    assert s.tasks_retrained == ["circle_cutting"]
    assert sql_rows(data, "SELECT count(*) FROM rejected_recordings") == [(3,)]
    # The CLI exits 0: every file was ingested or rejected with a reason.
    from flows import cli

    assert cli.main(["run", str(folder), "--data", str(data), "--rate-hz", "10"]) == 0
    assert sql_rows(data, "SELECT count(*) FROM rejected_recordings") == [(3,)]  # no duplicates


def test_a_file_rejected_for_want_of_a_task_is_read_when_a_later_run_gives_one(
        prefect_harness, sim_recordings, tmp_path):
    # The rejection says "give one with --task": doing so must work, and the file, now used,
    # leaves rejected_recordings.
    good = next((sim_recordings / "circle_cutting").glob("*.mcap"))
    folder = _bad_folder(tmp_path, good)
    data = tmp_path / "data"
    s = run_flows([folder], data, ingest_only=True)
    (no_task,) = [r for r in s.rejected if r.reason == "missing_task"]
    assert "give one with --task" in no_task.message
    s = run_flows([folder], data, ingest_only=True, task="circle_cutting")
    assert len(s.ingested) == 1 and sorted(s.skipped_rejected) == sorted(
        str(folder / n) for n in ("empty.mcap", "text.mcap"))
    assert sql_rows(data, "SELECT task FROM procedures WHERE procedure_id = ?",
                    s.ingested) == [("circle_cutting",)]
    assert sorted(sql_rows(data, "SELECT reason FROM rejected_recordings")) == [
        ("empty",), ("not_mcap",)]


def test_transient_oserror_is_retried(prefect_harness, sim_recordings, tmp_path, monkeypatch):
    from ingest import pipeline

    real = pipeline.ingest_file
    calls: list[str] = []

    def flaky(path, *a, **kw):
        calls.append(Path(path).name)
        if calls.count(Path(path).name) == 1:
            raise OSError(5, "Input/output error (NFS hiccup)")
        return real(path, *a, **kw)

    monkeypatch.setattr(pipeline, "ingest_file", flaky)
    good = next((sim_recordings / "circle_cutting").glob("*.mcap"))
    s = run_flows([good], tmp_path / "data", ingest_only=True)
    assert s.ok and s.ingested == [good.stem]
    assert calls == [good.name, good.name]


def test_persistent_oserror_fails_that_file_not_the_run(prefect_harness, sim_recordings,
                                                        tmp_path, monkeypatch):
    from flows.ingest_flow import INGEST_RETRIES
    from ingest import pipeline

    real = pipeline.ingest_file
    files = sorted((sim_recordings / "circle_cutting").glob("*.mcap"))
    broken = files[0]
    calls: list[str] = []

    def disk_gone(path, *a, **kw):
        calls.append(Path(path).name)
        if Path(path).name == broken.name:
            raise PermissionError(13, "Permission denied", str(path))
        return real(path, *a, **kw)

    monkeypatch.setattr(pipeline, "ingest_file", disk_gone)
    s = run_flows(files, tmp_path / "data", ingest_only=True)
    assert not s.ok
    assert [Path(f.source_uri).name for f in s.failed] == [broken.name]
    assert "Permission denied" in s.failed[0].message
    assert sorted(s.ingested) == sorted(f.stem for f in files[1:])
    assert calls.count(broken.name) == 1 + INGEST_RETRIES
    # The CLI says so with a non-zero status (and the file is retried on the next run).
    from flows import cli

    assert cli.main(["run", *map(str, files), "--data", str(tmp_path / "data"),
                     "--ingest-only", "--rate-hz", "10"]) == cli.EXIT_FILES_FAILED
    assert calls.count(broken.name) == 2 * (1 + INGEST_RETRIES)


def test_a_bug_is_not_retried(prefect_harness, sim_recordings, tmp_path, monkeypatch):
    from ingest import pipeline

    calls = []

    def buggy(path, *a, **kw):
        calls.append(path)
        raise KeyError("a bug, not I/O")

    monkeypatch.setattr(pipeline, "ingest_file", buggy)
    good = next((sim_recordings / "circle_cutting").glob("*.mcap"))
    s = run_flows([good], tmp_path / "data", ingest_only=True)
    assert len(calls) == 1 and [f.reason for f in s.failed] == ["KeyError"]


def test_one_task_failing_to_train_does_not_stop_the_others(prefect_harness, sim_recordings,
                                                            tmp_path, monkeypatch):
    from flows import model_store, training_flow

    real = training_flow._estimator
    monkeypatch.setattr(training_flow, "_estimator",
                        lambda params, columns: _FailsOnFourDemos(real(params, columns)))
    # model files hold only whitelisted classes: let the stand-in be stored like the real one
    monkeypatch.setitem(model_store.model_classes(), model_store.class_name(_FailsOnFourDemos),
                        _FailsOnFourDemos)
    data = tmp_path / "data"
    s = run_flows([sim_recordings], data)
    assert not s.ok
    assert list(s.failed_tasks) == ["suturing"], s.failed_tasks
    assert "singular covariance" in s.failed_tasks["suturing"]
    assert s.tasks_retrained == ["circle_cutting"]
    assert set(_current(data)) == {"circle_cutting"}


class _FailsOnFourDemos:
    """Stands in for TSC: suturing (3 + the salvaged one) fails, circle_cutting (3) fits.
    Module level, so the fitted model is stored in the artifact like the real one."""

    def __init__(self, est):
        self._est = est

    def fit(self, demos, times=None):
        if len(demos) == 4:
            raise FloatingPointError("singular covariance")
        self._est.fit(demos, times=times)
        self.__dict__.update({k: v for k, v in vars(self._est).items() if k.endswith("_")})
        return self


# --- SIGKILL during training and during publishing ------------------------------------------


def _kill_at_marker(cmd, env, marker: str, timeout_s: float = 400) -> str:
    """Start ``cmd``; SIGKILL its process group when ``marker`` appears on its stderr."""
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            text=True, start_new_session=True)
    lines: queue.Queue[str | None] = queue.Queue()

    def pump():
        assert proc.stderr is not None
        for line in proc.stderr:
            lines.put(line)
        lines.put(None)

    threading.Thread(target=pump, daemon=True).start()
    seen = []
    try:
        while True:
            line = lines.get(timeout=timeout_s)
            if line is None:
                raise AssertionError(f"process ended before {marker!r}:\n{''.join(seen)}")
            seen.append(line)
            if marker in line:
                os.killpg(proc.pid, signal.SIGKILL)
                break
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=60)
    assert proc.returncode == -signal.SIGKILL
    return "".join(seen)


def _lake_readable(data: Path) -> int:
    from ingest import features as F
    from ingest import lake

    n = 0
    for task in lake.list_tasks(data):
        for pid in lake.list_procedures(data, task):
            assert lake.read_kinematics(data, task, pid).num_rows > 0
            n += 1
        for pid in lake.list_feature_procedures(data, task):
            assert F.read_features(data, task, pid).X.shape[0] > 0
    return n


def test_killed_run_leaves_previous_models_and_next_run_completes(
        prefect_harness, cli_env, sim_recordings, extra_suturing_recording, tmp_path):
    from flows.artifacts import load_model, model_path
    from flows.training_flow import TEST_SLEEP_ENV as TRAIN_HOOK
    from warehouse import TEST_SLEEP_ENV as PUBLISH_HOOK

    data = tmp_path / "data"
    assert run_flows([sim_recordings], data).ok
    before = _current(data)
    n_models = sql_rows(data, "SELECT count(*) FROM models")
    cmd = [sys.executable, "-m", "flows.cli", "run", str(sim_recordings),
           str(extra_suturing_recording), "--data", str(data), "--rate-hz", str(TEST_RATE_HZ)]

    for hook in (TRAIN_HOOK, PUBLISH_HOOK):
        _kill_at_marker(cmd, dict(cli_env, **{hook: "300"}), marker=hook)
        # The previous current models are still current, nothing half-published is visible.
        assert _current(data) == before, hook
        assert sql_rows(data, "SELECT count(*) FROM models") == n_models, hook
        assert sql_rows(data, "SELECT count(*) FROM segments WHERE model_id NOT IN "
                        "(SELECT model_id FROM models)") == [(0,)], hook
        assert _lake_readable(data) == 8, hook  # 7 + the new one, ingested before training
        for task, model_id in before.items():
            load_model(model_path(data, task, model_id))

    done = subprocess.run(cmd, env=cli_env, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    after = _current(data)
    assert after["circle_cutting"] == before["circle_cutting"]
    assert after["suturing"] != before["suturing"]
    assert sql_rows(data, "SELECT n_procedures FROM models WHERE model_id = ?",
              [after["suturing"]]) == [(5,)]
    assert sql_rows(data, "SELECT count(DISTINCT procedure_id) FROM current_segments") == [(8,)]
    load_model(model_path(data, "suturing", after["suturing"]))
    # And once more: nothing new.
    again = subprocess.run(cmd, env=cli_env, capture_output=True, text=True, timeout=600)
    assert again.returncode == 0, again.stderr
    assert "tasks retrained             none" in again.stdout
    assert _current(data) == after


def test_two_new_files_with_one_procedure_id_give_one_procedure_and_a_conflict(
        prefect_harness, tmp_path):
    from ingest import lake
    from ingest.writer import write_demo
    from tsc.synthetic import simulate_task

    folder = tmp_path / "incoming"
    for i, seed in enumerate((11, 12)):
        (demo,) = simulate_task("circle_cutting", 1, seed=seed)
        demo.procedure_id = "same_id"
        write_demo(folder / f"take{i}.mcap", demo, seed=seed)
    data = tmp_path / "data"
    s = run_flows([folder], data, ingest_only=True)
    assert s.ok and s.ingested == ["same_id"]
    assert [r.reason for r in s.rejected] == ["conflict"]
    ((sha,),) = sql_rows(data, "SELECT source_sha256 FROM procedures")
    # the warehouse row describes the bytes the lake file holds
    assert lake.stored_sha256(lake.kinematics_path(data, "circle_cutting", "same_id")) == sha
    assert sql_rows(data, "SELECT reason FROM rejected_recordings WHERE source_sha256 != ?",
              [sha]) == [("conflict",)]


def test_a_lake_file_a_killed_run_left_gives_way_to_another_recording_of_that_id(
        prefect_harness, tmp_path):
    # Killed after writing the lake file, before recording it; the next night's inbox has
    # another take of that procedure id, not the first one: it must not be blocked forever.
    from ingest import lake
    from ingest.pipeline import ingest_file
    from ingest.writer import write_demo
    from tsc.synthetic import simulate_task

    takes = []
    for i, seed in enumerate((11, 12)):
        (demo,) = simulate_task("circle_cutting", 1, seed=seed)
        demo.procedure_id = "same_id"
        (tmp_path / f"night{i}").mkdir()
        takes.append(tmp_path / f"night{i}" / f"take{i}.mcap")
        write_demo(takes[-1], demo, seed=seed)
    data = tmp_path / "data"
    left = ingest_file(takes[0], data, known_sha256s=set(), known_procedures={},
                       rate_hz=TEST_RATE_HZ)
    os.utime(left.lake_path, (1_700_000_000, 1_700_000_000))
    s = run_flows([takes[1].parent], data, ingest_only=True)
    assert s.ok and s.ingested == ["same_id"] and not s.rejected
    ((sha,),) = sql_rows(data, "SELECT source_sha256 FROM procedures")
    assert sha != left.sha256
    assert lake.stored_sha256(lake.kinematics_path(data, "circle_cutting", "same_id")) == sha
    ((notes,),) = sql_rows(data, "SELECT salvage_note FROM procedure_details")
    assert f"sha256 {left.sha256}) that an interrupted run left" in str(notes)
    # Given again beside a rival, the killed run's own recording keeps its lake file.
    data = tmp_path / "data2"
    left = ingest_file(takes[0], data, known_sha256s=set(), known_procedures={},
                       rate_hz=TEST_RATE_HZ)
    os.utime(left.lake_path, (1_700_000_000, 1_700_000_000))
    s = run_flows([takes[0].parent, takes[1].parent], data, ingest_only=True)
    assert s.ingested == ["same_id"] and [r.reason for r in s.rejected] == ["conflict"]
    assert sql_rows(data, "SELECT source_sha256 FROM procedures") == [(left.sha256,)]


def test_second_concurrent_run_is_refused_naming_the_first(prefect_harness, sim_recordings,
                                                           tmp_path, capsys):
    import warehouse
    from flows import cli

    data = tmp_path / "data"
    with warehouse.run_lock(data):
        code = cli.main(["run", str(sim_recordings), "--data", str(data)])
    assert code == cli.EXIT_RUN_FAILED
    err = capsys.readouterr().err
    assert "another tsc-pipeline run" in err and f"pid {os.getpid()}" in err
    assert not warehouse.warehouse_path(data).exists()  # refused before touching anything


@pytest.mark.parametrize("damage", ["deleted", "truncated", "bit_flipped", "another_models"])
def test_a_lost_or_damaged_current_model_file_is_fitted_again_by_the_next_run(
        prefect_harness, sim_recordings, tmp_path, damage):
    from flows.artifacts import load_model, model_file_problem, model_path

    folder = sim_recordings / "circle_cutting"
    data = tmp_path / "data"
    assert run_flows([folder], data).ok
    (model_id,) = _current(data).values()
    path = model_path(data, "circle_cutting", model_id)
    before = {k: v for k, v in load_model(path).items() if k != "model"}
    if damage == "deleted":
        path.unlink()
    elif damage == "truncated":
        path.write_bytes(path.read_bytes()[:300])
    elif damage == "bit_flipped":  # bytes rotted mid-file: a bad CRC, found only on reading
        good = path.read_bytes()
        i = len(good) // 5
        path.write_bytes(good[:i] + bytes(b ^ 0xFF for b in good[i:i + 64]) + good[i + 64:])
    else:  # a valid model file of another model, copied over it
        other = dict(load_model(path), model_id="circle_cutting-0000000000000000")
        from flows.artifacts import save_model_atomic
        save_model_atomic(path, other)
    assert model_file_problem(data, "circle_cutting", model_id) is not None
    s = run_flows([folder], data)
    assert list(s.model_files_refitted) == ["circle_cutting"]
    assert s.ok and _current(data) == {"circle_cutting": model_id}  # the same model ...
    assert model_file_problem(data, "circle_cutting", model_id) is None  # ... its file again
    after = {k: v for k, v in load_model(path).items() if k != "model"}
    assert after == before
    assert run_flows([folder], data).trained == []  # healed: nothing to do the night after


def test_a_lost_lake_file_is_written_again_from_its_recording_by_the_next_run(
        prefect_harness, sim_recordings, tmp_path):
    from ingest import lake

    folder = sim_recordings / "circle_cutting"
    data = tmp_path / "data"
    assert run_flows([folder], data).ok
    pid, sha = sql_rows(data, "SELECT procedure_id, source_sha256 FROM procedures "
                              "ORDER BY procedure_id LIMIT 1")[0]
    path = lake.kinematics_path(data, "circle_cutting", pid)
    before = lake.read_kinematics(data, "circle_cutting", pid)
    path.unlink()
    # Tonight at another lake rate: the lost file is still written at the rate its task's
    # model was fitted at (the rate is for new recordings).
    s = run_flows([folder], data, rate_hz=2 * TEST_RATE_HZ)
    assert s.ok and s.repaired == [pid] and s.trained == []  # the same model stays current
    assert lake.stored_sha256(path) == sha
    assert lake.read_kinematics(data, "circle_cutting", pid).equals(before)
    assert run_flows([folder], data).repaired == []  # healed


def _suturing_lake(sim_recordings: Path, tmp_path: Path) -> tuple[Path, Path, str, Path]:
    """A data root after a run on the simulated suturing recordings: (their folder, the
    data root, the first procedure's id, its lake file)."""
    from ingest import lake

    folder = sim_recordings / "suturing"
    data = tmp_path / "data"
    assert run_flows([folder], data).ok
    pid = sql_rows(data, "SELECT min(procedure_id) FROM procedures WHERE task = 'suturing'")[0][0]
    return folder, data, pid, lake.kinematics_path(data, "suturing", pid)


def test_a_damaged_lake_file_is_set_aside_its_procedure_left_out_then_written_again(
        prefect_harness, sim_recordings, extra_suturing_recording, tmp_path):
    from ingest import lake

    folder, data, pid, path = _suturing_lake(sim_recordings, tmp_path)
    path.write_bytes(path.read_bytes()[:200])
    # A new suturing recording retrains the task: the damaged file is read and found so.
    s = run_flows([folder, extra_suturing_recording], data)
    assert s.ok and s.tasks_retrained == ["suturing"] and list(s.excluded) == [pid]
    assert "lake file is damaged" in s.excluded[pid] and str(path) in s.excluded[pid]
    (aside,) = path.parent.glob("kinematics.parquet.damaged-*")
    assert aside.read_bytes() and not path.exists()  # kept for a look, out of the lake
    # The next run writes it again from its recording and refits the task with it.
    s = run_flows([folder, extra_suturing_recording], data)
    assert s.ok and s.repaired == [pid] and s.tasks_retrained == ["suturing"]
    assert not s.excluded and lake.read_kinematics(data, "suturing", pid).num_rows > 0


def test_a_lost_lake_file_without_its_recording_leaves_that_procedure_out_not_the_task(
        prefect_harness, sim_recordings, extra_suturing_recording, tmp_path):
    folder, data, pid, path = _suturing_lake(sim_recordings, tmp_path)
    path.unlink()
    # A night with a new suturing recording but without the lost one's recording.
    s = run_flows([extra_suturing_recording], data)
    assert s.ok and s.tasks_retrained == ["suturing"]
    assert list(s.excluded) == [pid] and "lake file is missing" in s.excluded[pid]
    # Given its recording again, the file is written again and the task refitted with it.
    s = run_flows([folder, extra_suturing_recording], data)
    assert s.ok and s.repaired == [pid] and s.tasks_retrained == ["suturing"]
    (model_id,) = [m for t, m in _current(data).items() if t == "suturing"]
    trained = sql_rows(data, "SELECT procedure_id FROM model_procedures WHERE model_id = ? "
                             "AND role = 'trained'", [model_id])
    assert (pid,) in trained


def test_a_recording_link_that_leads_nowhere_is_reported_and_the_others_ingested(
        prefect_harness, sim_recordings, tmp_path):
    # A lost mount makes every link dangle: the run must say so, not find nothing.

    good = next((sim_recordings / "circle_cutting").glob("*.mcap"))
    folder = tmp_path / "incoming"
    folder.mkdir()
    shutil.copy(good, folder / good.name)
    (folder / "lost.mcap").symlink_to(tmp_path / "mnt" / "gone.mcap")
    inbox = find_recordings([str(folder)])
    assert [f.name for f in inbox.recordings] == [good.name]
    assert inbox.lost_links == [folder / "lost.mcap"]
    s = run_flows([folder], tmp_path / "data")
    assert s.ingested == [good.stem] and not s.ok and s.n_files == 2
    (failed,) = s.failed
    assert failed.source_uri == str(folder / "lost.mcap")
    assert f"a link to {tmp_path / 'mnt' / 'gone.mcap'}, which does not exist" in failed.message


def test_a_linked_site_folder_is_searched_once_and_a_lost_one_is_reported(tmp_path):
    # Sites' folders linked into one inbox: Path.rglob would not enter them.

    site = tmp_path / "mnt" / "site_a"
    (site / "day1").mkdir(parents=True)
    (site / "day1" / "a.mcap").write_bytes(b"")
    (site / "day1" / "loop").symlink_to(site)  # a cycle must not be walked forever
    inbox = tmp_path / "incoming"
    inbox.mkdir()
    (inbox / "b.mcap").write_bytes(b"")
    (inbox / "site_a").symlink_to(site)
    (inbox / "site_a_again").symlink_to(site)
    (inbox / "site_b").symlink_to(tmp_path / "mnt" / "site_b")  # its mount is lost
    (inbox / ".#b.mcap.lock").symlink_to("root@host.123")  # an editor's lock: not ours
    found = find_recordings([str(inbox)])
    assert found.recordings == [inbox / "b.mcap", site / "day1" / "a.mcap"]
    assert found.lost_links == [inbox / "site_b"] and found.unreadable == {}


def test_a_folder_that_cannot_be_read_is_reported_not_silently_skipped(tmp_path, monkeypatch):
    # os.walk drops a folder it cannot list (permissions, a stale mount) unless told.
    import os

    inbox = tmp_path / "incoming"
    (inbox / "site_a").mkdir(parents=True)
    (inbox / "site_b").mkdir()
    (inbox / "site_a" / "a.mcap").write_bytes(b"")
    real_scandir = os.scandir

    def scandir(path="."):
        if Path(path).name == "site_b":
            raise PermissionError(13, "Permission denied", str(path))
        return real_scandir(path)

    monkeypatch.setattr(os, "scandir", scandir)
    found = find_recordings([str(inbox)])
    assert found.recordings == [inbox / "site_a" / "a.mcap"]
    assert found.unreadable == {inbox / "site_b": "Permission denied"}


def test_the_temporary_files_a_killed_run_left_are_removed_by_the_next_run(
        prefect_harness, sim_recordings, tmp_path):
    from flows.summary import format_summary

    folder = sim_recordings / "circle_cutting"
    data = tmp_path / "data"
    assert run_flows([folder], data).ok
    (model_id,) = _current(data).values()
    stray = data / "models" / "circle_cutting" / f".{model_id}.npz.4242.0123456789ab.tmp"
    stray.write_bytes(b"half a model")
    s = run_flows([folder], data)
    assert s.ok and s.swept == [str(stray)] and not stray.exists()
    (row,) = [ln for ln in format_summary(s).splitlines() if ln.startswith("temporary files")]
    assert row.split() == ["temporary", "files", "removed", "1", "(left", "by", "an",
                           "interrupted", "run)"]


def test_a_lost_lake_file_is_written_again_under_the_task_on_record_not_tonights_task(
        prefect_harness, tmp_path):
    from ingest import lake
    from ingest.writer import demo_metadata, demo_streams, write_recording
    from tsc.synthetic import simulate_task

    folder = tmp_path / "incoming"
    folder.mkdir()
    (demo,) = simulate_task("circle_cutting", 1, seed=4)  # the simulator's; filed as knot tying
    meta = demo_metadata(demo)
    del meta["task"]  # a recording that names no task: ingested under --task
    write_recording(folder / "untasked.mcap", meta, demo_streams(demo))
    data = tmp_path / "data"
    assert run_flows([folder], data, task="knot_tying").ok
    pid = meta["procedure_id"]
    for tonight in (None, "other_task"):
        lake.kinematics_path(data, "knot_tying", pid).unlink()
        s = run_flows([folder], data, task=tonight)
        assert s.ok and s.repaired == [pid] and not s.rejected, tonight
        assert sql_rows(data, "SELECT task FROM procedures") == [("knot_tying",)]
        assert lake.kinematics_path(data, "knot_tying", pid).is_file()
        assert s.trained == []  # nothing moved to another task


def test_a_damaged_features_file_neither_stops_the_run_nor_survives_its_tasks_next_fit(
        prefect_harness, sim_recordings, extra_suturing_recording, tmp_path):
    from ingest import lake

    folder, data, pid, _ = _suturing_lake(sim_recordings, tmp_path)
    feats = lake.features_path(data, "suturing", pid)
    feats.write_bytes(feats.read_bytes()[:500])
    s = run_flows([folder, extra_suturing_recording], data)  # the lake views are re-made
    assert s.ok and s.tasks_retrained == ["suturing"] and not s.excluded
    assert lake.read_file(feats).num_rows > 0  # the fit wrote it again
    assert (pid,) in sql_rows(data, "SELECT DISTINCT procedure_id FROM features")
