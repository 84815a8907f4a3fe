"""Hostile and damaged input on the pipeline side (issue 10): names from recordings never choose
where a file goes, one unusable procedure never stops its task's training, known bad files are
skipped, a busy data root is refused before Prefect starts, and a folder of mutants ends with
exit 0 and every file accounted for."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from tests.conftest import TEST_RATE_HZ, run_flows, sql_rows

HOSTILE_TASKS = ("../../../../X/ESC", "sut'uring; DROP TABLE procedures;--")


def tree(root: Path, skip: tuple[Path, ...] = ()) -> set[str]:
    """Every file and folder under ``root`` (relative), leaving out the ``skip`` subtrees."""
    out = set()
    for dirpath, dirnames, filenames in os.walk(root):
        here = Path(dirpath)
        dirnames[:] = [d for d in dirnames if here / d not in skip]
        out |= {str((here / n).relative_to(root)) for n in dirnames + filenames}
    return out


def _write_demos(folder: Path, task_as: str, sim_task: str, n: int, seed: int) -> list[Path]:
    from ingest.writer import write_demo
    from tsc.synthetic import simulate_task

    paths = []
    for i, demo in enumerate(simulate_task(sim_task, n, seed=seed)):
        demo.task = task_as
        demo.procedure_id = f"{sim_task}_{seed}_{i}"
        paths.append(write_demo(folder / f"{demo.procedure_id}.mcap", demo, seed=seed + i))
    return paths


@pytest.mark.slow
def test_hostile_task_names_write_nothing_outside_the_data_root(prefect_harness, tmp_path):
    from flows import cli

    recordings = tmp_path / "rec"
    for k, task in enumerate(HOSTILE_TASKS):
        _write_demos(recordings, task, ("suturing", "circle_cutting")[k], 3, seed=20 + 10 * k)
    data = tmp_path / "a" / "b" / "c" / "d" / "data"
    data.parent.mkdir(parents=True)
    before = tree(tmp_path)
    code = cli.main(["run", str(recordings), "--data", str(data), "--rate-hz", str(TEST_RATE_HZ)])
    assert code == cli.EXIT_OK
    assert tree(tmp_path, skip=(data,)) == before  # nothing new outside --data
    assert sorted(r[0] for r in sql_rows(data, "SELECT DISTINCT task FROM procedures")) == \
        sorted(HOSTILE_TASKS)
    models = sql_rows(data, "SELECT task, model_id FROM models WHERE is_current ORDER BY task")
    assert sorted(t for t, _ in models) == sorted(HOSTILE_TASKS)  # both retrained, text kept

    from flows.artifacts import load_model, model_path

    for task, model_id in models:
        path = model_path(data, task, model_id)
        assert path.resolve().is_relative_to((data / "models").resolve())
        assert load_model(path)["task"] == task


# --- one unusable procedure does not stop its task's training --------------------------------


def _poisoned_copy(data: Path, task: str, src_pid: str, new_pid: str, kind: str) -> None:
    """Put a procedure into the lake and the warehouse directly, as an older ingest could have
    left it: a copy of ``src_pid`` with impossible values, NaNs, or three rows."""
    import numpy as np
    import pyarrow as pa

    import warehouse
    from ingest import lake

    table = lake.read_kinematics(data, task, src_pid)
    if kind == "three_rows":
        table = table.slice(0, 3)
    elif kind in ("no_psm2", "no_psm"):  # a recording of other arms (a master's, PSM3)
        drop = ("psm2_",) if kind == "no_psm2" else ("psm1_", "psm2_")
        for i, f in enumerate(table.schema):  # the lake's schema holds every arm: nulls
            if f.name.startswith(drop):
                table = table.set_column(i, f, pa.nulls(table.num_rows, f.type))
    else:
        x = table.column("psm1_x").to_numpy().copy()
        x[5:9] = 5.8e272 if kind == "absurd" else np.nan
        table = table.set_column(table.schema.get_field_index("psm1_x"), "psm1_x", pa.array(x))
    sha = f"{abs(hash(new_pid)):064x}"[-64:]
    lake.write_kinematics(data, task, new_pid, table, source_sha256=sha)
    t_ns = table.column("t_ns").to_numpy()
    with warehouse.writer(data) as con:
        (row,) = con.sql("SELECT * FROM procedures WHERE procedure_id = $p",
                         params={"p": src_pid}).to_arrow_table().to_pylist()
        row.update(procedure_id=new_pid, source_sha256=sha, source_uri=f"/old/{new_pid}.mcap",
                   start_ns=int(t_ns[0]), end_ns=int(t_ns[-1]), n_frames=table.num_rows)
        warehouse.record_procedure(con, row, {"procedure_id": new_pid, "salvage_note": "old"})


def _task_with_old_copies(tmp_path: Path, kinds: dict[str, str]) -> tuple[Path, Path, list]:
    """Three good circle-cutting recordings ingested, then a copy of the first per
    ``kinds`` (new procedure_id -> :func:`_poisoned_copy` kind): (recordings, data, good)."""
    recordings = tmp_path / "rec"
    _write_demos(recordings, "circle_cutting", "circle_cutting", 3, seed=40)
    data = tmp_path / "data"
    assert run_flows([recordings], data, ingest_only=True).ok
    good = [r[0] for r in sql_rows(data, "SELECT procedure_id FROM procedures ORDER BY 1")]
    for pid, kind in kinds.items():
        _poisoned_copy(data, "circle_cutting", good[0], pid, kind)
    return recordings, data, good


@pytest.mark.slow
def test_an_unusable_procedure_is_excluded_and_its_task_still_retrained(prefect_harness,
                                                                        tmp_path):
    from flows.summary import format_summary

    bad = {"old_absurd": "absurd", "old_nan": "nan", "old_short": "three_rows"}
    recordings, data, good = _task_with_old_copies(tmp_path, bad)

    s = run_flows([recordings], data)
    assert s.ok, (s.failed, s.failed_tasks)
    assert s.tasks_retrained == ["circle_cutting"]
    assert sorted(s.excluded) == sorted(bad)
    assert "impossible above 10 m" in s.excluded["old_absurd"]
    assert "non-finite" in s.excluded["old_nan"] and "only 3 rows" in s.excluded["old_short"]
    assert "Excluded from training" in format_summary(s)
    (model_id, n), = sql_rows(data, "SELECT model_id, n_procedures FROM models WHERE is_current")
    assert n == len(good)
    notes = dict(sql_rows(data, "SELECT procedure_id, salvage_note FROM procedure_details "
                          "WHERE procedure_id LIKE 'old_%'"))
    assert all(notes[p].startswith("old; excluded from training: ") for p in bad), notes
    assert sorted(r[0] for r in sql_rows(
        data, "SELECT procedure_id FROM model_procedures WHERE model_id = ? AND role = "
        "'excluded'", [model_id])) == sorted(bad)

    again = run_flows([recordings], data)  # the excluded ones are not "new" every night
    assert again.ok and not again.trained and not again.excluded
    assert dict(sql_rows(data, "SELECT procedure_id, salvage_note FROM procedure_details "
                         "WHERE procedure_id LIKE 'old_%'")) == notes


@pytest.mark.slow
def test_a_procedure_without_the_tasks_arms_is_excluded_not_its_task(prefect_harness,
                                                                      tmp_path):
    # The contract allows recordings of MTML/MTMR/PSM3 only: one must not stop its task.
    recordings, data, good = _task_with_old_copies(
        tmp_path, {"old_master_only": "no_psm", "old_one_arm": "no_psm2"})
    s = run_flows([recordings], data)
    assert s.ok and s.tasks_retrained == ["circle_cutting"], (s.failed, s.failed_tasks)
    assert sorted(s.excluded) == ["old_master_only", "old_one_arm"]
    assert s.excluded["old_master_only"].startswith("no complete PSM1 or PSM2 tool-tip pose")
    assert "of PSM2 (psm2_" in s.excluded["old_one_arm"]
    assert "that 3 of the task's 5 procedures have" in s.excluded["old_one_arm"]
    ((n,),) = sql_rows(data, "SELECT n_procedures FROM models WHERE is_current")
    assert n == len(good)


# --- runs: known bad files, a busy data root ------------------------------------------------


@pytest.mark.slow
def test_files_rejected_before_are_skipped_on_a_rerun(prefect_harness, tmp_path):
    from flows import cli

    recordings = tmp_path / "rec"
    recordings.mkdir()
    (recordings / "empty.mcap").write_bytes(b"")
    (recordings / "notes.mcap").write_text("operator notes, saved with the wrong extension\n")
    data = tmp_path / "data"
    first = run_flows([recordings], data, ingest_only=True)
    assert sorted(r.reason for r in first.rejected) == ["empty", "not_mcap"]
    again = run_flows([recordings], data, ingest_only=True)
    assert again.ok and again.rejected == [] and len(again.skipped_rejected) == 2
    assert sql_rows(data, "SELECT count(*) FROM rejected_recordings") == [(2,)]
    retry = run_flows([recordings], data, ingest_only=True, retry_rejected=True)
    assert len(retry.rejected) == 2 and retry.skipped_rejected == []
    assert cli.main(["run", str(recordings), "--data", str(data), "--ingest-only"]) == cli.EXIT_OK


def test_a_busy_data_root_is_refused_before_prefect_is_started(prefect_harness, cli_env,
                                                               tmp_path):
    import json
    import subprocess
    import sys

    import warehouse
    from flows.nightly import nightly_flow

    recordings = tmp_path / "rec"
    recordings.mkdir()
    data = tmp_path / "data"
    probe = ("import json, sys\nfrom flows import cli\n"
             f"rc = cli.main(['run', {str(recordings)!r}, '--data', {str(data)!r}])\n"
             "print(json.dumps({'prefect_imported': 'prefect' in sys.modules}))\n"
             "sys.exit(rc)\n")
    with warehouse.run_lock(data):
        done = subprocess.run([sys.executable, "-c", probe], env=cli_env, capture_output=True,
                              text=True, timeout=120)
    assert done.returncode == 2, done.stderr
    assert "another tsc-pipeline run" in done.stderr and f"pid {os.getpid()}" in done.stderr
    assert json.loads(done.stdout.splitlines()[-1]) == {"prefect_imported": False}

    from prefect.client.orchestration import get_client
    from prefect.client.schemas.filters import FlowFilter, FlowFilterName

    with get_client(sync_client=True) as client:
        runs = client.read_flow_runs(flow_filter=FlowFilter(name=FlowFilterName(
            any_=[nightly_flow.name])))
    assert [r for r in runs if r.parameters.get("data_root") == str(data)] == []


# --- the acceptance test: good recordings, mutants, junk and hostile metadata --------------


def _mutant(base: bytes, rng, kind: int) -> bytes:
    """Byte-level damage of one recording (seeded): 0 flips, 1 truncation, 2 a zeroed span."""
    if kind == 1:
        return base[: int(rng.integers(1, len(base)))]
    out = bytearray(base)
    if kind == 0:
        for pos in rng.integers(0, len(base), size=int(rng.integers(1, 9))):
            out[pos] ^= int(rng.integers(1, 256))
    else:
        start, width = int(rng.integers(0, len(base))), int(rng.integers(16, 4096))
        out[start:start + width] = bytes(len(out[start:start + width]))
    return bytes(out)


def _short(demo, seconds: float):
    """The first ``seconds`` of a simulated demo (small recordings, quick fits)."""
    import dataclasses

    n = int(seconds * demo.rate_hz)
    return dataclasses.replace(
        demo, t_s=demo.t_s[:n], gesture=demo.gesture[:n], regimes=demo.regimes[:n],
        arms={a: {k: v[:n] for k, v in f.items()} for a, f in demo.arms.items()},
        true_transitions=demo.true_transitions[demo.true_transitions < n],
        loops=[lo for lo in demo.loops if lo[1] < n])


ABSURD = ("huge", "far", "jaw", "far_psm2")


def _absurd(demo, kind: str):
    """Values no robot produces (what an older ingest let into the lake)."""
    arm = demo.arms["PSM1"]
    if kind == "huge":
        arm["position"][100:140] = 5.8e272
    elif kind == "far":
        arm["position"][:, 2] += 2.4e13
    elif kind == "jaw":
        arm["jaw"][:] = 1e9
    else:
        demo.arms["PSM2"]["position"][:, 0] = 2.4e13
    return demo


def _acceptance_folder(recordings: Path, seconds: float = 30.0) -> None:
    """10 good recordings (2 tasks), 40 mutants (36 damaged bytes of small recordings, each
    with its own procedure id, and 4 with impossible values), an empty file, a text file and
    a file with hostile metadata."""
    import numpy as np

    from ingest.writer import example_streams, write_demo, write_recording
    from tsc.synthetic import simulate_task

    def demos(task, n, seed):
        return [_short(d, seconds) for d in simulate_task(task, n, seed=seed)]

    for k, task in enumerate(("suturing", "circle_cutting")):
        for i, demo in enumerate(demos(task, 5, 60 + k)):
            demo.procedure_id = f"{task}_{i}"
            write_demo(recordings / "good" / f"{demo.procedure_id}.mcap", demo, seed=i)
    rng = np.random.default_rng(10)
    (recordings / "mutants").mkdir()
    for n in range(36):
        base = write_recording(
            recordings / "bases" / f"{n}.mcap", {"procedure_id": f"fuzz_{n:02d}", "task": "fuzzed"},
            example_streams(6.0, seed=n), compression=("zstd", "lz4", "none")[n % 3],
            chunk_size=16 * 1024)
        mutant = _mutant(base.read_bytes(), rng, n % 3)
        (recordings / "mutants" / f"m{n:02d}.mcap").write_bytes(mutant)
        base.unlink()
    (recordings / "bases").rmdir()
    for k, kind in enumerate(ABSURD):
        (demo,) = demos(("suturing", "circle_cutting")[k % 2], 1, 90 + k)
        demo.procedure_id = f"absurd_{kind}"
        write_demo(recordings / "mutants" / f"{demo.procedure_id}.mcap", _absurd(demo, kind),
                   seed=k)
    junk = recordings / "junk"
    junk.mkdir()
    (junk / "empty.mcap").write_bytes(b"")
    (junk / "notes.mcap").write_text("operator notes, saved with the wrong extension\n")
    (demo,) = demos("suturing", 1, 99)
    demo.task, demo.procedure_id = HOSTILE_TASKS[0], "../../etc/passwd"
    demo.operator = HOSTILE_TASKS[1]
    write_demo(junk / "hostile.mcap", demo, seed=99)


@pytest.mark.slow
def test_good_recordings_mutants_junk_and_hostile_metadata_end_with_exit_0(
        prefect_harness, tmp_path, capsys):
    from flows import cli
    from ingest.pipeline import file_sha256

    recordings = tmp_path / "rec"
    _acceptance_folder(recordings)
    files = sorted(recordings.rglob("*.mcap"))
    assert len(files) == 10 + 40 + 3
    data = tmp_path / "a" / "b" / "c" / "d" / "data"
    data.parent.mkdir(parents=True)
    before = tree(tmp_path)
    argv = ["run", str(recordings), "--data", str(data), "--rate-hz", str(TEST_RATE_HZ)]
    code = cli.main(argv)
    out = capsys.readouterr().out
    assert code == cli.EXIT_OK, out
    assert tree(tmp_path, skip=(data,)) == before  # nothing written outside --data

    known = {r[0] for r in sql_rows(data, "SELECT source_sha256 FROM procedures UNION ALL "
                                    "SELECT source_sha256 FROM rejected_recordings")}
    assert [f for f in files if file_sha256(f) not in known] == []  # every file accounted for
    current = dict(sql_rows(data, "SELECT task, model_id FROM models WHERE is_current"))
    tasks = {r[0] for r in sql_rows(data, "SELECT task FROM procedures")}
    assert {"suturing", "circle_cutting", HOSTILE_TASKS[0]} <= tasks
    assert set(current) == tasks  # every task with usable recordings is retrained
    trained = {r[0] for r in sql_rows(data, "SELECT procedure_id FROM model_procedures "
                                      "WHERE role = 'trained'")}
    assert {f.stem for f in (recordings / "good").iterdir()} <= trained
    excluded = {r[0] for r in sql_rows(data, "SELECT procedure_id FROM model_procedures "
                                       "WHERE role = 'excluded'")}
    # The impossible values never reach a fit: the ingest drops such samples (rejecting a
    # recording left with too few) and training leaves out what still cannot be used.
    from ingest.lake import read_kinematics

    fitted = sql_rows(data, "SELECT DISTINCT p.procedure_id, p.task FROM procedures p JOIN "
                      "model_procedures mp USING (procedure_id) WHERE mp.role = 'trained'")
    for pid, task in fitted:
        kin = read_kinematics(data, task, pid)
        for arm in ("psm1", "psm2"):
            for s_, limit in (("x", 2.0), ("y", 2.0), ("z", 2.0), ("jaw", np.pi)):
                v = kin.column(f"{arm}_{s_}").to_numpy(zero_copy_only=False)
                v = v[~np.isnan(v)]
                assert not v.size or np.abs(v).max() <= limit, (pid, arm, s_)
    noted = {r[0] for r in sql_rows(data, "SELECT procedure_id FROM procedure_details WHERE "
                                    "contains(salvage_note, 'excluded from training: ')")}
    assert noted == excluded and f"excluded from training      {len(excluded)}" in out
    n_rejected = sql_rows(data, "SELECT count(*) FROM rejected_recordings")[0][0]
    assert sql_rows(data, "SELECT count(*) FROM rejected_recordings WHERE reason IS NULL OR "
                    "message IS NULL OR message = ''") == [(0,)]

    n_models = sql_rows(data, "SELECT count(*) FROM models")
    assert cli.main(argv) == cli.EXIT_OK  # a second run: nothing new, nothing published
    again = capsys.readouterr().out
    assert "tasks retrained             none" in again
    assert f"skipped (already rejected)  {n_rejected}" in again
    assert sql_rows(data, "SELECT count(*) FROM models") == n_models
    assert dict(sql_rows(data, "SELECT task, model_id FROM models WHERE is_current")) == current
