"""The AQF scale fallback: its result is the joint root of its two conditions."""

from __future__ import annotations

import importlib

import numpy as np
from scipy.optimize import brentq, minimize_scalar

import aqf
from aqf.functional import prepare
from aqf.objective import Objective

from tolerances import SCALE_ROOT_LOG_TOL

identify_module = importlib.import_module("aqf.identify")

#: A one-day benchmark subject (benchmarks.speed, seed SEED + 1 + 84) whose sigma the AQF
#: does not identify (1.96 SE >= sigma).
MODEL = aqf.Drcm4(u_star=36.0)
SERIES = aqf.simulate(MODEL, (0.01, 0.3), 288, seed=20260101 + 1 + 84)
THETA0 = (1e-4, 1e-4)


def _independent_root_residual(fit) -> tuple[float, float]:
    """|log sigma - Brent's root of the condition at the fit's lambda| and
    |log lambda - the bounded search's minimiser of J at the fit's sigma|."""
    obj = Objective(prepare(MODEL, SERIES, purpose="aqf"), "aqf", 0)
    lo, hi = np.log(MODEL.default_bounds()).T
    u = np.log(fit.theta)
    us = brentq(lambda x: np.log(obj.innovation_variance(np.exp([u[0], x]))), lo[1], hi[1], xtol=1e-8)
    ul = minimize_scalar(
        lambda x: obj.value_only(np.array([x, u[1]])), bounds=(lo[0], hi[0]), method="bounded",
        options={"xatol": 1e-8},
    ).x  # fmt: skip
    return abs(us - u[1]), abs(ul - u[0])


def test_fallback_result_is_the_joint_root_of_its_conditions():
    fit = aqf.identify(MODEL, SERIES, THETA0)
    assert fit.scale_calibrated and np.all(np.isfinite(fit.std_errors))
    assert max(_independent_root_residual(fit)) < SCALE_ROOT_LOG_TOL
    # the Newton steps, not the bracketing: well under the bracketing's ~70 passes
    assert fit.n_evaluations < 45


def test_bracketing_path_when_newton_steps_do_not_converge(monkeypatch):
    monkeypatch.setattr(identify_module, "_FALLBACK_MAX_PASSES", 0)
    fit = aqf.identify(MODEL, SERIES, THETA0)
    assert fit.scale_calibrated and np.all(np.isfinite(fit.std_errors))
    assert fit.n_evaluations > 45
