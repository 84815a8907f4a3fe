"""Which gesture switches a segmentation finds, by gesture pair (reports.switch_recall)."""

from __future__ import annotations

import numpy as np
import pytest

from reports.evaluate import ProcedureLabels
from reports.switch_recall import PairRecall, group_counts, pair_groups, switch_recall_by_pair
from tsc import metrics

RATE = 10.0


def _proc(pid: str, spans: list[tuple[float, float, str | None]],
          boundaries: list[float]) -> ProcedureLabels:
    """A procedure annotated with ``spans`` whose kept transitions are at ``boundaries``."""
    t = np.arange(0.0, spans[-1][1], 1.0 / RATE)
    g = np.empty(t.size, dtype=object)
    for s, e, lab in spans:
        g[(t >= s - 1e-9) & (t < e - 1e-9)] = lab
    return ProcedureLabels(pid, t, g, np.zeros(t.size, dtype=np.int64),
                           np.asarray(boundaries, dtype=float), [0] * len(boundaries))


def test_each_switch_is_counted_under_the_gestures_it_joins_and_found_within_the_tolerance():
    p = _proc("a", [(0, 3, "G1"), (3, 5, "G2"), (5, 7, "G3"), (7, 9, "G1"), (9, 12, "G2")],
              [3.4, 6.0, 7.5, 9.3])
    got = switch_recall_by_pair([p], tolerance_s=0.5)
    assert got == [PairRecall("G1", "G2", 2, 2), PairRecall("G2", "G3", 1, 0),
                   PairRecall("G3", "G1", 1, 1)]
    assert got[0].recall == 1.0 and got[1].recall == 0.0


def test_one_boundary_between_two_close_switches_finds_only_one_of_them():
    p = _proc("a", [(0, 5, "G1"), (5, 6, "G2"), (6, 10, "G3")], [5.5])
    got = {(r.before, r.after): r.n_found for r in switch_recall_by_pair([p], tolerance_s=1.0)}
    assert sum(got.values()) == 1


def test_found_switches_over_all_pairs_are_the_boundary_recall():
    rng = np.random.default_rng(3)
    procs = []
    for k in range(12):
        cuts = np.sort(rng.choice(np.arange(1, 60), size=8, replace=False)).astype(float)
        edges = [0.0, *cuts.tolist(), 60.0]
        names = rng.choice(["G1", "G2", "G3", "G4"], size=len(edges) - 1)
        spans = [(a, b, str(g)) for a, b, g in zip(edges[:-1], edges[1:], names, strict=True)]
        boundaries = np.sort(rng.uniform(0, 60, size=rng.integers(0, 12)))
        procs.append(_proc(f"p{k}", spans, boundaries.tolist()))
    for tol in (0.5, 1.0, 2.0):
        got = switch_recall_by_pair(procs, tolerance_s=tol)
        switches = [metrics.switch_times(p.gestures.astype(str), p.times_s) for p in procs]
        reference = metrics.boundary_scores(switches, [p.kept_times_s for p in procs], tol)
        n_switches = sum(r.n_switches for r in got)
        assert n_switches == sum(s.size for s in switches)
        assert sum(r.n_found for r in got) / n_switches == pytest.approx(reference.recall)


def test_other_boundaries_can_be_scored_against_the_same_annotation():
    p = _proc("a", [(0, 3, "G1"), (3, 6, "G2")], [])
    assert switch_recall_by_pair([p], 1.0) == [PairRecall("G1", "G2", 1, 0)]
    assert switch_recall_by_pair([p], 1.0, [np.array([3.2])]) == [PairRecall("G1", "G2", 1, 1)]


def test_an_unannotated_procedure_is_left_out_and_bad_arguments_are_refused():
    unlabelled = _proc("u", [(0, 5, None)], [2.0])
    labelled = _proc("a", [(0, 3, "G1"), (3, 6, "G2")], [3.0])
    assert switch_recall_by_pair([unlabelled, labelled], 1.0) == [PairRecall("G1", "G2", 1, 1)]
    with pytest.raises(ValueError, match="tolerance must be >= 0 s"):
        switch_recall_by_pair([labelled], -1.0)
    with pytest.raises(ValueError, match="1 boundary arrays for 2 procedures"):
        switch_recall_by_pair([unlabelled, labelled], 1.0, [np.array([1.0])])


def test_pair_groups_show_the_frequent_pairs_in_order_and_sum_the_rest():
    recalls = [PairRecall("G2", "G3", 60, 3), PairRecall("G3", "G6", 35, 30),
               PairRecall("G1", "G5", 5, 1), PairRecall("G9", "G6", 4, 0)]
    groups = pair_groups(recalls)  # 5 % of 104 switches: 5.2
    assert [name for name, _ in groups] == ["G2 → G3", "G3 → G6", "2 other pairs"]
    assert groups[2][1] == recalls[2:] and group_counts(groups[2][1]) == (9, 1)
    assert [name for name, _ in pair_groups(recalls, share=0.0)] == [
        "G2 → G3", "G3 → G6", "G1 → G5", "G9 → G6"]
    assert pair_groups([]) == [] and group_counts([]) == (0, 0)
