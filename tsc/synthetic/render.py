"""A plan made into per-frame recordings: each step's clock at the operator's pace (with any
pause), the arms' positions, orientations, grasps, penetration and jaw angle, tremor and
sensor noise on top, and the ground truth (sub-task regimes, gestures, true transitions,
loops): :func:`_render`."""

from __future__ import annotations

import numpy as np

from tsc.labels import label_changes
from tsc.synthetic.motion import _bezier, _min_jerk, _quat_from_rotvec, _slerp, _time_scaling
from tsc.synthetic.plans import _Step
from tsc.synthetic.skills import _Skill
from tsc.synthetic.tasks import LEFT_ARM, RIGHT_ARM, SIM_ARMS

_JAW_OPEN = 0.9  # rad
_JAW_CLOSED = 0.05  # rad, jaws on a needle
_JAW_RAMP_S = 0.25  # jaw closes over this long before a grasp / opens after a release


def _tremor(n: int, sigma: float, rng: np.random.Generator, rate_hz: float) -> np.ndarray:
    """Slow physiological wander: AR(1) with ~0.5 s correlation, stationary std ``sigma``."""
    a = np.exp(-1.0 / (0.5 * rate_hz))
    e = rng.normal(0.0, sigma * np.sqrt(1 - a * a), (n, 3))
    out = np.empty((n, 3))
    acc = rng.normal(0.0, sigma, 3)
    for t in range(n):
        acc = a * acc + e[t]
        out[t] = acc
    return out


def _step_clock(st: _Step, rng: np.random.Generator, sk: _Skill, rate_hz: float
                ) -> tuple[int, np.ndarray]:
    """A step's frame count (its duration at the operator's pace, plus any pause) and its
    time scaling over those frames."""
    dur = st.duration * sk.duration_scale * max(0.5, 1 + rng.normal(0.0, sk.duration_jitter))
    n = max(int(round(dur * rate_hz)), 10)
    pause = None
    if rng.random() < sk.pause_prob:
        hold = int(round(rng.uniform(0.6, 1.5) * rate_hz))
        n += hold
        pause = (float(rng.uniform(0.3, 0.7)), hold)
    return n, _time_scaling(n, pause)


def _penetration(mode: tuple, p: np.ndarray, s: np.ndarray, n: int, rng: np.random.Generator
                 ) -> np.ndarray:
    """One arm's penetration depth over a step's ``n`` frames (``_Step.penetration``'s
    ``mode``; ``p`` the arm's positions, ``s`` the step's time scaling)."""
    if mode[0] == "depth":
        # Truncated depth past the surface (kinematic, as in the paper).
        _, axis, level, sign = mode
        return np.clip(sign * (p[:, axis] - level), 0.0, 0.02)
    if mode[0] == "residual":
        # The needle is still in the tissue when the left arm takes it: the depth
        # drops from a few mm to 0 over the first third of the pull.
        d0 = rng.uniform(0.003, 0.005)
        return np.clip(d0 * (1 - s / 0.33), 0.0, None)
    return np.zeros(n)


def _noisy_orientation(q: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Measured orientations: noise, renormalised, the sign kept continuous."""
    q = q + rng.normal(0.0, 0.002, q.shape)
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    # Keep the quaternion sign continuous (q and -q are the same rotation).
    flips = np.sign(np.sum(q[1:] * q[:-1], axis=1))
    q[1:] *= np.cumprod(np.where(flips == 0, 1.0, flips))[:, None]
    return q


def _render(plan: list[_Step], failed_at: list[int], rng: np.random.Generator, sk: _Skill,
            rate_hz: float) -> dict[str, object]:
    """Turn a plan into per-frame arrays."""
    home = {RIGHT_ARM: np.array([0.045, -0.03, 0.05]), LEFT_ARM: np.array([-0.045, 0.03, 0.05])}
    cur_pos = {a: home[a] + rng.normal(0.0, 0.002, 3) for a in SIM_ARMS}
    cur_q = {a: _quat_from_rotvec(np.array([np.pi, 0.0, 0.0])) for a in SIM_ARMS}
    cur_grasp = {a: False for a in SIM_ARMS}
    pos: dict[str, list[np.ndarray]] = {a: [] for a in SIM_ARMS}
    quat: dict[str, list[np.ndarray]] = {a: [] for a in SIM_ARMS}
    grasp: dict[str, list[np.ndarray]] = {a: [] for a in SIM_ARMS}
    pen: dict[str, list[np.ndarray]] = {a: [] for a in SIM_ARMS}
    cut: dict[str, list[np.ndarray]] = {a: [] for a in SIM_ARMS}
    gestures: list[np.ndarray] = []
    regimes: list[np.ndarray] = []
    starts: list[int] = []
    frame = 0
    for st in plan:
        n, s = _step_clock(st, rng, sk, rate_hz)
        starts.append(frame)
        for a in SIM_ARMS:
            if a in st.moves:
                p = _bezier([cur_pos[a], *st.moves[a]], s)
                q1 = _quat_from_rotvec(st.rot[a])
                q = _slerp(cur_q[a], q1, s)
                cur_pos[a], cur_q[a] = p[-1].copy(), q[-1].copy()
            else:
                p = np.repeat(cur_pos[a][None, :], n, axis=0)
                q = np.repeat(cur_q[a][None, :], n, axis=0)
            pos[a].append(p)
            quat[a].append(q)
            grasp[a].append(np.full(n, st.grasp[a], dtype=bool))
            pen[a].append(_penetration(st.penetration.get(a, ("",)), p, s, n, rng))
            cut[a].append(np.full(n, st.cutting and a == RIGHT_ARM))
            cur_grasp[a] = st.grasp[a]
        gestures.append(np.full(n, st.gesture, dtype=object))
        regimes.append(np.full(n, st.step, dtype=np.int64))
        frame += n
    total = frame
    arms: dict[str, dict[str, np.ndarray]] = {}
    for a in SIM_ARMS:
        p = np.concatenate(pos[a]) + _tremor(total, sk.tremor_m, rng, rate_hz)
        p += rng.normal(0.0, 0.00002, p.shape)  # encoder / kinematics noise, 20 um
        q = _noisy_orientation(np.concatenate(quat[a]), rng)
        g = np.concatenate(grasp[a])
        jaw = _jaw_from_grasp(g, np.concatenate(cut[a]), rate_hz, rng)
        arms[a] = {"position": p, "orientation": q, "jaw": jaw, "grasp": g,
                   "penetration": np.concatenate(pen[a])}
    regime_arr = np.concatenate(regimes)
    changes = label_changes(regime_arr)
    loops: list[tuple[int, int]] = []
    for i in failed_at:
        # failed attempt at plan[i], re-position at plan[i + 1], retry at plan[i + 2].
        loops.append((starts[i], starts[i + 2]))
    compacted = {c for lo, hi in loops for c in changes if lo <= c < hi}
    true_tr = np.array([c for c in changes if c not in compacted], dtype=np.int64)
    return {"arms": arms, "gesture": np.concatenate(gestures), "regimes": regime_arr,
            "true_transitions": true_tr, "loops": loops, "n": total}


def _jaw_from_grasp(grasp: np.ndarray, cutting: np.ndarray, rate_hz: float,
                    rng: np.random.Generator) -> np.ndarray:
    """Jaw angle: closes in the ramp before a grasp starts, opens after a release.

    While cutting, scissors open and close at about 1.2 Hz.
    """
    target = np.where(grasp, _JAW_CLOSED, _JAW_OPEN).astype(float)
    ramp = max(int(round(_JAW_RAMP_S * rate_hz)), 1)
    jaw = target.copy()
    edges = np.flatnonzero(np.diff(grasp.astype(int)) != 0) + 1
    for e in edges:
        lo = e - ramp if grasp[e] else e
        lo = max(lo, 0)
        hi = min(lo + ramp, jaw.shape[0])
        a, b = (_JAW_OPEN, _JAW_CLOSED) if grasp[e] else (_JAW_CLOSED, _JAW_OPEN)
        jaw[lo:hi] = a + (b - a) * _min_jerk(hi - lo + 1)[1:]
    if cutting.any():
        t = np.arange(jaw.shape[0]) / rate_hz
        phase = rng.uniform(0, 2 * np.pi)
        cyc = 0.25 + 0.2 * np.cos(2 * np.pi * 1.2 * t + phase)
        jaw = np.where(cutting, cyc, jaw)
    return jaw + rng.normal(0.0, 0.005, jaw.shape)
