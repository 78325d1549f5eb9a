"""aqf.io.timeparse reads whole columns by layout; every cell must read as datetime reads it alone.

The oracle takes one cell at a time: the syntax of RFC 3339 section 5.6 (or of a local wall
time) by a regular expression, the calendar and the clock by ``datetime.fromisoformat`` /
``datetime``, the fraction as an exact rational. On random columns that mix layouts, lengths,
offsets, ``Z``, fractions, blanks and broken cells, the column reader gives the same seconds,
the same offsets and the same reason for every refused row, from a list of strings and from
the bytes of a CSV, and the same as reading each cell alone.
"""

from __future__ import annotations

import re
from datetime import datetime, timedelta, timezone
from fractions import Fraction

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from aqf.io.cells import TextColumn, split_ascii
from aqf.io.timeparse import parse_times
from tolerances import ATOL_TIMESTAMP_FRACTION, ULPS_TIMESTAMP

EPOCH = datetime(1970, 1, 1, tzinfo=timezone.utc)
# RFC 3339 section 5.6 date-time with the 'T' separator; the offset or Z required
RFC3339_SYNTAX = re.compile(r"\d{4}-\d{2}-\d{2}[Tt]\d{2}:\d{2}:\d{2}(\.\d{1,9})?([Zz]|[+-]\d{2}:\d{2})", re.ASCII)
LOCAL_SYNTAX = re.compile(r"\d{4}-\d{2}-\d{2}[Tt ]\d{2}:\d{2}(:\d{2}(\.\d{1,9})?)?", re.ASCII)
NOT_VALID = "is not a valid calendar date and time"


def _fraction(text: str) -> tuple[str, Fraction]:
    """The text without its fraction of a second, and the fraction."""
    m = re.search(r"\.(\d+)", text)
    if m is None:
        return text, Fraction(0)
    return text[:m.start()] + text[m.end():], Fraction(int(m.group(1)), 10 ** len(m.group(1)))


def expected_rfc3339(cell: str):
    """(exact UTC seconds, offset minutes, None) of a cell, or (None, None, reason)."""
    text = cell.strip()
    if not (text and RFC3339_SYNTAX.fullmatch(text)):
        if LOCAL_SYNTAX.fullmatch(text):
            return None, None, (f"{cell!r} has no UTC offset: RFC 3339 needs 'Z' or '+hh:mm' (for local wall "
                                "times give time_format='local' and a timezone)")
        if text.isdigit():
            return None, None, f"{cell!r} looks like an epoch number: give time_format='epoch_s' or 'epoch_ms'"
        return None, None, f"{cell!r} is not an RFC 3339 date-time (YYYY-MM-DDThh:mm:ss[.f](Z|+hh:mm))"
    whole, fraction = _fraction(text)
    whole = whole[:10] + "T" + whole[11:]
    whole = whole[:-1] + "+00:00" if whole[-1] in "Zz" else whole
    if int(whole[-2:]) > 59:  # fromisoformat would carry 60-99 minutes of offset into the hours
        return None, None, f"{text!r} {NOT_VALID}"
    try:
        t = datetime.fromisoformat(whole)
    except ValueError:
        return None, None, f"{text!r} {NOT_VALID}"
    offset = t.utcoffset() // timedelta(minutes=1)
    return (t - EPOCH) // timedelta(seconds=1) + fraction, offset, None


def expected_local(cell: str):
    """(exact wall seconds as if UTC, 0, None) of a cell, or (None, None, reason)."""
    text = cell.strip()
    if not (text and LOCAL_SYNTAX.fullmatch(text)):
        return None, None, f"{cell!r} is not a local date-time (YYYY-MM-DD hh:mm[:ss])"
    whole, fraction = _fraction(text)
    fields = [int(x) for x in re.findall(r"\d+", whole)] + [0]
    try:
        t = datetime(*fields[:6], tzinfo=timezone.utc)
    except ValueError:
        return None, None, f"{text!r} {NOT_VALID}"
    return (t - EPOCH) // timedelta(seconds=1) + fraction, 0, None


def assert_reads_as_oracle(cells, parsed, oracle):
    expected = [oracle(c) for c in cells]
    assert parsed.bad == [(i, reason) for i, (_, _, reason) in enumerate(expected) if reason is not None]
    for i, (seconds, offset, reason) in enumerate(expected):
        got = parsed.seconds[i]
        if reason is not None:
            assert np.isnan(got) and np.isnan(parsed.offset_minutes[i]), cells[i]
            continue
        assert parsed.offset_minutes[i] == offset, cells[i]
        if seconds.denominator == 1:
            assert got == seconds, cells[i]
        else:
            scale = max(abs(float(seconds)), abs(float(seconds)) + 60.0 * abs(offset))
            assert abs(Fraction(got) - seconds) <= ULPS_TIMESTAMP * np.spacing(scale) + ATOL_TIMESTAMP_FRACTION


def byte_column(cells):
    """The cells as the column of a CSV split on its bytes (None if the text cannot be split so)."""
    text = "time,v\n" + "".join(f"{c},1\n" for c in cells)
    columns = split_ascii(text, "time,v", ",", 2)
    return None if columns is None else columns[0]


def two(n):
    return f"{n:02d}"


@st.composite
def cells(draw, local: bool = False):
    """A timestamp cell: mostly valid or nearly valid (a field just out of range, Feb 29 of
    any year), sometimes with blanks around it, a character changed or dropped."""
    year = draw(st.sampled_from([0, 1, 1900, 1969, 1970, 2000, 2023, 2024, 2100, 9999]) | st.integers(0, 9999))
    month = draw(st.sampled_from([1, 2, 2, 12]) | st.integers(0, 13))
    day = draw(st.sampled_from([1, 28, 29, 30, 31]) | st.integers(0, 32))
    hour, minute, second = (draw(st.integers(0, 24)), draw(st.integers(0, 60)), draw(st.integers(0, 60)))
    fraction = draw(st.sampled_from(["", "", ""]) | st.text("0123456789", min_size=1, max_size=10).map("."
                                                                                                        .__add__))
    date = f"{year:04d}-{two(month)}-{two(day)}"
    if local:
        clock = draw(st.sampled_from([f"{two(hour)}:{two(minute)}", f"{two(hour)}:{two(minute)}:{two(second)}",
                                      f"{two(hour)}:{two(minute)}:{two(second)}{fraction}"]))
        cell = date + draw(st.sampled_from(["T", " ", "t"])) + clock
    else:
        zone = draw(st.sampled_from(["Z", "z", "+00:00", "-00:00"]) | st.builds(
            lambda s, h, m: f"{s}{two(h)}:{two(m)}", st.sampled_from("+-"), st.integers(0, 24), st.integers(0, 60)))
        cell = date + draw(st.sampled_from(["T", "T", "t", " "])) + f"{two(hour)}:{two(minute)}:{two(second)}" \
            + fraction + zone
    change = draw(st.sampled_from(["none"] * 6 + ["replace", "drop", "blanks", "digits"]))
    if change == "replace":
        i = draw(st.integers(0, len(cell) - 1))
        cell = cell[:i] + draw(st.sampled_from(list("0159:-+T .xZ\u0663"))) + cell[i + 1:]
    elif change == "drop":
        i = draw(st.integers(0, len(cell) - 1))
        cell = cell[:i] + cell[i + 1:]
    elif change == "blanks":
        cell = draw(st.sampled_from([" ", "\t", ""])) + cell + draw(st.sampled_from([" ", ""]))
    elif change == "digits":
        cell = draw(st.sampled_from(["1709251200", "", "2024-03-01", "NA"]))
    return cell


@st.composite
def columns(draw, local: bool = False):
    """A column of cells, many of them repeating a few layouts (as a file does)."""
    pool = draw(st.lists(cells(local), min_size=1, max_size=8))
    return draw(st.lists(st.sampled_from(pool) | cells(local), min_size=1, max_size=60))


@settings(max_examples=400, deadline=None)
@given(columns())
def test_an_rfc3339_column_reads_as_fromisoformat_reads_each_cell(column):
    assert_reads_as_oracle(column, parse_times(column, "rfc3339"), expected_rfc3339)
    from_bytes = byte_column(column)
    if from_bytes is not None:
        assert_reads_as_oracle(column, parse_times(from_bytes, "rfc3339"), expected_rfc3339)


@settings(max_examples=200, deadline=None)
@given(columns(local=True))
def test_a_local_column_reads_as_datetime_reads_each_cell(column):
    assert_reads_as_oracle(column, parse_times(column, "local", timezone_name="UTC"), expected_local)
    from_bytes = byte_column(column)
    if from_bytes is not None:
        assert_reads_as_oracle(column, parse_times(from_bytes, "local", timezone_name="UTC"), expected_local)


@settings(max_examples=200, deadline=None)
@given(columns())
def test_a_column_reads_as_its_cells_read_one_by_one(column):
    whole = parse_times(TextColumn(column), "rfc3339")
    alone = [parse_times([c], "rfc3339") for c in column]
    assert np.array_equal(whole.seconds, [a.seconds[0] for a in alone], equal_nan=True)
    assert np.array_equal(np.signbit(whole.offset_minutes), [np.signbit(a.offset_minutes[0]) for a in alone])
    assert np.array_equal(whole.offset_minutes, [a.offset_minutes[0] for a in alone], equal_nan=True)
    assert whole.bad == [(i, a.bad[0][1]) for i, a in enumerate(alone) if a.bad]


@pytest.mark.parametrize("cell, valid", [
    ("2024-02-29T12:00:00Z", True), ("2023-02-29T12:00:00Z", False), ("1900-02-29T12:00:00Z", False),
    ("2000-02-29T12:00:00Z", True), ("2024-04-31T00:00:00Z", False), ("2024-12-31T23:59:59+23:59", True),
    ("2024-12-31T23:59:60Z", False), ("2024-01-01T24:00:00Z", False), ("0000-01-01T00:00:00Z", False),
    ("0001-01-01T00:00:00Z", True), ("9999-12-31T23:59:59.999999999-23:59", True),
    ("2024-01-01T00:00:00+24:00", False), ("2024-01-01T00:00:00+00:60", False), ("2024-13-01T00:00:00Z", False),
])
def test_calendar_clock_and_offset_limits(cell, valid):
    column = [cell, "2024-03-01T00:00:00Z"]  # a column of two layouts, or one
    parsed = parse_times(column, "rfc3339")
    assert (parsed.bad == []) is valid
    assert_reads_as_oracle(column, parsed, expected_rfc3339)
    assert_reads_as_oracle(column, parse_times(byte_column(column), "rfc3339"), expected_rfc3339)


def test_a_large_column_of_one_layout_with_some_bad_rows():
    stamps = np.datetime64("2024-03-01T00:00:00", "s") + np.arange(0, 3 * 10**5, 7).astype("timedelta64[s]")
    column = [f"{t}+05:30" for t in np.datetime_as_string(stamps)]
    column[10], column[20], column[30] = "2024-02-30T00:00:00+05:30", "2024-03-01T00:00:00+0530", " " + column[31]
    parsed = parse_times(byte_column(column), "rfc3339")
    assert [i for i, _ in parsed.bad] == [10, 20]
    good = np.ones(len(column), dtype=bool)
    good[[10, 20]] = False
    utc = (stamps - np.timedelta64(330, "m")).astype(np.int64).astype(float)
    utc[30] = utc[31]
    assert np.array_equal(parsed.seconds[good], utc[good])
    assert (parsed.offset_minutes[good] == 330.0).all()
