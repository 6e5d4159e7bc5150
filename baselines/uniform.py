"""Uniform open-loop dispatch: every turbine is asked for P_ref_farm / N."""

from __future__ import annotations

import numpy as np

from .base import BaselinePolicy


class UniformPolicy(BaselinePolicy):
    """P_dem,i = P_ref / N_t: the paper's dispatch before its loops start (section IV-B)."""

    name = "uniform"

    def dispatch(self, meas, state):
        share = meas["farm_reference_w"] / self.n_turbines
        return np.repeat(share[:, None], self.n_turbines, axis=1), state
