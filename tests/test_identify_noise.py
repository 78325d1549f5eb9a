"""identify with the measurement noise estimated (aqf.Drcm4(R="estimate")) and the fit warnings."""

from __future__ import annotations

import numpy as np
import pytest

import aqf

R_PROBE = 0.02**2
R_PAPER = 0.125**2
FLOOR_001 = 0.01**2 / 12


def _day(seed=0, R=R_PAPER, n=288, round_to=None):
    z = aqf.simulate(aqf.Drcm4(u_star=36.0, R=R), (0.01, 0.3), n, seed=seed)
    return z if round_to is None else np.round(z / round_to) * round_to


def codes(fit):
    return [w.code for w in fit.warnings]


def test_model_with_noise_estimated_names_three_parameters():
    model = aqf.Drcm4(R="estimate")
    assert model.param_names == ("lambda", "sigma", "R")
    assert model.noise_parameter == 2 and model.scale_parameter is None
    assert aqf.Drcm4().param_names == ("lambda", "sigma") and aqf.Drcm4().noise_parameter is None
    S = model.prior_for("aqf", _day()).system(np.array([0.01, 0.3, 0.02]))
    assert S.R[0, 0] == 0.02 and S.dR[2, 0, 0] == 1.0 and not S.dR[:2].any()


def test_bad_noise_settings_name_the_field():
    with pytest.raises(aqf.InputError) as e:
        aqf.Drcm4(R="guess")
    assert e.value.field == "R"
    with pytest.raises(aqf.InputError) as e:
        aqf.Drcm4(R="estimate", R_floor=-1.0)
    assert e.value.field == "R_floor"
    with pytest.raises(aqf.ParameterDomainError):
        aqf.Drcm4(R="estimate").check_domain(np.array([0.01, 0.3, 0.0]))


@pytest.mark.parametrize("method", ["aqf", "mle"])
def test_fit_with_R_estimated_reports_three_estimates_with_standard_errors(method):
    fit = aqf.identify(aqf.Drcm4(R="estimate"), _day(1), method=method)
    assert fit.theta.shape == (3,) and fit.std_errors.shape == (3,)
    assert np.all(np.isfinite(fit.std_errors)) and np.all(fit.std_errors > 0)
    assert fit.converged and not any(fit.on_bound)
    # one day of the paper's setting: R within a factor 2, theta in the usual range
    assert 0.5 < fit.theta[2] / R_PAPER < 2.0
    assert 0.1 < fit.theta[1] < 0.6
    assert codes(fit) == []


def test_floor_of_R_comes_from_the_data_resolution():
    z = _day(0, R=R_PROBE, round_to=0.01)
    resolved = aqf.Drcm4(R="estimate").prior_for("aqf", z)
    assert abs(resolved.default_bounds()[2, 0] / FLOOR_001 - 1) < 1e-9
    assert aqf.Drcm4(R="estimate").prior_for("aqf", _day(0)).default_bounds()[2, 0] == aqf.quantisation.R_MIN


def test_R_on_its_floor_is_reported_with_the_resolution():
    """A probe with R = 0.02^2 on a 0.01 C grid: the AQF ends R on the floor 0.01^2/12 for
    seed 0 (the gain is saturated, sigma^2 / R = 225), and says why."""
    fit = aqf.identify(aqf.Drcm4(R="estimate"), _day(0, R=R_PROBE, round_to=0.01))
    assert fit.on_bound == (False, False, True)
    assert abs(fit.theta[2] / FLOOR_001 - 1) < 1e-2
    (w,) = [w for w in fit.warnings if w.code == "on_bound"]
    assert "R = " in w.message and "resolution q = 0.01" in w.message


def test_theta0_below_the_floor_is_refused():
    with pytest.raises(aqf.ParameterDomainError) as e:
        aqf.identify(aqf.Drcm4(R="estimate"), _day(0, R=R_PROBE, round_to=0.01), theta0=(1e-4, 1e-4, 1e-7))
    assert e.value.field == "theta0"


def test_estimate_and_simulate_take_the_three_parameters():
    model = aqf.Drcm4(R="estimate")
    z = aqf.simulate(aqf.Drcm4(u_star=36.0, R="estimate"), (0.01, 0.3, R_PROBE), 288, seed=3)
    z_known = aqf.simulate(aqf.Drcm4(u_star=36.0, R=R_PROBE), (0.01, 0.3), 288, seed=3)
    assert np.array_equal(z, z_known)
    est = aqf.estimate(model, (0.01, 0.3, R_PROBE), z)
    known = aqf.estimate(aqf.Drcm4(R=R_PROBE), (0.01, 0.3), z)
    assert np.array_equal(est.curve, known.curve)


def test_wrong_noise_variance_warns_in_the_fit_result():
    """R = 0.125^2 on probe data (R = 0.02^2): FitResult.warnings has innovations_not_white
    (measured in 17 of 20 seeds with the AQF, see tests/test_fitwarnings.py); with R
    estimated the same fits are white."""
    wrong = [codes(aqf.identify(aqf.Drcm4(R=R_PAPER), _day(s, R=R_PROBE, round_to=0.01))) for s in range(20)]
    est = [codes(aqf.identify(aqf.Drcm4(R="estimate"), _day(s, R=R_PROBE, round_to=0.01))) for s in range(20)]
    assert sum("innovations_not_white" in c for c in wrong) >= 15
    assert sum("innovations_not_white" in c for c in est) <= 2


def test_half_a_day_is_shorter_than_one_period_and_few_observed():
    fit = aqf.identify(aqf.Drcm4(), _day(0, n=144))
    assert "shorter_than_one_period" in codes(fit) and "few_observed" not in codes(fit)
    fit = aqf.identify(aqf.Drcm4(), _day(0, n=96))
    assert {"shorter_than_one_period", "few_observed"} <= set(codes(fit))


def test_budget_stop_warns_not_converged():
    full = aqf.identify(aqf.Drcm4(), _day(0))
    assert full.converged and full.n_evaluations > full.n_search_evaluations + 2
    fit = aqf.identify(aqf.Drcm4(), _day(0), max_evaluations=full.n_search_evaluations + 2)  # two local passes
    assert not fit.converged and "not_converged" in codes(fit)


def test_scale_fallback_warns_sigma_not_identified():
    """Probe data with R known: the AQF gain saturates and the fallback fixes sigma."""
    fit = aqf.identify(aqf.Drcm4(R=R_PROBE), _day(0, R=R_PROBE, round_to=0.01))
    assert fit.scale_calibrated and "sigma_not_identified" in codes(fit)
