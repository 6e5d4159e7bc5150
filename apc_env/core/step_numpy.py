"""The numpy reference path: one control step and one wake tick of a batch, readable.

This is ``SimParams(backend="numpy")`` and the oracle the compiled kernels
(:mod:`apc_env.core.kernels`) are tested against; nothing else imports it (the compiled backend,
resets included, runs without it). The laws are the shared generic ones
(:mod:`.controller`, :mod:`.estimator`, :mod:`.wake`); only the loops differ.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from .controller import pitch_step, rate_limited, saturated, torque_command_nm
from .estimator import available_power_w, estimator_update
from .inflow import direction_at_deg, flow_axes
from .state import CTL, FLAG, TRIP_TOL_S, FarmState
from .wake.geometry import candidate_pairs, merge_geometries, pairs_from_offsets
from .wake.superposition import delayed, rotor_wind
from .wake.turbulence import wake_turbulence_sigma_m_s

if TYPE_CHECKING:
    from .farm import FarmModel


def control_step(m: "FarmModel", state: FarmState, demand: np.ndarray) -> None:
    """Advance every farm one control step with clipped (B, N) demands (W)."""
    sim = m.sim
    t = sim.turbine
    k = sim.steps_per_wake_tick
    if state.aligned:
        v = state.wind_tick + state.wind_rate * float(int(state.steps[0]) % k)
    else:
        v = state.wind_tick + state.wind_rate * (state.steps % k)[:, None]
    q = m.q_coef * v * v
    qv = q * v
    r_over_v = t.rotor_radius_m / v
    p_over_eta = demand / t.generator_efficiency
    n = t.gearbox_ratio
    omega = state.rotor_speed_rad_s
    gen_speed_filt = state.gen_speed_filt_rad_s
    torque = state.gen_torque_nm
    pitch = state.pitch_rad
    pitch_int = state.pitch_integral
    out = (state.trip_time_s <= state.time_s[:, None] + TRIP_TOL_S) if state.has_trips else None
    law = m.pitch_law
    for _ in range(sim.n_substeps):
        cp, ct = m.table.lookup(omega * r_over_v, pitch)
        aero = qv * cp / omega
        gen_speed_filt = gen_speed_filt + m.filter_alpha * (n * omega - gen_speed_filt)
        cmd, greedy, track = torque_command_nm(m.curve, gen_speed_filt, pitch, p_over_eta)
        torque = rate_limited(torque, cmd, m.torque_step)
        new_pitch, new_int = pitch_step(law, pitch, pitch_int, gen_speed_filt)
        if out is not None:  # breaker open: no torque, feather at the rate limit, integrator held
            torque = np.where(out, 0.0, torque)
            new_pitch = np.where(out, rate_limited(pitch, law.max_pitch_rad, law.max_step_rad), new_pitch)
            new_int = np.where(out, pitch_int, new_int)
        pitch, pitch_int = new_pitch, new_int
        omega = omega + m.dt_over_j * (aero - n * torque)
    omega = np.maximum(omega, 1e-2)
    est = m.estimator_law
    cp_est = m.table.lookup_cp(omega * (t.rotor_radius_m / state.wind_speed_est_m_s), pitch)
    est_w, est_i, v_hat = estimator_update(est, cp_est, state.est_rotor_speed_rad_s, state.est_integral_m_s,
                                           state.wind_speed_est_m_s, omega, torque)
    sat = saturated(m.curve, greedy, track, pitch, sim.controller.saturation_margin)
    avail = available_power_w(est, v_hat)
    ctl, flags = state.new_blocks()
    ctl[CTL["rotor_speed_rad_s"]] = omega
    ctl[CTL["gen_speed_filt_rad_s"]] = gen_speed_filt
    ctl[CTL["gen_torque_nm"]] = torque
    ctl[CTL["pitch_rad"]] = pitch
    ctl[CTL["pitch_integral"]] = pitch_int
    ctl[CTL["est_rotor_speed_rad_s"]] = est_w
    ctl[CTL["est_integral_m_s"]] = est_i
    ctl[CTL["wind_speed_est_m_s"]] = v_hat
    ctl[CTL["power_demand_w"]] = demand
    ctl[CTL["power_w"]] = torque * (n * omega) * t.generator_efficiency
    ctl[CTL["thrust_n"]] = q * ct
    ctl[CTL["ct"]] = ct
    ctl[CTL["wind_speed_m_s"]] = v
    ctl[CTL["available_power_w"]] = avail if out is None else np.where(out, 0.0, avail)
    flags[FLAG["saturated"]] = sat if out is None else sat & ~out
    flags[FLAG["in_service"]] = True if out is None else ~out
    state.commit_blocks(ctl, flags)
    state.steps += 1
    state.time_s += sim.control_dt_s


def wake_tick(m: "FarmModel", state: FarmState, mask: np.ndarray | None) -> None:
    """Store this tick's Ct and TI and compute every rotor's wind for the next tick."""
    b_all = np.arange(state.head.size)
    farms = b_all if mask is None else b_all[mask]
    length = state.hist.shape[1]
    head = (state.head[farms] + 1) % length
    state.head[farms] = head
    if mask is None and np.all(head == head[0]):
        state.hist[0, head[0]] = state.ct
        state.hist[1, head[0]] = state.ti_next
    else:
        state.hist[0, head, farms] = state.ct[farms]
        state.hist[1, head, farms] = state.ti_next[farms]
    state.ti_now[farms] = state.ti_next[farms]
    t_next = state.time_s + m.sim.steps_per_wake_tick * m.sim.control_dt_s
    geo = tick_geometry(m, state, mask, t_next)
    ct_up = delayed(state.hist[0], state.head, geo.farm, geo.up, geo.lag_whole, geo.lag_frac)
    ti_up = delayed(state.hist[1], state.head, geo.farm, geo.up, geo.lag_whole, geo.lag_frac)
    cond = state.conditions
    fac, ti = rotor_wind(m.sim.wake, m.wake_constants, m.crespo, geo, ct_up, ti_up, cond.wind_speed_m_s,
                         cond.turbulence_intensity, state.batch_shape, m.diameter_m)
    state.wind_factor_prev[farms] = state.wind_factor_next[farms]
    state.wind_factor_next[farms] = fac[farms]
    state.ti_next[farms] = ti[farms]
    sigma = wake_turbulence_sigma_m_s(m.sim.wake.wake_turbulence_gain, cond.wind_speed_m_s[:, None],
                                      state.ti_now, cond.turbulence_intensity[:, None])
    state.wake_sigma_m_s[farms] = sigma[farms]
    next_tick_wind(m, state, slice(None) if mask is None else farms)


def tick_geometry(m: "FarmModel", state: FarmState, mask: np.ndarray | None, arrival_s: np.ndarray):
    """The interacting pairs of the ticking farms, for winds arriving at ``arrival_s`` (B,): those of
    a turning farm (``FarmConditions.turning``) along the direction at emission, the others'
    in their initial frame (as the kernel takes them, farm by farm)."""
    turning = state.conditions.turning
    if turning.all():
        return direction_geometry(m, state, mask, arrival_s)
    if state.geometry is None:
        state.geometry = m.static_geometry(state)
    geo = state.geometry
    fixed = geo if mask is None and not turning.any() else geo.subset((True if mask is None else mask[geo.farm])
                                                                      & ~turning[geo.farm])
    if not turning.any():
        return fixed
    moving = direction_geometry(m, state, turning if mask is None else mask & turning, arrival_s)
    return merge_geometries(fixed, moving)


def direction_geometry(m: "FarmModel", state: FarmState, mask: np.ndarray | None, arrival_s: np.ndarray):
    """Pairs under a changing wind direction: each along the direction at its emission time."""
    cond = state.conditions
    bsz, nt = state.batch_shape
    b, j, i = candidate_pairs(bsz, nt)
    if mask is not None:
        keep = mask[b]
        b, j, i = b[keep], j[keep], i[keep]
    xy = cond.turbine_xy_m
    rx = xy[b, i, 0] - xy[b, j, 0]
    ry = xy[b, i, 1] - xy[b, j, 1]
    u_adv = m.sim.wake.advection_factor * cond.wind_speed_m_s[b]
    times, dirs = cond.direction_times_s[b], cond.direction_deg[b]
    ux, uy = flow_axes(direction_at_deg(times, dirs, arrival_s[b]))
    emitted_s = arrival_s[b] - np.maximum(rx * ux + ry * uy, 0.0) / u_adv
    ux, uy = flow_axes(direction_at_deg(times, dirs, emitted_s))
    dx = rx * ux + ry * uy
    dy = -rx * uy + ry * ux
    return pairs_from_offsets(m.wake_model, m.wake_constants, dx, dy, (b, j, i), nt, u_adv,
                              cond.turbulence_intensity[b], m.points, m.sim.wake_dt_s, m.diameter_m)


# ---------------------------------------------------------------------- rotor wind between ticks
def next_tick_wind(m: "FarmModel", state: FarmState, farms, first: bool = False) -> None:
    """Rotor wind of the given farms at their next wake tick, and the ramp towards it.

    The rotor wind is evaluated at the wake ticks and interpolated linearly in between:
    the wake factor is linear between ticks by construction, the wake turbulence series
    is sampled at the tick interval, and the ambient fluctuations (1 s samples) lose
    only what varies faster than the tick. ``first``: also set the wind at the reset.
    """
    k = m.sim.steps_per_wake_tick
    t_next = state.time_s[farms] + k * m.sim.control_dt_s
    if first:
        state.wind_tick[farms] = rotor_wind_at(m, state, farms, state.time_s[farms], state.wind_factor_prev[farms])
    else:
        state.wind_tick[farms] = state.wind_tick[farms] + k * state.wind_rate[farms]
    nxt = rotor_wind_at(m, state, farms, t_next, state.wind_factor_next[farms])
    state.wind_rate[farms] = (nxt - state.wind_tick[farms]) * (1.0 / k)


def rotor_wind_at(m: "FarmModel", state: FarmState, farms, time_s: np.ndarray, factor: np.ndarray) -> np.ndarray:
    """Ambient wind times wake factor, plus wake turbulence, at ``time_s`` (b,), (b, N)."""
    v = ambient(m, state, farms, time_s) * factor
    if state.wake_xi is not None:
        v = v + state.wake_sigma_m_s[farms] * wake_noise(m, state, farms, time_s)
    return np.maximum(v, 1.0)


def wake_noise(m: "FarmModel", state: FarmState, farms, times: np.ndarray) -> np.ndarray:
    """Unit-std wake turbulence (..., b, N) of the given farms' rotors at ``times`` (..., b).

    The series are stored time-major (S, B, N): at one time the values of all farms are
    one contiguous block (cache-friendly at large B).
    """
    xi = state.wake_xi
    s, b, n = xi.shape
    pos = np.minimum(times * (1.0 / m.sim.inflow.sample_dt_s), s - 1.000001)
    f, i0 = np.modf(pos)
    rows = np.arange(b * n).reshape(b, n)[farms]
    base = (i0.astype(np.intp) * (b * n))[..., None] + rows
    flat = xi.reshape(-1)
    lo = flat.take(base)
    return lo + f[..., None] * (flat.take(base + b * n) - lo)


def ambient(m: "FarmModel", state: FarmState, farms, times: np.ndarray) -> np.ndarray:
    """Ambient speed (m/s) at the given farms' rotors at ``times`` (..., b): mean plus
    the advected fluctuation, shape (..., b, N)."""
    u = state.conditions.wind_speed_m_s[farms][:, None]
    shape = times.shape + (state.batch_shape[1],)
    if state.fluct is None:
        return np.broadcast_to(u, shape)
    dt = m.sim.inflow.sample_dt_s
    s = state.fluct.shape[-1]
    pos = np.minimum(np.maximum((times[..., None] + state.fluct_offset_s[farms]) / dt, 0.0), s - 1.000001)
    f, i0 = np.modf(pos)
    flat = state.fluct.reshape(-1)
    base = state.fluct_lane[farms] * s + i0.astype(np.intp)
    return u + (1.0 - f) * flat.take(base) + f * flat.take(base + 1)
