"""Operator skill: how a novice, intermediate or expert operator differs (pace, jitter,
tremor, retried insertions, spurious pauses, waypoint errors), the default JIGSAWS-like roster
and the check of a caller's roster."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

SKILLS: tuple[str, ...] = ("novice", "intermediate", "expert")


@dataclass(frozen=True)
class _Skill:
    """How one skill level moves: the knobs :func:`simulate_task` reads per demo."""

    duration_scale: float  # multiplies the nominal sub-task durations
    duration_jitter: float  # relative std of each sub-task's duration
    tremor_m: float  # std of the slow positional wander (m)
    retry_prob: float  # chance that an insertion is retried (a loop)
    pause_prob: float  # chance that a motion stops part-way (a spurious pause)
    path_noise_m: float  # std of waypoint placement errors (m)


_SKILL_PARAMS: dict[str, _Skill] = {
    "expert": _Skill(1.0, 0.10, 0.00015, 0.05, 0.03, 0.0008),
    "intermediate": _Skill(1.3, 0.15, 0.00025, 0.15, 0.08, 0.0012),
    "novice": _Skill(1.7, 0.20, 0.0004, 0.30, 0.15, 0.0018),
}

# JIGSAWS-like roster: operator id -> skill (B..I as in JIGSAWS, skills as its self-reports).
DEFAULT_OPERATORS: tuple[tuple[str, str], ...] = (
    ("B", "novice"), ("C", "intermediate"), ("D", "expert"), ("E", "expert"),
    ("F", "intermediate"), ("G", "novice"), ("H", "novice"), ("I", "novice"),
)


def _operator_list(
    operators: Sequence[tuple[str, str]] | Mapping[str, str] | Sequence[str] | None,
) -> list[tuple[str, str]]:
    """``simulate_task``'s ``operators`` as ``(operator, skill)`` pairs, each skill checked."""
    if operators is None:
        return list(DEFAULT_OPERATORS)
    if isinstance(operators, Mapping):
        items = list(operators.items())
    else:
        items = []
        for op in operators:
            if isinstance(op, str):
                # A bare skill name gives an anonymous operator of that skill.
                items.append((f"op{len(items) + 1}", op))
            else:
                name, skill = op
                items.append((str(name), str(skill)))
    if not items:
        raise ValueError("operators must not be empty")
    for name, skill in items:
        if skill not in _SKILL_PARAMS:
            raise ValueError(
                f"operator {name!r} has unknown skill {skill!r}: expected one of "
                f"{', '.join(SKILLS)}"
            )
    return items
