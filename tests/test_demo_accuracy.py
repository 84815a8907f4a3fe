"""Demo accuracy: the boundaries TSC finds on the demo's suturing recordings match the
simulator's true transitions with boundary F1 >= 0.6 at ±1 s (tsc.metrics.boundary_scores).

The recordings are exactly the ones ``tsc-pipeline demo`` writes for suturing (same seed, same
start times, the same salvaged truncated recording: suturing is the demo's first task), run
through the same pipeline at the same rate and parameters (the CLI defaults); scored on the 9
complete recordings, whose truth the simulator knows. The figure is printed (``pytest -s``)
either way.
"""

from __future__ import annotations

import pytest

pytestmark = pytest.mark.slow

MIN_F1 = 0.6
TOLERANCE_S = 1.0


def test_demo_suturing_boundaries_match_simulator_truth(prefect_harness, tmp_path):
    from flows.demo import DEFAULT_PROCEDURES, read_truth, write_demo_recordings
    from flows.nightly import run_pipeline
    from flows.training_flow import DEFAULT_DELTA, DEFAULT_RHO
    from reports.truth import truth_boundary_scores

    incoming = tmp_path / "incoming"
    # With the bad files: the truncated recording is a suturing one in the demo too.
    write_demo_recordings(incoming, n_per_task=DEFAULT_PROCEDURES, tasks=("suturing",))
    data = tmp_path / "data"
    summary = run_pipeline([str(incoming)], str(data), rho=DEFAULT_RHO, delta=DEFAULT_DELTA)
    assert summary.ok, summary.failed_tasks
    prf, n = truth_boundary_scores(data, read_truth(incoming), "suturing", TOLERANCE_S)
    print(f"\ndemo suturing boundary scores at ±{TOLERANCE_S} s over {n} procedures: "
          f"precision {prf.precision:.3f} recall {prf.recall:.3f} F1 {prf.f1:.3f}")
    assert n == DEFAULT_PROCEDURES
    assert prf.f1 >= MIN_F1, f"boundary F1 {prf.f1:.3f} < {MIN_F1} (P {prf.precision:.3f}, " \
                             f"R {prf.recall:.3f})"
