"""The defaults of the pipeline's run options, in one place, in a module that imports nothing
heavy: the command line builds its parser (and refuses a busy data root) from them without
importing Prefect, numpy or pyarrow.

TSC's ``rho`` and ``delta`` here are the *pipeline's*, chosen on recordings; the estimator's
own defaults (``tsc.TransitionStateClustering``: rho 0.8, delta 0.01) are the paper's and stay
so (``benchmarks/paper_synthetic.py`` reproduces the paper with them). A run always passes
both explicitly (``flows.config.PipelineConfig`` -> ``flows.training_flow.model_params``), so
the estimator's defaults never decide what the pipeline fits.
"""

from __future__ import annotations

from schemas.rates import DEFAULT_MODEL_RATE_HZ, DEFAULT_RATE_HZ

#: TSC's pruning: regimes and clusters must hold transitions of at least this fraction of the
#: task's procedures. 0.4, not the paper's 80 % (the estimator's own default): real
#: demonstrations are less consistent. Chosen on JIGSAWS suturing / knot tying over random
#: states 0-9, the one value of 0.3-0.5 that raised every figure of both tasks against 0.5
#: (README, "Choices worth knowing").
DEFAULT_RHO = 0.4
#: TSC's loop compaction threshold, in squared standardised units (see flows.training_flow's
#: docstring); not the paper's 0.01 (the estimator's own default). On the simulator's
#: suturing and needle passing recordings (10 Hz, 9 procedures each) every delta in
#: 0.01 .. 0.1 keeps the separate throws apart (boundary F1 0.83 / 0.69 at ±1 s); 0.3 already
#: merges throws at different insertion points (0.67 / 0.61) and 1.0 most of them
#: (0.52 / 0.41): the paper's rule, delta below the distance between insertion points. 0.05
#: sits inside that plateau. On JIGSAWS suturing and knot tying nothing is compacted up to
#: 1.0, and 2.0 / 5.0 compact real switches (suturing F1 0.667 -> 0.653 / 0.577).
DEFAULT_DELTA = 0.05
#: Kinematics rate of the pipeline's lake (``--rate-hz``): the aligner's 30 Hz default (issue
#: 3). TSC itself works on fewer rows, at the model rate (``--model-rate-hz``,
#: :data:`MODEL_RATE_HZ`, 10 Hz), taken from the lake by the features step.
PIPELINE_RATE_HZ = DEFAULT_RATE_HZ
MODEL_RATE_HZ = DEFAULT_MODEL_RATE_HZ
#: TSC's shortest regime segment, in seconds (``min_segment_frames`` at the model rate): the
#: change-point search puts no two regime changes closer. Chosen on JIGSAWS suturing and knot
#: tying (needle passing held out): over random states 0-4, boundary F1 at +-1 s 0.62 / 0.58
#: with 0.6 s (the estimator's 6 frames at 10 Hz), 0.64 / 0.60 with 1.5 s; 1.2 s and 2.0 s
#: gave 0.63 / 0.59 and 0.64 / 0.59 over three (README, "Choices worth knowing").
MIN_SEGMENT_S = 1.5
#: ``evaluate --tolerance-s``: a found boundary within this many seconds of an annotated one
#: counts as a hit.
DEFAULT_TOLERANCE_S = 1.0
#: ``run --evaluate-max``: the most annotated procedures a run scores a new model on (a stable
#: sample, ``reports.evaluate.scored_sample``; ``evaluate`` scores every one). Scoring reads
#: each scored procedure's lake file, ~17 ms on the 3,000-recording fleet with a cold page
#: cache, so a fleet annotated throughout would pay for every procedure every night: 51 s of
#: a 173 s 1 % night at 3,000. On that fleet (1,010 annotated procedures a task) 500 of them
#: gave each task's boundary F1 within 0.001 of all of them, its 95 % interval +-0.011 instead
#: of +-0.007, in half the time (README, "Fleet scale"); every JIGSAWS task and the demo are
#: scored whole.
EVALUATE_MAX_PROCEDURES = 500
#: ``stability --refits``: how many refits with other random states a stability assessment
#: compares the current model with (each costs one fit of the task). Three, as the diagnosis
#: found four fits give the picture of ten (README, "Which switches are missed").
STABILITY_REFITS = 3
#: ``stability --window-s``: a refit agrees with a kept transition when it keeps one this
#: close in the same procedure (half the boundary tolerance: the same cut, not a neighbour).
STABILITY_WINDOW_S = 0.5
