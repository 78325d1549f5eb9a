"""Monte Carlo of the model choice by BIC with a step candidate: step weeks and steady weeks.

The seeded weeks of :mod:`aqf.experiments.days` ("step": u* + 0.3 C from day 4 on;
"steady") compared by ``aqf.compare`` over ``aqf.Drcm(harmonics=K)``, K = 1, 2, 3, the
drifting mean ``aqf.Drcm(drift=True)`` and ``aqf.WithSteps(aqf.Drcm4(), start)`` (one step
at the midnight of the largest likelihood ratio), all by MLE and the BIC of the exact
likelihood. Per scenario: how often each candidate is chosen, how often the step
candidate's step is at the true midnight (days 3 -> 4) when it is chosen, and how often the
chosen model's Ljung-Box p-value exceeds 0.05.

Usage::

    python -m aqf.experiments.step_choice --seeds 4000 4100 --jobs 2 [--markdown]
"""

from __future__ import annotations

import argparse
import sys
from datetime import date


from .days import START, simulate_week
from ._runs import rate, run_tasks

NAMES = ("K=1", "K=2", "K=3", "drift", "step")
#: The first day at the new level in the step weeks.
STEP_DATE = date(2026, 3, 4)


def run_one(seed: int, scenario: str) -> dict:
    import aqf

    z, _ = simulate_week(seed, scenario)
    models = [aqf.Drcm(harmonics=K) for K in (1, 2, 3)] + [aqf.Drcm(drift=True), aqf.WithSteps(aqf.Drcm4(), START)]
    cmp = aqf.compare(models, z)
    steps = cmp.candidates[-1].steps
    return {"chosen": NAMES[cmp.best], "white": cmp.chosen.whiteness_p > 0.05,
            "at_true": bool(steps and steps[0].date == STEP_DATE)}  # fmt: skip


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m aqf.experiments.step_choice", description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, nargs=2, default=[4000, 4100], metavar=("FIRST", "STOP"))
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--markdown", action="store_true")
    args = ap.parse_args(argv)
    seeds = range(*args.seeds)
    scenarios = ("step", "steady")
    rows = run_tasks(run_one, [(s, sc) for sc in scenarios for s in seeds], args.jobs, chunksize=2)
    header = ["series", "n"] + [f"chosen {n}" for n in NAMES] + ["step chosen and at the true midnight",
                                                                 "chosen Ljung-Box p > 0.05"]  # fmt: skip
    print("| " + " | ".join(header) + " |\n|" + "---|" * len(header) if args.markdown else "  ".join(header))
    for i, scenario in enumerate(scenarios):
        group = rows[i * len(seeds) : (i + 1) * len(seeds)]
        cells = [scenario, str(len(group))] + [rate([g["chosen"] == n for g in group]) for n in NAMES]
        cells += [rate([g["chosen"] == "step" and g["at_true"] for g in group]), rate([g["white"] for g in group])]
        print("| " + " | ".join(cells) + " |" if args.markdown else "  ".join(cells), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
