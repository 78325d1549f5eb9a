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
from .cells import column_of

__all__ = ["ParsedTimes", "parse_times", "dst_notes", "zone_info", "TIME_FORMATS"]

TIME_FORMATS = ("rfc3339", "local", "epoch_s", "epoch_ms")

# RFC 3339 section 5.6 (date-time), with the 'T' separator: no week dates, no basic format,
# no space, and an offset or Z is required.
_RFC3339 = re.compile(r"(\d{4})-(\d{2})-(\d{2})[Tt](\d{2}):(\d{2}):(\d{2})(\.\d{1,9})?(?:([Zz])|([+-])(\d{2}):(\d{2}))",
                      re.ASCII)
# a wall-clock time as devices write it: 'T' or a space, seconds and fraction optional
_LOCAL = re.compile(r"(\d{4})-(\d{2})-(\d{2})[Tt ](\d{2}):(\d{2})(?::(\d{2})(\.\d{1,9})?)?", re.ASCII)
_EPOCH = re.compile(r"[+-]?\d+(\.\d*)?")

_DAYS_IN_MONTH = np.array([0, 31, 29, 31, 30, 31, 30, 31, 31, 30, 31, 30, 31])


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


def _valid_date_time(y, mo, d, h, mi, s):
    leap = ((y % 4 == 0) & (y % 100 != 0)) | (y % 400 == 0)
    dim = _DAYS_IN_MONTH[np.clip(mo, 0, 12)] - ((mo == 2) & ~leap)
    return (mo >= 1) & (mo <= 12) & (d >= 1) & (d <= dim) & (h <= 23) & (mi <= 59) & (s <= 59) & (y >= 1)


def _fields_of_group(codes: np.ndarray, template: re.Match):
    """Read the numeric groups of equally laid-out ASCII strings as integer columns.

    ``codes`` is the (n, length) uint8 matrix of the strings. Returns (ok, columns): ``ok``
    marks the rows whose non-digit characters equal the template's and whose digit positions
    hold digits; ``columns[g]`` is group g as integer (int32: the groups have at most four
    digits; a fraction group as float seconds, a sign group as +1/-1), None if the template
    lacks it.
    """
    length = len(template.string)
    numeric = np.zeros(length, dtype=bool)
    spans = []
    for g in range(1, template.re.groups + 1):
        a, b = template.span(g)
        spans.append((a, b))
        if a >= 0:
            text = template.group(g)
            if text[0] == ".":
                numeric[a + 1:b] = True
            elif text.isdigit():
                numeric[a:b] = True
    tmpl_codes = np.frombuffer(template.string.encode("ascii"), dtype=np.uint8)
    fixed = np.flatnonzero(~numeric)
    ok = np.ones(len(codes), dtype=bool)
    for p in fixed:
        ok &= codes[:, p] == tmpl_codes[p]
    for p in np.flatnonzero(numeric):
        ok &= (codes[:, p] - 48).astype(np.uint8) <= 9
    columns = []
    for g, (a, b) in enumerate(spans, start=1):
        if a < 0:
            columns.append(None)
            continue
        text = template.group(g)
        if text[0] == ".":
            value = np.zeros(len(codes))
            for k, p in enumerate(range(a + 1, b)):
                value += (codes[:, p].astype(np.float64) - 48.0) * 10.0 ** -(k + 1)
            columns.append(value)
        elif text.isdigit():  # at most 4 digits: int32 (half the memory traffic of int64)
            value = np.zeros(len(codes), dtype=np.int32)
            for p in range(a, b):
                value = value * 10 + (codes[:, p].astype(np.int32) - 48)
            columns.append(value)
        else:  # Z or a sign
            columns.append(np.where(codes[:, a] == ord("-"), -1, 1))
    return ok, columns


def _parse_layout(strings, pattern: re.Pattern, with_offset: bool):
    """Seconds (wall clock as if UTC, or UTC when the strings carry an offset) and offsets."""
    column = column_of(strings)
    n = len(column)
    seconds = np.full(n, np.nan)
    offsets = np.full(n, np.nan)
    bad: list[tuple[int, str]] = []
    lengths = column.lengths()
    order = np.argsort(lengths, kind="stable")
    bounds = np.flatnonzero(np.diff(lengths[order])) + 1
    for group in np.split(order, bounds):
        remaining = group
        while len(remaining):
            first = column[int(remaining[0])]
            template = pattern.fullmatch(first)
            codes = column.codes(remaining, len(first)) if template else None
            if codes is None:
                _parse_one(column, int(remaining[0]), pattern, with_offset, seconds, offsets, bad)
                remaining = remaining[1:]
                continue
            ok, cols = _fields_of_group(codes, template)
            every = bool(ok.all())
            cols = [c if c is None or every else c[ok] for c in cols]
            idx = remaining[ok]
            y, mo, d, h, mi = cols[:5]
            s = cols[5] if cols[5] is not None else np.zeros(len(idx), dtype=np.int64)
            valid = _valid_date_time(y, mo, d, h, mi, s)
            if with_offset:
                if cols[7] is not None:  # Z
                    off = np.zeros(len(idx))
                else:
                    oh, om = cols[9], cols[10]
                    valid &= (oh <= 23) & (om <= 59)
                    off = cols[8] * (oh * 60 + om).astype(float)
            else:
                off = np.zeros(len(idx))
            frac = cols[6] if cols[6] is not None else 0.0
            days = _days_from_civil(y, mo, d).astype(np.int64)
            secs = (days * 86400 + h * 3600 + mi * 60 + s).astype(float) + frac
            seconds[idx[valid]] = (secs - off * 60.0)[valid]
            offsets[idx[valid]] = off[valid]
            for i in idx[~valid]:
                bad.append((int(i), f"{column[int(i)]!r} is not a valid calendar date and time"))
            remaining = remaining[~ok]
    bad.sort()
    return seconds, offsets, bad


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
