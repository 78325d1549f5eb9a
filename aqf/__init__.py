"""aqf: identification of the 4dDRCM daily-thermometry model by the auxiliary quality functional.

The library stands on its own (no service needed)::

    import aqf
    model = aqf.Drcm4(tau=5.0, period=1440.0, R=0.125**2)      # prior "auto"
    fit = aqf.identify(model, z, theta0=(1e-4, 1e-4), method="aqf")
    est = aqf.estimate(model, fit.theta, z)
"""

from .errors import (
    AqfError,
    InputError,
    InputErrors,
    NotPositiveDefiniteError,
    ParameterDomainError,
    SeriesTooShortError,
    UnobservableError,
)
from .compare import Candidate, Comparison, WithSteps, compare
from .days import DayRow
from .estimate import Estimate, EstimateSummary, Whiteness, estimate, estimate_summary
from .functional import (
    aqf_residuals,
    aqf_value,
    aqf_value_and_gradient,
    loglikelihood,
    min_samples,
    prepare,
)
from .fitwarnings import FitWarning
from .identify import FitResult, identify
from .options import FitOptions, check_fit_options
from .kalman import kalman_predictor
from .lqg import LqgSystem, ParametrisedModel, Rhythm, StateReadout
from .models import Drcm, Drcm4
from .simulate import simulate
from .steps import Step, StepScan, scan_steps
from . import steps
from .udfilter import ud_filter
from .warmup import warmup
from .batch import identify_many
from . import io

__all__ = [
    "AqfError",
    "InputError",
    "InputErrors",
    "NotPositiveDefiniteError",
    "ParameterDomainError",
    "SeriesTooShortError",
    "UnobservableError",
    "Drcm",
    "Drcm4",
    "LqgSystem",
    "ParametrisedModel",
    "StateReadout",
    "Rhythm",
    "FitResult",
    "FitWarning",
    "identify",
    "check_fit_options",
    "FitOptions",
    "estimate",
    "estimate_summary",
    "compare",
    "WithSteps",
    "Comparison",
    "Candidate",
    "DayRow",
    "Step",
    "StepScan",
    "scan_steps",
    "steps",
    "Estimate",
    "EstimateSummary",
    "Whiteness",
    "simulate",
    "aqf_residuals",
    "aqf_value",
    "aqf_value_and_gradient",
    "loglikelihood",
    "min_samples",
    "prepare",
    "kalman_predictor",
    "ud_filter",
    "warmup",
    "identify_many",
    "io",
]
