"""The surgical procedure generator: :func:`simulate_task` gives bimanual dVRK-like
demonstrations of a task (:class:`SurgicalDemo`) with ground truth, one operator of the roster
after another."""

from __future__ import annotations

import zlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from tsc.synthetic.plans import _circle_cutting_plan, _insert_retries, _suturing_like_plan
from tsc.synthetic.render import _render
from tsc.synthetic.skills import _SKILL_PARAMS, _operator_list
from tsc.synthetic.tasks import task_steps


@dataclass
class SurgicalDemo:
    """One simulated procedure (DESIGN.md section "tsc.synthetic.SurgicalDemo").

    ``arms[arm]`` holds ``position (T,3) m``, ``orientation (T,4)`` xyzw unit quaternion,
    ``jaw (T,) rad``, ``grasp (T,) bool``, ``penetration (T,) m`` (0 unless penetrating).
    ``regimes[t]`` is the index of the true sub-task step (into ``task_steps(task)``) at frame
    ``t``; ``true_transitions`` are the frames where the sub-task changes, except those that
    loop compaction removes: each ``loops`` entry ``(start, end)`` spans a failed attempt and
    the re-positioning after it (``start`` = first frame of the failed attempt, ``end`` = first
    frame of the successful retry); the changes at frames in ``[start, end)`` are compacted
    away and ``end`` stays a true transition. This matches the estimator's compaction, where
    the last repetition stands for the whole loop.
    """

    task: str
    procedure_id: str
    operator: str
    skill: str
    rate_hz: float
    t_s: np.ndarray
    arms: dict[str, dict[str, np.ndarray]]
    gesture: np.ndarray
    regimes: np.ndarray
    true_transitions: np.ndarray
    loops: list[tuple[int, int]] = field(default_factory=list)

    @property
    def n_frames(self) -> int:
        return int(self.t_s.shape[0])


def simulate_task(
    task: str,
    n_demos: int,
    seed: int | None = 0,
    rate_hz: float = 100.0,
    operators: Sequence[tuple[str, str]] | Mapping[str, str] | Sequence[str] | None = None,
) -> list[SurgicalDemo]:
    """Simulate ``n_demos`` bimanual demonstrations of ``task`` with ground truth.

    ``task`` is ``"suturing"`` (4 throws), ``"needle_passing"`` (4 rings) or
    ``"circle_cutting"``. ``operators`` is a list of ``(operator, skill)`` pairs, a mapping
    operator -> skill, or a list of skill names; demos cycle through it (default: a JIGSAWS-like
    roster of 8 operators). Skill sets speed (experts are faster), positional tremor, the
    chance of a retried insertion (a loop) and of a spurious pause mid-motion.
    """
    task_steps(task)  # validates the task name
    if n_demos < 0:
        raise ValueError(f"n_demos must be >= 0, got {n_demos}")
    if not rate_hz > 0:
        raise ValueError(f"rate_hz must be > 0, got {rate_hz}")
    ops = _operator_list(operators)
    # Mix the task into the seed so that tasks simulated with one seed differ.
    rng = np.random.default_rng(None if seed is None else [seed, zlib.crc32(task.encode())])
    demos = []
    for i in range(n_demos):
        operator, skill = ops[i % len(ops)]
        sk = _SKILL_PARAMS[skill]
        if task == "circle_cutting":
            plan, failed = _circle_cutting_plan(rng, sk), []
        else:
            plan, failed = _insert_retries(_suturing_like_plan(task, rng, sk), rng, sk)
        r = _render(plan, failed, rng, sk, rate_hz)
        n = int(r["n"])  # type: ignore[call-overload]
        demos.append(SurgicalDemo(
            task=task,
            procedure_id=f"{task}_s{seed}_{operator}{i + 1:03d}",
            operator=operator,
            skill=skill,
            rate_hz=float(rate_hz),
            t_s=np.arange(n, dtype=np.float64) / rate_hz,
            arms=r["arms"],  # type: ignore[arg-type]
            gesture=r["gesture"],  # type: ignore[arg-type]
            regimes=r["regimes"],  # type: ignore[arg-type]
            true_transitions=r["true_transitions"],  # type: ignore[arg-type]
            loops=r["loops"],  # type: ignore[arg-type]
        ))
    return demos
