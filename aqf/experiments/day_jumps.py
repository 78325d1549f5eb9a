"""What a day-level model of the daily mean can do on the step week: a jump at local midnight.

The random walk of ``aqf.Drcm(drift=True)`` moves the daily mean a little on every
sample, so it spreads a sudden step over the neighbouring days (docs/accuracy.md, "Per-day
answers"). A formulation in which the daily mean changes only at local midnight, fitted
to the same seeded weeks as :mod:`aqf.experiments.days` (7 days, tau = 5 min, theta =
(0.01, 0.3), u* + 0.3 C from day 4 on in the "step" scenario), with the 4dDRCM's matrices
and "likelihood" prior (``aqf.Drcm4().prior_for("likelihood", z)``) and statsmodels'
Kalman filter and smoother, whose process-noise covariance may vary per sample:

* ``jump``: x4[t+1] = x4[t] + eta[t], Var(eta[t]) = jump^2 on the step from the last
  sample of a day to the first of the next and 0 elsewhere (the time-varying noise input);
  (lambda, sigma, jump) by maximum likelihood (L-BFGS-B in log coordinates, from the
  library's 4dDRCM MLE and jump = 0.1 C). The day 3 -> 4 change is the smoothed
  disturbance at that midnight, with its smoothed variance.

At most one step at one of the six midnights, chosen by a threshold or averaged over:
:mod:`aqf.experiments.change_points`.

Per-day mean: the day's average of the smoothed daily mean, against the day's u*.

Usage::

    python -m aqf.experiments.day_jumps --replications 100 [--markdown]
"""

from __future__ import annotations

import argparse
import math
import sys

import numpy as np

from .days import DAYS, N_DAY, simulate_week

#: Bounds of the jump's standard deviation (C), as the drift's of aqf.Drcm.
JUMP_BOUNDS = (1e-4, 2.0)
#: Index of the last sample of each day but the last: the noise input enters after it.
MIDNIGHTS = np.arange(1, DAYS) * N_DAY - 1


def _smoother(z: np.ndarray, system, jump_var: float | None, x0bar=None):
    """statsmodels' Kalman smoother of the 4dDRCM (plus the jump input when ``jump_var``)."""
    from statsmodels.tsa.statespace.kalman_smoother import KalmanSmoother

    N = z.shape[0]
    ks = KalmanSmoother(k_endog=1, k_states=4, k_posdef=2)
    ks.bind(np.asarray(z, dtype=float).reshape(-1, 1).copy())
    ks["design"], ks["obs_cov"], ks["transition"] = system.H, system.R, system.Phi
    selection = np.zeros((4, 2))
    selection[:, :1] = system.Gamma
    selection[3, 1] = 1.0
    ks["selection"] = selection
    Q = np.zeros((2, 2, N))
    Q[0, 0, :] = system.Q[0, 0]
    if jump_var is not None:
        Q[1, 1, MIDNIGHTS] = jump_var
    ks["state_cov"] = Q
    ks.initialize_known(system.x0bar if x0bar is None else x0bar, system.Pi0)
    return ks


def _resolved(z: np.ndarray):
    import aqf

    return aqf.Drcm4().prior_for("likelihood", z[:, None])


def _day_means(smoothed_mean: np.ndarray) -> np.ndarray:
    return smoothed_mean.reshape(DAYS, N_DAY).mean(axis=1)


def fit_jump(z: np.ndarray, start_theta: np.ndarray) -> dict:
    """The ``jump`` formulation: ML over (lambda, sigma, jump), then the smoother."""
    from scipy.optimize import minimize

    model = _resolved(z)

    def nll(u):
        lam, sig, jump = np.exp(u)
        ll = _smoother(z, model.system(np.array([lam, sig])), jump * jump).loglike()
        return -ll if np.isfinite(ll) else 1e300

    b = model.default_bounds()
    bounds = [tuple(np.log(b[0])), tuple(np.log(b[1])), tuple(np.log(JUMP_BOUNDS))]
    u0 = np.clip(np.log(np.r_[start_theta, 0.1]), [lo for lo, _ in bounds], [hi for _, hi in bounds])
    res = minimize(nll, u0, method="L-BFGS-B", bounds=bounds)
    lam, sig, jump = np.exp(res.x)
    out = _smoother(z, model.system(np.array([lam, sig])), jump * jump).smooth()
    t = MIDNIGHTS[2]  # day 3 -> day 4
    return {
        "means": _day_means(out.smoothed_state[3]),
        "change": float(out.smoothed_state_disturbance[1, t]),
        "change_std": float(math.sqrt(max(out.smoothed_state_disturbance_cov[1, 1, t], 0.0))),
        "size": float(jump),
        "converged": bool(res.success),
    }


def run_one(seed: int, scenario: str) -> dict:
    import aqf

    z, truth = simulate_week(seed, scenario)
    theta0 = aqf.identify(aqf.Drcm4(), z, method="mle").theta
    r = fit_jump(z, theta0)
    return {
        "sq": float(np.sum((r["means"] - truth) ** 2)),
        "detected": bool(r["change_std"] > 0 and abs(r["change"]) > 1.96 * r["change_std"]),
        "change": r["change"],
        "size": r["size"],
        "converged": r["converged"],
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m aqf.experiments.day_jumps", description=__doc__.split("\n")[0])
    ap.add_argument("--replications", type=int, default=100)
    ap.add_argument("--markdown", action="store_true")
    args = ap.parse_args(argv)
    header = ["scenario", "n", "per-day mean RMS (C)", "day 3->4 change (median)", "step detected",
              "jump median (C)", "converged"]  # fmt: skip
    print("| " + " | ".join(header) + " |" if args.markdown else "  ".join(header))
    if args.markdown:
        print("|" + "---|" * len(header))
    for scenario in ("step", "constant"):
        rows = [run_one(k, scenario) for k in range(args.replications)]
        cells = [scenario, str(len(rows)), f"{math.sqrt(sum(r['sq'] for r in rows) / (DAYS * len(rows))):.4f}",
                 f"{np.median([r['change'] for r in rows]):+.3f}", f"{np.mean([r['detected'] for r in rows]):.2f}",
                 f"{np.median([r['size'] for r in rows]):.4f}", str(sum(r["converged"] for r in rows))]  # fmt: skip
        print("| " + " | ".join(cells) + " |" if args.markdown else "  ".join(cells), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
