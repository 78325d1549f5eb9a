"""What identifies the measurement noise R for the AQF: a measurement of candidate formulations.

The AQF compares the next s = 4 measurements with their one-step-predicted means, so it
sees the filter's gain, which depends on sigma and R through sigma^2 / R (and on the
prior) only; it does not see the absolute scale. This module fits day 1 of seeded
simulations with R unknown by several formulations and prints, per formulation, the
relative error of (lambda, sigma), |R_hat / R - 1| and the cost:

``known``      AQF (or MLE) for (lambda, sigma) with the true R (the reference).
``mle3``       MLE for (lambda, sigma, R), exact gradient from Algorithm 2.
``aqf3``       the AQF alone for (lambda, sigma, R).
``ratio``      AQF for (lambda, sigma) at a data-derived R0 (the gain), then the scale c
               from mean(r^2 / B) = 1: R = c R0, sigma = sqrt(c) sigma0 (one extra pass).
``ratio2``     ``ratio`` iterated once more from R = c R0 (the prior is not scaled by c,
               so one step is not exact).
``profile``    AQF for (lambda, sigma) at each R, R the root of mean(r^2 / B) = 1.
``aqf3c``      one least-squares problem over (lambda, sigma, R): the AQF residuals plus
               the innovation condition w log mean(r^2 / B) as one more residual (its
               Jacobian from the same Algorithm-2 pass), w = ``--weight``, started
               from the ``ratio`` estimate.
``aqf3c-grid`` the same, started from the best search candidate at R0 by J (scaled
               by mean(r^2 / B)), without the AQF fit at R0.

Scenarios: "table1" (theta = (0.01, 0.3), R = 0.125^2, the paper's Table 1) and "probe"
(theta = (0.01, 0.3), R = 0.02^2, values rounded to 0.01 C). ``--profile-seed`` prints
the AQF's minimum over (lambda, sigma) as a function of R for one seed.

Usage::

    python -m aqf.experiments.noise --replications 100 --scenario table1 probe
    python -m aqf.experiments.noise --profile-seed 0 --scenario table1
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time

import numpy as np

from ..quantisation import R_MIN
from .table2 import N_DAY, THETA0, U_STAR, run_tasks

SCENARIOS = {
    "table1": {"theta": (0.01, 0.3), "R": 0.125**2, "round": None},
    "probe": {"theta": (0.01, 0.3), "R": 0.02**2, "round": 0.01},
    "fast": {"theta": (0.05, 0.5), "R": 0.125**2, "round": None},
    "mixed": {"theta": (0.02, 0.25), "R": 0.125**2, "round": None},
}
FORMULATIONS = ("known", "known-mle", "mle3", "aqf3", "ratio", "ratio2", "profile", "aqf3c", "aqf3c-grid")


def _aqf_alone_model():
    """``aqf.Drcm4(R="estimate")`` without the innovation condition in its AQF objective."""
    import aqf

    @dataclasses.dataclass(frozen=True)
    class AqfAlone(aqf.Drcm4):
        @property
        def noise_parameter(self):
            return None

    return AqfAlone(R="estimate", R_floor=R_MIN)


def moment_noise(z, tau: float, period: float) -> float:
    from ..models.prior import moment_noise as moment

    return max(moment(np.asarray(z, dtype=float).reshape(-1), tau=tau, period=period), R_MIN)


def simulate_case(scenario: str, seed: int):
    import aqf

    sc = SCENARIOS[scenario]
    z, x = aqf.simulate(aqf.Drcm4(u_star=U_STAR, R=sc["R"]), sc["theta"], 2 * N_DAY, seed=seed, return_states=True)
    if sc["round"]:
        z = np.round(z / sc["round"]) * sc["round"]
    return z, x


def _innovation_ratio(problem, theta) -> float:
    """mean(r^2 / B) over the measured samples at theta (1 under the model)."""
    from ..functional import run_filter

    _, run = run_filter(problem, theta, sensitivities=False)
    m = np.isfinite(run.b)
    return float(np.mean(run.d_B[m] * run.b[m] ** 2))


def _aqf_at_R(z1, R, **kw):
    import aqf

    model = aqf.Drcm4(R=float(R))
    fit = aqf.identify(model, z1, THETA0, method="aqf", **kw)
    return model, fit


def fit_ratio(z1, tau, period, iterations: int = 1):
    """AQF at R0, then the scale from mean(r^2/B) = 1; ``iterations`` times."""
    import aqf

    R = moment_noise(z1, tau, period)
    n = 0
    for _ in range(iterations):
        model, fit = _aqf_at_R(z1, R, scale_fallback=False)
        c = _innovation_ratio(aqf.prepare(model, z1), fit.theta)
        n += fit.n_evaluations + 1
        R *= c
        lam, sig = fit.theta[0], fit.theta[1] * np.sqrt(c)
    return np.array([lam, sig, R]), n


def fit_profile(z1, tau, period):
    """R the root of mean(r^2/B) = 1 with (lambda, sigma) the AQF minimiser at each R."""
    import aqf
    from scipy.optimize import brentq

    n = [0]
    last = {}

    def f(logR):
        model, fit = _aqf_at_R(z1, np.exp(logR), scale_fallback=False)
        n[0] += fit.n_evaluations + 1
        last[logR] = fit.theta
        return np.log(_innovation_ratio(aqf.prepare(model, z1), fit.theta))

    R0 = moment_noise(z1, tau, period)
    lo, hi = np.log(R0) - 1.0, np.log(R0) + 1.0
    flo, fhi = f(lo), f(hi)
    for _ in range(8):  # widen the bracket
        if flo * fhi < 0:
            break
        if flo < 0:  # too much noise assumed at lo already: go lower
            hi, fhi = lo, flo
            lo = max(lo - 2.0, np.log(R_MIN))
            flo = f(lo)
        else:
            lo, flo = hi, fhi
            hi = min(hi + 2.0, 0.0)
            fhi = f(hi)
    if flo * fhi > 0:
        logR = lo if abs(flo) < abs(fhi) else hi
    else:
        logR = brentq(f, lo, hi, xtol=1e-3)
    f(logR)
    return np.r_[last[logR], np.exp(logR)], n[0]


def fit_aqf3c(z1, tau, period, weight: float, start: str = "fit"):
    """AQF residuals + weight * log mean(r^2/B) in one bounded least squares in log theta."""
    import aqf
    from scipy.optimize import least_squares

    from ..functional import prepare, residuals_from_run, run_filter

    R0 = moment_noise(z1, tau, period)
    problem = prepare(_aqf_alone_model(), z1)
    if start == "fit":  # the AQF minimiser at R0, scaled by mean(r^2/B)
        start_model, start_fit = _aqf_at_R(z1, R0, scale_fallback=False)
        c = _innovation_ratio(aqf.prepare(start_model, z1), start_fit.theta)
        u0 = np.log([start_fit.theta[0], start_fit.theta[1] * np.sqrt(c), R0 * c])
        n = [start_fit.n_evaluations + 1]
    else:  # the best of the search candidates at R0 by J, scaled by mean(r^2/B)
        from ..functional import aqf_value

        cands = problem.model.search_candidates(z1)
        cands = cands[np.isclose(cands[:, 2], cands[0, 2])]  # those at the moment estimate R0
        values = [aqf_value(problem, c) for c in cands]
        best = cands[int(np.argmin(values))]
        c = _innovation_ratio(problem, best)
        u0 = np.log([best[0], best[1] * np.sqrt(c), R0 * c])
        n = [len(cands) + 1]
    b = np.log(problem.model.default_bounds())
    cache = {}

    def evaluate(u):
        key = u.tobytes()
        if key not in cache:
            theta = np.exp(u)
            n[0] += 1
            system, run = run_filter(problem, theta, sensitivities=True)
            f, jac = residuals_from_run(problem, system, run).least_squares()
            m = np.isfinite(run.b)
            bb, D = run.b[m], run.d_B[m]
            ratio = float(np.mean(D * bb * bb))
            dratio = np.array([np.mean(run.dd_B[i][m] * bb * bb + 2 * D * bb * run.db[i][m]) for i in range(3)])
            fr = np.r_[f, weight * np.log(ratio)]
            jr = np.vstack([jac, weight * dratio / ratio]) * theta[None, :]
            cache.clear()
            cache[key] = (fr, jr)
        return cache[key]

    out = least_squares(lambda u: evaluate(u)[0], u0, jac=lambda u: evaluate(u)[1], bounds=(b[:, 0], b[:, 1]),
                        method="trf", ftol=1e-10, xtol=1e-10, gtol=1e-10, max_nfev=200)
    return np.exp(out.x), n[0]


def run_one(args) -> dict:
    import aqf

    scenario, formulation, seed, weight = args
    sc = SCENARIOS[scenario]
    z, _ = simulate_case(scenario, seed)
    z1 = z[:N_DAY]
    tau, period = 5.0, 1440.0
    t0 = time.perf_counter()
    if formulation in ("known", "known-mle"):
        method = "aqf" if formulation == "known" else "mle"
        fit = aqf.identify(aqf.Drcm4(R=sc["R"]), z1, THETA0, method=method)
        theta, nfev = np.r_[fit.theta, sc["R"]], fit.n_evaluations
    elif formulation == "mle3":
        fit = aqf.identify(aqf.Drcm4(R="estimate", R_floor=R_MIN), z1, method="mle")
        theta, nfev = fit.theta, fit.n_evaluations
    elif formulation == "aqf3":
        fit = aqf.identify(_aqf_alone_model(), z1, scale_fallback=False)
        theta, nfev = fit.theta, fit.n_evaluations
    elif formulation in ("ratio", "ratio2"):
        theta, nfev = fit_ratio(z1, tau, period, iterations=1 if formulation == "ratio" else 2)
    elif formulation == "profile":
        theta, nfev = fit_profile(z1, tau, period)
    elif formulation == "aqf3c":
        theta, nfev = fit_aqf3c(z1, tau, period, weight)
    else:
        theta, nfev = fit_aqf3c(z1, tau, period, weight, start="grid")
    elapsed = time.perf_counter() - t0
    truth = np.asarray(sc["theta"])
    model = aqf.Drcm4(R=float(theta[2]))
    white = aqf.estimate(model, theta[:2], z1).whiteness.p_value
    return {
        "theta": theta,
        "relerr": float(np.linalg.norm(theta[:2] - truth) / np.linalg.norm(truth)),
        "R_err": float(abs(theta[2] / sc["R"] - 1.0)),
        "white": float(white),
        "time": elapsed,
        "nfev": nfev,
    }


def summarise(rows) -> dict:
    r = np.array([x["relerr"] for x in rows])
    Re = np.array([x["R_err"] for x in rows])
    th = np.array([x["theta"] for x in rows])
    return {
        "n": len(rows),
        "median": float(np.median(r)),
        "p90": float(np.quantile(r, 0.9)),
        "R_median": float(np.median(Re)),
        "R_p90": float(np.quantile(Re, 0.9)),
        "theta_median": np.median(th, axis=0),
        "white05": float(np.mean([x["white"] > 0.05 for x in rows])),
        "time_ms": 1e3 * float(np.median([x["time"] for x in rows])),
        "nfev": float(np.mean([x["nfev"] for x in rows])),
    }


def profile_table(scenario: str, seed: int) -> str:
    """min over (lambda, sigma) of the AQF and mean(r^2/B) there, on a grid of R."""
    import aqf

    sc = SCENARIOS[scenario]
    z1 = simulate_case(scenario, seed)[0][:N_DAY]
    lines = ["| R / R_true | min J | lambda | sigma | sigma^2 / R | mean(r^2/B) |", "|---|---|---|---|---|---|"]
    for f in (1 / 16, 1 / 8, 1 / 4, 1 / 2, 1, 2, 4, 8):
        R = sc["R"] * f
        model, fit = _aqf_at_R(z1, R, scale_fallback=False)
        m = _innovation_ratio(aqf.prepare(model, z1), fit.theta)
        lines.append(
            f"| {f:.4g} | {fit.objective:.5f} | {fit.theta[0]:.4f} | {fit.theta[1]:.3f} | "
            f"{fit.theta[1] ** 2 / R:.2f} | {m:.3f} |"
        )
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m aqf.experiments.noise", description=__doc__.split("\n")[0])
    ap.add_argument("--replications", type=int, default=100)
    ap.add_argument("--first-seed", type=int, default=0)
    ap.add_argument("--scenario", nargs="+", default=["table1", "probe"], choices=sorted(SCENARIOS))
    ap.add_argument("--formulation", nargs="+", default=list(FORMULATIONS), choices=FORMULATIONS)
    ap.add_argument("--weight", type=float, default=1.0, help="weight of the innovation condition in aqf3c")
    ap.add_argument("--profile-seed", type=int, default=None, help="print the profile of J over R for this seed")
    ap.add_argument("--jobs", type=int, default=min(os.cpu_count() or 1, 8))
    a = ap.parse_args(argv)
    cmd = "python -m aqf.experiments.noise " + " ".join(sys.argv[1:] if argv is None else argv)
    if a.profile_seed is not None:
        for sc in a.scenario:
            print(f"`{cmd}` scenario {sc}, seed {a.profile_seed}\n")
            print(profile_table(sc, a.profile_seed) + "\n")
        return 0
    seeds = range(a.first_seed, a.first_seed + a.replications)
    keys = [(sc, f) for sc in a.scenario for f in a.formulation]
    tasks = [(sc, f, s, a.weight) for sc, f in keys for s in seeds]
    t0 = time.perf_counter()
    rows = run_tasks(run_one, tasks, a.jobs)
    print(f"`{cmd}`  (wall {time.perf_counter() - t0:.0f} s, {a.jobs} processes)\n")
    print("| scenario | formulation | n | median theta err | p90 | median R err | p90 R err | "
          "median (lambda, sigma, R) | LB p > 0.05 | ms/fit | passes |")
    print("|" + "---|" * 11)
    k = len(seeds)
    for i, (sc, f) in enumerate(keys):
        s = summarise(rows[i * k : (i + 1) * k])
        tm = s["theta_median"]
        print(f"| {sc} | {f} | {s['n']} | {s['median']:.3f} | {s['p90']:.3f} | {s['R_median']:.3f} | "
              f"{s['R_p90']:.3f} | ({tm[0]:.4f}, {tm[1]:.3f}, {tm[2]:.3g}) | {s['white05']:.2f} | "
              f"{s['time_ms']:.1f} | {s['nfev']:.1f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
