"""``teq_ccl_ff`` with an anti-windup that knows the turbines' torque rate limit (``teq_ccl_aw``).

With held set points (a grid operator's set point every 2 to 4 s) the farm set point moves
in steps of several MW. ``teq_ccl_ff`` splits the next set point, so the step is in the
demands at once; but each turbine's generator torque moves at most 15,000 N m/s
(``ControllerParams.max_torque_rate_nm_s``), about 174 kW of electrical power per 0.1 s step
at rated speed, and a 7 MW step over nine turbines takes five steps. The paper's CCL
integrator (gain 1 / (T_s N_t), deadbeat on the pure-delay turbine model of its eq. 9) sees
the whole rate-limited shortfall as a tracking error, adds it to the command step after step
and winds up: measured on ``val_field``, a 7.2 MW step gives +5.6 MW of farm error, then
-5.2 MW of overshoot once the turbines catch up.

:class:`RateLimitedCompensationLoop` is the paper's integrator with **back-calculation on the
turbines' one-step response**: it runs each turbine's electrical power as the torque rate
limit lets it follow the demands, p_i(k) = p_i(k-1) + clip(d_i(k-1) - p_i(k-1), +-r_i) with
r_i = 15,000 N m/s x T_s x N w_i x eta (generator speed from the observed rotor speed), and
integrates only the error the rate limit does not explain:

    u_P(k) = u_P(k-1) + K_I T_s [e(k) - (C(k-1) - sum_i p_i(k))]

with C(k-1) the farm command the demands of the previous step were meant to deliver. Off
the rate limit p_i = d_i and this is the paper's law; in a set-point step the integrator
waits for the ramp instead of winding up. The paper's own anti-windup (no increase while
every turbine is saturated) is kept. The model uses only the policy's own demands and the
observed rotor speed, so it is the same whether or not the turbine measurements are late.
"""

from __future__ import annotations

import numpy as np

from apc_env.core import SimParams
from apc_env.envs.allocation import ccl_gain, ccl_update

from .base import cannot_follow, in_service
from .teq_ccl import TeqCCLFFPolicy


class RateLimitedCompensationLoop:
    """The CCL integrator (gain 1 / (T_s N_t)) with back-calculation on the torque-rate-limited one-step response.

    The integrator's law, its gain and its all-saturated anti-windup are
    :func:`apc_env.envs.allocation.ccl_update`'s (their one owner); this class changes only its input.

    State per farm: ``u_P`` and, per turbine, the modelled electrical power ``p`` (W). The
    caller passes the demands it applied at the previous step and the farm command they were
    to deliver (their sum, or more when a demand band cut them, see ``teq_tfb``).
    """

    def __init__(self, n_turbines: int, control_dt_s: float, rated_power_w: float) -> None:
        sim = SimParams(control_dt_s=control_dt_s)
        self.gain = ccl_gain(n_turbines, control_dt_s)
        self.dt = control_dt_s
        self.rated_power_w = rated_power_w
        self.torque_step_nm = sim.controller.max_torque_rate_nm_s * control_dt_s
        self.gen_per_rotor = sim.turbine.gearbox_ratio * sim.turbine.generator_efficiency

    def power_step_w(self, meas: dict[str, np.ndarray]) -> np.ndarray:
        """(B, N) the largest change of electrical power in one control step the torque rate limit allows."""
        return self.torque_step_nm * self.gen_per_rotor * meas["rotor_speed_rad_s"]

    def update(self, u_p: np.ndarray, power_w: np.ndarray, demand_prev_w: np.ndarray, command_prev_w: np.ndarray,
               fresh: np.ndarray, meas: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        """(u_P (B,), modelled power (B, N)) after this step's measurements.

        ``power_w``, ``demand_prev_w``: the model's power and the applied demands of the
        previous step (B, N); ``command_prev_w`` (B,) the farm command those demands were to
        deliver; ``fresh`` (B,) farms at their first step (no previous demand: no shortfall).
        """
        r = self.power_step_w(meas)
        power = power_w + np.clip(demand_prev_w - power_w, -r, r)
        shortfall = command_prev_w - np.where(in_service(meas), power, 0.0).sum(axis=1)
        error = meas["farm_error_w"] - np.where(fresh, 0.0, shortfall)
        all_saturated = cannot_follow(meas, self.rated_power_w).all(axis=1)
        return ccl_update(u_p, error, all_saturated, meas["signal_started"], self.gain, self.dt), power


class TeqCCLAWPolicy(TeqCCLFFPolicy):
    """``teq_ccl_ff`` (equal-thrust split of the next set point) with :class:`RateLimitedCompensationLoop`."""

    name = "teq_ccl_aw"

    def __init__(self, layout) -> None:
        super().__init__(layout)
        n = self.n_turbines
        self.loop = RateLimitedCompensationLoop(n, self.control_dt_s, self.rated_power_w)
        self.state_size = 2 + 2 * n  # u_P, started flag, modelled power, applied demand

    def dispatch(self, meas, state):
        n = self.n_turbines
        fresh = state[:, 1] == 0.0
        power, demand_prev = state[:, 2 : 2 + n], state[:, 2 + n :]
        command_prev = np.where(in_service(meas), demand_prev, 0.0).sum(axis=1)
        u_p, power = self.loop.update(state[:, 0], power, demand_prev, command_prev, fresh, meas)
        key = "farm_reference_next_w" if "farm_reference_next_w" in meas else "farm_reference_w"
        demand = self.split(meas[key] + n * u_p, meas)
        applied = np.clip(demand, 0.0, self.rated_power_w)  # what the env applies
        power = np.where(fresh[:, None], applied, power)
        started = np.ones((demand.shape[0], 1))
        return demand, np.concatenate([u_p[:, None], started, power, applied], axis=1)

    def record_applied(self, state, applied_w, rows, first):
        n = self.n_turbines
        out = np.array(state, copy=True)
        applied = np.clip(applied_w, 0.0, self.rated_power_w)
        out[:, 2 + n :] = np.where(rows[:, None], applied, out[:, 2 + n :])
        power = out[:, 2 : 2 + n]
        out[:, 2 : 2 + n] = np.where((rows & first)[:, None], applied, power)  # the model starts where the demand is
        return out
