"""Monte Carlo of the per-day answers: a week with a step in the daily mean, and a steady week.

For seeds k = 0..R-1: simulate 7 days (N = 2016, tau = 5 min) with
``aqf.simulate(aqf.Drcm4(u_star=36.0), (0.01, 0.3), 2016, seed=k)``; in the "step"
scenario add +0.3 C to every sample from day 4 on (u* = 36.0 on days 1-3, 36.3 on days
4-7). Fit ``aqf.Drcm(drift=True)`` (theta = (lambda, sigma, drift)) by ``--method``, then
``aqf.estimate(..., smooth=True, start=2026-03-01 00:00 UTC, tau=5)`` and read
``est.days``: the per-day mean error against the day's u* (RMS over the 7 days and the
seeds), the change from day 3 to day 4 and whether its 95 % interval (+-1.96 std)
excludes 0, and the estimated drift (C per day). ``--constant-mean`` also fits the
4dDRCM (constant daily mean) for comparison.

Usage::

    python -m aqf.experiments.days --replications 100 [--method mle|aqf] [--markdown]
"""

from __future__ import annotations

import argparse
import sys
from datetime import datetime, timezone

import numpy as np

THETA_TRUE = (0.01, 0.3)
U_STAR = 36.0
STEP = 0.3
N_DAY = 288
DAYS = 7
START = datetime(2026, 3, 1, tzinfo=timezone.utc)


def simulate_week(seed: int, scenario: str) -> tuple[np.ndarray, np.ndarray]:
    """(z, the per-day u*) of one seeded week; "step": u* + STEP from day 4 on, else steady."""
    import aqf

    z = aqf.simulate(aqf.Drcm4(u_star=U_STAR), THETA_TRUE, DAYS * N_DAY, seed=seed)
    truth = np.full(DAYS, U_STAR)
    if scenario == "step":
        z[3 * N_DAY :] += STEP
        truth[3:] += STEP
    return z, truth


def run_one(seed: int, scenario: str, method: str, drift: bool) -> dict:
    import aqf

    z, truth = simulate_week(seed, scenario)
    model = aqf.Drcm(drift=drift)
    fit = aqf.identify(model, z, method=method)
    est = aqf.estimate(model, fit.theta, z, START, smooth=True, tau=5.0)
    means = np.array([r.daily_mean for r in est.days])
    day4 = est.days[3]
    return {
        "sq": float(np.sum((means - truth) ** 2)),
        "detected": bool(abs(day4.change) > 1.96 * day4.change_std),
        "change": float(day4.change),
        "drift": float(fit.theta[-1]) if drift else 0.0,
        "converged": bool(fit.converged),
    }


def summarise(rows: list[dict]) -> dict:
    return {
        "rms": float(np.sqrt(sum(r["sq"] for r in rows) / (DAYS * len(rows)))),
        "detected": float(np.mean([r["detected"] for r in rows])),
        "change": float(np.median([r["change"] for r in rows])),
        "drift_median": float(np.median([r["drift"] for r in rows])),
        "drift_p90": float(np.quantile([r["drift"] for r in rows], 0.9)),
        "converged": int(sum(r["converged"] for r in rows)),
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m aqf.experiments.days", description=__doc__.split("\n")[0])
    ap.add_argument("--replications", type=int, default=100)
    ap.add_argument("--method", nargs="+", default=["mle"], choices=["mle", "aqf"])
    ap.add_argument("--constant-mean", action="store_true", help="also the 4dDRCM (no drift)")
    ap.add_argument("--markdown", action="store_true")
    args = ap.parse_args(argv)
    header = ["scenario", "model", "method", "n", "per-day mean RMS (C)", "day 3->4 change (median)",
              "step detected", "drift median (C/day)", "drift p90", "converged"]  # fmt: skip
    print("| " + " | ".join(header) + " |" if args.markdown else "  ".join(header))
    if args.markdown:
        print("|" + "---|" * len(header))
    variants = [True] + ([False] if args.constant_mean else [])
    for scenario in ("step", "constant"):
        for method in args.method:
            for drift in variants:
                s = summarise([run_one(k, scenario, method, drift) for k in range(args.replications)])
                cells = [scenario, "Drcm(drift=True)" if drift else "Drcm4", method, str(args.replications),
                         f"{s['rms']:.4f}", f"{s['change']:+.3f}", f"{s['detected']:.2f}" if drift else "-",
                         f"{s['drift_median']:.4f}" if drift else "-", f"{s['drift_p90']:.4f}" if drift else "-",
                         str(s["converged"])]  # fmt: skip
                print("| " + " | ".join(cells) + " |" if args.markdown else "  ".join(cells))
    return 0


if __name__ == "__main__":
    sys.exit(main())
