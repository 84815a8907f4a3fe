"""``tsc-pipeline``: the command line (CONTRACT.md section 3). Also ``python -m flows.cli``.

Subcommands are :class:`~flows.commands.Command` entries of one table
(:data:`flows.commands.COMMANDS`). This module registers the pipeline's own (run, demo, query,
serve, import-jigsaws); :mod:`reports.cli` registers the reports' (report, evaluate, segment,
export) when it is imported, which :func:`main` does. To add one elsewhere, write
``add_arguments(parser)`` and ``run(args) -> int`` and register them::

    from flows.commands import Command, register
    register(Command("hello", "say hello", add_args, run))

or, for a package outside this one, add a ``("name", "module:attribute")`` entry to
:data:`PLUGINS`, where the attribute is a :class:`Command`: imported lazily, so a missing or
broken one names itself in an error instead of breaking the other commands.

``tsc-pipeline --help`` imports no Prefect, numpy, pyarrow or scikit-learn: each command
imports what it needs when it runs (``benchmarks/cli_help_time.py`` times it).
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import os
import shlex
import sys
import time
from collections.abc import Iterator, Sequence
from pathlib import Path

from flows import apply_prefect_env_defaults
from flows.commands import (
    COMMANDS,
    EXIT_FILES_FAILED,
    EXIT_OK,
    EXIT_RUN_FAILED,
    CliError,
    Command,
    add_data_option,
    default_data_root,
    register,
)
from flows.commands import data_root as _data_root
from flows.config import ConfigError, PipelineConfig
from flows.defaults import (
    DEFAULT_DELTA,
    DEFAULT_RHO,
    EVALUATE_MAX_PROCEDURES,
    MODEL_RATE_HZ,
    PIPELINE_RATE_HZ,
)
from flows.runners import DEFAULT_RUNNER, RUNNERS
from schemas.warehouse import QUERY_FORMATS

# Before Prefect is imported (its settings are read at import): quiet Prefect's own logging
# on the terminal; our progress lines and the summary say what happens.
apply_prefect_env_defaults({"PREFECT_LOGGING_LEVEL": "WARNING"})

__all__ = [
    "COMMANDS", "EXIT_FILES_FAILED", "EXIT_OK", "EXIT_RUN_FAILED", "PLUGINS", "CliError",
    "Command", "build_parser", "default_data_root", "main", "register",
]

#: Commands of other packages, imported lazily: name -> "module:attribute" naming a
#: :class:`Command`.
PLUGINS: dict[str, str] = {}


# --- shared options ------------------------------------------------------------------------


def _add_run_options(p: argparse.ArgumentParser) -> None:
    add_data_option(p)
    p.add_argument("--task", default=None,
                   help="task for recordings whose metadata names none (lower snake case)")
    p.add_argument("--rho", type=float, default=DEFAULT_RHO,
                   help=f"TSC pruning: keep clusters seen in >= rho of procedures "
                        f"(default {DEFAULT_RHO})")
    p.add_argument("--delta", type=float, default=DEFAULT_DELTA,
                   help=f"TSC loop compaction threshold in standardised feature units "
                        f"(default {DEFAULT_DELTA})")
    p.add_argument("--ingest-only", action="store_true",
                   help="stop after the lake and the procedures/rejected_recordings tables")
    p.add_argument("--rate-hz", type=float, default=None,
                   help="common clock rate of the aligned kinematics, Hz "
                        f"(default {PIPELINE_RATE_HZ:g})")
    p.add_argument("--model-rate-hz", type=float, default=None,
                   help="rate of the rows TSC works on, Hz: every round(rate-hz / model-rate-hz)"
                        f"-th kinematics row (default {MODEL_RATE_HZ:g})")
    p.add_argument("--runner", choices=RUNNERS, default=DEFAULT_RUNNER,
                   help="task runner: threads (default) or dask")
    p.add_argument("--dask-address", default=None, metavar="ADDR",
                   help="scheduler of an existing Dask cluster (with --runner dask)")
    p.add_argument("--workers", type=int, default=None,
                   help="parallel tasks for the local runner (default: number of cores)")
    p.add_argument("--retry-rejected", action="store_true",
                   help="read files rejected by an earlier run again (e.g. after an upgrade); "
                        "by default they are skipped")
    p.add_argument("--no-evaluate", dest="evaluate", action="store_false",
                   help="do not score newly published models against the annotated "
                        "procedures (by default each is, as `evaluate` does, and stored)")
    p.add_argument("--evaluate-max", type=int, default=EVALUATE_MAX_PROCEDURES, metavar="N",
                   help="score a new model on at most N annotated procedures, a stable sample "
                        f"(default {EVALUATE_MAX_PROCEDURES}; 0: every one, as `evaluate`)")
    p.add_argument("--stability-refits", type=int, default=0, metavar="N",
                   help="refit each newly published model N times with other random states "
                        "and store its kept clusters' stability, as `stability` does "
                        "(default 0: not assessed; each refit costs one fit of the task)")


#: Commands that take the data root's run lock: refused at once on a busy data root.
@contextlib.contextmanager
def _claimed(data_root: Path) -> Iterator[None]:
    """The data root's run lock for the whole command (``warehouse.claim_run_lock``), taken
    before Prefect is imported or started: a second run is refused at once, naming the
    first, even while the first is still starting."""
    from warehouse.locks import RunLocked, claim_run_lock

    try:
        with claim_run_lock(data_root):
            yield
    except RunLocked as exc:
        raise CliError(str(exc)) from None


def _pipeline_config(args: argparse.Namespace) -> PipelineConfig:
    """The run's options, validated once (an option out of range is a :class:`CliError`)."""
    try:
        return PipelineConfig(
            data_root=str(_data_root(args)), task=args.task, rho=args.rho, delta=args.delta,
            ingest_only=args.ingest_only, rate_hz=args.rate_hz, runner=args.runner,
            dask_address=args.dask_address, workers=args.workers,
            model_rate_hz=args.model_rate_hz, retry_rejected=args.retry_rejected,
            evaluate=args.evaluate, evaluate_max=args.evaluate_max or None,
            stability_refits=args.stability_refits,
        )
    except ConfigError as exc:
        raise CliError(f"--{exc.option.replace('_', '-')} {exc.problem}") from None


# --- run -----------------------------------------------------------------------------------


def _run_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("paths", nargs="+", metavar="PATH", help="*.mcap files or folders (recursive)")
    _add_run_options(p)


def cmd_run(args: argparse.Namespace) -> int:
    """Ingest, build features, retrain changed tasks, publish, print the summary."""
    from flows.summary import format_summary, set_progress

    missing = [p for p in args.paths if not Path(p).exists()]
    if missing:
        raise CliError("no such file or folder: " + ", ".join(missing))
    set_progress(True)
    config = _pipeline_config(args)
    with _claimed(Path(config.data_root)):
        from flows.nightly import run_configured  # imports (and so starts) Prefect

        summary = run_configured([str(p) for p in args.paths], config)
    summary.command_s = time.monotonic() - args.started
    print(format_summary(summary))
    return EXIT_OK if summary.ok else EXIT_FILES_FAILED


register(Command("run", "ingest recordings, retrain changed tasks, publish models",
                 _run_args, cmd_run))


# --- demo ----------------------------------------------------------------------------------


def _demo_args(p: argparse.ArgumentParser) -> None:
    _add_run_options(p)
    p.add_argument("--procedures", type=int, default=None,
                   help="synthetic procedures per task (default 9)")


def cmd_demo(args: argparse.Namespace) -> int:
    """Write synthetic recordings for several tasks, run on them, show example queries."""
    from flows.demo import DEFAULT_PROCEDURES, DEMO_TASKS, read_truth, write_demo_recordings
    from flows.summary import format_summary, progress, set_progress

    config = _pipeline_config(args)  # bad options fail before anything is written
    n_per_task = DEFAULT_PROCEDURES if args.procedures is None else args.procedures
    if n_per_task < 1:
        raise CliError(f"--procedures must be >= 1, got {n_per_task}")
    set_progress(True)
    data = _data_root(args)
    incoming = data / "incoming"
    with _claimed(data):
        from flows.nightly import run_configured  # imports (and so starts) Prefect
        from reports.truth import truth_boundary_scores

        progress(f"demo: writing synthetic recordings under {incoming}")
        written = write_demo_recordings(incoming, n_per_task=n_per_task)
        progress(f"demo: {len(written)} files written; running the pipeline on them")
        summary = run_configured([str(incoming)], config)
    summary.command_s = time.monotonic() - args.started
    print(format_summary(summary))
    truth = read_truth(incoming)
    _print_demo_queries(data, truth)
    print("\n-- boundaries found vs the simulator's true transitions (±1 s, tsc.metrics)")
    for task in DEMO_TASKS:
        if task in summary.failed_tasks:
            continue
        prf, n_compared = truth_boundary_scores(data, truth, task)
        p, r = ("n/a" if v != v else f"{v:.2f}" for v in (prf.precision, prf.recall))
        print(f"{task:16s} precision {p}  recall {r}  F1 {prf.f1:.2f}  ({n_compared} procedures)")
    return EXIT_OK if summary.ok else EXIT_FILES_FAILED


def _print_demo_queries(data: Path, truth: dict[str, dict]) -> None:
    """The demo's example queries, each with the command that runs it."""
    from flows.demo import DEMO_QUERIES, DEMO_TASKS, DEMO_TIMELINE_QUERY, first_procedure

    shown = [(title, name, {}) for title, name in DEMO_QUERIES]
    pid = first_procedure(truth, DEMO_TASKS[0])
    if pid is not None:
        shown.insert(2, (f"one {DEMO_TASKS[0]} procedure, segment by segment",
                         DEMO_TIMELINE_QUERY, {"procedure_id": pid}))
    for title, name, params in shown:
        given = "".join(f" --param {k}={v}" for k, v in params.items())
        print(f"\n-- {title}\n$ tsc-pipeline query --named {name}{given} --data {data}")
        print(_named_query_text(data, name, params, "table", 10.0))


register(Command("demo", "write synthetic recordings for several tasks, then run on them",
                 _demo_args, cmd_demo))


# --- query ---------------------------------------------------------------------------------

def _query_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("sql", metavar="SQL", nargs="?",
                   help="read-only SQL (tables of CONTRACT.md section 2)")
    add_data_option(p)
    p.add_argument("--format", choices=QUERY_FORMATS, default="table")
    p.add_argument("--wait", type=float, default=10.0, metavar="S",
                   help="seconds to wait while a run holds the warehouse (default 10)")
    p.add_argument("--named", metavar="NAME",
                   help="run the named query warehouse/queries/NAME.sql instead of SQL")
    p.add_argument("--param", action="append", default=[], metavar="KEY=VALUE",
                   help="a parameter of the named query (e.g. procedure_id=suturing_s0_B001)")
    p.add_argument("--list", action="store_true", help="list the named queries and exit")


def _query_text(data_root: Path, sql: str, fmt: str, wait_s: float = 10.0) -> str:
    import warehouse
    from warehouse.queries import format_table, run_sql

    with warehouse.reader(data_root, wait_s=wait_s) as con:
        return format_table(run_sql(con, sql), fmt)


def _named_query_text(
    data_root: Path, name: str, params: dict[str, str], fmt: str, wait_s: float
) -> str:
    import warehouse
    from warehouse.queries import format_table, run_named_query

    with warehouse.reader(data_root, wait_s=wait_s) as con:
        return format_table(run_named_query(con, name, params), fmt)


def _parse_params(items: list[str]) -> dict[str, str]:
    params: dict[str, str] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise CliError(f"--param {item!r}: expected KEY=VALUE")
        params[key] = value
    return params


def cmd_query(args: argparse.Namespace) -> int:
    """Run read-only SQL (or a named query) on the warehouse and print the result."""
    from warehouse import WarehouseBusy, WarehouseMissing
    from warehouse.queries import QueryError, list_queries, query_description, query_params

    if args.list:
        for name in list_queries():
            params = " ".join(f"--param {p}=..." for p in query_params(name))
            print(f"{name} {params}".rstrip())
            print(f"    {query_description(name)}")
        return EXIT_OK
    if bool(args.sql) == bool(args.named):
        raise CliError("give either SQL or --named NAME (see --list)")
    if args.named and args.named not in list_queries():
        raise CliError(f"no named query {args.named!r}; known: {', '.join(list_queries())}")
    try:
        if args.named:
            text = _named_query_text(_data_root(args), args.named, _parse_params(args.param),
                                     args.format, args.wait)
        else:
            text = _query_text(_data_root(args), args.sql, args.format, args.wait)
    except (QueryError, ValueError, WarehouseBusy, WarehouseMissing) as exc:
        raise CliError(str(exc)) from exc
    print(text)
    return EXIT_OK


register(Command("query", "run read-only SQL on the warehouse", _query_args, cmd_query))


# --- serve ---------------------------------------------------------------------------------

DEFAULT_CRON = "0 2 * * *"
DEPLOYMENT_NAME = "tsc-nightly"


def _serve_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("paths", nargs="+", metavar="PATH", help="folders to ingest each night")
    p.add_argument("--cron", default=DEFAULT_CRON, help=f'schedule (default "{DEFAULT_CRON}")')
    p.add_argument("--name", default=DEPLOYMENT_NAME, help="deployment name")
    _add_run_options(p)


SERVE_NEEDS_SERVER = """\
tsc-pipeline serve: schedules need a Prefect server, and PREFECT_API_URL is not set.
A flow's own ephemeral server (what `tsc-pipeline run` uses) cannot hold a schedule.
Either start one and point at it:
    prefect server start &
    export PREFECT_API_URL=http://127.0.0.1:4200/api
    tsc-pipeline serve {serve_args}
or skip Prefect scheduling and call the run from the system's cron, e.g. (crontab -e):
    {cron} cd {cwd} && tsc-pipeline run {run_args}
"""
#: ``serve``'s own options, which a ``run`` line does not take (each with one value).
_SERVE_ONLY_OPTIONS = ("--cron", "--name")


def _serve_suggestions(args: argparse.Namespace, config: PipelineConfig) -> str:
    """:data:`SERVE_NEEDS_SERVER` with the user's own options, so that copying either line
    serves or runs what was asked (the data root included)."""
    given = list(args.argv[1:])  # after "serve"
    run_args: list[str] = []
    skip = False
    for a in given:
        if skip:
            skip = False
        elif a in _SERVE_ONLY_OPTIONS:
            skip = True
        elif not a.startswith(tuple(f"{o}=" for o in _SERVE_ONLY_OPTIONS)):
            run_args.append(a)
    if not any(a == "--data" or a.startswith("--data=") for a in run_args):
        run_args += ["--data", str(config.data_root)]
    serve_args = given if "--cron" in given or any(a.startswith("--cron=") for a in given) \
        else ["--cron", args.cron, *given]
    return SERVE_NEEDS_SERVER.format(serve_args=shlex.join(serve_args), cron=args.cron,
                                     cwd=shlex.quote(os.getcwd()), run_args=shlex.join(run_args))


def _check_cron(cron: str) -> None:
    """A cron string Prefect can schedule (5 fields; no random or hashed ones), else CliError."""
    from prefect.client.schemas.schedules import CronSchedule

    try:
        CronSchedule(cron=cron)
    except ValueError as exc:
        raise CliError(f'--cron "{cron}" is not a cron schedule Prefect can run (e.g. '
                       f'"{DEFAULT_CRON}": minute hour day month weekday)') from exc


def cmd_serve(args: argparse.Namespace) -> int:
    """Serve the nightly flow as a deployment on a cron schedule (needs a Prefect server)."""
    config = _pipeline_config(args)
    _check_cron(args.cron)
    if not os.environ.get("PREFECT_API_URL"):
        print(_serve_suggestions(args, config), file=sys.stderr)
        return EXIT_RUN_FAILED
    from flows.nightly import serve_nightly

    serve_nightly([str(Path(p).resolve()) for p in args.paths], cron=args.cron,
                  name=args.name, config=config)
    return EXIT_OK


register(Command("serve", "serve the nightly flow on a cron schedule (Prefect server)",
                 _serve_args, cmd_serve))


# --- import-jigsaws ------------------------------------------------------------------------


def _jigsaws_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("jigsaws_dir", metavar="JIGSAWS_DIR", help="unpacked JIGSAWS data set")
    p.add_argument("out_dir", metavar="OUT_DIR", help="folder for the converted .mcap files")


def cmd_import_jigsaws(args: argparse.Namespace) -> int:
    """Convert a JIGSAWS folder into contract MCAP recordings."""
    from ingest.jigsaws import import_jigsaws

    src = Path(args.jigsaws_dir)
    if not src.is_dir():
        raise CliError(f"JIGSAWS_DIR {src} is not a folder")
    try:
        result = import_jigsaws(src, Path(args.out_dir))
    except FileNotFoundError as exc:
        raise CliError(str(exc)) from exc
    for trial, reason in result.skipped:
        print(f"skipped {trial}: {reason}", file=sys.stderr)
    for note in result.notes:
        print(f"note: {note}", file=sys.stderr)
    print(f"wrote {len(result.written)} recordings under {args.out_dir}"
          + (f" ({len(result.skipped)} trials skipped)" if result.skipped else ""))
    return EXIT_OK


register(Command("import-jigsaws", "convert a JIGSAWS data set into MCAP recordings",
                 _jigsaws_args, cmd_import_jigsaws))


# --- entry point ---------------------------------------------------------------------------


def _load_plugins() -> list[str]:
    """Register the reports' commands and :data:`PLUGINS`; what could not be imported, in
    words (the other commands still work)."""
    errors = []
    try:
        import reports.cli  # noqa: F401  (registers report, evaluate, segment, export)
    except ImportError as exc:
        errors.append(f"the reports' commands are unavailable ({exc})")
    for name, target in PLUGINS.items():
        if name in COMMANDS:
            continue
        module, _, attr = target.partition(":")
        try:
            register(getattr(importlib.import_module(module), attr))
        except (ImportError, AttributeError) as exc:
            errors.append(f"command {name!r} unavailable ({target}: {exc})")
    return errors


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with every registered subcommand."""
    parser = argparse.ArgumentParser(
        prog="tsc-pipeline",
        description="Unsupervised segmentation of surgical robot recordings "
                    "(Transition State Clustering).",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for cmd in COMMANDS.values():
        p = sub.add_parser(cmd.name, help=cmd.help, description=cmd.help)
        cmd.add_arguments(p)
        p.set_defaults(_run=cmd.run)
    return parser


#: (module, class) of the errors that say what the user should change (a missing or busy
#: warehouse, a busy data root): reported as errors, not as a failed run. Looked up only
#: once their module is loaded, so ``--help`` imports no warehouse code.
_USER_ERRORS = (("warehouse.db", "WarehouseMissing"), ("warehouse.db", "WarehouseBusy"),
                ("warehouse.locks", "RunLocked"))


def _is_user_error(exc: BaseException) -> bool:
    kinds = tuple(getattr(sys.modules[m], c) for m, c in _USER_ERRORS if m in sys.modules)
    return isinstance(exc, kinds)


def main(argv: Sequence[str] | None = None) -> int:
    """Console script ``tsc-pipeline``; returns the exit status."""
    started = time.monotonic()  # the command's clock: Prefect's start-up is part of a run
    argv = list(sys.argv[1:] if argv is None else argv)
    plugin_errors = _load_plugins()
    args = build_parser().parse_args(argv)
    args.argv, args.started = argv, started  # as typed (serve repeats it back)
    try:
        return int(args._run(args))
    except BrokenPipeError:  # the reader stopped reading (`| head`): not an error of ours
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # no error at exit
        return EXIT_OK
    except CliError as exc:
        print(f"tsc-pipeline {args.command}: error: {exc}", file=sys.stderr)
    except KeyboardInterrupt:
        print(f"tsc-pipeline {args.command}: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # the run itself failed: say what, without a wall of traceback
        if os.environ.get("TSC_DEBUG"):
            raise
        if _is_user_error(exc):
            print(f"tsc-pipeline {args.command}: error: {exc}", file=sys.stderr)
            return EXIT_RUN_FAILED
        print(f"tsc-pipeline {args.command}: failed: {type(exc).__name__}: {exc}\n"
              "(set TSC_DEBUG=1 for the traceback)", file=sys.stderr)
        for err in plugin_errors:
            print(f"note: {err}", file=sys.stderr)
    return EXIT_RUN_FAILED


if __name__ == "__main__":
    # The command table lives in flows.commands, so this ``__main__`` copy of the module and
    # the importable ``flows.cli`` register into the same one.
    sys.exit(main())
