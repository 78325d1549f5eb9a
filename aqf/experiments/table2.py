"""Monte Carlo of the Table-1 experiment (docs/method.md section 12) over seeded replications.

For each seed k: simulate N = 576 samples (two days, tau = 5 min) with
``aqf.simulate(aqf.Drcm4(u_star=36.0), (0.01, 0.3), 576, seed=k, return_states=True)``,
identify theta on day 1 (z[:288]) from theta0 = (1e-4, 1e-4), then run the filter with
theta_hat over BOTH days (one pass, the prior rule applied to the whole series) and read
day 2 (z[288:]): the filtered daily mean x4[t|t] against u* = 36, the filtered curve
H x[t|t] and the circadian wave x1 + x2 against the noise-free truth.

Why both days: the filter's day-2 estimates then use day 1 as their past, which is what a
user who filters a long recording gets; a restart on day 2 alone would re-spend the
transient of the prior on day 2 (``--day2 restart`` measures that variant).

The measurement noise: ``--R`` is the true R of the simulation (default the paper's
0.125^2), ``--round`` rounds the simulated values to a grid (0.01 for a clinical probe),
and ``--noise`` says how each fit treats R: "known" (the true R), "estimate"
(``aqf.Drcm4(R="estimate")``, theta = (lambda, sigma, R)) or "paper" (R fixed at
0.125^2 whatever the truth). With R estimated a second table reports R_hat and the
whiteness of the day-1 innovations.

Usage::

    python -m aqf.experiments.table2 --replications 100
    python -m aqf.experiments.table2 --replications 100 --prior auto paper diffuse --method aqf mle
    python -m aqf.experiments.table2 --replications 20 --method aqf --optimizer lbfgsb --search none
    python -m aqf.experiments.table2 --replications 100 --prior auto --noise known estimate
    python -m aqf.experiments.table2 --replications 100 --prior auto --R 0.0004 --round 0.01 --noise known estimate paper

Prints one row per (method, optimizer, prior, search) and a standard-error calibration
table; ``--markdown`` prints the tables as Markdown; ``--fig docs/fig1.png`` writes the
Fig.-1 plot for ``--fig-seed`` (default 0).
"""

from __future__ import annotations

import argparse
import itertools
import os
import sys
import time
from dataclasses import dataclass

import numpy as np

from ..options import DEFAULT_OPTIMIZER

THETA_TRUE = np.array([0.01, 0.3])
U_STAR = 36.0
N_DAY = 288
THETA0 = (1e-4, 1e-4)
R_PAPER = 0.125**2
NOISE = ("known", "estimate", "paper")


@dataclass
class Config:
    method: str
    prior: str
    optimizer: str | None = None
    search: str | None = "grid"
    burn_in: int = 0
    day2: str = "both"
    theta_true: tuple = (0.01, 0.3)
    u_star: float = U_STAR
    phase_hours: float = 0.0
    missing: float = 0.0
    noise: str = "known"
    R_true: float = R_PAPER
    round_to: float | None = None

    def label(self) -> str:
        opt = self.optimizer or DEFAULT_OPTIMIZER[self.method]
        s = self.search or "none"
        extra = f" burn_in={self.burn_in}" if self.burn_in else ""
        extra += " day2=restart" if self.day2 == "restart" else ""
        extra += f" R={self.noise}" if self.noise != "known" else ""
        return f"{self.method:4s} {opt:13s} {self.prior:8s} {s:5s}{extra}"

    def fit_R(self):
        """The R of the fitted model: the truth, "estimate", or the paper's value."""
        return {"known": self.R_true, "estimate": "estimate", "paper": R_PAPER}[self.noise]


def make_model(prior: str, u_star: float = U_STAR, R=R_PAPER):
    import aqf

    if prior == "paper":
        return aqf.Drcm4(u_star=u_star, prior="paper", R=R)
    return aqf.Drcm4(prior=prior, R=R)


def initial_state(u_star: float, phase_hours: float) -> np.ndarray:
    """x0 of eq. 5 with the circadian pair advanced by ``phase_hours`` (0: eq. 5 itself)."""
    a = 2.0 * np.pi * phase_hours / 24.0
    c, s = np.cos(a), np.sin(a)
    x12 = np.array([[c, -s], [s, c]]) @ np.array([0.5, -0.5])
    return np.array([x12[0], x12[1], 0.0, u_star])


def _single_threaded_blas() -> None:
    """Tiny linear algebra per sample: multi-threaded BLAS only contends (measured 70x slower
    estimate() with two worker processes on two cores)."""
    try:
        from threadpoolctl import threadpool_limits

        threadpool_limits(1)
    except ImportError:  # pragma: no cover
        pass


def run_tasks(fn, tasks: list, jobs: int) -> list:
    """``[fn(t) for t in tasks]``, in ``jobs`` forked processes with single-threaded BLAS."""
    _single_threaded_blas()
    if jobs <= 1:
        return [fn(t) for t in tasks]
    import multiprocessing as mp

    with mp.get_context("fork").Pool(jobs, initializer=_single_threaded_blas) as pool:
        return pool.map(fn, tasks, chunksize=1)


def run_one(args) -> dict:
    """One replication: identify on day 1, estimate on day 2."""
    import aqf

    cfg, seed = args
    theta_true = np.asarray(cfg.theta_true, dtype=float)
    x0 = initial_state(cfg.u_star, cfg.phase_hours)
    z, x = aqf.simulate(
        aqf.Drcm4(u_star=cfg.u_star, R=cfg.R_true), theta_true, 2 * N_DAY, seed=seed, x0=x0, return_states=True
    )
    if cfg.round_to:
        z = np.round(z / cfg.round_to) * cfg.round_to
    if cfg.missing > 0:
        # gaps: a fraction of the samples in runs of 1..12 (up to an hour), own seeded stream
        rng = np.random.default_rng(10**6 + seed)
        z = z.copy()
        while np.isnan(z).mean() < cfg.missing:
            start = int(rng.integers(0, z.size))
            z[start : start + int(rng.integers(1, 13))] = np.nan
    model = make_model(cfg.prior, cfg.u_star, cfg.fit_R())
    t0 = time.perf_counter()
    fit = aqf.identify(
        model, z[:N_DAY], None if cfg.noise == "estimate" else THETA0, method=cfg.method, optimizer=cfg.optimizer,
        search=cfg.search, burn_in=cfg.burn_in,
    )
    elapsed = time.perf_counter() - t0
    if cfg.day2 == "restart":
        est = aqf.estimate(model, fit.theta, z[N_DAY:])
        sl = slice(0, N_DAY)
    else:
        est = aqf.estimate(model, fit.theta, z)
        sl = slice(N_DAY, 2 * N_DAY)
    truth_curve = x[N_DAY:].sum(axis=1)
    truth_circ = x[N_DAY:, 0] + x[N_DAY:, 1]
    dm = np.asarray(est.daily_mean)[sl] - cfg.u_star
    dm_std = np.asarray(est.daily_mean_std)[sl]
    R_hat = float(fit.theta[2]) if cfg.noise == "estimate" else float(cfg.fit_R())
    white_day1 = aqf.estimate(model, fit.theta, z[:N_DAY]).whiteness.p_value
    return {
        "seed": seed,
        "theta": fit.theta[:2],
        "se": fit.std_errors[:2],
        "theta_true": theta_true,
        "relerr": float(np.linalg.norm(fit.theta[:2] - theta_true) / np.linalg.norm(theta_true)),
        "R_hat": R_hat,
        "R_se": float(fit.std_errors[2]) if cfg.noise == "estimate" else np.nan,
        "R_on_bound": bool(cfg.noise == "estimate" and fit.on_bound[2]),
        "white_p": float(white_day1),
        "codes": [w.code for w in fit.warnings],
        "on_bound": any(fit.on_bound),
        "converged": bool(fit.converged),
        "dm_mean": float(np.mean(dm)),
        "dm_rms": float(np.sqrt(np.mean(dm**2))),
        "dm_end": float(dm[-1]),
        "dm_cover": float(np.mean(np.abs(dm) <= 1.96 * dm_std)),
        "curve_rms": float(np.sqrt(np.mean((np.asarray(est.curve)[sl] - truth_curve) ** 2))),
        "circ_rms": float(np.sqrt(np.mean((np.asarray(est.circadian)[sl] - truth_circ) ** 2))),
        "time": elapsed,
        "nfev": fit.n_evaluations,
        "nsearch": fit.n_search_evaluations,
        "objective": fit.objective,
    }


def summarise(rows: list[dict]) -> dict:
    r = np.array([x["relerr"] for x in rows])
    th = np.array([x["theta"] for x in rows])
    se = np.array([x["se"] for x in rows])
    dm_mean = np.array([x["dm_mean"] for x in rows])
    return {
        "n": len(rows),
        "median": float(np.median(r)),
        "mean": float(np.mean(r)),
        "p90": float(np.quantile(r, 0.9)),
        "on_bound": int(sum(x["on_bound"] for x in rows)),
        "not_converged": int(sum(not x["converged"] for x in rows)),
        "dm_mean": float(np.mean(dm_mean)),
        "dm_rms": float(np.sqrt(np.mean([x["dm_rms"] ** 2 for x in rows]))),
        "dm_cover": float(np.mean([x["dm_cover"] for x in rows])),
        "curve_rms": float(np.sqrt(np.mean([x["curve_rms"] ** 2 for x in rows]))),
        "circ_rms": float(np.sqrt(np.mean([x["circ_rms"] ** 2 for x in rows]))),
        "time_ms": 1e3 * float(np.median([x["time"] for x in rows])),
        "nfev": float(np.mean([x["nfev"] for x in rows])),
        "nsearch": float(np.mean([x["nsearch"] for x in rows])),
        "theta_median": np.median(th, axis=0),
        "theta_sd": np.std(th, axis=0, ddof=1) if len(rows) > 1 else np.full(2, np.nan),
        "theta_sd_robust": 1.4826 * np.median(np.abs(th - np.median(th, axis=0)), axis=0),
        "se_median": np.nanmedian(se, axis=0),
        "se_mean": np.nanmean(np.where(np.isfinite(se), se, np.nan), axis=0),
        "coverage": np.nanmean(np.abs(th - rows[0]["theta_true"]) <= 1.96 * se, axis=0),
    }


def summarise_noise(rows: list[dict], R_true: float) -> dict:
    """R_hat and the whiteness of the day-1 innovations over the replications."""
    R = np.array([x["R_hat"] for x in rows])
    err = np.abs(R / R_true - 1.0)
    se = np.array([x["R_se"] for x in rows])
    return {
        "R_median": float(np.median(R)),
        "R_err_median": float(np.median(err)),
        "R_err_p90": float(np.quantile(err, 0.9)),
        "R_on_bound": int(sum(x["R_on_bound"] for x in rows)),
        "R_coverage": float(np.mean(np.abs(R - R_true) <= 1.96 * se)) if np.all(np.isfinite(se)) else np.nan,
        "white05": float(np.mean([x["white_p"] > 0.05 for x in rows])),
        "not_white": int(sum("innovations_not_white" in x["codes"] for x in rows)),
    }


def noise_table(results: list[tuple[Config, dict, dict]]) -> str:
    out = [
        "| method | prior | R | true R | median theta err | median R_hat | median abs(R_hat/R - 1) | p90 | "
        "R on its floor | 95% coverage of R | day-1 LB p > 0.05 | innovations_not_white warnings |",
        "|" + "---|" * 12,
    ]
    for cfg, s, ns in results:
        cover = "-" if not np.isfinite(ns["R_coverage"]) else f"{ns['R_coverage']:.2f}"
        out.append(
            f"| {cfg.method} | {cfg.prior} | {cfg.noise} | {cfg.R_true:.3g} | {s['median']:.3f} | {ns['R_median']:.3g} | "
            f"{ns['R_err_median']:.3f} | {ns['R_err_p90']:.3f} | {ns['R_on_bound']} | {cover} | {ns['white05']:.2f} | "
            f"{ns['not_white']} |"
        )
    return "\n".join(out)


HEAD = (
    "method optimizer     prior    search |   n | median   mean    p90 | bound nonconv | "
    "dm2 mean  dm2 RMS cover | curve RMS circ RMS | ms/fit  evals (search)"
)


def format_row(cfg: Config, s: dict) -> str:
    return (
        f"{cfg.label():36s}| {s['n']:3d} | {s['median']:6.3f} {s['mean']:6.3f} {s['p90']:6.3f} | "
        f"{s['on_bound']:5d} {s['not_converged']:7d} | {s['dm_mean']:+8.4f} {s['dm_rms']:8.4f} {s['dm_cover']:5.2f} | "
        f"{s['curve_rms']:9.4f} {s['circ_rms']:8.4f} | {s['time_ms']:6.1f} {s['nfev']:6.1f} ({s['nsearch']:4.1f})"
    )


def noise_tag(cfg: Config) -> str:
    return f", R {cfg.noise}" if cfg.noise != "known" else ""


def markdown_tables(results: list[tuple[Config, dict]]) -> str:
    out = [
        "| method | optimizer | prior | search | n | median | mean | p90 | on bound | not conv. | "
        "day-2 mean err (C) | day-2 RMS (C) | day-2 mean 95% cover | curve RMS (C) | circadian RMS (C) | ms/fit | "
        "evals (search) |",
        "|" + "---|" * 17,
    ]
    for cfg, s in results:
        opt = cfg.optimizer or DEFAULT_OPTIMIZER[cfg.method]
        search = (cfg.search or "none") + (f", burn_in={cfg.burn_in}" if cfg.burn_in else "")
        search += ", day-2 restart" if cfg.day2 == "restart" else ""
        search += noise_tag(cfg)
        out.append(
            f"| {cfg.method} | {opt} | {cfg.prior} | {search} | {s['n']} | {s['median']:.3f} | {s['mean']:.3f} | "
            f"{s['p90']:.3f} | {s['on_bound']} | {s['not_converged']} | {s['dm_mean']:+.4f} | {s['dm_rms']:.4f} | "
            f"{s['dm_cover']:.2f} | {s['curve_rms']:.4f} | {s['circ_rms']:.4f} | {s['time_ms']:.1f} | {s['nfev']:.1f} ({s['nsearch']:.1f}) |"
        )
    out += [
        "",
        "| method | optimizer | prior | search | median lambda | median sigma | SD lambda (robust) | SD sigma (robust) | "
        "median SE lambda | median SE sigma | 95% coverage lambda | 95% coverage sigma |",
        "|" + "---|" * 12,
    ]
    for cfg, s in results:
        opt = cfg.optimizer or DEFAULT_OPTIMIZER[cfg.method]
        out.append(
            f"| {cfg.method} | {opt} | {cfg.prior} | {cfg.search or 'none'}{noise_tag(cfg)} | {s['theta_median'][0]:.4f} | "
            f"{s['theta_median'][1]:.3f} | {s['theta_sd'][0]:.4f} ({s['theta_sd_robust'][0]:.4f}) | "
            f"{s['theta_sd'][1]:.3f} ({s['theta_sd_robust'][1]:.3f}) | {s['se_median'][0]:.4f} | "
            f"{s['se_median'][1]:.3f} | {s['coverage'][0]:.2f} | {s['coverage'][1]:.2f} |"
        )
    return "\n".join(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m aqf.experiments.table2", description=__doc__.split("\n")[0])
    ap.add_argument("--replications", type=int, default=100)
    ap.add_argument("--first-seed", type=int, default=0)
    ap.add_argument("--prior", nargs="+", default=["auto", "paper", "diffuse"], choices=["auto", "paper", "diffuse"])
    ap.add_argument("--method", nargs="+", default=["aqf", "mle"], choices=["aqf", "mle"])
    ap.add_argument("--optimizer", default=None, help="one optimizer for every method (default: each method's own)")
    ap.add_argument("--search", default="grid", choices=["grid", "none"])
    ap.add_argument("--burn-in", type=int, default=0)
    ap.add_argument("--day2", default="both", choices=["both", "restart"])
    ap.add_argument("--theta", nargs=2, type=float, default=[0.01, 0.3], metavar=("LAMBDA", "SIGMA"),
                    help="true theta (default the paper's 0.01 0.3)")
    ap.add_argument("--u-star", type=float, default=U_STAR, help="true daily mean (default 36)")
    ap.add_argument("--phase-hours", type=float, default=0.0,
                    help="advance the circadian phase of x0 by this many hours (the paper prior does not know it)")
    ap.add_argument("--missing", type=float, default=0.0, help="fraction of samples removed in gaps of 5-60 min")
    ap.add_argument("--R", type=float, default=R_PAPER, help="true measurement noise variance (default 0.125^2)")
    ap.add_argument("--round", type=float, default=None, help="round the simulated values to this grid (C)")
    ap.add_argument("--noise", nargs="+", default=["known"], choices=NOISE,
                    help="R of the fit: the truth, estimated, or the paper's 0.125^2 (default known)")
    ap.add_argument("--jobs", type=int, default=min(os.cpu_count() or 1, 8))
    ap.add_argument("--markdown", action="store_true")
    ap.add_argument("--fig", default=None, help="write the Fig.-1 plot for --fig-seed to this path")
    ap.add_argument("--fig-seed", type=int, default=0)
    ap.add_argument("--save", default=None, help="write the per-replication rows to this .npz")
    a = ap.parse_args(argv)

    seeds = list(range(a.first_seed, a.first_seed + a.replications))
    search = None if a.search == "none" else a.search
    configs = [
        Config(method=m, prior=p, optimizer=a.optimizer, search=search, burn_in=a.burn_in, day2=a.day2,
               theta_true=tuple(a.theta), u_star=a.u_star, phase_hours=a.phase_hours, missing=a.missing,
               noise=nz, R_true=a.R, round_to=a.round)
        for nz, m, p in itertools.product(a.noise, a.method, a.prior)
    ]
    tasks = [(c, s) for c in configs for s in seeds]
    t_start = time.perf_counter()
    rows = run_tasks(run_one, tasks, a.jobs)
    wall = time.perf_counter() - t_start
    results, noise_results = [], []
    for i, c in enumerate(configs):
        part = rows[i * len(seeds) : (i + 1) * len(seeds)]
        results.append((c, summarise(part)))
        noise_results.append((c, results[-1][1], summarise_noise(part, a.R)))
    show_noise = a.noise != ["known"] or a.R != R_PAPER or a.round is not None
    cmd = "python -m aqf.experiments.table2 " + " ".join(sys.argv[1:] if argv is None else argv)
    if a.markdown:
        print(f"`{cmd}`  (wall {wall:.0f} s, {a.jobs} processes)\n")
        print(markdown_tables(results))
        if show_noise:
            print("\n" + noise_table(noise_results))
    else:
        print(f"{cmd}   (wall {wall:.0f} s, {a.jobs} processes; relative error |theta_hat - theta|/|theta|)")
        print(HEAD)
        for c, s in results:
            print(format_row(c, s))
        print("\nstandard errors: method prior | median theta | SD theta (robust SD) | median SE | 95% coverage")
        for c, s in results:
            print(
                f"{c.label():36s}| {np.array2string(s['theta_median'], precision=4)} | "
                f"{np.array2string(s['theta_sd'], precision=4)} ({np.array2string(s['theta_sd_robust'], precision=4)}) | "
                f"{np.array2string(s['se_median'], precision=4)} | {np.array2string(s['coverage'], precision=2)}"
            )
        if show_noise:
            print("\n" + noise_table(noise_results))
    if a.save:
        np.savez(a.save, rows=np.array(rows, dtype=object), labels=np.array([c.label() for c in configs]))
    if a.fig:
        from .fig1 import write_fig1

        write_fig1(a.fig, seed=a.fig_seed, prior=a.prior[0])
        print(f"\nwrote {a.fig} (seed {a.fig_seed}, prior {a.prior[0]})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
