"""The compiled steady operating points a reset starts from (numba): :func:`~.steady.steady_operating_point`
on scalars, turbine by turbine, to numpy's bits (the numpy solver in :mod:`.steady` is its reference)."""

from __future__ import annotations

from numba import njit

from .controller import saturated, steady_pitch_integral, torque_command_nm
from .numba_cache import core_sources, invalidate_stale_cache
from .records import unpack
from .turbine import cp_ct_at, rotor_torque_thrust, table_cell

invalidate_stale_cache(__file__, core_sources(), "apc_steady_kernels")

STEADY_KEYS = ("rotor_speed_rad_s", "pitch_rad", "gen_torque_nm", "power_w", "thrust_n", "ct", "pitch_integral")
"""The rows of :func:`steady_points`' float output, in order (its bool output is the saturation flag)."""


@njit(cache=True, error_model="numpy")
def _steady_aero(c, coeffs, rotor_speed, wind, pitch):  # pragma: no cover - compiled
    """:func:`~.turbine.aero_torque_thrust` of one rotor: (torque, thrust, Ct); ``c`` the :class:`ControlConstants`."""
    tsr = rotor_speed * c.rotor_radius_m / wind
    cell, fu, fw = table_cell(c.grid, tsr, pitch)
    cp, ct = cp_ct_at(coeffs, cell, fu, fw)
    torque, thrust = rotor_torque_thrust(c.q_coef, rotor_speed, wind, cp, ct)
    return torque, thrust, ct


@njit(cache=True, error_model="numpy")
def steady_points(params, coeffs, grid, steps, min_speed, wind, demand, out, sat):  # pragma: no cover - compiled
    """:func:`~.steady.steady_operating_point` of each turbine of the flat rows ``wind`` and
    ``demand`` (W), into ``out`` (:data:`STEADY_KEYS`, M) and ``sat`` (M,); ``params`` the
    :class:`ControlConstants` as a record, ``grid`` the pitch grid of the bisection.

    The same operations on scalars, in the same order, so the bits are numpy's. Each turbine
    runs only the bisection of its own branch (numpy runs both and selects one).
    """
    c = unpack(params[0])
    eta, gearbox, margin = c.generator_efficiency, c.gearbox_ratio, c.saturation_margin
    curve, law = c.curve, c.pitch
    fine = law.min_pitch_rad
    gen_rated = law.rated_gen_speed_rad_s
    rotor_rated = gen_rated / gearbox
    for m in range(wind.size):
        v = wind[m]
        p_over_eta = demand[m] / eta
        t_req = torque_command_nm(curve, gen_rated, fine, p_over_eta)[0]
        pitched = _steady_aero(c, coeffs, rotor_rated, v, fine)[0] >= gearbox * t_req
        if pitched:  # pitch bisection from the peak-torque pitch of the grid (numpy's argmax: the first)
            lo, best = grid[0], _steady_aero(c, coeffs, rotor_rated, v, grid[0])[0]
            for k in range(1, grid.size):
                tq = _steady_aero(c, coeffs, rotor_rated, v, grid[k])[0]
                if tq > best:
                    lo, best = grid[k], tq
            hi = grid[grid.size - 1]
            for _ in range(steps):
                mid = 0.5 * (lo + hi)
                above = _steady_aero(c, coeffs, rotor_rated, v, mid)[0] > gearbox * t_req
                lo, hi = (mid, hi) if above else (lo, mid)
            pitch, omega = 0.5 * (lo + hi), rotor_rated
        else:  # rotor-speed bisection at fine pitch
            lo, hi = min_speed, rotor_rated
            for _ in range(steps):
                mid = 0.5 * (lo + hi)
                accelerates = (_steady_aero(c, coeffs, mid, v, fine)[0]
                               > gearbox * torque_command_nm(curve, mid * gearbox, fine, p_over_eta)[0])
                lo, hi = (mid, hi) if accelerates else (lo, mid)
            pitch, omega = fine, 0.5 * (lo + hi)
        gen_speed = omega * gearbox
        torque = torque_command_nm(curve, gen_speed, fine, p_over_eta)[0]
        _, greedy, track = torque_command_nm(curve, gen_speed, pitch, p_over_eta)
        _, thrust, ct = _steady_aero(c, coeffs, omega, v, pitch)
        out[0, m], out[1, m], out[2, m], out[3, m] = omega, pitch, torque, torque * gen_speed * eta
        out[4, m], out[5, m], out[6, m] = thrust, ct, steady_pitch_integral(law, pitch)
        sat[m] = saturated(curve, greedy, track, pitch, margin)

