"""Tolerances of the numerical tests, defined once per kind of comparison.

Each constant says what kind of agreement it certifies and why the number is what it is.
Tests import these names; a test never invents its own tolerance for one of these kinds.
"""

#: Pure algebra in float64 on well-conditioned inputs (UD rebuild of a random SPD matrix,
#: MWGS identity A^T Dw A = Adag Ddag Adag^T, closed forms evaluated two ways). Relative to
#: the norm of the result; a few hundred ulps.
RTOL_EXACT_ALGEBRA = 1e-12

#: Two float64 algorithms for the same recursion (UD filter vs the conventional Kalman
#: predictor, vs statsmodels) where the problem is well conditioned (docs/method.md section 13:
#: "to ~1e-9 relative where cond(W) allows").
RTOL_FILTER_VS_KF = 1e-9

#: statsmodels' MLEModel vs our prediction-error log-likelihood (docs/method.md section 13: ~1e-12).
#: Measured on the seeded day: 7.7e-15 at the true theta, 5.7e-14 at theta0 (where log L
#: is a sum of 288 terms of both signs), 3.9e-16 at (0.1, 1.0).
RTOL_LOGLIK_STATSMODELS = 1e-12

#: Analytic derivative vs Richardson-extrapolated central differences (error O(h^4) plus
#: roundoff eps * |f| / h). Steps are chosen per test near the optimum for that test.
RTOL_FD = 1e-6

#: Difference quotients of J at theta0 = (1e-4, 1e-4): J itself carries ~1e-14 relative
#: roundoff noise there (it sums 285 windows of a filter with cond(W) ~ 1e8) while the
#: gradient is ~1e-3 of J, so no step gives better than ~1e-5 (measured: 4e-6 to 6e-5
#: over relative steps 1e-3..3e-2). The stringent check at theta0 is the mpmath one.
RTOL_FD_THETA0 = 1e-3

#: Analytic derivative vs a plain central difference (error O(h^2)); used only where the
#: function is cheap and smooth and Richardson is not needed.
RTOL_FD_PLAIN = 1e-5

#: float64 result vs the 50-digit mpmath reference (tests/reference/mp_kalman.py) on the
#: badly conditioned 4dDRCM at theta0 = (1e-4, 1e-4), cond(W) ~ 1e8.
RTOL_EXTENDED = 1e-6

#: Agreement of the mpmath reference with itself (sensitivity recursion vs mpmath central
#: differences with a relative step 1e-15 at 50 digits: truncation ~1e-30, roundoff
#: ~1e-35 / (h dJ) amplified by the recursion, measured 2e-25 at theta0): far below
#: anything float64 can reach. Also used for closed forms checked in 50 digits.
RTOL_MP_SELF = 1e-20

#: Recovery of a simulated truth by an identification, in units of the fit's own standard
#: error: |theta_hat - theta| <= Z_RECOVERY * SE per parameter. On the AR(1)+level model
#: (tests/reference/ar1_level.py, theta = (0.05, 0.3), N = 1000, 60 seeds) the largest
#: |z| was 2.7 (AQF) and 2.0 (MLE), with SD(z) 0.8-1.1; 4 SE leaves margin for the heavy
#: AQF tail while a biased estimator (a wrong gradient, prior or sign) misses by far more.
Z_RECOVERY = 4.0

#: mp.dps of the extended-precision reference.
MP_DPS = 50

#: Our Newey-West sandwich vs statsmodels' OLS(...).fit(cov_type="HAC"): the same formula
#: evaluated by two float64 code paths (lstsq vs pinv, a different summation order of the
#: lagged score products) on a 3-column design with cond(X^T X) ~ 10; a few hundred ulps
#: of the largest entry, far below any change of the lag window or of a weight.
RTOL_HAC_STATSMODELS = 1e-10

#: Seeded Monte Carlo of the cosinor's 95 % intervals (400 white-noise series): the
#: coverage must lie within 3 binomial standard deviations (sqrt(0.95 * 0.05 / 400) =
#: 0.011) of 0.95. A wrong delta-method gradient (an SE off by a factor of 2 gives
#: coverage ~0.68 or ~0.9999) or the acrophase interval in radians instead of minutes
#: falls far outside it.
COSINOR_COVERAGE_BAND = (0.917, 0.983)

#: The RTS smoother in UD factors (aqf.smoother) vs statsmodels' smoother and vs the
#: conventional Rauch-Tung-Striebel smoother (tests/reference/rts.py): float64 algorithms
#: for the same quantities, looser than the filter-vs-filter agreement because the
#: references form P[t|N] as a difference (statsmodels P - P N P, the RTS
#: P[t|t] + J (P[t+1|N] - P[t+1]) J^T with an explicit inverse), which cancels a diffuse
#: prior (4 C^2) down to ~1e-3 C^2. Measured on the 4dDRCM at theta (1e-3, 0.05):
#: statsmodels 2.1e-10 from a 40-digit RTS; the largest difference seen in the tests 1.3e-9.
RTOL_SMOOTHER = 1e-8

#: Absolute agreement of the UD smoother (float64) with the 50-digit RTS smoother on the
#: ill-conditioned measurement (H rows [1, 1, 1] and [1, 1, 1 + delta], R = delta^2 I,
#: delta^2 below the rounding unit): the same bound as the UD filter's own posterior in
#: tests/test_illconditioned.py (1e-6, measured there <= 2.1e-8; the smoother
#: <= 8.6e-10 at delta = 1e-8).
ATOL_SMOOTHER_ILLCONDITIONED = 1e-6

#: GLS steps (exact) vs a filter that carries the steps as states with a nearly flat prior
#: N(0, 1e6 I) (C^2): the prior's precision 1e-6 against the steps' information ~160 C^-2
#: leaves ~1e-8 relative, plus the filter's rounding with a 1e6 prior variance.
RTOL_FLAT_PRIOR_VS_GLS = 1e-6

#: The AQF scale fallback's root against an independent solve of its two conditions (Brent
#: on the innovation-variance condition, a bounded scalar search of J), in log(theta): the
#: search tolerance 1e-4 that the fallback's bracketing path uses; its Newton steps stop at
#: 1e-5 (aqf.identify._FALLBACK_STEP_TOL); measured 2e-7 on the day of
#: tests/test_identify_scale.py.
SCALE_ROOT_LOG_TOL = 1e-4

#: The step scan's threshold (a quantile of max t_d^2 over aqf.steps.NULL_DRAWS = 1e5 seeded
#: normal draws) against the closed form for independent or identical statistics: the
#: standard error of an empirical 95 % quantile, sqrt(0.05 0.95 / 1e5) / density, is 0.023
#: for one chi-square(1) (density 0.030 at 3.84) and 0.026 for the maximum of six (density
#: 0.027 at 6.96); 0.1 is four of them.
THRESHOLD_QUANTILE_ATOL = 0.1

#: The MLE of a week (Fisher scoring to identify's tol = 1e-10 on the objective) reached from
#: two starts (the start search's best candidate, the AQF fit): where the likelihood is flat
#: the stopping points differ at the square root of that tolerance; measured 2.5e-5 to
#: 1.0e-4 relative in theta on the step weeks of seeds 1, 2, 3, 5, about 1e-3 of theta's
#: standard error; 1e-3 leaves margin while a start that led to another optimum misses by far more.
RTOL_MLE_STARTS = 1e-3

#: Epoch seconds read from an RFC 3339 or local time with a decimal fraction vs the exact
#: rational value of the text: the fraction's digits (at most nine) are summed in float64
#: (below 1e-15 s of error, so 1e-14 s covers it), the sum is added to the whole seconds and
#: the UTC offset subtracted: two roundings to the float64 grid of the result, at most one
#: ulp each. Times without a fraction are exact integers and must be equal.
ULPS_TIMESTAMP = 2
ATOL_TIMESTAMP_FRACTION = 1e-14

#: The Newton decrement g^T A^+ g / 2 by cofactors (aqf.optimizers.newton_decrement) against
#: the SVD of np.linalg.lstsq, for matrices whose determinant is at least 1e-4 of the product
#: of their diagonal (the closed form's domain: cond of the correlation matrix <~ 1e5, so the
#: cofactor sums lose at most ~1e5 eps ~ 2e-11 relative; measured: 3e-13 over 2000 draws).
RTOL_DECREMENT_CLOSED_FORM = 1e-10

#: The smoothed daily mean of one local day of a constant mean (x_m with no process noise,
#: an identity row of Phi) taken as the last filtered value (aqf.estimate_summary) against
#: the smoother's average of x_m[t|N] (aqf.estimate): equal in exact arithmetic, the
#: smoother's backward recursion adds about one rounding per sample, so the two differ by
#: up to ~N eps relative (N <= 1440 for one day at 1-min sampling: 3.2e-13). Relative to the
#: value for the mean and to the std for the std. Measured on 60 one-day subjects of the
#: service benchmark: 9.2e-14 C on a mean of ~36 C (2.6e-15 relative), 1.7e-15 C on a std of
#: ~0.09 C (1.9e-14 relative).
RTOL_SMOOTHED_MEAN_IDENTITY = 1e-12

#: The same terms summed in another order: the compiled full passes (aqf._lockstep) sum
#: sequentially in sample order where the one-by-one path lets numpy (pairwise) or BLAS
#: sum. A sequential sum of K terms is within (K - 1) u sum |terms| of the exact sum
#: (u = 1.1e-16), pairwise and BLAS within less: for K <= 1200 (300 samples, four window
#: components each) the two differ by at most 2.7e-13 of the sum of the terms' magnitudes
#: (the bound the tests hold them to, with headroom; measured: 1e-15 relative at N = 288).
RTOL_SUM_ORDER = 1e-12

#: A seeded fit against its record (tests/test_fit_recorded.py), recorded on one machine
#: from an earlier order of the filter's sums. The optimizer stops where the Gauss-Newton or
#: Fisher decrement falls below tol = 1e-10: rounding of ~1e-13 in J moves that point by
#: measured at most 2.7e-9 relative in theta over the 297 fits (the compiled full pass's sums
#: in sample order against numpy's pairwise sums). 1e-7 leaves room for another BLAS and is
#: far below what one optimizer step more or less moves (>= 1e-5).
RTOL_RECORDED_THETA = 1e-7
#: J at the fit's theta: the rounding of its sums (measured 5.7e-14).
RTOL_RECORDED_OBJECTIVE = 1e-11
#: The covariance (relative to sd_i sd_j) and the standard errors: central differences of
#: the analytic gradient at a theta moved by RTOL_RECORDED_THETA amplify it by ~1/step
#: (measured: 1.2e-4 for an off-diagonal element, 3.4e-5 for an SE).
RTOL_RECORDED_COVARIANCE = 1e-3
#: |dJ/dtheta| at the stopping point: a residual near zero, as sensitive as the stopping
#: point itself (measured 2.2e-4 relative).
RTOL_RECORDED_GRADIENT_NORM = 1e-2
#: The optimizer's 2 x 2 solve in floats against np.linalg.solve: a few roundings of the
#: same LU (two products, two updates, two divisions), amplified by cond(A) at most.
ULPS_SOLVE_2X2 = 8
