"""Refits of the pipeline's TSC on a task's lake features with parameter overrides, over
several random states, scored as ``tsc-pipeline evaluate`` scores a model: how the figures of
README's "Choices worth knowing" were measured (``benchmarks/jigsaws_sweep.py``).

A default is chosen on suturing and knot tying only: needle passing is the held-out task
(issue 9), so a sweep refuses it unless asked to report a chosen default as it falls.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from jigsaws_bench import core
from jigsaws_bench.report import HELD_OUT_TASK

#: Parameters a sweep may not override: the random state is what it varies, and the features
#: (their rates) are the lake's, fixed when the pipeline wrote them.
FIXED_PARAMS = ("random_state", "model_rate_hz", "rate_hz", "code_version")


class SweepError(ValueError):
    """A sweep asked for something it cannot do (the message says what)."""


@dataclass(frozen=True)
class SweepRow:
    """One refit's figures (fractions in [0, 1]; NaN = undefined)."""

    random_state: int
    kept_clusters: int
    precision: float
    recall: float
    f1: float
    tsc_surgeme: float
    surgeme_tsc: float
    no_transition: int  # scored procedures with no kept transition


def random_states(spec: str) -> tuple[int, ...]:
    """``"0-9"``, ``"0,2,5"`` or both (``"0-4,7"``) as the random states in that order."""
    out: list[int] = []
    for part in (p.strip() for p in spec.split(",")):
        lo, sep, hi = part.partition("-")
        try:
            out.extend(range(int(lo), int(hi) + 1) if sep else [int(part)])
        except ValueError:
            raise SweepError(f"random states {spec!r}: {part!r} is not N or N-M") from None
    if not out:
        raise SweepError(f"random states {spec!r}: none given")
    return tuple(out)


def overrides(pairs: Sequence[str]) -> dict[str, Any]:
    """``KEY=VALUE`` pairs, each VALUE read as JSON (``0.35``, ``null``, ``true``), else as a
    string (``relabel``); a key must be one of the pipeline's TSC parameters."""
    from flows.training_flow import model_params
    from tsc import TransitionStateClustering

    known = set(TransitionStateClustering().get_params()) | set(model_params())
    out: dict[str, Any] = {}
    for pair in pairs:
        key, sep, text = pair.partition("=")
        if not sep or not key:
            raise SweepError(f"--set {pair!r}: expected KEY=VALUE")
        if key in FIXED_PARAMS or key not in known:
            allowed = ", ".join(sorted(known - set(FIXED_PARAMS)))
            raise SweepError(f"--set {key}: not a parameter a sweep can change (one of: "
                             f"{allowed})")
        try:
            out[key] = json.loads(text)
        except json.JSONDecodeError:
            out[key] = text
    return out


def check_task(task: str, *, report_held_out: bool) -> None:
    """The held-out task only when asked for (to report a default chosen without it)."""
    if task == HELD_OUT_TASK and not report_held_out:
        raise SweepError(f"{task} is the held-out task: defaults are chosen on the other "
                         "tasks; pass --report-held-out to score a chosen default on it")


def sweep(procs: Sequence[core.BenchProcedure], states: Sequence[int],
          params: dict[str, Any]) -> list[SweepRow]:
    """One refit per random state with ``params`` over the pipeline's, each scored at ±1 s."""
    rows = []
    for seed in states:
        pred, n_clusters = core.tsc_prediction(procs, seed, params)
        ev = core.evaluations(pred, n_clusters=n_clusters, name=f"seed {seed}")
        row = core.score(f"seed {seed}", pred, evaluated=ev)  # the benchmark's own measures
        rows.append(SweepRow(
            random_state=int(seed), kept_clusters=int(n_clusters),
            precision=row.precision_1s, recall=row.recall_1s, f1=row.f1_1s,
            tsc_surgeme=row.tsc_surgeme, surgeme_tsc=row.surgeme_tsc,
            no_transition=row.n_no_boundary))
    return rows


_COLUMNS = ("kept clusters", "P ±1 s", "R ±1 s", "F1 ±1 s", "TSC-Surgeme %", "Surgeme-TSC %",
            "procedures without a kept transition")


def _cells(values: Sequence[float]) -> list[str]:
    k, p, r, f1, ts, st, none = values
    return [f"{k:.1f}", f"{p:.3f}", f"{r:.3f}", f"{f1:.3f}", f"{100 * ts:.1f}",
            f"{100 * st:.1f}", f"{none:.1f}"]


def _values(row: SweepRow) -> list[float]:
    return [row.kept_clusters, row.precision, row.recall, row.f1, row.tsc_surgeme,
            row.surgeme_tsc, row.no_transition]


def table(task: str, params: dict[str, Any], rows: Sequence[SweepRow]) -> str:
    """A Markdown table: one line per random state, then their mean and sd."""
    shown = ", ".join(f"{k}={json.dumps(v)}" for k, v in params.items()) or "the defaults"
    lines = [f"### {task}: {shown}", "", "| random state | " + " | ".join(_COLUMNS) + " |",
             "| --- |" + " ---: |" * len(_COLUMNS)]
    for row in rows:
        lines.append(f"| {row.random_state} | " + " | ".join(_cells(_values(row))) + " |")
    v = np.array([_values(r) for r in rows], dtype=np.float64)
    lines.append("| **mean** | " + " | ".join(_cells(np.nanmean(v, axis=0))) + " |")
    if len(rows) > 1:
        lines.append("| sd | " + " | ".join(_cells(np.nanstd(v, axis=0, ddof=1))) + " |")
    return "\n".join(lines) + "\n"
