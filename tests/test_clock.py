"""The fraction axis of repeated visits (tsc.clock, ``repeat_clock``): the fraction of a demo's
duration, or that fraction carried onto the reference demo by DTW."""

from __future__ import annotations

import numpy as np
import pytest

from tsc import TransitionStateClustering
from tsc.clock import (
    CLOCK_POINTS,
    DemoClock,
    demo_clocks,
    fractions,
    profile,
    reference_demo,
    warp_onto,
)
from tsc.dtw import dtw_distance
from tsc.types import KEPT, TransitionState


def _phases(lengths: list[int], seed: int = 0) -> np.ndarray:
    """A demo of consecutive phases, each its own motion (one column ramps, another holds a
    level of its own), ``lengths[k]`` frames each: what DTW can align across speeds."""
    rng = np.random.default_rng(seed)
    parts = []
    for k, n in enumerate(lengths):
        ramp = np.linspace(0.0, 1.0, n) if k % 2 == 0 else np.linspace(1.0, 0.0, n)
        level = np.full(n, float(k))
        parts.append(np.c_[ramp, level, np.sin(np.linspace(0, np.pi * (k + 1), n))])
    x = np.vstack(parts)
    return x + 0.01 * rng.normal(size=x.shape)


def test_the_fraction_without_a_warp_is_the_fraction_of_the_duration() -> None:
    clock = DemoClock(start=10.0, length=200.0)
    assert clock.fraction(np.array([10.0, 60.0, 210.0])).tolist() == [0.0, 0.25, 1.0]
    assert clock.unit(0.1) == pytest.approx(0.0005)


def test_a_demo_warped_onto_itself_keeps_its_own_fractions() -> None:
    x = _phases([100, 150, 120])
    warp = warp_onto(x, profile(x))
    assert warp.shape == (370,)
    np.testing.assert_allclose(warp, np.linspace(0.0, 1.0, 370), atol=1e-9)


def test_a_demo_slow_in_its_first_phase_makes_its_changes_at_the_references_fractions() -> None:
    reference = _phases([200, 200, 200])  # phase changes at 1/3 and 2/3
    slow_start = _phases([600, 200, 200], seed=1)  # the same changes at 0.6 and 0.8
    clock = DemoClock(start=0.0, length=1000.0, warp=warp_onto(slow_start, profile(reference)))
    assert clock.fraction(np.array([600.0, 800.0])) == pytest.approx([1 / 3, 2 / 3], abs=0.02)
    # the duration's own fraction would put them 0.27 and 0.13 later
    assert DemoClock(0.0, 1000.0).fraction(600.0) == pytest.approx(0.6)
    assert np.all(np.diff(clock.warp) >= 0.0)
    assert clock.warp[0] == 0.0 and clock.warp[-1] == 1.0


def test_long_demos_are_resampled_and_each_column_standardised() -> None:
    x = _phases([2000, 1000, 3000]) * 50.0 + 7.0  # a set-up's scale and offset
    z = profile(x)
    assert z.shape == (CLOCK_POINTS, 3)
    np.testing.assert_allclose(z.mean(axis=0), 0.0, atol=1e-9)
    np.testing.assert_allclose(z.std(axis=0), 1.0, atol=1e-9)
    constant = profile(np.c_[np.ones(50), np.arange(50.0)])
    assert np.all(constant[:, 0] == 0.0)


def test_the_reference_is_the_most_typical_demo_not_an_odd_one_of_median_length() -> None:
    typical = [_phases([n, n, n], seed=n) for n in (50, 60, 80, 90)]
    odd = _phases([70, 70, 70], seed=1)[::-1]  # the median length, its phases in reverse
    demos = [typical[0], typical[1], odd, typical[2], typical[3]]
    got = reference_demo(demos)
    assert got != 2  # not the odd one
    # the medoid of the summed DTW distances, recomputed here
    profiles = [profile(x) for x in demos]
    sums = [sum(dtw_distance(p, q) for q in profiles) for p in profiles]
    assert got == int(np.argmin(sums))


def test_adding_one_procedure_rarely_moves_the_reference() -> None:
    rng = np.random.default_rng(7)
    demos = [_phases([int(n) for n in rng.integers(40, 120, size=3)], seed=k) for k in range(9)]
    added = [*demos, _phases([90, 90, 80], seed=99)]
    assert reference_demo(demos) == reference_demo(added)

    # the demo of median length, the reference before the medoid, would have moved
    def median_length(xs: list[np.ndarray]) -> int:
        return int(np.argsort([x.shape[0] for x in xs], kind="stable")[len(xs) // 2])

    assert median_length(demos) != median_length(added)


def test_beyond_the_candidate_cap_the_medoid_is_sought_among_demos_spread_over_lengths(
        monkeypatch) -> None:
    import tsc.clock

    monkeypatch.setattr(tsc.clock, "REFERENCE_CANDIDATES", 3)
    demos = [_phases([n, n, n], seed=n) for n in (90, 30, 60, 45, 75)]
    # by length: 30, 45, 60, 75, 90 -> the candidates are 30, 60 and 90
    picked = [1, 2, 0]
    candidates = [profile(demos[i]) for i in picked]
    sums = [sum(dtw_distance(p, q) for q in candidates) for p in candidates]
    assert reference_demo(demos) == picked[int(np.argmin(sums))]


def _states(times_per_demo: list[list[float]]) -> list[TransitionState]:
    return [TransitionState(demo=i, frame=int(t), time=t, regime_from=0, regime_to=1,
                            status=KEPT, cluster=None, state=np.zeros(2), shifted_time=t)
            for i, ts in enumerate(times_per_demo) for t in ts]


def test_each_demo_is_read_on_its_own_clock() -> None:
    taus = [np.array([0.0, 100.0]), np.array([5.0, 55.0])]
    states = _states([[50.0], [30.0]])
    warp = np.array([0.0, 0.1, 1.0])  # the second half of the first demo is most of the task
    clocks = demo_clocks(states, taus, [warp, None])
    got = fractions(np.array([50.0, 30.0]), np.array([0, 1]), clocks)
    assert got.tolist() == pytest.approx([0.1, 0.5])


def test_aligned_clocks_split_repeated_visits_that_the_duration_smears_together() -> None:
    # three visits of one state region at the reference's fractions 0.2 / 0.5 / 0.8; each
    # demo spends a different share of its time before the first (an operator who waits
    # or struggles there): on the fraction of its duration, the visits of different demos
    # overlap; carried onto the reference (the warp DTW would find), they do not
    rng = np.random.default_rng(5)
    grid = np.linspace(0.0, 1.0, 201)
    times, warps, taus = [], [], []
    for _ in range(12):
        lead = rng.uniform(0.05, 0.55)  # share of the demo before the reference's 0.1
        warp = np.interp(grid, [0.0, lead, 1.0], [0.0, 0.1, 1.0])
        visits = [np.interp(f, warp, grid) * 100.0 for f in (0.2, 0.5, 0.8)]
        times.append([v + rng.normal(0.0, 0.2) for v in visits])
        warps.append(warp)
        taus.append(np.array([0.0, 100.0]))
    states = _states(times)

    def sizes(warp_list: list[np.ndarray | None]) -> list[int]:
        model = TransitionStateClustering(random_state=0, rho=0.5)
        clocks = demo_clocks(states, taus, warp_list)
        fresh = [TransitionState(**{**s.__dict__, "cluster": None}) for s in states]
        clusters = model._cluster_transitions(fresh, list(range(len(fresh))), taus, clocks,
                                              0, 1)
        return sorted(c.n_transitions for c in clusters if not c.pruned)

    assert sizes(warps) == [12, 12, 12]
    assert sizes([None] * len(taus)) != [12, 12, 12]


def test_an_aligned_model_segments_its_training_demos_as_it_fitted_them() -> None:
    rng = np.random.default_rng(2)
    demos = [_phases([int(n) for n in rng.integers(60, 160, size=4)], seed=k)
             for k in range(6)]
    model = TransitionStateClustering(random_state=0, rho=0.5, repeat_clock="aligned")
    model.fit(demos)
    assert model.clock_reference_demo_ == reference_demo(demos)
    np.testing.assert_array_equal(model.clock_reference_,
                                  profile(demos[model.clock_reference_demo_]))
    assert any(not c.pruned for c in model.clusters_)
    for k in (0, 3):
        assert model.segment(demos[k]).transitions.tolist() == model.transitions_[k].tolist()
    assert TransitionStateClustering(random_state=0).fit(demos).clock_reference_ is None


def test_repeat_clock_accepts_only_its_two_axes() -> None:
    with pytest.raises(ValueError,
                       match="repeat_clock must be 'duration' or 'aligned', got 'dtw'"):
        TransitionStateClustering(repeat_clock="dtw").fit([np.zeros((20, 2))] * 3)


def test_a_model_file_written_before_the_aligned_clock_segments_on_the_duration() -> None:
    demos = [_phases([80 + 10 * k, 120, 90 - 5 * k], seed=k) for k in range(5)]
    duration = TransitionStateClustering(random_state=0, rho=0.5).fit(demos)
    old = TransitionStateClustering(random_state=0, rho=0.5).fit(demos)
    del old.__dict__["clock_reference_"]  # as a model file from before it existed loads
    for k in (1, 4):
        assert (old.segment(demos[k]).transitions.tolist()
                == duration.segment(demos[k]).transitions.tolist())
