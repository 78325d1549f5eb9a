"""What the step experiments share: their seeded tasks run in order, in a process pool when
asked, and a detection rate printed with its binomial Monte-Carlo error."""

from __future__ import annotations

import math
from concurrent.futures import ProcessPoolExecutor
from typing import Callable, Sequence

import numpy as np


def run_tasks(run_one: Callable, tasks: Sequence[tuple], jobs: int, chunksize: int = 4) -> list:
    """``run_one(*task)`` for every task, in the tasks' order; in ``jobs`` processes when
    ``jobs`` > 1 (``run_one`` must then be a module-level function)."""
    if jobs <= 1:
        return [run_one(*t) for t in tasks]
    with ProcessPoolExecutor(max_workers=jobs) as pool:
        return list(pool.map(run_one, *zip(*tasks), chunksize=chunksize))


def rate(flags) -> str:
    """The share of true flags ± its binomial standard error sqrt(p (1 - p) / n); nan for none."""
    n = len(flags)
    p = float(np.mean(flags)) if n else math.nan
    return f"{p:.3f} ± {math.sqrt(p * (1 - p) / max(n, 1)):.3f}"
