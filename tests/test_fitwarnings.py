"""Fit warnings (aqf.fitwarnings): the pure rules, and the warnings on constructed series.

Non-white: a clinical probe (theta = (0.01, 0.3), R = 0.02^2, values rounded to 0.01 C),
one day per seed, fitted with the paper's R = 0.125^2. Measured over seeds 0..19: the
Ljung-Box p-value at theta_hat is below 0.01 in 17 of 20 AQF fits (median p 1e-60) and
in 20 of 20 MLE fits (median 4e-23); fitted with the true R, in 0 of 20 for both
(median p 0.5).
"""

from __future__ import annotations

import numpy as np
import pytest

import aqf
from aqf.fitwarnings import (
    CODES,
    FEW_OBSERVED,
    WHITENESS_P,
    FitWarning,
    bound_warning,
    collect,
    convergence_warning,
    observed_warning,
    scale_warning,
    span_warning,
    whiteness_warning,
)

R_PROBE = 0.02**2
R_PAPER = 0.125**2


def test_codes_are_the_documented_ones():
    assert CODES == (
        "innovations_not_white", "sigma_not_identified", "on_bound", "not_converged",
        "shorter_than_one_period", "few_observed",
    )  # fmt: skip


def test_each_rule_fires_exactly_past_its_threshold():
    assert whiteness_warning(WHITENESS_P, 20) is None
    assert whiteness_warning(0.5 * WHITENESS_P, 20).code == "innovations_not_white"
    assert whiteness_warning(float("nan"), 0) is None
    assert scale_warning(False, "sigma") is None
    assert scale_warning(True, "sigma").code == "sigma_not_identified"
    assert bound_warning((False, False), ("lambda", "sigma"), (0.01, 0.3)) is None
    w = bound_warning((False, True, True), ("lambda", "sigma", "R"), (0.01, 10.0, 8.3e-6), {"R": "the data's 0.01 C resolution"})
    assert w.code == "on_bound" and "sigma = 10" in w.message and "R = 8.3e-06 (the data's 0.01 C resolution)" in w.message
    assert convergence_warning(True, "ok") is None
    assert convergence_warning(False, "budget").code == "not_converged"
    assert span_warning(1440.0, 1440.0) is None
    assert span_warning(720.0, 1440.0).code == "shorter_than_one_period"
    assert observed_warning(FEW_OBSERVED) is None
    assert observed_warning(FEW_OBSERVED - 1).code == "few_observed"


def test_collect_keeps_order_and_drops_none():
    a, b = FitWarning("on_bound", "x"), FitWarning("few_observed", "y")
    assert collect(None, a, None, b) == (a, b)
    assert a.as_dict() == {"code": "on_bound", "message": "x"}


def _probe_day(seed: int) -> np.ndarray:
    z = aqf.simulate(aqf.Drcm4(u_star=36.0, R=R_PROBE), (0.01, 0.3), 288, seed=seed)
    return np.round(z, 2)


def _whiteness_codes(R_fit: float, method: str) -> list[bool]:
    fired = []
    for seed in range(20):
        z = _probe_day(seed)
        model = aqf.Drcm4(R=R_fit)
        fit = aqf.identify(model, z, method=method)
        wh = aqf.estimate(model, fit.theta, z).whiteness
        fired.append(whiteness_warning(wh.p_value, wh.lags) is not None)
    return fired


@pytest.mark.parametrize("method,at_least", [("aqf", 15), ("mle", 19)])
def test_wrong_noise_variance_makes_innovations_not_white(method, at_least):
    """R = 0.125^2 on data with R = 0.02^2: measured 17/20 (AQF) and 20/20 (MLE)."""
    assert sum(_whiteness_codes(R_PAPER, method)) >= at_least


def test_right_noise_variance_keeps_innovations_white():
    """The same days fitted with the true R: measured 0/20; at the 1 % level a couple of
    false alarms in 20 would still be plausible, more would be a bug."""
    assert sum(_whiteness_codes(R_PROBE, "aqf")) <= 2


def test_half_a_day_is_shorter_than_one_period():
    z = _probe_day(0)[:144]  # 12 h at 5 min
    finite = np.flatnonzero(np.isfinite(z))
    span = (finite[-1] - finite[0] + 1) * 5.0
    w = span_warning(span, 1440.0)
    assert w is not None and w.code == "shorter_than_one_period" and "12.0 h" in w.message
    assert span_warning((288) * 5.0, 1440.0) is None
