"""aqf.experiments.day_jumps: its statsmodels filter is the library's 4dDRCM, its jump the smoothed change at midnight."""

from __future__ import annotations

import numpy as np
import pytest

import aqf
from aqf.experiments import day_jumps
from aqf.experiments.days import DAYS, N_DAY, THETA_TRUE, U_STAR
from tolerances import RTOL_FILTER_VS_KF, RTOL_LOGLIK_STATSMODELS


@pytest.fixture(scope="module")
def week():
    z = aqf.simulate(aqf.Drcm4(u_star=U_STAR), THETA_TRUE, DAYS * N_DAY, seed=5)
    z[3 * N_DAY :] += 0.3
    return z


def test_without_jumps_it_is_the_librarys_likelihood(week):
    system = day_jumps._resolved(week).system(np.array(THETA_TRUE))
    ll = day_jumps._smoother(week, system, None).loglike()
    assert ll == pytest.approx(aqf.loglikelihood(aqf.Drcm4(), THETA_TRUE, week, gradient=False).value,
                               rel=RTOL_LOGLIK_STATSMODELS)


def test_the_jump_is_the_smoothed_change_across_midnight(week):
    system = day_jumps._resolved(week).system(np.array(THETA_TRUE))
    out = day_jumps._smoother(week, system, 0.1**2).smooth()
    t = day_jumps.MIDNIGHTS[2]
    x4 = out.smoothed_state[3]
    assert out.smoothed_state_disturbance[1, t] == pytest.approx(x4[t + 1] - x4[t], rel=RTOL_FILTER_VS_KF)
    assert np.ptp(x4[t + 1 : t + 1 + N_DAY]) <= RTOL_FILTER_VS_KF * np.max(np.abs(x4))  # constant within the day
