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
    rec = RecordingData("mem://k", "0" * 64, {}, topics)
    return align_recording(rec, rate_hz=30.0).table


def test_full_feature_set_shape_and_order():
    tab = kin()
    x, cols = procedure_features(tab)
    assert cols == all_feature_columns()
    assert len(cols) == 18 and x.shape == (tab.num_rows, 18) and x.dtype == np.float64
    assert cols[:9] == ["psm1_x", "psm1_y", "psm1_z", "psm1_rx", "psm1_ry", "psm1_rz",
                        "psm1_jaw", "psm1_grasp", "psm1_penetration"]
    np.testing.assert_array_equal(x[:, cols.index("psm1_x")], tab.column("psm1_x").to_numpy())
    np.testing.assert_array_equal(x[:, cols.index("psm2_grasp")][:4], [1, 0, 1, 0])


def test_rotation_vector_known_answer_and_relative_reference():
    tab = kin(theta0=0.3)
    x, cols = procedure_features(tab)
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
    x, cols = procedure_features(tab, None, ref)
    rz = x[:, cols.index("psm1_rz")]
    assert np.abs(np.diff(rz)).max() < 0.05
    assert np.abs(rz).max() < 0.15


def test_sign_flipped_reference_gives_same_features():
    tab = kin()
    ref = orientation_reference([tab])
    neg = {k: [-v for v in q] for k, q in ref.items()}
    np.testing.assert_allclose(procedure_features(tab, None, ref)[0],
                               procedure_features(tab, None, neg)[0], atol=1e-12)


def test_absent_arms_and_topics_dropped_consistently():
    both = kin(arms=("PSM1", "PSM2"))
    one = kin(arms=("PSM1",), vision=False)
    cols = select_feature_columns([both, one])
    assert cols == ["psm1_x", "psm1_y", "psm1_z", "psm1_rx", "psm1_ry", "psm1_rz", "psm1_jaw"]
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
