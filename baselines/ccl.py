"""The paper's compensation control loop (CCL), its "setting case 1".

Gonzalez Silva, Doekemeijer, Ferrari and van Wingerden, "Active Power Control of Waked Wind
Farms: Compensation of Turbine Saturation and Thrust Force Balance", ECC 2021, section III-A.
"""

from __future__ import annotations

import numpy as np

from apc_env.envs.allocation import ccl_gain, ccl_update

from .base import RATED_POWER_W, BaselinePolicy, cannot_follow, in_service, uniform_share


class CompensationLoop:
    """Integral action with positive feedback on the farm tracking error.

    e_P^total = P_ref_WF - P_meas_WF (section III), and the discrete integrator of section
    III-A, eq. 10: u_P(k) = u_P(k-1) + K_I e_P^total(k) T_s, designed on the pure-delay
    turbine model P_meas(k) = P_dem(k-1) of eq. 9, with the paper's fixed gain
    K_I = 1 / (T_s N_t) (rather than the "optimal" 1 / (T_s M), which switches with the
    number M of unsaturated turbines and upsets small farms). u_P is added to every
    turbine's set point; only unsaturated turbines can follow it. Anti-windup: when all
    turbines are saturated the integrator may only decrease (the farm is over-producing);
    a turbine already asked for rated power counts as saturated (:func:`cannot_follow`).
    The loops start with the AGC signal (300 s in the paper scenarios), as in the paper.
    The law is :func:`apc_env.envs.allocation.ccl_update` (its one owner: the env's
    ``shares_ccl`` action mode runs the same law); this class applies it to decoded observations.
    """

    def __init__(self, n_turbines: int, control_dt_s: float, rated_power_w: float = RATED_POWER_W) -> None:
        self.gain = ccl_gain(n_turbines, control_dt_s)
        self.dt = control_dt_s
        self.rated_power_w = rated_power_w

    def update(self, u_p: np.ndarray, meas: dict[str, np.ndarray]) -> np.ndarray:
        all_saturated = cannot_follow(meas, self.rated_power_w).all(axis=1)
        return ccl_update(u_p, meas["farm_error_w"], all_saturated, meas["signal_started"], self.gain, self.dt)


class CCLPolicy(BaselinePolicy):
    """Uniform share plus the compensation loop: P_dem,i = P_ref / N_t + u_P."""

    name = "ccl"
    state_size = 1

    def __init__(self, layout) -> None:
        super().__init__(layout)
        self.ccl = CompensationLoop(self.n_turbines, self.control_dt_s, self.rated_power_w)

    def dispatch(self, meas, state):
        u_p = self.ccl.update(state[:, 0], meas)
        demand = uniform_share(meas["farm_reference_w"], meas) + np.where(in_service(meas), u_p[:, None], 0.0)
        state = state.copy()
        state[:, 0] = u_p
        return demand, state


class CCLAllocationPolicy(BaselinePolicy):
    """The CCL integrator's farm command P_ref + N_t u_P, shared among the turbines by :meth:`split`.

    The base of the allocation baselines (``prop_ccl``, ``teq_ccl``): they differ only in how the
    farm command is split; the integrator and its state are this class's.
    """

    state_size = 1
    next_set_point = False
    """Split the set point the next step is scored against (``farm_reference_next_w``, v1
    observations; v0 has only the one now) instead of the one now. The integrator still
    acts on the error now."""

    def __init__(self, layout) -> None:
        super().__init__(layout)
        self.ccl = CompensationLoop(self.n_turbines, self.control_dt_s, self.rated_power_w)

    def split(self, total_w: np.ndarray, meas: dict[str, np.ndarray]) -> np.ndarray:
        """(B, N) demands that share the (B,) farm commands ``total_w``."""
        raise NotImplementedError

    def dispatch(self, meas, state):
        u_p = self.ccl.update(state[:, 0], meas)
        key = "farm_reference_next_w" if self.next_set_point and "farm_reference_next_w" in meas else "farm_reference_w"
        return self.split(meas[key] + self.n_turbines * u_p, meas), u_p[:, None]

