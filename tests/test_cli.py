"""tsc-pipeline command line: argument handling, errors, serve, query, the command table.
The end-to-end `run`/`demo` paths are in test_flows.py / test_faults.py / test_demo_accuracy.py."""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys

import pytest

from flows import cli


def test_subcommands_of_the_contract_are_registered():
    for name in ("run", "demo", "query", "serve", "import-jigsaws"):
        assert name in cli.COMMANDS
    parser = cli.build_parser()
    args = parser.parse_args(["run", "a", "b", "--data", "d", "--task", "suturing", "--rho",
                              "0.7", "--delta", "2", "--ingest-only", "--runner", "dask",
                              "--dask-address", "tcp://h:1", "--rate-hz", "20"])
    assert args.paths == ["a", "b"] and args.data == "d" and args.task == "suturing"
    assert (args.rho, args.delta, args.ingest_only) == (0.7, 2.0, True)
    assert (args.runner, args.dask_address, args.rate_hz) == ("dask", "tcp://h:1", 20.0)
    assert args.model_rate_hz is None  # the pipeline's default, 10 Hz
    for cmd in (["run", "a"], ["demo"], ["serve", "a"]):
        assert parser.parse_args([*cmd, "--model-rate-hz", "5"]).model_rate_hz == 5.0
    q = parser.parse_args(["query", "SELECT 1", "--format", "json"])
    assert q.sql == "SELECT 1" and q.format == "json"


def test_register_adds_a_command(capsys):
    def add(p: argparse.ArgumentParser) -> None:
        p.add_argument("--n", type=int, default=1)

    def run(args: argparse.Namespace) -> int:
        print(f"hello {args.n}")
        return 0

    cli.register(cli.Command("hello-test", "say hello", add, run))
    try:
        assert cli.main(["hello-test", "--n", "3"]) == 0
        assert capsys.readouterr().out.strip() == "hello 3"
    finally:
        del cli.COMMANDS["hello-test"]


def test_broken_plugin_does_not_break_other_commands(monkeypatch, tmp_path, capsys):
    monkeypatch.setitem(cli.PLUGINS, "nope", "no_such_module_xyz:command")
    assert cli.main(["query", "SELECT 1", "--data", str(tmp_path)]) == cli.EXIT_RUN_FAILED
    err = capsys.readouterr().err
    assert "no warehouse at" in err  # the query's own error, not an import crash


def test_run_missing_path_fails_naming_it(tmp_path, capsys):
    missing = tmp_path / "nowhere"
    assert cli.main(["run", str(missing), "--data", str(tmp_path / "d")]) == cli.EXIT_RUN_FAILED
    assert f"no such file or folder: {missing}" in capsys.readouterr().err


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--dask-address", "tcp://x:1"], "--dask-address needs --runner dask"),
        (["--rho", "1.5"], "--rho must be in (0, 1]"),
        (["--delta", "-1"], "--delta must be >= 0"),
        (["--rate-hz", "0"], "--rate-hz must be > 0"),
        (["--model-rate-hz", "-5"], "--model-rate-hz must be > 0"),
        (["--task", "Not A Task"], "--task must be lower snake case (e.g. knot_tying), got "
                                   "'Not A Task'"),
    ],
)
def test_run_rejects_bad_options(tmp_path, capsys, extra, message):
    code = cli.main(["run", str(tmp_path), "--data", str(tmp_path / "d"), *extra])
    assert code == cli.EXIT_RUN_FAILED
    assert message in capsys.readouterr().err


def test_serve_without_api_url_explains_and_fails(monkeypatch, tmp_path, capsys):
    monkeypatch.delenv("PREFECT_API_URL", raising=False)
    code = cli.main(["serve", "--cron", "0 3 * * *", str(tmp_path), "--data", str(tmp_path)])
    assert code != 0
    err = capsys.readouterr().err
    assert "prefect server start" in err and "PREFECT_API_URL" in err
    assert "0 3 * * * " in err and "tsc-pipeline run" in err  # the system-cron alternative


def test_serves_advice_repeats_every_option_given_so_copying_it_runs_what_was_asked(
        monkeypatch, tmp_path, capsys):
    monkeypatch.delenv("PREFECT_API_URL", raising=False)
    data, rec = tmp_path / "my data", tmp_path / "rec"
    assert cli.main(["serve", str(rec), "--data", str(data), "--rho", "0.5", "--name",
                     "nightly-a"]) == cli.EXIT_RUN_FAILED
    err = capsys.readouterr().err
    quoted = f"'{data}'"  # a path with a space, quoted for the shell
    assert (f"tsc-pipeline serve --cron '0 2 * * *' {rec} --data {quoted} --rho 0.5 --name "
            "nightly-a") in err
    assert f"&& tsc-pipeline run {rec} --data {quoted} --rho 0.5\n" in err  # no --name


def test_serve_refuses_a_cron_prefect_cannot_schedule(monkeypatch, tmp_path, capsys):
    monkeypatch.delenv("PREFECT_API_URL", raising=False)
    assert cli.main(["serve", str(tmp_path), "--cron", "bogus cron"]) == cli.EXIT_RUN_FAILED
    err = capsys.readouterr().err
    assert '--cron "bogus cron" is not a cron schedule Prefect can run' in err
    assert "crontab" not in err  # no advice built on it


def test_query_without_warehouse_names_it(tmp_path, capsys):
    assert cli.main(["query", "SELECT 1", "--data", str(tmp_path)]) == cli.EXIT_RUN_FAILED
    assert f"no warehouse at {tmp_path.resolve()}" in capsys.readouterr().err


def test_query_formats_and_bad_sql(tmp_path, capsys):
    import warehouse

    with warehouse.writer(tmp_path):
        pass  # creates the schema
    assert cli.main(["query", "SELECT 1 AS a, 'x' AS b", "--data", str(tmp_path),
                     "--format", "json"]) == 0
    assert json.loads(capsys.readouterr().out) == [{"a": 1, "b": "x"}]
    assert cli.main(["query", "SELECT count(*) AS n FROM procedures", "--data", str(tmp_path),
                     "--format", "csv"]) == 0
    assert capsys.readouterr().out.split() == ["n", "0"]
    assert cli.main(["query", "SELECT * FROM no_such_table", "--data", str(tmp_path)]) == 2
    assert "no_such_table" in capsys.readouterr().err
    # read-only: writes are refused, saying so
    assert cli.main(["query", "DELETE FROM procedures", "--data", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "DELETE statements are not allowed" in err and "read-only" in err


def test_default_data_root_from_env(monkeypatch):
    monkeypatch.setenv("TSC_DATA", "/some/where")
    assert cli.default_data_root() == "/some/where"
    monkeypatch.delenv("TSC_DATA")
    assert cli.default_data_root() == "data"


def test_python_dash_m_entry_point(tmp_path):
    env = dict(os.environ, PYTHONPATH=os.getcwd())
    out = subprocess.run([sys.executable, "-m", "flows.cli", "--help"], capture_output=True,
                         text=True, env=env, timeout=120)
    assert out.returncode == 0, out.stderr
    for name in ("run", "demo", "query", "serve", "import-jigsaws"):
        assert name in out.stdout
    bad = subprocess.run([sys.executable, "-m", "flows.cli", "query", "SELECT 1", "--data",
                          str(tmp_path)], capture_output=True, text=True, env=env, timeout=120)
    assert bad.returncode == 2 and "no warehouse" in bad.stderr


@pytest.mark.slow
def test_serve_registers_a_cron_deployment_and_runs_it(cli_env, sim_recordings, tmp_path):
    """With a Prefect server (here the test harness), `serve` creates the nightly deployment
    with the cron schedule and its parameters, and a run of that deployment (what the
    schedule creates at 03:15) is executed by the serving process: the recordings land in the
    warehouse. The serving process is then stopped."""
    import shutil
    import signal
    import time

    from prefect.client.orchestration import get_client
    from prefect.exceptions import ObjectNotFound

    import warehouse
    from flows.cli import DEPLOYMENT_NAME

    incoming = tmp_path / "incoming"
    shutil.copytree(sim_recordings / "suturing", incoming)
    proc = subprocess.Popen(
        [sys.executable, "-m", "flows.cli", "serve", "--cron", "15 3 * * *", str(incoming),
         "--data", str(tmp_path / "data"), "--rho", "0.7"],
        env=cli_env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
        start_new_session=True)
    try:
        deadline = time.monotonic() + 180
        dep = None
        with get_client(sync_client=True) as client:
            while dep is None:
                assert proc.poll() is None, proc.stderr.read() if proc.stderr else ""
                assert time.monotonic() < deadline, "deployment never appeared"
                try:
                    dep = client.read_deployment_by_name(f"tsc-nightly/{DEPLOYMENT_NAME}")
                except ObjectNotFound:  # not there yet; any other error is the test's
                    time.sleep(1)
            crons = [s.schedule.cron for s in dep.schedules]
        assert crons == ["15 3 * * *"]
        assert dep.parameters["paths"] == [str(incoming.resolve())]
        assert dep.parameters["rho"] == 0.7
        assert dep.parameters["data_root"] == str(tmp_path / "data")
        with get_client(sync_client=True) as client:
            run = client.create_flow_run_from_deployment(dep.id)
            while True:
                state = client.read_flow_run(run.id).state
                if state is not None and state.is_final():
                    break
                assert proc.poll() is None, proc.stderr.read() if proc.stderr else ""
                assert time.monotonic() < deadline, f"the deployment's run stayed {state}"
                time.sleep(1)
        assert state.is_completed(), state
        with warehouse.reader(tmp_path / "data") as con:
            tasks = con.execute("SELECT task, count(*) FROM procedures GROUP BY task").fetchall()
            models = con.execute("SELECT params->>'rho' FROM models WHERE is_current").fetchall()
        assert tasks == [("suturing", 3)]  # the fixture's three suturing procedures
        assert models == [("0.7",)]
    finally:
        os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=30)


def test_import_jigsaws_converts_a_release_and_says_what_a_wrong_folder_lacks(tmp_path, capsys):
    from ingest.jigsaws import write_jigsaws_layout
    from tsc.synthetic import simulate_task

    root = tmp_path / "JIGSAWS"
    write_jigsaws_layout(simulate_task("suturing", 2, seed=3), root)
    out = tmp_path / "mcap"
    assert cli.main(["import-jigsaws", str(root), str(out)]) == 0
    assert f"wrote 2 recordings under {out}" in capsys.readouterr().out
    assert len(list(out.rglob("*.mcap"))) == 2
    assert cli.main(["import-jigsaws", str(tmp_path / "nope"), str(out)]) == 2
    assert "is not a folder" in capsys.readouterr().err
    assert cli.main(["import-jigsaws", str(out), str(tmp_path / "o2")]) == 2
    assert "AllGestures" in capsys.readouterr().err  # not a JIGSAWS root: says what it wants


def test_demo_rejects_bad_options_before_writing(tmp_path, capsys):
    assert cli.main(["demo", "--data", str(tmp_path / "d"), "--procedures", "0"]) == 2
    assert "--procedures must be >= 1" in capsys.readouterr().err
    assert cli.main(["demo", "--data", str(tmp_path / "d"), "--rho", "0"]) == 2
    assert not (tmp_path / "d").exists()


def test_query_lists_runs_and_refuses_named_queries_naming_the_problem(tmp_path, capsys):
    import warehouse
    from warehouse.testing import populate

    with warehouse.writer(tmp_path) as con:
        populate(con)
    assert cli.main(["query", "--list"]) == 0
    listing = capsys.readouterr().out
    assert "procedure_timeline --param procedure_id=..." in listing
    assert "unusual_segment_counts" in listing
    # the outlier of the sample warehouse (10 segments where the others have 4)
    assert cli.main(["query", "--named", "unusual_segment_counts", "--data", str(tmp_path),
                     "--format", "json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert [r["procedure_id"] for r in rows] == ["sut_09"]
    assert cli.main(["query", "--named", "procedure_timeline", "--param",
                     "procedure_id=sut_02", "--data", str(tmp_path), "--format", "json"]) == 0
    assert [r["segment_index"] for r in json.loads(capsys.readouterr().out)] == [0, 1, 2, 3]
    # errors name the problem
    assert cli.main(["query", "--named", "procedure_timeline", "--data", str(tmp_path)]) == 2
    assert "needs parameter(s) $procedure_id" in capsys.readouterr().err
    assert cli.main(["query", "--named", "nope", "--data", str(tmp_path)]) == 2
    assert "no named query 'nope'" in capsys.readouterr().err
    assert cli.main(["query", "--data", str(tmp_path)]) == 2
    assert "either SQL or --named" in capsys.readouterr().err


def test_the_demo_shows_each_example_as_the_named_query_command_that_gives_it(tmp_path, capsys):
    import warehouse
    from warehouse.testing import populate

    with warehouse.writer(tmp_path) as con:
        populate(con)
    truth = {pid: {"task": "suturing"} for pid in ("sut_04", "sut_02")}
    truth["knot_01"] = {"task": "knot_tying"}
    cli._print_demo_queries(tmp_path, truth)
    out = capsys.readouterr().out
    for name in ("segments_per_task", "current_models", "rejections_by_reason"):
        assert f"$ tsc-pipeline query --named {name} --data {tmp_path}\n" in out
    timeline = (f"$ tsc-pipeline query --named procedure_timeline --param procedure_id=sut_02 "
                f"--data {tmp_path}\n")
    assert timeline in out  # the first suturing procedure of the truth
    # Each command is followed by its answer: the timeline's four segments.
    answer = out.split(timeline, 1)[1].split("\n-- ", 1)[0]
    assert answer.count("sut_m2") == 4


def test_segment_refuses_a_task_that_is_not_lower_snake_case(tmp_path, capsys):
    code = cli.main(["segment", str(tmp_path / "a.mcap"), "--data", str(tmp_path / "d"),
                     "--task", "Suturing"])
    assert code == cli.EXIT_RUN_FAILED
    assert "--task must be lower snake case (e.g. knot_tying), got 'Suturing'" in \
        capsys.readouterr().err
    assert not (tmp_path / "d").exists()  # refused before anything was written


_TRY_RUN_LOCK = ("import sys\nimport warehouse as wh\ntry:\n    with wh.run_lock(sys.argv[1]):\n"
                 "        pass\nexcept wh.RunLocked as exc:\n    print(exc)\n    sys.exit(3)\n")


def test_run_holds_the_data_roots_run_lock_from_before_prefect_starts(tmp_path, monkeypatch,
                                                                      capsys):
    # Two runs started seconds apart: the second must be refused at once, not after the
    # first has started Prefect (where the flow takes the lock) with a traceback.
    import warehouse
    from flows import nightly
    from flows.summary import RunSummary

    seen = {}

    def run_configured(paths, config):
        probe = subprocess.run([sys.executable, "-c", _TRY_RUN_LOCK, config.data_root],
                               capture_output=True, text=True, timeout=60)
        seen.update(rc=probe.returncode, out=probe.stdout)
        with warehouse.run_lock(config.data_root):  # the flow's own lock passes
            pass
        return RunSummary().finish()

    monkeypatch.setattr(nightly, "run_configured", run_configured)
    data = tmp_path / "d"
    assert cli.main(["run", str(tmp_path), "--data", str(data)]) == 0
    assert seen["rc"] == 3, seen
    assert f"another tsc-pipeline run (pid {os.getpid()}" in seen["out"]
    # Released at the end: another process takes it now.
    after = subprocess.run([sys.executable, "-c", _TRY_RUN_LOCK, str(data)], timeout=60)
    assert after.returncode == 0


def test_output_cut_short_by_the_reader_is_not_an_error(tmp_path):
    # `tsc-pipeline query ... | head`: the pipe closes early; no traceback, exit 0.
    import warehouse
    from warehouse.testing import populate

    with warehouse.writer(tmp_path) as con:
        populate(con)
    script = (f"set -o pipefail; {sys.executable} -m flows.cli query "
              f"'SELECT * FROM range(200000)' --data {tmp_path} | head -n 2")
    done = subprocess.run(["bash", "-c", script], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stderr == ""
    assert len(done.stdout.splitlines()) == 2


def test_a_missing_warehouse_is_an_error_to_fix_not_a_failed_run(tmp_path, capsys):
    assert cli.main(["evaluate", "--task", "suturing", "--data", str(tmp_path)]) == \
        cli.EXIT_RUN_FAILED
    err = capsys.readouterr().err
    assert err.startswith("tsc-pipeline evaluate: error: no warehouse at "), err
