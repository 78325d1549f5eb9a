"""Model configurations: request -> normalized config -> the ``aqf`` model and fit options.

The normalized config (what the store keeps and the worker receives) is plain data:
``ModelConfigCreate`` dumped by alias, with the defaults filled in except ``tau``, which
is the series interval when absent.

The measurement noise: ``"noise": "estimate"`` (the default when the config gives neither
``R`` nor ``noise_std``) makes R a parameter of the fit (``aqf.Drcm4(R="estimate")``);
``"noise": "fixed"``, or giving ``R`` or ``noise_std``, keeps it fixed (the paper's 0.125^2
when neither value is given). The normalized config holds ``noise`` and, when fixed, ``R``;
a stored config without ``noise`` has its R and keeps it fixed.

Who checks what: the service checks the request format (one of R / noise_std, neither with
noise "estimate", the prior's companions x0bar / Pi0 / u_star, the identification window's
syntax); :mod:`aqf` judges
everything about the model and the fit (:class:`aqf.Drcm4` and
:func:`aqf.check_fit_options`), and :func:`map_aqf_error` names its ``field`` the way the
request spells it. One rule the library does not make yet is kept here, clearly named:
:func:`check_tau_shorter_than_period`.
"""

from __future__ import annotations

import math
import re
from typing import Any

import numpy as np
from pydantic import ValidationError

import aqf
import aqf.io.timeparse

from ..problems import ProblemError, field_error, invalid, pydantic_errors, unobservable
from ..schemas import ModelConfigCreate
from .results import public_names

DEFAULT_THETA0 = (1e-4, 1e-4)
DEFAULT_R = 0.125**2
DEFAULT_U_STAR = 36.0

#: The longest identification window (minutes or samples): far beyond any series, small enough to count in.
MAX_WINDOW = 1e12
_WINDOW = re.compile(
    r"^\s*(?:first\s+)?(?P<n>\d+(?:\.\d+)?)\s*(?P<u>h|hr|hrs|hours?|min|mins|minutes?|d|days?|samples?)\s*$",
    re.IGNORECASE,
)


def parse_window(text: str | None) -> tuple[float, str] | None:
    """``"first 24 h"`` -> ``(1440.0, "minutes")``; ``"first 288 samples"`` -> ``(288, "samples")``."""
    if text is None or text.strip().lower() in ("", "all", "whole series"):
        return None
    m = _WINDOW.match(text)
    if not m:
        raise ValueError('expected e.g. "first 24 h", "first 1440 min", "first 1 day", "first 288 samples" or "all"')
    n, u = float(m["n"]), m["u"].lower()
    if n <= 0:
        raise ValueError("the window must be longer than zero")
    factor = 1.0 if u.startswith(("sample", "min")) else 60.0 if u.startswith("h") else 1440.0
    if not n * factor <= MAX_WINDOW:
        raise ValueError(f"the window is longer than {MAX_WINDOW:g} minutes or samples")
    if u.startswith("sample"):
        if n != int(n):
            raise ValueError("a number of samples must be whole")
        return n, "samples"
    return n * factor, "minutes"


def window_samples(config: dict[str, Any], *, interval: float, n_total: int) -> int:
    """How many leading samples of a series of ``n_total`` the identification uses."""
    w = parse_window(config.get("identification_window"))
    if w is None:
        return n_total
    amount, kind = w
    n = int(amount) if kind == "samples" else int(math.floor(amount / interval + 1e-9))
    return max(1, min(n, n_total))


# ----------------------------------------------------------------------------- request format
def request_format_errors(cfg: ModelConfigCreate, *, prefix: str = "") -> list[dict[str, str]]:
    """The rules of the request itself (which fields go together), before the library sees it."""
    p = prefix + "." if prefix else ""
    errors: list[dict[str, str]] = []
    if cfg.R is not None and cfg.noise_std is not None:
        errors.append(field_error(f"{p}noise_std", "give either R or noise_std, not both"))
    if cfg.noise == "estimate" and (cfg.R is not None or cfg.noise_std is not None):
        given = "R" if cfg.R is not None else "noise_std"
        errors.append(field_error(f"{p}noise", f"noise 'estimate' goes without {given} (R and noise_std fix the "
                                               "noise: give \"noise\": \"fixed\" or leave noise out)"))
    estimated = cfg.noise == "estimate" or (cfg.noise is None and cfg.R is None and cfg.noise_std is None)
    for part in ("theta0", "bounds"):
        given = getattr(cfg, part)
        if given is not None and given.noise_std is not None and not estimated:
            errors.append(field_error(f"{p}{part}.noise_std", f"{part} of noise_std goes with noise 'estimate'; "
                                                               "here the noise is fixed (R, noise_std or noise 'fixed')"))
    if cfg.prior == "explicit":
        for name, what in (("x0bar", "the prior mean"), ("Pi0", "the prior covariance")):
            if getattr(cfg, name) is None:
                errors.append(field_error(f"{p}{name}", f"prior 'explicit' needs {name} ({what})"))
    elif cfg.x0bar is not None or cfg.Pi0 is not None:
        errors.append(field_error(f"{p}x0bar", "x0bar and Pi0 only go with prior 'explicit'"))
    if cfg.u_star is not None and cfg.prior != "paper":
        errors.append(field_error(f"{p}u_star", "u_star only goes with prior 'paper'"))
    try:
        parse_window(cfg.identification_window)
    except ValueError as e:
        errors.append(field_error(f"{p}identification_window", str(e)))
    return errors


def check_tau_shorter_than_period(tau: float, period: float, *, field: str) -> None:
    """422 unobservable unless tau < period.

    The rotation of the 4dDRCM advances 2 pi tau / period per sample; from tau = period on
    the samples alias the circadian wave onto a slower one. :class:`aqf.Drcm4` refuses only
    the degenerate angles (sin = 0), so the service keeps this rule until the model makes it.
    """
    if tau >= period:
        raise unobservable([field_error(field, f"tau = {tau:g} min is not shorter than the period {period:g} min: "
                                               "the circadian rotation is not observable")])


# ----------------------------------------------------------------------------- the library's judgement
def model_arguments(config: dict[str, Any], *, interval: float) -> dict[str, Any]:
    """Arguments of :class:`aqf.Drcm4` for a normalized config on a series sampled every ``interval`` min."""
    kw: dict[str, Any] = {
        "tau": float(config.get("tau") or interval),
        "period": float(config.get("period") or 1440.0),
        "R": "estimate" if estimates_noise(config) else float(config.get("R") or DEFAULT_R),
        "prior": config.get("prior") or "auto",
    }
    if kw["prior"] == "paper":
        kw["u_star"] = float(config.get("u_star") if config.get("u_star") is not None else DEFAULT_U_STAR)
    if kw["prior"] == "explicit":
        kw["x0bar"] = np.asarray(config["x0bar"], dtype=float)
        kw["Pi0"] = np.asarray(config["Pi0"], dtype=float)
    return kw


def estimates_noise(config: dict[str, Any]) -> bool:
    """Whether a normalized config makes the measurement noise a parameter of the fit."""
    return config.get("noise") == "estimate"


#: The candidates of ``"harmonics": "auto"``: these numbers of harmonics, and one harmonic with
#: the drifting daily mean.
AUTO_HARMONICS = (1, 2, 3)


def build_model(config: dict[str, Any], *, interval: float, harmonics: int | None = None,
                drift: bool = False) -> aqf.Drcm:
    """The model of a normalized config on a series sampled every ``interval`` minutes (raises AqfError).

    ``harmonics`` defaults to the config's (1 for ``"auto"``, whose candidates are
    :func:`candidate_models`).
    """
    if harmonics is None:
        harmonics = config.get("harmonics", 1)
        harmonics = 1 if harmonics == "auto" else harmonics
    return aqf.Drcm(harmonics=harmonics, drift=drift, **model_arguments(config, interval=interval))


def candidate_models(config: dict[str, Any], *, interval: float, n_observed: int | None = None) -> list[aqf.Drcm]:
    """The models that ``"harmonics": "auto"`` compares: those that ``n_observed`` measured samples
    can identify (:func:`aqf.min_samples`; check_pair has made sure that the one-harmonic model is among them)."""
    models = [build_model(config, interval=interval, harmonics=K) for K in AUTO_HARMONICS] + [
        build_model(config, interval=interval, harmonics=1, drift=True)
    ]
    return [m for m in models if n_observed is None or aqf.min_samples(m) <= n_observed]


def fit_options(config: dict[str, Any], model: aqf.Drcm) -> dict[str, Any]:
    """Keyword arguments of :func:`aqf.identify` (and :func:`aqf.check_fit_options`) for a
    normalized config and the model it fits.

    theta0 and bounds run over the parameters as the result names them
    (:func:`~app.domain.results.public_names`: an estimated R as ``noise_std``, squared here
    into the variance the model takes): the config's value where it names the parameter,
    the model's default for the others (the drift, and R when not given). Pass the model resolved on the data (``model.prior_for(...)``) so that the
    default bounds of R start at the floor of the data's resolution.
    """
    th = config.get("theta0") or {"lambda": DEFAULT_THETA0[0], "sigma": DEFAULT_THETA0[1]}
    given_bounds = config.get("bounds")
    theta0 = np.array(model.default_theta0(), dtype=float)
    bounds = np.array(model.default_bounds(), dtype=float)
    for i, name in enumerate(public_names(model)):
        to_theta = _square if i == model.noise_parameter else float
        if name in th:
            theta0[i] = to_theta(th[name])
        if given_bounds is not None and name in given_bounds:
            bounds[i] = [to_theta(v) for v in given_bounds[name]]
    return {
        "theta0": tuple(map(float, theta0)),
        "method": config.get("method") or "aqf",
        "optimizer": config.get("optimizer"),
        "bounds": None if given_bounds is None else tuple(tuple(map(float, b)) for b in bounds),
    }


def _square(std: float) -> float:
    return float(std) * float(std)  # a noise_std start or bound as the variance R the model takes


def _parameter_at_fault(model: aqf.Drcm4, options: dict[str, Any], field: str) -> str | None:
    """The parameter a ``theta0``/``bounds`` error of the library is about.

    The library names the argument; the request spells theta0 and bounds per parameter.
    Each parameter's own start and bounds are judged again with the others at the model's
    defaults: the first one the library refuses for ``field`` is at fault.
    """
    default_bounds = np.asarray(model.default_bounds(), dtype=float)
    for i, name in enumerate(public_names(model)):
        theta0 = np.array(model.default_theta0(), dtype=float)
        theta0[i] = options["theta0"][i]
        bounds = default_bounds.copy()
        if options["bounds"] is not None:
            bounds[i] = options["bounds"][i]
        try:
            aqf.check_fit_options(model, theta0=theta0, bounds=bounds, method=options["method"],
                                  optimizer=options["optimizer"])
        except aqf.AqfError as e:
            if e.field == field:
                return name
    return None


def map_aqf_error(e: aqf.AqfError, config: dict[str, Any], *, prefix: str,
                  model: aqf.Drcm4 | None = None) -> ProblemError:
    """A library error as the 422 of the request: its ``field`` spelled as the request spells it.

    ``R`` is ``noise_std`` when the config gave noise_std; ``theta0`` and ``bounds`` name the
    parameter at fault when ``model`` is given; :class:`aqf.UnobservableError` keeps the
    problem type ``.../unobservable``.
    """
    p = prefix + "." if prefix else ""
    field = e.field or "model"
    if field == "R" and config.get("noise_std") is not None:
        field = "noise_std"
    elif field in ("theta0", "bounds") and model is not None:
        name = _parameter_at_fault(model, fit_options(config, model), field)
        field = field if name is None else f"{field}.{name}"
    errors = [field_error(p + field, str(e))]
    return unobservable(errors) if isinstance(e, aqf.UnobservableError) else invalid(errors)


def check_with_aqf(config: dict[str, Any], *, interval: float | None, prefix: str) -> aqf.Drcm4:
    """Build the model and check the fit options; any library error becomes the request's 422.

    Without ``interval`` (a stored config, tau from the series to come) a placeholder tau of
    period / 49 stands in (2 pi k / 49 per sample: no harmonic k <= 12 degenerate or aliased);
    the pair is checked at submission.
    """
    if interval is None:
        interval = float(config.get("tau") or config["period"] / 49.0)
    try:
        model = build_model(config, interval=interval)
    except aqf.AqfError as e:
        raise map_aqf_error(e, config, prefix=prefix) from None
    try:
        aqf.check_fit_options(model, **fit_options(config, model))
    except aqf.AqfError as e:
        raise map_aqf_error(e, config, prefix=prefix, model=model) from None
    return model


# ----------------------------------------------------------------------------- entry points
def normalize_config(cfg: ModelConfigCreate, *, prefix: str = "") -> dict[str, Any]:
    """A validated request -> the normalized config; 422 naming the field (``prefix.`` before it)."""
    errors = request_format_errors(cfg, prefix=prefix)
    if errors:
        raise invalid(errors)
    p = prefix + "." if prefix else ""
    if cfg.tau is not None:
        check_tau_shorter_than_period(cfg.tau, cfg.period, field=f"{p}tau")
    d = cfg.model_dump(by_alias=True)
    if d["theta0"] is None:
        d["theta0"] = {"lambda": DEFAULT_THETA0[0], "sigma": DEFAULT_THETA0[1]}
    elif d["theta0"]["noise_std"] is None:  # the model's start on the series
        del d["theta0"]["noise_std"]
    if d["noise"] is None:
        d["noise"] = "fixed" if cfg.R is not None or cfg.noise_std is not None else "estimate"
    if d["noise"] == "fixed" and d["R"] is None:
        d["R"] = DEFAULT_R if cfg.noise_std is None else cfg.noise_std * cfg.noise_std  # inf, not OverflowError
    if d["prior"] == "paper" and d["u_star"] is None:
        d["u_star"] = DEFAULT_U_STAR
    if d["bounds"] is not None:
        d["bounds"] = {k: list(v) for k, v in d["bounds"].items() if v is not None}
    if d["timezone"] is not None:
        try:
            aqf.io.timeparse.zone_info(d["timezone"], field="timezone")
        except aqf.AqfError as e:
            raise map_aqf_error(e, d, prefix=prefix) from None
    check_with_aqf(d, interval=None, prefix=prefix)
    return d


def parse_config_json(data: Any, *, prefix: str = "") -> dict[str, Any]:
    """Decoded JSON data of a config (a file for ``aqf fit``) -> the normalized config."""
    try:
        cfg = ModelConfigCreate.model_validate(data)
    except ValidationError as e:
        raise invalid(pydantic_errors(e.errors(), prefix)) from None
    return normalize_config(cfg, prefix=prefix)


def check_pair(series: dict[str, Any], config: dict[str, Any], *, series_field: str = "series",
               config_field: str = "config") -> None:
    """The checks that need both the series and the config (at submission); 422 naming the field."""
    interval = float(series["interval_minutes"])
    need = samples_needed(config, interval=interval, config_field=config_field)
    check_observed(series, config, need, series_field=series_field)


def samples_needed(config: dict[str, Any], *, interval: float, config_field: str = "config") -> int:
    """The checks of a config on series of sampling ``interval`` (tau, the period, the model and its
    fit options): the observed samples the model needs, or a 422 naming the config's field. The
    same for every series of that interval, so a batch checks it once per interval."""
    tau = config.get("tau")
    if tau is not None and abs(float(tau) - interval) > 1e-9 * max(1.0, interval):
        raise invalid([field_error(f"{config_field}.tau", f"tau = {tau:g} min differs from the series interval "
                                   f"{interval:g} min")])
    check_tau_shorter_than_period(interval, float(config.get("period") or 1440.0), field=f"{config_field}.period")
    return aqf.min_samples(check_with_aqf(config, interval=interval, prefix=config_field))


def check_observed(series: dict[str, Any], config: dict[str, Any], need: int, *, series_field: str = "series") -> None:
    """422 naming ``series_field.values`` when the identification window has fewer than ``need`` observed samples."""
    interval = float(series["interval_minutes"])
    n_total = int(series["n_samples"])
    n_id = window_samples(config, interval=interval, n_total=n_total)
    window = series["values"][:n_id]
    observed = len(window) - window.count(None)  # list.count: C speed for a cohort of thousands
    if observed < need:
        where = "the identification window" if n_id < n_total else "the series"
        raise invalid([field_error(f"{series_field}.values", f"{observed} observed samples in {where}; the model "
                                   f"needs at least {need}")],
                      detail=f"too few samples: {observed} observed in {where}, the model needs at least {need}")
