"""Monte Carlo of the fixed-interval smoother on the Table-1 simulation.

For seeds k = 0..R-1: simulate two days (N = 576, tau = 5 min) with
``aqf.simulate(aqf.Drcm4(u_star=36.0), (0.01, 0.3), 576, seed=k)``, run
``aqf.estimate(aqf.Drcm4(), theta, z, smooth=True)`` (prior "auto") at the true theta
(and, with ``--fit``, at theta_hat of an AQF fit on both days), and compare the daily mean
over day 1 with u* = 36: RMS error of the filtered x4[t|t] and of the smoothed x4[t|N]
(pooled over the 288 day-1 samples and the seeds), and how often their 95 % intervals
(+-1.96 std) cover u*.

Usage::

    python -m aqf.experiments.smoothing --replications 100 [--fit] [--markdown]
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

THETA_TRUE = (0.01, 0.3)
U_STAR = 36.0
N_DAY = 288


def run_one(seed: int, fit: bool) -> dict:
    import aqf

    z = aqf.simulate(aqf.Drcm4(u_star=U_STAR), THETA_TRUE, 2 * N_DAY, seed=seed)
    model = aqf.Drcm4()
    theta = aqf.identify(model, z).theta if fit else np.asarray(THETA_TRUE)
    est = aqf.estimate(model, theta, z, smooth=True)
    day1 = slice(0, N_DAY)
    out = {}
    for name, mean, std in (
        ("filtered", est.daily_mean, est.daily_mean_std),
        ("smoothed", est.smoothed_daily_mean, est.smoothed_daily_mean_std),
    ):
        err = mean[day1] - U_STAR
        out[name + "_sq"] = float(np.sum(err**2))
        out[name + "_cover"] = float(np.mean(np.abs(err) <= 1.96 * std[day1]))
    return out


def summarise(rows: list[dict]) -> dict:
    n = len(rows) * N_DAY
    res = {}
    for name in ("filtered", "smoothed"):
        res[name + "_rms"] = float(np.sqrt(sum(r[name + "_sq"] for r in rows) / n))
        res[name + "_cover"] = float(np.mean([r[name + "_cover"] for r in rows]))
    res["ratio"] = res["smoothed_rms"] / res["filtered_rms"]
    return res


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m aqf.experiments.smoothing", description=__doc__.split("\n")[0])
    ap.add_argument("--replications", type=int, default=100)
    ap.add_argument("--fit", action="store_true", help="also at theta_hat of an AQF fit on both days")
    ap.add_argument("--markdown", action="store_true")
    args = ap.parse_args(argv)
    cases = [("true theta", False)] + ([("AQF theta_hat", True)] if args.fit else [])
    header = "| theta | n | day-1 RMS filtered (C) | day-1 RMS smoothed (C) | ratio | 95 % cover filtered | 95 % cover smoothed |"
    print(header if args.markdown else header.replace("|", " "))
    if args.markdown:
        print("|---|---|---|---|---|---|---|")
    for label, fit in cases:
        s = summarise([run_one(k, fit) for k in range(args.replications)])
        cells = [label, str(args.replications), f"{s['filtered_rms']:.4f}", f"{s['smoothed_rms']:.4f}",
                 f"{s['ratio']:.3f}", f"{s['filtered_cover']:.3f}", f"{s['smoothed_cover']:.3f}"]  # fmt: skip
        print("| " + " | ".join(cells) + " |" if args.markdown else "  ".join(cells))
    return 0


if __name__ == "__main__":
    sys.exit(main())
