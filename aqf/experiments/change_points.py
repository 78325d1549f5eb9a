"""The change-point scan on the step week: finding the step against false steps in steady weeks.

The seeded weeks of :mod:`aqf.experiments.days` (7 days, tau = 5 min, theta = (0.01, 0.3),
u* + 0.3 C from day 4 on in the "step" scenario, u* = 36 throughout in the "steady" one).
For each week, seven models of the daily mean are fitted once, with the 4dDRCM's matrices
and "likelihood" prior and statsmodels' Kalman filter (:mod:`aqf.experiments.day_jumps`):
no step (theta by the library's MLE), and a step of delta from local midnight d on,
d = 1..6 (delta profiled exactly by generalised least squares on the filter's innovations,
theta refitted by the library's MLE on z - delta x, delta profiled again). Every model
keeps the daily mean constant between its steps, so its per-day means are the filtered x4
at the end of the week plus the steps, and their variances follow from the filter's final
covariance and the steps' GLS covariance (:func:`step_fit`).

From these fits, without refitting, the ways of answering per day:

* ``scan c``: the step at the midnight with the largest likelihood-ratio statistic
  LR_d = 2 (log L_d - log L_0), kept when LR_d > c; c = 2 is AIC's choice, c = log N
  BIC's, and ``calibrated`` is the 95 % quantile of max_d LR_d over steady weeks of other
  seeds (``--calibration-replications``, seeds from 1000 on): a family-wise false-step
  rate of 5 % per steady week.
* ``forward c``: after the scan's step, further steps (theta kept) while the best one's
  LR against the current model exceeds c (multiple change points; on a grid of six
  midnights binary segmentation and forward selection coincide up to the order of search).
* ``average BIC`` / ``average AIC``: the seven models weighted by exp(-IC / 2) (Akaike
  weights), the per-day mean the mixture's mean, its interval the mixture's 2.5 and 97.5 %
  quantiles.

Per method and scenario: the per-day mean RMS against the day's u*, the coverage of the
per-day 95 % intervals, the median day 3 -> 4 change (0 where no step is placed there),
"step detected" (the day 3 -> 4 change's 95 % interval excludes 0)
and "false step" (some day-to-day change's 95 % interval excludes 0; in the step week the
other five midnights).

Usage::

    python -m aqf.experiments.change_points --replications 400 --calibration-replications 400 [--jobs 2] [--markdown]
"""

from __future__ import annotations

import argparse
import math
import sys
from dataclasses import dataclass

import numpy as np
from scipy.stats import norm

from .day_jumps import _resolved, _smoother
from .days import DAYS, N_DAY, simulate_week

#: The six local midnights as the first day (0-based) of the new mean.
CANDIDATES = tuple(range(1, DAYS))
#: Seeds of the steady weeks that calibrate the scan's threshold (disjoint from 0..R-1).
CALIBRATION_SEED0 = 1000
#: The family-wise false-step rate per steady week the calibrated threshold is set to.
FALSE_STEP_RATE = 0.05


def step_regressor(day: int, n: int = DAYS * N_DAY) -> np.ndarray:
    """x_t = 1 from the first sample of ``day`` (0-based) on, else 0."""
    x = np.zeros(n)
    x[day * N_DAY :] = 1.0
    return x


@dataclass(frozen=True)
class StepFit:
    """The constant-mean model with steps at ``days`` (GLS given theta)."""

    days: tuple[int, ...]
    loglike: float
    delta: np.ndarray
    delta_cov: np.ndarray
    means: np.ndarray
    """(DAYS,) per-day means: the filtered x4 at the end plus the steps in force."""
    stds: np.ndarray
    theta: np.ndarray


def step_fit(z: np.ndarray, theta: np.ndarray, days: tuple[int, ...]) -> StepFit:
    """log L of z - X delta maximised over delta (X the step regressors of ``days``), exactly.

    The prior is that of the corrected series z - X delta: the "likelihood" prior's mean
    is the cosinor fit's, linear in the series, so it is x0bar(z) - x0bar(X) delta (its
    covariance is z's). A prior centred on z's own mean would pull the level before the
    step towards the week's mean and shrink the step (median estimate of the 0.3 C step
    at its known midnight 0.245 C with it). The filter is linear, so the innovations of
    z - X delta are those of z (from x0bar(z)) minus X's (filtered from x0bar(X)) times
    delta, with the same innovation variances F_t: delta_hat = I^-1 s with I = sum v_x v_x^T / F and
    s = sum v_x v_z / F, and log L(delta_hat) = log L(z) + s^T I^-1 s / 2. The daily mean
    has no noise in the 4dDRCM, so its smoothed value is the filtered x4 at the last
    sample: a - b^T delta (a of z, b of X); a day's mean adds the steps in force, g_D^T
    delta, and its variance is P44 + (g_D - b)^T Cov(delta) (g_D - b) (the filter's error
    given delta is orthogonal to the innovations that estimate delta).
    """
    system = _resolved(z).system(np.asarray(theta, dtype=float))
    fz = _smoother(z, system, None).filter()
    F = fz.forecasts_error_cov[0, 0]
    vz = fz.forecasts_error[0]
    a, p44 = float(fz.filtered_state[3, -1]), float(fz.filtered_state_cov[3, 3, -1])
    g = np.array([[1.0 if day >= d else 0.0 for d in days] for day in range(DAYS)]).reshape(DAYS, len(days))
    if not days:
        return StepFit((), float(fz.llf), np.zeros(0), np.zeros((0, 0)), np.full(DAYS, a),
                       np.full(DAYS, math.sqrt(p44)), np.asarray(theta, dtype=float))  # fmt: skip
    vx, b = [], []
    for d in days:
        x = step_regressor(d)
        fx = _smoother(x, system, None, x0bar=_resolved(x).x0bar).filter()
        vx.append(fx.forecasts_error[0])
        b.append(float(fx.filtered_state[3, -1]))
    vx, b = np.array(vx), np.array(b)
    info = (vx / F) @ vx.T
    score = (vx / F) @ vz
    cov = np.linalg.inv(info)
    delta = cov @ score
    means = a - b @ delta + g @ delta
    lever = g - b
    stds = np.sqrt(p44 + np.einsum("dk,kl,dl->d", lever, cov, lever))
    return StepFit(tuple(days), float(fz.llf) + 0.5 * float(score @ delta), delta, cov, means, stds,
                   np.asarray(theta, dtype=float))  # fmt: skip


def refit_step(z: np.ndarray, theta0: np.ndarray, days: tuple[int, ...]) -> StepFit:
    """Profile the steps at theta0, refit theta by the library's MLE on z - X delta, profile again."""
    import aqf

    first = step_fit(z, theta0, days)
    X = np.array([step_regressor(d) for d in days]).T
    theta = aqf.identify(aqf.Drcm4(), z - X @ first.delta, method="mle").theta
    return step_fit(z, theta, days)


def week_fits(seed: int, scenario: str) -> dict:
    """The seven models of one week: index 0 no step, index d a step from day d on."""
    import aqf

    z, truth = simulate_week(seed, scenario)
    theta0 = aqf.identify(aqf.Drcm4(), z, method="mle").theta
    fits = [step_fit(z, theta0, ())] + [refit_step(z, theta0, (d,)) for d in CANDIDATES]
    return {"z": z, "truth": truth, "fits": fits}


def forward_steps(z: np.ndarray, first: StepFit, threshold: float) -> StepFit:
    """Add steps (theta of ``first`` kept) while the best one's LR exceeds ``threshold``."""
    current = first
    while len(current.days) < len(CANDIDATES):
        trials = [step_fit(z, current.theta, tuple(sorted(current.days + (d,))))
                  for d in CANDIDATES if d not in current.days]  # fmt: skip
        best = max(trials, key=lambda f: f.loglike)
        if 2.0 * (best.loglike - current.loglike) <= threshold:
            break
        current = best
    return current


# -- answers from the fits ---------------------------------------------------------------
def _mixture_cdf(weights, means, stds, x) -> float:
    """P(X <= x) of a mixture of normals; a zero std is a point mass."""
    out = 0.0
    for w, m, s in zip(weights, means, stds):
        out += w * (float(norm.cdf((x - m) / s)) if s > 0 else float(m <= x))
    return out


def _changes(fit: StepFit) -> dict[int, tuple[float, float]]:
    """The step at each midnight of ``fit``: {day: (delta, std)}; other midnights change by 0."""
    return {d: (float(fit.delta[i]), float(math.sqrt(fit.delta_cov[i, i]))) for i, d in enumerate(fit.days)}


def answer(weights: np.ndarray, fits: list[StepFit], truth: np.ndarray) -> dict:
    """Per-day means, interval coverage and the changes' intervals of a mixture of fits."""
    weights = np.asarray(weights, dtype=float) / np.sum(weights)
    means = sum(w * f.means for w, f in zip(weights, fits))
    covered = []
    for day in range(DAYS):
        p = _mixture_cdf(weights, [f.means[day] for f in fits], [f.stds[day] for f in fits], truth[day])
        covered.append(0.025 <= p <= 0.975)
    excludes, change = {}, 0.0
    for d in CANDIDATES:
        ch = [_changes(f).get(d, (0.0, 0.0)) for f in fits]
        at_or_below = _mixture_cdf(weights, [c[0] for c in ch], [c[1] for c in ch], 0.0)
        below = at_or_below - sum(w for w, c in zip(weights, ch) if c[1] == 0.0 and c[0] == 0.0)
        excludes[d] = at_or_below < 0.025 or below > 0.975
        if d == 3:
            change = float(sum(w * c[0] for w, c in zip(weights, ch)))
    return {"sq": float(np.sum((means - truth) ** 2)), "covered": float(np.mean(covered)), "excludes": excludes,
            "change": change}  # fmt: skip


def scan_choice(fits: list[StepFit], threshold: float) -> int:
    """Index of the scan's model: the largest LR over the midnights if it exceeds ``threshold``, else 0."""
    lr = [2.0 * (f.loglike - fits[0].loglike) for f in fits[1:]]
    best = int(np.argmax(lr))
    return best + 1 if lr[best] > threshold else 0


def max_lr(fits: list[StepFit]) -> float:
    return max(2.0 * (f.loglike - fits[0].loglike) for f in fits[1:])


def ic_weights(fits: list[StepFit], penalty: float) -> np.ndarray:
    """exp(-IC / 2) with IC = -2 log L + penalty * (number of steps), normalised."""
    ic = np.array([-2.0 * f.loglike + penalty * len(f.days) for f in fits])
    w = np.exp(-(ic - ic.min()) / 2.0)
    return w / w.sum()


def methods(threshold_calibrated: float) -> list[tuple[str, str, float]]:
    """(label, kind, threshold or penalty) of the answers compared."""
    log_n = math.log(DAYS * N_DAY)
    out = [(f"scan c = {c:g}", "scan", c) for c in (2.0, 3.84, 5.0, 6.0)]
    out += [(f"scan calibrated c = {threshold_calibrated:.2f}", "scan", threshold_calibrated),
            (f"scan BIC c = log N = {log_n:.2f}", "scan", log_n),
            (f"forward calibrated c = {threshold_calibrated:.2f}", "forward", threshold_calibrated),
            (f"forward BIC c = {log_n:.2f}", "forward", log_n),
            ("average AIC", "average", 2.0), ("average BIC", "average", log_n),
            ("known day 4", "known", 0.0)]  # fmt: skip
    return out


def evaluate(week: dict, kind: str, c: float) -> dict:
    fits, truth = week["fits"], week["truth"]
    if kind == "average":
        return answer(ic_weights(fits, c), fits, truth)
    if kind == "known":
        return answer([1.0], [fits[3]], truth)
    chosen = fits[scan_choice(fits, c)]
    if kind == "forward" and chosen.days:
        chosen = forward_steps(week["z"], chosen, c)
    return answer([1.0], [chosen], truth)


def _summary(results: list[dict], scenario: str) -> list[str]:
    rms = math.sqrt(sum(r["sq"] for r in results) / (DAYS * len(results)))
    coverage = np.mean([r["covered"] for r in results])
    others = [d for d in CANDIDATES if scenario == "steady" or d != 3]
    false = np.mean([any(r["excludes"][d] for d in others) for r in results])
    detected = np.mean([r["excludes"][3] for r in results]) if scenario == "step" else float("nan")
    change = np.median([r["change"] for r in results])
    return [f"{rms:.4f}", f"{coverage:.2f}", f"{change:+.3f}", "-" if scenario == "steady" else f"{detected:.2f}",
            f"{false:.2f}"]  # fmt: skip


def _weeks(seeds, scenario: str, jobs: int) -> list[dict]:
    if jobs <= 1:
        return [week_fits(s, scenario) for s in seeds]
    from concurrent.futures import ProcessPoolExecutor

    with ProcessPoolExecutor(max_workers=jobs) as pool:
        return list(pool.map(week_fits, seeds, [scenario] * len(seeds)))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m aqf.experiments.change_points", description=__doc__.split("\n")[0])
    ap.add_argument("--replications", type=int, default=100)
    ap.add_argument("--calibration-replications", type=int, default=200)
    ap.add_argument("--jobs", type=int, default=1, help="worker processes (the fits of one week are serial)")
    ap.add_argument("--markdown", action="store_true")
    args = ap.parse_args(argv)
    seeds = list(range(args.replications))
    calibration = _weeks(range(CALIBRATION_SEED0, CALIBRATION_SEED0 + args.calibration_replications), "steady",
                         args.jobs)  # fmt: skip
    c_cal = float(np.quantile([max_lr(w["fits"]) for w in calibration], 1.0 - FALSE_STEP_RATE))
    weeks = {s: _weeks(seeds, s, args.jobs) for s in ("step", "steady")}
    header = ["method", "step: per-day RMS (C)", "step: 95 % coverage", "step: day 3->4 change (median)",
              "step detected", "step: false step elsewhere",
              "steady: per-day RMS (C)", "steady: 95 % coverage", "steady: false step"]  # fmt: skip
    print(f"n = {args.replications} weeks per scenario; calibration: {len(calibration)} steady weeks, "
          f"95 % quantile of max LR = {c_cal:.2f}")  # fmt: skip
    print("| " + " | ".join(header) + " |" if args.markdown else "  ".join(header))
    if args.markdown:
        print("|" + "---|" * len(header))
    for label, kind, c in methods(c_cal):
        step = _summary([evaluate(w, kind, c) for w in weeks["step"]], "step")
        steady = ["-"] * 5 if kind == "known" else _summary([evaluate(w, kind, c) for w in weeks["steady"]], "steady")
        cells = [label] + step + [steady[0], steady[1], steady[4]]
        print("| " + " | ".join(cells) + " |" if args.markdown else "  ".join(cells), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
