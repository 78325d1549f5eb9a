"""What a day-level model of the daily mean can do on the step week: a jump at local midnight.

The random walk of ``aqf.Drcm(drift=True)`` moves the daily mean a little on every
sample, so it spreads a sudden step over the neighbouring days (docs/accuracy.md, "Per-day
answers"). Two formulations in which the daily mean changes only at local midnight, fitted
to the same seeded weeks as :mod:`aqf.experiments.days` (7 days, tau = 5 min, theta =
(0.01, 0.3), u* + 0.3 C from day 4 on in the "step" scenario), with the 4dDRCM's matrices
and "likelihood" prior (``aqf.Drcm4().prior_for("likelihood", z)``) and statsmodels'
Kalman filter and smoother, whose process-noise covariance may vary per sample:

* ``jump``: x4[t+1] = x4[t] + eta[t], Var(eta[t]) = jump^2 on the step from the last
  sample of a day to the first of the next and 0 elsewhere (the time-varying noise input);
  (lambda, sigma, jump) by maximum likelihood (L-BFGS-B in log coordinates, from the
  library's 4dDRCM MLE and jump = 0.1 C). The day 3 -> 4 change is the smoothed
  disturbance at that midnight, with its smoothed variance.
* ``change point``: a constant daily mean with at most one step delta at one of the six
  midnights. For each candidate midnight the step is profiled exactly (the filter is
  linear: the innovations of z - delta x are those of z minus delta times those of the
  step regressor x, filtered from a zero state), (lambda, sigma) refitted by the library's
  MLE on z - delta_hat x, delta profiled again; the candidate (or no step) with the
  smallest BIC = -2 log L + k log N (k = 2, plus 1 for delta) wins. The change's interval
  is delta_hat +- 1.96 of its GLS standard error; with no step chosen the change is 0.
* ``known change point``: the same with the step's midnight given (day 4): the bound of
  any method that must still estimate the size of the step from the data.

Per-day mean: the day's average of the smoothed daily mean, against the day's u*.

Usage::

    python -m aqf.experiments.day_jumps --replications 100 [--markdown]
"""

from __future__ import annotations

import argparse
import math
import sys

import numpy as np

from .days import DAYS, N_DAY, STEP, THETA_TRUE, U_STAR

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


def _profile_step(z: np.ndarray, theta: np.ndarray, day: int) -> tuple[float, float, float]:
    """(log L, delta_hat, its standard error) with a step of delta from ``day`` (0-based) on."""
    model = _resolved(z)
    system = model.system(theta)
    x = np.zeros_like(z)
    x[day * N_DAY :] = 1.0
    fz = _smoother(z, system, None).filter()
    fx = _smoother(x, system, None, x0bar=np.zeros(4)).filter()
    F = fz.forecasts_error_cov[0, 0]
    vz, vx = fz.forecasts_error[0], fx.forecasts_error[0]
    info = float(np.sum(vx * vx / F))
    score = float(np.sum(vx * vz / F))
    return float(fz.llf) + 0.5 * score * score / info, score / info, 1.0 / math.sqrt(info)


def _fit_step(z: np.ndarray, theta: np.ndarray, day: int) -> tuple[float, float, float, np.ndarray]:
    """Profile delta, refit (lambda, sigma) by the library's MLE on z - delta x, profile again."""
    import aqf

    _, delta, _ = _profile_step(z, theta, day)
    x = np.zeros_like(z)
    x[day * N_DAY :] = 1.0
    theta = aqf.identify(aqf.Drcm4(), z - delta * x, method="mle").theta
    ll, delta, se = _profile_step(z, theta, day)
    return ll, delta, se, theta


def fit_change_point(z: np.ndarray, theta0: np.ndarray, known_day: int | None = None) -> dict:
    """The ``change point`` formulation (or the ``known change point`` with ``known_day``)."""
    n_obs = z.shape[0]
    days = [known_day] if known_day is not None else list(range(1, DAYS))
    best = None
    if known_day is None:  # no step: the 4dDRCM's own likelihood at its MLE
        model = _resolved(z)
        best = (-2.0 * _smoother(z, model.system(theta0), None).loglike() + 2 * math.log(n_obs), None, 0.0, 0.0,
                theta0)  # fmt: skip
    for day in days:
        ll, delta, se, theta = _fit_step(z, theta0, day)
        bic = -2.0 * ll + 3 * math.log(n_obs)
        if best is None or bic < best[0]:
            best = (bic, day, delta, se, theta)
    _, day, delta, se, theta = best
    x = np.zeros_like(z)
    if day is not None:
        x[day * N_DAY :] = 1.0
    zc = z - delta * x
    out = _smoother(zc, _resolved(zc).system(theta), None).smooth()
    means = _day_means(out.smoothed_state[3]) + delta * x.reshape(DAYS, N_DAY)[:, 0]
    on_day4 = day == 3
    return {
        "means": means,
        "change": float(delta) if on_day4 else 0.0,
        "change_std": float(se) if on_day4 else 0.0,
        "size": 0.0 if day is None else 1.0,
        "converged": True,
    }


def run_one(seed: int, scenario: str, formulation: str) -> dict:
    import aqf

    z = aqf.simulate(aqf.Drcm4(u_star=U_STAR), THETA_TRUE, DAYS * N_DAY, seed=seed)
    truth = np.full(DAYS, U_STAR)
    if scenario == "step":
        z[3 * N_DAY :] += STEP
        truth[3:] += STEP
    theta0 = aqf.identify(aqf.Drcm4(), z, method="mle").theta
    if formulation == "jump":
        r = fit_jump(z, theta0)
    else:
        r = fit_change_point(z, theta0, known_day=3 if formulation == "known change point" else None)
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
    ap.add_argument("--formulation", nargs="+", default=["jump", "change point", "known change point"],
                    choices=["jump", "change point", "known change point"])  # fmt: skip
    ap.add_argument("--markdown", action="store_true")
    args = ap.parse_args(argv)
    header = ["scenario", "formulation", "n", "per-day mean RMS (C)", "day 3->4 change (median)", "step detected",
              "jump median (C) / steps chosen", "converged"]  # fmt: skip
    print("| " + " | ".join(header) + " |" if args.markdown else "  ".join(header))
    if args.markdown:
        print("|" + "---|" * len(header))
    for scenario in ("step", "constant"):
        for formulation in args.formulation:
            if scenario == "constant" and formulation == "known change point":
                continue
            rows = [run_one(k, scenario, formulation) for k in range(args.replications)]
            sizes = [r["size"] for r in rows]
            size = f"{np.median(sizes):.4f}" if formulation == "jump" else f"{np.mean(sizes):.2f}"
            cells = [scenario, formulation, str(len(rows)),
                     f"{math.sqrt(sum(r['sq'] for r in rows) / (DAYS * len(rows))):.4f}",
                     f"{np.median([r['change'] for r in rows]):+.3f}",
                     f"{np.mean([r['detected'] for r in rows]):.2f}", size,
                     str(sum(r["converged"] for r in rows))]  # fmt: skip
            print("| " + " | ".join(cells) + " |" if args.markdown else "  ".join(cells), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
