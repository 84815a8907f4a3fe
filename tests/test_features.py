"""Features from kinematics: columns, orientation vectors, standardiser, storage."""

from __future__ import annotations

import json

import numpy as np
import pytest

from ingest import lake
from ingest.align import align_recording
from ingest.features import (
    TaskStandardizer,
    all_feature_columns,
    build_task_features,
    orientation_reference,
    procedure_features,
    read_features,
    select_feature_columns,
    write_features,
)
from ingest.types import RecordingData, TopicArrays
from schemas.lake import T_NS, T_S
from schemas.topics import GRASP, JAW, MEASURED_CP, PENETRATION

T0 = 1_700_000_000_000_000_000


def quat_about_z(theta: np.ndarray) -> np.ndarray:
    return np.stack(
        [np.zeros_like(theta), np.zeros_like(theta), np.sin(theta / 2), np.cos(theta / 2)], 1)


def kin(n=60, arms=("PSM1", "PSM2"), vision=True, theta0=0.3, seed=0):
    rng = np.random.default_rng(seed)
    t = T0 + np.arange(n, dtype=np.int64) * 33_333_333
    topics = {}
    for k, arm in enumerate(arms):
        pos = rng.normal(0, 0.01, (n, 3)) + k
        q = quat_about_z(theta0 + np.linspace(0, 0.2, n))
        vals = {s: pos[:, i] for i, s in enumerate("xyz")}
        vals.update({s: q[:, i] for i, s in enumerate(("qx", "qy", "qz", "qw"))})
        topics[MEASURED_CP.topic(arm)] = TopicArrays(MEASURED_CP.topic(arm), t, vals)
        topics[JAW.topic(arm)] = TopicArrays(JAW.topic(arm), t, {"jaw": rng.uniform(0, 1, n)})
        if vision:
            topics[GRASP.topic(arm)] = TopicArrays(
                GRASP.topic(arm), t, {"grasp": np.arange(n) % 2 == 0})
            topics[PENETRATION.topic(arm)] = TopicArrays(
                PENETRATION.topic(arm), t, {"penetration": np.zeros(n)})
    recording = RecordingData("mem://k", "0" * 64, {}, topics)
    return align_recording(recording, rate_hz=30.0).table


ORIENTED = ["psm1_x", "psm1_y", "psm1_z", "psm1_rx", "psm1_ry", "psm1_rz", "psm1_jaw",
            "psm2_x", "psm2_y", "psm2_z", "psm2_rx", "psm2_ry", "psm2_rz", "psm2_jaw"]


def test_default_feature_set_shape_and_order_leaves_orientation_out():
    tab = kin()
    x, cols = procedure_features(tab)
    assert set(cols) < set(all_feature_columns())
    assert not [c for c in cols if c[-2:] in ("rx", "ry", "rz")]
    assert len(cols) == 18 and x.shape == (tab.num_rows, 18) and x.dtype == np.float64
    assert cols[:9] == ["psm1_x", "psm1_y", "psm1_z", "psm1_dx", "psm1_dy", "psm1_dz",
                        "psm1_jaw", "psm1_grasp", "psm1_penetration"]
    np.testing.assert_array_equal(x[:, cols.index("psm1_x")], tab.column("psm1_x").to_numpy())
    np.testing.assert_array_equal(x[:, cols.index("psm2_grasp")][:4], [1, 0, 1, 0])


def test_rotation_vector_known_answer_and_relative_reference():
    tab = kin(theta0=0.3)
    x, cols = procedure_features(tab, ORIENTED)
    theta = x[:, cols.index("psm1_rz")]
    assert theta[0] == pytest.approx(0.3)
    assert np.all(np.diff(theta) >= -1e-12)  # follows the rotation, continuous
    np.testing.assert_allclose(x[:, cols.index("psm1_rx")], 0, atol=1e-12)
    # relative to a reference of 0.3 rad about z, the first frame is the identity
    ref = {"PSM1": quat_about_z(np.array([0.3]))[0].tolist()}
    xr, _ = procedure_features(tab, cols, ref)
    assert xr[0, cols.index("psm1_rz")] == pytest.approx(0.0, abs=1e-12)
    np.testing.assert_allclose(xr[:, cols.index("psm1_rz")], theta - 0.3, atol=1e-9)


def test_rotvec_is_continuous_across_pi_with_reference():
    # A rotation sweeping through 180 degrees: the plain rotation vector wraps, the one
    # relative to the task's mean orientation does not.
    tab = kin(theta0=np.pi - 0.1)  # 0.2 rad sweep across pi
    ref = orientation_reference([tab])
    x, cols = procedure_features(tab, ORIENTED, ref)
    rz = x[:, cols.index("psm1_rz")]
    assert np.abs(np.diff(rz)).max() < 0.05
    assert np.abs(rz).max() < 0.15


def test_sign_flipped_reference_gives_same_features():
    tab = kin()
    ref = orientation_reference([tab])
    neg = {k: [-v for v in q] for k, q in ref.items()}
    np.testing.assert_allclose(procedure_features(tab, ORIENTED, ref)[0],
                               procedure_features(tab, ORIENTED, neg)[0], atol=1e-12)


def test_absent_arms_and_topics_dropped_consistently():
    both = kin(arms=("PSM1", "PSM2"))
    one = kin(arms=("PSM1",), vision=False)
    cols = select_feature_columns([both, one])
    assert cols == ["psm1_x", "psm1_y", "psm1_z", "psm1_dx", "psm1_dy", "psm1_dz", "psm1_jaw"]
    xb, _ = procedure_features(both, cols)
    xo, _ = procedure_features(one, cols)
    assert xb.shape[1] == xo.shape[1] == 7
    with pytest.raises(ValueError, match="psm2_x"):
        procedure_features(one, ["psm2_x"])
    with pytest.raises(ValueError, match="unknown feature"):
        procedure_features(both, ["psm9_x"])
    with pytest.raises(ValueError):
        select_feature_columns([])


def test_standardizer_fit_transform_and_constant_floor():
    rng = np.random.default_rng(1)
    a = np.column_stack([rng.normal(5, 2, 500), np.full(500, 3.0)])
    b = np.column_stack([rng.normal(5, 2, 300), np.full(300, 3.0)])
    sc = TaskStandardizer.fit([a, b], ["u", "c"])
    z = np.concatenate([sc.transform(a), sc.transform(b)])
    np.testing.assert_allclose(z[:, 0].mean(), 0, atol=1e-12)
    np.testing.assert_allclose(z[:, 0].std(), 1, atol=1e-12)
    # constant column: scale floored, no division by zero, all zeros
    assert sc.scale[1] == pytest.approx(1e-6)
    np.testing.assert_array_equal(z[:, 1], 0.0)
    np.testing.assert_allclose(sc.inverse_transform(sc.transform(a)), a)
    with pytest.raises(ValueError, match="expected"):
        sc.transform(np.zeros((3, 5)))
    with pytest.raises(ValueError, match="non-finite"):
        TaskStandardizer.fit([np.array([[np.nan, 1.0]])], ["u", "c"])


def test_standardizer_json_round_trip():
    tables = {"p1": kin(seed=1), "p2": kin(seed=2, n=90)}
    feats, sc = build_task_features(tables)
    back = TaskStandardizer.from_dict(json.loads(json.dumps(sc.to_dict())))
    assert back.columns == sc.columns and back.reference == sc.reference
    np.testing.assert_array_equal(back.mean, sc.mean)
    np.testing.assert_allclose(back.features(tables["p2"]), feats["p2"])
    allz = np.concatenate(list(feats.values()))
    np.testing.assert_allclose(allz[:, sc.columns.index("psm1_x")].mean(), 0, atol=1e-9)
    with pytest.raises(ValueError, match="TaskStandardizer"):
        TaskStandardizer.from_dict({"columns": ["a"], "mean": [0.0]})
    with pytest.raises(ValueError, match="scale"):
        TaskStandardizer.from_dict({"columns": ["a"], "mean": [0.0], "scale": [0.0]})


def test_write_read_features_round_trip(tmp_path):
    tab = kin()
    x, cols = procedure_features(tab)
    t_ns = tab.column(T_NS).to_numpy()
    t_s = tab.column(T_S).to_numpy()
    path = write_features(tmp_path, "suturing", "p/1", x, cols, t_ns, t_s)
    assert path == lake.features_path(tmp_path, "suturing", "p/1")
    assert path.resolve().is_relative_to((tmp_path / "lake" / "features").resolve())
    ff = read_features(tmp_path, "suturing", "p/1")
    np.testing.assert_array_equal(ff.X, x)
    assert ff.columns == cols
    np.testing.assert_array_equal(ff.t_ns, t_ns)
    np.testing.assert_array_equal(ff.t_s, t_s)
    np.testing.assert_array_equal(ff.frame, np.arange(len(t_ns)))
    assert lake.list_feature_procedures(tmp_path, "suturing") == ["p/1"]
    with pytest.raises(ValueError, match="expected"):
        write_features(tmp_path, "s", "p", x[:, :3], cols, t_ns, t_s)
    with pytest.raises(ValueError, match="t_ns"):
        write_features(tmp_path, "s", "p", x, cols, t_ns[:-1], t_s)
    with pytest.raises(FileNotFoundError, match="no features"):
        read_features(tmp_path, "suturing", "nope")


def _kin_one_arm_static(seed: int, n: int = 300, hold_spread: float = 0.0003) -> object:
    """PSM1 moves over centimetres; PSM2 holds still (sub-mm tremor) at a position that
    differs between procedures, then lifts off in the last 5 % of frames (like releasing the
    gauze). Its jaw closes at the lift-off; its penetration is always 0."""
    rng = np.random.default_rng(seed)
    t = T0 + np.arange(n, dtype=np.int64) * 33_333_333
    s = np.linspace(0, 2 * np.pi, n)
    pos = {"PSM1": np.column_stack([0.03 * np.cos(s), 0.03 * np.sin(s), 0.01 * s]),
           "PSM2": rng.normal(0, 0.01, 3) + rng.normal(0, hold_spread, (n, 3))}
    pos["PSM2"][-n // 20:, 2] += 0.03
    topics = {}
    for arm in ("PSM1", "PSM2"):
        q = quat_about_z(0.3 + (np.linspace(0, 0.5, n) if arm == "PSM1" else np.zeros(n)))
        vals = {c: pos[arm][:, i] for i, c in enumerate("xyz")}
        vals.update({c: q[:, i] for i, c in enumerate(("qx", "qy", "qz", "qw"))})
        topics[MEASURED_CP.topic(arm)] = TopicArrays(MEASURED_CP.topic(arm), t, vals)
        jaw = rng.uniform(0, 1, n) if arm == "PSM1" else np.where(np.arange(n) < n - n // 20,
                                                                   0.2, 0.8)
        topics[JAW.topic(arm)] = TopicArrays(JAW.topic(arm), t, {"jaw": jaw})
        topics[PENETRATION.topic(arm)] = TopicArrays(
            PENETRATION.topic(arm), t, {"penetration": np.zeros(n)})
    recording = RecordingData("mem://s", "0" * 64, {}, topics)
    return align_recording(recording, rate_hz=30.0).table


def test_static_arm_pose_is_excluded_and_recorded():
    tables = {f"p{k}": _kin_one_arm_static(k) for k in range(4)}
    feats, sc = build_task_features(tables)
    pose2 = ["psm2_x", "psm2_y", "psm2_z", "psm2_dx", "psm2_dy", "psm2_dz"]
    # PSM2's pose is gone, its jaw (which changes) stays, its constant penetration goes
    assert not set(pose2) & set(sc.columns)
    assert "psm2_jaw" in sc.columns and "psm2_penetration" not in sc.columns
    assert sc.columns[:7] == ["psm1_x", "psm1_y", "psm1_z", "psm1_dx", "psm1_dy", "psm1_dz",
                              "psm1_jaw"]
    assert set(sc.excluded) == {*pose2, "psm2_penetration"}
    assert "PSM2 static" in sc.excluded["psm2_x"] and "PSM1" in sc.excluded["psm2_x"]
    assert "PSM2" not in sc.reference and all(f.shape[1] == len(sc.columns)
                                              for f in feats.values())
    # the artifact's dict carries the exclusions, and new procedures get the same columns
    back = TaskStandardizer.from_dict(json.loads(json.dumps(sc.to_dict())))
    assert back.excluded == sc.excluded and back.columns == sc.columns
    np.testing.assert_allclose(back.features(tables["p1"]), feats["p1"])
    # an arm that moves (here a 1.5 cm hold spread) is kept
    _, moving = build_task_features({f"p{k}": _kin_one_arm_static(k, hold_spread=0.015)
                                     for k in range(3)})
    assert set(pose2) <= set(moving.columns) and not any(
        c.startswith("psm2_x") for c in moving.excluded)


@pytest.mark.parametrize("task,static", [("suturing", False), ("circle_cutting", True)])
def test_static_arm_rule_on_simulated_tasks(tmp_path, task, static):
    """Suturing (both arms move) keeps all 18 default columns; circle cutting (the left arm
    PSM2 holds the gauze) loses PSM2's pose and keeps its grasp, which changes at the
    release."""
    from ingest.reader import read_recording
    from ingest.writer import write_demo
    from tsc.synthetic import simulate_task

    tables = {}
    for k, d in enumerate(simulate_task(task, 4, seed=0)):
        path = write_demo(tmp_path / f"{d.procedure_id}.mcap", d, seed=k)
        tables[d.procedure_id] = align_recording(read_recording(path), rate_hz=10.0).table
    _, sc = build_task_features(tables)
    if not static:
        assert sc.columns == select_feature_columns(tables.values()) and sc.excluded == {}
        assert len(sc.columns) == 18
    else:
        assert all(c.startswith("psm1_") for c in sc.columns[:9])
        assert {"psm2_x", "psm2_dz"} <= set(sc.excluded) and "psm2_grasp" in sc.columns
        assert not any(c.startswith("psm1_") for c in sc.excluded)


def test_model_rows_keep_every_stride_th_lake_row_with_its_frame_and_time(tmp_path):
    from ingest.features import kinematics_rate_hz, model_rows, model_stride

    tab = kin(n=100)  # 30 Hz lake
    assert kinematics_rate_hz(tab) == pytest.approx(30.0, rel=1e-6)
    assert model_stride(tab, 10.0) == 3 and model_stride(tab, 15.0) == 2
    assert model_stride(tab, 30.0) == 1 and model_stride(tab, 100.0) == 1
    assert model_stride(tab, None) == 1 and model_rows(tab, None) is tab
    with pytest.raises(ValueError, match="model rate"):
        model_stride(tab, 0.0)
    sub = model_rows(tab, 10.0)
    lake_frames = tab.column("frame").to_numpy()
    assert sub.num_rows == -(-tab.num_rows // 3) > 30
    np.testing.assert_array_equal(sub.column("frame").to_numpy(), lake_frames[::3])
    np.testing.assert_array_equal(sub.column(T_NS).to_numpy(), tab.column(T_NS).to_numpy()[::3])
    # stored features keep the lake frame of each kept row
    x, cols = procedure_features(sub)
    write_features(tmp_path, "suturing", "p", x, cols, sub.column(T_NS).to_numpy(),
                   sub.column(T_S).to_numpy(), frame=sub.column("frame").to_numpy())
    ff = read_features(tmp_path, "suturing", "p")
    np.testing.assert_array_equal(ff.frame, lake_frames[::3])
    np.testing.assert_array_equal(ff.X, x)
    with pytest.raises(ValueError, match="frame"):
        write_features(tmp_path, "s", "p", x, cols, sub.column(T_NS).to_numpy(),
                       sub.column(T_S).to_numpy(), frame=np.arange(3))


def _shifted(tab, offset_m: float, scale: float = 1.0):
    """``tab`` as another robot set-up records it: every PSM position moved by ``offset_m``
    and the workspace scaled by ``scale``, the jaw opened ``scale`` times wider."""
    import pyarrow as pa

    for arm in ("psm1", "psm2"):
        for s in ("x", "y", "z", "jaw"):
            name = f"{arm}_{s}"
            v = tab.column(name).to_numpy() * scale + (0 if s == "jaw" else offset_m)
            tab = tab.set_column(tab.column_names.index(name), name, pa.array(v))
    return tab


def test_smoothed_velocity_of_a_uniform_motion_is_its_speed():
    from ingest.features import smoothed_velocity

    t = np.arange(50) * 0.1
    pos = np.column_stack([0.02 * t, -0.01 * t, np.full_like(t, 0.3)])
    v = smoothed_velocity(pos, t)
    np.testing.assert_allclose(v[3:-3], np.tile([0.02, -0.01, 0.0], (44, 1)), atol=1e-12)
    assert smoothed_velocity(pos[:1], t[:1]).shape == (1, 3)


def test_task_features_do_not_depend_on_the_set_up_of_each_procedure():
    """Each procedure standardised within itself: a base offset of several cm and a wider
    workspace in some procedures leave every feature matrix unchanged."""
    tables = {f"p{k}": kin(seed=k) for k in range(4)}
    moved = {p: (_shifted(t, 0.04 * (k + 1), 1.0 + 0.3 * k) if k % 2 else t)
             for k, (p, t) in enumerate(tables.items())}
    feats, sc = build_task_features(tables)
    feats_moved, sc_moved = build_task_features(moved)
    assert sc.per_procedure == sc_moved.per_procedure
    assert {"psm1_x", "psm1_dx", "psm2_jaw"} <= set(sc.per_procedure)
    assert "psm1_grasp" not in sc.per_procedure
    for p in tables:
        np.testing.assert_allclose(feats_moved[p], feats[p], atol=1e-9)
    # the artifact's standardiser reproduces the features of a new procedure
    back = TaskStandardizer.from_dict(json.loads(json.dumps(sc_moved.to_dict())))
    np.testing.assert_allclose(back.features(moved["p1"]), feats["p1"], atol=1e-9)


@pytest.mark.parametrize("make", [
    lambda k: kin(n=90, seed=k),
    lambda k: _kin_one_arm_static(k),  # a static arm: its pose and constant columns excluded
    lambda k: kin(n=60, arms=("PSM1",), vision=(k % 2 == 0), seed=k),  # vision in some only
])
def test_a_task_built_one_procedure_at_a_time_equals_the_task_built_from_all_tables(make):
    from ingest.features import (
        part_from_bytes,
        part_matrix,
        part_to_bytes,
        procedure_part,
        task_from_parts,
    )

    tables = {f"p{k}": make(k) for k in range(4)}
    feats, sc = build_task_features(tables)
    # each part passes through its stored bytes, as the features flow caches it
    parts = {pid: part_from_bytes(part_to_bytes(procedure_part(t), "key", None), "key")[0]
             for pid, t in tables.items()}
    streamed = task_from_parts(parts)
    assert streamed.to_dict() == sc.to_dict()
    for pid in tables:
        np.testing.assert_array_equal(part_matrix(parts[pid], streamed), feats[pid])


def test_a_stored_part_is_not_reused_for_other_inputs_or_unreadable_bytes():
    from ingest.features import part_from_bytes, part_to_bytes, procedure_part

    data = part_to_bytes(procedure_part(kin(n=40)), "kinematics v1", None)
    assert part_from_bytes(data, "kinematics v2") is None
    assert part_from_bytes(b"not an npz", "kinematics v1") is None
    assert part_from_bytes(part_to_bytes(None, "k", "too few rows"), "k") == (None,
                                                                               "too few rows")


def test_change_point_weights_let_the_grippers_count_as_much_as_the_other_columns():
    from ingest.features import changepoint_weights

    cols = [f"psm{a}_{s}" for a in (1, 2) for s in ("x", "y", "z", "dx", "dy", "dz", "jaw")]
    w = np.asarray(changepoint_weights(cols))
    gripper = np.array([c.endswith("_jaw") for c in cols])
    assert np.allclose(w[~gripper], 1.0)
    # squared weights: the two jaw columns weigh as much as the twelve others together
    assert np.isclose(np.sum(w[gripper] ** 2), np.sum(w[~gripper] ** 2))
    assert changepoint_weights(["psm1_x", "psm1_y"]) == (1.0, 1.0)
    assert changepoint_weights(["psm1_jaw"]) == (1.0,)
