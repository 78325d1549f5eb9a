"""Ratio targets of the benchmark: named lines, each with its limit, that ``--check`` enforces.

A suite is a function ``suite(settings: Settings) -> list[Target]`` that measures its lines
side by side in one run (both sides of a ratio in the same process, interleaved repetitions
of :func:`best_time`) and returns them. :data:`benchmarks.run.CHECK_SUITES` lists the suites
that ``python -m benchmarks.run --check`` runs; :func:`report` prints every line and returns
the missed ones, and the run exits non-zero naming them, so that a change that slows a
measured path cannot land silently.
"""

from __future__ import annotations

import gc
import sys
import time
from typing import Callable, Literal, NamedTuple, Sequence, TextIO

__all__ = ["Settings", "Target", "at_most", "at_least", "best_time", "fmt_t", "report"]


class Settings(NamedTuple):
    """What a suite may read from the command line."""

    quick: bool
    """Fewer repetitions and subjects (``--quick``)."""
    min_time: float
    """Seconds one timing loop lasts at least (see :func:`best_time`)."""
    repeats: int
    """Timing loops per measurement; the best is kept."""
    n_subjects: int
    """Subject-days for the batch lines."""
    n_jobs: int
    """Worker processes for the batch lines."""


class Target(NamedTuple):
    """One measured ratio (or rate) and the limit it must respect."""

    name: str
    """What is compared, e.g. "public aqf_value_and_gradient / raw kernel (N = 288)"."""
    measured: float
    limit: float
    direction: Literal["<=", ">="]
    note: str = ""
    """How it was measured (the two times, the sizes)."""
    unit: str = "x"
    """"x" for a ratio, or the unit of a rate (e.g. "subject-days/s")."""

    @property
    def met(self) -> bool:
        if self.direction == "<=":
            return self.measured <= self.limit
        return self.measured >= self.limit


def at_most(name: str, measured: float, limit: float, note: str = "", unit: str = "x") -> Target:
    return Target(name, float(measured), float(limit), "<=", note, unit)


def at_least(name: str, measured: float, limit: float, note: str = "", unit: str = "x") -> Target:
    return Target(name, float(measured), float(limit), ">=", note, unit)


def best_time(fn: Callable[[], object], *, min_time: float = 0.2, repeats: int = 5) -> float:
    """Best over ``repeats`` of the mean time per call of a loop lasting >= min_time."""
    fn()
    t0 = time.perf_counter()
    fn()
    one = max(time.perf_counter() - t0, 1e-7)
    loops = max(1, int(min_time / one))
    best = float("inf")
    for _ in range(repeats):
        gc.collect()
        t0 = time.perf_counter()
        for _ in range(loops):
            fn()
        best = min(best, (time.perf_counter() - t0) / loops)
    return best


def fmt_t(sec: float) -> str:
    if sec < 1e-3:
        return f"{sec * 1e6:.0f} us"
    if sec < 1.0:
        return f"{sec * 1e3:.2f} ms"
    return f"{sec:.2f} s"


def report(targets: Sequence[Target], out: TextIO = sys.stdout) -> list[Target]:
    """Print one line per target (met or MISSED) and return the missed ones."""
    w = max([len(t.name) for t in targets] + [10])
    print(f"| {'target':<{w}} | {'measured':>14} | {'limit':>16} | {'':>6} | how", file=out)
    print(f"|{'-' * (w + 2)}|{'-' * 16}|{'-' * 18}|{'-' * 8}|-----", file=out)
    missed = []
    for t in targets:
        status = "met" if t.met else "MISSED"
        if not t.met:
            missed.append(t)
        print(
            f"| {t.name:<{w}} | {t.measured:>9.3f} {t.unit:<4} | {t.direction} {t.limit:>8.3f} {t.unit:<4} | {status:>6} | {t.note}",
            file=out,
        )
    return missed
