"""The mechanism behind TSC on real recordings (issue 9): procedures recorded on different
robot set-ups (each procedure's base shifted by several cm, its tools' orientation rotated by
20-40 degrees) must be segmented as well as the same procedures on one set-up, and a fleet that
mixes both must leave no procedure as a single segment.

Procedures go the product's way: simulator -> MCAP recording -> reader -> 10 Hz alignment ->
task features -> TSC with the training flow's defaults -> boundary F1 at +-1 s against the
simulator's true transitions.
"""

from __future__ import annotations

import numpy as np
import pytest

from tsc.synthetic import simulate_task, with_setup

pytestmark = pytest.mark.slow

N_PROCEDURES = 9
MAX_F1_LOSS = 0.1


def _tables(folder, demos):
    """Kinematics tables (10 Hz) and seconds from the start, through MCAP recordings."""
    from ingest.align import align_recording
    from ingest.reader import read_recording
    from ingest.writer import write_demo

    out = []
    for k, d in enumerate(demos):
        path = write_demo(folder / f"{d.procedure_id}-{k}.mcap", d, seed=k)
        tab = align_recording(read_recording(path), rate_hz=10.0).table
        t_ns = tab.column("t_ns").to_numpy()
        out.append((tab, (t_ns - t_ns[0]) / 1e9, d.t_s[d.true_transitions] - d.t_s[0]))
    return out


def _fit(procedures):
    """TSC with the training flow's defaults on the task features; boundary scores."""
    from flows.training_flow import _estimator, model_params
    from ingest.features import build_task_features
    from tsc.metrics import boundary_scores

    feats, scaler = build_task_features(
        {f"p{k}": tab for k, (tab, _, _) in enumerate(procedures)})
    times = [t for _, t, _ in procedures]
    model = _estimator(model_params(), scaler.columns).fit(list(feats.values()), times=times)
    pred = [t[model.transitions_[k]] for k, t in enumerate(times)]
    return model, boundary_scores([truth for _, _, truth in procedures], pred, tolerance=1.0)


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """The same suturing procedures on one set-up and each on its own, plus 4 procedures
    of another site."""
    folder = tmp_path_factory.mktemp("setups")
    demos = simulate_task("suturing", N_PROCEDURES, seed=0)
    rng = np.random.default_rng(7)
    moved = [with_setup(d, rng) for d in demos]
    other_site = [with_setup(d, rng) for d in simulate_task("suturing", 4, seed=5)]
    return {"demos": demos, "moved": moved, "one_site": _tables(folder, demos),
            "many_sites": _tables(folder, moved), "other_site": _tables(folder, other_site)}


def test_another_set_up_per_procedure_keeps_clusters_and_boundary_f1(recorded):
    demos, moved = recorded["demos"], recorded["moved"]
    shift = np.linalg.norm(moved[0].arms["PSM1"]["position"] - demos[0].arms["PSM1"]["position"],
                           axis=1)
    assert 0.03 <= shift.min() <= shift.max() <= 0.08  # really cm apart
    from scipy.spatial.transform import Rotation

    for d, m in zip(demos, moved, strict=True):  # and each tool really turned by 20-40 degrees
        for arm in d.arms:
            turn = (Rotation.from_quat(d.arms[arm]["orientation"]).inv()
                    * Rotation.from_quat(m.arms[arm]["orientation"])).magnitude()
            assert np.all((np.deg2rad(20) - 1e-9 <= turn) & (turn <= np.deg2rad(40) + 1e-9))
    _, f1_base = _fit(recorded["one_site"])
    other, f1_moved = _fit(recorded["many_sites"])
    print(f"\nboundary F1 one set-up {f1_base.f1:.3f}, per-procedure set-ups {f1_moved.f1:.3f}")
    assert sum(not c.pruned for c in other.clusters_) >= 4 and other.empty_reason_ is None
    assert f1_moved.f1 >= f1_base.f1 - MAX_F1_LOSS


def test_a_fleet_mixing_two_set_ups_leaves_no_procedure_unsegmented(recorded):
    model, prf = _fit([*recorded["one_site"], *recorded["other_site"]])
    print(f"\nmixed fleet: boundary F1 {prf.f1:.3f}, "
          f"transitions per procedure {[t.size for t in model.transitions_]}")
    assert all(t.size > 0 for t in model.transitions_)
    assert all(len(s) > 1 for s in model.segments_)
