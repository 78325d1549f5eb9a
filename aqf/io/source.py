"""Bytes and text of an upload: a path, bytes, text or a file object; encodings checked."""

from __future__ import annotations

import codecs
import os
from pathlib import Path

from ..errors import InputError

__all__ = ["read_text"]

_BOMS = (
    (codecs.BOM_UTF32_LE, None, "UTF-32 (LE)"),
    (codecs.BOM_UTF32_BE, None, "UTF-32 (BE)"),
    (codecs.BOM_UTF8, "utf-8-sig", "UTF-8"),
    (codecs.BOM_UTF16_LE, "utf-16", "UTF-16 (LE)"),
    (codecs.BOM_UTF16_BE, "utf-16", "UTF-16 (BE)"),
)


def decode(data: bytes, field: str = "file") -> str:
    """Text of ``data``: UTF-8 with or without a byte-order mark, or UTF-16 with one.

    Raises
    ------
    InputError
        Any other encoding, named where it can be told (UTF-32, UTF-16 without a BOM), else
        the first byte that is not UTF-8.
    """
    for bom, codec, name in _BOMS:
        if data.startswith(bom):
            if codec is None:
                raise InputError(f"the file is {name}; use UTF-8 (with or without BOM) or UTF-16 with BOM",
                                 field=field)
            try:
                return data.decode(codec)
            except UnicodeDecodeError as e:
                raise InputError(f"the file starts with a {name} byte-order mark but is not valid {name} "
                                 f"(byte {e.start})", field=field) from None
    if b"\x00" in data[:4096]:  # text has no NUL bytes; UTF-16 of ASCII is half NULs
        raise InputError("the file looks like UTF-16 without a byte-order mark (it has NUL bytes); save it as "
                         "UTF-8 or UTF-16 with BOM", field=field)
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as e:
        bad = data[e.start]
        raise InputError(f"the file is not UTF-8 (byte 0x{bad:02x} at offset {e.start}; Latin-1 or Windows-1252?); "
                         "use UTF-8 (with or without BOM) or UTF-16 with BOM", field=field) from None


def read_text(source, field: str = "file") -> str:
    """The text of ``source``.

    ``source`` is a :class:`pathlib.Path` or other path-like, ``bytes``, a binary or text
    file object, or ``str``: a ``str`` with a line break is the content itself, one without
    is a file path.
    """
    if isinstance(source, (bytes, bytearray, memoryview)):
        return decode(bytes(source), field)
    if isinstance(source, str) and ("\n" in source or "\r" in source):
        return source[1:] if source.startswith("\ufeff") else source
    if isinstance(source, (str, os.PathLike)):
        try:
            return decode(Path(source).read_bytes(), field)
        except OSError as e:
            raise InputError(f"cannot read {os.fspath(source)!r}: {e.strerror or e}", field=field) from None
    if hasattr(source, "read"):
        content = source.read()
        if isinstance(content, (bytes, bytearray)):
            return decode(bytes(content), field)
        return content[1:] if content.startswith("\ufeff") else content
    raise InputError(f"cannot read a {type(source).__name__}: give a path, bytes, text or a file object", field=field)
