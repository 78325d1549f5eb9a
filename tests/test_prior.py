"""The data-derived priors: cosinor, "auto", "diffuse", the moment start and the search candidates."""

from __future__ import annotations

import numpy as np
import pytest

import aqf
from aqf.models.prior import (
    FILTER_INFLATION,
    LIKELIHOOD_INFLATION,
    auto_prior,
    cosinor_fit,
    moment_theta,
    search_candidates,
)

from constants import THETA_TRUE, U_STAR

TAU, PERIOD, R = 5.0, 1440.0, 0.125**2


def test_cosinor_recovers_a_noiseless_cosine_with_gaps():
    k = np.arange(400)
    ph = 2 * np.pi * TAU * k / PERIOD
    z = 36.2 + 0.7 * np.cos(ph) - 0.4 * np.sin(ph)
    z[50:80] = np.nan
    coef, cov, rv = cosinor_fit(z, TAU, PERIOD)
    np.testing.assert_allclose(coef, [36.2, 0.7, -0.4], atol=1e-10)
    assert rv < 1e-20 and np.all(np.diag(cov) >= 0)


def test_auto_prior_maps_the_cosinor_to_the_rotation_pair():
    z = aqf.simulate(aqf.Drcm4(u_star=U_STAR), THETA_TRUE, 288, seed=0)
    (M, a, b), _, _ = cosinor_fit(z, TAU, PERIOD)
    x0bar, Pi0 = auto_prior(z, tau=TAU, period=PERIOD, R=R)
    assert x0bar[0] + x0bar[1] == pytest.approx(a)
    assert x0bar[0] - x0bar[1] == pytest.approx(b)
    assert x0bar[2] == 0.0 and x0bar[3] == pytest.approx(M)
    assert np.all(np.diag(Pi0) >= 0.05**2) and np.count_nonzero(Pi0 - np.diag(np.diag(Pi0))) == 0
    # the cosinor of a day with eq. 5's phase: x1 + x2 ~ 0, x1 - x2 ~ 1, mean ~ 36
    assert abs(M - 36.0) < 0.3 and abs(a) < 0.4 and abs(b - 1.0) < 0.4
    _, Pi_l = auto_prior(z, tau=TAU, period=PERIOD, R=R, inflation=LIKELIHOOD_INFLATION)
    assert LIKELIHOOD_INFLATION > FILTER_INFLATION
    assert np.all(np.diag(Pi_l) >= np.diag(Pi0)) and Pi_l[3, 3] > Pi0[3, 3]


def test_prior_for_each_purpose():
    z = aqf.simulate(aqf.Drcm4(u_star=U_STAR), THETA_TRUE, 288, seed=1)
    auto = aqf.Drcm4()
    assert auto.prior == "auto" and auto.stationary_deviation
    r = auto.prior_for("aqf", z)
    lp = auto.prior_for("likelihood", z)
    ep = auto.prior_for("estimate", z)
    assert r.prior == lp.prior == ep.prior == "explicit" and lp.stationary_deviation and ep.stationary_deviation
    np.testing.assert_allclose(lp.x0bar, r.x0bar)
    np.testing.assert_allclose(ep.x0bar, r.x0bar)
    assert lp.Pi0[3, 3] > r.Pi0[3, 3]
    np.testing.assert_allclose(ep.Pi0, np.diag([1.0, 1.0, 1.0, 4.0]))  # Pi0[2, 2] follows sigma^2
    assert r.prior_for("likelihood", z) is r  # a resolved prior stays as it is
    paper = aqf.Drcm4(u_star=U_STAR)
    for purpose in ("likelihood", "estimate"):
        np.testing.assert_allclose(paper.prior_for(purpose, z).Pi0, paper.prior_for("aqf", z).Pi0)
    np.testing.assert_allclose(paper.prior_for("aqf", z).x0bar, [0.5, -0.5, 0.0, 36.0])
    diffuse = aqf.Drcm4(prior="diffuse").prior_for("aqf", z)
    np.testing.assert_allclose(diffuse.Pi0, np.diag([1.0, 1.0, 1.0, 4.0]))
    assert diffuse.x0bar[:3].tolist() == [0.0, 0.0, 0.0] and abs(diffuse.x0bar[3] - 36.0) < 1.0


def test_prior_for_an_unknown_purpose_names_the_field():
    with pytest.raises(aqf.InputError) as info:
        aqf.Drcm4().prior_for("smooth", np.zeros(8))
    assert info.value.field == "purpose"


def test_moment_theta_is_a_sensible_start():
    z = aqf.simulate(aqf.Drcm4(u_star=U_STAR), THETA_TRUE, 288 * 20, seed=7)
    th = moment_theta(z, tau=TAU, period=PERIOD, R=R)
    np.testing.assert_allclose(th, THETA_TRUE, rtol=0.35)
    # one day and gaps: still positive and finite
    z1 = z[:288].copy()
    z1[10:40] = np.nan
    th1 = moment_theta(z1, tau=TAU, period=PERIOD, R=R)
    assert np.all(np.isfinite(th1)) and np.all(th1 > 0)
    # white noise: no positive autocorrelation, still a finite start
    w = 36.0 + 0.125 * np.random.default_rng(0).standard_normal(288)
    assert np.all(np.isfinite(moment_theta(w, tau=TAU, period=PERIOD, R=R)))


def test_search_candidates_are_inside_the_bounds():
    z = aqf.simulate(aqf.Drcm4(u_star=U_STAR), THETA_TRUE, 288, seed=2)
    c = aqf.Drcm4().search_candidates(z)
    b = aqf.Drcm4().default_bounds()
    assert c.shape == (13, 2)
    assert np.all(c >= b[:, 0]) and np.all(c <= b[:, 1])
    raw = search_candidates(z, tau=TAU, period=PERIOD, R=R)
    assert raw.shape == (13, 2) and np.all(raw > 0)


@pytest.mark.parametrize("method", ["aqf", "mle"])
def test_auto_prior_makes_identification_invariant_to_level_and_phase(method):
    # the cosinor regressors span the deterministic part (x4 and the 24 h wave) exactly, so
    # with the "auto" prior the innovations do not depend on u* or the circadian phase
    z = aqf.simulate(aqf.Drcm4(u_star=U_STAR), THETA_TRUE, 288, seed=4)
    k = np.arange(z.size)
    ph = 2 * np.pi * TAU * k / PERIOD
    z2 = z + 1.3 + 0.4 * np.cos(ph + 1.1)
    a = aqf.identify(aqf.Drcm4(), z, method=method)
    b = aqf.identify(aqf.Drcm4(), z2, method=method)
    np.testing.assert_allclose(b.theta, a.theta, rtol=1e-5)


@pytest.mark.parametrize("R", [0.125**2, "estimate"])
def test_the_estimate_prior_is_the_filter_prior_with_the_diffuse_covariance(R):
    """prior_for("estimate") of "auto" is prior_for("aqf") with Pi0 = diag(1, 1, 1, 4) and the
    stationary deviation, every field and array bit for bit (made in one step)."""
    from dataclasses import fields, replace

    z = aqf.simulate(aqf.Drcm4(u_star=U_STAR), THETA_TRUE, 288, seed=12)
    z[40:52] = np.nan
    model = aqf.Drcm4(R=R)
    expected = replace(model.prior_for("aqf", z), Pi0=np.diag([1.0, 1.0, 1.0, 4.0]), stationary_deviation=True)
    got = model.prior_for("estimate", z)
    for f in fields(got):
        a, b = getattr(got, f.name), getattr(expected, f.name)
        if isinstance(a, np.ndarray):
            assert a.tobytes() == b.tobytes(), f.name
        else:
            assert a == b, f.name


def test_the_moment_line_is_np_polyfit_bit_for_bit():
    from aqf.models.prior import _line

    rng = np.random.default_rng(5)
    for _ in range(500):
        n = int(rng.integers(2, 13))
        x, y = np.arange(1.0, n + 1.0), rng.standard_normal(n) * 10 ** rng.uniform(-3, 1)
        assert _line(x, y).tolist() == np.polyfit(x, y, 1).tolist()


@pytest.mark.parametrize("gaps", [False, True])
def test_the_moment_estimate_from_the_cosinor_residuals_is_the_one_from_its_coefficients(gaps):
    """moment_theta with the coefficients given recomputes the residuals with the design; the
    search's path reuses the cosinor's own residuals and a design made once per length."""
    z = aqf.simulate(aqf.Drcm4(u_star=U_STAR), THETA_TRUE, 288, seed=17)
    if gaps:
        z[40:70] = np.nan
    coef, _, _ = cosinor_fit(z, TAU, PERIOD)
    with_coef = moment_theta(z, tau=TAU, period=PERIOD, R=R, coef=coef)
    assert moment_theta(z, tau=TAU, period=PERIOD, R=R).tolist() == with_coef.tolist()
    assert search_candidates(z, tau=TAU, period=PERIOD, R=R)[0].tolist() == with_coef.tolist()


@pytest.mark.parametrize("prior", ["paper", "diffuse", "auto"])
@pytest.mark.parametrize("purpose", ["aqf", "likelihood", "estimate"])
def test_the_resolved_prior_is_what_replace_gives(prior, purpose):
    """prior_for builds the resolved model without its __post_init__ checks: the same fields
    as dataclasses.replace, which runs them."""
    from dataclasses import fields, replace

    model = aqf.Drcm4(u_star=U_STAR, prior=prior) if prior == "paper" else aqf.Drcm4(prior=prior)
    z = aqf.simulate(aqf.Drcm4(u_star=U_STAR), THETA_TRUE, 288, seed=3)
    resolved = model.prior_for(purpose, z)
    checked = replace(resolved, x0bar=np.array(resolved.x0bar), Pi0=np.array(resolved.Pi0))
    for f in fields(aqf.Drcm4):
        a, b = getattr(resolved, f.name), getattr(checked, f.name)
        assert (np.array_equal(a, b) and not a.flags.writeable) if isinstance(a, np.ndarray) else a == b, f.name
    assert resolved.system(np.array(THETA_TRUE)).Pi0.tolist() == checked.system(np.array(THETA_TRUE)).Pi0.tolist()


def test_a_prior_that_fails_its_checks_is_refused_naming_it():
    """What prior_for resolves without __post_init__ is checked for the two rules that can
    fail (x0bar finite, a positive diagonal of Pi0); a failure raises the usual error."""
    model = aqf.Drcm4(prior="auto")
    with pytest.raises(aqf.InputError) as e:
        model._explicit(np.array([np.nan, 0.0, 0.0, 36.0]), np.eye(4))
    assert e.value.field == "x0bar"
    with pytest.raises(aqf.errors.NotPositiveDefiniteError) as e:
        model._explicit(np.zeros(4), np.diag([1.0, 0.0, 1.0, 1.0]))
    assert e.value.field == "Pi0"
