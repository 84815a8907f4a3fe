"""Each task's script as a plan: the sequence of sub-task steps with the arms' waypoints,
target orientations, grasps and penetration, for suturing / needle passing
(:func:`_suturing_like_plan`) and circle cutting (:func:`_circle_cutting_plan`), and the
retried insertions (loops) an operator's skill inserts into a plan (:func:`_insert_retries`)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from tsc.synthetic.skills import _Skill
from tsc.synthetic.tasks import LEFT_ARM, RIGHT_ARM, task_steps

_SURFACE_Z = 0.0  # tissue phantom surface (m) in the simulated workspace frame
_BELOW_SURFACE = ("depth", 2, _SURFACE_Z, -1.0)


@dataclass
class _Step:
    """One sub-task occurrence in a plan being built."""

    step: int  # index into task_steps(task)
    gesture: str
    duration: float  # seconds of motion, before skill scaling
    moves: dict[str, list[np.ndarray]]  # arm -> control points after the current position
    rot: dict[str, np.ndarray]  # arm -> rotation vector of the target orientation
    grasp: dict[str, bool]  # held during the step
    # arm -> ("depth", axis, level, sign): truncated depth sign * (p[axis] - level) >= 0, or
    # ("residual",): the needle still in the tissue when the left arm takes it.
    penetration: dict[str, tuple] = field(default_factory=dict)
    cutting: bool = False  # scissors jaw cycles (circle cutting)


def _throw(task: str, x: float, p: Callable[..., np.ndarray], down: np.ndarray
           ) -> tuple[np.ndarray, np.ndarray, list[np.ndarray], np.ndarray, tuple, list]:
    """One throw at insertion point ``x``: (entry, exit, push path, push rotation, push
    penetration, pull path), through tissue (suturing) or a ring (needle passing)."""
    if task == "suturing":
        entry = p(x, -0.006, _SURFACE_Z)
        exit_ = p(x, 0.006, _SURFACE_Z)
        # The needle tip arcs below the surface (penetration) and out the other side.
        push_path = [p(x, -0.003, _SURFACE_Z - 0.010), exit_]
        push_rot = down + [0.9, 0.0, 0.0]
        pull_path = [p(x - 0.01, 0.02, _SURFACE_Z + 0.03), p(x - 0.025, 0.03, 0.045)]
        return entry, exit_, push_path, push_rot, _BELOW_SURFACE, pull_path
    ring_z = _SURFACE_Z + 0.015
    entry = p(x, -0.012, ring_z)
    exit_ = p(x, 0.010, ring_z + 0.002)
    push_path = [p(x, 0.0, ring_z - 0.004), exit_]
    push_rot = down + [0.0, 0.0, 0.8]
    # No tissue: "penetration" is the needle's depth past the ring's plane.
    push_pen = ("depth", 1, float(entry[1]) + 0.012, 1.0)
    pull_path = [p(x - 0.005, 0.03, ring_z + 0.01), p(x - 0.02, 0.035, 0.04)]
    return entry, exit_, push_path, push_rot, push_pen, pull_path


def _suturing_like_plan(task: str, rng: np.random.Generator, sk: _Skill) -> list[_Step]:
    """Plan for suturing (needle arcs through a tissue phantom) or needle passing (rings)."""
    steps = task_steps(task)
    idx = {name: i for i, (name, _) in enumerate(steps)}
    path_noise = sk.path_noise_m

    def p(*xyz: float) -> np.ndarray:
        return np.asarray(xyz, dtype=float) + rng.normal(0.0, path_noise, 3)

    plan: list[_Step] = []
    needle = p(0.035, -0.01, _SURFACE_Z + 0.004)
    handoff = p(0.0, 0.0, _SURFACE_Z + 0.035)
    down = np.array([np.pi, 0.0, 0.0])  # tool pointing down at the phantom
    plan.append(_Step(idx["reach_needle"], "G1", 3.0,
                      {RIGHT_ARM: [p(0.04, -0.02, 0.03), needle],
                       LEFT_ARM: [p(-0.03, 0.02, 0.03)]},
                      {RIGHT_ARM: down + [0.0, 0.3, 0.0], LEFT_ARM: down},
                      {RIGHT_ARM: False, LEFT_ARM: False}))
    for k in range(4):
        x = -0.018 + 0.012 * k  # insertion points 1.2 cm apart along the incision
        entry, exit_, push_path, push_rot, push_pen, pull_path = _throw(task, x, p, down)
        wait_left = exit_ + np.array([-0.004, 0.008, 0.006])
        plan.append(_Step(idx[f"position_{k + 1}"], "G2", 3.5,
                          {RIGHT_ARM: [entry + [0.01, -0.01, 0.02], entry],
                           LEFT_ARM: [wait_left + [0.0, 0.0, 0.01], wait_left]},
                          {RIGHT_ARM: down + [0.3, 0.0, 0.0], LEFT_ARM: down + [0.0, 0.3, 0.0]},
                          {RIGHT_ARM: True, LEFT_ARM: False}))
        plan.append(_Step(idx[f"push_{k + 1}"], "G3", 4.0,
                          {RIGHT_ARM: push_path, LEFT_ARM: [exit_ + [-0.002, 0.003, 0.002]]},
                          {RIGHT_ARM: push_rot, LEFT_ARM: down + [0.0, 0.3, 0.0]},
                          {RIGHT_ARM: True, LEFT_ARM: False},
                          penetration={RIGHT_ARM: push_pen}))
        plan.append(_Step(idx[f"pull_{k + 1}"], "G6", 4.0,
                          {LEFT_ARM: pull_path,
                           RIGHT_ARM: [exit_ + [0.02, -0.01, 0.02], p(0.03, -0.015, 0.03)]},
                          {LEFT_ARM: down + [0.4, -0.5, 0.0], RIGHT_ARM: down + [0.0, 0.3, 0.0]},
                          {RIGHT_ARM: False, LEFT_ARM: True},
                          penetration={LEFT_ARM: ("residual",)}))
        if k < 3:
            plan.append(_Step(idx[f"transfer_{k + 1}"], "G4", 3.0,
                              {LEFT_ARM: [handoff + [-0.01, 0.01, 0.01], handoff + [-0.003, 0, 0]],
                               RIGHT_ARM: [handoff + [0.01, -0.01, 0.01], handoff]},
                              {LEFT_ARM: down + [0.0, -0.6, 0.0],
                               RIGHT_ARM: down + [0.0, 0.6, 0.0]},
                              {RIGHT_ARM: False, LEFT_ARM: True}))
    plan.append(_Step(idx["drop_and_end"], "G11", 3.0,
                      {LEFT_ARM: [p(-0.04, 0.03, 0.05)], RIGHT_ARM: [p(0.04, -0.03, 0.05)]},
                      {LEFT_ARM: down, RIGHT_ARM: down},
                      {RIGHT_ARM: False, LEFT_ARM: False}))
    return plan


def _circle_cutting_plan(rng: np.random.Generator, sk: _Skill) -> list[_Step]:
    """Plan for circle cutting: the right arm cuts a 5 cm circle, the left holds the gauze."""
    idx = {name: i for i, (name, _) in enumerate(task_steps("circle_cutting"))}
    path_noise = sk.path_noise_m
    r = 0.025
    c = np.array([0.0, 0.0, _SURFACE_Z])

    def on_circle(theta: float, depth: float = 0.0) -> np.ndarray:
        return c + [r * np.cos(theta), r * np.sin(theta), -depth] + rng.normal(0.0, path_noise, 3)

    def arc(t0: float, t1: float, depth: float, n: int = 4) -> list[np.ndarray]:
        # Control points slightly outside the circle so the Bezier hugs the arc.
        ts = np.linspace(t0, t1, n + 1)[1:]
        return [on_circle(t, depth) for t in ts]

    down = np.array([np.pi, 0.0, 0.0])
    hold = c + np.array([-0.035, 0.02, 0.002]) + rng.normal(0.0, path_noise, 3)
    notch = -np.pi / 2
    d = 0.002
    plan = [
        _Step(idx["approach"], "G1", 3.0,
              {RIGHT_ARM: [on_circle(notch) + [0.02, -0.02, 0.03], on_circle(notch)
                           + [0.0, -0.004, 0.001]],
               LEFT_ARM: [hold + [0.0, 0.0, 0.01], hold]},
              {RIGHT_ARM: down + [0.0, 0.4, 0.0], LEFT_ARM: down},
              {RIGHT_ARM: False, LEFT_ARM: True}),
        _Step(idx["notch"], "G3", 2.5,
              {RIGHT_ARM: [on_circle(notch, d)]},
              {RIGHT_ARM: down + [0.3, 0.4, 0.0]},
              {RIGHT_ARM: True, LEFT_ARM: True}, penetration={RIGHT_ARM: _BELOW_SURFACE},
              cutting=True),
        _Step(idx["cut_clockwise"], "G5", 8.0,
              {RIGHT_ARM: arc(notch, notch - np.pi, d, 6)},
              {RIGHT_ARM: down + [0.3, 0.4, -1.2]},
              {RIGHT_ARM: True, LEFT_ARM: True}, penetration={RIGHT_ARM: _BELOW_SURFACE},
              cutting=True),
        _Step(idx["cross_over"], "G8", 4.0,
              {RIGHT_ARM: [on_circle(np.pi / 2) + [0.0, 0.0, 0.025],
                           on_circle(-np.pi / 2) + [0.0, 0.0, 0.02],
                           on_circle(notch) + [0.0, -0.002, 0.001]]},
              {RIGHT_ARM: down + [0.0, 0.4, 1.0]},
              {RIGHT_ARM: False, LEFT_ARM: True}),
        _Step(idx["cut_counterclockwise"], "G5", 7.0,
              {RIGHT_ARM: arc(notch, notch + 0.9 * np.pi, d, 6)},
              {RIGHT_ARM: down + [-0.3, 0.4, 1.2]},
              {RIGHT_ARM: True, LEFT_ARM: True}, penetration={RIGHT_ARM: _BELOW_SURFACE},
              cutting=True),
        _Step(idx["connect"], "G3", 2.5,
              {RIGHT_ARM: arc(notch + 0.9 * np.pi, notch + np.pi, d, 1)},
              {RIGHT_ARM: down + [-0.3, 0.0, 1.4]},
              {RIGHT_ARM: True, LEFT_ARM: True}, penetration={RIGHT_ARM: _BELOW_SURFACE},
              cutting=True),
        _Step(idx["retract"], "G11", 3.0,
              {RIGHT_ARM: [c + [0.04, -0.03, 0.05]], LEFT_ARM: [hold + [0.0, 0.0, 0.03]]},
              {RIGHT_ARM: down, LEFT_ARM: down},
              {RIGHT_ARM: False, LEFT_ARM: False}),
    ]
    return plan


def _insert_retries(plan: list[_Step], rng: np.random.Generator, sk: _Skill
                    ) -> tuple[list[_Step], list[int]]:
    """Insert failed insertions (push partly, back out, re-position) before some pushes.

    Returns the new plan and, for each retry, the plan index of its failed attempt.
    """
    out: list[_Step] = []
    failed_at: list[int] = []
    for i, st in enumerate(plan):
        is_push = st.gesture == "G3" and i > 0 and plan[i - 1].gesture == "G2"
        if is_push and rng.random() < sk.retry_prob:
            prev = plan[i - 1]
            entry = prev.moves[RIGHT_ARM][-1]
            target = st.moves[RIGHT_ARM][0]
            partial = entry + rng.uniform(0.3, 0.5) * (target - entry)
            failed_at.append(len(out))
            out.append(_Step(st.step, st.gesture, 0.5 * st.duration, {RIGHT_ARM: [partial]},
                             dict(st.rot), dict(st.grasp), dict(st.penetration)))
            retry_entry = entry + rng.normal(0.0, 0.0015, 3) * [1, 1, 0]
            out.append(_Step(prev.step, prev.gesture, 0.6 * prev.duration,
                             {RIGHT_ARM: [entry + [0.0, -0.004, 0.008], retry_entry]},
                             dict(prev.rot), dict(prev.grasp)))
            st = _Step(st.step, st.gesture, st.duration,
                       {RIGHT_ARM: [retry_entry + (st.moves[RIGHT_ARM][0] - entry),
                                    *st.moves[RIGHT_ARM][1:]],
                        **{a: m for a, m in st.moves.items() if a != RIGHT_ARM}},
                       st.rot, st.grasp, st.penetration, st.cutting)
        out.append(st)
    return out, failed_at
