"""Monte Carlo of the model choice by BIC (aqf.compare) on data with one or two harmonics.

For seeds k = 0..R-1: simulate ``--days`` days (default 7, N = 288 per day, tau = 5 min) of ``aqf.Drcm(harmonics=2,
u_star=36.0)`` at theta = (0.01, 0.3) from x0 = [1/2, -1/2, 0, 36, a/2, a/2] (the first
harmonic of eq. 5 and a second harmonic of amplitude a: 0.3 C in the "two" scenario, 0
in the "one" scenario), run ``aqf.compare([aqf.Drcm(harmonics=K) for K in (1, 2, 3)]
(+ the drifting-mean variant with --drift), z)`` and count which K is chosen; report the
chosen fits' Ljung-Box p-values and the RMS of the smoothed wave against the true one for
K = 1 and K = 2.

Usage::

    python -m aqf.experiments.harmonics --replications 100 [--days 7] [--drift] [--markdown]
"""

from __future__ import annotations

import argparse
import sys
from collections import Counter

import numpy as np

THETA_TRUE = (0.01, 0.3)
U_STAR = 36.0
N_DAY = 288


def run_one(seed: int, amplitude2: float, drift: bool, days: int = 7) -> dict:
    import aqf

    sim = aqf.Drcm(harmonics=2, u_star=U_STAR)
    x0 = np.array([0.5, -0.5, 0.0, U_STAR, amplitude2 / 2, amplitude2 / 2])
    z, x = aqf.simulate(sim, THETA_TRUE, days * N_DAY, seed=seed, x0=x0, return_states=True)
    truth = x @ sim.readout.circadian
    models = [aqf.Drcm(harmonics=K) for K in (1, 2, 3)] + ([aqf.Drcm(harmonics=1, drift=True)] if drift else [])
    cmp = aqf.compare(models, z)
    rms = {}
    for c in cmp.candidates[:2]:
        est = aqf.estimate(c.model, c.fit.theta, z, smooth=True)
        rms[c.model.harmonics] = float(np.sqrt(np.mean((est.smoothed_circadian - truth) ** 2)))
    ch = cmp.chosen
    return {
        "label": f"K={ch.model.harmonics}" + (" drift" if ch.model.drift else ""),
        "white": ch.whiteness_p,
        "rms1": rms[1],
        "rms2": rms[2],
        "bic": [c.bic for c in cmp.candidates],
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m aqf.experiments.harmonics", description=__doc__.split("\n")[0])
    ap.add_argument("--replications", type=int, default=100)
    ap.add_argument("--days", type=int, default=7)
    ap.add_argument("--drift", action="store_true", help="also the drifting-mean variant (K = 1)")
    ap.add_argument("--markdown", action="store_true")
    args = ap.parse_args(argv)
    header = ["data", "days", "n", "chosen", "chosen Ljung-Box p > 0.05", "wave RMS K=1 (C)", "wave RMS K=2 (C)"]
    print("| " + " | ".join(header) + " |" if args.markdown else "  ".join(header))
    if args.markdown:
        print("|" + "---|" * len(header))
    for label, a2 in (("one harmonic", 0.0), ("second harmonic 0.3 C", 0.3)):
        rows = [run_one(k, a2, args.drift, args.days) for k in range(args.replications)]
        counts = Counter(r["label"] for r in rows)
        chosen = ", ".join(f"{k}: {v / len(rows):.2f}" for k, v in sorted(counts.items()))
        cells = [label, str(args.days), str(len(rows)), chosen, f"{np.mean([r['white'] > 0.05 for r in rows]):.2f}",
                 f"{np.sqrt(np.mean([r['rms1'] ** 2 for r in rows])):.4f}",
                 f"{np.sqrt(np.mean([r['rms2'] ** 2 for r in rows])):.4f}"]  # fmt: skip
        print("| " + " | ".join(cells) + " |" if args.markdown else "  ".join(cells))
    return 0


if __name__ == "__main__":
    sys.exit(main())
