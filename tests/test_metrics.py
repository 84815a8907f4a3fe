"""Metrics against hand-computed cases and their edge cases."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tsc.metrics import (
    boundaries_from_labels,
    boundary_scores,
    edit_score,
    labels_from_boundaries,
    match_labels,
    nmi,
    segment_scores,
    segmental_f1,
    segmental_f1_scores,
    surgeme_agreement,
    switch_times,
)

# --- segment precision / recall (paper 5.1) ------------------------------------------------


def test_segment_scores_hand_computed() -> None:
    true = np.array([0, 0, 0, 0, 1, 1, 1, 1])
    pred = np.array([0, 0, 0, 1, 1, 1, 1, 1])
    # pred 0: 3 frames all regime 0 -> 1; pred 1: 5 frames, 4 of regime 1 -> 0.8.
    # regime 0: 3 of 4 in pred 0 -> 0.75; regime 1: 4 of 4 in pred 1 -> 1.
    s = segment_scores(true, pred)
    assert s.precision == pytest.approx(0.9)
    assert s.recall == pytest.approx(0.875)
    assert s.f1 == pytest.approx(2 * 0.9 * 0.875 / (0.9 + 0.875))


def test_segment_scores_one_segment_and_oversegmentation() -> None:
    true = np.array([0] * 5 + [1] * 5)
    one = segment_scores(true, np.zeros(10, dtype=int))
    assert (one.precision, one.recall) == (pytest.approx(0.5), 1.0)
    assert one.f1 == pytest.approx(2 / 3)
    # Every frame its own segment: perfectly pure, recall 1/5 per regime.
    many = segment_scores(true, np.arange(10))
    assert many.precision == 1.0 and many.recall == pytest.approx(0.2)
    perfect = segment_scores(true, 7 - true)  # label names do not matter
    assert perfect == type(perfect)(1.0, 1.0, 1.0)


def test_segment_scores_pool_demos() -> None:
    true = [np.array([0, 0, 1, 1]), np.array([0, 1, 1, 1])]
    pred = [np.array([5, 5, 6, 6]), np.array([5, 5, 6, 6])]
    # pooled pred 5: frames true (0,0,0,1) -> 3/4; pred 6: (1,1,1,1) -> 1.
    # true 0: 3 frames all in 5 -> 1; true 1: 5 frames, 4 in 6 -> 0.8.
    s = segment_scores(true, pred)
    assert s.precision == pytest.approx(0.875) and s.recall == pytest.approx(0.9)


def test_segment_scores_errors_name_the_problem() -> None:
    with pytest.raises(ValueError, match="demo 0: true has 3 frames but pred has 2"):
        segment_scores(np.array([0, 0, 1]), np.array([0, 1]))
    with pytest.raises(ValueError, match="true has 2 demos but pred has 1"):
        segment_scores([np.zeros(2), np.zeros(2)], [np.zeros(2)])
    with pytest.raises(ValueError, match="no frames"):
        segment_scores(np.array([], dtype=int), np.array([], dtype=int))
    with pytest.raises(ValueError, match="1-D"):
        segment_scores(np.zeros((2, 2)), np.zeros((2, 2)))


def test_nmi_is_normalised_by_the_geometric_mean_of_the_entropies() -> None:
    true = np.array([0, 0, 1, 1])
    assert nmi(true, np.array([1, 1, 0, 0])) == pytest.approx(1.0)
    assert nmi(true, np.array([0, 1, 0, 1])) == pytest.approx(0.0, abs=1e-12)
    # true (0,0,1,1) vs pred (0,0,0,1), from the entropies and the mutual information.
    pred = np.array([0, 0, 0, 1])
    h_t = np.log(2)
    h_p = -(0.75 * np.log(0.75) + 0.25 * np.log(0.25))
    mi = 0.5 * np.log(0.5 / (0.5 * 0.75)) + 0.25 * np.log(0.25 / (0.5 * 0.75)) \
        + 0.25 * np.log(0.25 / (0.5 * 0.25))
    assert nmi(true, pred) == pytest.approx(mi / np.sqrt(h_t * h_p))


# --- boundaries -----------------------------------------------------------------------------


def test_boundary_scores_hand_computed() -> None:
    # true 10, 20, 30; pred 11, 12, 29, 50 with tolerance 2:
    # 10<->11 or 12 (one of them only), 30<->29, 20 has nothing within 2.
    s = boundary_scores([np.array([10, 20, 30])], [np.array([11, 12, 29, 50])], tolerance=2)
    assert s.precision == pytest.approx(2 / 4)
    assert s.recall == pytest.approx(2 / 3)
    assert s.f1 == pytest.approx(2 * 0.5 * (2 / 3) / (0.5 + 2 / 3))


def test_boundary_matching_is_optimal_not_greedy() -> None:
    true = np.array([10.0, 13.0])
    pred = np.array([12.0, 14.5])
    # Nearest for 13 is 12 (1); then 10 has 14.5 (4.5 > 2): greedy gets 1 match.
    # Optimal: 10<->12 (2) and 13<->14.5 (1.5): 2 matches.
    s = boundary_scores(true, pred, tolerance=2.0)
    assert s.precision == 1.0 and s.recall == 1.0


def test_boundary_scores_edge_cases() -> None:
    none = boundary_scores([np.array([])], [np.array([])], tolerance=1)
    assert math.isnan(none.precision) and math.isnan(none.recall) and none.f1 == 1.0
    # Nothing predicted: precision is undefined, never a perfect 1.
    missed = boundary_scores([np.array([5])], [np.array([])], tolerance=1)
    assert math.isnan(missed.precision) and (missed.recall, missed.f1) == (0.0, 0.0)
    extra = boundary_scores([np.array([])], [np.array([5])], tolerance=1)
    assert extra.precision == 0.0 and math.isnan(extra.recall) and extra.f1 == 0.0
    # Exactly at the tolerance counts; just past it does not.
    assert boundary_scores([np.array([5])], [np.array([6])], tolerance=1).f1 == 1.0
    assert boundary_scores([np.array([5])], [np.array([6.01])], tolerance=1).f1 == 0.0
    # Micro average across demos.
    s = boundary_scores([np.array([5]), np.array([1, 9])], [np.array([5]), np.array([30])],
                        tolerance=1)
    assert s.precision == pytest.approx(0.5) and s.recall == pytest.approx(1 / 3)
    with pytest.raises(ValueError, match="tolerance"):
        boundary_scores([np.array([1])], [np.array([1])], tolerance=-1)
    with pytest.raises(ValueError, match="2 demos"):
        boundary_scores([np.array([1]), np.array([2])], [np.array([1])], tolerance=1)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.integers(0, 100), max_size=8, unique=True),
       st.lists(st.integers(0, 100), max_size=8, unique=True),
       st.integers(0, 5))
def test_boundary_scores_are_bounded_one_to_one_symmetric_and_perfect_for_the_truth(
        t: list[int], p: list[int], tol: int) -> None:
    s = boundary_scores([np.array(sorted(t))], [np.array(sorted(p))], tolerance=tol)
    assert (0 <= s.precision <= 1) == bool(p) and (0 <= s.recall <= 1) == bool(t)
    matches_p = round(s.precision * len(p)) if p else None
    matches_r = round(s.recall * len(t)) if t else None
    if p and t:
        assert matches_p == matches_r  # one-to-one: the same pairs both ways
    # Symmetric in swapping the roles of truth and prediction.
    r = boundary_scores([np.array(sorted(p))], [np.array(sorted(t))], tolerance=tol)
    assert r.precision == pytest.approx(s.recall, nan_ok=True)
    assert r.recall == pytest.approx(s.precision, nan_ok=True)
    # A prediction equal to the truth is perfect.
    assert boundary_scores([np.array(t)], [np.array(t)], tolerance=tol).f1 == 1.0


def test_label_boundary_round_trip() -> None:
    labels = np.array([3, 3, 1, 1, 1, 3, 2])
    b = boundaries_from_labels(labels)
    assert b.tolist() == [2, 5, 6]
    assert labels_from_boundaries(b, 7).tolist() == [0, 0, 1, 1, 1, 2, 3]
    assert boundaries_from_labels(np.zeros(4)).tolist() == []
    assert labels_from_boundaries(np.array([], dtype=int), 3).tolist() == [0, 0, 0]
    with pytest.raises(ValueError, match="strictly increasing inside"):
        labels_from_boundaries(np.array([0, 2]), 5)
    with pytest.raises(ValueError, match="strictly increasing inside"):
        labels_from_boundaries(np.array([3, 2]), 5)


# --- edit score and segmental F1 (Lea et al.) -----------------------------------------------


def test_edit_score_hand_computed() -> None:
    true = np.array([0, 0, 1, 1, 2, 2])  # segments A B C
    assert edit_score(true, true) == 1.0
    # pred segments A C: one deletion over max(3, 2) = 3.
    assert edit_score(true, np.array([0, 0, 0, 2, 2, 2])) == pytest.approx(1 - 1 / 3)
    # pred A B A B C: two insertions over 5; segment lengths do not matter.
    pred = np.array([0, 1, 0, 1, 2, 2])
    assert edit_score(true, pred) == pytest.approx(1 - 2 / 5)
    # Averaged over demos.
    assert edit_score([true, true], [true, np.array([0, 0, 0, 2, 2, 2])]) == pytest.approx(
        (1 + 2 / 3) / 2)
    # One segment each, different labels: one substitution.
    assert edit_score(np.zeros(4, int), np.ones(4, int)) == 0.0


def test_segmental_f1_hand_computed() -> None:
    true = np.array([0] * 10 + [1] * 10)
    pred = np.array([0] * 14 + [1] * 6)
    # pred seg 0 [0,14) vs true 0 [0,10): IoU 10/14 = .714; pred seg 1 [14,20) vs true 1
    # [10,20): IoU 0.6.
    assert segmental_f1(true, pred, 0.5) == 1.0
    # At 0.65 only the first matches: tp 1, fp 1, fn 1 -> P = R = 0.5.
    assert segmental_f1(true, pred, 0.65) == pytest.approx(0.5)
    assert segmental_f1(true, pred, 0.75) == 0.0
    scores = segmental_f1_scores(true, pred)
    assert scores == {"F1@10": 1.0, "F1@25": 1.0, "F1@50": 1.0}


def test_segmental_f1_counts_duplicate_hits_as_false_positives() -> None:
    true = np.array([0] * 10)
    pred = np.array([0] * 6 + [1] + [0] * 3)  # two predicted 0-segments on one true segment
    # [0,6) IoU .6 -> TP; [6,7) label 1 -> FP; [7,10) IoU .3 but the true segment is taken.
    # tp 1, fp 2, fn 0: P 1/3, R 1 -> F1 0.5 at 0.1; at 0.5 the same.
    assert segmental_f1(true, pred, 0.1) == pytest.approx(0.5)
    with pytest.raises(ValueError, match="overlap"):
        segmental_f1(true, pred, 10)


def test_match_labels_then_segmental_metrics() -> None:
    true = [np.array([0, 0, 1, 1, 2, 2])]
    pred = [np.array([7, 7, 9, 9, 4, 4])]
    mapped = match_labels(true, pred)
    assert mapped[0].tolist() == [0, 0, 1, 1, 2, 2]
    assert edit_score(true, mapped) == 1.0
    # A surplus predicted label gets a fresh label that matches nothing.
    mapped = match_labels([np.array([0, 0, 0, 1])], [np.array([5, 5, 6, 8])])
    assert mapped[0].tolist()[:2] == [0, 0] and mapped[0][3] == 1 and mapped[0][2] == 2


# --- paper section 5.6 ----------------------------------------------------------------------


def test_surgeme_agreement_hand_computed() -> None:
    windows = {0: (1.0, 2.0), 1: (4.0, 6.0), 2: (5.5, 7.0)}
    # demo 0 switches at 1.5 (in 0), 5.8 (in 1 and 2), 9 (in none).
    # cluster 0: one switch; 1: one (5.8); 2: one (5.8) -> TSC-Surgeme 3/3.
    # switches: 1.5 in exactly one, 5.8 in two, 9 in none -> Surgeme-TSC 1/3.
    # demo 1 switches at 1.2, 1.8 (both in 0), 4.5 (in 1): clusters 0 -> two (no), 1 -> one,
    # 2 -> none -> 1/3; switches each in exactly one -> 3/3.
    sw = [np.array([1.5, 5.8, 9.0]), np.array([1.2, 1.8, 4.5])]
    a = surgeme_agreement(windows, sw)
    assert a.tsc_surgeme == pytest.approx((1 + 1 / 3) / 2)
    assert a.surgeme_tsc == pytest.approx((1 / 3 + 1) / 2)
    # Only the clusters a demo visits count for it.
    b = surgeme_agreement(windows, sw, demo_clusters=[[0, 1], [1]])
    # demo 0 clusters {0,1}: both hold one switch -> 1; switches: 1.5 in 0, 5.8 in 1 only,
    # 9 none -> 2/3. demo 1 cluster {1}: 4.5 -> 1; switches 1/3.
    assert b.tsc_surgeme == pytest.approx(1.0)
    assert b.surgeme_tsc == pytest.approx((2 / 3 + 1 / 3) / 2)


def test_surgeme_agreement_edge_cases() -> None:
    assert surgeme_agreement({}, [np.array([])]).tsc_surgeme == 0.0
    # A demo without clusters scores 0 on its switches; a demo without switches only on TSC.
    a = surgeme_agreement({0: (0.0, 1.0)}, [np.array([0.5]), np.array([])],
                          demo_clusters=[[], [0]])
    assert a.surgeme_tsc == 0.0 and a.tsc_surgeme == 0.0
    with pytest.raises(ValueError, match="cluster ids \\[3\\] have no time window"):
        surgeme_agreement({0: (0.0, 1.0)}, [np.array([0.5])], demo_clusters=[[3]])
    with pytest.raises(ValueError, match="time_hi"):
        surgeme_agreement({0: (2.0, 1.0)}, [np.array([0.5])])


def test_switch_times_are_where_the_gesture_changes_in_frames_or_given_times() -> None:
    g = np.array(["G1", "G1", "G2", "G2", "G3"], dtype=object)
    assert switch_times(g).tolist() == [2.0, 4.0]
    assert switch_times(g, np.arange(5) * 0.5).tolist() == [1.0, 2.0]
