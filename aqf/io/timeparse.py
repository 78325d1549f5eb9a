"""Timestamps as seconds since 1970-01-01 UTC: RFC 3339, naive local wall times in an IANA
zone, epoch seconds or milliseconds.

The parsers are vectorised: rows are grouped by length, one row of each group is matched
by a regular expression to find where the digits sit, and the whole group is checked and
read as a character matrix (a 10 000-subject upload has millions of rows). Rows that do not
share the layout of their group are matched one by one, so every bad row is named.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from datetime import datetime, timedelta, timezone
from zoneinfo import ZoneInfo, ZoneInfoNotFoundError

import numpy as np

from ..errors import InputError
from .cells import column_of, groups_by_length

__all__ = ["ParsedTimes", "parse_times", "dst_notes", "zone_info", "TIME_FORMATS"]

TIME_FORMATS = ("rfc3339", "local", "epoch_s", "epoch_ms")

# RFC 3339 section 5.6 (date-time), with the 'T' separator: no week dates, no basic format,
# no space, and an offset or Z is required.
_RFC3339 = re.compile(r"(\d{4})-(\d{2})-(\d{2})[Tt](\d{2}):(\d{2}):(\d{2})(\.\d{1,9})?(?:([Zz])|([+-])(\d{2}):(\d{2}))",
                      re.ASCII)
# a wall-clock time as devices write it: 'T' or a space, seconds and fraction optional
_LOCAL = re.compile(r"(\d{4})-(\d{2})-(\d{2})[Tt ](\d{2}):(\d{2})(?::(\d{2})(\.\d{1,9})?)?", re.ASCII)
_EPOCH = re.compile(r"[+-]?\d+(\.\d*)?")


@dataclass(frozen=True)
class ParsedTimes:
    """Result of :func:`parse_times`.

    Attributes
    ----------
    seconds : (n,) float
        Seconds since 1970-01-01T00:00:00Z; NaN for a bad row.
    offset_minutes : (n,) float
        The UTC offset each time was written with (local: the zone's offset), NaN if none.
    bad : list of (int, str)
        (row index, reason) of every row that is not a time of the format.
    fold : (n,) int8 or None
        Local times only: 0 an ordinary wall time, 1 in a daylight-saving gap, 2 the first
        and 3 the second occurrence of a repeated wall time.
    """

    seconds: np.ndarray
    offset_minutes: np.ndarray
    bad: list
    fold: np.ndarray | None = None


def dst_notes(fold: np.ndarray, zone_name: str) -> list[str]:
    """Words for the skipped and repeated wall times among ``fold`` (see :class:`ParsedTimes`)."""
    counts = np.bincount(fold, minlength=4)
    notes = []
    if counts[1]:
        notes.append(f"{counts[1]} wall time(s) fall in a daylight-saving gap of {zone_name} (the clock "
                     "skipped them); read with the offset before the change")
    if counts[2] or counts[3]:
        notes.append(f"{counts[2] + counts[3]} wall time(s) fall in the repeated hour of {zone_name}: "
                     f"{counts[2]} read as the first, {counts[3]} as the second occurrence")
    return notes


def zone_info(name: str, field: str = "timezone") -> ZoneInfo:
    """The IANA zone ``name`` (e.g. ``"Europe/Berlin"``); InputError naming ``field`` if unknown."""
    try:
        return ZoneInfo(str(name))
    except (ZoneInfoNotFoundError, ValueError, TypeError):
        raise InputError(f"unknown IANA time zone {name!r} (e.g. 'Europe/Berlin', 'UTC')", field=field) from None


def _days_from_civil(y, m, d):
    """Days since 1970-01-01 of the proleptic Gregorian date (H. Hinnant's algorithm)."""
    y = y - (m <= 2)
    era = np.floor_divide(y, 400)
    yoe = y - era * 400
    mp = (m + 9) % 12
    doy = (153 * mp + 2) // 5 + d - 1
    doe = yoe * 365 + yoe // 4 - yoe // 100 + doy
    return era * 146097 + doe - 719468


def _days_of_dates(y: np.ndarray, mo: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Days since 1970-01-01 of the dates y-mo-d and whether each is a date of the calendar.

    The first day of every month from January of the smallest year to December of the largest
    is computed once (:func:`_days_from_civil`, at most 12 x 10 000 months); a date is the first
    day of its month plus ``d - 1``, valid when ``1 <= mo <= 12``, ``1 <= d <=`` the month's
    length (the difference of two firsts: leap Februaries included) and ``y >= 1``.
    """
    if not len(y):
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=bool)
    first_year = int(y.min())
    years = np.arange(first_year, int(y.max()) + 2)
    firsts = _days_from_civil(np.repeat(years, 12), np.tile(np.arange(1, 13), len(years)), 1)[:-11]
    lengths = np.diff(firsts)
    month = (y - first_year) * 12 + np.clip(mo, 1, 12).astype(np.int32) - 1
    valid = (mo >= 1) & (mo <= 12) & (d >= 1) & (d <= lengths[month]) & (y >= 1)
    return firsts[month] + d.astype(np.int64) - 1, valid


def _layout_digits(codes: np.ndarray, template: re.Match) -> tuple[np.ndarray, dict]:
    """Which equally long ASCII strings share the layout of ``template``, and their digits.

    ``codes`` is the (n, length) uint8 matrix of the strings. Returns (ok, digits): ``ok``
    marks the rows whose characters outside the numeric groups (separators, ``T``, ``Z``,
    the offset's sign) equal the template's and whose digit positions hold ASCII digits;
    ``digits[p]`` is the digit value (uint8) at each digit position ``p``.
    """
    numeric = np.zeros(len(template.string), dtype=bool)
    for g in range(1, template.re.groups + 1):
        a, b = template.span(g)
        text = template.group(g)
        if a >= 0 and text[0] == ".":
            numeric[a + 1:b] = True
        elif a >= 0 and text.isdigit():
            numeric[a:b] = True
    ok = np.ones(len(codes), dtype=bool)
    digits = {}
    for p, char in enumerate(template.string.encode("ascii")):
        if numeric[p]:
            digits[p] = codes[:, p] ^ np.uint8(48)  # '0'..'9' -> 0..9, every other byte above 9
            ok &= digits[p] <= 9
        else:
            ok &= codes[:, p] == char
    return ok, digits


def _number(digits: dict, span: tuple[int, int]) -> np.ndarray:
    """The unsigned integer written by the digits at positions ``span`` (uint8 up to two digits, else int32)."""
    a, b = span
    if b - a <= 2:
        return digits[a] * np.uint8(10) + digits[a + 1] if b - a == 2 else digits[a]
    value = np.zeros(len(digits[a]), dtype=np.int32)
    for p in range(a, b):
        value = value * 10 + digits[p]
    return value


def _fraction(digits: dict, span: tuple[int, int], n: int) -> np.ndarray | float:
    """Seconds of a fraction group ``.ddd`` at ``span`` (0.0 without one): sum of d_k 10**-k."""
    a, b = span
    if a < 0:
        return 0.0
    value = np.zeros(n)
    for k, p in enumerate(range(a + 1, b)):
        value += digits[p].astype(np.float64) * 10.0 ** -(k + 1)
    return value


def _times_of_layout(digits: dict, template: re.Match, n: int, with_offset: bool):
    """(seconds, offset minutes, valid) of ``n`` strings laid out as ``template`` (their digits
    from :func:`_layout_digits`).

    Wall seconds ``86400 days + 3600 h + 60 min + s + fraction``; with an offset ``+hh:mm`` of
    sign sigma the UTC seconds are the wall seconds minus ``60 sigma (60 hh + mm)``. Valid: a
    date of the calendar (:func:`_days_of_dates`), ``h <= 23``, ``min <= 59``, ``s <= 59``,
    offset ``hh <= 23``, ``mm <= 59``.
    """
    y, mo, d, h, mi = (_number(digits, template.span(g)) for g in range(1, 6))
    s = _number(digits, template.span(6)) if template.start(6) >= 0 else np.zeros(n, dtype=np.uint8)
    days, valid = _days_of_dates(y, mo, d)
    valid &= (h <= 23) & (mi <= 59) & (s <= 59)
    clock = h.astype(np.int32) * 3600 + mi.astype(np.int32) * 60 + s
    wall = (days * 86400 + clock).astype(float) + _fraction(digits, template.span(7), n)
    if not with_offset or template.start(8) >= 0:  # a wall time, or Z
        return wall, np.zeros(n), valid
    oh, om = _number(digits, template.span(10)), _number(digits, template.span(11))
    valid &= (oh <= 23) & (om <= 59)
    sign = -1 if template.group(9) == "-" else 1  # a fixed character of the layout: one sign for all rows
    offset = sign * (oh.astype(np.int32) * 60 + om).astype(float)
    return wall - offset * 60.0, offset, valid


def _parse_layout(strings, pattern: re.Pattern, with_offset: bool):
    """Seconds (wall clock as if UTC, or UTC when the strings carry an offset) and offsets."""
    column = column_of(strings)
    n = len(column)
    seconds = np.full(n, np.nan)
    offsets = np.full(n, np.nan)
    bad: list[tuple[int, str]] = []
    for group in groups_by_length(column.lengths()):
        remaining = group
        while len(remaining):
            first = column[int(remaining[0])]
            template = pattern.fullmatch(first)
            codes = column.codes(remaining, len(first)) if template else None
            if codes is None:
                _parse_one(column, int(remaining[0]), pattern, with_offset, seconds, offsets, bad)
                remaining = remaining[1:]
                continue
            ok, digits = _layout_digits(codes, template)
            every = bool(ok.all())
            rows = remaining if every else remaining[ok]
            if not every:
                digits = {p: v[ok] for p, v in digits.items()}
            utc, offset, valid = _times_of_layout(digits, template, len(rows), with_offset)
            _put(seconds, offsets, rows, utc, offset, valid)
            for i in rows[~valid]:
                bad.append((int(i), f"{column[int(i)]!r} is not a valid calendar date and time"))
            remaining = remaining[~ok]
    bad.sort()
    return seconds, offsets, bad


def _put(seconds: np.ndarray, offsets: np.ndarray, rows: np.ndarray, utc: np.ndarray, offset: np.ndarray,
         valid: np.ndarray) -> None:
    """Write the valid rows' times (``rows`` ascending: as many as the column means all of it)."""
    if not valid.all():
        rows, utc, offset = rows[valid], utc[valid], offset[valid]
    at = slice(None) if len(rows) == len(seconds) else rows
    seconds[at] = utc
    offsets[at] = offset


def _parse_one(strings, i, pattern, with_offset, seconds, offsets, bad):
    """One row that shares no layout with its group (or has blanks around it)."""
    text = strings[i]
    stripped = text.strip()
    if stripped and pattern.fullmatch(stripped):  # alone, a match is ASCII: no recursion
        sub_s, sub_o, sub_bad = _parse_layout([stripped], pattern, with_offset)
        if not sub_bad:
            seconds[i], offsets[i] = sub_s[0], sub_o[0]
            return
        bad.append((i, sub_bad[0][1]))
        return
    bad.append((i, _reason(text, pattern)))


def _reason(text: str, pattern: re.Pattern) -> str:
    if pattern is _RFC3339:
        if _LOCAL.fullmatch(text.strip()):
            return (f"{text!r} has no UTC offset: RFC 3339 needs 'Z' or '+hh:mm' (for local wall times "
                    "give time_format='local' and a timezone)")
        if text.strip().isdigit():
            return f"{text!r} looks like an epoch number: give time_format='epoch_s' or 'epoch_ms'"
        return f"{text!r} is not an RFC 3339 date-time (YYYY-MM-DDThh:mm:ss[.f](Z|+hh:mm))"
    return f"{text!r} is not a local date-time (YYYY-MM-DD hh:mm[:ss])"


def _parse_epoch(cells, scale: float):
    strings = column_of(cells).as_list()
    n = len(strings)
    try:
        values = np.array(strings, dtype=float)
        bad_mask = ~np.isfinite(values)
    except ValueError:
        values = np.full(n, np.nan)
        for i, t in enumerate(strings):
            if _EPOCH.fullmatch(t.strip()):
                values[i] = float(t)
        bad_mask = ~np.isfinite(values)
    bad = [(int(i), f"{strings[i]!r} is not an epoch number") for i in np.flatnonzero(bad_mask)]
    seconds = values * scale
    seconds[bad_mask] = np.nan
    return seconds, np.zeros(n), bad


def _local_to_utc(wall: np.ndarray, zone: ZoneInfo, order_groups: np.ndarray | None):
    """UTC seconds of wall-clock seconds in ``zone``, resolving daylight-saving folds.

    Offsets are looked up once per distinct minute (transitions fall on whole minutes).
    A wall time in the spring-forward gap does not exist: it is read with the offset in
    force before the change (PEP 495, fold=0) and reported. A wall time in the repeated hour
    of autumn is ambiguous: it is the first occurrence until the series' wall clock steps
    back (an earlier or equal wall time follows a later one), the second after that.
    """
    finite = np.isfinite(wall)
    minutes = np.floor(wall[finite] / 60.0).astype(np.int64)
    uniq, inverse = np.unique(minutes, return_inverse=True)
    off0 = np.empty(len(uniq))
    off1 = np.empty(len(uniq))
    epoch = datetime(1970, 1, 1)
    for k, m in enumerate(uniq.tolist()):
        naive = epoch + timedelta(minutes=m)
        off0[k] = naive.replace(tzinfo=zone, fold=0).utcoffset().total_seconds()
        off1[k] = naive.replace(tzinfo=zone, fold=1).utcoffset().total_seconds()
    o0, o1 = off0[inverse], off1[inverse]
    w = wall[finite]
    gap = o0 < o1
    repeated = o0 > o1
    second = np.zeros(len(w), dtype=bool)
    if repeated.any():
        groups = order_groups[finite] if order_groups is not None else np.zeros(len(w), dtype=np.int64)
        for g in np.unique(groups[repeated]):
            sel = np.flatnonzero(groups == g)
            ws = w[sel]
            prev_max = np.maximum.accumulate(np.r_[-np.inf, ws[:-1]])
            second[sel] = repeated[sel] & (prev_max >= ws)
    offset = np.where(second, o1, o0)
    utc = np.full(len(wall), np.nan)
    utc[finite] = w - offset
    offsets = np.full(len(wall), np.nan)
    offsets[finite] = offset / 60.0
    fold = np.zeros(len(wall), dtype=np.int8)
    fold[finite] = np.where(gap, 1, np.where(repeated, np.where(second, 3, 2), 0))
    return utc, offsets, fold


def parse_times(strings: list[str], time_format: str, *, timezone_name=None,
                groups: np.ndarray | None = None) -> ParsedTimes:
    """Parse a column of timestamps.

    Parameters
    ----------
    strings : list of str
        The cells (surrounding blanks are not allowed: strip before).
    time_format : {"rfc3339", "local", "epoch_s", "epoch_ms"}
        Chosen by the caller, never guessed: RFC 3339 with an offset; a naive wall time in
        ``timezone_name``; seconds or milliseconds since 1970-01-01T00:00:00Z.
    timezone_name : str, optional
        IANA zone, required with ``"local"``; with the epoch formats it only names the zone
        the series is shown in.
    groups : (n,) int, optional
        The series each row belongs to (the repeated autumn hour is resolved per series).
    """
    if time_format not in TIME_FORMATS:
        raise InputError(f"unknown time_format {time_format!r}; use one of {', '.join(TIME_FORMATS)}",
                         field="time_format")
    fold = None
    if time_format == "rfc3339":
        seconds, offsets, bad = _parse_layout(strings, _RFC3339, with_offset=True)
    elif time_format == "local":
        if timezone_name is None:
            raise InputError("time_format='local' needs a timezone (an IANA name such as 'Europe/Berlin')",
                             field="timezone")
        zone = zone_info(timezone_name)
        wall, _, bad = _parse_layout(strings, _LOCAL, with_offset=False)
        seconds, offsets, fold = _local_to_utc(wall, zone, groups)
    else:
        seconds, offsets, bad = _parse_epoch(strings, 1.0 if time_format == "epoch_s" else 1e-3)
    return ParsedTimes(seconds, offsets, bad, fold)


def utc_datetime(seconds: float) -> datetime:
    """The aware UTC datetime of epoch seconds (microsecond resolution)."""
    return datetime(1970, 1, 1, tzinfo=timezone.utc) + timedelta(microseconds=round(seconds * 1e6))
