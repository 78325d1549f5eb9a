"""Temperature units: the synonyms devices write, mapped to UCUM, and conversion to Cel."""

from __future__ import annotations

import numpy as np

from ..errors import InputError

__all__ = ["UCUM_UNITS", "PHYSIOLOGICAL_RANGE_CEL", "ucum_unit", "to_celsius"]

UCUM_UNITS = ("Cel", "[degF]")

#: Values outside this range (in Cel) cannot be a human body temperature; a reader refuses them.
PHYSIOLOGICAL_RANGE_CEL = (25.0, 45.0)

_SYNONYMS = {
    "cel": "Cel", "c": "Cel", "°c": "Cel", "degc": "Cel", "celsius": "Cel", "deg c": "Cel",
    "℃": "Cel", "º c": "Cel", "ºc": "Cel", "degree celsius": "Cel", "degrees celsius": "Cel",
    "[degf]": "[degF]", "f": "[degF]", "°f": "[degF]", "degf": "[degF]", "fahrenheit": "[degF]",
    "deg f": "[degF]", "℉": "[degF]", "ºf": "[degF]", "degree fahrenheit": "[degF]",
    "degrees fahrenheit": "[degF]",
}


def ucum_unit(text: str, field: str = "unit") -> str:
    """The UCUM code (``"Cel"`` or ``"[degF]"``) of a unit as devices and people write it.

    Accepts the UCUM codes themselves and ``C``, ``°C``, ``degC``, ``celsius``, ``F``,
    ``°F``, ``degF``, ``fahrenheit`` (case-insensitive, surrounding blanks ignored).

    Raises
    ------
    InputError
        Any other text, with ``field``.
    """
    key = " ".join(str(text).strip().lower().split())
    try:
        return _SYNONYMS[key]
    except KeyError:
        raise InputError(f"unknown temperature unit {text!r}; use 'Cel' or '[degF]' "
                         "(or C, °C, degC, celsius, F, °F, degF)", field=field) from None


def to_celsius(values, unit: str) -> np.ndarray:
    """Values in ``unit`` (UCUM ``Cel`` or ``[degF]``) as float Cel; NaN stays NaN.

    degF -> Cel by (F - 32) * 5/9.
    """
    v = np.asarray(values, dtype=float)
    if unit == "Cel":
        return v.copy()
    if unit == "[degF]":
        return (v - 32.0) * (5.0 / 9.0)
    raise InputError(f"unknown unit {unit!r}; use 'Cel' or '[degF]'", field="unit")
