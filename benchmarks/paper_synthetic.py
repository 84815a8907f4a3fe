"""Reproduce the paper's section 5.1 (Fig. 3): segment F1 of TSC against K-Means, GMM+T and
GMM+HMM on the 2-regime switched linear system, in four studies (noise, number of demos,
spurious-regime rate, loop rate). All methods run in this process on the same data.

    .venv/bin/python benchmarks/paper_synthetic.py            # full run, ~10 min on 2 cores
    .venv/bin/python benchmarks/paper_synthetic.py --quick    # 1 seed, fewer points (smoke)

Writes ``benchmarks/results/paper_synthetic.md`` (tables, the paper's claims checked against
the numbers) and ``benchmarks/results/paper_synthetic.png`` (4 panels like Fig. 3).

TSC runs with the paper's settings: ``rho = 0.8`` and "delta = 0, merge all repeated
transitions". Our estimator compacts a repetition when its DTW distance ``d <= delta``
(the paper's rule in section 4.4), so "merge all" is ``delta = inf`` here. "TSC (no pruning)"
is ``rho = 1e-6``; "TSC (no regime merge)" is the paper's algorithm without our merging of
regime components that share one linear dynamics (``regime_merge_tol = None``). ``k = 1``
is one segment for every method (the same F1 for all), so it is run once. Frame labels for
TSC: each segment is labelled by the transition cluster that starts it (the first segment by
-1), so segments are comparable across demos.
"""

from __future__ import annotations

import os

# One BLAS thread per process: the machine has 2 cores and the fits are small.
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import logging  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from tsc import TransitionStateClustering  # noqa: E402
from tsc.baselines import GMMHMMSegmenter, GMMTimeSegmenter, KMeansSegmenter  # noqa: E402
from tsc.metrics import segment_scores  # noqa: E402
from tsc.synthetic import switched_linear_system  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results"
# hmmlearn logs every EM run that stops improving; the F1 tables say what matters.
logging.getLogger("hmmlearn").setLevel(logging.ERROR)

BASE = {"n_demos": 10, "noise": 0.1, "spurious_rate": 0.0, "loop_rate": 0.0}
STUDIES: dict[str, tuple[str, list[float], dict]] = {
    # name: (varied parameter, values, fixed parameters)
    "noise": ("noise", [0.02, 0.05, 0.1, 0.2, 0.3, 0.5], {}),
    "demos": ("n_demos", [2, 4, 6, 10, 15, 20], {}),
    "spurious": ("spurious_rate", [0.0, 0.2, 0.4, 0.6, 0.8], {"noise": 0.05}),
    "loops": ("loop_rate", [0.0, 0.2, 0.4, 0.6, 0.8], {"noise": 0.05}),
}
QUICK = {"noise": [0.05, 0.3], "demos": [4, 10], "spurious": [0.0, 0.6], "loops": [0.0, 0.6]}


def tsc_labels(model: TransitionStateClustering, demos: list[np.ndarray]) -> list[np.ndarray]:
    """Per-frame labels from TSC segments: the id of the cluster that starts the segment."""
    out = []
    for segs, x in zip(model.segments_, demos, strict=True):
        lab = np.empty(len(x), dtype=np.int64)
        for s in segs:
            lab[s.start:s.end] = -1 if s.start_cluster is None else s.start_cluster
        out.append(lab)
    return out


def _tsc(rho: float, merge: bool = True) -> Callable[[list[np.ndarray], int], list[np.ndarray]]:
    extra = {} if merge else {"regime_merge_tol": None}
    def run(demos: list[np.ndarray], seed: int) -> list[np.ndarray]:
        m = TransitionStateClustering(rho=rho, delta=np.inf, random_state=seed,
                                      **extra).fit(demos)
        return tsc_labels(m, demos)
    return run


def _baseline(cls: type, k: int) -> Callable[[list[np.ndarray], int], list[np.ndarray]]:
    def run(demos: list[np.ndarray], seed: int) -> list[np.ndarray]:
        return cls(n_segments=k, random_state=seed).fit(demos).labels_
    return run


def _one_segment(demos: list[np.ndarray], seed: int) -> list[np.ndarray]:
    return [np.zeros(len(x), dtype=np.int64) for x in demos]


METHODS: dict[str, Callable[[list[np.ndarray], int], list[np.ndarray]]] = {
    "TSC": _tsc(0.8),
    "TSC (no pruning)": _tsc(1e-6),
    "TSC (no regime merge)": _tsc(0.8, merge=False),
    "K-Means k=2": _baseline(KMeansSegmenter, 2),
    "K-Means k=3": _baseline(KMeansSegmenter, 3),
    "GMM+T k=2": _baseline(GMMTimeSegmenter, 2),
    "GMM+T k=3": _baseline(GMMTimeSegmenter, 3),
    "GMM+HMM k=2": _baseline(GMMHMMSegmenter, 2),
    "GMM+HMM k=3": _baseline(GMMHMMSegmenter, 3),
    "k=1 (one segment)": _one_segment,
}
STYLE = {  # colour, line style for the plot
    "TSC": ("black", "-"), "TSC (no pruning)": ("black", ":"),
    "TSC (no regime merge)": ("gray", ":"),
    "K-Means k=2": ("tab:green", "-"), "K-Means k=3": ("tab:green", "--"),
    "GMM+T k=2": ("tab:blue", "-"), "GMM+T k=3": ("tab:blue", "--"),
    "GMM+HMM k=2": ("tab:red", "-"), "GMM+HMM k=3": ("tab:red", "--"),
    "k=1 (one segment)": ("gray", "-."),
}


def run_study(name: str, values: list[float], seeds: list[int],
              times: dict[str, float]) -> dict[str, np.ndarray]:
    """F1 per method, value and seed: ``{method: (len(values), len(seeds))}``."""
    param, _, fixed = STUDIES[name]
    f1 = {m: np.zeros((len(values), len(seeds))) for m in METHODS}
    for i, v in enumerate(values):
        for j, seed in enumerate(seeds):
            kw = {**BASE, **fixed, param: v}
            kw["n_demos"] = int(kw["n_demos"])
            # Distinct data per study, value and seed; every method sees the same data.
            data = switched_linear_system(
                seed=1000 * seed + 17 * i + list(STUDIES).index(name), **kw)
            for m, fn in METHODS.items():
                t0 = time.perf_counter()
                labels = fn(data.demos, seed)
                times[m] = times.get(m, 0.0) + time.perf_counter() - t0
                f1[m][i, j] = segment_scores(data.labels, labels).f1
        line = "  ".join(f"{m.split(' ')[0]}{m[-1] if 'k=' in m else ''}="
                         f"{f1[m][i].mean():.3f}" for m in METHODS if "one" not in m)
        print(f"[{name}] {param}={v}: {line}", flush=True)
    return f1


def _fmt(a: np.ndarray) -> str:
    return f"{a.mean():.3f} ± {a.std():.3f}" if a.size > 1 else f"{a.mean():.3f}"


Results = dict[str, tuple[list[float], dict[str, np.ndarray]]]  # study: (values, F1 per method)


def _mean(res: Results, study: str, method: str,
          sel: Callable[[float], bool] = lambda v: True) -> float:
    """Mean F1 of ``method`` in ``study`` over the values ``sel`` selects (nan if none)."""
    values, f1 = res[study]
    rows = [i for i, v in enumerate(values) if sel(v)]
    return float(f1[method][rows].mean()) if rows else float("nan")


def _k3_methods() -> list[str]:
    return [m for m in METHODS if m.endswith("k=3")]


def _other_methods() -> list[str]:
    """The methods that are not TSC (the baselines and k=1)."""
    return [m for m in METHODS if not m.startswith("TSC")]


def _noise_claims(res: Results) -> list[str]:
    """Low noise: TSC ~ GMM with the right k; high noise: pruning helps."""
    out = []
    low = lambda v: v <= 0.1  # noqa: E731
    t, g = _mean(res, "noise", "TSC", low), _mean(res, "noise", "GMM+T k=2", low)
    best3 = max(_mean(res, "noise", m, low) for m in _k3_methods())
    ok = t >= g - 0.05 and t > best3
    out.append(f"- **Low noise (<= 0.1): TSC ~ GMM with the right k (not worse by more "
               f"than 0.05), better than k = 3.** "
               f"TSC {t:.3f}, GMM+T k=2 {g:.3f}, GMM+HMM k=2 "
               f"{_mean(res, 'noise', 'GMM+HMM k=2', low):.3f}, best k=3 {best3:.3f}: "
               f"{'holds' if ok else 'does NOT hold'}.")
    high = lambda v: v >= 0.3  # noqa: E731
    tp, tn = _mean(res, "noise", "TSC", high), _mean(res, "noise", "TSC (no pruning)", high)
    out.append(f"- **Pruning helps at high noise (>= 0.3).** TSC {tp:.3f} vs without "
               f"pruning {tn:.3f}: {'holds' if tp > tn + 0.005 else 'does NOT hold'}"
               f"{' (no difference)' if abs(tp - tn) <= 0.005 else ''}.")
    return out


def _demos_claim(res: Results) -> str:
    few = lambda v: v <= 4  # noqa: E731
    vals = {m: _mean(res, "demos", m, few) for m in ("TSC", "GMM+T k=2", "GMM+HMM k=2")}
    order = sorted(vals, key=vals.get, reverse=True)
    ok = order == ["GMM+T k=2", "TSC", "GMM+HMM k=2"]
    return ("- **With few demos (<= 4) GMM+T converges fastest, TSC next, GMM+HMM "
            "needs the most data.** " + ", ".join(f"{m} {vals[m]:.3f}" for m in vals)
            + f": {'holds' if ok else 'does NOT hold'} (order: {' > '.join(order)}).")


def _spurious_claim(res: Results) -> str:
    sp = lambda v: v > 0  # noqa: E731
    t = _mean(res, "spurious", "TSC", sp)
    best = max(_other_methods(), key=lambda m: _mean(res, "spurious", m, sp))
    b = _mean(res, "spurious", best, sp)
    return (f"- **Under spurious regimes TSC is the most accurate.** TSC {t:.3f}, best "
            f"other {best} {b:.3f}: {'holds' if t > b else 'does NOT hold'}.")


def _loops_claim(res: Results) -> str:
    values, _ = res["loops"]
    lo, hi = min(values), max(values)
    drop = {m: _mean(res, "loops", m, lambda v: v == lo) - _mean(res, "loops", m, lambda v: v == hi)
            for m in ("TSC", "GMM+T k=2", "GMM+HMM k=2")}
    # "Robust where GMM+T is not": GMM+T must actually be hurt (>= 0.03) and lose
    # clearly more (0.02) than TSC.
    ok = drop["GMM+T k=2"] >= 0.03 and drop["TSC"] + 0.02 < drop["GMM+T k=2"]
    return (f"- **TSC is robust to loops where GMM+T is not.** F1 drop from loop rate "
            f"{lo} to {hi}: " + ", ".join(f"{m} {d:+.3f}" for m, d in drop.items())
            + f": {'holds' if ok else 'does NOT hold'}"
            + (" (GMM+T is not hurt by these loops either)"
               if not ok and drop["GMM+T k=2"] < 0.03 else "") + ".")


def _acceptance_claim(res: Results) -> str:
    """The issue's acceptance test: noise at 0.1 (or the middle value) and spurious regimes."""
    values, f1 = res["noise"]
    i = values.index(0.1) if 0.1 in values else len(values) // 2
    t, g = f1["TSC"][i].mean(), f1["GMM+T k=2"][i].mean()
    best3 = max(f1[m][i].mean() for m in _k3_methods())
    sv, sf = res["spurious"]
    sp_rows = [r for r, v in enumerate(sv) if v > 0]
    ts = sf["TSC"][sp_rows].mean()
    bs = max(sf[m][sp_rows].mean() for m in _other_methods())
    # "Within 0.05" read as "not worse by more than 0.05": TSC may also be better.
    ok1 = t >= g - 0.05 and t > best3
    return (f"- **Issue acceptance** (10 demos, noise {values[i]}): TSC {t:.3f} not "
            f"below GMM+T k=2 {g:.3f} by more than 0.05 (difference {t - g:+.3f}) and "
            f"above every k=3 (best {best3:.3f}): "
            f"{'yes' if ok1 else 'NO'}; under spurious regimes TSC best "
            f"({ts:.3f} vs {bs:.3f}): {'yes' if ts > bs else 'NO'}.")


def check_claims(res: Results) -> list[str]:
    """The paper's claims, each with the numbers that decide it and a verdict."""
    out = []
    if "noise" in res:
        out += _noise_claims(res)
    if "demos" in res:
        out.append(_demos_claim(res))
    if "spurious" in res:
        out.append(_spurious_claim(res))
    if "loops" in res:
        out.append(_loops_claim(res))
    if "noise" in res and "spurious" in res:
        out.append(_acceptance_claim(res))
    return out


NOTES = [
    "## Notes",
    "",
    "- \"Drop\" is F1 at the lowest rate minus F1 at the highest: negative means F1 rose.",
    "- `k = 1` scores F1 ~0.67 here, not the paper's 0.4: with our definition one segment "
    "has precision ~0.5 (the majority regime's share) and recall 1. The paper does not give "
    "its exact formula.",
    "- The paper's \"delta = 0, merge all repeated transitions\" is `delta = inf` in our "
    "estimator (it compacts when the DTW distance is `<= delta`, the rule of section 4.4).",
    "- The system is a stable spiral into one fixed point, then a stable node to another "
    "(`tsc.synthetic.switched_linear_system`). A first design (a constant-speed arc then a "
    "constant-velocity line, points spread uniformly along each) made the DP-GMM split one "
    "regime in every demo, and TSC trailed GMM+T k=2 by about 0.1 at low noise; the states "
    "of a stable linear regime pile up near its fixed point, which the Gaussian regime model "
    "of section 4.2 fits better.",
    "- TSC merges consecutive regime components whose conditional models x(t+1) | x(t) "
    "predict each other's frames at their boundaries (`regime_merge_tol`, "
    "`tsc.regimes.merge_same_dynamics`; beyond the paper). Without it (the \"no regime "
    "merge\" row) the DP-GMM often covers the stable node of regime 1 with a \"moving\" and a "
    "\"settling\" component present in every demo; rho cannot prune that inner boundary, and "
    "TSC's F1 is bimodal over seeds (~0.98 when state clustering lumps it with the true "
    "switch, ~0.89 when it gets its own cluster). The split happens at low noise only; at "
    "noise >= 0.1 the DP-GMM keeps one component per regime and merging changes nothing.",
    "- Spurious stretches here are local excursions (10-25 % of a regime, a random "
    "rotation-scaling matrix from where the stretch starts) and loops jump back to the "
    "regime's start. Both stay near the regime in space, which is why the K-Means and GMM "
    "baselines lose little under them.",
    "",
]


def _tsc_version() -> str:
    """The commit the estimator was run at, and whether ``tsc/`` had local edits."""
    import subprocess

    root = Path(__file__).resolve().parent.parent
    try:
        head = subprocess.run(["git", "log", "-1", "--format=%h", "--", "tsc/estimator.py",
                               "tsc/dpgmm.py", "tsc/regimes.py", "tsc/compaction.py"],
                              cwd=root, capture_output=True, text=True, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--", "tsc/"], cwd=root,
                               capture_output=True, text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown (no git)"
    return f"last tsc commit {head}" + (" + uncommitted edits in tsc/" if dirty else "")


def write_markdown(path: Path, res: dict, claims: list[str], seeds: list[int],
                   times: dict[str, float], elapsed: float, argv: list[str]) -> None:
    lines = [
        "# Paper section 5.1 reproduced: segment F1 on the 2-regime switched system",
        "",
        f"Regenerate: `{' '.join(['.venv/bin/python benchmarks/paper_synthetic.py', *argv])}`",
        "",
        f"Seeds per point: {len(seeds)}; mean ± std over seeds of the segment F1 "
        "(`tsc.metrics.segment_scores`: pooled frames, unweighted means over predicted "
        "segments / true regimes). Defaults: 10 demos, noise 0.1 (0.05 in the spurious and "
        "loop studies), ~100 frames per demo. Data: `tsc.synthetic.switched_linear_system`.",
        f"Total wall time {elapsed:.0f} s on this machine. Estimator: {_tsc_version()}.",
        "",
        "## The paper's claims",
        "",
        *claims,
        "",
    ]
    lines += NOTES
    for name, (values, f1) in res.items():
        param = STUDIES[name][0]
        lines += [f"## Study: {name} (varying `{param}`)", "",
                  "| method | " + " | ".join(f"{param}={v}" for v in values) + " |",
                  "|---|" + "---|" * len(values)]
        for m in METHODS:
            lines.append(f"| {m} | " + " | ".join(_fmt(f1[m][i]) for i in range(len(values)))
                         + " |")
        lines.append("")
    lines += ["## Fit time per method (s, summed over all runs)", "",
              "| method | seconds |", "|---|---|"]
    lines += [f"| {m} | {t:.1f} |" for m, t in times.items()]
    lines.append("")
    path.write_text("\n".join(lines))


def plot(path: Path, res: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    titles = {"noise": "(a) F1 vs observation noise", "demos": "(b) F1 vs number of demos",
              "spurious": "(c) F1 vs spurious-regime rate", "loops": "(d) F1 vs loop rate"}
    fig, axes = plt.subplots(2, 2, figsize=(11, 8.5), sharey=True)
    for ax, (name, (values, f1)) in zip(axes.flat, res.items(), strict=False):
        for m in METHODS:
            c, ls = STYLE[m]
            mu, sd = f1[m].mean(axis=1), f1[m].std(axis=1)
            lw = 2.2 if m == "TSC" else 1.3
            ax.errorbar(values, mu, yerr=sd, color=c, ls=ls, lw=lw, marker="o", ms=3,
                        capsize=2, label=m)
        ax.set_title(titles[name])
        ax.set_xlabel(STUDIES[name][0])
        ax.set_ylim(0.3, 1.02)
        ax.grid(alpha=0.3)
    for ax in axes[:, 0]:
        ax.set_ylabel("segment F1")
    axes[0, 0].legend(fontsize=8, loc="lower left")
    fig.suptitle("TSC vs K-Means, GMM+T, GMM+HMM on the 2-regime switched system "
                 "(cf. paper Fig. 3)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seeds", type=int, default=5, help="seeds per point (default 5)")
    p.add_argument("--quick", action="store_true", help="1 seed, 2 points per study")
    p.add_argument("--studies", nargs="*", default=list(STUDIES), choices=list(STUDIES))
    p.add_argument("--out", type=Path, default=RESULTS, help="results folder")
    args = p.parse_args(argv)
    raw = sys.argv[1:] if argv is None else argv
    seeds = [0] if args.quick else list(range(args.seeds))
    args.out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    times: dict[str, float] = {}
    res = {}
    for name in args.studies:
        values = QUICK[name] if args.quick else STUDIES[name][1]
        res[name] = (values, run_study(name, values, seeds, times))
    elapsed = time.perf_counter() - t0
    claims = check_claims(res)
    print("\n".join(claims))
    # The in-process comparison as a ratio: TSC's mean F1 over the best baseline's, per study.
    for name, (_values, f1) in res.items():
        best = max((m for m in METHODS if not m.startswith("TSC")),
                   key=lambda m: f1[m].mean())
        print(f"[{name}] TSC / {best}: {f1['TSC'].mean() / f1[best].mean():.3f}")
    write_markdown(args.out / "paper_synthetic.md", res, claims, seeds, times, elapsed, raw)
    plot(args.out / "paper_synthetic.png", res)
    print(f"wrote {args.out / 'paper_synthetic.md'} and {args.out / 'paper_synthetic.png'} "
          f"in {elapsed:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
