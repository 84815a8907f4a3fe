"""Change-point regimes: known answers for the segmentation and the majority labels."""

from __future__ import annotations

import numpy as np
import pytest

from tsc import TransitionStateClustering
from tsc.changepoints import changepoint_regimes, changepoints, segment_majority


def _steps(levels: list[float], length: int, noise: float, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    x = np.repeat(np.asarray(levels, dtype=float), length)[:, None] * np.ones((1, 3))
    return x + rng.normal(0, noise, x.shape)


def test_change_points_of_a_noisy_step_signal_are_where_the_mean_changes():
    z = _steps([0.0, 3.0, -2.0, 1.0], 50, noise=0.3)
    assert changepoints(z, min_size=6, penalty_factor=1.0).tolist() == [50, 100, 150, 200]
    # pure noise has no change point; a signal shorter than two segments has none either
    assert changepoints(_steps([0.0], 200, 0.3), 6, 1.0).tolist() == [200]
    assert changepoints(z[:10], 6, 1.0).tolist() == [10]


def test_segment_majority_gives_each_segment_its_most_frequent_label():
    labels = np.array([0, 1, 0, 0, 2, 2, 3, 2, 2, 1, 1])
    assert segment_majority(labels, np.array([4, 9, 11])).tolist() == (
        [0] * 4 + [2] * 5 + [1] * 2)


def test_flickering_labels_change_only_at_change_points():
    z = _steps([0.0, 3.0], 60, noise=0.3)
    rng = np.random.default_rng(1)
    labels = np.where(np.arange(120) < 60, 0, 1)
    flicker = rng.random(120) < 0.3  # a third of the frames take a third component
    labels[flicker] = 2
    out = changepoint_regimes(z, labels, min_size=6, penalty_factor=1.0)
    assert out.tolist() == [0] * 60 + [1] * 60
    with pytest.raises(ValueError, match="labels"):
        changepoint_regimes(z, labels[:-1], 6, 1.0)


def test_the_papers_per_frame_regimes_remain_available_and_the_penalty_is_checked():
    rng = np.random.default_rng(0)
    demos = [rng.normal(0, 0.05, (120, 2)) + np.where(np.arange(120)[:, None] >= 60, 5.0, 0.0)
             for _ in range(4)]
    for penalty in (1.0, None):
        m = TransitionStateClustering(regime_changepoint_penalty=penalty,
                                      random_state=0).fit(demos)
        # one transition per demo at the step (row 59 of n(t) straddles it: 59 or 60)
        assert all(t.size == 1 and abs(int(t[0]) - 60) <= 1 for t in m.transitions_)
    with pytest.raises(ValueError, match="regime_changepoint_penalty"):
        TransitionStateClustering(regime_changepoint_penalty=0.0).fit(demos)


def _quiet_gripper_step(seed: int = 0) -> np.ndarray:
    """Four motion columns of noise and a smooth gripper column that closes halfway: a step
    too small, against the noise of the five columns, to pay the penalty unweighted."""
    rng = np.random.default_rng(seed)
    z = rng.normal(0, 1.0, (200, 5))
    z[:, 4] *= 0.2
    z[100:, 4] += 0.6
    return z


def test_weighting_a_column_finds_its_change_where_the_unweighted_search_does_not():
    z = _quiet_gripper_step()
    assert changepoints(z, 6, 1.0).tolist() == [200]
    found = changepoints(z, 6, 1.0, weights=np.array([1, 1, 1, 1, 3.0]))
    assert found.size == 2 and abs(int(found[0]) - 100) <= 3
    # a weight is the same as scaling that column by hand
    scaled = z.copy()
    scaled[:, 4] *= 3.0
    assert changepoints(scaled, 6, 1.0).tolist() == found.tolist()


def test_change_point_weights_are_checked_at_fit_with_the_problem_named():
    demos = [_quiet_gripper_step(seed) for seed in range(3)]
    with pytest.raises(ValueError, match="3 given for 5 columns"):
        TransitionStateClustering(regime_changepoint_penalty=1.0,
                                  regime_changepoint_weights=[1.0, 1.0, 2.0]).fit(demos)
    with pytest.raises(ValueError, match="finite and > 0"):
        TransitionStateClustering(regime_changepoint_penalty=1.0,
                                  regime_changepoint_weights=[1, 1, 1, 1, 0.0]).fit(demos)
    with pytest.raises(ValueError, match="regime_pca_dims"):
        TransitionStateClustering(regime_changepoint_weights=[1.0] * 5,
                                  regime_pca_dims=2).fit(demos)


def test_the_weights_reach_the_search_on_both_copies_of_each_column_in_n_t():
    rng = np.random.default_rng(3)
    demos = []
    for _ in range(5):
        x = _steps([0.0, 2.0, 0.5, 2.5], 40, noise=0.6, seed=int(rng.integers(100)))
        gripper = np.where(np.arange(160) % 80 < 40, 0.0, 0.5) + rng.normal(0, 0.05, 160)
        demos.append(np.column_stack([x, gripper]))
    weights = np.array([1.0, 1.0, 1.0, 4.0])
    params = dict(regime_changepoint_penalty=1.0, random_state=0, regime_merge_tol=None)
    plain = TransitionStateClustering(**params).fit(demos)
    weighted = TransitionStateClustering(**params, regime_changepoint_weights=weights).fit(demos)
    for i, x in enumerate(demos):  # reference: the search by hand on the weighted n(t)
        z = weighted._model_space(weighted._rows([x]))  # the rows the regime model labels
        comp = weighted.regime_model_.predict(z)
        expected = changepoint_regimes(z, comp, weighted.min_segment_frames, 1.0,
                                       np.tile(weights, 2))
        # (regime_labels_ repeat the last n(t) label for the final frame)
        assert weighted.regime_labels_[i][:-1].tolist() == weighted.regime_map_[expected].tolist()
    assert any(a.tolist() != b.tolist()
               for a, b in zip(plain.regime_labels_, weighted.regime_labels_, strict=True))


def test_relabelled_regimes_keep_the_change_points_and_take_the_best_kept_component():
    rng = np.random.default_rng(4)
    demos = [_steps([0.0, 2.0, 0.5, 2.5], 40, noise=0.3, seed=int(rng.integers(100)))
             for _ in range(6)]
    demos[2] = _steps([0.0, 2.0, 5.0, 2.5], 40, noise=0.3, seed=7)  # a level nobody else has
    params = dict(regime_changepoint_penalty=1.0, random_state=0, regime_merge_tol=None,
                  rho=0.8)
    relabelled = TransitionStateClustering(**params, regime_pruning="relabel").fit(demos)
    allowed = relabelled.regime_components_
    assert allowed is not None and not allowed.all()
    for i, x in enumerate(demos):  # reference: the search by hand, then the kept components
        z = relabelled._model_space(relabelled._rows([x]))
        expected = changepoint_regimes(z, relabelled.regime_model_.predict(z, allowed),
                                       relabelled.min_segment_frames, 1.0)
        assert allowed[expected].all()
        assert relabelled.regime_labels_[i][:-1].tolist() == \
            relabelled.regime_map_[expected].tolist()
