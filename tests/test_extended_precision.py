"""AQF value and gradient against a 50-digit mpmath reference (tests/reference/mp_kalman.py).

The case that matters is theta0 = (1e-4, 1e-4), the paper's starting point, with the
"paper" prior (aqf.Drcm4(u_star=36.0)): cond(W) ~ 1e8 there (docs/method.md section 3.4). Our AQF
(the UD filter in original coordinates, mapped with W and dW) must agree with the exact
value to RTOL_EXTENDED = 1e-6; a filter run naively on the DSOM matrices
(Phi* = W Phi W^-1, ... from aqf.observability.standard_observable_form) must not.

Data: one seeded simulated day, aqf.simulate(aqf.Drcm4(u_star=36.0), (0.01, 0.3), 288,
seed=20260101), N = 288 (the mpmath pass takes ~1 s per theta).

Measured on this machine (seed 20260101, N = 288), relative errors vs mpmath:
  theta0: J 5.5e-14, dJ (2.5e-12, 5.4e-11); true theta: J 1.3e-14, dJ (1.1e-12, 3.5e-12)
  conventional KF in original coordinates: theta0 J 5.7e-14, dJ (6.0e-13, 6.4e-13)
  DSOM path at theta0: UD filter J 4.3e-2, dJ (1.4e4, 0.53); KF J 3.8e-2, dJ (1.4e4, 0.48)
  DSOM path at the true theta: UD J 1.5e-7, dJ (1.9e-5, 1.7e-5)
"""

from __future__ import annotations

import numpy as np
import pytest

import aqf
from aqf.kalman import kalman_predictor
from aqf.lqg import LqgSystem
from aqf.observability import standard_observable_form
from reference.mp_kalman import mp_aqf, mp_aqf_fd_gradient, mp_drcm4_system, mp_loglik
from tolerances import MP_DPS, RTOL_EXTENDED, RTOL_FILTER_VS_KF, RTOL_MP_SELF
from constants import N_DAY, SEED_DAY, THETA0, THETA_TRUE, U_STAR

#: hashable: the keys of the mpmath reference values
THETA_TRUE, THETA0 = tuple(THETA_TRUE.tolist()), tuple(THETA0.tolist())


@pytest.fixture(params=["kernels", "reference"])
def path(request):
    """The compiled kernels (default) and the numpy reference (aqf.backend.use_reference)."""
    with aqf.backend.use_backend(request.param):
        yield request.param


@pytest.fixture(scope="module")
def exact(day):
    """{theta: (J, dJ)} in 50 digits, rounded to float at the end."""
    out = {}
    for theta in (THETA0, THETA_TRUE):
        S = mp_drcm4_system(day.model, theta, dps=MP_DPS)
        J, G = mp_aqf(S, day.z[:, 0])
        out[theta] = (float(J), np.array([float(g) for g in G]))
    return out


def _rel(a, b):
    return np.abs(np.asarray(a) - np.asarray(b)) / np.abs(np.asarray(b))


@pytest.mark.parametrize("theta", [THETA0, THETA_TRUE], ids=["theta0", "true"])
def test_aqf_value_and_gradient_vs_mpmath(day, exact, theta, path, record_property):
    J, G = aqf.aqf_value_and_gradient(day, np.array(theta))
    Je, Ge = exact[theta]
    err_J, err_G = float(_rel(J, Je)), _rel(G, Ge)
    record_property("rel_err_J", err_J)
    record_property("rel_err_dJ", err_G.tolist())
    print(f"\n[{path}] theta={theta}: rel err J {err_J:.2e}, dJ {err_G[0]:.2e} {err_G[1]:.2e}")
    assert err_J < RTOL_EXTENDED
    assert np.all(err_G < RTOL_EXTENDED)


def test_w_is_badly_conditioned_at_theta0(day):
    """The premise of this module: cond(W) ~ 1e8 at theta0, ~1e6 at the true theta."""
    c0 = np.linalg.cond(standard_observable_form(day.model.system(np.array(THETA0))).W)
    c1 = np.linalg.cond(standard_observable_form(day.model.system(np.array(THETA_TRUE))).W)
    assert 3e7 < c0 < 3e8 and 3e5 < c1 < 3e6


def test_mpmath_reference_is_self_consistent(day):
    """The mpmath sensitivity recursion == mpmath central differences (step 1e-15 relative,
    truncation ~1e-30) on the first 48 samples: validates the reference's gradient."""
    z = day.z[:48, 0]
    for theta in (THETA0, THETA_TRUE):
        _, G = mp_aqf(mp_drcm4_system(day.model, theta, dps=MP_DPS), z)
        Gfd = mp_aqf_fd_gradient(day.model, theta, z, dps=MP_DPS)
        for g, gfd in zip(G, Gfd):
            assert abs((g - gfd) / gfd) < RTOL_MP_SELF


def _dsom_system(S: LqgSystem) -> LqgSystem:
    """S in DSOM coordinates x* = W x, formed naively: Phi* = W Phi W^-1, Gamma* = W Gamma,
    H* = H W^-1, x0bar* = W x0bar, Pi0* = W Pi0 W^T, with the chain-rule derivatives."""
    f = standard_observable_form(S)
    W, dW = f.W, f.dW
    Pi0s = W @ S.Pi0 @ W.T
    dPi0s = np.stack([dW[i] @ S.Pi0 @ W.T + W @ S.dPi0[i] @ W.T + W @ S.Pi0 @ dW[i].T for i in range(S.p)])
    return LqgSystem(
        f.Phi, f.Gamma, f.H, S.Q, S.R, W @ S.x0bar, 0.5 * (Pi0s + Pi0s.T),
        f.dPhi, f.dGamma, f.dH, S.dQ, S.dR, dW @ S.x0bar, 0.5 * (dPi0s + np.swapaxes(dPi0s, 1, 2)),
    )  # fmt: skip


def _aqf_dsom(S_star: LqgSystem, z: np.ndarray, filt):
    """eps[t] = Z_t - g*[t] (eq. 15 in DSOM coordinates), deps = -dg* (eq. 21)."""
    T = z.shape[0] - 3
    run = filt(S_star, z)
    zwin = np.stack([z[k : k + T, 0] for k in range(4)], axis=1)
    eps, deps = zwin - run.g[:T], -run.dg[:, :T]
    return 0.5 * np.sum(eps**2) / T, np.einsum("tr,ptr->p", eps, deps) / T


@pytest.mark.parametrize("filt", [aqf.ud_filter, kalman_predictor], ids=["ud", "kf"])
def test_dsom_path_is_much_less_accurate_at_theta0(day, exact, filt, record_property):
    S = day.model.system(np.array(THETA0))
    Jd, Gd = _aqf_dsom(_dsom_system(S), day.z, filt)
    J, G = aqf.aqf_value_and_gradient(day, np.array(THETA0))
    Je, Ge = exact[THETA0]
    ours_J, ours_G = float(_rel(J, Je)), float(np.max(_rel(G, Ge)))
    dsom_J, dsom_G = float(_rel(Jd, Je)), float(np.max(_rel(Gd, Ge)))
    record_property("dsom_rel_err_J", dsom_J)
    record_property("dsom_rel_err_dJ", dsom_G)
    print(f"\nDSOM ({filt.__name__}) at theta0: rel err J {dsom_J:.2e}, max dJ {dsom_G:.2e}; ours {ours_J:.2e}, {ours_G:.2e}")
    assert ours_J < RTOL_EXTENDED and ours_G < RTOL_EXTENDED
    # measured J 4e-2 and dJ 1e4 for this seed (1e-3 .. 1e-1 and 2e2 .. 2e4 over seeds 1-3):
    # assert only orders of magnitude below what is seen, and far above our error
    assert dsom_J > 1e-4 and dsom_G > 1e-1
    assert dsom_J > 1e6 * ours_J


def test_dsom_path_agrees_when_well_conditioned(day):
    """Sanity of the DSOM construction itself: at theta = (1, 2) (cond(W) ~ 2e4) the DSOM
    path and ours agree to ~cond(W)^2 eps, so the theta0 loss is conditioning, not a bug."""
    theta = np.array([1.0, 2.0])
    S = day.model.system(theta)
    Jd, Gd = _aqf_dsom(_dsom_system(S), day.z, aqf.ud_filter)
    J, G = aqf.aqf_value_and_gradient(day, theta)
    assert abs(Jd - J) / J < 1e-6 and np.max(np.abs(Gd - G) / np.abs(G)) < 1e-4


@pytest.mark.parametrize("theta", [THETA0, THETA_TRUE], ids=["theta0", "true"])
def test_loglikelihood_vs_mpmath(day, theta, path):
    ll = aqf.loglikelihood(day, np.array(theta))
    v, g = mp_loglik(mp_drcm4_system(day.model, theta, dps=MP_DPS), day.z[:, 0])
    assert abs(ll.value - float(v)) / abs(float(v)) < RTOL_FILTER_VS_KF
    assert np.all(_rel(ll.gradient, [float(x) for x in g]) < RTOL_EXTENDED)


CORNERS = [(1e-6, 1e-6), (1e-6, 0.3), (1e-5, 1e-4), (0.01, 1e-6), (1.0, 10.0)]


@pytest.mark.parametrize("prior", ["paper", "auto"])
@pytest.mark.parametrize("theta", CORNERS, ids=[f"{a:g},{b:g}" for a, b in CORNERS])
def test_aqf_vs_mpmath_at_domain_corners(theta, prior):
    """Corners of the default bounds ([1e-6, 1] x [1e-6, 10]), where cond(W) reaches 1e10,
    on the first 96 samples of the day; measured worst relative error 5.3e-9 (dJ/dsigma
    at (1e-6, 1e-6), "auto" prior)."""
    model = aqf.Drcm4(u_star=36.0) if prior == "paper" else aqf.Drcm4()
    z = aqf.simulate(aqf.Drcm4(u_star=U_STAR), THETA_TRUE, N_DAY, seed=SEED_DAY)[:96]
    problem = aqf.prepare(model, z)
    J, G = aqf.aqf_value_and_gradient(problem, np.array(theta))
    Je, Ge = mp_aqf(mp_drcm4_system(problem.model, theta, dps=MP_DPS), problem.z[:, 0])
    assert float(_rel(J, float(Je))) < RTOL_EXTENDED
    assert np.all(_rel(G, [float(g) for g in Ge]) < RTOL_EXTENDED)


def test_conventional_kf_in_original_coordinates_is_accurate_at_theta0(day, exact):
    """The "percent-level errors" (docs/method.md section 3.4) of a conventional KF near lambda = 1e-4
    concern the DSOM coordinates (test above); in the original coordinates, mapped with
    W and dW like ours, the conventional KF is as accurate as the UD filter here
    (measured J 5.7e-14, dJ 6.4e-13)."""
    from reference.systems import aqf_from_kalman

    Jk, Gk = aqf_from_kalman(day.model.system(np.array(THETA0)), day.z)
    Je, Ge = exact[THETA0]
    assert float(_rel(Jk, Je)) < RTOL_EXTENDED and np.all(_rel(Gk, Ge) < RTOL_EXTENDED)
