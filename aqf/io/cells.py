"""The cells of one CSV column, as Python strings or as offsets into the file's bytes.

A 10 000-subject upload has millions of rows: one Python string per cell costs more than
everything done with them. An ASCII file without quotes is split by :mod:`numpy` on its
bytes (:func:`split_ascii`), each column kept as the (start, end) offsets of its cells
(:class:`ByteColumn`); readers take the digits of fixed layouts straight from the bytes and
make strings only of the cells they must name or read one by one. :class:`TextColumn` gives
a list of strings the same interface.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

__all__ = ["TextColumn", "ByteColumn", "split_ascii", "column_of", "position_major", "groups_by_length"]

#: Line breaks of str.splitlines other than \n and \r\n: a file with one is split the general way.
_OTHER_BREAKS = (b"\x0b", b"\x0c", b"\x1c", b"\x1d", b"\x1e")
_DIGIT_MAX = 15  # digits of an integer mantissa read exactly into a float64 (10**15 < 2**53)
_TRANSPOSE_ROWS = 1 << 16  # rows per block of position_major: a block of 20-byte cells is 1.3 MB


class TextColumn(Sequence):
    """Cells given as strings."""

    def __init__(self, strings: list[str]):
        self.strings = strings

    def __len__(self) -> int:
        return len(self.strings)

    def __getitem__(self, i):
        return self.strings[i]

    def lengths(self) -> np.ndarray:
        return np.fromiter(map(len, self.strings), dtype=np.int64, count=len(self.strings))

    def codes(self, rows: np.ndarray, length: int) -> np.ndarray | None:
        """(len(rows), length) uint8 codes of the cells ``rows`` (all ``length`` long), each position
        contiguous; None if one is not ASCII."""
        chosen = self.strings if len(rows) == len(self.strings) else [self.strings[i] for i in rows]
        try:
            blob = "".join(chosen).encode("ascii")
        except UnicodeEncodeError:
            return None
        return position_major(np.frombuffer(blob, dtype=np.uint8).reshape(len(chosen), length))

    def as_list(self) -> list[str]:
        return self.strings


class ByteColumn(Sequence):
    """Cells of an ASCII text as offsets into its bytes: cell i is ``text[starts[i]:ends[i]]``."""

    def __init__(self, text: str, buf: np.ndarray, starts: np.ndarray, ends: np.ndarray):
        self.text, self.buf, self.starts, self.ends = text, buf, starts, ends

    def __len__(self) -> int:
        return len(self.starts)

    def __getitem__(self, i):
        if isinstance(i, slice):
            return [self.text[a:b] for a, b in zip(self.starts[i].tolist(), self.ends[i].tolist())]
        return self.text[int(self.starts[i]):int(self.ends[i])]

    def __iter__(self):
        return iter(self.as_list())

    def as_list(self) -> list[str]:
        return self[:]

    def lengths(self) -> np.ndarray:
        return self.ends - self.starts

    def codes(self, rows: np.ndarray, length: int) -> np.ndarray:
        """(len(rows), length) uint8 codes of the cells ``rows`` (all ``length`` long), each
        position contiguous (the readers take them a position at a time).

        The cells are gathered whole, as items of ``length`` bytes of a view of the text that
        starts one at every byte (one gather, not one per position), then turned position-major.
        """
        cells = np.ndarray((len(self.buf) - length + 1,), dtype=f"V{length}", buffer=self.buf, strides=(1,))
        gathered = cells[self.starts[rows]].view(np.uint8).reshape(len(rows), length)
        return position_major(gathered)

    def runs(self) -> list[tuple[str, int, int]]:
        """(cell, first row, length) of each run of equal consecutive cells."""
        n = len(self)
        lengths = self.lengths()
        changed = lengths[1:] != lengths[:-1]
        if n and lengths[0] and lengths.min() == lengths.max():  # ids of one length: their bytes gathered at once
            codes = self.codes(np.arange(n), int(lengths[0]))
            for p in range(int(lengths[0])):
                changed |= codes[1:, p] != codes[:-1, p]
        else:
            last = len(self.buf) - 1
            for p in range(int(lengths.max()) if n else 0):
                byte = np.where(p < lengths, self.buf[np.minimum(self.starts + p, last)], 0)
                changed |= byte[1:] != byte[:-1]
        firsts = np.r_[0, np.flatnonzero(changed) + 1] if n else np.zeros(0, dtype=np.int64)
        sizes = np.diff(np.r_[firsts, n])
        return [(self[int(i)], int(i), int(k)) for i, k in zip(firsts, sizes)]

    def decimals(self) -> tuple[np.ndarray, np.ndarray]:
        """(values, read): the cells written as unsigned decimals (``36.5``, ``36``, ``.5``) read
        from their digits, and which were. A value m / 10**k of an integer m below 2**53 is the
        correctly rounded decimal, the float ``float(cell)`` gives."""
        n = len(self)
        values = np.full(n, np.nan)
        read = np.zeros(n, dtype=bool)
        for group in groups_by_length(self.lengths()):
            length = int(self.ends[group[0]] - self.starts[group[0]])
            if not 1 <= length <= _DIGIT_MAX + 1:
                continue
            dot = self.text.find(".", int(self.starts[group[0]]), int(self.ends[group[0]]))
            dot = -1 if dot < 0 else dot - int(self.starts[group[0]])
            if length - (dot >= 0) > _DIGIT_MAX or length == (dot >= 0):
                continue
            codes = self.codes(group, length)
            digits = [codes[:, p] ^ np.uint8(48) for p in range(length) if p != dot]  # '0'..'9' -> 0..9
            ok = codes[:, dot] == ord(".") if dot >= 0 else np.ones(len(group), dtype=bool)
            for digit in digits:
                ok &= digit <= 9
            mantissa = _mantissa(digits)
            if not ok.all():
                group, mantissa = group[ok], mantissa[ok]
            values[group] = mantissa / (10.0 ** (length - dot - 1) if dot >= 0 else 1.0)
            read[group] = True
        return values, read


def _mantissa(digits: list[np.ndarray]) -> np.ndarray:
    """The integers written by the digit columns ``digits`` (most significant first), two
    digits at a time (a pair in uint8, at most 99); int32 up to nine digits, else int64."""
    dtype = np.int32 if len(digits) <= 9 else np.int64
    odd = len(digits) % 2
    value = digits[0].astype(dtype) if odd else np.zeros(len(digits[0]), dtype=dtype)
    for a in range(odd, len(digits), 2):
        value = value * 100 + (digits[a] * np.uint8(10) + digits[a + 1])
    return value


def groups_by_length(lengths: np.ndarray) -> list[np.ndarray]:
    """The rows grouped by their cell's length, ascending within each group: one group without a sort
    when all are equally long; else a stable sort of the lengths as small integers (a radix sort)."""
    if not len(lengths) or lengths.min() == lengths.max():
        return [np.arange(len(lengths))]
    small = lengths.astype(np.uint16) if lengths.max() < 2**16 else lengths
    order = np.argsort(small, kind="stable")
    return np.split(order, np.flatnonzero(np.diff(small[order])) + 1)


def position_major(codes: np.ndarray) -> np.ndarray:
    """``codes`` (rows x positions) with each position's column contiguous in memory (a view of
    a positions x rows array), transposed in blocks of rows that stay in the cache."""
    rows, length = codes.shape
    out = np.empty((length, rows), dtype=codes.dtype)
    for a in range(0, rows, _TRANSPOSE_ROWS):
        out[:, a:a + _TRANSPOSE_ROWS] = codes[a:a + _TRANSPOSE_ROWS].T
    return out.T


def column_of(cells) -> TextColumn | ByteColumn:
    """A column of cells: a :class:`ByteColumn` as it is, a list of strings wrapped."""
    return cells if isinstance(cells, (TextColumn, ByteColumn)) else TextColumn(list(cells))


def split_ascii(text: str, header: str, separator: str, width: int) -> list[ByteColumn] | None:
    """The data columns of a CSV text whose first line is ``header`` (``width`` cells), split on its
    bytes; None unless the text is ASCII without quotes or line breaks other than \\n and \\r\\n, and
    every line has exactly ``width - 1`` separators (blank lines, ragged lines: the caller's general path)."""
    try:
        raw = text.encode("ascii")
    except UnicodeEncodeError:
        return None
    if b'"' in raw or any(b in raw for b in _OTHER_BREAKS) or (b"\r" in raw and
                                                               raw.count(b"\r") != raw.count(b"\r\n")):
        return None
    buf = np.frombuffer(raw, dtype=np.uint8)
    breaks = np.flatnonzero(buf == 10)
    ends = breaks if raw.endswith(b"\n") else np.r_[breaks, len(raw)]
    starts = np.r_[0, breaks + 1][:len(ends)]
    ends = ends - ((ends > starts) & (buf[np.maximum(ends - 1, 0)] == 13))  # \r\n
    if len(ends) < 2 or text[:int(ends[0])] != header:
        return None
    separators = np.flatnonzero(buf == ord(separator))
    if len(separators) != (width - 1) * len(ends):
        return None
    per_line = separators.reshape(len(ends), width - 1)
    if not ((per_line[:, 0] >= starts).all() and (per_line[:, -1] < ends).all()):
        return None
    per_line, starts, ends = per_line[1:], starts[1:], ends[1:]
    cell_starts = [starts] + [per_line[:, j] + 1 for j in range(width - 1)]
    cell_ends = [per_line[:, j] for j in range(width - 1)] + [ends]
    return [ByteColumn(text, buf, a, b) for a, b in zip(cell_starts, cell_ends)]
