"""Monte Carlo of the library's step scan (:func:`aqf.scan_steps`): the step week, steady weeks, other lengths.

The seeded weeks of :mod:`aqf.experiments.days` (7 days, tau = 5 min, theta = (0.01, 0.3),
u* + 0.3 C from day 4 on in the "step" scenario, u* = 36 throughout in the "steady" one,
seeds 0..R-1), and steady series of other lengths (``--lengths``, days; seeds from 2000
on, ``--length-replications`` each), each answered by
``aqf.scan_steps(aqf.Drcm4(), z, start=2026-03-01 00:00 UTC)`` at its default threshold
(``--refit all``: theta refitted at every midnight, the scan's former route)
(a 5 % family-wise false-step rate per series) and, for the weeks, at the other
``--rates`` as well (the same fits, :func:`aqf.steps.scan_fits`, decided at each rate by
:func:`aqf.steps.decide`, which is what ``scan_steps`` does). The CPU time is that of
the fits and the default decision (``--refit both``: the routes "best", "two best" (the
midnights of the two largest scores refitted) and "all" from the fits of "all", the CPU
that of "all" up to each route's default decision).

Per scenario: the per-day mean RMS against the day's u* (over days and seeds), the
coverage of the per-day 95 % intervals, "step detected" (the day 3 -> 4 change's 95 %
interval excludes 0), "false step" (some other day-to-day
change's interval excludes 0), the median threshold, the median number of steps, and the
CPU seconds per series (time.process_time of the worker).

Usage::

    python -m aqf.experiments.step_scan --replications 400 --lengths 2 3 14 --length-replications 200 --jobs 2 [--markdown]
    python -m aqf.experiments.step_scan --refit both --replications 300 --rates 0.05 --lengths 14 --length-replications 60 --jobs 2
"""

from __future__ import annotations

import argparse
import math
import sys
import time

import numpy as np

from .days import DAYS, N_DAY, START, STEP, THETA_TRUE, U_STAR, simulate_week
from ._runs import run_tasks

#: Seeds of the steady series of other lengths (disjoint from the weeks' 0..R-1).
LENGTH_SEED0 = 2000


def _series(seed: int, scenario: str, days: int) -> tuple[np.ndarray, np.ndarray]:
    import aqf

    if days == DAYS:
        return simulate_week(seed, scenario)
    return aqf.simulate(aqf.Drcm4(u_star=U_STAR), THETA_TRUE, days * N_DAY, seed=seed), np.full(days, U_STAR)


def _answer(scan, truth: np.ndarray, step_day: int | None) -> dict:
    """What one scan says against the truth (step_day: the 0-based first day of the new level)."""
    means = np.array([r.daily_mean for r in scan.days])
    stds = np.array([r.daily_mean_std for r in scan.days])
    excludes = [r.change is not None and abs(r.change) > 1.959963984540054 * r.change_std for r in scan.days]
    return {
        "sq": float(np.sum((means - truth) ** 2)), "days": len(truth),
        "covered": float(np.mean(np.abs(means - truth) <= 1.959963984540054 * stds)),
        "detected": bool(step_day is not None and excludes[step_day]),
        "false": bool(any(e for d, e in enumerate(excludes) if d != step_day)),
        "threshold": float(scan.threshold), "n_steps": len(scan.steps),
    }  # fmt: skip


def fewer_refits(fits, n: int = 1):
    """The fits of refits at the ``n`` midnights of the largest scores only (n = 1:
    ``refit="best"``), taken from those of ``refit="all"``: a midnight's refit depends on
    theta_0 and that midnight only, so these are that route's fits."""
    kept = [int(k) for k in np.argsort(-fits.scores)[:n]]
    statistics = np.full_like(fits.statistics, np.nan)
    statistics[kept] = fits.statistics[kept]
    return fits._replace(statistics=statistics, refits={k: fits.refits[k] for k in kept})


def run_one(seed: int, scenario: str, days: int, rates: tuple[float, ...], refit: str = "two best") -> dict:
    """The scan of one series at each false-step rate per route, and its CPU seconds at the
    first rate (for "both": of the route "all", whose fits give the route "best" too)."""
    import aqf

    z, truth = _series(seed, scenario, days)
    step_day = 3 if scenario == "step" else None
    t0 = time.process_time()
    fits = aqf.steps.scan_fits(aqf.Drcm4(), z, start=START, refit="all" if refit == "both" else refit)
    routes = {"all": fits, "best": fewer_refits(fits), "two best": fewer_refits(fits, 2)} if refit == "both" \
        else {refit: fits}
    out = {}
    for route, route_fits in routes.items():
        for i, rate in enumerate(rates):
            out[route, rate] = _answer(aqf.steps.decide(route_fits, rate), truth, step_day)
            if i == 0:
                out[route, rate]["cpu"] = time.process_time() - t0
    return out


def _cells(rows: list[dict], scenario: str) -> list[str]:
    rms = math.sqrt(sum(r["sq"] for r in rows) / sum(r["days"] for r in rows))
    detected = np.mean([r["detected"] for r in rows])
    k = len(rows)
    return [f"{rms:.4f}", f"{np.mean([r['covered'] for r in rows]):.2f}",
            "-" if scenario != "step" else f"{detected:.3f} ± {math.sqrt(detected * (1 - detected) / k):.3f}",
            f"{np.mean([r['false'] for r in rows]):.3f}", f"{np.median([r['threshold'] for r in rows]):.2f}",
            f"{np.median([r['n_steps'] for r in rows]):g}"]  # fmt: skip


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m aqf.experiments.step_scan", description=__doc__.split("\n")[0])
    ap.add_argument("--replications", type=int, default=100, help="step and steady weeks each")
    ap.add_argument("--lengths", type=int, nargs="*", default=[2, 3, 14], help="days of the other steady series")
    ap.add_argument("--length-replications", type=int, default=100)
    ap.add_argument("--rates", type=float, nargs="+", default=[0.05, 0.10, 0.20],
                    help="false-step rates of the weeks (the first, the default, also for the other lengths)")
    ap.add_argument("--refit", choices=["two best", "best", "all", "both"], default="two best",
                    help="theta refitted at the two best scores' midnights (the library's route), at the best "
                         "one's, at every midnight, or all three routes from the fits of the last")
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--markdown", action="store_true")
    args = ap.parse_args(argv)
    rates = tuple(args.rates)
    groups = [("step", DAYS, range(args.replications), rates), ("steady", DAYS, range(args.replications), rates)]
    groups += [("steady", d, range(LENGTH_SEED0, LENGTH_SEED0 + args.length_replications), rates[:1])
               for d in args.lengths]  # fmt: skip
    tasks = [(s, scenario, days, rs, args.refit) for scenario, days, seeds, rs in groups for s in seeds]
    results = iter(run_tasks(run_one, tasks, args.jobs))
    header = ["route", "series", "days", "candidate midnights", "false-step rate", "n", "per-day RMS (C)",
              "95 % coverage", "step detected", "false step", "threshold (median)", "steps (median)", "CPU s per series (mean)"]  # fmt: skip
    print("| " + " | ".join(header) + " |" if args.markdown else "  ".join(header))
    if args.markdown:
        print("|" + "---|" * len(header))
    routes = ["all", "best", "two best"] if args.refit == "both" else [args.refit]
    for scenario, days, seeds, rs in groups:
        rows = [next(results) for _ in seeds]
        for route in routes:
            cpu = np.mean([r[route, rs[0]]["cpu"] for r in rows])
            for rate in rs:
                cells = [route, scenario, str(days), str(days - 1), f"{rate:g}", str(len(rows))]
                cells += _cells([r[route, rate] for r in rows], scenario) + [f"{cpu:.2f}"]
                print("| " + " | ".join(cells) + " |" if args.markdown else "  ".join(cells), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
