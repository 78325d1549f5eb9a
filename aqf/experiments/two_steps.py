"""Monte Carlo of the step scan's forward selection: fourteen days with two steps, and steady ones.

For seeds k = FIRST..STOP-1: 14 days of ``aqf.simulate(aqf.Drcm4(u_star=36.0), (0.01, 0.3),
4032, seed=k)`` (tau = 5 min); "two steps": +0.3 C from day 5 on and -0.3 C from day 10 on
(u* = 36.0 on days 1-4 and 10-14, 36.3 on days 5-9); "steady": u* = 36 throughout. Each
answered by ``aqf.steps.scan_fits(aqf.Drcm4(), z, start=2026-03-01 00:00 UTC)`` decided at the
default 5 % false-step rate with ``max_steps`` = 1, 2 and 3 (:func:`aqf.steps.decide`).

Per scenario and max_steps: the per-day mean RMS against the day's u*, "both detected"
(the changes into day 5 and into day 10 both have 95 % intervals that exclude 0), "one
detected" (exactly one of them), "false step" (some other day-to-day change's interval
excludes 0), the mean number of steps.

Usage::

    python -m aqf.experiments.two_steps --seeds 3000 3100 --jobs 2 [--markdown]
"""

from __future__ import annotations

import argparse
import math
import sys

import numpy as np

from .days import N_DAY, START, STEP, THETA_TRUE, U_STAR
from ._runs import rate, run_tasks

DAYS = 14
#: The 0-based first days of the two new levels (day 5 and day 10).
STEP_DAYS = (4, 9)
MAX_STEPS = (1, 2, 3)
Z95 = 1.959963984540054


def simulate_fortnight(seed: int, scenario: str) -> tuple[np.ndarray, np.ndarray]:
    """(z, the per-day u*) of one seeded fortnight; "two steps": +STEP from day 5, back from day 10."""
    import aqf

    z = aqf.simulate(aqf.Drcm4(u_star=U_STAR), THETA_TRUE, DAYS * N_DAY, seed=seed)
    truth = np.full(DAYS, U_STAR)
    if scenario == "two steps":
        lo, hi = STEP_DAYS
        z[lo * N_DAY : hi * N_DAY] += STEP
        truth[lo:hi] += STEP
    return z, truth


def run_one(seed: int, scenario: str) -> dict:
    import aqf

    z, truth = simulate_fortnight(seed, scenario)
    fits = aqf.steps.scan_fits(aqf.Drcm4(), z, start=START)
    out = {}
    for max_steps in MAX_STEPS:
        scan = aqf.steps.decide(fits, max_steps=max_steps)
        means = np.array([r.daily_mean for r in scan.days])
        excludes = {d for d, r in enumerate(scan.days) if r.change is not None and abs(r.change) > Z95 * r.change_std}
        true_days = set(STEP_DAYS) if scenario == "two steps" else set()
        out[max_steps] = {"sq": float(np.sum((means - truth) ** 2)), "hits": len(excludes & true_days),
                          "false": bool(excludes - true_days), "n_steps": len(scan.steps)}  # fmt: skip
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m aqf.experiments.two_steps", description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, nargs=2, default=[3000, 3100], metavar=("FIRST", "STOP"))
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--markdown", action="store_true")
    args = ap.parse_args(argv)
    seeds = range(*args.seeds)
    scenarios = ("two steps", "steady")
    rows = run_tasks(run_one, [(s, sc) for sc in scenarios for s in seeds], args.jobs)
    header = ["series", "max_steps", "n", "per-day RMS (C)", "both detected", "one detected", "false step",
              "steps (mean)"]  # fmt: skip
    print("| " + " | ".join(header) + " |\n|" + "---|" * len(header) if args.markdown else "  ".join(header))
    for i, scenario in enumerate(scenarios):
        group = rows[i * len(seeds) : (i + 1) * len(seeds)]
        for m in MAX_STEPS:
            r = [g[m] for g in group]
            rms = math.sqrt(sum(x["sq"] for x in r) / (DAYS * len(r)))
            cells = [scenario, str(m), str(len(r)), f"{rms:.4f}",
                     "-" if scenario == "steady" else rate([x["hits"] == 2 for x in r]),
                     "-" if scenario == "steady" else rate([x["hits"] == 1 for x in r]),
                     rate([x["false"] for x in r]), f"{np.mean([x['n_steps'] for x in r]):.2f}"]  # fmt: skip
            print("| " + " | ".join(cells) + " |" if args.markdown else "  ".join(cells), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
