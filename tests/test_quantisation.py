"""The data's resolution and the floor of R (aqf.quantisation)."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

import aqf
from aqf.quantisation import R_MIN, data_resolution, noise_floor


def _day(seed=0):
    return aqf.simulate(aqf.Drcm4(u_star=36.0, R=0.02**2), (0.01, 0.3), 288, seed=seed)


def test_probe_grid_is_found_and_floor_is_q2_over_12():
    z = np.round(_day(), 2)
    q = data_resolution(z)
    assert abs(q - 0.01) < 1e-12
    assert abs(noise_floor(z) / (0.01**2 / 12) - 1) < 1e-9


def test_continuous_values_have_no_grid():
    assert data_resolution(_day()) is None
    assert noise_floor(_day()) == R_MIN


def test_missing_samples_and_offset_grids():
    z = np.round(_day(1) / 0.05) * 0.05 + 0.013  # a 0.05 grid with an offset
    z[::7] = np.nan
    assert abs(data_resolution(z) - 0.05) < 1e-9


def test_fahrenheit_conversion_keeps_the_grid():
    """0.1 F recorded, converted to C: a grid of 0.1 * 5 / 9 C with float noise."""
    f = np.round((_day(2) * 9 / 5 + 32) * 10) / 10
    c = (f - 32) * 5 / 9
    assert abs(data_resolution(c) - 0.5 / 9) < 1e-9


def test_too_few_distinct_values():
    assert data_resolution([36.0, 36.0, np.nan]) is None
    assert data_resolution([36.0] * 10) is None


@settings(max_examples=50, deadline=None)
@given(st.sampled_from([0.001, 0.01, 0.02, 0.1, 0.25]), st.integers(0, 10_000))
def test_grid_recovered_for_any_step(q, seed):
    rng = np.random.default_rng(seed)
    z = 36.0 + np.cumsum(rng.normal(0, 5 * q, 200))
    z = np.round(z / q) * q
    r = data_resolution(z)
    # the smallest gap may be a multiple of q when the walk skips values; never smaller
    assert r is not None and abs(r / q - round(r / q)) < 1e-6 and round(r / q) >= 1
