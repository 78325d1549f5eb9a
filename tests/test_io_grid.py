"""The regular grid: samples placed, gaps counted, irregular sampling refused, limits, resampling."""

from __future__ import annotations

import random

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from aqf.errors import InputError, InputErrors
from aqf.io import IrregularSamplingError, check_grid_size, place_on_grid, read_csv, resample_mean
from aqf.io.grid import count_gaps


def _place(slots, jitter, interval=5.0, tol=0.1, given_interval=None):
    offsets = np.array([k * interval + j for k, j in zip(slots, jitter)])
    return place_on_grid(offsets - offsets[0], interval_minutes=given_interval, tolerance=tol,
                         names=lambda i: f"t{i}")


@settings(max_examples=150, deadline=None)
@given(st.data())
def test_grid_places_samples_and_counts_gaps(data):
    n_slots = data.draw(st.integers(3, 200))
    keep = data.draw(st.lists(st.booleans(), min_size=n_slots, max_size=n_slots))
    keep[0] = keep[1] = keep[-1] = True  # first, last, and one regular step to pin the interval
    slots = [k for k, x in enumerate(keep) if x]
    if sum(1 for a, b in zip(slots, slots[1:]) if b - a == 1) * 2 <= len(slots) - 1:
        slots = list(range(n_slots))  # most steps regular so that the median step is the interval
    jitter = data.draw(st.lists(st.floats(-0.05, 0.05), min_size=len(slots), max_size=len(slots)))
    jitter[0] = 0.0
    g = _place(slots, jitter)
    assert g.interval_minutes == pytest.approx(5.0, abs=0.01)
    assert g.slots.tolist() == slots
    values = np.full(g.size, np.nan)
    values[g.slots] = 36.0
    expected_gaps = sum(1 for a, b in zip(slots, slots[1:]) if b - a > 1)
    assert count_gaps(values) == expected_gaps


@settings(max_examples=100, deadline=None)
@given(st.lists(st.integers(1, 60), min_size=1, max_size=80), st.data())
def test_given_interval_places_any_gap(step_counts, data):
    # with interval_minutes given, any jitter below the tolerance and any gap is placed exactly
    slots = [0]
    for m in step_counts:
        slots.append(slots[-1] + m)
    jitter = data.draw(st.lists(st.floats(-0.45, 0.45), min_size=len(slots), max_size=len(slots)))
    jitter[0] = 0.0
    assert _place(slots, jitter, given_interval=5.0).slots.tolist() == slots


def test_off_grid_sample_is_reported():
    with pytest.raises(IrregularSamplingError) as e:
        _place([0, 1, 2, 3], [0, 0, 2.0, 0])
    assert e.value.field == "t2" and "irregular sampling" in str(e.value)
    assert isinstance(e.value, InputErrors) and isinstance(e.value, InputError)


def test_duplicate_and_decreasing_stamps_are_listed():
    with pytest.raises(IrregularSamplingError) as e:
        place_on_grid(np.array([0.0, 5.0, 5.0, 15.0, 10.0]), names=lambda i: f"t{i}")
    assert [f for f, _ in e.value.items] == ["t2", "t4"]
    assert "duplicate" in e.value.items[0][1] and "not increasing" in e.value.items[1][1]


def test_an_interval_that_is_not_round_is_kept():
    # 299.5 s with +-1 s jitter and gaps: the interval is 4.99167 min, not 5
    rng = random.Random(3)
    slots = [k for k in range(400) if k < 5 or rng.random() < 0.7]
    jitter = [0.0] + [rng.uniform(-1, 1) / 60.0 for _ in slots[1:]]
    g = _place(slots, jitter, interval=299.5 / 60.0)
    assert g.interval_minutes == pytest.approx(299.5 / 60.0, abs=1e-4)
    assert g.slots.tolist() == slots


def test_long_gap_after_few_samples():
    slots = [0, 1, 2, 60, 61, 62, 63, 200]
    jitter = [0.0, 0.15, -0.15, 0.1, -0.1, 0.2, 0.0, -0.2]
    g = _place(slots, jitter)
    assert g.interval_minutes == pytest.approx(5.0, abs=2e-3)
    assert g.slots.tolist() == slots


def test_one_sample_needs_an_interval():
    with pytest.raises(InputError) as e:
        place_on_grid(np.array([0.0]))
    assert e.value.field == "interval_minutes"
    assert place_on_grid(np.array([0.0]), interval_minutes=5.0).size == 1


def test_slot_limits():
    check_grid_size(1000, 10, 5.0)
    with pytest.raises(InputError, match="at most 50 slots") as e:
        check_grid_size(51, 51, 1.0, max_slots=50, field="csv")
    assert e.value.field == "csv"
    with pytest.raises(InputError, match="slots per observed sample"):
        check_grid_size(1001, 10, 1.0)
    # 10 samples a year apart on a 1-minute grid (5 million slots): refused before any grid is allocated
    stamps = [f"{y}-03-01T00:00:00Z" for y in range(2001, 2011)]
    text = "time,temperature\n" + "\n".join(f"{t},36.5" for t in stamps)
    result = read_csv(text, unit="Cel", interval_minutes=1.0)
    assert not result.recordings and "at most 1000000 slots" in result.errors[0].reason
    monthly = "time,temperature\n" + "\n".join(f"2024-{m:02d}-01T00:00:00Z,36.5" for m in range(1, 11))
    result = read_csv(monthly, unit="Cel", interval_minutes=1.0)
    assert "slots per observed sample" in result.errors[0].reason
    assert read_csv(monthly, unit="Cel", interval_minutes=1.0, max_slot_ratio=10**6).one().n_observed == 10


@settings(max_examples=100, deadline=None)
@given(st.lists(st.tuples(st.floats(0, 600), st.one_of(st.just(np.nan), st.floats(35, 39))), min_size=1,
                max_size=60))
def test_resample_mean_is_the_mean_of_each_slot(samples):
    t0 = 1.7e9
    seconds = np.array([t0 + 60.0 * m for m, _ in samples])
    values = np.array([v for _, v in samples])
    start, grid, counts = resample_mean(seconds, values, 5.0, max_slot_ratio=1e9)
    step = 300.0
    assert start % step == 0 and abs(start - seconds.min()) <= step / 2
    for k in range(len(grid)):  # brute force: the samples within half a step of the slot time
        inside = [v for s, v in zip(seconds, values)
                  if start + (k - 0.5) * step <= s < start + (k + 0.5) * step and np.isfinite(v)]
        assert counts[k] == len(inside)
        if inside:
            assert grid[k] == pytest.approx(np.mean(inside))
        else:
            assert np.isnan(grid[k])


def test_input_errors_carry_every_item():
    e = InputErrors([("line 3.time", "bad"), ("line 9.time", "worse")])
    assert e.field == "line 3.time" and e.items == [("line 3.time", "bad"), ("line 9.time", "worse")]
    assert "2 invalid" in str(e) and isinstance(e, ValueError)
    with pytest.raises(ValueError):
        InputErrors([])
