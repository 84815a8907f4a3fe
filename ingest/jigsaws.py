"""JIGSAWS (JHU-ISI Gesture and Skill Assessment Working Set) -> contract MCAP recordings.

The public layout, per task (``Suturing``, ``Needle_Passing``, ``Knot_Tying``)::

    <Task>/kinematics/AllGestures/<Task>_<trial>.txt   76 whitespace-separated columns, 30 Hz
    <Task>/transcriptions/<Task>_<trial>.txt           "start end G#", 1-based inclusive frames
    <Task>/meta_file_<Task>.txt                        trial name, skill N/I/E, GRS scores

Kinematics columns, 19 per manipulator in the order master left, master right, slave left,
slave right: position (3), rotation matrix (9, row-major), linear velocity (3), angular
velocity (3), gripper angle (1). Mapping to the contract: slave right -> PSM1, slave left ->
PSM2, master left -> MTML, master right -> MTMR; each gets ``measured_cp`` (rotation matrix
converted to a unit quaternion, made sign-continuous), ``measured_cv`` (the recorded
velocities) and ``jaw/measured_js`` (the gripper angle). Gestures go to
``/annotations/gesture`` (one message where each labelled span starts, ``""`` where a gap
follows). Metadata: ``procedure_id`` = trial name (``Suturing_B001``), ``task``
(``suturing``...), ``operator`` (the letter, ``B``), ``skill`` (N/I/E -> novice/...).

:func:`write_jigsaws_layout` writes that layout from simulator demos so the importer can be
exercised without the (licence-restricted) real data set.
"""

from __future__ import annotations

import os
import re
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ingest.align import angular_velocity, sign_continuous
from ingest.types import TopicArrays
from schemas.topics import GESTURE, JAW, MEASURED_CP, MEASURED_CV, POSITION_SUFFIXES

if TYPE_CHECKING:  # the simulator's demo type; only its shape is needed here
    from tsc.synthetic import SurgicalDemo

RATE_HZ = 30.0
N_COLUMNS = 76
_PER_ARM = 19
# Column block (0-based start) of each manipulator and the contract arm it becomes.
ARM_BLOCKS: dict[str, int] = {"MTML": 0, "MTMR": 19, "PSM2": 38, "PSM1": 57}
TASK_NAMES: dict[str, str] = {
    "Suturing": "suturing", "Needle_Passing": "needle_passing", "Knot_Tying": "knot_tying",
}
SKILL_CODES: dict[str, str] = {"N": "novice", "I": "intermediate", "E": "expert"}
DEFAULT_START_NS = 1_356_998_400_000_000_000  # 2013-01-01T00:00:00Z: JIGSAWS carries no clock
_TRIAL_RE = re.compile(r"^(?P<task>.+)_(?P<op>[A-Za-z])(?P<num>\d{3})$")
_GESTURE_RE = re.compile(r"^G\d+$")


class JigsawsFormatError(ValueError):
    """A JIGSAWS file that does not follow the published layout (names file and line)."""


@dataclass
class ImportResult:
    """Written recordings and trials that were skipped, each with its reason."""

    written: list[Path] = field(default_factory=list)
    skipped: list[tuple[str, str]] = field(default_factory=list)  # (trial file, reason)
    notes: list[str] = field(default_factory=list)  # non-fatal remarks (no transcription...)


@dataclass
class JigsawsTrial:
    """One parsed trial."""

    task_dir: str  # "Suturing"
    name: str  # "Suturing_B001"
    kinematics: np.ndarray  # (T, 76)
    gestures: list[tuple[int, int, str]]  # (start, end) 1-based inclusive, label
    skill: str | None  # novice | intermediate | expert | None

    @property
    def task(self) -> str:
        return task_name(self.task_dir)

    @property
    def operator(self) -> str:
        m = _TRIAL_RE.match(self.name)
        return m.group("op").upper() if m else ""


def task_name(task_dir: str) -> str:
    """``Needle_Passing`` -> ``needle_passing`` (known names, else lower-cased)."""
    return TASK_NAMES.get(task_dir, task_dir.lower())


def task_dir_name(task: str) -> str:
    """Inverse of :func:`task_name`: ``needle_passing`` -> ``Needle_Passing``."""
    for d, t in TASK_NAMES.items():
        if t == task:
            return d
    return "_".join(p.capitalize() for p in task.split("_"))


# ------------------------------------------------------------------------------ parsing


def read_kinematics_file(path: Path) -> np.ndarray:
    """The (T, 76) float array of a kinematics file; JigsawsFormatError names file:line."""
    rows: list[list[float]] = []
    with open(path, encoding="utf-8", errors="replace") as fh:
        for lineno, line in enumerate(fh, start=1):
            parts = line.split()
            if not parts:
                continue
            if len(parts) != N_COLUMNS:
                raise JigsawsFormatError(
                    f"{path}:{lineno}: expected {N_COLUMNS} columns, found {len(parts)}")
            try:
                rows.append([float(p) for p in parts])
            except ValueError as exc:
                raise JigsawsFormatError(f"{path}:{lineno}: not a number ({exc})") from None
    if not rows:
        raise JigsawsFormatError(f"{path}: no kinematics rows")
    return np.asarray(rows, dtype=np.float64)


def read_transcription_file(path: Path) -> list[tuple[int, int, str]]:
    """``(start, end, label)`` spans, 1-based inclusive, sorted; errors name file:line."""
    spans: list[tuple[int, int, str]] = []
    with open(path, encoding="utf-8", errors="replace") as fh:
        for lineno, line in enumerate(fh, start=1):
            parts = line.split()
            if not parts:
                continue
            if len(parts) != 3:
                raise JigsawsFormatError(
                    f"{path}:{lineno}: expected 'start end G#', found {line.strip()!r}")
            try:
                start, end = int(parts[0]), int(parts[1])
            except ValueError:
                raise JigsawsFormatError(
                    f"{path}:{lineno}: start/end are not integers: {line.strip()!r}") from None
            if start < 1 or end < start:
                raise JigsawsFormatError(
                    f"{path}:{lineno}: bad frame span {start}..{end} (1-based, start <= end)")
            if not _GESTURE_RE.match(parts[2]):
                raise JigsawsFormatError(
                    f"{path}:{lineno}: gesture label {parts[2]!r} is not G<number>")
            spans.append((start, end, parts[2]))
    # Overlapping spans are tolerated: a label holds until the next span starts.
    spans.sort()
    return spans


def read_meta_file(path: Path) -> dict[str, tuple[str | None, list[str]]]:
    """trial name -> (skill or None, score fields). Unknown skill codes map to None."""
    out: dict[str, tuple[str | None, list[str]]] = {}
    with open(path, encoding="utf-8", errors="replace") as fh:
        for lineno, line in enumerate(fh, start=1):
            parts = line.split()
            if not parts:
                continue
            if len(parts) < 2:
                raise JigsawsFormatError(
                    f"{path}:{lineno}: expected 'trial skill scores...', found {line.strip()!r}")
            out[parts[0]] = (SKILL_CODES.get(parts[1].upper()), parts[2:])
    return out


# ------------------------------------------------------------------------ conversions


def rotation_matrix_to_quaternion(r: np.ndarray) -> np.ndarray:
    """(n, 3, 3) rotation matrices -> (n, 4) xyzw unit quaternions (Shepperd's method).

    The largest of the four candidate pivots is used per row, so the result is accurate
    everywhere; slightly non-orthonormal input (as recorded) is tolerated and normalised.
    """
    r = np.asarray(r, dtype=np.float64).reshape(-1, 3, 3)
    tr = r[:, 0, 0] + r[:, 1, 1] + r[:, 2, 2]
    cand = np.stack([tr, r[:, 0, 0], r[:, 1, 1], r[:, 2, 2]], axis=1)
    pick = np.argmax(cand, axis=1)
    q = np.empty((r.shape[0], 4))
    with np.errstate(invalid="ignore", divide="ignore"):
        # w largest
        s = np.sqrt(np.maximum(1.0 + tr, 1e-300)) * 2
        qw = np.stack([(r[:, 2, 1] - r[:, 1, 2]) / s, (r[:, 0, 2] - r[:, 2, 0]) / s,
                       (r[:, 1, 0] - r[:, 0, 1]) / s, 0.25 * s], axis=1)
        s = np.sqrt(np.maximum(1.0 + r[:, 0, 0] - r[:, 1, 1] - r[:, 2, 2], 1e-300)) * 2
        qx = np.stack([0.25 * s, (r[:, 0, 1] + r[:, 1, 0]) / s, (r[:, 0, 2] + r[:, 2, 0]) / s,
                       (r[:, 2, 1] - r[:, 1, 2]) / s], axis=1)
        s = np.sqrt(np.maximum(1.0 + r[:, 1, 1] - r[:, 0, 0] - r[:, 2, 2], 1e-300)) * 2
        qy = np.stack([(r[:, 0, 1] + r[:, 1, 0]) / s, 0.25 * s, (r[:, 1, 2] + r[:, 2, 1]) / s,
                       (r[:, 0, 2] - r[:, 2, 0]) / s], axis=1)
        s = np.sqrt(np.maximum(1.0 + r[:, 2, 2] - r[:, 0, 0] - r[:, 1, 1], 1e-300)) * 2
        qz = np.stack([(r[:, 0, 2] + r[:, 2, 0]) / s, (r[:, 1, 2] + r[:, 2, 1]) / s, 0.25 * s,
                       (r[:, 1, 0] - r[:, 0, 1]) / s], axis=1)
    for k, cq in enumerate((qw, qx, qy, qz)):
        q[pick == k] = cq[pick == k]
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return q


def quaternion_to_rotation_matrix(q: np.ndarray) -> np.ndarray:
    """(n, 4) xyzw quaternions -> (n, 3, 3) rotation matrices."""
    q = np.asarray(q, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    x, y, z, w = q.T
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], 1),
        np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], 1),
        np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], 1),
    ], axis=1)


def frame_times_ns(n: int, start_ns: int = DEFAULT_START_NS) -> np.ndarray:
    """Log times of ``n`` frames at 30 Hz."""
    return start_ns + np.round(np.arange(n) * (1e9 / RATE_HZ)).astype(np.int64)


def trial_streams(
    trial: JigsawsTrial, start_ns: int = DEFAULT_START_NS
) -> tuple[dict[str, str], dict[str, TopicArrays]]:
    """Contract metadata and streams of one trial (what the writer is given)."""
    kin = trial.kinematics
    n = kin.shape[0]
    t = frame_times_ns(n, start_ns)
    streams: dict[str, TopicArrays] = {}
    for arm, c in ARM_BLOCKS.items():
        block = kin[:, c:c + _PER_ARM]
        pos = block[:, 0:3]
        q = sign_continuous(rotation_matrix_to_quaternion(block[:, 3:12].reshape(n, 3, 3)))
        vals = dict(zip(POSITION_SUFFIXES, pos.T, strict=True))
        vals.update(zip(("qx", "qy", "qz", "qw"), q.T, strict=True))
        streams[MEASURED_CP.topic(arm)] = TopicArrays(MEASURED_CP.topic(arm), t, vals)
        vel = block[:, 12:18]
        streams[MEASURED_CV.topic(arm)] = TopicArrays(
            MEASURED_CV.topic(arm), t,
            {f.suffix: vel[:, j].copy() for j, f in enumerate(MEASURED_CV.fields)})
        streams[JAW.topic(arm)] = TopicArrays(
            JAW.topic(arm), t, {JAW.fields[0].suffix: block[:, 18].copy()})

    if trial.gestures:
        idx: list[int] = []
        labels: list[str] = []
        for k, (start, end, label) in enumerate(trial.gestures):
            s0 = start - 1
            if s0 >= n:
                break  # a span past the last kinematics frame
            idx.append(s0)
            labels.append(label)
            nxt = trial.gestures[k + 1][0] - 1 if k + 1 < len(trial.gestures) else None
            if end < n and (nxt is None or nxt > end):  # a gap follows: unlabelled from here
                idx.append(end)
                labels.append("")
        suffix = GESTURE.fields[0].suffix
        streams[GESTURE.topic()] = TopicArrays(
            GESTURE.topic(), t[np.asarray(idx, dtype=np.int64)],
            {suffix: np.asarray(labels, dtype=object)})

    md = {"procedure_id": trial.name, "task": trial.task, "site": "JIGSAWS",
          "robot": "da Vinci"}
    if trial.operator:
        md["operator"] = trial.operator
    if trial.skill:
        md["skill"] = trial.skill
    return md, streams


# ---------------------------------------------------------------------------- import


def _task_dirs(root: Path) -> list[Path]:
    return sorted(p for p in root.iterdir() if (p / "kinematics" / "AllGestures").is_dir())


def import_jigsaws(
    jigsaws_dir: str | os.PathLike, out_dir: str | os.PathLike, *, compression: str = "zstd"
) -> ImportResult:
    """Convert every trial under ``jigsaws_dir`` to ``out_dir/<task>/<trial>.mcap``.

    A malformed trial (bad row, bad transcription) is skipped with a reason naming the file
    and line; the rest of the import goes on. ``FileNotFoundError`` when ``jigsaws_dir`` has
    no ``<Task>/kinematics/AllGestures`` folder at all.
    """
    from ingest.writer import write_recording  # sibling module, imported when used

    root = Path(jigsaws_dir)
    if not root.is_dir():
        raise FileNotFoundError(f"JIGSAWS folder {root} does not exist")
    tasks = _task_dirs(root)
    if not tasks:
        raise FileNotFoundError(
            f"{root}: no <Task>/kinematics/AllGestures folder (is this the JIGSAWS root?)")
    result = ImportResult()
    out = Path(out_dir)
    for task_path in tasks:
        meta_path = task_path / f"meta_file_{task_path.name}.txt"
        meta: dict[str, tuple[str | None, list[str]]] = {}
        if meta_path.is_file():
            try:
                meta = read_meta_file(meta_path)
            except JigsawsFormatError as exc:
                result.notes.append(f"{exc}; skills of {task_path.name} unknown")
        else:
            result.notes.append(f"{meta_path} missing: skills of {task_path.name} unknown")
        for kin_path in sorted((task_path / "kinematics" / "AllGestures").glob("*.txt")):
            name = kin_path.stem
            try:
                if not _TRIAL_RE.match(name):
                    raise JigsawsFormatError(
                        f"{kin_path}: trial name {name!r} is not <Task>_<letter><3 digits>")
                kin = read_kinematics_file(kin_path)
                tr_path = task_path / "transcriptions" / kin_path.name
                gestures: list[tuple[int, int, str]] = []
                if tr_path.is_file():
                    gestures = read_transcription_file(tr_path)
                else:
                    result.notes.append(f"{name}: no transcription, imported without gestures")
                skill = meta.get(name, (None, []))[0]
                trial = JigsawsTrial(task_path.name, name, kin, gestures, skill)
                md, streams = trial_streams(trial)
                dest = out / trial.task / f"{name}.mcap"
                result.written.append(
                    write_recording(dest, md, streams, compression=compression))
            except JigsawsFormatError as exc:
                result.skipped.append((str(kin_path), str(exc)))
    return result


# ---------------------------------------------------------------- simulator -> layout


def _operator_letters(demos: Sequence[SurgicalDemo]) -> dict[str, str]:
    letters: dict[str, str] = {}
    free = list("ABCDEFGHIJKLMNOPQRSTUVWXYZ")
    for d in demos:  # single-letter operators keep their letter
        op = str(d.operator)
        if len(op) == 1 and op.isalpha():
            letters[op] = op.upper()
            if op.upper() in free:
                free.remove(op.upper())
    for d in demos:
        op = str(d.operator)
        if op not in letters:
            if not free:
                raise ValueError("more than 26 distinct operators cannot be JIGSAWS letters")
            letters[op] = free.pop(0)
    return letters


def _resample_demo(demo: SurgicalDemo) -> tuple[np.ndarray, dict[str, np.ndarray], np.ndarray]:
    """30 Hz frame times (s), per-arm 19-column blocks, and the gesture of each frame."""
    t_src = np.asarray(demo.t_s, dtype=np.float64)
    n = int(np.floor(t_src[-1] * RATE_HZ + 1e-9)) + 1
    t = np.arange(n) / RATE_HZ
    hold = np.clip(np.searchsorted(t_src, t + 1e-9, side="right") - 1, 0, len(t_src) - 1)
    blocks: dict[str, np.ndarray] = {}
    for arm, a in demo.arms.items():
        pos = np.stack([np.interp(t, t_src, a["position"][:, j]) for j in range(3)], 1)
        q = sign_continuous(np.asarray(a["orientation"], dtype=np.float64))
        q = np.stack([np.interp(t, t_src, q[:, j]) for j in range(4)], 1)
        q /= np.linalg.norm(q, axis=1, keepdims=True)
        lin = np.gradient(pos, t, axis=0) if n > 1 else np.zeros_like(pos)
        ang = angular_velocity(q, t)
        jaw = np.interp(t, t_src, np.asarray(a["jaw"], dtype=np.float64))
        rot = quaternion_to_rotation_matrix(q).reshape(n, 9)
        blocks[arm] = np.concatenate([pos, rot, lin, ang, jaw[:, None]], axis=1)
    gestures = np.asarray(demo.gesture, dtype=object)[hold]
    return t, blocks, gestures


def write_jigsaws_layout(
    demos: Iterable[SurgicalDemo], root: str | os.PathLike
) -> dict[str, str]:
    """Write simulator demos as JIGSAWS files under ``root``; return procedure_id -> trial.

    Poses are resampled to 30 Hz (linear interpolation, normalised quaternion interpolation),
    velocities are finite differences, masters copy their patient arm (MTMR <- PSM1, MTML <-
    PSM2; the simulator has no masters). An arm the demo lacks is written as zeros with an
    identity rotation. Meta-file scores are placeholders (the simulator has no GRS).
    """
    demos = list(demos)
    root = Path(root)
    letters = _operator_letters(demos)
    counters: dict[tuple[str, str], int] = {}
    trials: dict[str, str] = {}
    meta_lines: dict[str, list[str]] = {}
    skill_code = {v: k for k, v in SKILL_CODES.items()}
    source_of = {"PSM1": "PSM1", "PSM2": "PSM2", "MTMR": "PSM1", "MTML": "PSM2"}
    for d in demos:
        tdir = task_dir_name(str(d.task))
        letter = letters[str(d.operator)]
        counters[(tdir, letter)] = counters.get((tdir, letter), 0) + 1
        trial = f"{tdir}_{letter}{counters[(tdir, letter)]:03d}"
        t, blocks, gestures = _resample_demo(d)
        n = t.shape[0]
        empty = np.zeros((n, _PER_ARM))
        empty[:, 3:12] = np.eye(3).reshape(9)
        kin = np.zeros((n, N_COLUMNS))
        for arm, c in ARM_BLOCKS.items():
            kin[:, c:c + _PER_ARM] = blocks.get(source_of[arm], empty)
        kdir = root / tdir / "kinematics" / "AllGestures"
        kdir.mkdir(parents=True, exist_ok=True)
        np.savetxt(kdir / f"{trial}.txt", kin, fmt="%.9e", delimiter="    ")
        lines = []
        start = 0
        for i in range(1, n + 1):  # runs of equal labels -> "start end G#" (1-based)
            if i == n or gestures[i] != gestures[start]:
                if gestures[start]:
                    lines.append(f"{start + 1} {i} {gestures[start]} \n")
                start = i
        tr = root / tdir / "transcriptions"
        tr.mkdir(parents=True, exist_ok=True)
        (tr / f"{trial}.txt").write_text("".join(lines))
        code = skill_code.get(str(d.skill))
        if code is None:
            raise ValueError(f"demo {d.procedure_id}: skill {d.skill!r} has no JIGSAWS code")
        meta_lines.setdefault(tdir, []).append(f"{trial}\t\t{code}\t0\t0\t0\t0\t0\t0\t0\n")
        trials[str(d.procedure_id)] = trial
    for tdir, lines in meta_lines.items():
        (root / tdir / f"meta_file_{tdir}.txt").write_text("".join(lines))
    return trials
