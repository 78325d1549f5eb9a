"""CPU per fit of ``aqf.identify`` over the row-4 one-day series, for two codes side by side.

    python benchmarks/fit_cpu.py --method aqf --subjects 300 --loops 5

prints one JSON line: the code it ran (``aqf.__file__``), the ms of thread CPU per fit of
each loop over the same series (``time.thread_time``, BLAS one thread) and the passes per
fit. Run as a file, it imports the ``aqf`` that its interpreter has installed, so two
checkouts are compared by starting it from each one's interpreter at the same time
(docs/performance.md, "The fit outside its passes")::

    /work/main/.venv/bin/python benchmarks/fit_cpu.py > main.json &
    .venv/bin/python benchmarks/fit_cpu.py > this.json & wait
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import json  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

import aqf  # noqa: E402

#: The series and start of benchmarks/speed.py (row 4 of Table 1).
THETA_TRUE, THETA0, SEED = (0.01, 0.3), (1e-4, 1e-4), 20260101


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--method", default="aqf", choices=("aqf", "mle"))
    ap.add_argument("--subjects", type=int, default=300)
    ap.add_argument("--loops", type=int, default=5)
    args = ap.parse_args()
    model = aqf.Drcm4(u_star=36.0)
    series = [aqf.simulate(model, THETA_TRUE, 288, seed=SEED + 1 + i) for i in range(args.subjects)]
    aqf.warmup()
    for z in series[:5]:
        aqf.identify(model, z, THETA0, method=args.method)
    loops = []
    for _ in range(args.loops):
        t0 = time.thread_time()
        fits = [aqf.identify(model, z, THETA0, method=args.method) for z in series]
        loops.append((time.thread_time() - t0) / len(series) * 1e3)
    passes = float(np.mean([f.n_evaluations for f in fits]))
    print(json.dumps({"code": aqf.__file__, "method": args.method, "ms_per_fit": loops, "passes": passes}))


if __name__ == "__main__":
    main()
