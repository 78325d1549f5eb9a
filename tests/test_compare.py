"""aqf.compare: BIC of the exact likelihood over candidate models.

The BIC is recomputed from its definition (log-likelihood of each fit at its theta by
aqf.loglikelihood, k = len(theta) + number of states) and the choice checked on a week
with a clear second harmonic and a week without one.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import aqf
from constants import N_DAY, THETA_TRUE, U_STAR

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
