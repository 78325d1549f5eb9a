"""``app.domain.jobs.run_job`` (what the workers and ``aqf fit`` run) == aqf.identify / aqf.estimate."""

from __future__ import annotations

import json
import math
from datetime import datetime, timedelta, timezone

import numpy as np
import pytest
from app_helpers import IDENTITY_FIELDS, assert_same_document, series_json, simulated

import aqf
from app.domain.configs import parse_config_json
from app.domain.ingest import parse_series_json
from app.domain.jobs import run_job

START = datetime(2024, 3, 1, 0, 0, tzinfo=timezone(timedelta(hours=2)))
EXPLICIT = {"prior": "explicit", "x0bar": [0.5, -0.5, 0.0, 36.0],
            "Pi0": [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 0.1, 0], [0, 0, 0, 4]]}


@pytest.mark.parametrize("cfg,model_kw,fit_kw", [
    ({}, {}, {}),
    ({"prior": "paper"}, {"prior": "paper", "u_star": 36.0}, {}),
    ({"prior": "diffuse", "noise_std": 0.1}, {"prior": "diffuse", "R": 0.01}, {}),
    ({"noise": "fixed"}, {"R": 0.125**2}, {}),
    ({"R": 0.0004, "method": "mle"}, {"R": 0.0004}, {"method": "mle"}),
    (EXPLICIT, {"prior": "explicit", "x0bar": np.array(EXPLICIT["x0bar"]), "Pi0": np.array(EXPLICIT["Pi0"], float)}, {}),
    ({"method": "mle"}, {}, {"method": "mle"}),
    ({"optimizer": "lbfgsb", "theta0": {"lambda": 1e-3, "sigma": 0.1},
      "bounds": {"lambda": [1e-5, 0.5], "sigma": [1e-3, 3.0]}},
     {}, {"optimizer": "lbfgsb", "theta0": (1e-3, 0.1), "bounds": ((1e-5, 0.5), (1e-3, 3.0))}),
    # an estimated noise's start and bounds, given as its std: the library takes their squares
    ({"theta0": {"lambda": 1e-3, "sigma": 0.1, "noise_std": 0.2}, "bounds": {"noise_std": [0.15, 0.5]}},
     {}, {"theta0": (1e-3, 0.1, 0.2**2), "bounds": ((1e-6, 1.0), (1e-6, 10.0), (0.15**2, 0.5**2))}),
])
def test_run_job_equals_aqf(cfg, model_kw, fit_kw):
    values: list = simulated(seed=41, n=400)
    values[50:53] = [None, None, None]
    series = parse_series_json(series_json(values, start=START), tolerance=0.1)
    config = parse_config_json({"identification_window": "first 24 h", **cfg})
    res = run_job(series, config)
    json.dumps(res, allow_nan=False)
    # the service's default: the noise estimated (theta = lambda, sigma, R) unless the config fixes it
    model = aqf.Drcm4(**{"tau": 5.0, "period": 1440.0, "R": "estimate", "prior": "auto", **model_kw})
    z = np.array([np.nan if v is None else v for v in values])
    if model.estimates_noise and "theta0" in fit_kw and len(fit_kw["theta0"]) == 2:  # R's: the model's, on this series
        resolved = model.prior_for("aqf", z[:288])
        fit_kw = {**fit_kw, "theta0": fit_kw["theta0"] + (resolved.default_theta0()[2],),
                  "bounds": fit_kw["bounds"] + (tuple(resolved.default_bounds()[2]),)}
    fit = aqf.identify(model, z[:288], **fit_kw)
    est = aqf.estimate(model, fit.theta, z, start=START)
    np.testing.assert_allclose([res["theta"]["lambda"], res["theta"]["sigma"]], fit.theta[:2], rtol=1e-9)
    if model.estimates_noise:
        R, se_R = fit.theta[2], fit.std_errors[2]
        np.testing.assert_allclose(res["theta"]["noise_std"], np.sqrt(R), rtol=1e-9)
        np.testing.assert_allclose(res["std_errors"]["noise_std"], se_R / (2 * np.sqrt(R)), rtol=1e-9)
        assert res["on_bound"]["noise_std"] == bool(fit.on_bound[2])
        assert res["model"]["noise"] == "estimate" and res["model"]["R"] is None
    else:
        assert "noise_std" not in res["theta"] and res["model"]["noise"] == "fixed"
        assert res["model"]["R"] == pytest.approx(model_kw["R"], rel=1e-12)
    assert res["warnings"] == [w.as_dict() for w in fit.warnings]
    np.testing.assert_allclose(res["daily_mean"]["track"]["values"], est.daily_mean, rtol=1e-9)
    np.testing.assert_allclose(res["circadian"]["curve"], est.curve, rtol=1e-9)
    assert res["circadian"]["acrophase_clock"] == est.acrophase_clock
    assert res["circadian"]["times"][0] == "2024-03-01T00:00:00+02:00"
    assert res["identification_samples"] == 288 and res["n_samples"] == 400
    assert res["diagnostics"]["standardized_innovations"][51] is None


def test_run_job_reports_the_smoother_and_the_days():
    """400 samples from midnight at +02:00 span two local days: 288 + 112 samples."""
    values: list = simulated(seed=43, n=400)
    series = parse_series_json(series_json(values, start=START), tolerance=0.1)
    res = run_job(series, parse_config_json({}))
    json.dumps(res, allow_nan=False)
    model = aqf.Drcm4(R="estimate")
    z = np.array(values, dtype=float)
    fit = aqf.identify(model, z)
    est = aqf.estimate(model, fit.theta, z, start=START, smooth=True, tau=5.0)
    np.testing.assert_allclose(res["circadian"]["smoothed_curve"], est.smoothed_curve, rtol=1e-9)
    track = res["daily_mean"]["smoothed_track"]
    np.testing.assert_allclose(track["values"], est.smoothed_daily_mean, rtol=1e-9)
    np.testing.assert_allclose(track["std"], est.smoothed_daily_mean_std, rtol=1e-9)
    # a constant daily mean: the series' smoothed mean is every sample's, with the same std
    assert res["daily_mean"]["smoothed_value"] == pytest.approx(est.smoothed_daily_mean[0], rel=1e-12)
    assert res["daily_mean"]["smoothed_std"] == pytest.approx(est.smoothed_daily_mean_std[0], rel=1e-6)
    assert [d["date"] for d in res["days"]] == ["2024-03-01", "2024-03-02"]
    assert [d["n_samples"] for d in res["days"]] == [288, 112]
    assert res["days"][0]["change"] is None
    # a constant daily mean: the rows are the step scan's (the whole series, theta by MLE
    # started at the job's fit)
    scan = aqf.scan_steps(model, z, start=START, tau=5.0, theta_start=fit.theta)
    assert res["days"][1]["daily_mean"] == pytest.approx(scan.days[1].daily_mean, rel=1e-9)
    assert res["days"][1]["daily_mean_std"] == pytest.approx(scan.days[1].daily_mean_std, rel=1e-9)
    assert res["steps"]["candidates"] == 1 and res["steps"]["false_step_rate"] == 0.05
    assert res["steps"]["threshold"] == pytest.approx(scan.threshold, rel=1e-12)
    assert [s["date"] for s in res["steps"]["found"]] == [s.date.isoformat() for s in scan.steps]
    if not scan.steps:  # no step: the same level both days, their change 0 +- 0
        assert res["days"][1]["change"] == 0.0 and res["days"][1]["change_std"] == 0.0


def test_run_job_places_a_step_at_local_midnight():
    """Two days at +02:00 with +0.6 C from the second local day on: the scan's step, its
    interval, and the day rows that carry it."""
    values = np.array(simulated(seed=45, n=576), dtype=float)
    values[288:] += 0.6
    series = parse_series_json(series_json([round(v, 3) for v in values], start=START), tolerance=0.1)
    res = run_job(series, parse_config_json({"method": "mle"}))
    json.dumps(res, allow_nan=False)
    [step] = res["steps"]["found"]
    assert step["date"] == "2024-03-02" and step["ci_low"] < 0.6 < step["ci_high"] and step["ci_low"] > 0
    assert res["days"][1]["change"] == pytest.approx(step["size"], rel=1e-12)
    assert res["days"][1]["change_std"] == pytest.approx(step["std"], rel=1e-12)
    assert step["statistic"] > res["steps"]["threshold"]


def test_run_job_counts_the_days_in_the_config_timezone():
    """The config's IANA zone is the library's tz of the per-day rows: the same rows as
    aqf.estimate(..., tz=zone) on the series' fixed +02:00 offset."""
    values: list = simulated(seed=47, n=600)
    series = parse_series_json(series_json(values, start=START), tolerance=0.1)
    res = run_job(series, parse_config_json({"timezone": "America/New_York", "method": "mle"}))
    z = np.array(values, dtype=float)
    fit = aqf.identify(aqf.Drcm4(), z, method="mle")
    est = aqf.estimate(aqf.Drcm4(), fit.theta, z, start=START, smooth=True, tau=5.0, tz="America/New_York")
    assert [d["date"] for d in res["days"]] == [r.date.isoformat() for r in est.days] == [
        "2024-02-29", "2024-03-01", "2024-03-02"]
    assert [d["n_samples"] for d in res["days"]] == [r.n_samples for r in est.days] == [84, 288, 228]
    assert [d["acrophase_clock"] for d in res["days"]] == [r.acrophase_clock for r in est.days]


def test_the_uploads_zone_counts_the_days_and_the_config_overrides_it():
    """A series uploaded with timezone=Europe/Berlin has that zone: its days follow the DST
    change (2024-03-31 has 23 h); a config timezone counts them in its own zone instead."""
    from app.domain.ingest import UploadOptions

    start = datetime(2024, 3, 30, 0, 0, tzinfo=timezone(timedelta(hours=1)))
    series = parse_series_json(series_json(simulated(seed=49, n=852), start=start), tolerance=0.1,
                               options=UploadOptions(timezone="Europe/Berlin"))
    berlin = run_job(series, parse_config_json({"method": "mle"}))["days"]
    assert [d["n_samples"] for d in berlin] == [288, 276, 288]
    utc = run_job(series, parse_config_json({"method": "mle", "timezone": "UTC"}))["days"]
    assert [(d["date"], d["n_samples"]) for d in utc] == [("2024-03-29", 12), ("2024-03-30", 288),
                                                          ("2024-03-31", 288), ("2024-04-01", 264)]


@pytest.mark.parametrize("n", [10, 14, 144])
def test_automatic_harmonics_on_a_short_recording_fits_what_it_can(n):
    """Fewer samples than a candidate needs leave that candidate out (K = 2 needs 12 and
    K = 3 16 measured samples) instead of failing the job; the AQF then fits the choice."""
    series = parse_series_json(series_json(simulated(seed=48, n=n), start=START), tolerance=0.1)
    res = run_job(series, parse_config_json({"harmonics": "auto"}))
    json.dumps(res, allow_nan=False)
    fitted = [(c["harmonics"], c["drift"]) for c in res["model_choice"]]
    need = {(1, False): 8, (2, False): 12, (3, False): 16, (1, True): 8}
    assert fitted == [k for k in [(1, False), (2, False), (3, False), (1, True)] if need[k] <= n]
    assert (res["model"]["harmonics"], res["model"]["drift"]) in fitted


def test_a_single_local_day_has_no_day_rows():
    series = parse_series_json(series_json(simulated(seed=44, n=200), start=START), tolerance=0.1)
    res = run_job(series, parse_config_json({}))
    assert res["days"] is None and res["steps"] is None


def test_run_job_with_two_harmonics_equals_aqf():
    values: list = simulated(seed=45, n=600)
    series = parse_series_json(series_json(values, start=START), tolerance=0.1)
    res = run_job(series, parse_config_json({"harmonics": 2}))
    model = aqf.Drcm(harmonics=2, R="estimate")
    fit = aqf.identify(model, np.array(values))
    np.testing.assert_allclose([res["theta"][k] for k in ("lambda", "sigma")], fit.theta[:2], rtol=1e-9)
    np.testing.assert_allclose(res["theta"]["noise_std"], np.sqrt(fit.theta[2]), rtol=1e-9)
    assert res["model"]["harmonics"] == 2 and res["model"]["name"] == "drcm" and res["model_choice"] is None


def test_run_job_with_automatic_harmonics_reports_every_candidate():
    values: list = simulated(seed=46, n=600)
    series = parse_series_json(series_json(values, start=START), tolerance=0.1)
    res = run_job(series, parse_config_json({"harmonics": "auto", "method": "mle"}))
    json.dumps(res, allow_nan=False)
    choice = res["model_choice"]
    assert [(c["harmonics"], c["drift"]) for c in choice] == [(1, False), (2, False), (3, False), (1, True)]
    best = min(choice, key=lambda c: c["bic"])
    assert (res["model"]["harmonics"], res["model"]["drift"]) == (best["harmonics"], best["drift"])
    assert all(0.0 <= c["whiteness_p"] <= 1.0 for c in choice)


@pytest.mark.parametrize("bad", [0, 13])
def test_harmonics_out_of_range_is_a_422_naming_the_field(bad):
    from app.problems import ProblemError

    with pytest.raises(ProblemError) as err:
        parse_config_json({"harmonics": bad})
    assert err.value.status == 422
    assert [e["field"] for e in err.value.errors] == ["harmonics"]


def test_noise_config_rules():
    """Neither R nor noise_std: estimated; either one, or "fixed": fixed; "estimate" with a value: 422."""
    from app.problems import ProblemError

    assert parse_config_json({})["noise"] == "estimate" and parse_config_json({})["R"] is None
    assert parse_config_json({"noise_std": 0.02})["noise"] == "fixed"
    assert parse_config_json({"R": 0.0004})["R"] == 0.0004
    fixed = parse_config_json({"noise": "fixed"})
    assert fixed["noise"] == "fixed" and fixed["R"] == 0.125**2
    for given in ({"R": 0.01}, {"noise_std": 0.1}):
        with pytest.raises(ProblemError) as e:
            parse_config_json({"noise": "estimate", **given}, prefix="config")
        assert e.value.status == 422 and [x["field"] for x in e.value.errors] == ["config.noise"]


def test_a_stored_config_without_noise_keeps_its_R():
    """A config normalized before the noise could be estimated holds R and no "noise": fixed."""
    from app.domain.configs import model_arguments

    stored = {k: v for k, v in parse_config_json({"R": 0.0004}).items() if k != "noise"}
    assert model_arguments(stored, interval=5.0)["R"] == 0.0004


def test_a_converged_fit_with_warnings_lists_them():
    """Data of a clinical probe (R = 0.02^2) fitted with the paper's R = 0.125^2: the innovations
    are not white (the library's own test measures it in 18 of 20 seeds); with the noise
    estimated (the default) the same series gives no such warning. Both fits succeed."""
    model = aqf.Drcm4(R=0.02**2, u_star=36.0)
    values = [float(v) for v in aqf.simulate(model, theta=(0.01, 0.3), n=576, seed=3)]
    series = parse_series_json(series_json(values, start=START), tolerance=0.1)
    wrong = run_job(series, parse_config_json({"R": 0.125**2}))
    json.dumps(wrong, allow_nan=False)
    assert wrong["converged"]
    assert "innovations_not_white" in [w["code"] for w in wrong["warnings"]]
    assert all(set(w) == {"code", "message"} and w["message"] for w in wrong["warnings"])
    estimated = run_job(series, parse_config_json({}))
    assert "noise_std" in estimated["theta"]
    assert "innovations_not_white" not in [w["code"] for w in estimated["warnings"]]


def test_a_short_series_warns_that_the_rhythm_is_extrapolated():
    series = parse_series_json(series_json(simulated(seed=5, n=144), start=START), tolerance=0.1)
    res = run_job(series, parse_config_json({}))
    assert "shorter_than_one_period" in [w["code"] for w in res["warnings"]]


def test_a_result_stored_as_summary_and_compact_arrays_reads_back_exactly():
    import json

    from app_helpers import simulated

    from app.domain.jobs import run_job
    from app.domain.results import join_result, split_result
    from app.store.sql import pack_arrays, unpack_arrays

    values = simulated(seed=21, n=576)
    values[40:44] = [None] * 4
    series = {"start": "2024-03-01T00:00:00+01:00", "interval_minutes": 5.0, "values": values, "n_samples": 576}
    doc = run_job(series, {})
    summary, arrays = split_result(doc, series)
    assert "values" not in summary["daily_mean"]["track"] and "times" not in summary["circadian"]
    assert summary["theta"] == doc["theta"] and summary["daily_mean"]["value"] == doc["daily_mean"]["value"]
    back = join_result(json.loads(json.dumps(summary)), unpack_arrays(pack_arrays(arrays)))
    assert back == doc
    assert json.dumps(back, allow_nan=False, sort_keys=True) == json.dumps(doc, allow_nan=False, sort_keys=True)
    stored = len(json.dumps(summary)) + len(pack_arrays(arrays))
    assert stored < len(json.dumps(doc)) / 3  # 14 KB instead of 52 KB per subject-day at 5-min sampling
    # a document of another shape (stand-in job functions) is kept whole
    assert split_result({"n": 3}, series) == ({"n": 3}, {})
    assert join_result({"n": 3}, None) == {"n": 3}


def test_packed_arrays_read_back_bit_for_bit_and_blobs_of_the_earlier_layout_still_read():
    """The byte planes give back every value's bits (NaN, signed zeros, subnormals
    included); a blob written as values one after the other (a bare list for header)
    reads as before."""
    import json
    import struct
    import zlib

    from app.store.sql import pack_arrays, unpack_arrays

    rng = np.random.default_rng(5)
    arrays = {"a": 36.6 + rng.normal(size=577), "b": np.array([np.nan, -0.0, 0.0, 5e-324, -np.inf, 1e308]),
              "empty": np.empty(0)}
    back = unpack_arrays(pack_arrays(arrays))
    assert list(back) == list(arrays)
    for name, a in arrays.items():
        assert back[name].dtype == float and back[name].tobytes() == a.astype("<f8").tobytes()
    assert unpack_arrays(pack_arrays({})) == {}
    header = json.dumps([[name, a.size] for name, a in arrays.items()]).encode()
    earlier = zlib.compress(struct.pack("<I", len(header)) + header
                            + b"".join(a.astype("<f8").tobytes() for a in arrays.values()), 1)
    for name, a in unpack_arrays(earlier).items():
        assert a.tobytes() == arrays[name].astype("<f8").tobytes()


def _stored_and_read(series: dict, config: dict) -> tuple[dict, dict]:
    """What a worker stores (run_job_stored, through JSON as the store keeps it) and the
    document a reader gets of it (the arrays recomputed by result_arrays)."""
    from app.domain.jobs import result_arrays, run_job_stored
    from app.domain.results import join_result

    stored = run_job_stored(series, config)
    assert stored.arrays == {}  # nothing per sample is stored
    summary = json.loads(json.dumps(stored.summary, allow_nan=False))
    return summary, join_result(summary, result_arrays(series, config, summary))


_DOCUMENT_CASES = [  # (id, config, samples, gaps, start, seed)
    ("one day, R fixed", {"noise": "fixed", "R": 0.125**2}, 288, (), START, 51),
    ("one day, R estimated, gaps", {}, 288, ((30, 41), (280, 288)), START, 52),
    ("one day, mle, Berlin", {"method": "mle", "timezone": "Europe/Berlin"}, 288, ((0, 3),), START, 53),
    ("one day, two harmonics", {"noise": "fixed", "harmonics": 2}, 288, ((100, 104),), START, 54),
    ("harmonics auto, two days", {"harmonics": "auto"}, 576, ((300, 320),), START, 55),
    ("three days in Berlin across the change", {"timezone": "Europe/Berlin", "identification_window": "first 24 h"},
     864, ((10, 12),), datetime(2026, 3, 28, tzinfo=timezone(timedelta(hours=1))), 56),
    ("two days, R fixed, gaps", {"noise": "fixed"}, 576, ((100, 130),),
     datetime(2024, 6, 1, 21, 40, tzinfo=timezone(timedelta(hours=-3.5))), 57),
]


@pytest.mark.parametrize("name,cfg,n,gaps,start,seed", _DOCUMENT_CASES, ids=[c[0] for c in _DOCUMENT_CASES])
def test_the_stored_summary_with_its_recomputed_arrays_is_the_jobs_document(name, cfg, n, gaps, start, seed):
    """The document a reader gets of a stored result (the summary of run_job_stored and the
    per-sample arrays recomputed from the series and the stored theta) is run_job's document,
    the one the job stored before (its summary and arrays), bit for bit: every array, the
    sample times, theta and its SEs, the per-day rows and the steps; over one local day of a
    constant mean the smoothed daily mean and its std within RTOL_SMOOTHED_MEAN_IDENTITY."""
    from app.domain.results import split_result

    values: list = simulated(seed=seed, n=n)
    for lo, hi in gaps:
        values[lo:hi] = [None] * (hi - lo)
    series = parse_series_json(series_json(values, start=start), tolerance=0.1)
    config = parse_config_json(cfg)
    doc = run_job(series, config)
    summary, read = _stored_and_read(series, config)
    assert_same_document(read, doc)
    before, _ = split_result(doc, series)  # the summary the job stored with its arrays
    raw = summary.pop("per_sample")["theta"]  # theta as the fit gave it; the document shows sqrt(R)
    assert [math.sqrt(v) if name == "noise_std" else v for name, v in zip(doc["theta"], raw)] == [
        *doc["theta"].values()]
    for key in IDENTITY_FIELDS:
        before["daily_mean"].pop(key), summary["daily_mean"].pop(key)
    assert json.dumps(summary) == json.dumps(before)  # the same fields in the same order


def test_a_drifting_mean_is_read_back_with_its_smoothed_arrays(monkeypatch):
    """The drifting-mean model (chosen by "harmonics": "auto"; here the only candidate) runs
    the smoother in the job: the stored summary with its recomputed arrays is run_job's
    document bit for bit, the smoothed daily mean included."""
    import app.domain.jobs as jobs

    monkeypatch.setattr(jobs, "candidate_models", lambda config, *, interval, n_observed=None: [
        jobs.build_model(config, interval=interval, harmonics=1, drift=True)])
    values = [round(float(v), 4) for v in aqf.simulate(aqf.Drcm(drift=True, u_star=36.0), (0.01, 0.3, 0.5), 576,
                                                          seed=58)]
    values[200:210] = [None] * 10
    series = parse_series_json(series_json(values, start=START), tolerance=0.1)
    config = parse_config_json({"harmonics": "auto"})
    doc = run_job(series, config)
    assert doc["model"]["drift"] and doc["daily_mean"]["smoothed_track"] is not None
    assert_same_document(_stored_and_read(series, config)[1], doc)


def _without_shortcuts(monkeypatch):
    """The general paths in place of the loop-free ones: the UD recursion for a diagonal
    matrix, allclose for a prior's symmetry, every sample's date for the day bounds."""
    from reference.calendar import day_bounds_sample_by_sample

    import aqf.days
    import aqf.models.drcm
    import aqf.models.drcm4
    import aqf.ud

    monkeypatch.setattr(aqf.ud, "_diagonal_factors", aqf.ud._recursion_factors)
    for module in (aqf.models.drcm, aqf.models.drcm4):
        monkeypatch.setattr(module, "is_symmetric", lambda P: bool(np.allclose(P, P.T)))
    monkeypatch.setattr(aqf.days, "day_bounds", day_bounds_sample_by_sample)


_SHORTCUT_CASES = [  # (config, samples, gaps, start, seed)
    ({"noise": "fixed", "R": 0.125**2}, 288, (), START, 31),
    ({}, 288, (), START, 32),  # R estimated
    ({"noise": "fixed", "prior": "paper", "u_star": 36.6}, 288, (), START, 33),
    ({"noise": "fixed", "prior": "diffuse"}, 288, ((30, 41), (200, 203)), START, 34),
    ({"timezone": "Europe/Berlin", "identification_window": "first 24 h"}, 864, (),
     datetime(2026, 3, 28, tzinfo=timezone(timedelta(hours=1))), 35),  # three days across the change
    ({"noise": "fixed"}, 576, ((100, 130),), datetime(2024, 6, 1, 21, 40, tzinfo=timezone(timedelta(hours=-3.5))), 36),
]


@pytest.mark.parametrize("cfg,n,gaps,start,seed", _SHORTCUT_CASES)
def test_the_job_document_is_the_same_without_the_loop_free_shortcuts(monkeypatch, cfg, n, gaps, start, seed):
    """The shortcuts of the job's cost (a diagonal UD factor without the recursion, a
    symmetry tried by equality first, the day bounds by bisection in a fixed offset) give
    the same result document, compared as JSON text (floats by repr: bit for bit), the
    stored summary with the arrays a reader recomputes included."""
    values: list = simulated(seed=seed, n=n)
    for lo, hi in gaps:
        values[lo:hi] = [None] * (hi - lo)
    series = parse_series_json(series_json(values, start=start), tolerance=0.1)
    config = parse_config_json(cfg)

    def documents():
        return [json.dumps(d, sort_keys=True, allow_nan=False)
                for d in (run_job(series, config), _stored_and_read(series, config)[1])]

    fast = documents()
    with monkeypatch.context() as m:
        _without_shortcuts(m)
        general = documents()
    assert fast == general
