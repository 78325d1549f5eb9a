"""aqf.compare: BIC of the exact likelihood over candidate models.

The BIC is recomputed from its definition (log-likelihood of each fit at its theta by
aqf.loglikelihood, k = len(theta) + number of states) and the choice checked on a week
with a clear second harmonic and a week without one.
"""

from __future__ import annotations

import math
from datetime import date, datetime, timezone

import numpy as np
import pytest

import aqf
from constants import N_DAY, THETA_TRUE, U_STAR
from tolerances import RTOL_EXACT_ALGEBRA

SEED = 20261216


def _week(amplitude2: float, seed: int = SEED) -> np.ndarray:
    sim = aqf.Drcm(harmonics=2, u_star=U_STAR)
    x0 = np.array([0.5, -0.5, 0.0, U_STAR, amplitude2 / 2, amplitude2 / 2])
    return aqf.simulate(sim, THETA_TRUE, 7 * N_DAY, seed=seed, x0=x0)


@pytest.mark.parametrize("amplitude2,expected", [(0.3, 2), (0.0, 1)])
def test_compare_chooses_the_number_of_harmonics(amplitude2, expected):
    z = _week(amplitude2)
    models = [aqf.Drcm(harmonics=K) for K in (1, 2, 3)]
    cmp = aqf.compare(models, z)
    assert cmp.chosen.model.harmonics == expected
    for c in cmp.candidates:
        ll = aqf.loglikelihood(c.model, c.fit.theta, z, gradient=False)
        assert c.loglike == ll.value and c.n_obs == z.size
        assert c.n_parameters == len(c.fit.theta) + c.model.n
        assert c.bic == pytest.approx(-2 * ll.value + c.n_parameters * math.log(z.size), rel=1e-15)
        assert 0.0 <= c.whiteness_p <= 1.0
    assert cmp.best == int(np.argmin([c.bic for c in cmp.candidates]))
    assert cmp.chosen.whiteness_p > 0.01


def test_compare_needs_a_model():
    with pytest.raises(aqf.InputError) as err:
        aqf.compare([], _week(0.0)[:300])
    assert err.value.field == "models"


def _step_week(step: float, seed: int = SEED) -> np.ndarray:
    z = aqf.simulate(aqf.Drcm4(u_star=U_STAR), THETA_TRUE, 7 * N_DAY, seed=seed)
    z[3 * N_DAY :] += step
    return z


@pytest.mark.parametrize("step,chosen", [(0.5, 1), (0.0, 0)])
def test_compare_with_a_step_candidate_scores_the_series_without_its_steps(step, chosen):
    """The step candidate's log L is that of z - size x at its theta (x recomputed: 1 from the
    step's local day on), k counts its step; the step is chosen where there is one."""
    z = _step_week(step)
    start = datetime(2026, 3, 1, tzinfo=timezone.utc)
    cmp = aqf.compare([aqf.Drcm(harmonics=1), aqf.WithSteps(aqf.Drcm4(), start)], z)
    with_steps = cmp.candidates[1]
    [s] = with_steps.steps
    x = (np.arange(z.size) >= (s.date - start.date()).days * N_DAY).astype(float)
    ll = aqf.loglikelihood(aqf.Drcm4(), with_steps.fit.theta, z - s.size * x, gradient=False)
    assert with_steps.loglike == pytest.approx(ll.value, rel=RTOL_EXACT_ALGEBRA)
    assert with_steps.n_parameters == len(with_steps.fit.theta) + 4 + 1
    assert with_steps.bic == pytest.approx(-2 * ll.value + with_steps.n_parameters * math.log(z.size), rel=1e-15)
    assert 0.0 <= with_steps.whiteness_p <= 1.0 and cmp.candidates[0].steps == ()
    assert cmp.best == chosen
    if step:
        assert s.date == date(2026, 3, 4) and s.interval[0] < step < s.interval[1]


def test_a_step_candidate_needs_a_midnight():
    start = datetime(2026, 3, 1, tzinfo=timezone.utc)
    with pytest.raises(aqf.InputError) as err:
        aqf.compare([aqf.WithSteps(aqf.Drcm4(), start)], _week(0.0)[:N_DAY])
    assert err.value.field == "models"
