"""Seeded fits whose every :class:`aqf.FitResult` field is recorded, to hold a fit's result fixed.

:data:`CASES` covers the paths of a fit: the AQF and the MLE, R known and estimated, the
paper's and the "auto" prior, missing samples, the scale fallback (about 8 % of the
paper-prior AQF days take it), the 2-harmonic model, a burn-in, the plain local search and
L-BFGS-B. :func:`record` turns a result into plain JSON data (floats as Python's ``repr``
writes them, which reads back to the same bits), so two results are bit for bit equal
exactly when their records are equal.

    python -m tests.reference.fit_cases      # writes tests/data/fit_results.json

records the fits of the code it runs on; tests/test_fit_recorded.py compares the code under
test with that file (the fit's decisions exactly, its numbers within rounding). The file in
the repository was recorded from the code before the fit's own steps were shortened
(docs/performance.md, "The fit outside its passes"), on which that code equalled it bit for
bit.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import NamedTuple

import numpy as np

import aqf

THETA_TRUE = (0.01, 0.3)
THETA0 = (1e-4, 1e-4)
U_STAR = 36.0
N_DAY = 288
#: The probe cases' noise variance and recording step (C).
PROBE_R = 0.02**2
PROBE_STEP = 0.01
#: Where the recorded results live.
FIXTURE = Path(__file__).resolve().parent.parent / "data" / "fit_results.json"


class FitCase(NamedTuple):
    """One seeded series and the options of its fit."""

    seed: int
    method: str = "aqf"
    prior: str = "paper"
    """"paper" (the model knows u*) or "auto" (the prior from the data)."""
    noise: str = "known"
    """"known" (R = 0.125^2) or "estimate" (R the third parameter)."""
    gaps: bool = False
    """10 % of the samples missing at random and a block of 30."""
    harmonics: int = 1
    search: str | None = "grid"
    optimizer: str | None = None
    burn_in: int = 0
    probe: bool = False
    """A clinical probe's day: R = 0.02^2, the values recorded on a 0.01 C grid (the floor of R)."""

    @property
    def name(self) -> str:
        parts = [self.method, self.prior, f"R-{self.noise}", f"seed{self.seed}"]
        if self.gaps:
            parts.append("gaps")
        if self.harmonics != 1:
            parts.append(f"K{self.harmonics}")
        if self.search is None:
            parts.append("no-search")
        if self.optimizer is not None:
            parts.append(self.optimizer)
        if self.burn_in:
            parts.append(f"burn{self.burn_in}")
        if self.probe:
            parts.append("probe")
        return "-".join(parts)


def _cases() -> list[FitCase]:
    cases = [FitCase(s) for s in range(100)]
    cases += [FitCase(1000 + s, gaps=True) for s in range(30)]
    cases += [FitCase(2000 + s, prior="auto") for s in range(20)]
    cases += [FitCase(3000 + s, noise="estimate", gaps=s % 3 == 0) for s in range(25)]
    cases += [FitCase(4000 + s, method="mle") for s in range(40)]
    cases += [FitCase(5000 + s, method="mle", prior="auto") for s in range(15)]
    cases += [FitCase(6000 + s, method="mle", gaps=True) for s in range(15)]
    cases += [FitCase(7000 + s, method="mle", noise="estimate", gaps=s % 3 == 0) for s in range(15)]
    cases += [FitCase(8000 + s, method=m, prior="auto", harmonics=2) for s in range(4) for m in ("aqf", "mle")]
    cases += [FitCase(9000 + s, search=None) for s in range(5)]
    cases += [FitCase(9100 + s, optimizer="lbfgsb") for s in range(4)]
    cases += [FitCase(9200 + s, method="mle", optimizer="lbfgsb") for s in range(4)]
    cases += [FitCase(9300 + s, method="mle", search=None) for s in range(4)]
    cases += [FitCase(9400 + s, burn_in=10) for s in range(4)]
    cases += [FitCase(9500 + s, method=m, prior="auto", noise="estimate", probe=True)
              for s in range(4) for m in ("aqf", "mle")]  # fmt: skip
    return cases


CASES: tuple[FitCase, ...] = tuple(_cases())


def series(case: FitCase) -> np.ndarray:
    """The case's simulated day (the model's truth THETA_TRUE, R = 0.125^2 or the probe's), with its gaps."""
    if case.probe:
        z = aqf.simulate(aqf.Drcm4(u_star=U_STAR, R=PROBE_R), THETA_TRUE, N_DAY, seed=case.seed)
        return np.round(z / PROBE_STEP) * PROBE_STEP
    z = aqf.simulate(aqf.Drcm4(u_star=U_STAR), THETA_TRUE, N_DAY, seed=case.seed)
    if case.gaps:
        rng = np.random.default_rng(case.seed)
        z[rng.random(N_DAY) < 0.1] = np.nan
        start = int(rng.integers(0, N_DAY - 30))
        z[start : start + 30] = np.nan
    return z


def model(case: FitCase):
    """The model the case fits."""
    kw = {"u_star": U_STAR} if case.prior == "paper" else {"prior": "auto"}
    if case.noise == "estimate":
        kw["R"] = "estimate"
    if case.harmonics != 1:
        return aqf.Drcm(harmonics=case.harmonics, **kw)
    return aqf.Drcm4(**kw)


def fit(case: FitCase) -> aqf.FitResult:
    """:func:`aqf.identify` of the case."""
    theta0 = THETA0 if case.noise == "known" else None
    return aqf.identify(
        model(case), series(case), theta0, method=case.method, optimizer=case.optimizer, search=case.search,
        burn_in=case.burn_in,
    )  # fmt: skip


def _plain(value):
    if isinstance(value, np.ndarray):
        values = [_plain(v) for v in value.ravel().tolist()]
        return {"dtype": str(value.dtype), "shape": list(value.shape), "values": values}
    if isinstance(value, (tuple, list)):
        return [_plain(v) for v in value]
    if isinstance(value, np.generic):  # before float: np.float64 is a float
        return {"numpy": type(value).__name__, "value": _plain(value.item())}
    if isinstance(value, float) and not math.isfinite(value):
        return repr(value)  # "nan", "inf", "-inf": JSON has no such numbers
    return value


def record(result: aqf.FitResult) -> dict:
    """Every field of ``result`` as plain JSON data: equal records are equal bits."""
    return {name: _plain(getattr(result, name)) for name in result.__dataclass_fields__}


def main() -> None:
    records = {case.name: record(fit(case)) for case in CASES}
    FIXTURE.write_text(json.dumps(records, indent=None, separators=(",", ":")).replace('},"', '},\n"') + "\n")
    print(f"{len(records)} fits written to {FIXTURE}")


if __name__ == "__main__":
    main()
