"""The Transition State Clustering estimator (Krishnan et al., Algorithm 1).

Steps, in the paper's order (section 4 and Algorithm 1):

1. n(t) = [x(t+w); ...; x(t)] for every frame (``window`` = w, the paper uses w = 1);
2. a DP-GMM over all n(t) (standardised; optionally PCA) gives every frame a regime;
   one-frame blips are removed (runs shorter than ``min_segment_frames``);
   consecutive components with one linear dynamics are merged into one regime
   (``regime_merge_tol``; beyond the paper, see ``tsc.regimes.merge_same_dynamics``);
3. transition states are frames where the regime label changes;
4. **regime pruning**: transitions to or from regimes whose frames come from fewer than a
   fraction ``rho`` of the demos are pruned (section 4.3);
5. **loop compaction**: consecutive repetitions i->j ... i->j whose DTW-aligned L2 distance is
   ``<= delta`` are compacted and later time stamps shifted back (section 4.4);
6. a DP-GMM over the remaining transition states in state space x(t+1) (section 4.5);
7. a DP-GMM over transition times inside each state cluster (section 4.6);
8. clusters seen in fewer than ``rho`` of the demos are pruned (section 5.3 / Fig. 5).

Beyond the paper, after step 8 (and after joining the clusters in ``segment``): two kept
transitions at most ``transient_frames`` apart become one at their middle frame
(``tsc.transients``; off by default). In ``fit``, step 8's rule then runs once more on what
the merge kept: a cluster whose kept transitions now come from fewer than ``rho`` of the
demos is pruned, and its transitions join the most likely kept cluster that contains them,
as in ``segment``.

The authors' public code differs from the paper: it prunes state *clusters* instead of
regimes and compacts loops *last*. We follow the paper: regimes are pruned (step 4) before
compaction (step 5), and the cluster pruning of the experiments (step 8) comes after both.

Conventions: a transition at ``frame`` t means the new segment starts at row t, and its state
is x(t) (the x(t+1) of the last window of the old regime). Times are seconds when ``times``
are given, else frame indices. Each transition carries its recorded ``time`` and its
compaction-``shifted_time``; steps 7-8 and ``segment`` work on the shifted times, and each
cluster reports its window on both clocks (``time_lo``/``time_hi`` shifted,
``time_lo_recorded``/``time_hi_recorded`` recorded).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import ClassVar, NamedTuple

import numpy as np
from sklearn.base import BaseEstimator
from sklearn.decomposition import PCA
from sklearn.utils import check_random_state
from sklearn.utils.validation import check_is_fitted

from tsc.changepoints import check_weights, regime_breaks, segment_majority
from tsc.clock import DemoClock, demo_clocks, profile, reference_demo, warp_onto
from tsc.clustering import TransitionClusterer, below_rho
from tsc.compaction import compact_loops
from tsc.demos import check_demo, check_demos, check_times
from tsc.dpgmm import DPGMM, SEED_MAX
from tsc.labels import label_changes, runs
from tsc.membership import join_clusters
from tsc.parallel import ordered_map
from tsc.params import Constraint, Interval, Options, check_params
from tsc.regimes import (
    DynamicsMerge,
    absorb_pruned,
    demo_chunks,
    gather_window_rows,
    label_dtype,
    smooth_labels,
    stacked_window_vectors,
    window_moments,
)
from tsc.slots import reassign_in_order, regions_as_one
from tsc.transients import merge_transients, thinned_clusters
from tsc.types import (
    COMPACTED,
    KEPT,
    PRUNED,
    Segment,
    Segmentation,
    TransitionCluster,
    TransitionState,
)

_CHUNK_ROWS = 262_144  # n(t) rows built and labelled at a time (~60 MiB at 28 columns)
_PCA_MAX_ROWS = 200_000  # rows the regime PCA sees at most (a seeded subsample beyond)


class _RegimeLabelling(NamedTuple):
    """What labelling the demos with regimes found that relabelling them again reuses."""

    merged: np.ndarray  # component -> the representative of its dynamics (regime_merge_tol)
    breaks: list[np.ndarray]  # per demo change points (empty without change-point regimes)


class _Seeds(NamedTuple):
    """The seed of every random step of one fit, drawn from ``random_state`` in this order."""

    regime: int
    state: int
    time: int
    pca: int


class TransitionStateClustering(BaseEstimator):
    """Transition State Clustering with scikit-learn conventions.

    Follows the paper's Algorithm 1 where the authors' public code differs: regimes (not
    state clusters) are pruned by ``rho``, and pruning comes before loop compaction (the
    code compacts last); see the module docstring for the order of the steps.

    Parameters
    ----------
    window : w, n(t) stacks x(t..t+w) (paper: 1).
    rho : pruning fraction in (0, 1]; regimes and clusters seen in fewer than ``rho`` of the
        demos are pruned (paper: 0.8).
    delta : compaction threshold (>= 0, may be ``inf``) on the DTW-aligned mean squared L2
        distance, in squared units of the state: repetitions with ``d <= delta`` are loops.
    n_regimes_max, n_clusters_max, n_time_clusters_max : DP truncation levels of the regime,
        state-cluster and time-cluster DP-GMMs.
    min_segment_frames : regime runs shorter than this are blips absorbed by their neighbour.
    regime_merge_tol : regime components that follow each other and share one linear
        dynamics are one regime (the paper's model, section 3), even when the DP-GMM, which
        also fits where the states lie, split them into a "moving" and a "settling" component:
        they are merged when, next to their boundaries, swapping their conditional models
        x(t+1) | x(t) loses at most this many nats per frame (``min_segment_frames`` frames
        each side; ``tsc.regimes.merge_same_dynamics``; beyond the paper). ``None``: no
        merging.
    regime_changepoint_penalty : if set (the product's pipeline uses 1.5), each demo's regime
        labels are held constant between the change points of its standardised n(t) rows
        (PELT, l2 cost, penalty this factor times d log T, segments of at least
        ``min_segment_frames``), each segment taking its most frequent DP-GMM component
        (``tsc.changepoints``; beyond the paper). ``None``: the per-frame labels with
        run-length smoothing, as in the paper.
    regime_changepoint_weights : per feature of x (d values > 0), the weight of that feature
        in the change-point cost (both its copies in n(t) are scaled by it before the search);
        ``None``: every feature counts the same. The pipeline weights the grippers
        (``ingest.features.changepoint_weights``). Not with ``regime_pca_dims``.
    regime_pruning : what becomes of the frames of a pruned regime. ``"absorb"`` (the paper's
        Algorithm 1, line 5): they join the preceding kept regime, so a demo that lives in
        regimes of its own (another operator or set-up) loses its transitions with them.
        ``"relabel"``: the pruned regimes leave the regime model, and every frame is labelled
        again by the kept ones (each frame's most likely kept component; the same change
        points), so such a demo is described by the shared regimes; regimes that then fall
        under ``rho`` are absorbed. ``segment`` uses the model so reduced. Beyond the paper.
    regime_pca_dims : if set, PCA of the standardised n(t) to this many dims before the regime
        DP-GMM (faster at high dimension).
    weight_concentration_prior : DP concentration of every DP-GMM (None: 1 / truncation).
    max_fit_samples, dpgmm_tol, dpgmm_max_iter : regime DP-GMM budget (see ``tsc.dpgmm``).
    cluster_covariance_prior : Wishart scale of the state and time DP-GMMs as a fraction of
        the data covariance. These see few points (tens per cluster), where scikit-learn's
        default (the full data covariance) swamps tight clusters and merges distinct ones.
    time_covariance_prior : the same for the 1-D time DP-GMM inside each state cluster
        (1.0: the spread of the cluster's times, so jitter is not split); an upper bound
        when ``time_jitter_fraction`` is set.
    time_jitter_fraction : if set (default 0.05), a state cluster that the median demo
        visits at least twice is sub-clustered on each transition's time as a fraction of
        its demo's (compaction-shifted) duration, or of the reference demo with
        ``repeat_clock="aligned"`` (demos of different speed make the same
        repetition at the same fraction), with a Wishart prior of a sub-cluster sd of this
        fraction (``tsc.clustering.TIME_DOF`` degrees of freedom) and no merge moves: visits at well
        separated times split into one sub-cluster per visit. A cluster visited once per
        demo keeps the rule on seconds with ``time_covariance_prior`` (jitter is not
        split). ``None``: that rule for every cluster.
    repeat_split : ``"time"`` (default, the paper's): step 7 is the time DP-GMM above;
        ``"order"`` (beyond the paper; the pipeline's, README "Choices worth knowing"): then
        each time sub-cluster that the median demo still visits ``m >= 2`` times is cut into
        ``m`` slots by the visits' order in each demo, each visit the slot of the
        order-preserving assignment closest to the slots' times on the fraction axis
        (``repeat_clock``; ``tsc.slots``).
    repeat_clock : the fraction axis of step 7's repeated visits, of the slots and of
        ``segment``'s time windows (``tsc.clock``). ``"duration"`` (default): the fraction of
        each demo's (compaction-shifted) duration. ``"aligned"`` (beyond the paper; the
        pipeline's): that fraction carried onto the fit's medoid demo (least summed DTW
        distance to the others) by DTW of the two demos' features (``clock_reference_``), so
        a demo slow in one phase and quick in the next makes each repetition at the
        reference's fraction of it.
    time_sd_factor : a cluster's time interval is mean +- ``time_sd_factor`` sd of its
        transition times, never starting before the demos' first time stamp:
        ``time_lo``/``time_hi`` on the compaction-shifted times
        (``TransitionState.shifted_time``, the algorithm's time axis, used by ``segment``),
        ``time_lo_recorded``/``time_hi_recorded`` on the recorded times
        (``TransitionState.time``, the recordings' clock, for reports and SQL users).
    segment_chi2_quantile, segment_time_margin : rule of ``segment``: a new transition joins the
        most likely of the kept clusters with d^2 (Mahalanobis) under the chi2 quantile (d
        dof) and a time inside the interval widened by ``segment_time_margin`` times its
        half-width (plus one frame / sample period); otherwise it is pruned.
    transient_frames : if set (the product's pipeline uses ``min_segment_frames``), two kept
        transitions of one demo at most this many frames apart are one change over a
        transient the change points could not resolve: one kept transition at their middle
        frame, in the first's cluster, the second pruned (``tsc.transients``; after steps
        6-8 in ``fit``, after joining the clusters in ``segment``; beyond the paper). In
        ``fit`` a cluster the merge leaves with kept transitions in fewer than ``rho`` of the
        demos is then pruned (``thinned_clusters_``), its transitions joining the most likely
        kept cluster that contains them (else pruned). ``None``: every kept transition is a
        boundary, as in the paper.
    prune_regimes, compact, prune_clusters : switch the individual steps off (ablations).
    random_state : seed; a fixed value gives the same model.

    Fitted attributes: ``transitions_``, ``transition_states_``, ``clusters_``, ``segments_``,
    ``n_regimes_`` (DESIGN.md), plus ``regime_labels_`` (per demo, per frame regime after
    smoothing), ``pruned_regimes_``, ``regime_demo_fraction_``, ``regime_model_``, and
    ``empty_reason_``: None when a cluster was kept, else why none was (the largest regime
    and cluster supports found and the rho that would keep something),
    ``thinned_clusters_``: the clusters pruned after the transient merge, and
    ``clock_reference_``: the reference demo of ``repeat_clock="aligned"`` as
    ``tsc.clock.profile`` resamples it, and ``clock_reference_demo_``, its index among the
    fitted demos (both None with ``"duration"``).
    """

    def __init__(
        self,
        *,
        window: int = 1,
        rho: float = 0.8,
        delta: float = 0.01,
        n_regimes_max: int = 20,
        n_clusters_max: int = 20,
        n_time_clusters_max: int = 5,
        min_segment_frames: int = 6,
        regime_merge_tol: float | None = 0.5,
        regime_changepoint_penalty: float | None = None,
        regime_changepoint_weights: Sequence[float] | None = None,
        regime_pruning: str = "absorb",
        regime_pca_dims: int | None = None,
        weight_concentration_prior: float | None = None,
        max_fit_samples: int | None = 8000,
        dpgmm_tol: float = 1e-3,
        dpgmm_max_iter: int = 200,
        cluster_covariance_prior: float = 0.3,
        time_covariance_prior: float = 1.0,
        time_jitter_fraction: float | None = 0.05,
        time_sd_factor: float = 2.0,
        repeat_split: str = "time",
        repeat_clock: str = "duration",
        segment_chi2_quantile: float = 0.99,
        segment_time_margin: float = 0.5,
        transient_frames: int | None = None,
        prune_regimes: bool = True, compact: bool = True, prune_clusters: bool = True,
        random_state: int | np.random.RandomState | None = None,
    ) -> None:
        self.window = window
        self.rho = rho
        self.delta = delta
        self.n_regimes_max = n_regimes_max
        self.n_clusters_max = n_clusters_max
        self.n_time_clusters_max = n_time_clusters_max
        self.min_segment_frames = min_segment_frames
        self.regime_merge_tol = regime_merge_tol
        self.regime_changepoint_penalty = regime_changepoint_penalty
        self.regime_changepoint_weights = regime_changepoint_weights
        self.regime_pruning = regime_pruning
        self.regime_pca_dims = regime_pca_dims
        self.weight_concentration_prior = weight_concentration_prior
        self.max_fit_samples = max_fit_samples
        self.dpgmm_tol = dpgmm_tol
        self.dpgmm_max_iter = dpgmm_max_iter
        self.cluster_covariance_prior = cluster_covariance_prior
        self.time_covariance_prior = time_covariance_prior
        self.time_jitter_fraction = time_jitter_fraction
        self.time_sd_factor = time_sd_factor
        self.repeat_split = repeat_split
        self.repeat_clock = repeat_clock
        self.segment_chi2_quantile = segment_chi2_quantile
        self.segment_time_margin = segment_time_margin
        self.transient_frames = transient_frames
        self.prune_regimes = prune_regimes
        self.compact = compact
        self.prune_clusters = prune_clusters
        self.random_state = random_state

    # ------------------------------------------------------------- validation
    #: What each checked parameter accepts (``tsc.params``), in the order they are checked.
    _parameter_table: ClassVar[dict[str, list[Constraint]]] = {
        "window": [Interval("integer", 1, None)],
        "rho": [Interval("real", 0, 1, closed="right")],
        "delta": [Interval("real", 0, None, note="or inf")],
        "n_regimes_max": [Interval("count", 1, None)],
        "n_clusters_max": [Interval("count", 1, None)],
        "n_time_clusters_max": [Interval("count", 1, None)],
        "min_segment_frames": [Interval("count", 1, None)],
        "transient_frames": [Interval("count", 1, None), None],
        "regime_changepoint_penalty": [Interval("real", 0, None, closed="neither"), None],
        "regime_merge_tol": [Interval("real", 0, None), None],
        "regime_pruning": [Options(("absorb", "relabel"))],
        "repeat_split": [Options(("time", "order"))],
        "repeat_clock": [Options(("duration", "aligned"))],
        "regime_pca_dims": [Interval("count", 1, None), None],
        "segment_chi2_quantile": [Interval("real", 0, 1, closed="neither")],
        "cluster_covariance_prior": [Interval("real", 0, None, closed="neither")],
        "time_covariance_prior": [Interval("real", 0, None, closed="neither")],
        "time_jitter_fraction": [Interval("real", 0, None, closed="neither"), None],
        "time_sd_factor": [Interval("real", 0, None)],
        "segment_time_margin": [Interval("real", 0, None)],
    }

    def _check_params(self) -> None:
        check_params(self.get_params(deep=False), self._parameter_table)
        if self.regime_changepoint_weights is not None and self.regime_pca_dims is not None:
            raise ValueError("regime_changepoint_weights weigh the n(t) columns; they cannot be "
                             "combined with regime_pca_dims (the search would see PCA axes)")

    # ---------------------------------------------------------------- regimes
    def _fit_scaler(self, xs: list[np.ndarray]) -> None:
        """Mean and scale of every n(t) column over all demos; beyond one chunk of rows
        without building n(t) (column sums per demo: the same statistics up to rounding)."""
        if sum(x.shape[0] - self.window for x in xs) > _CHUNK_ROWS:
            mean, sd, magnitude = window_moments(xs, self.window)
        else:
            # One chunk: the stacked rows themselves, summed in the same order as before
            # chunking, so a fit of this size is bit for bit what it was (the fit is
            # sensitive to rounding the way it is to its seed).
            z = stacked_window_vectors(xs, self.window)
            magnitude = max(float(z.max()), -float(z.min()))
            mean = z.mean(axis=0)
            z -= mean
            sd = np.sqrt(np.einsum("ij,ij->j", z, z) / z.shape[0])
        self.scaler_mean_ = mean
        self.scaler_scale_ = np.where(sd > 1e-12 * max(1.0, magnitude), sd, 1.0)

    def _rows(self, xs: list[np.ndarray], idx: np.ndarray | None = None) -> np.ndarray:
        """Standardised n(t) rows of ``xs``: all of them, or the (sorted, stacked-numbered)
        rows ``idx`` only. Standardised in place: the fit's largest arrays."""
        if idx is None:
            z = stacked_window_vectors(xs, self.window)
        else:
            z = gather_window_rows(xs, idx, self.window)
        z -= self.scaler_mean_
        z /= self.scaler_scale_
        return z

    def _model_space(self, z: np.ndarray) -> np.ndarray:
        return z if self.pca_ is None else self.pca_.transform(z)

    def _fit_regime_model(self, xs: list[np.ndarray], seed_regime: int, seed_pca: int) -> None:
        """PCA (if asked) and the regime DP-GMM, on rows gathered from the demos: n(t) as a
        whole is never built (at 10,000 procedures it would be twice the input)."""
        n_rows = sum(x.shape[0] - self.window for x in xs)
        self.pca_ = None
        if self.regime_pca_dims is not None and int(self.regime_pca_dims) < len(
                self.scaler_mean_):
            # Up to _PCA_MAX_ROWS rows the PCA sees all of them; beyond, a seeded subsample
            # (the leading directions of millions of correlated rows are those of 200,000).
            idx = None
            if n_rows > _PCA_MAX_ROWS:
                rng = np.random.RandomState(seed_pca)
                idx = np.sort(rng.choice(n_rows, size=_PCA_MAX_ROWS, replace=False))
            pca = PCA(n_components=int(self.regime_pca_dims), random_state=seed_pca)
            self.pca_ = pca.fit(self._rows(xs, idx))
        self.regime_components_ = None  # all compete, until regimes are pruned ("relabel")
        self.regime_model_ = DPGMM(
            n_components=int(self.n_regimes_max),
            weight_concentration_prior=self.weight_concentration_prior,
            max_iter=int(self.dpgmm_max_iter),
            tol=float(self.dpgmm_tol),
            max_fit_samples=self.max_fit_samples,
            random_state=seed_regime,
        ).fit_sampled(n_rows, lambda idx: self._model_space(self._rows(xs, idx)))

    def _regime_gaussians_in_n_space(self) -> tuple[np.ndarray, np.ndarray]:
        """The regime components as Gaussians over the standardised n(t) (through the PCA
        back-projection, plus its residual variance, when ``regime_pca_dims`` is set)."""
        means, covs = self.regime_model_.means_, self.regime_model_.covariances_
        if self.pca_ is None:
            return means, covs
        comp = self.pca_.components_
        extra = max(float(self.pca_.noise_variance_), 1e-6) * np.eye(comp.shape[1])
        return means @ comp + self.pca_.mean_, comp.T @ covs @ comp + extra

    def _breaks(self, z: np.ndarray) -> np.ndarray:
        """The change points of one demo's rows ``z`` (``regime_changepoint_penalty``)."""
        weights = None
        if self.regime_changepoint_weights is not None:  # checked once, in fit
            per_feature = np.asarray(self.regime_changepoint_weights, dtype=np.float64)
            weights = np.tile(per_feature, int(self.window) + 1)  # n(t) = x(t+w) .. x(t)
        return regime_breaks(z, int(self.min_segment_frames),
                             float(self.regime_changepoint_penalty), weights)

    def _smoothed(self, comp: list[np.ndarray],
                  breaks: list[np.ndarray] | None) -> list[np.ndarray]:
        """Per demo: constant between its change points ``breaks`` (with
        ``regime_changepoint_penalty``), else run-length smoothed."""
        if breaks is None:
            return [smooth_labels(c, int(self.min_segment_frames)) for c in comp]
        return [segment_majority(c, e) for c, e in zip(comp, breaks, strict=True)]

    def _raw_regimes(self, xs: list[np.ndarray], merge: DynamicsMerge | None = None,
                     breaks: list[np.ndarray] | None = None) -> list[np.ndarray]:
        """Regime-model component of every n(t) row, smoothed, per demo (length T_i - w),
        labelled a chunk of demos at a time (the fit's memory then does not grow with the
        number of procedures beyond the per-frame labels, in the smallest integer type);
        ``merge`` is fed each chunk's boundaries. ``breaks``: per demo change points, reused
        when it holds them all (labelling the same rows again), else filled."""
        dtype = label_dtype(self.regime_model_.means_.shape[0])
        lengths = [x.shape[0] - self.window for x in xs]
        reuse = breaks is not None and len(breaks) == len(xs)
        out: list[np.ndarray] = []

        def chunk(ab: tuple[int, int]) -> tuple[list[np.ndarray], tuple | None, list | None]:
            a, b = ab
            zn = self._rows(xs[a:b])
            z = self._model_space(zn)
            cut = np.cumsum(lengths[a:b])[:-1]
            # (a model file written before regime_pruning existed has no regime_components_)
            allowed = getattr(self, "regime_components_", None)
            comp = np.split(self.regime_model_.predict(z, allowed).astype(dtype), cut)
            known = None
            if self.regime_changepoint_penalty is not None:
                known = breaks[a:b] if reuse else [self._breaks(zd) for zd in np.split(z, cut)]
            comps = self._smoothed(comp, known)
            scored = None if merge is None else merge.score(np.split(zn, cut), comps)
            return comps, scored, known

        # The chunks on every core, in order (tsc.parallel: the same labels as a plain loop).
        for comps, scored, known in ordered_map(chunk, demo_chunks(lengths, _CHUNK_ROWS)):
            if breaks is not None and not reuse and known is not None:
                breaks.extend(known)
            if merge is not None:
                merge.record(scored)
            out.extend(comps)
        return out

    def _to_regime_ids(self, comps: list[np.ndarray]) -> list[np.ndarray]:
        regime_map = self.regime_map_.astype(label_dtype(self.regime_map_.size))
        return [regime_map[c] for c in comps]

    def _number_regimes(self, comps: list[np.ndarray], merged: np.ndarray) -> None:
        """``regime_map_`` (component -> regime id) and ``n_regimes_``: the components present
        after smoothing and merging, numbered by first appearance; the others after them."""
        k = merged.size
        order = list(dict.fromkeys(v for lab in comps for v in runs(lab)[0].tolist()))
        regime_of = np.full(k, -1, dtype=np.int64)
        regime_of[order] = np.arange(len(order))
        unused = np.flatnonzero((regime_of < 0) & (merged == np.arange(k)))
        regime_of[unused] = len(order) + np.arange(unused.size)  # never seen: pruned
        self.regime_map_ = regime_of[merged]
        self.n_regimes_ = len(order)

    # ----------------------------------------------------------- transitions
    def _demo_transitions(
        self, demo: int, x: np.ndarray, tau: np.ndarray, labels: np.ndarray
    ) -> tuple[list[TransitionState], list[int]]:
        """Steps 3-5 on one demo (``fit`` and ``segment`` alike): every candidate transition,
        with its status (pruned with its regimes, compacted, or provisionally kept), and the
        indices of the kept ones."""
        frames = label_changes(labels)  # step 3: the first row of every new regime
        effective = absorb_pruned(labels, self._pruned_array)  # step 4 (regimes of fit)
        alive = [int(f) for f in frames if effective[f - 1] != effective[f]]
        compacted, shift = self._compact(x, tau, labels, effective, alive)  # step 5
        states: list[TransitionState] = []
        kept: list[int] = []
        for f in frames.tolist():
            if f in compacted:  # survived regime pruning
                status = COMPACTED if compacted[f] else KEPT
                r_from, r_to = int(effective[f - 1]), int(effective[f])
            else:
                status = PRUNED
                r_from, r_to = int(labels[f - 1]), int(labels[f])
            if status == KEPT:
                kept.append(len(states))
            states.append(
                TransitionState(
                    demo=demo,
                    frame=int(f),
                    time=float(tau[f]),
                    regime_from=r_from,
                    regime_to=r_to,
                    status=status,
                    cluster=None,
                    state=x[f].copy(),
                    shifted_time=float(tau[f] - shift[f]),
                )
            )
        return states, kept

    def _compact(self, x: np.ndarray, tau: np.ndarray, labels: np.ndarray,
                 effective: np.ndarray, alive: list[int]) -> tuple[dict[int, bool], np.ndarray]:
        """Step 5 (section 4.4) on one demo: whether each transition ``alive`` after regime
        pruning is a compacted loop, and per frame the time the loops before it removed."""
        if not (self.compact and len(alive) > 1):
            return dict.fromkeys(alive, False), np.zeros(tau.shape[0])
        pairs = [(int(effective[f - 1]), int(effective[f])) for f in alive]
        ok = ~np.isin(labels, self._pruned_array)
        valid = np.r_[ok, np.repeat(ok[-1:], x.shape[0] - labels.size)]
        res = compact_loops(x, np.asarray(alive), pairs, tau, float(self.delta), valid=valid)
        return dict(zip(alive, res.compacted.tolist(), strict=True)), res.shift

    # ------------------------------------------------------------------- fit
    def fit(
        self, demos: Sequence[np.ndarray], times: Sequence[np.ndarray] | None = None
    ) -> TransitionStateClustering:
        """Fit TSC on a list of (T_i, d) demonstrations (optional per-demo times in seconds).

        Algorithm 1, one method a step (the module docstring says what each step does)."""
        xs, taus, seeds = self._start_fit(demos, times)
        labels, labelling = self._fit_regimes(xs, seeds)  # steps 1-2
        # Which regimes step 4 prunes follows from the labels alone; steps 3-5 then run per
        # demo, as segment() runs them on a new one.
        self._prune_regimes(labels)
        labels = self._relabel_pruned(xs, labels, labelling)
        states, survivors, first = self._fit_transitions(xs, taus, labels)  # steps 3-5
        self.clock_reference_, self.clock_reference_demo_ = None, None
        warps: list[np.ndarray | None] = [None] * len(xs)
        if self.repeat_clock == "aligned":
            self.clock_reference_demo_ = reference_demo(xs)
            self.clock_reference_ = profile(xs[self.clock_reference_demo_])
            warps = list(ordered_map(self._warp, xs))
        clocks = demo_clocks(states, taus, warps)
        self.clusters_ = self._cluster_transitions(  # steps 6-8
            states, survivors, taus, clocks, seeds.state, seeds.time
        )
        self.transition_states_ = states
        self.transitions_, self.segments_ = [], []
        for i, x in enumerate(xs):
            self._merge_transients(states[first[i] : first[i + 1]], x, taus[i])
        self._prune_thinned(states, xs, taus, first, clocks)
        for i, x in enumerate(xs):
            tr, seg = self._segments(states[first[i] : first[i + 1]], x.shape[0])
            self.transitions_.append(tr)
            self.segments_.append(seg)
        self.regime_labels_ = [np.r_[lab, np.repeat(lab[-1:], self.window)] for lab in labels]
        self.empty_reason_ = self._empty_reason(len(xs))
        return self

    def _start_fit(
        self, demos: Sequence[np.ndarray], times: Sequence[np.ndarray] | None
    ) -> tuple[list[np.ndarray], list[np.ndarray], _Seeds]:
        """The checked parameters and demos, and the seed of every random step."""
        self._check_params()
        xs, taus = check_demos(demos, times, min_frames=self.window + 1,
                               min_frames_rule="window + 1")
        if self.regime_changepoint_weights is not None:
            check_weights(self.regime_changepoint_weights, xs[0].shape[1])
        rs = check_random_state(self.random_state)
        seeds = _Seeds(*(int(s) for s in rs.randint(SEED_MAX, size=4)))
        self.n_features_in_ = xs[0].shape[1]
        self.n_demos_ = len(xs)
        return xs, taus, seeds

    def _fit_regimes(self, xs: list[np.ndarray],
                     seeds: _Seeds) -> tuple[list[np.ndarray], _RegimeLabelling]:
        """Steps 1-2: n(t) standardised, the regime DP-GMM, its labels smoothed and its
        components with one linear dynamics merged (``regime_merge_tol``), numbered; per demo
        the regime of every n(t) row (n(t) built a chunk at a time), and what a relabelling
        reuses."""
        self._fit_scaler(xs)
        self._fit_regime_model(xs, seeds.regime, seeds.pca)
        k = self.regime_model_.means_.shape[0]
        merge = None
        if self.regime_merge_tol is not None:
            means, covs = self._regime_gaussians_in_n_space()
            merge = DynamicsMerge(means, covs, self.n_features_in_, int(self.min_segment_frames))
        breaks: list[np.ndarray] = []
        components = self._raw_regimes(xs, merge, breaks)
        merged = np.arange(k)
        if merge is not None:
            representative = merge.result(float(self.regime_merge_tol))
            merged[list(representative)] = list(representative.values())
        return self._regime_labels(components, merged), _RegimeLabelling(merged, breaks)

    def _regime_labels(self, components: list[np.ndarray],
                       merged: np.ndarray) -> list[np.ndarray]:
        """Per demo regime ids of the smoothed ``components``, the components with one
        dynamics one regime (``merged``: component -> its representative); numbers them."""
        if np.any(merged != np.arange(merged.size)):
            as_merged = merged.astype(label_dtype(merged.size))
            components = [as_merged[c] for c in components]
        self._number_regimes(components, merged)
        return self._to_regime_ids(components)

    def _relabel_pruned(self, xs: list[np.ndarray], labels: list[np.ndarray],
                        labelling: _RegimeLabelling) -> list[np.ndarray]:
        """``regime_pruning="relabel"``: the pruned regimes leave the regime model, every row
        takes its most likely kept component (between the same change points), and step 4
        runs again on those labels. Returns the labels (unchanged when nothing was pruned)."""
        pruned = self.pruned_regimes_
        if not (self.regime_pruning == "relabel" and self.prune_regimes
                and np.any(pruned < self.n_regimes_)):
            return labels
        active = ~np.isin(self.regime_map_, pruned)
        if not active.any():  # every regime pruned: nothing to describe the frames with
            return labels
        self.regime_components_ = active
        components = self._raw_regimes(xs, None, labelling.breaks)
        labels = self._regime_labels(components, labelling.merged)
        self._prune_regimes(labels)
        return labels

    def _prune_regimes(self, labels: list[np.ndarray]) -> None:
        """Step 4 (section 4.3): the regimes whose frames come from fewer than a fraction
        ``rho`` of the demos (``pruned_regimes_``); their transitions are pruned per demo."""
        n_demos = len(labels)
        frac = np.zeros(self.regime_model_.means_.shape[0], dtype=np.float64)
        for lab in labels:
            frac[np.unique(runs(lab)[0])] += 1.0 / n_demos
        self.regime_demo_fraction_ = frac[: self.n_regimes_]
        if self.prune_regimes:
            pruned = np.flatnonzero(below_rho(frac, self.rho))
        else:  # only components no demo uses (they can appear in segment())
            pruned = np.arange(self.n_regimes_, frac.size)
        self.pruned_regimes_ = pruned
        self._pruned_array = pruned

    def _fit_transitions(
        self, xs: list[np.ndarray], taus: list[np.ndarray], labels: list[np.ndarray]
    ) -> tuple[list[TransitionState], list[int], list[int]]:
        """Steps 3-5 on every demo: all candidate transitions, the indices of the kept ones,
        and where each demo's begin (demo i's are ``states[first[i] : first[i + 1]]``)."""
        states: list[TransitionState] = []
        survivors: list[int] = []
        first = [0]
        for i, (x, tau, lab) in enumerate(zip(xs, taus, labels, strict=True)):
            demo_states, kept = self._demo_transitions(i, x, tau, lab)
            survivors.extend(len(states) + j for j in kept)
            states.extend(demo_states)
            first.append(len(states))
        return states, survivors, first

    def _empty_reason(self, n_demos: int) -> str | None:
        """Why no cluster was kept (None when one was): the largest supports found at each
        pruning step and the rho that would have kept something, so an empty model is never
        silent."""
        if any(not c.pruned for c in self.clusters_):
            return None
        rho = float(self.rho)
        if not self.clusters_:
            if not self.transition_states_:
                return ("no kept cluster: one regime covers every frame of every procedure, "
                        "so there is no transition to cluster")
            frac = self.regime_demo_fraction_
            # A transition survives regime pruning when both of its regimes do.
            best = max(min(frac[s.regime_from], frac[s.regime_to])
                       for s in self.transition_states_)
            return (f"no kept cluster: every transition was pruned with its regimes (the "
                    f"best-supported transition's regimes are both in {best:.0%} of the "
                    f"{n_demos} procedures, under rho = {rho:.2f}); rho <= {best:.2f} keeps "
                    f"it")
        if self.thinned_clusters_:  # set by _prune_thinned, before this in fit
            return (f"no kept cluster: after one boundary per transient (transient_frames = "
                    f"{self.transient_frames}) the kept transitions of every cluster came from "
                    f"fewer than rho = {rho:.2f} of the {n_demos} procedures; a smaller rho "
                    f"or transient_frames=None keeps some")
        best = max(c.n_demos for c in self.clusters_) / n_demos
        return (f"no kept cluster: the largest of {len(self.clusters_)} clusters holds "
                f"transitions of {best:.0%} of the {n_demos} procedures, under rho = "
                f"{rho:.2f}; rho <= {best:.2f} keeps at least that cluster")

    @staticmethod
    def _frame_period(taus: list[np.ndarray]) -> float:
        d = np.concatenate([np.diff(t) for t in taus if t.size > 1] or [np.ones(1)])
        d = d[d > 0]
        return float(np.median(d)) if d.size else 1.0

    # -------------------------------------------------------------- clusters
    def _warp(self, x: np.ndarray) -> np.ndarray | None:
        """``x``'s warp onto ``clock_reference_`` (``tsc.clock.warp_onto``), or None without
        one (``repeat_clock="duration"``, or a model file written before it existed)."""
        reference = getattr(self, "clock_reference_", None)
        return None if reference is None else warp_onto(x, reference)

    def _cluster_transitions(
        self, states: list[TransitionState], survivors: list[int], taus: list[np.ndarray],
        clocks: list[DemoClock], seed_state: int, seed_time: int,
    ) -> list[TransitionCluster]:
        """Steps 6-8 (``tsc.clustering``) with this estimator's parameters."""
        return TransitionClusterer(
            rho=self.rho, prune_clusters=self.prune_clusters,
            n_clusters_max=self.n_clusters_max, n_time_clusters_max=self.n_time_clusters_max,
            cluster_covariance_prior=self.cluster_covariance_prior,
            time_covariance_prior=self.time_covariance_prior,
            time_jitter_fraction=self.time_jitter_fraction, time_sd_factor=self.time_sd_factor,
            weight_concentration_prior=self.weight_concentration_prior,
            repeat_split=self.repeat_split,
        ).cluster(states, survivors, taus, clocks, seed_state, seed_time)

    def _merge_transients(self, states: list[TransitionState], x: np.ndarray,
                          tau: np.ndarray) -> None:
        """``transient_frames`` (``tsc.transients``) on one demo's transitions."""
        # (a model file written before transient_frames existed has no such attribute)
        n = getattr(self, "transient_frames", None)
        if n is not None:
            merge_transients(states, x, tau, int(n))

    def _prune_thinned(self, states: list[TransitionState], xs: list[np.ndarray],
                       taus: list[np.ndarray], first: list[int],
                       clocks: list[DemoClock]) -> None:
        """Cluster pruning again after the transient merge (``tsc.transients``): a kept cluster
        whose kept transitions now come from fewer than ``rho`` of the demos is pruned
        (``thinned_clusters_``), and each of its kept transitions takes the most likely kept
        cluster that contains it, as a new demo's do in ``segment`` (else it is pruned)."""
        self.thinned_clusters_: list[int] = []
        if self.transient_frames is None or not self.prune_clusters:
            return  # without the merge, every kept cluster already holds rho of the demos
        thinned = thinned_clusters(states, self.clusters_, len(xs), float(self.rho))
        if not thinned:
            return
        for c in self.clusters_:
            c.pruned = c.pruned or c.cluster_id in thinned
        self.thinned_clusters_ = thinned
        for i, x in enumerate(xs):
            orphans = [s for s in states[first[i] : first[i + 1]]
                       if s.status == KEPT and s.cluster in thinned]
            if not orphans:
                continue
            for s in orphans:
                s.cluster = None
            self._join_clusters(orphans, x, self._frame_period([taus[i]]), clock=clocks[i])

    @staticmethod
    def _segments(states: list[TransitionState],
                  n_frames: int) -> tuple[np.ndarray, list[Segment]]:
        kept = sorted((s.frame, s.cluster) for s in states if s.status == KEPT)
        frames = np.array([f for f, _ in kept], dtype=np.int64)
        bounds = [0, *frames.tolist(), n_frames]
        cl: list[int | None] = [None, *(c for _, c in kept), None]
        segs = [
            Segment(start=bounds[k], end=bounds[k + 1], start_cluster=cl[k], end_cluster=cl[k + 1])
            for k in range(len(bounds) - 1)
        ]
        return frames, segs

    # --------------------------------------------------------------- segment
    def _check_fitted(self) -> None:
        # NotFittedError is a ValueError too (scikit-learn's convention)
        check_is_fitted(self, "clusters_",
                        msg="this TransitionStateClustering is not fitted yet: call fit first")

    def segment(self, demo: np.ndarray, times: np.ndarray | None = None) -> Segmentation:
        """Segment a new demonstration with the fitted model (no refit).

        Regimes come from the fitted regime DP-GMM, then the same smoothing, regime pruning (the
        fitted pruned regimes) and compaction as in ``fit``. Each surviving transition joins
        the most likely (:func:`tsc.membership.join_clusters`) of the kept clusters whose
        ellipsoid (d^2 below the ``segment_chi2_quantile`` of chi2 with d dof, for the state
        at the transition or at most ``min_segment_frames // 2`` frames from it, the
        precision of its location) and widened time interval contain it, the time taken on
        the fraction axis of ``repeat_clock`` (the new demo aligned onto
        ``clock_reference_`` when the model has one; ``fraction_lo``/``fraction_hi``; in
        seconds for a model fitted before clusters had them); a transition that fits no
        kept cluster is
        ``pruned``. With ``repeat_split="order"`` the transitions that joined the slots of one
        region then take them by their order (``tsc.slots.reassign_in_order``). Then
        ``transient_frames`` applies, as in ``fit``.
        """
        self._check_fitted()
        x = check_demo(demo, n_features=self.n_features_in_, reference="the fitted model",
                       min_frames=self.window + 1, min_frames_rule="window + 1")
        tau = (
            np.arange(x.shape[0], dtype=np.float64)
            if times is None
            else check_times(times, 0, x.shape[0])
        )
        labels = self._to_regime_ids(self._raw_regimes([x]))[0]
        states, kept = self._demo_transitions(0, x, tau, labels)
        clock = demo_clocks(states, [tau], [self._warp(x)])[0]
        self._join_clusters([states[j] for j in kept], x, self._frame_period([tau]), clock=clock)
        self._merge_transients(states, x, tau)
        transitions, segments = self._segments(states, x.shape[0])
        return Segmentation(transition_states=states, transitions=transitions, segments=segments)

    def _join_clusters(self, states: list[TransitionState], x: np.ndarray,
                       period: float, clock: DemoClock | None = None) -> None:
        """Each of ``states`` (transitions of the demo ``x``) takes the most likely of the kept
        clusters that contain it (:func:`tsc.membership.join_clusters`), else the pruned
        status. The slots of one region (``repeat_split="order"``) are tested as the region
        they were cut from (``tsc.slots.regions_as_one``), then given by the demo's order
        (``tsc.slots.reassign_in_order``), as ``fit`` gave them."""
        kept = [c for c in self.clusters_ if not c.pruned]
        join_clusters(
            states, x, regions_as_one(kept),
            chi2_quantile=float(self.segment_chi2_quantile),
            time_margin=float(self.segment_time_margin),
            time_sd_factor=float(self.time_sd_factor),
            # A transition is located only to within the blip guard.
            jitter=max(1, int(self.min_segment_frames) // 2),
            period=period,
            clock=clock,
        )
        reassign_in_order(states, kept, clock)
