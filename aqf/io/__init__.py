"""Readers: files as devices and clinical systems write them -> regular series in Cel.

One parser serves the library, the CLI and the service:

* :func:`read_csv` - CSV from thermometers and pipelines (separators, decimal commas,
  column names, unit synonyms, RFC 3339 / local wall time / epoch, UTF-8 and UTF-16);
* :func:`read_fhir` - HL7 FHIR R4 JSON: a Bundle or one Observation of body temperature;
* :func:`as_regular` - a pandas Series with a DatetimeIndex (or times and values) -> the
  model grid.

Both readers return a :class:`ReadResult`: one :class:`Recording` per subject that could be
read, one :class:`SubjectError` per subject that could not. pandas is optional: it is
imported only by the functions that take or give pandas objects.
"""

from .artefacts import Artefact, ArtefactRules, find_artefacts
from .csvreader import read_csv
from .fhir import BODY_TEMPERATURE_LOINC, read_fhir
from .grid import (DEFAULT_TOLERANCE, MAX_SLOT_RATIO, MAX_SLOTS, GridPlacement, IrregularSamplingError,
                   check_grid_size, infer_grid, place_on_grid, resample_mean)
from .recording import ReadOptions, ReadResult, Recording, SubjectError
from .regular import as_regular
from .units import ucum_unit

__all__ = [
    "read_csv", "read_fhir", "as_regular",
    "Recording", "ReadResult", "SubjectError", "ReadOptions",
    "Artefact", "ArtefactRules", "find_artefacts",
    "GridPlacement", "IrregularSamplingError", "place_on_grid", "infer_grid", "resample_mean", "check_grid_size",
    "DEFAULT_TOLERANCE", "MAX_SLOTS", "MAX_SLOT_RATIO", "BODY_TEMPERATURE_LOINC", "ucum_unit",
]
