"""Simulators: seeded determinism, shapes, ground-truth consistency, physical sanity."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from tsc.synthetic import (
    GESTURES,
    SIM_ARMS,
    TASKS,
    SurgicalDemo,
    simulate_task,
    switched_linear_system,
    task_steps,
)

# --- the paper's switched linear system -----------------------------------------------------


def test_switched_system_is_seeded_and_shapes_match() -> None:
    a = switched_linear_system(4, noise=0.1, spurious_rate=0.5, loop_rate=0.5, seed=7)
    b = switched_linear_system(4, noise=0.1, spurious_rate=0.5, loop_rate=0.5, seed=7)
    c = switched_linear_system(4, noise=0.1, spurious_rate=0.5, loop_rate=0.5, seed=8)
    assert len(a.demos) == 4
    for xa, xb, ya in zip(a.demos, b.demos, a.labels, strict=True):
        np.testing.assert_array_equal(xa, xb)
        assert xa.ndim == 2 and xa.shape[1] == 2
        assert ya.shape == (xa.shape[0],)
    assert any(not np.array_equal(x, y) if x.shape == y.shape else True
               for x, y in zip(a.demos, c.demos, strict=True))
    demos, labels = a  # unpacks like (X, y)
    assert demos is a.demos and labels is a.labels


def test_switched_system_ground_truth_is_two_contiguous_regimes() -> None:
    data = switched_linear_system(10, noise=0.0, seed=1)
    switches = []
    for y, tr, sp, lp in zip(data.labels, data.transitions, data.spurious, data.loops,
                             strict=True):
        # Labels are 0...0 1...1 and the transition is the first frame of regime 1.
        assert set(np.unique(y)) == {0, 1}
        assert np.all(np.diff(y) >= 0)
        assert tr.tolist() == [int(np.argmax(y == 1))]
        assert not sp.any() and lp == []
        switches.append(int(tr[0]))
    # The switch is state dependent, so its frame varies across demos.
    assert len(set(switches)) > 1


def test_switched_system_regimes_follow_their_dynamics_without_noise() -> None:
    data = switched_linear_system(3, noise=0.0, seed=2, process_noise=0.0)
    for x, y in zip(data.demos, data.labels, strict=True):
        # Regime 0 spirals into the origin: a constant contraction and rotation per step.
        r0 = x[y == 0]
        ratio = np.linalg.norm(r0[1:], axis=1) / np.linalg.norm(r0[:-1], axis=1)
        np.testing.assert_allclose(ratio, ratio[0], rtol=1e-9)
        assert ratio[0] < 1
        turn = np.arctan2(r0[1:, 1], r0[1:, 0]) - np.arctan2(r0[:-1, 1], r0[:-1, 0])
        np.testing.assert_allclose(np.mod(turn, 2 * np.pi), 2 * np.pi - 0.25, atol=1e-9)
        # The switch happens near the origin; regime 1 then heads straight for (2.5, -1.5).
        assert np.linalg.norm(r0[-1]) < 0.6
        d1 = x[y == 1] - [2.5, -1.5]
        ratio1 = np.linalg.norm(d1[1:], axis=1) / np.linalg.norm(d1[:-1], axis=1)
        np.testing.assert_allclose(ratio1, ratio1[0], rtol=1e-9)
        cos = np.sum(d1[1:] * d1[:-1], axis=1) / np.linalg.norm(d1[1:], axis=1) \
            / np.linalg.norm(d1[:-1], axis=1)
        np.testing.assert_allclose(cos, 1.0, atol=1e-9)


def test_switched_system_noise_level_is_the_observation_std() -> None:
    clean = switched_linear_system(5, noise=0.0, seed=3)
    noisy = switched_linear_system(5, noise=0.2, seed=3)
    resid = np.concatenate([n - c for n, c in zip(noisy.demos, clean.demos, strict=True)])
    assert resid.std() == pytest.approx(0.2, rel=0.15)


def test_spurious_regimes_and_loops_are_marked() -> None:
    data = switched_linear_system(40, noise=0.0, spurious_rate=1.0, loop_rate=1.0, seed=4)
    n_base = switched_linear_system(40, noise=0.0, seed=4)
    for x, y, sp, lp in zip(data.demos, data.labels, data.spurious, data.loops, strict=True):
        assert sp.any(), "spurious_rate=1 puts a spurious stretch in every demo"
        # The spurious stretch is contiguous and labelled with the regime it replaced.
        idx = np.flatnonzero(sp)
        assert np.all(np.diff(idx) == 1)
        assert len(np.unique(y[idx])) == 1
        assert len(lp) == 1
        start, end = lp[0]
        assert 0 <= start < end <= len(y)
        assert len(np.unique(y[start:end])) == 1
        # After a loop the state returns close to the regime's start.
        if not (sp[start] or sp[end]):
            assert np.linalg.norm(x[end] - x[start]) < 0.05
    # Loops make demos longer than the loop-free ones on average.
    assert np.mean([len(v) for v in data.demos]) > np.mean([len(v) for v in n_base.demos])


@pytest.mark.parametrize("kwargs, match", [
    ({"n_demos": 0}, "n_demos"),
    ({"n_demos": 2, "spurious_rate": 1.5}, "spurious_rate"),
    ({"n_demos": 2, "loop_rate": -0.1}, "loop_rate"),
    ({"n_demos": 2, "noise": -1.0}, "noise"),
    ({"n_demos": 2, "length": 5}, "length"),
])
def test_switched_system_rejects_bad_arguments(kwargs: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        switched_linear_system(**kwargs)


# --- surgical tasks -------------------------------------------------------------------------


@pytest.fixture(scope="module")
def demos_by_task() -> dict[str, list[SurgicalDemo]]:
    return {task: simulate_task(task, 8, seed=11) for task in TASKS}


def test_surgical_demo_has_the_design_fields() -> None:
    names = [f.name for f in dataclasses.fields(SurgicalDemo)]
    assert names == ["task", "procedure_id", "operator", "skill", "rate_hz", "t_s", "arms",
                     "gesture", "regimes", "true_transitions", "loops"]


def test_simulate_task_is_seeded() -> None:
    a = simulate_task("suturing", 2, seed=5)
    b = simulate_task("suturing", 2, seed=5)
    c = simulate_task("suturing", 2, seed=6)
    for da, db in zip(a, b, strict=True):
        np.testing.assert_array_equal(da.arms["PSM1"]["position"], db.arms["PSM1"]["position"])
        np.testing.assert_array_equal(da.gesture, db.gesture)
        assert da.procedure_id == db.procedure_id
    assert a[0].n_frames != c[0].n_frames or not np.array_equal(
        a[0].arms["PSM1"]["position"], c[0].arms["PSM1"]["position"])


@pytest.mark.parametrize("task", TASKS)
def test_shapes_units_and_quaternions(demos_by_task: dict, task: str) -> None:
    for d in demos_by_task[task]:
        n = d.n_frames
        assert d.task == task and d.rate_hz == 100.0
        np.testing.assert_allclose(np.diff(d.t_s), 1 / 100.0)
        assert d.t_s[0] == 0.0
        assert set(d.arms) == set(SIM_ARMS)
        for arm in SIM_ARMS:
            a = d.arms[arm]
            assert a["position"].shape == (n, 3) and a["position"].dtype == np.float64
            assert a["orientation"].shape == (n, 4)
            np.testing.assert_allclose(np.linalg.norm(a["orientation"], axis=1), 1.0,
                                       atol=1e-9)
            assert a["jaw"].shape == (n,) and a["grasp"].shape == (n,)
            assert a["grasp"].dtype == bool
            assert a["penetration"].shape == (n,)
            assert np.all(a["penetration"] >= 0) and a["penetration"].max() < 0.03
            # A ~5-10 cm workspace, in metres.
            extent = a["position"].max(axis=0) - a["position"].min(axis=0)
            assert np.all(extent < 0.12) and extent.max() > 0.03
            for v in a.values():
                assert np.isfinite(v.astype(float)).all()
            # Jaws nearly closed while grasping, open otherwise (except scissors cutting).
            if task != "circle_cutting":
                assert a["jaw"][a["grasp"]].mean() < 0.2 < a["jaw"][~a["grasp"]].mean()
        assert d.gesture.shape == (n,) and d.regimes.shape == (n,)


@pytest.mark.parametrize("task", TASKS)
def test_gestures_cover_every_frame_and_match_the_steps(demos_by_task: dict, task: str
                                                        ) -> None:
    steps = task_steps(task)
    for d in demos_by_task[task]:
        assert all(g in GESTURES for g in d.gesture), "every frame carries a known gesture"
        assert d.regimes.min() == 0 and d.regimes.max() == len(steps) - 1
        # The gesture of a frame is the gesture of its sub-task step.
        expected = np.array([steps[r][1] for r in d.regimes], dtype=object)
        np.testing.assert_array_equal(d.gesture, expected)


@pytest.mark.parametrize("task", TASKS)
def test_true_transitions_are_the_regime_changes_outside_loops(demos_by_task: dict,
                                                               task: str) -> None:
    n_steps = len(task_steps(task))
    for d in demos_by_task[task]:
        changes = np.flatnonzero(np.diff(d.regimes) != 0) + 1
        inside = {int(c) for lo, hi in d.loops for c in changes if lo <= c < hi}
        assert d.true_transitions.dtype.kind == "i"
        assert np.all(np.diff(d.true_transitions) > 0)
        assert set(d.true_transitions.tolist()) == set(changes.tolist()) - inside
        # After compaction the task runs through its steps once, in order.
        assert len(d.true_transitions) == n_steps - 1
        kept = d.regimes[np.concatenate([[0], d.true_transitions])]
        np.testing.assert_array_equal(kept, np.arange(n_steps))
        # The retry (the loop's end) is the transition kept; the failed attempt's is not.
        for lo, hi in d.loops:
            assert hi in d.true_transitions and lo not in d.true_transitions


def test_suturing_scale_and_skill_effects(demos_by_task: dict) -> None:
    demos = demos_by_task["suturing"]
    durations = {d.skill: [] for d in demos}
    for d in demos:
        durations[d.skill].append(d.t_s[-1])
        assert 45.0 <= d.t_s[-1] <= 150.0
    assert np.mean(durations["expert"]) < np.mean(durations["novice"])
    many = simulate_task("suturing", 40, seed=2, operators=["novice"])
    few = simulate_task("suturing", 40, seed=2, operators=["expert"])
    assert sum(len(d.loops) for d in many) > sum(len(d.loops) for d in few)
    for d in many:
        for lo, hi in d.loops:
            # A loop is a failed push (G3) then a re-positioning (G2) before the retry.
            assert d.gesture[lo] == "G3" and d.gesture[hi] == "G3"
            assert "G2" in set(d.gesture[lo:hi])


def test_transitions_are_visible_in_the_signals(demos_by_task: dict) -> None:
    """Each true suturing boundary toggles grasp or penetration or turns the motion."""
    for d in demos_by_task["suturing"]:
        bounds = np.concatenate([[0], d.true_transitions, [d.n_frames]])
        for prev, tr, nxt in zip(bounds[:-2], bounds[1:-1], bounds[2:], strict=True):
            # Compare the second half of the sub-task before with the first half after.
            lo, hi = (prev + tr) // 2, (tr + nxt) // 2
            changed = False
            for arm in SIM_ARMS:
                a = d.arms[arm]
                changed |= bool(a["grasp"][lo:tr].any() != a["grasp"][tr:hi].any())
                changed |= bool(a["grasp"][lo:tr].all() != a["grasp"][tr:hi].all())
                changed |= bool((a["penetration"][lo:tr].max() > 5e-4)
                                != (a["penetration"][tr:hi].max() > 5e-4))
                before = a["position"][tr] - a["position"][lo]
                after = a["position"][hi] - a["position"][tr]
                nb, na = np.linalg.norm(before), np.linalg.norm(after)
                if nb > 0.003 and na > 0.003:
                    changed |= bool(before @ after / (nb * na) < 0.7)
                elif max(nb, na) > 0.003:
                    changed = True  # starts or stops moving
            assert changed, f"{d.procedure_id}: no visible change at frame {tr}"


def test_suturing_penetration_happens_during_pushes(demos_by_task: dict) -> None:
    for d in demos_by_task["suturing"]:
        pen = d.arms["PSM1"]["penetration"] > 0.0005
        assert pen.any()
        assert set(d.gesture[pen]) == {"G3"}


def test_operators_are_assigned_in_turn_and_procedure_ids_are_unique_across_tasks() -> None:
    demos = simulate_task("needle_passing", 3, seed=1, operators={"X": "expert", "Y": "novice"})
    assert [(d.operator, d.skill) for d in demos] == [("X", "expert"), ("Y", "novice"),
                                                      ("X", "expert")]
    assert len({d.procedure_id for d in demos}) == 3
    other = simulate_task("suturing", 3, seed=1, operators={"X": "expert", "Y": "novice"})
    assert not {d.procedure_id for d in demos} & {d.procedure_id for d in other}


def test_lower_rate_gives_fewer_frames() -> None:
    d30 = simulate_task("circle_cutting", 1, seed=3, rate_hz=30.0)[0]
    d100 = simulate_task("circle_cutting", 1, seed=3, rate_hz=100.0)[0]
    assert d30.rate_hz == 30.0
    assert d30.n_frames == pytest.approx(d100.n_frames * 0.3, rel=0.1)


@pytest.mark.parametrize("kwargs, match", [
    ({"task": "knitting", "n_demos": 1}, "unknown task 'knitting'"),
    ({"task": "suturing", "n_demos": -1}, "n_demos"),
    ({"task": "suturing", "n_demos": 1, "rate_hz": 0.0}, "rate_hz"),
    ({"task": "suturing", "n_demos": 1, "operators": [("A", "guru")]}, "unknown skill 'guru'"),
    ({"task": "suturing", "n_demos": 1, "operators": []}, "operators"),
])
def test_simulate_task_rejects_bad_arguments(kwargs: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        simulate_task(**kwargs)


@pytest.mark.slow
def test_circle_cutting_is_segmented_with_the_papers_right_arm_features(tmp_path) -> None:
    """Circle cutting through the demo's path (recordings -> 10 Hz -> features), with the
    paper's state for this task (section 5.2: the left arm only holds the gauze and is
    excluded): the simulator's 6 true transitions are found (boundary F1 >= 0.5 at +-1 s)
    and several clusters are kept. With the left arm's pose in the state too, its per-demo
    holding position (constant while the right arm cuts) splits the transition states by demo
    and every cluster is pruned (boundary F1 0.00): see the lead's report."""
    from flows.training_flow import _estimator, model_params
    from ingest.align import align_recording
    from ingest.features import build_task_features
    from ingest.reader import read_recording
    from ingest.writer import DEFAULT_START_NS, write_demo
    from tsc.metrics import boundary_scores

    demos = simulate_task("circle_cutting", 9, seed=0)
    tables, times = {}, []
    for k, d in enumerate(demos):
        path = write_demo(tmp_path / f"{d.procedure_id}.mcap", d, seed=k)
        tab = align_recording(read_recording(path), rate_hz=10.0).table
        tables[d.procedure_id] = tab
        times.append((tab.column("t_ns").to_numpy() - DEFAULT_START_NS) / 1e9)
    feats, scaler = build_task_features(tables)
    right = [j for j, c in enumerate(scaler.columns) if c.startswith("psm1_")]
    assert len(right) == 9
    xs = [feats[d.procedure_id][:, right] for d in demos]
    # the pipeline's TSC
    m = _estimator(model_params(delta=0.1), [scaler.columns[j] for j in right]).fit(xs, times=times)
    pred = [[times[k][s.frame] for s in m.transition_states_ if s.demo == k
             and s.status == "kept"] for k in range(len(demos))]
    truth = [d.t_s[d.true_transitions] for d in demos]
    assert all(len(t) == 6 for t in truth)
    prf = boundary_scores(truth, pred, tolerance=1.0)
    assert prf.f1 >= 0.5, prf
    assert 4 <= sum(not c.pruned for c in m.clusters_) <= 12
