"""Which kept cluster a transition of a new demonstration joins
(``TransitionStateClustering.segment``): the most likely of those that contain it."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy.stats import chi2

from tsc.clock import DemoClock
from tsc.types import PRUNED, TransitionCluster, TransitionState


def join_clusters(states: Sequence[TransitionState], x: np.ndarray,
                  clusters: Sequence[TransitionCluster], *, chi2_quantile: float,
                  time_margin: float, time_sd_factor: float, jitter: int,
                  period: float, clock: DemoClock | None = None) -> None:
    """Set each of ``states`` (transitions of the demo ``x``, rows = frames) to the most
    likely of ``clusters`` (the kept ones) that contain it, else to the pruned status.

    Contain: d^2 (Mahalanobis, the cluster's mean and covariance) under the ``chi2_quantile``
    of chi2 with d dof for the state of some frame within ``jitter`` frames of the transition
    (it is located only that precisely), and a time inside the cluster's interval widened by
    ``time_margin`` times its half-width plus one frame (``period``). The time is the
    ``shifted_time`` on the demo's fraction axis (``clock``, ``tsc.clock``) against the
    cluster's ``fraction_lo``/``fraction_hi``: a slower operator makes
    the same transition later in seconds but at the same fraction (on JIGSAWS suturing,
    procedures the model never saw kept 69 % of TSC-Surgeme so, 60 % in seconds; README,
    "Choices worth knowing"). In seconds (``time_lo``/``time_hi``) for a model fitted before
    clusters had a fraction window, or without ``clock``.

    Most likely: the largest Gaussian density of the state times that of the time (the
    interval's centre, sd its half-width over ``time_sd_factor``), equal weights. Not the
    smallest Mahalanobis distance: that ignores a cluster's volume, so a broad cluster
    (transitions of several kinds) takes the transitions of the tight ones inside it (on
    JIGSAWS suturing, procedures the model never saw kept 43 % of TSC-Surgeme that way, 60 %
    so; README, "Choices worth knowing")."""
    d = x.shape[1]
    limit = float(chi2.ppf(chi2_quantile, df=d))
    precisions = [np.linalg.inv(c.state_cov) for c in clusters]
    log_dets = [float(np.linalg.slogdet(c.state_cov)[1]) for c in clusters]
    fraction_unit = None if clock is None else clock.unit(period)
    for st in states:
        near = x[max(0, st.frame - jitter) : st.frame + jitter + 1]
        # once per transition, not per cluster: an interpolation on the aligned clock
        fraction = None if clock is None else float(clock.fraction(st.shifted_time))
        best, best_cost = None, np.inf
        for c, p, log_det in zip(clusters, precisions, log_dets, strict=True):
            diff = near - c.state_mean
            d2 = float(np.einsum("nd,de,ne->n", diff, p, diff).min())
            time_cost = _time_cost(st, c, fraction, fraction_unit, time_margin=time_margin,
                                   time_sd_factor=time_sd_factor, period=period)
            if d2 > limit or time_cost is None:
                continue
            cost = d2 + log_det + time_cost  # -2 log density + const
            if cost < best_cost:
                best, best_cost = c.cluster_id, cost
        if best is None:
            st.status = PRUNED
        else:
            st.cluster = best


def _time_cost(st: TransitionState, c: TransitionCluster, fraction: float | None,
               fraction_unit: float | None, *, time_margin: float, time_sd_factor: float,
               period: float) -> float | None:
    """-2 log of the time's Gaussian density under ``c`` (+ const), or None when the time is
    outside ``c``'s widened interval; on the fraction axis (``st``'s time there, and one
    frame period there) when both ``c`` and the demo's clock allow."""
    if fraction is not None and c.fraction_lo is not None and c.fraction_hi is not None:
        t, lo, hi, unit = fraction, c.fraction_lo, c.fraction_hi, float(fraction_unit)
    else:
        t, lo, hi, unit = st.shifted_time, c.time_lo, c.time_hi, period
    half = 0.5 * (hi - lo)
    margin = time_margin * half + unit
    if not lo - margin <= t <= hi + margin:
        return None
    time_sd = max(half / time_sd_factor, unit)
    z = (t - 0.5 * (lo + hi)) / time_sd
    return z * z + 2.0 * float(np.log(time_sd))
