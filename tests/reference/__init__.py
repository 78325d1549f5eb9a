"""Independent reference computations for the numerical tests (not part of the library).

``mp_kalman``: a conventional Kalman predictor with forward sensitivities, the AQF and the
likelihood in mpmath extended precision, written from docs/method.md sections 1-7 without using
any code of :mod:`aqf` beyond reading the model's scalar settings.
``systems``: small LQG systems (random observable ones, the 4dDRCM in DSOM coordinates)
and finite-difference helpers shared by several test modules.
"""
