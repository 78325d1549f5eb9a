"""identify(): convergence, bounds, standard errors, optimizers and the error hierarchy."""

from __future__ import annotations

import numpy as np
import pytest

import aqf
from aqf.errors import InputError, ParameterDomainError
from aqf.identify import FitResult, fisher_information
from aqf.functional import prepare, run_filter, loglikelihood

from constants import THETA0, THETA_TRUE, U_STAR


def simulated_day(seed: int, n: int = 288) -> np.ndarray:
    return aqf.simulate(aqf.Drcm4(u_star=U_STAR), THETA_TRUE, n, seed=seed)


def relerr(theta) -> float:
    return float(np.linalg.norm(np.asarray(theta) - THETA_TRUE) / np.linalg.norm(THETA_TRUE))


@pytest.mark.parametrize("method", ["aqf", "mle"])
def test_auto_prior_fits_converge_from_paper_theta0(method):
    model = aqf.Drcm4()  # prior "auto": no u*, no phase
    errs = []
    for seed in range(6):
        fit = aqf.identify(model, simulated_day(seed), THETA0, method=method)
        assert isinstance(fit, FitResult)
        assert fit.converged, fit.message
        assert not any(fit.on_bound)
        assert np.all(np.isfinite(fit.std_errors)) and np.all(fit.std_errors > 0)
        assert fit.n_evaluations >= fit.n_search_evaluations > 0
        assert fit.n_evaluations < 80
        np.testing.assert_array_equal(fit.theta0, THETA0)
        errs.append(relerr(fit.theta))
    assert np.median(errs) < 0.3
    assert max(errs) < 0.7


def test_scoring_escapes_sigma_zero_without_search():
    # sigma -> 0 is a critical point of the likelihood; Fisher scoring is scale-free
    fit = aqf.identify(aqf.Drcm4(), simulated_day(3), THETA0, method="mle", search=None)
    assert fit.converged and fit.search is None and fit.n_search_evaluations == 0
    np.testing.assert_array_equal(fit.start, THETA0)
    assert relerr(fit.theta) < 0.5


def test_search_never_worse_than_theta0_start():
    z = simulated_day(2)
    for method in ("aqf", "mle"):
        a = aqf.identify(aqf.Drcm4(u_star=U_STAR), z, method=method, search=None)
        b = aqf.identify(aqf.Drcm4(u_star=U_STAR), z, method=method, search="grid")
        assert b.objective <= a.objective + 1e-9 * abs(a.objective)


@pytest.mark.parametrize(
    "method,optimizers", [("aqf", ("least_squares", "lbfgsb", "gradient")), ("mle", ("scoring", "lbfgsb", "gradient"))]
)
def test_optimizers_agree_on_an_easy_case(method, optimizers):
    z = simulated_day(5, 2 * 288)  # two days: a well-defined minimum
    fits = [aqf.identify(aqf.Drcm4(), z, method=method, optimizer=o, max_evaluations=400) for o in optimizers]
    for f in fits:
        assert f.converged, (f.optimizer, f.message)
        assert f.optimizer in optimizers
    ref = fits[0]
    for f in fits[1:]:
        np.testing.assert_allclose(f.theta, ref.theta, rtol=2e-2)
        assert abs(f.objective - ref.objective) <= 1e-6 * abs(ref.objective)


def test_on_bound_flag():
    z = simulated_day(1)
    fit = aqf.identify(aqf.Drcm4(), z, method="aqf", bounds=[[1e-6, 1.0], [1e-6, 0.1]])
    assert fit.on_bound == (False, True)
    assert fit.theta[1] == pytest.approx(0.1, rel=1e-6)
    fit = aqf.identify(aqf.Drcm4(), z, (0.1, 0.3), method="mle", bounds=[[0.05, 1.0], [1e-6, 10.0]])
    assert fit.on_bound[0] and fit.theta[0] == pytest.approx(0.05, rel=1e-6)


def test_std_errors_roughly_calibrated():
    # tiny Monte Carlo: the median reported SE within a factor 2 of the spread of theta_hat
    for method in ("aqf", "mle"):
        th, se = [], []
        for seed in range(100, 124):
            f = aqf.identify(aqf.Drcm4(), simulated_day(seed), method=method)
            th.append(f.theta)
            se.append(f.std_errors)
        th, se = np.array(th), np.array(se)
        sd = 1.4826 * np.median(np.abs(th - np.median(th, axis=0)), axis=0)
        ratio = np.median(se, axis=0) / sd
        assert np.all(ratio > 0.5) and np.all(ratio < 2.0), (method, ratio)


def test_fisher_information_is_psd_and_matches_gradient_scale():
    z = simulated_day(0)
    problem = prepare(aqf.Drcm4(), z)
    _, run = run_filter(problem, THETA_TRUE)
    info = fisher_information(run)
    assert info.shape == (2, 2)
    np.testing.assert_allclose(info, info.T)
    assert np.all(np.linalg.eigvalsh(info) > 0)
    # the expected information is within a factor 3 of the observed (FD Hessian of -log L)
    h = 1e-5
    H = np.empty((2, 2))
    for i in range(2):
        e = np.zeros(2)
        e[i] = h * THETA_TRUE[i]
        H[:, i] = -(loglikelihood(problem, THETA_TRUE + e).gradient - loglikelihood(problem, THETA_TRUE - e).gradient) / (2 * e[i])
    assert np.all(np.diag(info) / np.diag(H) > 1 / 3) and np.all(np.diag(info) / np.diag(H) < 3)


def test_callback_sees_every_full_evaluation():
    seen = []
    fit = aqf.identify(aqf.Drcm4(), simulated_day(0), callback=lambda th, v: seen.append((th.copy(), v)))
    assert 0 < len(seen) <= fit.n_evaluations - fit.n_search_evaluations
    assert all(np.isfinite(v) for _, v in seen)


@pytest.mark.parametrize(
    "kwargs,exc,field",
    [
        ({"method": "ols"}, InputError, "method"),
        ({"method": "aqf", "optimizer": "scoring"}, InputError, "optimizer"),
        ({"method": "mle", "optimizer": "least_squares"}, InputError, "optimizer"),
        ({"search": "random"}, InputError, "search"),
        ({"burn_in": -1}, InputError, "burn_in"),
        ({"max_evaluations": 0}, InputError, "max_evaluations"),
        ({"bounds": [[0.0, 1.0], [1e-6, 10]]}, ParameterDomainError, "bounds"),
        ({"bounds": [[1e-3, 1e-4], [1e-6, 10]]}, ParameterDomainError, "bounds"),
        ({"bounds": [[1e-6, 1.0]]}, InputError, "bounds"),
        ({"theta0": (0.0, 0.3)}, ParameterDomainError, "theta0"),
        ({"theta0": (0.01, -1.0)}, ParameterDomainError, "theta0"),
        ({"theta0": (2.0, 0.3)}, ParameterDomainError, "theta0"),
        ({"theta0": (0.01,)}, InputError, "theta0"),
    ],
)
def test_error_hierarchy(kwargs, exc, field):
    kwargs = dict(kwargs)
    theta0 = kwargs.pop("theta0", THETA0)
    with pytest.raises(exc) as info:
        aqf.identify(aqf.Drcm4(), simulated_day(0, 64), theta0, **kwargs)
    assert isinstance(info.value, ValueError)
    assert info.value.field == field


def test_missing_samples_are_tolerated():
    z = simulated_day(4).copy()
    z[40:60] = np.nan
    z[200] = np.nan
    for method in ("aqf", "mle"):
        fit = aqf.identify(aqf.Drcm4(), z, method=method)
        assert fit.converged and np.all(np.isfinite(fit.theta))


@pytest.mark.parametrize("method", ["aqf", "mle"])
def test_lbfgsb_stuck_at_theta0_is_not_reported_converged(method):
    # at THETA0 the gradient is O(sigma^2) in log(theta): L-BFGS-B's gtol stops at once;
    # the scale-free stationarity check must refuse to call that converged
    fit = aqf.identify(aqf.Drcm4(), simulated_day(0), THETA0, method=method, optimizer="lbfgsb", search=None)
    if np.allclose(fit.theta, 1e-4, rtol=1e-2):
        assert not fit.converged and "not stationary" in fit.message


def test_aqf_scale_fallback_when_the_gain_saturates():
    # sigma^2 >> R: the AQF is flat in sigma and runs to the bound without the fallback
    z = aqf.simulate(aqf.Drcm4(u_star=U_STAR), (0.05, 0.5), 288, seed=3)
    raw = aqf.identify(aqf.Drcm4(), z, scale_fallback=False)
    fit = aqf.identify(aqf.Drcm4(), z)
    truth = np.array([0.05, 0.5])
    if raw.on_bound[1]:
        assert fit.scale_calibrated and "innovation-variance" in fit.message
    assert not fit.on_bound[1]
    assert np.linalg.norm(fit.theta - truth) / np.linalg.norm(truth) < 0.35
    assert np.all(np.isfinite(fit.std_errors))
    # the paper's setting does not trigger it
    assert not aqf.identify(aqf.Drcm4(), simulated_day(0)).scale_calibrated


def test_every_optimizer_a_method_allows_is_in_the_table():
    from aqf.optimizers import LOCAL_OPTIMIZERS
    from aqf.options import OPTIMIZERS

    assert set(LOCAL_OPTIMIZERS) == {name for names in OPTIMIZERS.values() for name in names}


def test_objective_counts_every_pass_and_memoises_the_last():
    from aqf.objective import Evaluation, Objective

    obj = Objective(prepare(aqf.Drcm4(), simulated_day(0)), "aqf", 0)
    u = np.log(THETA_TRUE)
    ev = obj.evaluate(u)
    assert isinstance(ev, Evaluation) and ev.residuals is not None and ev.info_theta is None
    assert obj.evaluate(u.copy()) is ev and obj.n_evaluations == 1
    obj.value_only(u)
    assert obj.n_evaluations == 2 and obj.n_value_evaluations == 1
    np.testing.assert_allclose(obj.grad_u(u), ev.grad_theta * THETA_TRUE)


# -- the start search: a descent over the model's plan ------------------------------------
def _all_candidate_values(model, z, method):
    """theta0's value and every candidate's, by one lockstep call (the search's own pass)."""
    from aqf.identify import PRIOR_PURPOSE, _plan
    from aqf.objective import Objective

    problem = prepare(model, z, purpose=PRIOR_PURPOSE[method])
    plan = _plan(problem, problem.model.default_bounds())
    values = Objective(problem, method, 0).values_only(np.log(np.vstack([THETA0[None, :], plan.candidates])))
    return plan, values[0], values[1:]


@pytest.mark.parametrize("method", ["aqf", "mle"])
@pytest.mark.parametrize("prior", ["paper", "auto"])
def test_search_start_is_a_minimum_of_its_plan_with_fewer_passes(method, prior):
    # where the descent stops, no neighbour of the start and not theta0 is better; it evaluates
    # fewer candidates than the plan holds, and on these days it finds the best of them all
    model = aqf.Drcm4(u_star=U_STAR, prior=prior) if prior == "paper" else aqf.Drcm4()
    for seed in range(4):
        z = simulated_day(seed)
        fit = aqf.identify(model, z, THETA0, method=method)
        plan, v0, values = _all_candidate_values(model, z, method)
        k = int(np.argmin(np.max(np.abs(np.log(plan.candidates) - np.log(fit.start)), axis=1)))
        np.testing.assert_allclose(fit.start, plan.candidates[k], rtol=1e-12)
        assert values[k] < v0
        assert all(values[k] <= values[j] for j in plan.neighbours[k])
        assert fit.n_search_evaluations < 1 + len(plan.candidates)
        assert k == int(np.argmin(values))


def test_grid_plan_is_the_eight_neighbourhood_of_the_grid():
    from aqf.models.prior import FIRST_CELLS, GRID_LAMBDA_TAU, GRID_SIGMA_FACTORS, grid_plan

    rows, cols = len(GRID_LAMBDA_TAU), len(GRID_SIGMA_FACTORS)
    cand = np.ones((1 + rows * cols + 2, 2))  # the moment row, the grid, two rows beyond it
    plan = grid_plan(cand)
    cell = {1 + cols * i + j: (i, j) for i in range(rows) for j in range(cols)}
    assert plan.neighbours[0] == () and plan.neighbours[-1] == plan.neighbours[-2] == ()
    for k, (i, j) in cell.items():
        expected = {c for c, (a, b) in cell.items() if max(abs(a - i), abs(b - j)) == 1}
        assert set(plan.neighbours[k]) == expected
        assert all(k in plan.neighbours[c] for c in expected)  # symmetric
    assert plan.first == (0,) + tuple(1 + cols * i + j for i, j in FIRST_CELLS) + (len(cand) - 2, len(cand) - 1)


def test_drift_plan_is_the_plan_per_drift_value_with_twins():
    model = aqf.Drcm(drift=True)
    z = simulated_day(0)
    base, plan = aqf.Drcm4().search_plan(z), model.search_plan(z)
    c = len(base.candidates)
    np.testing.assert_array_equal(plan.candidates, model.search_candidates(z))
    np.testing.assert_array_equal(plan.candidates[:c, :2], base.candidates)
    np.testing.assert_array_equal(plan.candidates[c:, :2], base.candidates)
    assert plan.first == base.first + tuple(c + k for k in base.first)
    for i in range(c):
        assert set(plan.neighbours[i]) == set(base.neighbours[i]) | {c + i}
        assert set(plan.neighbours[c + i]) == {c + k for k in base.neighbours[i]} | {i}


def test_a_plan_of_every_candidate_has_every_candidate_evaluated():
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).parent))
    from reference.ar1_level import Ar1Level

    model = Ar1Level()
    z = aqf.simulate(Ar1Level(u_star=36.0), (0.01, 0.3), 288, seed=1)
    fit = aqf.identify(model, z)
    assert fit.n_search_evaluations == 1 + len(model.search_plan(z).candidates)


def test_search_keeps_out_of_the_large_sigma_valley():
    # seed 2, prior "paper": least squares from theta0 alone ends far down the valley of J
    # toward large sigma (docs/accuracy.md, section 1); the search starts it in the basin of
    # the grid's minimum, at a lower J
    model = aqf.Drcm4(u_star=U_STAR)
    z = simulated_day(2)
    fit = aqf.identify(model, z, THETA0)
    plan, _, values = _all_candidate_values(model, z, "aqf")
    assert fit.converged and fit.theta[1] < 1.0
    np.testing.assert_allclose(fit.start, plan.candidates[int(np.argmin(values))], rtol=1e-12)


def test_scoring_with_R_estimated_costs_under_twice_R_known():
    # the secant term makes Fisher scoring converge superlinearly (it zig-zagged along the
    # valley with R estimated: 21 iterations on this series, against 6 now)
    z = aqf.simulate(aqf.Drcm4(u_star=U_STAR), THETA_TRUE, 288, seed=20260101)
    est = aqf.identify(aqf.Drcm4(R="estimate"), z, method="mle")
    known = aqf.identify(aqf.Drcm4(), z, method="mle")
    assert est.converged and known.converged
    assert est.n_evaluations < 2 * known.n_evaluations
    assert est.n_iterations <= 10 and known.n_iterations <= 10
