"""Where a fit's CPU goes: the CPU of each part of :func:`aqf.identify`, per fit.

    python -m benchmarks.fit_parts                       # AQF, 300 row-4 one-day series
    python -m benchmarks.fit_parts --method mle --subjects 200

Each part of the fit is wrapped by a clock (``time.thread_time``, BLAS one thread) that
books a call's CPU to its part minus what the parts it calls book; a part marked whole
(the scale fallback) keeps what it calls. Printed: ms per fit and share of each part,
and the passes per fit. The wrappers cost about a microsecond a call, so the
instrumented total is a little above the plain one, which is printed too (the same fits
without the clocks, best of three loops). docs/performance.md, "Where a fit's CPU goes",
quotes this table.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from collections import defaultdict  # noqa: E402

import numpy as np  # noqa: E402

import aqf  # noqa: E402
from aqf import _kernels, objective, optimizers  # noqa: E402

from .speed import SEED, THETA0, THETA_TRUE  # noqa: E402

_identify = sys.modules["aqf.identify"]

#: (label, owner, attribute, whole) of every clocked part; a whole part keeps its callees' CPU.
PARTS = (
    ("prepare (check_series, the prior)", _identify, "prepare", False),
    ("start candidates (cosinor, moment estimate, plan)", _identify, "_plan", False),
    ("search lanes: the Python per lane", objective.Objective, "values_only", False),
    ("search lanes: the compiled lockstep call", objective._lockstep, "lockstep_values", False),
    ("full passes: the Python around the kernels", objective.Objective, "_full_pass", False),
    ("full passes: the compiled filter", _kernels, "ud_filter_fast", False),
    ("full passes: the compiled windows", _kernels, "window_residuals", False),
    ("MLE covariance passes", objective.Objective, "loglikelihood_gradient", False),
    ("local optimizer's own steps", optimizers, "damped_newton", False),
    ("stationarity check", _identify, "_check_stationary", False),
    ("covariance (sandwich / observed information)", _identify, "estimate_covariance", False),
    ("scale fallback, its passes included", _identify, "_scale_not_identified", True),
    ("scale fallback, its passes included", _identify, "_scale_fallback", True),
    ("scale fallback, its passes included", _identify, "_calibrated_fit", True),
    ("result and warnings (Ljung-Box)", _identify, "_result", False),
    ("identify's own steps (options, objective)", _identify, "identify", False),
)


class _Clock:
    """Exclusive CPU per label; inside a whole part nothing else is clocked."""

    def __init__(self) -> None:
        self.cpu: dict[str, float] = defaultdict(float)
        self._stack: list[list] = []  # [label, CPU of the callees, whole]

    def wrap(self, label: str, fn, whole: bool):
        def clocked(*args, **kwargs):
            if self._stack and self._stack[-1][2]:
                return fn(*args, **kwargs)
            frame = [label, 0.0, whole]
            self._stack.append(frame)
            t0 = time.thread_time()
            try:
                return fn(*args, **kwargs)
            finally:
                spent = time.thread_time() - t0
                self._stack.pop()
                self.cpu[label] += spent - frame[1]
                if self._stack:
                    self._stack[-1][1] += spent

        return clocked


def _install(clock: _Clock) -> list:
    saved = []
    for label, owner, name, whole in PARTS:
        fn = owner.__dict__[name] if isinstance(owner, type) else getattr(owner, name)
        saved.append((owner, name, fn))
        setattr(owner, name, clock.wrap(label, fn, whole))
    return saved


def _uninstall(saved: list) -> None:
    for owner, name, fn in reversed(saved):
        setattr(owner, name, fn)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--method", default="aqf", choices=("aqf", "mle"))
    ap.add_argument("--subjects", type=int, default=300)
    args = ap.parse_args(argv)
    model = aqf.Drcm4(u_star=36.0)
    series = [aqf.simulate(model, THETA_TRUE, 288, seed=SEED + 1 + i) for i in range(args.subjects)]
    aqf.warmup()

    def run():
        return [_identify.identify(model, z, THETA0, method=args.method) for z in series]

    run()
    plain = []
    for _ in range(3):
        t0 = time.thread_time()
        fits = run()
        plain.append((time.thread_time() - t0) / len(series))
    clock = _Clock()
    saved = _install(clock)
    try:
        t0 = time.thread_time()
        run()
        total = (time.thread_time() - t0) / len(series)
    finally:
        _uninstall(saved)
    K = len(series)
    passes = np.mean([f.n_evaluations for f in fits])
    value_only = np.mean([f.n_search_evaluations for f in fits])
    print(f"method {args.method}, {K} series, load average {os.getloadavg()[0]:.1f}")
    print(f"plain: {min(plain) * 1e3:.2f} ms per fit (best of 3; median {np.median(plain) * 1e3:.2f}); "
          f"{passes:.2f} passes per fit, {value_only:.2f} of them the search's value-only lanes")  # fmt: skip
    print(f"instrumented: {total * 1e3:.2f} ms per fit\n")
    print("| part | ms per fit | share |\n|---|---|---|")
    for label in dict.fromkeys(p[0] for p in PARTS):
        ms = clock.cpu[label] / K * 1e3
        print(f"| {label} | {ms:.3f} | {clock.cpu[label] / K / total:.1%} |")


if __name__ == "__main__":
    main()
