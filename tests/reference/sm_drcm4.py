"""The 4dDRCM as a statsmodels MLEModel: the independent filter for likelihood and estimate tests."""

from __future__ import annotations

import numpy as np
from statsmodels.tsa.statespace.mlemodel import MLEModel


class Drcm4StateSpace(MLEModel):
    """The 4dDRCM as a statsmodels state-space model; params = theta = (lambda, sigma), or
    (lambda, sigma, R) with ``free_noise``: then statsmodels itself sets obs_cov = R from
    the third parameter, and the model's matrices come from (lambda, sigma) alone."""

    def __init__(self, endog, resolved_model, theta, free_noise: bool = False):
        self._aqf_model = resolved_model
        self._free_noise = free_noise
        S = self._system(theta)
        super().__init__(
            endog, k_states=4, k_posdef=1, initialization="known",
            initial_state=S.x0bar, initial_state_cov=S.Pi0,
        )  # fmt: skip
        self.ssm.loglikelihood_burn = 0
        self._set(S, theta[2] if free_noise else None)

    def _system(self, params):
        params = np.asarray(params, dtype=float)
        return self._aqf_model.system(params[:2] if self._free_noise else params)

    def _set(self, S, R=None):
        self["design"] = S.H
        self["obs_cov"] = S.R if R is None else np.array([[float(R)]])
        self["transition"] = S.Phi
        self["selection"] = S.Gamma
        self["state_cov"] = S.Q
        self.ssm.initialize_known(S.x0bar, S.Pi0)

    @property
    def param_names(self):
        return ["lambda", "sigma", "R"] if self._free_noise else ["lambda", "sigma"]

    @property
    def start_params(self):
        return np.array([0.01, 0.3, 0.125**2] if self._free_noise else [0.01, 0.3])

    def update(self, params, **kwargs):
        params = super().update(params, **kwargs)
        self._set(self._system(params), params[2] if self._free_noise else None)
        return params
