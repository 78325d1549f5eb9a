"""A fit's result held to a recorded one: every field of FitResult over the seeded fits of
tests/reference/fit_cases.py against tests/data/fit_results.json.

What a fit decides is held exactly: passes and iterations, convergence and its message,
bounds, the scale fallback, the start the search chose, the warnings. Its numbers are held
within tolerances that admit only rounding: the file was recorded on one machine from an
earlier version of the filter's sums, and a change of summation order or of the BLAS moves
theta by a few ulps of the optimizer's stopping point (RTOL_RECORDED_THETA), which the
covariance's finite differences amplify (RTOL_RECORDED_COVARIANCE). A real change of a fit
(another start, one more iteration, another optimizer step) moves the discrete fields or
theta far beyond these.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from reference.fit_cases import CASES, FIXTURE, fit, record
from tolerances import (
    RTOL_RECORDED_COVARIANCE,
    RTOL_RECORDED_GRADIENT_NORM,
    RTOL_RECORDED_OBJECTIVE,
    RTOL_RECORDED_THETA,
)

_EXPECTED = json.loads(FIXTURE.read_text())
#: The cases split in a few tests, so that parallel workers share them.
_CHUNKS = 6
#: Fields compared within a tolerance; every other field must equal its record.
_NUMBERS = ("theta", "std_errors", "covariance", "objective", "gradient_norm")


def _array(recorded: dict) -> np.ndarray:
    return np.array([float(v) for v in recorded["values"]], dtype=float).reshape(recorded["shape"])


def _number_differences(got: dict, expected: dict) -> dict[str, float]:
    """The fields of _NUMBERS beyond their tolerance, with their largest scaled difference."""
    theta, theta_rec = _array(got["theta"]), _array(expected["theta"])
    se, se_rec = _array(got["std_errors"]), _array(expected["std_errors"])
    cov, cov_rec = _array(got["covariance"]), _array(expected["covariance"])
    scale = np.sqrt(np.outer(np.abs(np.diag(cov_rec)), np.abs(np.diag(cov_rec))))  # off-diagonals by sd_i sd_j
    scaled = {
        "theta": np.max(np.abs(theta - theta_rec) / np.abs(theta_rec)) / RTOL_RECORDED_THETA,
        "std_errors": np.nanmax(np.abs(se - se_rec) / np.abs(se_rec), initial=0.0) / RTOL_RECORDED_COVARIANCE,
        "covariance": np.nanmax(np.abs(cov - cov_rec) / scale, initial=0.0) / RTOL_RECORDED_COVARIANCE,
        "objective": abs(got["objective"] - expected["objective"]) / abs(expected["objective"])
        / RTOL_RECORDED_OBJECTIVE,
        "gradient_norm": abs(got["gradient_norm"] - expected["gradient_norm"])
        / max(abs(expected["gradient_norm"]), 1e-300) / RTOL_RECORDED_GRADIENT_NORM,
    }
    same_nan = np.array_equal(np.isnan(se), np.isnan(se_rec)) and np.array_equal(np.isnan(cov), np.isnan(cov_rec))
    if not same_nan:
        scaled["std_errors"] = np.inf
    return {name: float(v) for name, v in scaled.items() if not v <= 1.0}


def test_the_fixture_holds_every_case():
    assert sorted(_EXPECTED) == sorted(case.name for case in CASES)


@pytest.mark.parametrize("chunk", range(_CHUNKS))
def test_every_field_of_each_fit_is_the_recorded_one(chunk):
    for case in CASES[chunk::_CHUNKS]:
        got, expected = record(fit(case)), _EXPECTED[case.name]
        decided = {name: (got[name], expected[name]) for name in expected
                   if name not in _NUMBERS and got[name] != expected[name]}
        assert not decided, f"{case.name}: {decided}"
        assert not (beyond := _number_differences(got, expected)), f"{case.name}: scaled differences {beyond}"
