"""read_csv builds the clean subjects of a file at once (aqf.io.cohort.build_recordings) and the
others one by one; both must give what the per-subject path gives, on random cohorts: sorted
and interleaved files, gaps, jitter, mixed UTC offsets, local times across daylight saving,
Fahrenheit, artefacts, and subjects refused for bad rows, range, order or sampling."""

from __future__ import annotations

from datetime import datetime, timedelta, timezone

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import aqf.io.csvreader as csvreader
from aqf.io import read_csv
from aqf.io.cohort import build_recordings

UTC = timezone.utc
FIELDS = ("subject_id", "start", "interval_minutes", "unit", "zone", "n_observed", "missing", "gaps", "dst_notes",
          "resampled_from", "artefacts", "skipped")


def per_subject_only(*args, **kwargs):
    """build_recordings that leaves every subject to the per-subject path."""
    return [None] * len(args[0])


def assert_same(fast, slow):
    assert fast.errors == slow.errors
    assert len(fast.recordings) == len(slow.recordings)
    for a, b in zip(fast.recordings, slow.recordings):
        for name in FIELDS:
            assert getattr(a, name) == getattr(b, name), name
        assert a.start.utcoffset() == b.start.utcoffset()
        assert np.array_equal(a.values, b.values, equal_nan=True)
        assert (a.samples_per_slot is None) == (b.samples_per_slot is None)
        if a.samples_per_slot is not None:
            assert np.array_equal(a.samples_per_slot, b.samples_per_slot)


def read_both(monkeypatch, text, **kwargs):
    """read_csv as it is, and with neither the split on the bytes nor the cohort path."""
    fast = read_csv(text, **kwargs)
    with monkeypatch.context() as m:
        m.setattr(csvreader, "build_recordings", per_subject_only)
        m.setattr(csvreader, "split_ascii", lambda *args: None)
        slow = read_csv(text, **kwargs)
    return fast, slow


def _offset_text(minutes: int) -> str:
    if minutes == 0:
        return "Z"
    sign = "-" if minutes < 0 else "+"
    h, m = divmod(abs(minutes), 60)
    return f"{sign}{h:02d}:{m:02d}"


def _time_cell(utc: datetime, fmt: str, offset: int, zone) -> str:
    if fmt == "epoch_s":
        return repr(utc.timestamp())
    if fmt == "local":
        return utc.astimezone(zone).strftime("%Y-%m-%d %H:%M:%S")
    local = utc + timedelta(minutes=offset)
    frac = f".{local.microsecond:06d}".rstrip("0") if local.microsecond else ""
    return local.strftime("%Y-%m-%dT%H:%M:%S") + (frac if frac != "." else "") + _offset_text(offset)


@st.composite
def subjects(draw, fmt):
    n = draw(st.integers(1, 30))
    interval = draw(st.sampled_from([1.0, 5.0, 10.0, 0.5]))
    start = datetime(2024, 10, 26, 22, 0, tzinfo=UTC) + timedelta(minutes=draw(st.integers(-3000, 3000)) * 5)
    gaps = draw(st.sampled_from([False, False, True]))
    keep = [k for k in range(n) if k == 0 or not gaps or draw(st.integers(0, 9)) > 1]
    jitter = draw(st.sampled_from([0.0] * 6 + [2.0, 100.0]))  # seconds; 100 s is off a 1-min grid
    offsets = draw(st.sampled_from([[0], [60], [-330], [60, 120]]))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    values = 36.8 + 0.3 * rng.standard_normal(len(keep))
    odd = {}
    for kind in draw(st.lists(st.sampled_from(["missing", "missing", "high", "low", "spike", "bad", "repeat",
                                               "swap", "odd"]), max_size=draw(st.sampled_from([0, 0, 1, 2])))):
        i = int(rng.integers(len(keep)))
        if kind == "missing":
            values[i] = np.nan
        elif kind == "high":
            values[i] = 46.0
        elif kind == "low":
            values[i:] = 29.0
        elif kind == "spike":
            values[i] = 39.5
        elif kind == "bad":
            values[i] = np.inf  # written as a cell that is not a number
        elif kind == "repeat" and i > 0:
            keep[i] = keep[i - 1]
        elif kind == "swap" and i > 0:
            keep[i - 1], keep[i] = keep[i], keep[i - 1]
        elif kind == "odd":  # cells a device may write: blanks, signs, exponents, missing markers
            odd[i] = draw(st.sampled_from([" 36.5", "36.5 ", "+36.5", "3.65e1", "NA", "null", "36", "036.50",
                                           "36.123456789012345", "nan", "-inf"]))
    fahrenheit = draw(st.booleans())
    rows = []
    for j, (k, v) in enumerate(zip(keep, values)):
        t = start + timedelta(minutes=interval * k, seconds=float(rng.uniform(-jitter, jitter)) if jitter else 0.0)
        if fmt != "rfc3339":
            t = t.replace(microsecond=0)
        offset = offsets[min(j * len(offsets) // len(keep), len(offsets) - 1)]
        cell = "" if np.isnan(v) else "abc" if np.isinf(v) else f"{(v * 1.8 + 32) if fahrenheit else v:.3f}"
        cell = odd.get(j, cell)
        rows.append((t, offset, cell, "F" if fahrenheit else "Cel"))
    return rows


@st.composite
def cohorts(draw):
    fmt = draw(st.sampled_from(["rfc3339", "rfc3339", "local", "epoch_s"]))
    people = draw(st.lists(subjects(fmt), min_size=1, max_size=6))
    zone = __import__("zoneinfo").ZoneInfo("Europe/Berlin")
    lines = [(f"P{s}", _time_cell(t, fmt, offset, zone), cell, unit)
             for s, rows in enumerate(people) for t, offset, cell, unit in rows]
    if draw(st.booleans()):  # interleaved subjects: each one's rows keep their order
        order = draw(st.permutations(range(len(lines))))
        by_subject: dict[str, list] = {}
        for line in lines:
            by_subject.setdefault(line[0], []).append(line)
        lines = [by_subject[lines[i][0]].pop(0) for i in order]
    newline = draw(st.sampled_from(["\n", "\n", "\r\n"]))
    body = [",".join(line) for line in lines]
    if draw(st.integers(0, 9)) == 0:
        body.insert(draw(st.integers(0, len(body))), "")  # a blank line
    if draw(st.integers(0, 9)) == 0:
        body[0] = body[0].replace("P0", '"P0"')  # a quoted cell
    separator = draw(st.sampled_from([",", ",", ";", "\t"]))
    header = "subject_id,time,temperature,unit"
    text = newline.join(line.replace(",", separator) for line in [header] + body)
    text += newline if draw(st.booleans()) else ""
    options = {"time_format": fmt, "timezone": "Europe/Berlin" if fmt == "local" else draw(
                   st.sampled_from([None, None, "Europe/Berlin"])),
               "interval_minutes": draw(st.sampled_from([None, None, None, 5.0, 1.0])),
               "artefacts": draw(st.sampled_from(["mark", "keep"])),
               "resample": draw(st.booleans())}
    return text, options


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture,
                                                                   HealthCheck.too_slow])
@given(cohorts())
def test_the_cohort_path_equals_the_per_subject_path(monkeypatch, cohort):
    text, options = cohort
    fast, slow = read_both(monkeypatch, text, **options)
    assert_same(fast, slow)


def test_a_clean_cohort_is_built_at_once_and_bad_subjects_keep_their_errors(monkeypatch):
    start = datetime(2024, 3, 1, tzinfo=UTC)
    lines = ["subject_id,time,temperature"]
    for s in range(20):
        for k in range(12):
            if s == 3 and k == 5:
                continue  # a gap
            t = (start + timedelta(minutes=5 * k)).isoformat().replace("+00:00", "Z")
            value = "46.0" if s == 7 and k == 2 else "x" if s == 9 and k == 1 else f"{36.5 + 0.01 * k:.2f}"
            lines.append(f"S{s:02d},{t},{value}")
    text = "\n".join(lines) + "\n"
    built: list = []

    def recording_counter(*args, **kwargs):
        out = build_recordings(*args, **kwargs)
        built.extend(r for r in out if r is not None)
        return out

    monkeypatch.setattr(csvreader, "build_recordings", recording_counter)
    result = read_csv(text, unit="Cel", interval_minutes=5.0)
    assert len(built) == 18 and len(result.recordings) == 18  # the gap is on the given grid
    assert [e.subject_id for e in result.errors] == ["S07", "S09"]
    assert result.errors[0].field == "line 87.temperature" and "physiological range" in result.errors[0].reason
    assert result.errors[1].field == "line 110.temperature" and result.errors[1].reason == "'x' is not a number"
    gap = result.recordings[3]
    assert gap.n_samples == 12 and gap.missing == 1 and gap.gaps == 1 and np.isnan(gap.values[5])
    monkeypatch.setattr(csvreader, "build_recordings", per_subject_only)
    assert_same(result, read_csv(text, unit="Cel", interval_minutes=5.0))


@pytest.mark.parametrize("interval", [None, 5.0])
def test_a_subject_with_an_inferred_jittered_grid_takes_the_per_subject_path(monkeypatch, interval):
    start = datetime(2024, 3, 1, tzinfo=UTC)
    lines = ["subject_id,time,temperature"]
    for s, jitter in enumerate([0, 7, 0]):
        for k in range(30):
            t = start + timedelta(minutes=5 * k, seconds=jitter if k % 2 else 0)
            lines.append(f"S{s},{t.isoformat().replace('+00:00', 'Z')},36.{k:02d}")
    fast, slow = read_both(monkeypatch, "\n".join(lines) + "\n", unit="Cel", interval_minutes=interval)
    assert len(fast.recordings) == 3 and not fast.errors
    assert_same(fast, slow)
