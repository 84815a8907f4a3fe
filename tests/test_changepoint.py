"""The change-point NMI (TSC-DL's) and the ruptures change-point baseline."""

from __future__ import annotations

import numpy as np
import pytest

from tsc.baselines import ChangePointSegmenter
from tsc.changepoints import penalty
from tsc.metrics import boundary_scores, changepoint_nmi, nmi

# --- change-point NMI ----------------------------------------------------------------------


def test_changepoint_nmi_is_one_for_the_true_boundaries_and_zero_for_none() -> None:
    assert changepoint_nmi([np.array([3, 7])], [np.array([3, 7])], [10]) == pytest.approx(1.0)
    assert changepoint_nmi([np.array([3, 7])], [np.array([], dtype=int)], [10]) == 0.0
    assert changepoint_nmi([np.array([], dtype=int)], [np.array([], dtype=int)], [10]) == 1.0


def test_changepoint_nmi_averages_demos() -> None:
    score = changepoint_nmi([np.array([5]), np.array([5])],
                            [np.array([5]), np.array([], dtype=int)], [10, 10])
    assert score == pytest.approx(0.5)


def test_changepoint_nmi_hand_computed() -> None:
    # true segments 0 0 1 1, predicted 0 1 1 2: H(true) = ln 2, H(pred) = 1.5 ln 2,
    # I = H(true) - H(true | pred) = ln 2 - 0.5 ln 2 = 0.5 ln 2; NMI = 0.5 / sqrt(1.5).
    score = changepoint_nmi([np.array([2])], [np.array([1, 3])], [4])
    assert score == pytest.approx(0.5 / np.sqrt(1.5))


def test_changepoint_nmi_asks_where_not_what_unlike_pooled_frame_nmi() -> None:
    # Two demos with the boundary at the same frame but the gestures in opposite order: the
    # predicted shared labels cannot match both demos (pooled NMI 0), the boundaries do.
    true = [np.array([0, 0, 1, 1]), np.array([1, 1, 0, 0])]
    pred = [np.array([0, 0, 1, 1]), np.array([0, 0, 1, 1])]
    assert nmi(true, pred) == pytest.approx(0.0)
    assert changepoint_nmi([np.array([2])] * 2, [np.array([2])] * 2, [4, 4]) == 1.0


def test_changepoint_nmi_errors_name_the_problem() -> None:
    with pytest.raises(ValueError, match="2, 1 and 2 demos"):
        changepoint_nmi([np.array([1])] * 2, [np.array([1])], [4, 4])
    with pytest.raises(ValueError, match=r"inside \(0, 4\)"):
        changepoint_nmi([np.array([4])], [np.array([1])], [4])


# --- ruptures change-point baseline --------------------------------------------------------


def _piecewise(bkps: list[int], n: int, levels: list[list[float]], seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    edges = [0, *bkps, n]
    x = np.concatenate([np.tile(levels[i], (e - s, 1))
                        for i, (s, e) in enumerate(zip(edges[:-1], edges[1:], strict=True))])
    return x + 0.1 * rng.standard_normal(x.shape)


@pytest.mark.parametrize("kernel", ["linear", "rbf"])
def test_change_point_baseline_finds_known_change_points(kernel: str) -> None:
    a, b, c = [0.0, 0.0, 0.0], [3.0, 0.0, 1.0], [0.0, 3.0, -1.0]
    demos = [_piecewise([60, 130], 200, [a, b, c], 0), _piecewise([50, 110], 180, [a, c, b], 1)]
    model = ChangePointSegmenter(n_segments=3, kernel=kernel, random_state=0).fit(demos)
    found = boundary_scores([np.array([60, 130]), np.array([50, 110])], model.transitions_, 2)
    assert found.f1 == 1.0
    # Labels are shared across demos: demo 1 visits the same three states in another order.
    assert model.labels_[0][0] == model.labels_[1][0]
    assert model.labels_[0][100] == model.labels_[1][150]
    assert model.labels_[0][180] == model.labels_[1][80]
    assert [len(y) for y in model.labels_] == [200, 180]


def test_change_point_penalty_rule_is_bic_like() -> None:
    assert penalty(100, 7, 2.0, "linear") == pytest.approx(2.0 * 7 * np.log(100))
    assert penalty(100, 7, 2.0, "rbf") == pytest.approx(2.0 * np.log(100))


def test_change_point_baseline_a_larger_penalty_finds_fewer_change_points() -> None:
    rng = np.random.default_rng(3)
    demos = [np.cumsum(rng.standard_normal((300, 2)), axis=0)]  # random walk: no true levels
    few = ChangePointSegmenter(penalty=8.0, random_state=0).fit(demos).transitions_[0].size
    many = ChangePointSegmenter(penalty=0.5, random_state=0).fit(demos).transitions_[0].size
    assert few < many


def test_change_point_baseline_rejects_bad_parameters() -> None:
    demos = [np.zeros((20, 2))]
    with pytest.raises(ValueError, match="kernel must be one of"):
        ChangePointSegmenter(kernel="cosine").fit(demos)
    with pytest.raises(ValueError, match="penalty must be > 0"):
        ChangePointSegmenter(penalty=0.0).fit(demos)
    with pytest.raises(ValueError, match="min_size must be a positive int"):
        ChangePointSegmenter(min_size=0).fit(demos)
