"""``app.domain.jobs.run_job`` (what the workers and ``aqf fit`` run) == aqf.identify / aqf.estimate."""

from __future__ import annotations

import json
from datetime import datetime, timedelta, timezone

import numpy as np
import pytest
from app_helpers import series_json, simulated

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
    (EXPLICIT, {"prior": "explicit", "x0bar": np.array(EXPLICIT["x0bar"]), "Pi0": np.array(EXPLICIT["Pi0"], float)}, {}),
    ({"method": "mle"}, {}, {"method": "mle"}),
    ({"optimizer": "lbfgsb", "theta0": {"lambda": 1e-3, "sigma": 0.1},
      "bounds": {"lambda": [1e-5, 0.5], "sigma": [1e-3, 3.0]}},
     {}, {"optimizer": "lbfgsb", "theta0": (1e-3, 0.1), "bounds": ((1e-5, 0.5), (1e-3, 3.0))}),
])
def test_run_job_equals_aqf(cfg, model_kw, fit_kw):
    values: list = simulated(seed=41, n=400)
    values[50:53] = [None, None, None]
    series = parse_series_json(series_json(values, start=START), tolerance=0.1)
    config = parse_config_json({"identification_window": "first 24 h", **cfg})
    res = run_job(series, config)
    json.dumps(res, allow_nan=False)
    model = aqf.Drcm4(**{"tau": 5.0, "period": 1440.0, "R": 0.125**2, "prior": "auto", **model_kw})
    z = np.array([np.nan if v is None else v for v in values])
    fit = aqf.identify(model, z[:288], **{"theta0": (1e-4, 1e-4), **fit_kw})
    est = aqf.estimate(model, fit.theta, z, start=START)
    np.testing.assert_allclose([res["theta"]["lambda"], res["theta"]["sigma"]], fit.theta, rtol=1e-9)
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
    model = aqf.Drcm4()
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
    # the 4dDRCM's daily mean is constant: the same for both days, their change 0 +- 0
    assert abs(res["days"][1]["change"]) < 1e-9 and res["days"][1]["change_std"] < 1e-6
    assert res["days"][1]["daily_mean"] == pytest.approx(est.days[1].daily_mean, rel=1e-9)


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
    assert run_job(series, parse_config_json({}))["days"] is None


def test_run_job_with_two_harmonics_equals_aqf():
    values: list = simulated(seed=45, n=600)
    series = parse_series_json(series_json(values, start=START), tolerance=0.1)
    res = run_job(series, parse_config_json({"harmonics": 2}))
    model = aqf.Drcm(harmonics=2)
    fit = aqf.identify(model, np.array(values))
    np.testing.assert_allclose([res["theta"]["lambda"], res["theta"]["sigma"]], fit.theta, rtol=1e-9)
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
