"""Steps 6-8 of Algorithm 1: the transitions that survived regime pruning and loop compaction
are clustered by a DP-GMM in state space (section 4.5), each state cluster is split by a
DP-GMM over its transitions' times (section 4.6), and every sub-cluster seen in fewer than a
fraction rho of the demos is pruned (section 5.3 / Fig. 5).

:class:`TransitionClusterer` holds the estimator's parameters of these steps
(``tsc.TransitionStateClustering`` documents them) and does the three steps on a fit's
transitions.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from sklearn.covariance import ledoit_wolf
from sklearn.utils import check_random_state

from tsc.clock import DemoClock, fractions
from tsc.dpgmm import DPGMM, SEED_MAX
from tsc.slots import ordered_slots
from tsc.types import PRUNED, TransitionCluster, TransitionState

TIME_DOF = 20.0  # Wishart dof of the time DP-GMM when its scale is the expected jitter
_STATE_FIT_MAX = 10_000  # transition states the state DP-GMM is fitted on at most
_TIME_FIT_MAX = 5_000  # transition times each time DP-GMM is fitted on at most


def _median_visits(demo: np.ndarray) -> int:
    """How many of a set of transitions the median demo among theirs has."""
    return int(np.median(np.unique(demo, return_counts=True)[1]))


def below_rho(fraction: float | np.ndarray, rho: float) -> np.ndarray:
    """Whether a fraction of the demos is under ``rho``: the pruning rule of regimes (step 4)
    and clusters (step 8, and again after the transient merge). A fraction exactly at ``rho``
    (5 of 10 demos at 0.5) is kept whatever the rounding of the division."""
    return np.asarray(fraction) < float(rho) - 1e-12


class _Survivors(NamedTuple):
    """The transitions that survived regime pruning and compaction, one row each: what steps
    6-8 cluster."""

    points: np.ndarray  # the state x at each transition, (n, d)
    shifted_time: np.ndarray  # the algorithm's clock (after loop compaction)
    recorded_time: np.ndarray  # the recordings' clock
    demo: np.ndarray  # the demo each comes from

    @classmethod
    def of(cls, states: list[TransitionState]) -> _Survivors:
        return cls(
            points=np.vstack([s.state for s in states]),
            shifted_time=np.array([s.shifted_time for s in states]),
            recorded_time=np.array([s.time for s in states]),
            demo=np.array([s.demo for s in states]),
        )


def _scale(points: np.ndarray) -> np.ndarray:
    """Per column standard deviation, 1 for a constant column (it stays constant)."""
    sd = points.std(axis=0)
    return np.where(sd > 0, sd, 1.0)


def _robust_cov(points: np.ndarray, fallback: np.ndarray) -> np.ndarray:
    """Ledoit-Wolf covariance (well conditioned with few points); ``fallback`` for n < 3.

    Two points are too few: each centred outer product equals their sample covariance, so
    Ledoit-Wolf's shrinkage is 0 and the ellipsoid is a line (a small fleet's cluster of one
    transition from each of two demos then contained nothing new)."""
    if points.shape[0] < 3:
        return fallback.copy()
    cov, _ = ledoit_wolf(points)
    d = cov.shape[0]
    # A cluster of identical states has zero spread: keep a tiny ellipsoid, never singular.
    floor = 1e-9 * max(float(np.trace(fallback)) / d, 1e-12)
    return cov + floor * np.eye(d)


@dataclass(frozen=True)
class TransitionClusterer:
    """Steps 6-8 with the estimator's parameters of the same names."""

    rho: float
    prune_clusters: bool
    n_clusters_max: int
    n_time_clusters_max: int
    cluster_covariance_prior: float
    time_covariance_prior: float
    time_jitter_fraction: float | None
    time_sd_factor: float
    weight_concentration_prior: float | None
    repeat_split: str = "time"

    def cluster(
        self, states: list[TransitionState], survivors: list[int], taus: list[np.ndarray],
        clocks: list[DemoClock], seed_state: int, seed_time: int,
    ) -> list[TransitionCluster]:
        """Steps 6-8 on the transitions ``states[j]``, ``j`` in ``survivors``: state clusters,
        their time sub-clusters, each sub-cluster a ``TransitionCluster``, pruned by ``rho``
        (the states take the cluster, or the pruned status, of theirs). ``clocks``: each
        demo's fraction axis (``tsc.clock``)."""
        if not survivors:
            return []
        found = _Survivors.of([states[j] for j in survivors])
        fraction = fractions(found.shifted_time, found.demo, clocks)
        state_labels = self._state_clusters(found.points, seed_state)  # step 6
        groups, regions = self._time_sub_clusters(state_labels, found, fraction,  # step 7
                                                  seed_time)
        time_floor = min(float(t[0]) for t in taus)  # a window never starts before it
        clusters, groups = self._prune_clusters(groups, regions, found, fraction,  # step 8
                                                len(taus), time_floor)
        for c, g in zip(clusters, groups, strict=True):
            for j in g.tolist():
                st = states[survivors[j]]
                if c.pruned:
                    st.status = PRUNED
                else:
                    st.cluster = c.cluster_id
        return clusters

    def _sub_dpgmm(
        self, n_components: int, seed: int, covariance_prior: float, dof: float | None = None,
        merge: bool = True, max_fit_samples: int = _STATE_FIT_MAX,
    ) -> DPGMM:
        # Few points: run the variational EM to a tight tolerance (cheap), so that redundant
        # components are emptied by the DP prior instead of splitting true clusters. At fleet
        # scale, on a seeded subsample of bounded size, then every point is assigned (as the
        # regime DP-GMM does): the cost stays linear, and the number of clusters the DP prior
        # supports does not grow with the number of procedures.
        return DPGMM(
            n_components=n_components,
            weight_concentration_prior=self.weight_concentration_prior,
            max_iter=2000,
            tol=1e-7,
            max_fit_samples=max_fit_samples,
            covariance_prior=covariance_prior,
            degrees_of_freedom_prior=dof,
            dtype="float64",
            merge=merge,
            random_state=seed,
        )

    def _state_clusters(self, points: np.ndarray, seed: int) -> np.ndarray:
        """Step 6 (section 4.5): the DP-GMM over the transition states, in standardised space
        (scale-free; the ellipsoids are reported in x units)."""
        if points.shape[0] < 2:
            return np.zeros(1, dtype=np.int64)
        model = self._sub_dpgmm(
            int(self.n_clusters_max), seed, float(self.cluster_covariance_prior)
        )
        return model.fit_predict((points - points.mean(axis=0)) / _scale(points))

    def _time_sub_clusters(self, state_labels: np.ndarray, found: _Survivors,
                           fraction: np.ndarray, seed: int
                           ) -> tuple[list[np.ndarray], list[int | None]]:
        """Step 7 (section 4.6): each state cluster split by a DP-GMM over its transitions'
        times; the members (indices into ``found``) of every sub-cluster, and for each slot
        (``repeat_split="order"``) the id of the region it was cut from, else None.

        Time sub-clusters separate distinct visits of one state region (circle cutting
        passes a point twice, suturing repeats a throw), not the timing jitter of one
        transition (see ``time_jitter_fraction`` and :meth:`_time_axis`). With
        ``repeat_split="order"`` a time sub-cluster that the median demo still visits
        ``m >= 2`` times (visits that the demos' speeds smear together in time) is cut into
        ``m`` slots by the visits' order in each demo (``tsc.slots``)."""
        rs = check_random_state(seed)
        groups: list[np.ndarray] = []
        regions: list[int | None] = []
        for c in np.unique(state_labels):
            members = np.flatnonzero(state_labels == c)
            t, prior, dof = self._time_axis(found.shifted_time[members], fraction[members],
                                            repeated=_median_visits(found.demo[members]) >= 2)
            time_labels = self._split_times(t, prior, dof, rs)
            for tc in np.unique(time_labels):
                sub = members[time_labels == tc]
                visits = _median_visits(found.demo[sub])
                if self.repeat_split != "order" or visits < 2:
                    groups.append(sub)
                    regions.append(None)
                    continue
                slot = ordered_slots(fraction[sub], found.demo[sub], visits)  # tsc.slots
                region = len(groups)  # any id unique to this sub-cluster
                for k in np.unique(slot):
                    groups.append(sub[slot == k])
                    regions.append(region)
        return groups, regions

    def _time_axis(self, shifted_time: np.ndarray, fraction: np.ndarray, *,
                   repeated: bool) -> tuple[np.ndarray, float, float | None]:
        """The times of one state cluster's transitions that step 7 splits, and the Wishart
        scale and dof of its DP-GMM. A region the demos visit once: the seconds, and a prior
        of the full spread of its times (no split). A region the (median) demo visits several
        times (``repeated``): time on the demos' fraction axis (``tsc.clock``: the fraction
        of the demo's shifted duration, or of the reference demo it is aligned onto), where a
        demo twice as slow makes the same repetition at the same fraction, and a prior sd of
        the expected jitter."""
        prior, dof = float(self.time_covariance_prior), None
        t = shifted_time
        if self.time_jitter_fraction is not None and repeated:
            t = fraction
            if t.std() > 0:
                jitter_prior = (float(self.time_jitter_fraction) / float(t.std())) ** 2
                if jitter_prior < prior:
                    dof = TIME_DOF
                    prior = dof * jitter_prior
        return t, prior, dof

    def _split_times(self, t: np.ndarray, prior: float, dof: float | None,
                     rs: np.random.RandomState) -> np.ndarray:
        """The time sub-cluster of each of ``t`` (one state cluster); a seed is drawn from
        ``rs`` only for a cluster that can split."""
        if not (t.size >= 2 and t.std() > 0 and int(self.n_time_clusters_max) > 1):
            return np.zeros(t.size, dtype=np.int64)
        # With the jitter prior (dof set), which already says how wide one visit is, no merge
        # moves: their DP partition bonus (~14 nats for two visits of 10 transitions)
        # outweighs the evidence of visits 5 prior sds apart and merged distinct suturing
        # throws.
        model = self._sub_dpgmm(
            int(self.n_time_clusters_max), int(rs.randint(SEED_MAX)), prior, dof,
            merge=dof is None, max_fit_samples=_TIME_FIT_MAX,
        )
        return model.fit_predict(((t - t.mean()) / t.std())[:, None])

    def _prune_clusters(
        self, groups: list[np.ndarray], regions: list[int | None], found: _Survivors,
        fraction: np.ndarray, n_demos: int, time_floor: float,
    ) -> tuple[list[TransitionCluster], list[np.ndarray]]:
        """Step 8 (section 5.3): a ``TransitionCluster`` of every group, numbered by its time
        (as the paper's figures), pruned when its transitions come from fewer than a fraction
        ``rho`` of the demos; the groups in that order."""
        order = sorted(range(len(groups)), key=lambda i: (
            float(found.shifted_time[groups[i]].mean()), int(groups[i].min())))
        groups, regions = [groups[i] for i in order], [regions[i] for i in order]
        points = found.points
        global_cov = _robust_cov(points, np.diag(_scale(points) ** 2))
        clusters: list[TransitionCluster] = []
        for cid, (g, region) in enumerate(zip(groups, regions, strict=True)):
            n_d = int(np.unique(found.demo[g]).size)
            lo, hi = self._time_window(found.shifted_time[g], time_floor)
            lo_recorded, hi_recorded = self._time_window(found.recorded_time[g], time_floor)
            lo_fraction, hi_fraction = self._time_window(fraction[g], -np.inf)
            clusters.append(
                TransitionCluster(
                    cluster_id=cid,
                    state_mean=points[g].mean(axis=0),
                    state_cov=_robust_cov(points[g], global_cov),
                    time_lo=lo,
                    time_hi=hi,
                    n_transitions=int(g.size),
                    n_demos=n_d,
                    pruned=bool(self.prune_clusters and below_rho(n_d / n_demos, self.rho)),
                    time_lo_recorded=lo_recorded,
                    time_hi_recorded=hi_recorded,
                    fraction_lo=lo_fraction,
                    fraction_hi=hi_fraction,
                    region=region,
                )
            )
        return clusters, groups

    def _time_window(self, t: np.ndarray, time_floor: float) -> tuple[float, float]:
        """Mean -+ ``time_sd_factor`` sd of ``t``, never starting before ``time_floor``."""
        half = float(self.time_sd_factor) * float(t.std())
        return max(float(t.mean()) - half, time_floor), float(t.mean()) + half
