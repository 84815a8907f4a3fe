"""How reproducible a model is: refits with other random states (tsc.stability, reports.stability,
``tsc-pipeline stability``), checked against a brute-force reference and on a real data root."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from conftest import run_flows, sql_rows
from sample_root import sample_root_copy

import warehouse
from flows import cli
from flows.summary import format_summary
from ingest import features as F
from reports.stability import (
    StabilityAssessment,
    StabilityError,
    assess_stability,
    format_stability,
)
from tsc.stability import (
    KeptTransitions,
    cluster_cohesion,
    cluster_stability,
    kept_transitions,
    transition_agreement,
)
from tsc.types import KEPT, PRUNED, TransitionState
from warehouse import reads


def _reference_agreement(times, others, window_s):
    """The definition, one transition and one fit at a time."""
    out = []
    for i, t in enumerate(times):
        row = []
        for ti in t:
            hits = sum(any(abs(ti - u) <= window_s for u in other[i]) for other in others)
            row.append(hits / len(others))
        out.append(np.array(row))
    return out


def test_agreement_is_the_share_of_other_fits_with_a_transition_within_the_window():
    rng = np.random.default_rng(3)
    times = [np.sort(rng.uniform(0, 60, rng.integers(0, 12))) for _ in range(7)]
    # other fits: the same cuts jittered, some dropped, a few added, one procedure left empty
    others = []
    for k in range(4):
        fit = []
        for i, t in enumerate(times):
            kept = t[rng.random(t.size) > 0.3]
            moved = kept + rng.normal(0, 0.4, kept.size)
            extra = rng.uniform(0, 60, rng.integers(0, 3))
            empty = i == 2 and k == 1
            fit.append(np.array([]) if empty else rng.permutation(np.r_[moved, extra]))
        others.append(fit)
    got = transition_agreement(times, others, 0.5)
    want = _reference_agreement(times, others, 0.5)
    assert len(got) == len(want)
    for g, w in zip(got, want, strict=True):
        np.testing.assert_allclose(g, w)


def test_a_transition_exactly_at_the_window_agrees_and_just_beyond_does_not():
    (got,) = transition_agreement([np.array([10.0, 20.0])],
                                  [[np.array([10.5])], [np.array([20.5001])]], 0.5)
    np.testing.assert_allclose(got, [0.5, 0.0])


@pytest.mark.parametrize("others, window, message", [
    ([], 0.5, "at least one other fit"),
    ([[np.array([1.0])]], -1.0, "window_s must be >= 0"),
    ([[np.array([1.0]), np.array([2.0])]], 0.5, "other fit 0 has 2 procedures, not 1"),
])
def test_agreement_refuses_what_it_cannot_compare(others, window, message):
    with pytest.raises(ValueError, match=message):
        transition_agreement([np.array([1.0])], others, window)


def test_a_clusters_stability_is_the_mean_agreement_of_its_transitions_over_procedures():
    clusters = [np.array([0, 1, 0]), np.array([], dtype=int), np.array([1, 2])]
    agreement = [np.array([1.0, 0.0, 0.5]), np.array([]), np.array([1.0, 0.25])]
    assert cluster_stability(clusters, agreement) == {0: 0.75, 1: 0.5, 2: 0.25}
    with pytest.raises(ValueError, match="2 transitions' clusters but 3 agreements"):
        cluster_stability([np.array([0, 1])], [np.array([1.0, 1.0, 1.0])])


def _kept(times, clusters):
    return KeptTransitions(np.array(times, dtype=float), np.array(clusters, dtype=np.int64))


def _reference_cohesion(mine, refits, window_s):
    """The definition: per refit, each transition's nearest match within the window (its
    cluster, or none), then the largest share of a cluster's transitions in one refit cluster."""
    out = {}
    ids = sorted({int(c) for k in mine for c in k.clusters})
    for c in ids:
        shares = []
        for refit in refits:
            got = []
            for m, r in zip(mine, refit, strict=True):
                for t, cl in zip(m.times, m.clusters, strict=True):
                    if cl != c:
                        continue
                    d = [abs(t - u) for u in r.times]
                    j = int(np.argmin(d)) if d else -1
                    got.append(int(r.clusters[j]) if d and d[j] <= window_s else None)
            found = [g for g in got if g is not None]
            shares.append(max((found.count(g) for g in set(found)), default=0) / len(got))
        out[c] = float(np.mean(shares))
    return out


def test_cohesion_is_the_largest_share_of_a_clusters_cuts_that_one_refit_cluster_holds():
    mine = [_kept([10.0, 20.0, 30.0], [0, 1, 1]), _kept([11.0, 21.0], [0, 1])]
    same = [_kept([10.2, 20.1, 29.9], [5, 6, 6]), _kept([11.0, 21.3], [5, 6])]
    split = [_kept([10.0, 20.0, 30.0], [5, 6, 7]), _kept([11.0], [5])]  # 21.0 not made
    got = cluster_cohesion(mine, [same, split], 0.5)
    assert got == pytest.approx({0: 1.0, 1: (1.0 + 1 / 3) / 2})
    assert got == pytest.approx(_reference_cohesion(mine, [same, split], 0.5))
    # a refit that keeps nothing in a procedure matches none of its transitions
    empty = [_kept([10.0, 20.0, 30.0], [5, 6, 6]), _kept([], [])]
    assert cluster_cohesion(mine, [empty], 0.5) == pytest.approx({0: 0.5, 1: 2 / 3})
    with pytest.raises(ValueError, match="refit 0 has 1 procedures, not 2"):
        cluster_cohesion(mine, [[_kept([], [])]], 0.5)


def test_cohesion_matches_its_definition_and_never_exceeds_stability():
    rng = np.random.default_rng(11)
    mine = [_kept(np.sort(rng.uniform(0, 60, n)), rng.integers(0, 5, n))
            for n in rng.integers(0, 10, 8)]
    refits = [[_kept(rng.permutation(np.r_[k.times + rng.normal(0, 0.3, k.times.size),
                                           rng.uniform(0, 60, 2)]),
                     rng.integers(0, 4, k.times.size + 2)) for k in mine] for _ in range(3)]
    cohesion = cluster_cohesion(mine, refits, 0.5)
    assert cohesion == pytest.approx(_reference_cohesion(mine, refits, 0.5))
    agreement = transition_agreement([k.times for k in mine],
                                     [[k.times for k in r] for r in refits], 0.5)
    stability = cluster_stability([k.clusters for k in mine], agreement)
    assert cohesion.keys() == stability.keys()
    assert all(cohesion[c] <= stability[c] + 1e-12 for c in cohesion)


def _state(demo, frame, status, cluster=None):
    return TransitionState(demo=demo, frame=frame, time=frame / 10, regime_from=0, regime_to=1,
                           status=status, cluster=cluster, state=np.zeros(2))


def test_kept_transitions_are_the_kept_states_of_each_demo_in_time_order():
    states = [_state(1, 50, KEPT, 3), _state(0, 40, PRUNED), _state(1, 20, KEPT, 4),
              _state(0, 10, KEPT, 3)]
    got = kept_transitions(states, 3)
    assert [k.times.tolist() for k in got] == [[1.0], [2.0, 5.0], []]
    assert [k.clusters.tolist() for k in got] == [[3], [4, 3], []]
    with pytest.raises(ValueError, match="demo 1, outside 0..0"):
        kept_transitions(states, 1)


# --- on a data root (simulated recordings -> lake -> model -> warehouse) ----------------------


def test_a_refit_with_the_models_own_random_state_agrees_with_it_everywhere(tmp_path: Path):
    # The refit reads the features and times the model was fitted on, and clones its
    # estimator: with the same random state it is the same fit.
    s = sample_root_copy(tmp_path / "data")
    a = assess_stability(s.data_root, s.task, random_states=[0], store=False)
    assert a.model_id == s.model_id and a.clusters
    assert [c.stability for c in a.clusters] == [1.0] * len(a.clusters)
    assert [c.cohesion for c in a.clusters] == [1.0] * len(a.clusters)
    with warehouse.reader(s.data_root) as con:
        assert reads.latest_cluster_stability(con, s.model_id) == []  # store=False


def test_each_kept_cluster_gets_a_stored_row_that_the_named_query_shows(tmp_path: Path):
    s = sample_root_copy(tmp_path / "data")
    a = assess_stability(s.data_root, s.task, refits=2)
    assert a.refit_random_states == [1, 2] and a.window_s == 0.5
    with warehouse.reader(s.data_root) as con:
        kept = [c["cluster_id"] for c in reads.model_clusters(con, s.model_id)
                if not c["pruned"]]
        n_kept = sum(t["status"] == KEPT for t in reads.model_transitions(con, s.model_id))
        stored = reads.latest_cluster_stability(con, s.model_id)
        shown = warehouse.run_named_query(con, "cluster_stability").to_pylist()
    assert sorted(c.cluster_id for c in a.clusters) == sorted(kept)
    assert sum(c.n_transitions for c in a.clusters) == n_kept
    assert [r["cluster_id"] for r in stored] == sorted(kept)
    for row, c in zip(stored, a.clusters, strict=True):
        assert 0.0 <= row["stability"] <= 1.0
        assert row["stability"] == pytest.approx(c.stability)
        assert row["cohesion"] == pytest.approx(c.cohesion)
        assert row["cohesion"] <= row["stability"] + 1e-12
        assert (row["n_refits"], row["refit_random_states"]) == (2, "1,2")
    assert [r["stability"] for r in shown] == sorted(r["stability"] for r in stored)
    assert {r["task"] for r in shown} == {s.task}
    text = format_stability(a)
    assert "refitted with random states 1, 2 (the model's is 0)" in text
    assert "least stable: cluster" in text


def test_features_rewritten_since_the_fit_are_refused_naming_the_file(tmp_path: Path):
    s = sample_root_copy(tmp_path / "data")
    with warehouse.reader(s.data_root) as con:
        pid = reads.segmented_procedures(con, s.model_id)[0]["procedure_id"]
    ff = F.read_features(s.data_root, s.task, pid)
    F.write_features(s.data_root, s.task, pid, ff.X * 1.5, ff.columns, ff.t_ns, ff.t_s,
                     frame=ff.frame)  # as a run re-standardising the task would
    with pytest.raises(StabilityError, match=rf"{pid}.*features changed since model"):
        assess_stability(s.data_root, s.task, refits=1)


def test_a_model_no_longer_current_when_the_refits_end_is_not_stored(tmp_path: Path):
    from reports.stability import _store

    s = sample_root_copy(tmp_path / "data")
    stale = StabilityAssessment(s.task, "suturing-an-older-model", 0, [1], 0.5, 6)
    with pytest.raises(StabilityError, match="the current model changed to "
                                             f"{s.model_id} while model suturing-an-older"):
        _store(s.data_root, stale, wait_s=1.0)


def test_the_command_names_a_task_without_a_model_and_refuses_no_refit(tmp_path, capsys):
    s = sample_root_copy(tmp_path / "data")
    data = ["--data", str(s.data_root)]
    assert cli.main(["stability", "--task", "knot_tying", *data]) == cli.EXIT_RUN_FAILED
    assert "task 'knot_tying' has no current model" in capsys.readouterr().err
    assert cli.main(["stability", "--task", s.task, "--refits", "0", *data]) == (
        cli.EXIT_RUN_FAILED)
    assert "--refits must be >= 1, got 0" in capsys.readouterr().err
    assert cli.main(["stability", "--task", s.task, "--refits", "1", *data]) == cli.EXIT_OK
    out = capsys.readouterr().out
    assert f"model {s.model_id}:" in out and "mean stability" in out


# --- in the nightly run (run --stability-refits N) -----------------------------------------


@pytest.mark.slow
def test_a_run_asked_for_refits_assesses_each_model_it_publishes(prefect_harness, sim_recordings,
                                                                 tmp_path):
    data = tmp_path / "data"
    s = run_flows([sim_recordings], data, evaluate=False, stability_refits=1)
    assert s.ok and sorted(a.task for a in s.assessed) == sorted(s.tasks_retrained)
    for a in s.assessed:
        assert a.error is None and a.n_refits == 1
        (kept,) = sql_rows(data, "SELECT n_transition_clusters FROM models WHERE model_id = ?",
                           [a.model_id])
        rows = sql_rows(data, "SELECT refit_random_states, stability FROM cluster_stability "
                              "WHERE model_id = ?", [a.model_id])
        assert a.n_clusters == len(rows) == kept[0]
        assert {r[0] for r in rows} == {"1"} and all(0 <= r[1] <= 1 for r in rows)
        assert a.mean_stability == pytest.approx(np.mean([r[1] for r in rows]))
        assert 0 <= a.mean_cohesion <= a.mean_stability + 1e-12
    assert "stability over 1 refits: mean" in format_summary(s)
    assert "(cohesion " in format_summary(s)
    # Nothing new the next night: nothing published, nothing assessed again.
    again = run_flows([sim_recordings], data, evaluate=False, stability_refits=1)
    assert again.assessed == []


def test_a_failed_assessment_in_a_run_is_reported_and_the_model_stays_published(monkeypatch,
                                                                                 tmp_path):
    import flows.stability as nightly_stability
    from flows.summary import stability_text

    def stale(data_root, task, **kw):
        assert kw["hold_run_lock"] is False  # the run holds it
        raise StabilityError(f"{data_root}/lake/features/task={task}/p1: features changed")

    monkeypatch.setattr(nightly_stability, "assess_stability", stale)
    result = nightly_stability.assess_model_stability.fn(str(tmp_path), "suturing", "m1", 2)
    assert result.error.startswith("StabilityError: ") and "features changed" in result.error
    assert stability_text(result).startswith("STABILITY NOT ASSESSED (model published): ")


def test_the_command_line_takes_the_refits_of_a_run_and_refuses_a_negative_number(tmp_path):
    parse = cli.build_parser().parse_args
    base = ["run", str(tmp_path), "--data", str(tmp_path)]
    assert cli._pipeline_config(parse(base)).stability_refits == 0  # off by default
    config = cli._pipeline_config(parse([*base, "--stability-refits", "2"]))
    assert config.flow_parameters()["stability_refits"] == 2  # what `serve` stores
    with pytest.raises(cli.CliError, match="--stability-refits must be >= 0"):
        cli._pipeline_config(parse([*base, "--stability-refits", "-1"]))


def test_a_model_whose_file_is_gone_is_refused_naming_it(tmp_path: Path):
    from flows.artifacts import model_path

    s = sample_root_copy(tmp_path / "data")
    model_path(s.data_root, s.task, s.model_id).unlink()
    with pytest.raises(StabilityError, match=f"model {s.model_id}: .*{s.model_id}"):
        assess_stability(s.data_root, s.task, refits=1)


def test_a_model_that_kept_nothing_is_reported_empty_without_paying_for_a_refit(monkeypatch):
    from types import SimpleNamespace

    from reports import stability as S

    est = SimpleNamespace(transition_states_=[_state(0, 5, PRUNED)])
    monkeypatch.setattr(S, "refit_kept", lambda *a, **k: pytest.fail("refitted"))
    fitted = S._Fitted("m", est, [np.zeros((10, 2))], [np.arange(10.0)])
    assert S._measure(fitted, [1, 2], 0.5) == []
    a = StabilityAssessment("suturing", "m", 0, [1, 2], 0.5, 1)
    assert a.rows() == [] and a.mean_stability is None and a.mean_cohesion is None
    assert "no kept cluster: the model kept no transition" in format_stability(a)


def test_stability_on_a_data_root_without_a_warehouse_names_it_and_creates_nothing(tmp_path,
                                                                                   capsys):
    typo = tmp_path / "no_such_root"
    assert cli.main(["stability", "--task", "suturing", "--data", str(typo)]) == \
        cli.EXIT_RUN_FAILED
    assert f"no warehouse at {typo}" in capsys.readouterr().err
    assert not typo.exists()  # no folder, no run lock left behind
