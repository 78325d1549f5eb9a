"""Speed of aqf against statsmodels' state-space model, in one run on the same series.

    python -m benchmarks.run            # full table (about 1-2 minutes, plus latency probes)
    python -m benchmarks.run --quick    # fewer repetitions, 200 subject-days, no latency probes
    python -m benchmarks.run --executor local celery   # the service end to end (benchmarks/service.py)
    python -m benchmarks.run --check    # only the target lines; exit status 1 when one is missed

Prints one table (docs/performance.md quotes it). Every timing is the best of several
repetitions of a loop (wall clock, time.perf_counter), so a busy machine inflates both
sides of a ratio less than a single measurement would. Not a test; ``--check`` runs the
named ratio targets (:data:`CHECK_SUITES`, benchmarks/check.py) and fails when one is missed.
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
import tracemalloc
import warnings

import numpy as np

import aqf
from aqf import backend

from . import batch, speed
from .check import Settings, best_time, fmt_t, report
from .speed import SEED, SM_BOUNDS, THETA0, THETA_TRUE

#: The suites of target lines that --check runs (benchmarks/check.py): each measures its
#: ratios side by side in this process and returns them as Target lines.
CHECK_SUITES = (speed.targets, batch.targets)



# ---------------------------------------------------------------------------------------
# statsmodels peer: the same 4-state model, theta = (lambda, sigma) built in update()
# ---------------------------------------------------------------------------------------
def statsmodels_peer(problem):
    from statsmodels.tsa.statespace.mlemodel import MLEModel

    resolved = problem.model  # prior resolved on the series: explicit x0bar, Pi0
    tau, omega = resolved.tau, 2.0 * np.pi / resolved.period
    c, s = np.cos(omega * tau), np.sin(omega * tau)
    x0bar = np.array(resolved.x0bar, dtype=float)
    Pi0 = np.array(resolved.Pi0, dtype=float)
    stationary = bool(resolved.stationary_deviation)

    class Drcm4StateSpace(MLEModel):
        """4dDRCM (eq. 3-5): H = [1,1,1,1], Phi = rot(omega tau) + d + 1, Gamma = sigma sqrt(1-d^2) e3."""

        def __init__(self, endog):
            super().__init__(endog, k_states=4, k_posdef=1)
            self.ssm.loglikelihood_burn = 0
            self["design"] = np.ones((1, 4))
            self["obs_cov"] = np.array([[resolved.R]])
            self["state_cov"] = np.array([[resolved.Q]])
            self["transition"] = np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1.0, 0], [0, 0, 0, 1.0]])
            self["selection"] = np.zeros((4, 1))
            self.ssm.initialize_known(x0bar, Pi0)

        @property
        def param_names(self):
            return ["lambda", "sigma"]

        @property
        def start_params(self):
            return THETA_TRUE.copy()

        def update(self, params, **kwargs):
            params = super().update(params, **kwargs)
            lam, sig = params[0], params[1]
            d = np.exp(-lam * tau)
            self["transition", 2, 2] = d
            self["selection", 2, 0] = sig * np.sqrt(1.0 - d * d)
            if stationary:
                P = Pi0.astype(np.result_type(Pi0, sig))
                P[2, 2] = sig * sig
                self.ssm.initialize_known(x0bar, P)
            return params

    return Drcm4StateSpace(problem.z[:, 0])


# ---------------------------------------------------------------------------------------
# timing helpers
# ---------------------------------------------------------------------------------------
def machine() -> dict:
    info = {"python": platform.python_version(), "platform": platform.platform()}
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True, check=True).stdout
        for line in out.splitlines():
            key, _, val = line.partition(":")
            if key.strip() in ("Model name", "CPU(s)", "Thread(s) per core", "Core(s) per socket", "L2 cache"):
                info[key.strip()] = val.strip()
    except (OSError, subprocess.CalledProcessError):
        pass
    import numba
    import scipy
    import statsmodels

    info.update(numpy=np.__version__, scipy=scipy.__version__, numba=numba.__version__, statsmodels=statsmodels.__version__)
    info["os.cpu_count"] = os.cpu_count()
    info["OPENBLAS_CORETYPE"] = os.environ.get("OPENBLAS_CORETYPE", "(unset)")
    info["OPENBLAS_L2_SIZE"] = os.environ.get("OPENBLAS_L2_SIZE", "(unset)")
    try:
        from threadpoolctl import threadpool_info

        info["blas"] = "; ".join(
            f"{d.get('internal_api')} {d.get('version')} {d.get('architecture')} threads={d.get('num_threads')}"
            for d in threadpool_info()
        )
    except ImportError:
        info["blas"] = "(threadpoolctl not installed)"
    try:
        info["load average (start)"] = " ".join(f"{x:.2f}" for x in os.getloadavg())
    except OSError:
        pass
    return info


def first_call_latency() -> dict:
    """Seconds for `import aqf; aqf.warmup()` in a fresh interpreter: cold (empty numba
    cache: compiles) and warm (cache filled by the cold run: loads)."""
    out = {}
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        code = "import time; t=time.perf_counter(); import aqf; t1=time.perf_counter(); w=aqf.warmup(); print(t1-t, w)"
        for label in ("cold (compile)", "cached (load)"):
            res = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
            imp, w = (float(x) for x in res.stdout.split())
            out[label] = (imp, w)
    return out


# ---------------------------------------------------------------------------------------
def harmonics_cost(sim, min_time, repeats) -> list[dict]:
    """AQF value+gradient per sample and an MLE fit for aqf.Drcm(harmonics=K), K = 1, 2, 3, on
    30 days (8640 samples) of the 4dDRCM at the truth (the fit cost depends on the size, not
    on whether the extra harmonics are present)."""
    N = 288 * 30
    zN = aqf.simulate(sim, THETA_TRUE, N, seed=SEED + 11)
    out = []
    for K in (1, 2, 3):
        m = aqf.Drcm(harmonics=K)
        pN = aqf.prepare(m, zN)
        aqf.aqf_value_and_gradient(pN, THETA_TRUE)  # compile the size once
        t_vg = best_time(lambda: aqf.aqf_value_and_gradient(pN, THETA_TRUE), min_time=min_time, repeats=repeats)
        t_fit = best_time(lambda: aqf.identify(m, zN, method="mle"), min_time=min_time, repeats=2)
        out.append(dict(K=K, n=2 * K + 2, N=N, value_grad_s=t_vg, mle_fit_s=t_fit))
    return out


def start_search_cost(model, series, min_time, repeats) -> dict:
    """The start search of identify (theta0 and the model's candidates, values only) on each
    series: one lockstep call (Objective.values_only) against the same passes one by one
    (Objective.value_only), timed alternately per subject; the medians over the subjects."""
    from aqf.functional import prepare
    from aqf.objective import Objective

    lock, one = [], []
    for z in series:
        problem = prepare(model, z)
        b = problem.model.default_bounds()
        cands = np.clip(problem.model.search_candidates(problem.z), b[:, 0], b[:, 1])
        U = np.log(np.vstack([np.asarray(THETA0)[None, :], cands]))
        obj = Objective(problem, "aqf", 0)
        lock.append(best_time(lambda: obj.values_only(U), min_time=min_time / 4, repeats=repeats))
        one.append(best_time(lambda: [obj.value_only(u) for u in U], min_time=min_time / 4, repeats=repeats))
    return dict(lockstep_s=float(np.median(lock)), one_by_one_s=float(np.median(one)), lanes=len(U), subjects=len(series))


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if "--executor" in argv:  # the service end to end: benchmarks/service.py
        from .service import main as service_main

        return service_main(argv)
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="fewer repetitions, 200 subject-days, no latency probes")
    ap.add_argument("--subjects", type=int, default=None, help="subject-days for identify_many (default 2000)")
    ap.add_argument("--n-jobs", type=int, default=None, help="workers for identify_many (default os.cpu_count())")
    ap.add_argument("--json", default=None, help="also write the numbers to this JSON file")
    ap.add_argument(
        "--check", action="store_true",
        help="measure only the target lines (CHECK_SUITES); exit status 1 naming each missed target",
    )
    ap.add_argument(
        "--blas-threads", type=int, default=1,
        help="BLAS threads for both sides (threadpoolctl; default 1: 2-thread OpenBLAS dot products on a "
        "shared 2-core machine are slower than one); 0 leaves the library default",
    )
    args = ap.parse_args(argv)
    warnings.simplefilter("ignore")  # statsmodels' line searches overflow exp() on the way
    if args.blas_threads:
        try:
            from threadpoolctl import threadpool_limits

            threadpool_limits(args.blas_threads)
        except ImportError:
            print("threadpoolctl not installed: BLAS threads left at the library default")
    quick = args.quick
    min_time = 0.05 if quick else 0.3
    repeats = 3 if quick else 7
    n_subjects = args.subjects or (200 if quick else 2000)
    settings = Settings(quick, min_time, repeats, n_subjects, args.n_jobs or os.cpu_count() or 1)

    aqf.warmup()
    if args.check:
        return run_checks(settings)
    sim = aqf.Drcm4(u_star=36.0)
    model = aqf.Drcm4(u_star=36.0)  # prior "paper": x0bar = x0, Pi0 = diag(.5, .5, sigma^2, 1)
    z = aqf.simulate(sim, THETA_TRUE, 288, seed=SEED)
    problem = aqf.prepare(model, z)
    theta = THETA_TRUE.copy()
    mod = statsmodels_peer(problem)

    rows = []  # (label, ours, theirs, ratio target, note)
    numbers = {}

    # sanity: same log-likelihood
    ll = aqf.loglikelihood(problem, theta)
    ll_sm = float(mod.loglike(theta))
    ll_rel = abs(ll.value - ll_sm) / abs(ll_sm)
    numbers["loglike_rel_diff"] = ll_rel
    sc = np.asarray(mod.score(theta))  # d loglike / d theta (complex step)
    grad_rel = float(np.linalg.norm(ll.gradient - sc) / np.linalg.norm(sc))
    numbers["gradient_vs_sm_score_rel_diff"] = grad_rel

    # 1. AQF value + gradient vs statsmodels loglike (value only)
    t_aqf = best_time(lambda: aqf.aqf_value_and_gradient(problem, theta), min_time=min_time, repeats=repeats)
    t_sm_ll = best_time(lambda: mod.loglike(theta), min_time=min_time, repeats=repeats)
    rows.append(("1. AQF value+gradient vs sm loglike (value only)", t_aqf, t_sm_ll, None, "N = 288, a prepared problem; targets: below"))

    # 2. MLE value + gradient vs statsmodels loglike + score
    t_mle = best_time(lambda: aqf.loglikelihood(problem, theta), min_time=min_time, repeats=repeats)
    t_sm_ls = best_time(lambda: (mod.loglike(theta), mod.score(theta)), min_time=min_time, repeats=repeats)
    rows.append(("2. MLE value+gradient vs sm loglike + score", t_mle, t_sm_ls, 1.0, "sm score: numerical (its default)"))

    # 3. full AQF fit from theta0 vs statsmodels fit() from the truth
    fit = aqf.identify(model, z, THETA0)
    t_fit = best_time(lambda: aqf.identify(model, z, THETA0), min_time=min_time, repeats=repeats)
    sm_fit = lambda: mod.fit(start_params=THETA_TRUE, disp=False, bounds=SM_BOUNDS)  # noqa: E731
    res_sm = sm_fit()
    t_sm_fit = best_time(sm_fit, min_time=min_time, repeats=max(3, repeats // 2))
    mle_fit = aqf.identify(model, z, THETA0, method="mle")
    t_mle_fit = best_time(lambda: aqf.identify(model, z, THETA0, method="mle"), min_time=min_time, repeats=repeats)
    rows.append((
        "3. AQF fit from theta0 vs sm fit() from the truth", t_fit, t_sm_fit, None,
        f"ours {fit.n_evaluations} passes; sm {res_sm.mle_retvals.get('fcalls', '?')} loglike calls",
    ))
    rows.append((
        "3b. MLE fit (ours, from theta0) vs sm fit()", t_mle_fit, t_sm_fit, None,
        f"ours {mle_fit.n_evaluations} passes; theta {np.round(mle_fit.theta, 5).tolist()} vs sm {np.round(res_sm.params, 5).tolist()}",
    ))
    numbers["aqf_fit_theta"] = fit.theta.tolist()
    numbers["aqf_fit_evaluations"] = fit.n_evaluations
    numbers["sm_fit_theta"] = np.asarray(res_sm.params).tolist()

    # 3c. R estimated (theta = (lambda, sigma, R)) vs R known, the same series and method
    noisy = aqf.Drcm4(R="estimate")
    known = aqf.Drcm4()
    for method, label in (("aqf", "3c. AQF fit, R estimated vs R known"), ("mle", "3d. MLE fit, R estimated vs R known")):
        f_est, f_known = aqf.identify(noisy, z, method=method), aqf.identify(known, z, method=method)
        t_est = best_time(lambda: aqf.identify(noisy, z, method=method), min_time=min_time, repeats=repeats)
        t_known = best_time(lambda: aqf.identify(known, z, method=method), min_time=min_time, repeats=repeats)
        rows.append((
            label, t_est, t_known, 2.0,
            f"prior 'auto'; passes {f_est.n_evaluations} vs {f_known.n_evaluations}; R_hat = {f_est.theta[2]:.4g}",
        ))
        numbers[f"{method}_R_estimated_vs_known"] = t_est / t_known

    # reference: the numpy implementation of the same AQF value + gradient
    with backend.use_reference():
        t_numpy = best_time(lambda: aqf.aqf_value_and_gradient(problem, theta), min_time=min_time, repeats=2)
    rows.insert(0, ("0. AQF value+gradient: compiled vs numpy reference", t_aqf, t_numpy, None, "speed-up of the kernels"))

    # 4. identify_many throughput
    series = [aqf.simulate(sim, THETA_TRUE, 288, seed=SEED + 1 + i) for i in range(n_subjects)]
    n_jobs = args.n_jobs or os.cpu_count()
    import resource

    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    fits = aqf.identify_many(model, series, THETA0, n_jobs=n_jobs)
    t_many = time.perf_counter() - t0
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    # CPU seconds of the (joined) workers: what the batch costs whatever else runs
    cpu_many = (r1.ru_utime + r1.ru_stime) - (r0.ru_utime + r0.ru_stime)
    numbers["identify_many_worker_cpu_per_fit_s"] = cpu_many / n_subjects
    t0 = time.perf_counter()
    serial = [aqf.identify(model, s, THETA0) for s in series[: max(20, n_subjects // 10)]]
    t_serial = (time.perf_counter() - t0) / len(serial)
    throughput = n_subjects / t_many
    search = start_search_cost(model, series[:20], min_time, repeats)
    numbers["start_search"] = search
    numbers["identify_many_per_s"] = throughput
    numbers["serial_fit_s"] = t_serial
    numbers["median_rel_err"] = float(np.median([np.linalg.norm(f.theta - THETA_TRUE) / np.linalg.norm(THETA_TRUE) for f in fits]))
    numbers["mean_evaluations"] = float(np.mean([f.n_evaluations for f in fits]))

    # 5. time and peak memory per fit vs N
    scale = []
    for days in (1, 10, 30):
        N = 288 * days
        zN = aqf.simulate(sim, THETA_TRUE, N, seed=SEED + 7)
        t_fitN = best_time(lambda: aqf.identify(model, zN, THETA0), min_time=min_time, repeats=max(2, repeats // 2))
        fN = aqf.identify(model, zN, THETA0)
        pN = aqf.prepare(model, zN)
        t_vg = best_time(lambda: aqf.aqf_value_and_gradient(pN, THETA_TRUE), min_time=min_time, repeats=repeats)
        gc.collect()
        tracemalloc.start()
        aqf.identify(model, zN, THETA0)
        _, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
        scale.append((N, t_fitN, fN.n_evaluations, t_vg, peak))
    numbers["scaling"] = [dict(N=a, fit_s=b, evaluations=c, value_grad_s=d, peak_bytes=e) for a, b, c, d, e in scale]

    harmonics = harmonics_cost(sim, min_time, repeats)
    numbers["harmonics"] = harmonics

    latency = {} if quick else first_call_latency()
    numbers["first_call"] = latency
    info = machine()
    numbers["machine"] = info

    # ------------------------------------------------------------------ the table
    print("aqf benchmark: 4dDRCM, tau = 5 min, theta_true = (0.01, 0.3), prior 'paper', one run")
    print("machine: " + "; ".join(f"{k} = {v}" for k, v in info.items()))
    print(f"sanity: |loglike_aqf - loglike_sm| / |loglike_sm| = {ll_rel:.2e} at theta_true (N = 288); "
          f"|dlogL (Algorithm 2) - sm score| / |sm score| = {grad_rel:.1e}")
    print()
    w = 52
    print(f"| {'measurement':<{w}} | {'ours':>10} | {'peer':>10} | {'ratio':>7} | {'target':>7} | note")
    print(f"|{'-' * (w + 2)}|{'-' * 12}|{'-' * 12}|{'-' * 9}|{'-' * 9}|------")
    for label, ours, theirs, target, note in rows:
        ratio = ours / theirs
        tgt = "" if target is None else f"<= {target:.2f}"
        print(f"| {label:<{w}} | {fmt_t(ours):>10} | {fmt_t(theirs):>10} | {ratio:>7.3f} | {tgt:>7} | {note}")
        numbers[label] = dict(ours=ours, peer=theirs, ratio=ratio, target=target)
    print(
        f"| {'4. identify_many, ' + str(n_subjects) + ' subject-days, n_jobs = ' + str(n_jobs):<{w}} | "
        f"{throughput:>6.0f} /s | {1 / t_serial:>6.0f} /s | {throughput * t_serial:>7.2f} | {'>= 600/s':>7} | "
        f"peer = one-by-one in one process; ratio = parallel speed-up; wall {t_many:.2f} s incl. pool start; "
        f"mean {numbers['mean_evaluations']:.1f} passes/fit"
    )
    if cpu_many > 0:
        cap = n_jobs / (cpu_many / n_subjects)
        numbers["identify_many_cpu_capacity_per_s"] = cap
        print(
            f"| {'4b. identify_many capacity: n_jobs / worker CPU per fit':<{w}} | {cap:>6.0f} /s | {'':>10} | {'':>7} | "
            f"{'>= 600/s':>7} | worker CPU {cpu_many / n_subjects * 1e3:.2f} ms/fit; equals 4. when the cores are idle"
        )
        print(
            f"| {'4c. identify_many per core: 1 / worker CPU per fit':<{w}} | {cap / n_jobs:>6.0f} /s | {'':>10} | {'':>7} | "
            f"{'>= 300/s':>7} | what one core fits per second"
        )
    print(
        f"| {'4d. start search: lockstep lanes vs one by one':<{w}} | {fmt_t(search['lockstep_s']):>10} | "
        f"{fmt_t(search['one_by_one_s']):>10} | {search['lockstep_s'] / search['one_by_one_s']:>7.3f} | {'':>7} | "
        f"theta0 + {search['lanes'] - 1} candidates of one subject-day in one aqf._lockstep call vs "
        f"Objective.value_only each; medians over {search['subjects']} subjects, interleaved"
    )
    print()
    print("| N (samples) | days | AQF fit from theta0 | passes | AQF value+gradient | per sample | peak memory of the fit (tracemalloc) |")
    print("|---|---|---|---|---|---|---|")
    for N, t_fitN, nev, t_vg, peak in scale:
        print(f"| {N} | {N // 288} | {fmt_t(t_fitN)} | {nev} | {fmt_t(t_vg)} | {t_vg / N * 1e6:.2f} us | {peak / 1e6:.2f} MB |")
    print()
    print("| aqf.Drcm harmonics K | states n | AQF value+gradient, 30 days | per sample | MLE fit, 30 days (search + scoring) |")
    print("|---|---|---|---|---|")
    for row in harmonics:
        print(f"| {row['K']} | {row['n']} | {fmt_t(row['value_grad_s'])} | {row['value_grad_s'] / row['N'] * 1e6:.2f} us | "
              f"{fmt_t(row['mle_fit_s'])} |")
    if latency:
        print()
        print("first call in a fresh process (`import aqf; aqf.warmup()`, NUMBA_CACHE_DIR = a new temp dir):")
        for label, (imp, wu) in latency.items():
            print(f"  {label}: import {imp:.2f} s, warmup {wu:.2f} s")
    print()
    targets = [t for suite in CHECK_SUITES for t in suite(settings)]
    report(targets)
    numbers["targets"] = [t._asdict() for t in targets]
    try:
        print(f"load average (end): {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    except OSError:
        pass
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(numbers, fh, indent=1, default=float)
    return 0


def run_checks(settings: Settings) -> int:
    """The target lines of every suite; 1 (and the names) when any is missed."""
    try:
        print(f"load average (start): {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    except OSError:
        pass
    targets = [t for suite in CHECK_SUITES for t in suite(settings)]
    missed = report(targets)
    if missed:
        print(f"MISSED {len(missed)} of {len(targets)} targets: " + "; ".join(t.name for t in missed))
        return 1
    print(f"all {len(targets)} targets met")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
