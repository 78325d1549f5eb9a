"""Fixtures of the numerical tests (the constants themselves live in tests/constants.py)."""

from __future__ import annotations

import pytest

import aqf
from constants import N_DAY, SEED_DAY, THETA_TRUE, U_STAR


@pytest.fixture(scope="module")
def day() -> aqf.functional.Problem:
    """The seeded simulated day (N_DAY samples at THETA_TRUE) prepared with the paper's prior."""
    model = aqf.Drcm4(u_star=U_STAR)
    return aqf.prepare(model, aqf.simulate(model, THETA_TRUE, N_DAY, seed=SEED_DAY))
