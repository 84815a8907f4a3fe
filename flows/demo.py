"""Synthetic recordings for ``tsc-pipeline demo`` (and the end-to-end tests).

Writes simulator demonstrations (``tsc.synthetic.simulate_task``) of several tasks as contract
MCAP files (``ingest.writer.write_demo``): a mix of skills, some files with json-encoded
channels, plus a few deliberately bad files so the summary shows what happens to them: one
truncated (salvaged), one that is not MCAP (rejected) and one byte-identical copy (skipped).
The simulator's true transitions go to ``truth.json`` beside them (ns since the epoch per
procedure) for evaluation; the ingest ignores that file (not ``*.mcap``).
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

from ingest.writer import DEFAULT_START_NS, write_demo
from schemas.topics import GRASP, JAW, MEASURED_CP
from tsc.synthetic import simulate_task

DEMO_TASKS: tuple[str, ...] = ("suturing", "needle_passing", "circle_cutting")
DEFAULT_PROCEDURES = 9
TRUTH_FILE = "truth.json"
# Channels written as json (the rest cdr) in every third recording: the reader handles both.
JSON_TOPICS = frozenset({JAW.topic("PSM1"), GRASP.topic("PSM2"), MEASURED_CP.topic("PSM2")})
_HOUR_NS = 3600 * 1_000_000_000

#: (title, named query of ``warehouse/queries/``) shown after the demo run; each is run as
#: ``tsc-pipeline query --named NAME`` would run it.
DEMO_QUERIES: tuple[tuple[str, str], ...] = (
    ("segments per task (current models)", "segments_per_task"),
    ("current models", "current_models"),
    ("rejected recordings", "rejections_by_reason"),
)
#: The named query shown for one procedure (``$procedure_id``: the demo's first of its
#: first task, :func:`first_procedure`).
DEMO_TIMELINE_QUERY = "procedure_timeline"


def write_demo_recordings(
    out_dir: str | os.PathLike[str],
    n_per_task: int = DEFAULT_PROCEDURES,
    tasks: tuple[str, ...] = DEMO_TASKS,
    seed: int = 0,
    bad_files: bool = True,
) -> list[Path]:
    """Write ``n_per_task`` simulated recordings per task under ``out_dir/<task>/`` and
    ``out_dir/truth.json``; with ``bad_files`` also a truncated and a non-MCAP file under
    ``out_dir/misc/`` and a byte-identical copy beside its original. Returns the paths."""
    if n_per_task < 1:
        raise ValueError(f"n_per_task must be >= 1, got {n_per_task}")
    out = Path(out_dir)
    written: list[Path] = []
    truth: dict[str, dict] = {}
    k = 0
    for task in tasks:
        (out / task).mkdir(parents=True, exist_ok=True)
        for demo in simulate_task(task, n_per_task, seed=seed):
            start_ns = DEFAULT_START_NS + k * _HOUR_NS  # one procedure an hour
            json_topics = JSON_TOPICS if k % 3 == 2 else frozenset()
            path = write_demo(out / task / f"{demo.procedure_id}.mcap", demo,
                              json_topics=json_topics, start_ns=start_ns, seed=seed + k)
            written.append(path)
            truth[demo.procedure_id] = {
                "task": task,
                "skill": demo.skill,
                "start_ns": start_ns,
                "transitions_ns": [
                    start_ns + round(float(demo.t_s[f]) * 1e9) for f in demo.true_transitions
                ],
            }
            k += 1
    if bad_files:
        written += _write_bad_files(out, tasks, seed)
    (out / TRUTH_FILE).write_text(json.dumps(truth, indent=1, sort_keys=True))
    return written


def _write_bad_files(out: Path, tasks: tuple[str, ...], seed: int) -> list[Path]:
    misc = out / "misc"
    misc.mkdir(parents=True, exist_ok=True)
    # A crashed recorder: the file stops mid-chunk, no summary or footer. Its own procedure id,
    # so it is salvaged next to the complete recordings rather than conflicting with one.
    (extra,) = simulate_task(tasks[0], 1, seed=seed + 1000)
    extra.procedure_id = f"{extra.procedure_id}_crashed"
    truncated = write_demo(misc / "crashed_recorder.mcap", extra,
                           start_ns=DEFAULT_START_NS - _HOUR_NS, seed=seed + 999)
    data = truncated.read_bytes()
    truncated.write_bytes(data[: int(len(data) * 0.6)])
    not_mcap = misc / "notes_not_a_recording.mcap"
    not_mcap.write_text("operator notes, saved with the wrong extension\n")
    # Beside its original and sorting after it, so the original is the one ingested.
    first = next(iter(sorted((out / tasks[0]).glob("*.mcap"))))
    copy = first.with_name(f"{first.stem}_copy.mcap")
    shutil.copyfile(first, copy)
    return [truncated, not_mcap, copy]


def read_truth(out_dir: str | os.PathLike[str]) -> dict[str, dict]:
    """The ``truth.json`` written by :func:`write_demo_recordings`."""
    path = Path(out_dir) / TRUTH_FILE
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise FileNotFoundError(f"no {TRUTH_FILE} in {out_dir}: not a demo folder") from None


def first_procedure(truth: dict[str, dict], task: str) -> str | None:
    """The smallest procedure id of ``task`` in a demo's truth (:func:`read_truth`), if any."""
    return min((pid for pid, t in truth.items() if t["task"] == task), default=None)
