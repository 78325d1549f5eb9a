"""What limits the step scan's detection: the information bound, the multiplicity threshold, theta.

The seeded weeks of :mod:`aqf.experiments.days` ("step": u* + 0.3 C from day 4 on;
"steady") answered by the statistics of :mod:`aqf.steps` for the six midnights, each at
its own theta and threshold (the 95 % point of max_d t_d^2 under the statistics' joint
null law at that theta, :func:`aqf.steps.step_threshold`):

* "oracle": t_d^2 at the true theta (0.01, 0.3) (the known-theta GLS);
* "score": t_d^2 at theta_0, the MLE without a step (the score test at the null fit: the
  Fisher information of a Gaussian model is block-diagonal between the mean's delta and
  the covariance's theta, so the efficient score statistic of delta_d is t_d^2);
* "refit all": LR_d with theta refitted per midnight (:func:`aqf.steps.scan_fits`);
* "refit best": the LR of the score's best midnight only (one refit);
* "refit two best": the larger LR of the two best scores' midnights (two refits);
* "wald best": at that midnight's refitted theta_k, t_k^2 = 2 (log L_k(theta_k, delta_hat)
  - log L_0(theta_k)) (the GLS statistic at theta_k: the LR with theta held at theta_k on
  both sides, so not above the LR, whose null side is the maximum over theta).

Per statistic: "pointwise": the true midnight's statistic exceeds 3.84 (its own 95 %
interval excludes 0, the midnight known); "max-scan": the largest statistic is at the
true midnight and exceeds the threshold (the scan's "step detected"); on steady weeks
"false step": the largest statistic exceeds the threshold. The analytic rows are the
same probabilities at the true theta from the statistics' normal law (mean
0.3 I_dk / sqrt(I_dd), the information of seed 0's week), by :data:`LAW_DRAWS` draws.

Usage::

    python -m aqf.experiments.step_power --seeds 0 400 --jobs 2 [--markdown]
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from .days import START, STEP, THETA_TRUE, simulate_week
from ._runs import rate, run_tasks

#: Index of the true midnight (days 3 -> 4) among a week's six candidates.
TRUE_MIDNIGHT = 2
#: Draws of the statistics' normal law for the analytic rows.
LAW_DRAWS = 200_000
#: The chi-square(1) 95 % point: a pointwise 95 % interval excludes 0.
POINTWISE = 3.841458820694124
STATISTICS = ("oracle", "score", "refit all", "refit best", "refit two best", "wald best")


def _threshold(at) -> float:
    import aqf.steps as st

    info = (at.r_X / at.B) @ at.r_X.T
    scale = 1.0 / np.sqrt(np.diag(info))
    return st.step_threshold(info * np.outer(scale, scale))


def run_one(seed: int, scenario: str) -> dict:
    """Each statistic's pointwise and max-scan outcome on one week."""
    import aqf
    import aqf.steps as st

    z, _ = simulate_week(seed, scenario)
    fits = st.scan_fits(aqf.Drcm4(), z, start=START, refit="all")
    at_true = st.design(aqf.Drcm4(), z, start=START).filter_pass(THETA_TRUE)
    score = fits.scores
    best = int(np.argmax(score))
    refit_best = np.full_like(score, -np.inf)
    refit_best[best] = fits.statistics[best]
    two_best = np.full_like(score, -np.inf)
    kept = np.argsort(-score)[:2]
    two_best[kept] = fits.statistics[kept]
    wald_best = np.full_like(score, -np.inf)
    wald_best[best] = fits.refits[best][1].scores()[best]
    stats = {"oracle": (at_true.scores(), _threshold(at_true)), "score": (score, _threshold(fits.at_0)),
             "refit all": (fits.statistics, _threshold(fits.at_0)),
             "refit best": (refit_best, _threshold(fits.at_0)),
             "refit two best": (two_best, _threshold(fits.at_0)), "wald best": (wald_best, _threshold(fits.at_0))}
    out = {"theta_0": fits.theta_0.tolist(), "theta_true_midnight": fits.refits[TRUE_MIDNIGHT][0].theta.tolist()}
    for name, (t2, c) in stats.items():
        top = int(np.argmax(t2))
        out[name] = {"pointwise": bool(score_at(t2, name, fits) > POINTWISE),
                     "scan": bool(t2[top] > c and (scenario == "steady" or top == TRUE_MIDNIGHT)),
                     "threshold": c}  # fmt: skip
    return out


def score_at(t2: np.ndarray, name: str, fits) -> float:
    """The true midnight's statistic (refit best, wald best: its refit, whether or not it is the best)."""
    if name in ("refit best", "refit two best"):
        return float(fits.statistics[TRUE_MIDNIGHT])
    if name == "wald best":
        return float(fits.refits[TRUE_MIDNIGHT][1].scores()[TRUE_MIDNIGHT])
    return float(t2[TRUE_MIDNIGHT])


def analytic(seed: int = 0) -> dict:
    """Pointwise and max-scan power and the max-scan false-step rate at the true theta."""
    import aqf
    import aqf.steps as st

    z, _ = simulate_week(seed, "step")
    at = st.design(aqf.Drcm4(), z, start=START).filter_pass(THETA_TRUE)
    info = (at.r_X / at.B) @ at.r_X.T
    sd = np.sqrt(np.diag(info))
    corr = info / np.outer(sd, sd)
    c = st.step_threshold(corr)
    mean = STEP * info[:, TRUE_MIDNIGHT] / sd
    w, V = np.linalg.eigh(corr)
    root = V * np.sqrt(np.clip(w, 0.0, None))
    t = np.random.default_rng(1).standard_normal((LAW_DRAWS, corr.shape[0])) @ root.T
    null_max = np.max(t * t, axis=1)
    alt = (t + mean) ** 2
    return {"se": 1.0 / sd[TRUE_MIDNIGHT], "threshold": c,
            "pointwise": float(np.mean(alt[:, TRUE_MIDNIGHT] > POINTWISE)),
            "scan": float(np.mean((np.argmax(alt, axis=1) == TRUE_MIDNIGHT) & (np.max(alt, axis=1) > c))),
            "false": float(np.mean(null_max > c))}  # fmt: skip


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m aqf.experiments.step_power", description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, nargs=2, default=[0, 100], metavar=("FIRST", "STOP"))
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--markdown", action="store_true")
    args = ap.parse_args(argv)
    seeds = range(*args.seeds)
    law = analytic()
    print(f"true theta: SE of the step at the true midnight {law['se']:.4f} C (z = {STEP / law['se']:.2f}); "
          f"threshold {law['threshold']:.2f}; normal law: pointwise {law['pointwise']:.3f}, "
          f"max-scan {law['scan']:.3f}, false step {law['false']:.3f}")  # fmt: skip
    rows = run_tasks(run_one, [(s, sc) for sc in ("step", "steady") for s in seeds], args.jobs)
    step, steady = rows[: len(seeds)], rows[len(seeds) :]
    header = ["statistic", "n", "pointwise at the true midnight", "max-scan: step detected", "steady: false step",
              "threshold (median, steady)"]  # fmt: skip
    print("| " + " | ".join(header) + " |\n|" + "---|" * len(header) if args.markdown else "  ".join(header))
    for name in STATISTICS:
        cells = [name, str(len(seeds)), rate([r[name]["pointwise"] for r in step]),
                 rate([r[name]["scan"] for r in step]), rate([r[name]["scan"] for r in steady]),
                 f"{np.median([r[name]['threshold'] for r in steady]):.2f}"]  # fmt: skip
        print("| " + " | ".join(cells) + " |" if args.markdown else "  ".join(cells))
    for label, group in (("step", step), ("steady", steady)):
        th0 = np.median([r["theta_0"] for r in group], axis=0)
        thk = np.median([r["theta_true_midnight"] for r in group], axis=0)
        print(f"{label}: median theta_0 {np.round(th0, 4).tolist()}, refitted at the true midnight "
              f"{np.round(thk, 4).tolist()}")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
