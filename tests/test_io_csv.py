"""read_csv on the files devices write: one fixture per device style, rules for separators,
decimal commas, units, encodings, time formats; a cohort survives its bad subjects."""

from __future__ import annotations

import io
from datetime import datetime, timedelta, timezone
from pathlib import Path

import numpy as np
import pytest

import aqf
from aqf.errors import InputError, InputErrors
from aqf.io import read_csv, ucum_unit
from aqf.io.csvreader import detect_separator, uses_decimal_comma

DATA = Path(__file__).parent / "data"
UTC = timezone.utc


def test_berlin_autumn_change_in_local_time():
    # wall clock 01:00-02:50 CEST, 02:00-02:50 again in CET, then to 04:00: 25 samples 10 min apart in UTC
    rec = read_csv(DATA / "csv_berlin_dst_autumn_local.csv", time_column="timestamp", value_column="temp_c",
                   unit="Cel", time_format="local", timezone="Europe/Berlin").one()
    assert rec.interval_minutes == 10.0 and rec.n_samples == 25 and rec.missing == 0
    assert rec.start == datetime(2024, 10, 26, 23, 0, tzinfo=UTC)
    assert rec.start.utcoffset() == timedelta(hours=2) and rec.zone == "Europe/Berlin"
    # the end is 240 min after the start in UTC: 04:00 CET, not 05:00 (wall-clock arithmetic)
    assert rec.end == datetime(2024, 10, 27, 3, 0, tzinfo=UTC) and rec.end.isoformat() == "2024-10-27T04:00:00+01:00"
    assert rec.values == pytest.approx(36.40 + 0.01 * np.arange(25))
    notes = " ".join(rec.dst_notes)
    assert "6 read as the first, 6 as the second occurrence" in notes
    assert "from +02:00 to +01:00 at 2024-10-27T01:00:00+00:00" in notes


def test_berlin_spring_change_in_local_time():
    # 01:45 CET is followed by 03:00 CEST: 15 minutes later, no sample lost
    rec = read_csv(DATA / "csv_berlin_dst_spring_local.csv", time_column="Timestamp", value_column="TEMP_C",
                   unit="°C", time_format="local", timezone="Europe/Berlin").one()
    assert rec.interval_minutes == 15.0 and rec.n_samples == 9 and rec.missing == 1 and rec.gaps == 1
    assert rec.start == datetime(2024, 3, 31, 0, 0, tzinfo=UTC)
    assert np.isnan(rec.values[6]) and rec.values[4] == pytest.approx(36.24)
    assert any("from +01:00 to +02:00" in n for n in rec.dst_notes)


def test_a_wall_time_in_the_spring_gap_is_reported():
    # 02:30 does not exist that night; read with the offset before the change it is 01:30Z
    text = "time,temperature\n2024-03-31 01:30,36.5\n2024-03-31 02:30,36.6\n2024-03-31 04:30,36.7\n"
    rec = read_csv(text, unit="Cel", time_format="local", timezone="Europe/Berlin").one()
    assert any("daylight-saving gap" in n for n in rec.dst_notes)
    assert rec.interval_minutes == 60.0 and rec.start == datetime(2024, 3, 31, 0, 30, tzinfo=UTC)


def test_epoch_milliseconds_in_fahrenheit_two_subjects():
    result = read_csv(DATA / "csv_epoch_ms.csv", time_column="ts", value_column="temp_f", subject_column="patient",
                      unit="degF", time_format="epoch_ms")
    assert not result.errors
    first, second = result.recordings
    assert first.subject_id == "p-001" and first.unit == "[degF]" and first.zone == "+00:00"
    assert first.start == datetime(2024, 3, 1, tzinfo=UTC) and first.interval_minutes == 5.0
    assert first.values == pytest.approx([36.5, 36.6, 36.7, np.nan, 36.8, 36.9], nan_ok=True)
    assert second.values == pytest.approx([37.0, 36.9, 36.8])


def test_epoch_needs_to_be_chosen():
    result = read_csv(DATA / "csv_epoch_ms.csv", time_column="ts", value_column="temp_f", subject_column="patient",
                      unit="degF")  # default rfc3339: epoch numbers are named, never guessed
    assert not result.recordings and result.errors[0].field == "line 2.ts"
    assert "time_format='epoch_s' or 'epoch_ms'" in result.errors[0].reason
    seconds = read_csv("t,v\n1709251200,36.5\n1709251500,36.6\n", time_column="t", value_column="v", unit="C",
                       time_format="epoch_s", timezone="Europe/Berlin").one()
    assert seconds.start == datetime(2024, 3, 1, tzinfo=UTC) and seconds.start.utcoffset() == timedelta(hours=1)



def test_semicolon_with_decimal_comma():
    result = read_csv(DATA / "csv_semicolon_decimal_comma.csv", time_column="Zeit", value_column="Temperatur",
                      unit="°C")
    rec = result.one()
    assert rec.values == pytest.approx([36.52, 36.55, np.nan, 36.61, 36.58], nan_ok=True)
    assert rec.zone == "+01:00" and rec.start == datetime(2024, 1, 15, 7, 0, tzinfo=UTC)


def test_utf16_tab_export():
    result = read_csv(DATA / "csv_utf16_tab.csv", unit="Cel")
    assert [r.subject_id for r in result] == ["K1", "K2"]
    assert result.recordings[0].values == pytest.approx([36.9, 36.8, 36.7])
    big_endian = (DATA / "csv_utf16_tab.csv").read_bytes().decode("utf-16").encode("utf-16-be")
    assert len(read_csv(b"\xfe\xff" + big_endian, unit="Cel")) == 2


@pytest.mark.parametrize("data, words", [
    ("time,temperature\n2024-03-01T00:00:00Z,36.5\n".encode("utf-32"), "UTF-32"),
    ("time,temperature\n2024-03-01T00:00:00Z,36.5\n".encode("utf-16-le"), "UTF-16 without a byte-order mark"),
    ("time,temperature,note\n2024-03-01T00:00:00Z,36.5,Fieber \xfcber Nacht\n".encode("cp1252"), "not UTF-8"),
])
def test_other_encodings_are_named(data, words):
    with pytest.raises(InputError, match=words) as e:
        read_csv(data, unit="Cel")
    assert e.value.field == "csv"


def test_sources_path_bytes_text_and_file_objects():
    path = DATA / "csv_utf16_tab.csv"
    expected = read_csv(path, unit="Cel").recordings[0].values
    for source in (str(path), path.read_bytes(), path.read_bytes().decode("utf-16"), io.BytesIO(path.read_bytes()),
                   io.StringIO(path.read_bytes().decode("utf-16"))):
        assert read_csv(source, unit="Cel").recordings[0].values == pytest.approx(expected)
    with pytest.raises(InputError, match="cannot read") as e:
        read_csv(str(DATA / "no-such-file.csv"), unit="Cel")
    assert e.value.field == "csv"


def test_separator_and_decimal_comma_rules():
    assert detect_separator("time;temperature") == ";"
    assert detect_separator("time\ttemperature") == "\t"
    assert detect_separator("time,temperature") == ","
    assert detect_separator("a;b,c;d") == ";"
    assert uses_decimal_comma(["36,5", "", "37,1"], ";")
    assert not uses_decimal_comma(["36.5", "37.1"], ";")
    assert not uses_decimal_comma(["36.5"], ",")
    with pytest.raises(InputError, match="mixes"):
        uses_decimal_comma(["36,5", "36.6"], "\t")
    with pytest.raises(InputError, match="separator"):
        read_csv("time temperature\n2024 36\n", unit="Cel")


@pytest.mark.parametrize("text, code", [
    ("C", "Cel"), ("°C", "Cel"), ("degC", "Cel"), ("celsius", "Cel"), ("Cel", "Cel"), (" °c ", "Cel"),
    ("F", "[degF]"), ("°F", "[degF]"), ("degF", "[degF]"), ("[degF]", "[degF]"), ("Fahrenheit", "[degF]"),
])
def test_unit_synonyms(text, code):
    assert ucum_unit(text) == code


def test_unknown_unit_and_missing_unit():
    with pytest.raises(InputError) as e:
        read_csv("time,temperature\n2024-03-01T00:00:00Z,36.5\n", unit="K")
    assert e.value.field == "unit"
    result = read_csv("time,temperature\n2024-03-01T00:00:00Z,36.5\n2024-03-01T00:05:00Z,36.6\n")
    assert result.errors[0].field == "unit"


def test_column_mapping_errors_name_the_argument():
    with pytest.raises(InputError) as e:
        read_csv("zeit,temp\n2024-03-01T00:00:00Z,36.5\n", unit="Cel")
    assert e.value.field == "time_column" and "zeit, temp" in str(e.value)
    with pytest.raises(InputError) as e:
        read_csv("time,temp\n2024-03-01T00:00:00Z,36.5\n", unit="Cel", time_column="time")
    assert e.value.field == "value_column"
    with pytest.raises(InputError) as e:
        read_csv("time,temperature\n2024-03-01T00:00:00Z,36.5\n", unit="Cel", subject_column="patient")
    assert e.value.field == "subject_column"


def test_rfc3339_is_strict():
    for bad in ("2024-03-01 00:00:00Z", "2024-W09-5T00:00:00Z", "20240301T000000Z", "2024-03-01T00:00:00"):
        result = read_csv(f"time,temperature\n{bad},36.5\n2024-03-01T00:05:00Z,36.6\n", unit="Cel")
        assert result.errors[0].field == "line 2.time", bad


def test_a_cohort_survives_its_bad_subjects():
    stamps = [f"2024-03-01T00:{m:02d}:00Z" for m in range(0, 60, 5)]
    rows = ["subject_id,time,temperature"]
    for s in range(20):
        rows += [f"S{s},{t},{36.5 + 0.01 * k}" for k, t in enumerate(stamps)]
    rows[1 + 12 * 7 + 3] = "S7,2024-03-01T00:15:00Z,warm"  # a bad value
    rows[1 + 12 * 9 + 4] = "S9,2024-03-01T00:21:00Z,36.5"  # off the grid
    rows.append("S20,2024-03-01T00:00:00Z,36.5")  # one sample: no interval
    result = read_csv("\n".join(rows), unit="Cel")
    assert len(result.recordings) == 18 and [e.subject_id for e in result.errors] == ["S7", "S9", "S20"]
    s7, s9, s20 = result.errors
    assert s7.field == "line 89.temperature" and "'warm' is not a number" in s7.reason
    assert s9.field == "line 114.time" and "irregular" not in s9.reason and "interval" in s9.reason
    assert s20.field == "interval_minutes"
    as_error = s7.as_error()
    assert isinstance(as_error, InputErrors) and "subject 'S7'" in str(as_error)


def test_irregular_sampling_refused_without_resample_and_averaged_with_it():
    rng = np.random.default_rng(7)
    t0 = datetime(2024, 3, 1, tzinfo=UTC)
    offsets = np.cumsum(rng.uniform(1.0, 10.0, size=300))  # 1-10 min jitter
    rows = ["time,temperature"] + [f"{(t0 + timedelta(minutes=float(m))).isoformat()},{36.5 + 0.001 * k:.3f}"
                                   for k, m in enumerate(offsets)]
    text = "\n".join(rows)
    refused = read_csv(text, unit="Cel", interval_minutes=5.0)
    assert refused.errors and not refused.recordings
    with pytest.raises(InputError) as e:
        read_csv(text, unit="Cel", resample=True).one()
    assert e.value.field == "interval_minutes"
    rec = read_csv(text, unit="Cel", interval_minutes=5.0, resample=True).one()
    assert rec.resampled_from == 300 and rec.samples_per_slot.sum() == 300
    assert rec.interval_minutes == 5.0 and rec.start.minute % 5 == 0
    assert rec.n_observed == int((rec.samples_per_slot > 0).sum())
    regular = read_csv("time,temperature\n2024-03-01T00:00:00Z,36.5\n2024-03-01T00:05:00Z,36.6\n", unit="Cel",
                       interval_minutes=5.0, resample=True).one()
    assert regular.resampled_from is None  # regular data is placed, not averaged


@pytest.mark.slow
def test_resampled_jitter_gives_the_regular_theta_within_noise():
    # 3 days at 5 min; the irregular device reads the same path at jittered times (1-10 min apart)
    model = aqf.Drcm4(u_star=36.0)
    z, x = aqf.simulate(model, (0.01, 0.3), 3 * 288, seed=11, return_states=True)
    rng = np.random.default_rng(11)
    t0 = datetime(2024, 3, 1, tzinfo=UTC)
    times = np.cumsum(rng.uniform(1.0, 10.0, size=1200))
    times = times[times < 5.0 * (len(z) - 1)]
    truth = np.interp(times, 5.0 * np.arange(len(z)), x.sum(axis=1))
    noisy = truth + 0.125 * rng.standard_normal(len(times))
    rows = ["time,temperature"] + [f"{(t0 + timedelta(minutes=float(m))).isoformat()},{v:.4f}"
                                   for m, v in zip(times, noisy)]
    rec = read_csv("\n".join(rows), unit="Cel", interval_minutes=5.0, resample=True, artefacts="keep").one()
    regular = aqf.identify(model, z).theta
    resampled = aqf.identify(model, np.asarray(rec.values)).theta
    # Seeds 11-13 give |log ratio| <= 0.21 (sigma is higher: slot means carry less noise than the
    # paper's R assumes). 0.4 is inside the AQF's own seed-to-seed spread of one fit (median
    # theta error 0.18, p90 0.45 in docs/accuracy.md) and far below a wrong grid (tau off by 2x).
    assert np.all(np.abs(np.log(resampled / regular)) < 0.4), (regular, resampled)


def test_values_out_of_range_and_artefact_floor():
    result = read_csv("time,temperature\n2024-03-01T00:00:00Z,36.5\n2024-03-01T00:05:00Z,46.0\n", unit="Cel")
    assert result.errors[0].field == "line 3.temperature" and "physiological" in result.errors[0].reason
    kept = read_csv("time,temperature\n2024-03-01T00:00:00Z,36.5\n2024-03-01T00:05:00Z,24.0\n", unit="Cel",
                    artefacts="keep")
    assert kept.errors[0].field == "line 3.temperature"


def test_quoted_cells_and_interleaved_subjects():
    text = ('"subject_id","time","temperature"\r\n'
            '"A","2024-03-01T00:00:00Z","36.5"\r\n"B","2024-03-01T00:00:00Z","37.0"\r\n'
            '"A","2024-03-01T00:05:00Z","36.6"\r\n"B","2024-03-01T00:05:00Z","37.1"\r\n')
    a, b = read_csv(text, unit="Cel")
    assert (a.subject_id, b.subject_id) == ("A", "B")
    assert a.values == pytest.approx([36.5, 36.6]) and b.values == pytest.approx([37.0, 37.1])
    with pytest.raises(InputErrors) as e:
        read_csv('time,temperature\n"2024-03-01T00:00:00Z",36.5,extra\n', unit="Cel")
    assert e.value.field == "line 2"


def test_times_outside_the_calendar_are_refused():
    text = "t,v\n1e300,36.5\n2e300,36.6\n"
    result = read_csv(text, time_column="t", value_column="v", unit="C", time_format="epoch_s", interval_minutes=5)
    assert result.errors[0].field == "t" and "1-9999" in result.errors[0].reason
    for bad in (float("inf"), 1e9, 0.0, -5.0):
        with pytest.raises(InputError) as e:
            read_csv("time,temperature\n2024-03-01T00:00:00Z,36.5\n", unit="C", interval_minutes=bad)
        assert e.value.field == "interval_minutes"
