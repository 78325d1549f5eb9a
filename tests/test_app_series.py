"""Series normalization: regular grids from timestamped samples, gaps, units (property tests)."""

from __future__ import annotations

from datetime import datetime, timedelta, timezone

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from app.problems import ProblemError
from app.domain.ingest import grid_from_samples, parse_series_csv, to_celsius

T0 = datetime(2024, 3, 1, tzinfo=timezone.utc)


def _grid(slots, jitter, interval=5.0, tol=0.1):
    times = [T0 + timedelta(minutes=k * interval + j) for k, j in zip(slots, jitter)]
    n = len(slots)
    return grid_from_samples(times, [36.0 + 0.001 * k for k in slots], unit="Cel", subject_id=None,
                             interval=None, tolerance=tol, time_fields=[f"t{i}" for i in range(n)],
                             value_fields=[f"v{i}" for i in range(n)], where="samples")


@settings(max_examples=150, deadline=None)
@given(st.data())
def test_grid_places_samples_and_counts_gaps(data):
    n_slots = data.draw(st.integers(3, 200))
    keep = data.draw(st.lists(st.booleans(), min_size=n_slots, max_size=n_slots))
    keep[0] = keep[1] = keep[-1] = True  # first, last, and one regular step to pin the interval
    slots = [k for k, x in enumerate(keep) if x]
    # most steps regular so that the median step is the interval
    if sum(1 for a, b in zip(slots, slots[1:]) if b - a == 1) * 2 <= len(slots) - 1:
        slots = list(range(n_slots))
    jitter = data.draw(st.lists(st.floats(-0.05, 0.05), min_size=len(slots), max_size=len(slots)))
    jitter[0] = 0.0
    g = _grid(slots, jitter)
    assert g["interval_minutes"] == pytest.approx(5.0, abs=0.01)
    values = g["values"]
    assert len(values) == slots[-1] + 1
    assert [k for k, v in enumerate(values) if v is not None] == slots
    expected_gaps = sum(1 for a, b in zip(slots, slots[1:]) if b - a > 1)
    assert g["gaps"] == expected_gaps and g["missing_samples"] == len(values) - len(slots)


def test_off_grid_sample_is_reported():
    with pytest.raises(ProblemError) as e:
        _grid([0, 1, 2, 3], [0, 0, 2.0, 0])
    assert e.value.status == 422 and e.value.errors[0]["field"] == "t2"
    assert "irregular sampling" in e.value.detail


@given(st.floats(77.0, 113.0))
def test_fahrenheit_round_trip(f):
    assert to_celsius(f, "[degF]") * 9 / 5 + 32 == pytest.approx(f)


def test_csv_with_a_unit_column_and_bom():
    text = "\ufeffsubject_id,time,temperature,unit\nA,2024-03-01T00:00:00Z,98.6,[degF]\nA,2024-03-01T00:05:00Z,99.5,[degF]\n"
    (s,) = parse_series_csv(text, unit=None, interval=None, tolerance=0.1)
    assert s["values"] == pytest.approx([37.0, 37.5]) and s["unit"] == "[degF]"


def test_an_interval_that_is_not_round_is_kept():
    # 299.5 s with +-1 s jitter and gaps: the interval is 4.99167 min, not 5
    import random

    rng = random.Random(3)
    slots = [k for k in range(400) if k < 5 or rng.random() < 0.7]
    jitter = [0.0] + [rng.uniform(-1, 1) / 60.0 for _ in slots[1:]]
    g = _grid(slots, jitter, interval=299.5 / 60.0)
    assert g["interval_minutes"] == pytest.approx(299.5 / 60.0, abs=1e-4)
    assert [k for k, v in enumerate(g["values"]) if v is not None] == slots


def test_long_gap_after_few_samples():
    slots = [0, 1, 2, 60, 61, 62, 63, 200]
    jitter = [0.0, 0.15, -0.15, 0.1, -0.1, 0.2, 0.0, -0.2]
    g = _grid(slots, jitter)
    assert g["interval_minutes"] == pytest.approx(5.0, abs=2e-3)
    assert [k for k, v in enumerate(g["values"]) if v is not None] == slots


@settings(max_examples=100, deadline=None)
@given(st.lists(st.integers(1, 60), min_size=1, max_size=80), st.data())
def test_given_interval_places_any_gap(step_counts, data):
    # with interval_minutes given, any jitter below the tolerance and any gap is placed exactly
    slots = [0]
    for m in step_counts:
        slots.append(slots[-1] + m)
    jitter = data.draw(st.lists(st.floats(-0.45, 0.45), min_size=len(slots), max_size=len(slots)))
    jitter[0] = 0.0
    times = [T0 + timedelta(minutes=5.0 * k + j) for k, j in zip(slots, jitter)]
    g = grid_from_samples(times, [36.5] * len(slots), unit="Cel", subject_id=None, interval=5.0, tolerance=0.1,
                          time_fields=["t"] * len(slots), value_fields=["v"] * len(slots), where="samples")
    assert [k for k, v in enumerate(g["values"]) if v is not None] == slots
