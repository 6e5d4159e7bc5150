"""Steady operating points of turbines in uniform wind, under the same laws as the dynamics.

Used by :meth:`apc_env.core.FarmModel.reset` to start every farm at the steady state of its
initial demands, and by the physics checks against OpenFAST. The torque and pitch laws are
:mod:`apc_env.core.controller`'s, exactly those the dynamic step integrates.
"""

from __future__ import annotations

import numpy as np

from .controller import (
    ControllerParams, PitchLaw, TorqueCurve, saturated, steady_pitch_integral, torque_command_nm,
)
from .turbine import AeroTable, TurbineParams, aero_torque_thrust

BISECTION_STEPS = 45
"""Halvings of both bisections: the brackets shrink by 2^-45, to about 1e-14 of their width."""
MIN_ROTOR_SPEED_RAD_S = 0.05
"""The low end of the rotor-speed bracket (rad/s), below any tracking operating point."""


def pitch_grid_rad() -> np.ndarray:
    """The pitch angles (0 to 30 deg by 0.5 deg) searched for the peak-torque pitch that starts
    the pitched branch's bracket."""
    return np.deg2rad(np.linspace(0.0, 30.0, 61))


def steady_operating_point(
    turbine: TurbineParams,
    controller: ControllerParams,
    table: AeroTable,
    wind_speed_m_s: np.ndarray,
    power_demand_w: np.ndarray,
) -> dict[str, np.ndarray]:
    """Steady state of turbines in uniform wind under the tracking law, by bisection.

    At rated generator speed the pitch PI holds the speed if the rotor can give more
    than the demanded torque there; then pitch solves the torque balance on the
    falling side of T_aero(pitch). Otherwise pitch stays at its fine limit and the
    rotor speed solves T_aero(w) = N min(T_greedy, P_dem / (w eta)), whose net torque
    falls through zero exactly once above the greedy (optimal tip-speed) point.

    The readable reference: the compiled backend solves each turbine with
    :func:`apc_env.core.steady_kernels.steady_points`, the same steps on scalars, which tests hold
    to this function bitwise.
    """
    t, c = turbine, controller
    curve = TorqueCurve.from_params(c)
    law = PitchLaw.from_params(c, 1.0)
    v = np.asarray(wind_speed_m_s, dtype=float)
    p_dem = np.broadcast_to(np.asarray(power_demand_w, dtype=float), v.shape)
    p_over_eta = p_dem / t.generator_efficiency
    n = t.gearbox_ratio
    wg_rated = c.rated_gen_speed_rad_s
    w_rated = wg_rated / n
    fine = np.full(v.shape, law.min_pitch_rad)

    def gen_torque(wg):
        return torque_command_nm(curve, wg, fine, p_over_eta)[0]

    t_req = gen_torque(np.full(v.shape, wg_rated))
    w_r = np.full(v.shape, w_rated)
    aero0, _, _ = aero_torque_thrust(t, table, w_r, v, fine)
    pitched = aero0 >= n * t_req
    # pitched branch: bisection between the pitch of peak torque and 30 deg
    grid = pitch_grid_rad().reshape((-1,) + (1,) * v.ndim)
    tq, _, _ = aero_torque_thrust(t, table, w_r, v, np.broadcast_to(grid, grid.shape[:1] + v.shape))
    lo = np.take(grid.ravel(), np.argmax(tq, axis=0))
    hi = np.full(v.shape, grid.ravel()[-1])
    # unpitched branch: bisection on rotor speed; both branches share one table lookup
    wlo = np.full(v.shape, MIN_ROTOR_SPEED_RAD_S)
    whi = np.full(v.shape, w_rated)
    speeds = np.stack([w_r, w_r])
    winds = np.stack([v, v])
    pitches = np.stack([fine, fine])
    for _ in range(BISECTION_STEPS):
        speeds[1] = 0.5 * (wlo + whi)
        pitches[0] = 0.5 * (lo + hi)
        a, _, _ = aero_torque_thrust(t, table, speeds, winds, pitches)
        above = a[0] > n * t_req
        lo = np.where(above, pitches[0], lo)
        hi = np.where(above, hi, pitches[0])
        acc = a[1] > n * gen_torque(speeds[1] * n)
        wlo = np.where(acc, speeds[1], wlo)
        whi = np.where(acc, whi, speeds[1])
    pitch = np.where(pitched, 0.5 * (lo + hi), law.min_pitch_rad)
    omega = np.where(pitched, w_rated, 0.5 * (wlo + whi))
    wg = omega * n
    torque = gen_torque(wg)
    _, greedy, track = torque_command_nm(curve, wg, pitch, p_over_eta)
    _, thrust, ct = aero_torque_thrust(t, table, omega, v, pitch)
    return {
        "rotor_speed_rad_s": omega,
        "pitch_rad": pitch,
        "gen_torque_nm": torque,
        "power_w": torque * wg * t.generator_efficiency,
        "thrust_n": thrust,
        "ct": ct,
        "pitch_integral": steady_pitch_integral(law, pitch),
        "saturated": saturated(curve, greedy, track, pitch, c.saturation_margin),
    }


def parked_operating_point(
    turbine: TurbineParams, controller: ControllerParams, table: AeroTable, wind_speed_m_s: np.ndarray
) -> dict[str, np.ndarray]:
    """Steady state of a turbine out of service: breaker open, blades at the feather limit.

    No generator torque, so the rotor idles where its aerodynamic torque vanishes (bisection
    on the rotor speed; the floor 1e-2 rad/s where it is negative everywhere). The tables
    end at 30 deg of pitch, so the feathered rotor uses their 30 deg edge.
    """
    v = np.asarray(wind_speed_m_s, dtype=float)
    feather = np.full(v.shape, np.deg2rad(controller.max_pitch_deg))
    lo = np.full(v.shape, 1e-2)
    hi = np.full(v.shape, 3.0 * controller.rated_gen_speed_rad_s / turbine.gearbox_ratio)
    for _ in range(50):
        mid = 0.5 * (lo + hi)
        aero, _, _ = aero_torque_thrust(turbine, table, mid, v, feather)
        lo = np.where(aero > 0, mid, lo)
        hi = np.where(aero > 0, hi, mid)
    omega = lo
    _, thrust, ct = aero_torque_thrust(turbine, table, omega, v, feather)
    zeros = np.zeros(v.shape)
    return {
        "rotor_speed_rad_s": omega, "pitch_rad": feather, "gen_torque_nm": zeros, "power_w": zeros.copy(),
        "thrust_n": thrust, "ct": ct, "pitch_integral": zeros.copy(), "saturated": np.zeros(v.shape, bool),
    }
