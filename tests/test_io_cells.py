"""The byte columns of aqf.io.cells read cells as Python reads each string: decimals as float(cell),
runs of equal subject ids as itertools.groupby, codes as the cells' ASCII bytes."""

from __future__ import annotations

from itertools import groupby

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from aqf.io.cells import TextColumn, split_ascii

DECIMAL_CELLS = st.from_regex(r"[0-9]{0,17}(\.[0-9]{0,17})?", fullmatch=True) | st.text("0123456789.+-eE xNA",
                                                                                      max_size=18)


def first_column(cells):
    """The first column of a two-column CSV of ``cells`` split on its bytes (None: not splittable so)."""
    columns = split_ascii("a,b\n" + "".join(f"{c},1\n" for c in cells), "a,b", ",", 2)
    return None if columns is None else columns[0]


@settings(max_examples=300, deadline=None)
@given(st.lists(DECIMAL_CELLS | st.sampled_from(["36.5", "36.55", "036.50", ".5", "5.", "1e3", "", "NA"]),
                min_size=1, max_size=50))
def test_unsigned_decimals_read_as_float_reads_them(cells):
    column = first_column(cells)
    if column is None:
        return
    values, read = column.decimals()
    for cell, value, was_read in zip(cells, values.tolist(), read.tolist()):
        if was_read:  # a plain unsigned decimal of at most 15 digits; the others are left to float()
            assert value == float(cell) and cell.replace(".", "", 1).isdigit(), cell
        else:
            assert np.isnan(value)


@settings(max_examples=300, deadline=None)
@given(st.lists(st.sampled_from(["S1", "S2", "S10", "AB", "ab", " S1", ""]) | st.text("AB12 ", max_size=3),
                min_size=1, max_size=40))
def test_runs_are_the_runs_of_equal_cells(cells):
    column = first_column(cells)
    if column is None:
        return
    expected, at = [], 0
    for cell, run in groupby(cells):
        k = len(list(run))
        expected.append((cell, at, k))
        at += k
    assert column.runs() == expected


@settings(max_examples=200, deadline=None)
@given(st.integers(1, 12).flatmap(lambda n: st.lists(st.text("0123456789:-TZ.ab", min_size=n, max_size=n),
                                                     min_size=1, max_size=30)))
def test_codes_are_the_bytes_of_the_cells_each_position_contiguous(cells):
    rows = np.arange(len(cells))[len(cells) % 2::2] if len(cells) > 2 else np.arange(len(cells))  # ascending, as read
    expected = np.array([list(cells[i].encode()) for i in rows], dtype=np.uint8)
    for column in (first_column(cells), TextColumn(cells)):
        codes = column.codes(rows, len(cells[0]))
        assert np.array_equal(codes, expected)
        assert codes[:, 0].flags.c_contiguous
