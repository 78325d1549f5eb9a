"""CPU time per fit of a lockstep group against the same fits one by one, in one process.

    .venv/bin/python -m benchmarks.lockstep_fits [--subjects 64] [--pairs 25] [--groups 8 64]

The first ``--subjects`` one-day series of the identify_many benchmark (benchmarks/batch.py)
are fitted (``aqf.identify``, theta0 = (1e-4, 1e-4)) one by one and in lockstep groups
(:func:`aqf._lockstep_driver.run_in_lockstep`, ``--groups`` subjects each), in ``--pairs``
interleaved rounds (the order alternating), timed by ``time.thread_time``: the medians per
fit and the median of the per-round ratios one by one / lockstep, which a loaded machine
disturbs less than the times. A last round, timed apart, reports where the two differ:
the CPU and the calls of the compiled lanes (``lockstep_values``) and of the full passes
per fit, and the passes per :func:`aqf.objective.evaluate_many` call.
"""

from __future__ import annotations

import argparse
import statistics
import time
from functools import partial

import numpy as np

import aqf
from aqf import _lockstep_driver, objective

from .speed import SEED, THETA0, THETA_TRUE

#: The model of the identify_many benchmark (prior "paper").
MODEL = aqf.Drcm4(u_star=36.0)


def _one_by_one(series) -> None:
    for z in series:
        aqf.identify(MODEL, z, THETA0)


def _lockstep(series, group: int) -> None:
    for k in range(0, len(series), group):
        _lockstep_driver.run_in_lockstep([partial(aqf.identify, MODEL, z, THETA0) for z in series[k : k + group]])


def _pairs(series, groups, pairs: int) -> dict:
    """Per-fit CPU of each path, round by round, the order alternating."""
    paths = {"one by one": partial(_one_by_one, series)}
    paths.update({f"lockstep {g}": partial(_lockstep, series, g) for g in groups})
    times = {name: [] for name in paths}
    for r in range(pairs):
        for name in list(paths) if r % 2 == 0 else list(paths)[::-1]:
            t0 = time.thread_time()
            paths[name]()
            times[name].append((time.thread_time() - t0) / len(series))
    return times


class _Timed:
    """A function wrapped to add up its CPU time, its calls and a size per call."""

    def __init__(self, fn, size=lambda *a: 0):
        self.fn, self.size = fn, size
        self.cpu, self.calls, self.items = 0.0, 0, 0

    def __call__(self, *args, **kwargs):
        t0 = time.thread_time()
        out = self.fn(*args, **kwargs)
        self.cpu += time.thread_time() - t0
        self.calls += 1
        self.items += self.size(*args)
        return out


def _where(series, group: int) -> dict:
    """The lanes' and the full passes' CPU and calls per fit, one by one and in lockstep."""
    out = {}
    real_lanes, real_pass, real_many = _lockstep_driver.lockstep_values, objective.Objective._full_pass, _lockstep_driver.evaluate_many
    for name, run in (("one by one", partial(_one_by_one, series)), (f"lockstep {group}", partial(_lockstep, series, group))):
        lanes = _Timed(real_lanes, lambda systems, *a: len(systems))
        passes, many = _Timed(real_pass), _Timed(real_many, lambda objs, U: len(objs))
        objective._lockstep.lockstep_values = _lockstep_driver.lockstep_values = lanes
        objective.Objective._full_pass = lambda self, theta: passes(self, theta)
        _lockstep_driver.evaluate_many = many
        try:
            run()
        finally:
            objective._lockstep.lockstep_values = _lockstep_driver.lockstep_values = real_lanes
            objective.Objective._full_pass = real_pass
            _lockstep_driver.evaluate_many = real_many
        K = len(series)
        out[name] = dict(
            lanes_ms=lanes.cpu / K * 1e3, lanes_calls=lanes.calls / K, lanes_per_call=lanes.items / max(lanes.calls, 1),
            full_ms=passes.cpu / K * 1e3, full_passes=passes.calls / K, passes_per_many=many.items / max(many.calls, 1),
        )  # fmt: skip
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--subjects", type=int, default=64)
    ap.add_argument("--pairs", type=int, default=25)
    ap.add_argument("--groups", type=int, nargs="+", default=[8, 64])
    args = ap.parse_args(argv)
    series = [aqf.simulate(MODEL, THETA_TRUE, 288, seed=SEED + 1 + i) for i in range(args.subjects)]
    aqf.warmup()
    times = _pairs(series, args.groups, args.pairs)
    alone = times["one by one"]
    print(f"{args.subjects} subjects, {args.pairs} interleaved rounds, CPU per fit (time.thread_time)")
    print("| path | median ms per fit | best | median of per-round ratios one by one / this (quartiles) |")
    print("|---|---:|---:|---|")
    for name, t in times.items():
        ratios = [a / b for a, b in zip(alone, t)]
        q1, q3 = np.percentile(ratios, [25, 75])
        print(f"| {name} | {statistics.median(t) * 1e3:.2f} | {min(t) * 1e3:.2f} | {statistics.median(ratios):.3f} ({q1:.3f}-{q3:.3f}) |")
    print("\n| path | lanes: ms per fit | lanes calls per fit | lanes per call | full passes: ms per fit | per fit | per evaluate_many call |")
    print("|---|---:|---:|---:|---:|---:|---:|")
    for name, w in _where(series, max(args.groups)).items():
        print(
            f"| {name} | {w['lanes_ms']:.3f} | {w['lanes_calls']:.2f} | {w['lanes_per_call']:.1f} | {w['full_ms']:.2f} | "
            f"{w['full_passes']:.2f} | {w['passes_per_many'] if name != 'one by one' else float('nan'):.1f} |"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
