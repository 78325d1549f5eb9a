"""Constants shared by the tests: the paper's experiment and the seeded day.

A plain module (no pytest needed), so that any test or helper can import the names.
"""

import numpy as np

#: The paper's truth theta = (lambda per minute, sigma in C) of Table 1.
THETA_TRUE = np.array([0.01, 0.3])
#: The paper's start of Algorithm 3.
THETA0 = np.array([1e-4, 1e-4])
#: The true daily mean u* of eq. 5 (C).
U_STAR = 36.0
#: Samples in one day at tau = 5 min.
N_DAY = 288
#: Seed of the simulated day used throughout the numerical tests.
SEED_DAY = 20260101
