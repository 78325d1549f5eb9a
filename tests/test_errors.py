"""Bad input: the right exception class from aqf.errors (a ValueError), a message and a
``field`` naming the input, raised before any filter pass; never a NaN result or a hang."""

from __future__ import annotations

import time

import numpy as np
import pytest

import aqf
from aqf.errors import AqfError, InputError, ParameterDomainError, SeriesTooShortError, UnobservableError
from constants import SEED_DAY, THETA0, THETA_TRUE, U_STAR

MODEL = aqf.Drcm4(u_star=U_STAR)
Z = aqf.simulate(MODEL, THETA_TRUE, 288, seed=SEED_DAY)
W_S = 4  # AQF window of the 4dDRCM


@pytest.fixture
def no_filter(monkeypatch):
    """Fail the test if any filter pass starts: validation must come first."""

    def boom(*args, **kwargs):
        raise AssertionError("a filter pass started before the input was validated")

    import aqf._kernels
    import aqf.functional
    import aqf.udfilter

    monkeypatch.setattr(aqf._kernels, "ud_filter_fast", boom)
    monkeypatch.setattr(aqf.udfilter, "ud_filter", boom)
    monkeypatch.setattr(aqf.functional, "ud_filter", boom)


def _check(exc_info, cls, field):
    err = exc_info.value
    assert type(err) is cls or isinstance(err, cls)
    assert isinstance(err, ValueError) and isinstance(err, AqfError)
    assert err.field == field
    assert field in str(err)


BAD_SERIES = [
    ("window", Z[: W_S - 1], SeriesTooShortError),  # fewer samples than the AQF window
    ("min_samples", Z[: aqf.min_samples(MODEL) - 1], SeriesTooShortError),
    ("mostly_missing", np.r_[Z[:5], np.full(40, np.nan)], SeriesTooShortError),  # 5 measured < 8
    ("all_nan", np.full(100, np.nan), SeriesTooShortError),
    ("empty", np.array([]), SeriesTooShortError),
    ("inf", np.r_[Z[:50], np.inf, Z[51:100]], InputError),
    ("minus_inf", np.r_[-np.inf, Z[1:100]], InputError),
    ("two_columns", np.stack([Z, Z], axis=1), InputError),
    ("three_dims", Z.reshape(2, 144, 1), InputError),
    ("scalar", 36.5, InputError),
    ("strings", ["36.5", "a"], InputError),
    ("none", None, InputError),
]


@pytest.mark.parametrize("name,z,cls", BAD_SERIES, ids=[c[0] for c in BAD_SERIES])
def test_identify_rejects_bad_series(no_filter, name, z, cls):
    with pytest.raises(cls) as exc:
        aqf.identify(MODEL, z, theta0=THETA0)
    _check(exc, cls, "z")


@pytest.mark.parametrize("name,z,cls", BAD_SERIES, ids=[c[0] for c in BAD_SERIES])
def test_aqf_and_likelihood_reject_bad_series(no_filter, name, z, cls):
    for f in (aqf.aqf_value, aqf.aqf_value_and_gradient, aqf.loglikelihood):
        with pytest.raises(cls) as exc:
            f(MODEL, THETA_TRUE, z)
        _check(exc, cls, "z")


def test_min_samples_is_enough():
    n = aqf.min_samples(MODEL)
    assert n >= W_S
    assert np.isfinite(aqf.aqf_value(MODEL, THETA_TRUE, Z[:n]))


BAD_THETA0 = [
    ("lambda_zero", (0.0, 0.3), ParameterDomainError),
    ("lambda_negative", (-1e-3, 0.3), ParameterDomainError),
    ("sigma_zero", (1e-3, 0.0), ParameterDomainError),
    ("sigma_negative", (1e-3, -0.3), ParameterDomainError),
    ("nan", (np.nan, 0.3), ParameterDomainError),
    ("inf", (1e-3, np.inf), ParameterDomainError),
    ("too_many", (1e-3, 0.3, 1.0), InputError),
    ("too_few", (1e-3,), InputError),
    ("strings", ("a", "b"), InputError),
    ("above_bounds", (2.0, 0.3), ParameterDomainError),  # default lambda bound is 1
    ("below_bounds", (1e-7, 0.3), ParameterDomainError),  # default lower bound is 1e-6
]


@pytest.mark.parametrize("name,theta0,cls", BAD_THETA0, ids=[c[0] for c in BAD_THETA0])
def test_identify_rejects_bad_theta0(no_filter, name, theta0, cls):
    with pytest.raises(cls) as exc:
        aqf.identify(MODEL, Z, theta0=theta0)
    _check(exc, cls, "theta0")


def test_theta0_outside_explicit_bounds(no_filter):
    with pytest.raises(ParameterDomainError) as exc:
        aqf.identify(MODEL, Z, theta0=THETA0, bounds=[[1e-3, 1.0], [1e-3, 1.0]])
    _check(exc, ParameterDomainError, "theta0")


BAD_BOUNDS = [
    ("low_equals_high", [[1e-3, 1e-3], [1e-6, 10.0]], ParameterDomainError),
    ("low_above_high", [[1e-6, 1.0], [5.0, 1.0]], ParameterDomainError),
    ("low_zero", [[0.0, 1.0], [1e-6, 10.0]], ParameterDomainError),
    ("low_negative", [[1e-6, 1.0], [-1.0, 10.0]], ParameterDomainError),
    ("flat", [1e-6, 1.0], InputError),
    ("three_pairs", [[1e-6, 1.0]] * 3, InputError),
    ("nan", [[np.nan, 1.0], [1e-6, 10.0]], InputError),
    ("inf", [[1e-6, np.inf], [1e-6, 10.0]], InputError),
    ("strings", [["a", "b"], ["c", "d"]], InputError),
]


@pytest.mark.parametrize("name,bounds,cls", BAD_BOUNDS, ids=[c[0] for c in BAD_BOUNDS])
def test_identify_rejects_bad_bounds(no_filter, name, bounds, cls):
    with pytest.raises(cls) as exc:
        aqf.identify(MODEL, Z, theta0=THETA0, bounds=bounds)
    _check(exc, cls, "bounds")


@pytest.mark.parametrize("theta", [(0.0, 0.3), (-1.0, 0.3), (0.01, 0.0), (0.01, -1.0), (np.nan, 0.3)])
def test_functional_rejects_theta_outside_domain(no_filter, theta):
    for f in (aqf.aqf_value, aqf.aqf_value_and_gradient, aqf.loglikelihood):
        with pytest.raises(ParameterDomainError) as exc:
            f(MODEL, theta, Z)
        _check(exc, ParameterDomainError, "theta")


def test_other_arguments(no_filter):
    with pytest.raises(InputError) as exc:
        aqf.identify(MODEL, Z, method="least_squares")
    _check(exc, InputError, "method")
    with pytest.raises(InputError) as exc:
        aqf.identify(MODEL, Z, burn_in=-1)
    _check(exc, InputError, "burn_in")


def test_burn_in_longer_than_series():
    with pytest.raises(SeriesTooShortError) as exc:
        aqf.aqf_value(MODEL, THETA_TRUE, Z[:20], burn_in=100)
    _check(exc, SeriesTooShortError, "burn_in")


@pytest.mark.parametrize(
    "kwargs,field,cls",
    [
        ({"tau": -5.0}, "tau", InputError),
        ({"R": float("nan")}, "R", InputError),
        ({"period": 0.0}, "period", InputError),
        ({"tau": 720.0}, "period", UnobservableError),  # tau = period / 2: det W = 0
        ({"prior": "bogus"}, "prior", InputError),
        ({"prior": "paper"}, "prior", InputError),  # "paper" needs u_star
        ({"x0bar": np.zeros(4), "Pi0": -np.eye(4)}, "Pi0", aqf.NotPositiveDefiniteError),
        ({"x0bar": np.zeros(3), "Pi0": np.eye(4)}, "x0bar", InputError),
        ({"tau": 1e308}, "tau", InputError),  # 2 pi tau / period: no longer a meaningful angle
        ({"tau": float("inf")}, "tau", InputError),
        ({"tau": float("nan")}, "tau", InputError),
        ({"period": 5e-324}, "period", InputError),  # 2 pi / period overflows
        ({"period": float("inf")}, "period", InputError),
        ({"period": float("nan")}, "period", InputError),
    ],
)
def test_model_construction_errors(kwargs, field, cls):
    with pytest.raises(cls) as exc:
        aqf.Drcm4(**kwargs)
    err = exc.value
    assert isinstance(err, ValueError) and isinstance(err, AqfError)
    assert err.field == field and field in str(err)


def test_all_missing_but_one_window_never_nan():
    """Gaps everywhere but a handful of samples: a finite value or a SeriesTooShortError."""
    z = np.full(200, np.nan)
    z[[3, 50, 51, 52, 120, 121, 122, 199]] = Z[:8]
    t0 = time.perf_counter()
    try:
        J, G = aqf.aqf_value_and_gradient(MODEL, THETA_TRUE, z)
    except SeriesTooShortError:
        pass
    else:
        assert np.isfinite(J) and np.all(np.isfinite(G))
    assert time.perf_counter() - t0 < 30


def test_exception_hierarchy():
    for cls in (InputError, SeriesTooShortError, ParameterDomainError, UnobservableError, aqf.NotPositiveDefiniteError):
        assert issubclass(cls, ValueError) and issubclass(cls, AqfError)
    assert issubclass(SeriesTooShortError, InputError) and issubclass(ParameterDomainError, InputError)
    assert issubclass(aqf.NotPositiveDefiniteError, np.linalg.LinAlgError)


def test_window_check_independent_of_min_samples():
    """A model family that accepts very short series still needs one AQF window (s = 4)."""

    class Lenient(aqf.Drcm4):
        def min_samples(self) -> int:
            return 1

    model = Lenient(u_star=U_STAR)
    with pytest.raises(SeriesTooShortError, match=r"window s = 4") as exc:
        aqf.prepare(model, Z[:3])
    _check(exc, SeriesTooShortError, "z")
    assert np.isfinite(aqf.aqf_value(model, THETA_TRUE, Z[:4]))


@pytest.mark.parametrize("kwargs,field", [({"tau": 1e308}, "tau"), ({"tau": float("inf")}, "tau"),
                                          ({"period": float("nan")}, "period"), ({"period": 5e-324}, "period"),
                                          ({"tau": 1e308, "harmonics": 3}, "tau"), ({"tau": 2e9, "harmonics": 12}, "tau")])
def test_harmonic_model_huge_tau_or_period_names_the_field(kwargs, field):
    """aqf.Drcm: the rotation of every harmonic must be a finite, meaningful angle."""
    with pytest.raises(InputError) as exc:
        aqf.Drcm(**kwargs)
    assert exc.value.field == field and field in str(exc.value)
