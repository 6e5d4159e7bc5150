"""Dispatch in proportion to each turbine's estimated available power, open loop."""

from __future__ import annotations

import numpy as np

from .base import BaselinePolicy


class ProportionalPolicy(BaselinePolicy):
    """P_dem,i = P_ref P_avail,i / sum_j P_avail,j, with P_avail from the I&I estimate.

    The common industrial dispatch (e.g. Hansen et al. 2006's "available power"
    distribution); falls back to uniform when no power is available at all.
    """

    name = "proportional"

    def dispatch(self, meas, state):
        avail = np.maximum(meas["available_power_w"], 0.0)
        total = avail.sum(axis=1, keepdims=True)
        n = self.n_turbines
        weights = np.where(total > 0, avail / np.where(total > 0, total, 1.0), 1.0 / n)
        return meas["farm_reference_w"][:, None] * weights, state
