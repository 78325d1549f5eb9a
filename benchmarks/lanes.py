"""CPU time per lane of the lockstep value-only passes: the vectorised 4dDRCM kernel against
the lanes one after another through the scalar filter.

    .venv/bin/python -m benchmarks.lanes [--N 288] [--lanes 14 64 256] [--repeats 15] [--fits 100]
        [--full-lanes 1 4 8 16] [--full-fits 100]

For each lane count L: L thetas of the 4dDRCM on one simulated day (N samples, a gap of
12 samples), the AQF value of every lane. Both kernels run in the same process, timed by
``time.thread_time`` in interleaved repetitions (the machine may be loaded); the medians per
lane are printed, with their ratio and whether the two give the same values bit for bit.
It also reports whether the vector kernel's machine code uses vector registers, and with
``--fits K`` the CPU time of ``aqf.identify`` per fit on the first K series of the
identify_many benchmark (benchmarks/batch.py) with each kernel in the start search, in
interleaved rounds.

The full passes (value and sensitivities, ``Objective.evaluate``): ``--full-lanes`` times,
per lane, the one-by-one path (the filter kernel, the window kernel, numpy around them),
one lane of the compiled full pass (``Objective.evaluate`` alone) and blocks of L lanes
(``aqf.objective.evaluate_many``, L subjects at one theta each), the AQF and the MLE, in
interleaved repetitions; ``--full-fits K`` the CPU per ``aqf.identify`` fit with the one-by-one
full pass and with the compiled one (alone), interleaved rounds, and the largest relative
difference of theta between the two.
"""

from __future__ import annotations

import argparse
import re
import time

import numpy as np
from numba import njit

import aqf
from aqf import _kernels, _lockstep
from aqf._vector import WIDTH
from aqf.functional import prepare


@njit(nogil=True, error_model="numpy")
def _scalar_lanes_411(objective, Phi, Gamma, H, Q, R, x0bar, Pi0, z, rows_j, rows_k, burn_in, weight, W, out):
    """The lanes one after the other through aqf._kernels._filter_core, constant sizes."""
    _lockstep._lanes(4, 1, 1, objective, Phi, Gamma, H, Q, R, x0bar, Pi0, z, rows_j, rows_k, burn_in, weight, W, out)


def _lane_arrays(L: int, seed: int, N: int):
    model = aqf.Drcm4(u_star=36.0)
    z = aqf.simulate(model, (0.01, 0.3), N, seed=seed)
    z[N // 3 : N // 3 + 12] = np.nan
    problem = prepare(model, z)
    rng = np.random.default_rng(seed)
    thetas = np.exp(rng.uniform(np.log([1e-4, 0.01]), np.log([0.5, 3.0]), size=(L, 2)))
    systems = [problem.model.system(t) for t in thetas]
    mats = [_lockstep._stack([getattr(S, k) for S in systems]) for k in ("Phi", "Gamma", "H", "Q", "R", "x0bar", "Pi0")]
    rows_j, rows_k, _ = _kernels._rows_arrays(problem.structure.rows)
    zl = np.ascontiguousarray(np.broadcast_to(problem.z, (L,) + problem.z.shape))
    return mats, zl, rows_j, rows_k


def _vector_instructions(L: int, N: int) -> dict:
    """Counts of vector and scalar float instructions in the vector kernel's machine code
    (an uncached compile of the same function: numba keeps no assembly of cached code)."""
    kernel = njit(nogil=True, error_model="numpy")(_lockstep._lanes_411.py_func)
    mats, zl, rows_j, rows_k = _lane_arrays(L, 1, N)
    kernel(0, *mats, zl, rows_j, rows_k, 0, 1.0, np.empty((L, 4, 4)), np.empty(L))
    asm = kernel.inspect_asm(kernel.signatures[0])
    return {k: len(re.findall(k, asm)) for k in ("vmulpd", "vaddpd", "vdivpd", "vmulsd", "vaddsd", "vdivsd", "vfmadd")} | {
        "registers": sorted(set(re.findall(r"%([xyz])mm", asm)))
    }


def measure(L: int, N: int, repeats: int, seed: int = 1) -> dict:
    mats, zl, rows_j, rows_k = _lane_arrays(L, seed, N)
    outs = {}
    times: dict[str, list[float]] = {"scalar": [], "vector": []}
    kernels = {"scalar": _scalar_lanes_411, "vector": _lockstep._lanes_411}
    for _ in range(repeats):
        for name, kernel in kernels.items():
            W = np.empty((L, 4, 4))
            out = np.empty(L)
            t0 = time.thread_time()
            kernel(0, *mats, zl, rows_j, rows_k, 0, 1.0, W, out)
            times[name].append(time.thread_time() - t0)
            outs[name] = out
    per_lane = {k: float(np.median(v)) / L for k, v in times.items()}
    return dict(L=L, scalar_us=per_lane["scalar"] * 1e6, vector_us=per_lane["vector"] * 1e6,
                ratio=per_lane["vector"] / per_lane["scalar"],
                bitwise_equal=bool(np.array_equal(outs["scalar"], outs["vector"], equal_nan=True)))  # fmt: skip


def _full_objectives(L: int, N: int, method: str):
    from aqf.objective import Objective

    model = aqf.Drcm4(u_star=36.0)
    objectives = []
    for seed in range(L):
        z = aqf.simulate(model, (0.01, 0.3), N, seed=seed)
        z[N // 3 + seed : N // 3 + seed + 12] = np.nan
        objectives.append(Objective(prepare(model, z, purpose="likelihood" if method == "mle" else "aqf"), method, 0))
    return objectives


def measure_full(lane_counts, N: int, repeats: int, method: str) -> dict:
    """CPU per lane (us) of the full pass: "one by one", "alone" and each L of ``lane_counts``."""
    from aqf.objective import _lane_passes

    objectives = _full_objectives(max(lane_counts), N, method)
    theta = np.array([0.01, 0.3])
    calls = {"one by one": (lambda: objectives[0]._full_pass_one_by_one(theta), 1),
             "alone": (lambda: objectives[0]._full_pass(theta), 1)}  # fmt: skip
    for L in lane_counts:
        calls[f"{L} lanes"] = ((lambda L=L: _lane_passes(objectives[:L], [theta] * L)), L)
    times: dict[str, list[float]] = {k: [] for k in calls}
    for call, _ in calls.values():
        call()
    for _ in range(repeats):
        for name, (call, L) in calls.items():
            t0 = time.thread_time()
            for _ in range(5):
                call()
            times[name].append((time.thread_time() - t0) / 5 / L)
    return {k: float(np.median(v)) * 1e6 for k, v in times.items()}


def _fits_each_way(K: int, rounds: int, ways: dict) -> tuple[dict, dict]:
    """CPU per ``aqf.identify`` fit (the identify_many benchmark's first K series, theta0 of
    benchmarks/speed.py), the best of interleaved rounds, and the thetas of the fits, for
    each way: ``ways[name]()`` puts that way in place before its fits."""
    from .speed import SEED, THETA0, THETA_TRUE

    model = aqf.Drcm4(u_star=36.0)
    series = [aqf.simulate(model, THETA_TRUE, 288, seed=SEED + 1 + i) for i in range(K)]
    best = {k: np.inf for k in ways}
    thetas = {}
    for _ in range(rounds):
        for name, put_in_place in ways.items():
            put_in_place()
            t0 = time.thread_time()
            fits = [aqf.identify(model, z, THETA0) for z in series]
            best[name] = min(best[name], (time.thread_time() - t0) / K)
            thetas[name] = np.array([f.theta for f in fits])
    return best, thetas


def fit_cost(K: int, rounds: int = 3) -> dict:
    """CPU per fit with the vector lanes and with the scalar lanes in the start search, and
    whether the fits are equal bit for bit."""
    vector = _lockstep._lanes_411
    ways = {"vector": lambda: setattr(_lockstep, "_lanes_411", vector),
            "scalar": lambda: setattr(_lockstep, "_lanes_411", _scalar_lanes_411)}  # fmt: skip
    try:
        best, thetas = _fits_each_way(K, rounds, ways)
    finally:
        _lockstep._lanes_411 = vector
    return dict(vector_ms=best["vector"] * 1e3, scalar_ms=best["scalar"] * 1e3,
                bitwise_equal=bool(np.array_equal(thetas["vector"], thetas["scalar"])))  # fmt: skip


def full_fit_cost(K: int, rounds: int = 3) -> dict:
    """CPU per fit with the compiled full pass and with the one-by-one full pass, and the
    largest relative difference of theta between the two."""
    from aqf.objective import Objective

    compiled = Objective._full_pass
    ways = {"compiled": lambda: setattr(Objective, "_full_pass", compiled),
            "one by one": lambda: setattr(Objective, "_full_pass", Objective._full_pass_one_by_one)}  # fmt: skip
    try:
        best, thetas = _fits_each_way(K, rounds, ways)
    finally:
        Objective._full_pass = compiled
    diff = np.abs(thetas["compiled"] - thetas["one by one"]) / np.abs(thetas["one by one"])
    return dict(compiled_ms=best["compiled"] * 1e3, one_by_one_ms=best["one by one"] * 1e3,
                max_rel_theta=float(np.max(diff)))  # fmt: skip


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--N", type=int, default=288)
    ap.add_argument("--lanes", type=int, nargs="*", default=[14, 64, 256])
    ap.add_argument("--repeats", type=int, default=15)
    ap.add_argument("--fits", type=int, default=0, help="also time K identify fits with each kernel")
    ap.add_argument("--full-lanes", type=int, nargs="*", default=[1, 4, 8, 16])
    ap.add_argument("--full-fits", type=int, default=0, help="also time K identify fits with each full pass")
    args = ap.parse_args(argv)
    aqf.warmup()
    if args.full_lanes:
        for method in ("aqf", "mle"):
            r = measure_full(args.full_lanes, args.N, args.repeats, method)
            print(f"full pass, {method}, N = {args.N}, us of CPU per lane: "
                  + ", ".join(f"{k} {v:.1f}" for k, v in r.items()))  # fmt: skip
    if args.full_fits:
        f = full_fit_cost(args.full_fits)
        print(f"identify, {args.full_fits} fits: {f['compiled_ms']:.2f} ms of CPU per fit with the compiled full "
              f"pass, {f['one_by_one_ms']:.2f} ms one by one (ratio {f['compiled_ms'] / f['one_by_one_ms']:.3f}); "
              f"theta differs by at most {f['max_rel_theta']:.2g} relative")  # fmt: skip
    if args.lanes:
        measure(2, args.N, 1)  # compile the scalar kernel
        print(f"vector width {WIDTH} lanes; vector kernel machine code: {_vector_instructions(2, args.N)}")
        print(f"| lanes | scalar us/lane | vector us/lane | vector / scalar | bit for bit |")
        print(f"|---:|---:|---:|---:|---|")
    for L in args.lanes:
        r = measure(L, args.N, args.repeats)
        print(f"| {r['L']} | {r['scalar_us']:.1f} | {r['vector_us']:.1f} | {r['ratio']:.3f} | {r['bitwise_equal']} |")
    if args.fits:
        f = fit_cost(args.fits)
        print(f"identify, {args.fits} fits: {f['vector_ms']:.2f} ms of CPU per fit with the vector lanes, "
              f"{f['scalar_ms']:.2f} ms with the scalar lanes (ratio {f['vector_ms'] / f['scalar_ms']:.3f}); "
              f"the same theta bit for bit: {f['bitwise_equal']}")  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
