"""Regime DP-GMM of TSC: tsc.dpgmm.DPGMM against scikit-learn's BayesianGaussianMixture.

Both fit the same standardised n(t) = [x(t+1); x(t)] vectors of simulated suturing
demonstrations (``tsc.synthetic.simulate_task``; 14 features per frame: per arm the tool-tip
position, the rotation angle from the first frame, the jaw angle, and the paper's two vision
features grasp and penetration depth; resampled to about 2,000 frames per demo), side by side
in one process. The competitor is scikit-learn's default configuration with a
Dirichlet-process prior and our truncation (``n_components=30``,
``weight_concentration_prior_type="dirichlet_process"``; k-means init, ``max_iter=100``,
``tol=1e-3``). Printed: wall time of each, the ratio, and each one's accuracy against the
simulator's true sub-task regimes (NMI, ARI of the per-frame labels, and boundary F1 within
+-1 s of the label sequences after TSC's blip smoothing). ``--quick`` uses 10 demos;
``--out`` writes the markdown results.

    .venv/bin/python benchmarks/dpgmm.py --out benchmarks/RESULTS-dpgmm.md   # minutes
    .venv/bin/python benchmarks/dpgmm.py --quick
"""

from __future__ import annotations

import argparse
import platform
import sys
import time
import warnings
from pathlib import Path
from typing import NamedTuple

import numpy as np
from scipy.spatial.transform import Rotation
from sklearn.exceptions import ConvergenceWarning
from sklearn.metrics import adjusted_rand_score, normalized_mutual_info_score
from sklearn.mixture import BayesianGaussianMixture

from tsc.dpgmm import DPGMM
from tsc.estimator import TransitionStateClustering
from tsc.metrics import boundaries_from_labels, boundary_scores
from tsc.regimes import smooth_labels, window_vectors
from tsc.synthetic import simulate_task

RESULTS = Path(__file__).with_name("RESULTS-dpgmm.md")


def demo_features(demo, frames: int) -> tuple[np.ndarray, np.ndarray, float]:  # noqa: ANN001
    """14 features per frame (7 per arm), about ``frames`` frames; returns x, regimes, Hz."""
    step = max(1, int(round(demo.n_frames / frames)))
    cols = []
    for arm in ("PSM1", "PSM2"):
        a = demo.arms[arm]
        q = a["orientation"]
        angle = np.linalg.norm(
            (Rotation.from_quat(q[0]).inv() * Rotation.from_quat(q)).as_rotvec(), axis=1
        )
        cols += [
            a["position"],
            angle[:, None],
            a["jaw"][:, None],
            a["grasp"].astype(np.float64)[:, None],
            a["penetration"][:, None],
        ]
    x = np.hstack(cols)[::step]
    return x, np.asarray(demo.regimes)[::step], demo.rate_hz / step


def build(n_demos: int, frames: int, seed: int) -> tuple[list[np.ndarray], list[np.ndarray], float]:
    demos = simulate_task("suturing", n_demos, seed=seed)
    xs, ys, hz = [], [], 0.0
    for d in demos:
        x, y, hz = demo_features(d, frames)
        xs.append(x)
        ys.append(y)
    allx = np.vstack(xs)
    mu, sd = allx.mean(axis=0), allx.std(axis=0)
    xs = [(x - mu) / np.where(sd > 0, sd, 1.0) for x in xs]
    return xs, ys, hz


def score(labels: np.ndarray, ys: list[np.ndarray], lengths: list[int], hz: float) -> dict:
    # n(t) row t belongs to frame t; the true label of frame t is ys[i][t].
    truth = np.concatenate([y[:n] for y, n in zip(ys, lengths, strict=True)])
    per_demo = np.split(labels, np.cumsum(lengths)[:-1])
    pred_b = [boundaries_from_labels(smooth_labels(p, 3)) / hz for p in per_demo]
    true_b = [boundaries_from_labels(y[:n]) / hz for y, n in zip(ys, lengths, strict=True)]
    return {
        "nmi": normalized_mutual_info_score(truth, labels, average_method="geometric"),
        "ari": adjusted_rand_score(truth, labels),
        "bf1": boundary_scores(true_b, pred_b, tolerance=1.0).f1,
        "k": int(np.unique(labels).size),
    }


class Row(NamedTuple):
    """One model's line of the results table."""

    name: str
    seconds: float
    scores: dict
    converged: bool
    n_iter: int


class Data(NamedTuple):
    """The standardised demos and the n(t) vectors both mixtures fit."""

    xs: list[np.ndarray]  # per demo, standardised features (what TSC fits)
    ys: list[np.ndarray]  # per demo, the true regime of each frame
    hz: float
    z: np.ndarray  # all demos' standardised n(t) vectors
    lengths: list[int]  # n(t) vectors per demo


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="10 demos instead of 40")
    ap.add_argument("--demos", type=int, default=None)
    ap.add_argument("--frames", type=int, default=2000)
    ap.add_argument("--components", type=int, default=30)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--our-seeds", type=int, default=3,
                    help="also fit ours with this many other seeds (accuracy spread)")
    ap.add_argument("--out", type=Path, default=None, help=f"write markdown (e.g. {RESULTS})")
    return ap.parse_args(argv)


def prepare(n_demos: int, frames: int, seed: int) -> Data:
    """Simulate and standardise the demos, then stack their standardised n(t) vectors."""
    xs, ys, hz = build(n_demos, frames, seed)
    ns = [window_vectors(x, 1) for x in xs]
    z = np.vstack(ns)
    z = (z - z.mean(axis=0)) / z.std(axis=0)
    lengths = [n.shape[0] for n in ns]
    return Data(xs, ys, hz, z, lengths)


def fit_ours(data: Data, components: int, seed: int) -> Row:
    """Time and score tsc.dpgmm.DPGMM with its defaults."""
    t0 = time.perf_counter()
    ours = DPGMM(n_components=components, random_state=seed).fit(data.z)
    lab = ours.predict(data.z)
    t_ours = time.perf_counter() - t0
    s = score(lab, data.ys, data.lengths, data.hz)
    print(f"ours:    {t_ours:7.2f} s  iters={ours.n_iter_} merges={ours.n_merges_} "
          f"k={s['k']} NMI={s['nmi']:.3f} ARI={s['ari']:.3f} boundaryF1={s['bf1']:.3f}")
    return Row("tsc.dpgmm.DPGMM (defaults)", t_ours, s, ours.converged_, ours.n_iter_)


def nmis_aris(spread: list[dict]) -> tuple[list[float], list[float]]:
    """The NMIs and ARIs of the seeds' scores."""
    return [sc["nmi"] for sc in spread], [sc["ari"] for sc in spread]


def seed_spread(data: Data, components: int, seed: int, our_seeds: int,
                first: dict) -> list[dict]:
    """Scores of ours with ``seed`` (``first``) and ``our_seeds`` other seeds."""
    spread = [first]
    for extra in range(1, our_seeds + 1):
        other = DPGMM(n_components=components, random_state=seed + extra).fit(data.z)
        spread.append(score(other.predict(data.z), data.ys, data.lengths, data.hz))
    nmis, aris = nmis_aris(spread)
    print(f"ours over {len(spread)} seeds: NMI {min(nmis):.3f}..{max(nmis):.3f}, "
          f"ARI {min(aris):.3f}..{max(aris):.3f}")
    return spread


def fit_sklearn(data: Data, components: int, seed: int) -> Row:
    """Time and score scikit-learn's BayesianGaussianMixture with a DP prior."""
    t0 = time.perf_counter()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", ConvergenceWarning)
        sk = BayesianGaussianMixture(
            n_components=components,
            weight_concentration_prior_type="dirichlet_process",
            random_state=seed,
        ).fit(data.z)
        lab_sk = sk.predict(data.z)
    t_sk = time.perf_counter() - t0
    s_sk = score(lab_sk, data.ys, data.lengths, data.hz)
    conv = not any(issubclass(w.category, ConvergenceWarning) for w in caught)
    print(f"sklearn: {t_sk:7.2f} s  iters={sk.n_iter_} converged={conv} k={s_sk['k']} "
          f"NMI={s_sk['nmi']:.3f} ARI={s_sk['ari']:.3f} boundaryF1={s_sk['bf1']:.3f}")
    return Row("sklearn BayesianGaussianMixture (DP, defaults)", t_sk, s_sk, conv, sk.n_iter_)


def fit_tsc(data: Data, seed: int) -> float:
    """Time and summarise TSC's fit; returns its wall time."""
    # The whole TSC fit (all of Algorithm 1) on the same demos, for the "well under a minute"
    # budget of the issue.
    t0 = time.perf_counter()
    tsc_model = TransitionStateClustering(random_state=seed).fit(data.xs)
    t_tsc = time.perf_counter() - t0
    n_kept = sum(len(t) for t in tsc_model.transitions_)
    print(f"TSC fit (all steps): {t_tsc:.2f} s, {tsc_model.n_regimes_} regimes, "
          f"{len(tsc_model.clusters_)} clusters, {n_kept} kept transitions")
    return t_tsc


def write_markdown(args: argparse.Namespace, n_demos: int, data: Data, rows: list[Row],
                   spread: list[dict], ratio: float, t_tsc: float) -> None:
    """Write the results table and the summary lines to ``args.out``."""
    nmis, aris = nmis_aris(spread)
    z = data.z
    cmd = "benchmarks/dpgmm.py" + (" --quick" if args.quick else "")
    lines = [
        "# Regime DP-GMM: tsc.dpgmm.DPGMM vs scikit-learn BayesianGaussianMixture",
        "",
        f"Command: `.venv/bin/python {cmd} --out benchmarks/RESULTS-dpgmm.md`",
        f"Machine: {platform.machine()}, {platform.python_version()}, "
        f"{len(__import__('os').sched_getaffinity(0))} cores",
        "",
        f"Data: {n_demos} simulated suturing demos (`tsc.synthetic.simulate_task`, seed "
        f"{args.seed}), {z.shape[0]} n(t) vectors x {z.shape[1]} dims, {data.hz:.1f} Hz; "
        f"{args.components} components; accuracy against the true sub-task regimes.",
        "",
        "| model | wall s | converged | EM iters | clusters used | NMI | ARI | "
        "boundary F1 (+-1 s) |",
        "| --- | ---: | --- | ---: | ---: | ---: | ---: | ---: |",
    ]
    for name, t, sc, c, it in rows:
        lines.append(f"| {name} | {t:.2f} | {c} | {it} | {sc['k']} | {sc['nmi']:.3f} | "
                     f"{sc['ari']:.3f} | {sc['bf1']:.3f} |")
    lines += [
        "",
        f"**Speed-up: {ratio:.1f}x** (same process, same data).",
        "",
        f"Ours with {len(spread)} seeds ({args.seed}..{args.seed + args.our_seeds}): NMI "
        f"{min(nmis):.3f}..{max(nmis):.3f}, ARI {min(aris):.3f}..{max(aris):.3f} (the "
        "scikit-learn run takes minutes, so it is run with one seed).",
        "",
        f"Whole `TransitionStateClustering().fit` (every step of Algorithm 1) on the same "
        f"{n_demos} demos x 14 dims: {t_tsc:.2f} s wall.",
        "",
        "Wall times depend on the machine's load (other jobs share its 2 cores); the ratio "
        "is measured in one process on the same data.",
        "",
    ]
    args.out.write_text("\n".join(lines))


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    n_demos = args.demos or (10 if args.quick else 40)

    data = prepare(n_demos, args.frames, args.seed)
    print(f"data: {n_demos} suturing demos, {data.z.shape[0]} n(t) vectors x "
          f"{data.z.shape[1]} dims, {data.hz:.1f} Hz, {args.components} components")

    # Keep this order: the fits run in one process and share its state.
    ours = fit_ours(data, args.components, args.seed)
    spread = seed_spread(data, args.components, args.seed, args.our_seeds, first=ours.scores)
    sk = fit_sklearn(data, args.components, args.seed)
    ratio = sk.seconds / ours.seconds
    print(f"speed-up: {ratio:.1f}x")
    t_tsc = fit_tsc(data, args.seed)

    if args.out:
        write_markdown(args, n_demos, data, [ours, sk], spread, ratio, t_tsc)
        print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
