"""The reports' subcommands for ``tsc-pipeline``: report, evaluate, stability, segment,
export.

Registered in ``flows.commands.COMMANDS`` when this module is imported (``flows.cli.main``
imports it, and a failed import never breaks the other commands). Each command imports its
module (matplotlib, numpy, the estimator) only when it runs.
"""

from __future__ import annotations

import argparse
import re
from pathlib import Path

from flows.commands import EXIT_OK, CliError, Command, register
from flows.commands import add_data_option as _add_data
from flows.commands import data_root as _data
from flows.defaults import DEFAULT_TOLERANCE_S, STABILITY_REFITS, STABILITY_WINDOW_S

#: The data root's own files start so (the warehouse and its write-ahead log, the run lock,
#: the root's id).
_PIPELINE_FILE_PREFIXES = ("warehouse.duckdb", ".")


def refuse_pipeline_path(out: str, data_root: Path, option: str = "--out") -> None:
    """Refuse an output path inside the data root's lake or models folder, or one of the data
    root's own files (the warehouse and its write-ahead log, the run lock, the root's id);
    anywhere else (beside them included) is the user's: an output landing there would
    overwrite the pipeline's data, or sit among it looking like it."""
    from flows.artifacts import MODELS_DIR
    from schemas.lake import LAKE_DIR

    target = Path(out).expanduser().resolve()
    root = Path(data_root).expanduser().resolve()
    for name in (LAKE_DIR, MODELS_DIR):
        folder = root / name
        if target.is_relative_to(folder):
            raise CliError(f"{option} {out}: inside the data root's {name}/ folder ({folder}), "
                           "which the pipeline manages; write it somewhere else")
    if target.parent == root and target.name.startswith(_PIPELINE_FILE_PREFIXES):
        raise CliError(f"{option} {out}: one of the data root's own files ({target}); write "
                       "it somewhere else")


# --- report --------------------------------------------------------------------------------


def _report_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--task", required=True, help="task whose current model is reported")
    _add_data(p)
    p.add_argument("--out", required=True, metavar="DIR", help="folder for index.html + PNGs")


def cmd_report(args: argparse.Namespace) -> int:
    """Write the HTML report of a task's current model."""
    from reports.report import ReportError, build_report

    data = _data(args)
    refuse_pipeline_path(args.out, data)
    try:
        page = build_report(data, args.task, args.out)
    except ReportError as exc:
        raise CliError(str(exc)) from exc
    print(f"report of {args.task}: {page}")
    return EXIT_OK


REPORT_COMMAND = Command("report", "HTML report (figures, segments, clusters) of a task's model",
                         _report_args, cmd_report)


# --- evaluate ------------------------------------------------------------------------------


def _evaluate_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--task", required=True, help="task whose current model is evaluated")
    _add_data(p)
    p.add_argument("--tolerance-s", type=float, default=DEFAULT_TOLERANCE_S, metavar="S",
                   help=f"boundary tolerance in seconds (default {DEFAULT_TOLERANCE_S:g})")


def cmd_evaluate(args: argparse.Namespace) -> int:
    """Evaluate a task's current model against gesture annotations; store and print."""
    from reports.evaluate import EvaluationError, evaluate_task, format_evaluation

    if args.tolerance_s < 0:
        raise CliError(f"--tolerance-s must be >= 0, got {args.tolerance_s}")
    try:
        ev = evaluate_task(_data(args), args.task, tolerance_s=args.tolerance_s)
    except EvaluationError as exc:
        raise CliError(str(exc)) from exc
    print(format_evaluation(ev))
    return EXIT_OK


EVALUATE_COMMAND = Command("evaluate", "score a task's model against gesture annotations",
                           _evaluate_args, cmd_evaluate)


# --- stability -----------------------------------------------------------------------------


def _stability_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--task", required=True, help="task whose current model is assessed")
    _add_data(p)
    p.add_argument("--refits", type=int, default=STABILITY_REFITS, metavar="N",
                   help="refits with other random states, one fit of the task each "
                        f"(default {STABILITY_REFITS})")
    p.add_argument("--window-s", type=float, default=STABILITY_WINDOW_S, metavar="S",
                   help="a refit agrees with a kept transition when it keeps one this close "
                        f"in the same procedure (default {STABILITY_WINDOW_S:g})")


def cmd_stability(args: argparse.Namespace) -> int:
    """Refit a task's current model with other random states; store and print how many of
    each kept cluster's transitions the refits keep again."""
    from reports.stability import StabilityError, assess_stability, format_stability

    if args.refits < 1:
        raise CliError(f"--refits must be >= 1, got {args.refits}")
    if args.window_s < 0:
        raise CliError(f"--window-s must be >= 0, got {args.window_s}")
    try:
        a = assess_stability(_data(args), args.task, refits=args.refits,
                             window_s=args.window_s)
    except StabilityError as exc:
        raise CliError(str(exc)) from exc
    print(format_stability(a))
    return EXIT_OK


STABILITY_COMMAND = Command(
    "stability", "refit a task's model with other random states: how reproducible each "
    "kept cluster is", _stability_args, cmd_stability)


# --- segment -------------------------------------------------------------------------------


def _segment_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("file", metavar="FILE.mcap", help="recording to segment")
    _add_data(p)
    p.add_argument("--task", default=None,
                   help="task for a recording whose metadata names none")


def cmd_segment(args: argparse.Namespace) -> int:
    """Segment one recording with its task's current model (no retraining)."""
    from reports.segment_one import SegmentError, format_segmentation, segment_recording
    from schemas.topics import TASK_NAME_PATTERN

    if args.task is not None and not re.fullmatch(TASK_NAME_PATTERN, args.task):
        raise CliError(f"--task must be lower snake case (e.g. knot_tying), got {args.task!r}")
    try:
        result = segment_recording(args.file, _data(args), task=args.task)
    except SegmentError as exc:
        raise CliError(str(exc)) from exc
    print(format_segmentation(result))
    return EXIT_OK


SEGMENT_COMMAND = Command("segment", "segment one recording with its task's current model",
                          _segment_args, cmd_segment)


# --- export --------------------------------------------------------------------------------


def _export_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("procedure_id", metavar="PROCEDURE_ID")
    p.add_argument("--out", required=True, metavar="FILE.mcap", help="the export to write")
    _add_data(p)
    p.add_argument("--lifetime-s", type=float, default=0.0, metavar="S",
                   help="how long each transition marker stays (0: until the end, default)")


def cmd_export(args: argparse.Namespace) -> int:
    """Copy a procedure's recording with /tsc/segments and /tsc/transitions added."""
    from reports.export import ExportError, export_procedure

    if args.lifetime_s < 0:
        raise CliError(f"--lifetime-s must be >= 0, got {args.lifetime_s}")
    data = _data(args)
    refuse_pipeline_path(args.out, data)
    try:
        s = export_procedure(args.procedure_id, args.out, data,
                             lifetime_s=args.lifetime_s)
    except ExportError as exc:
        raise CliError(str(exc)) from exc
    print(f"{s.path}: {s.n_messages_copied} original messages copied, {s.n_segment_logs} "
          f"segments on /tsc/segments (foxglove.Log), {s.n_transition_updates} transition "
          "states on /tsc/transitions (foxglove.SceneUpdate)")
    if s.source_note:
        print(f"note: {s.source_note}")
    return EXIT_OK


EXPORT_COMMAND = Command("export", "copy a recording with its segments as Foxglove channels",
                         _export_args, cmd_export)


REPORT_COMMANDS: tuple[Command, ...] = (
    REPORT_COMMAND, EVALUATE_COMMAND, STABILITY_COMMAND, SEGMENT_COMMAND, EXPORT_COMMAND,
)
for _command in REPORT_COMMANDS:
    register(_command)
