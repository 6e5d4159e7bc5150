"""Compiled kernels (numba), one per clock: the control step and the wake tick; and the
steady operating points a reset starts from.

All call the compiled twins of the generic laws (:mod:`.controller`, :mod:`.estimator`,
:mod:`.wake`, :mod:`.turbine`, see :mod:`.ufuncs`) and the scalar table lookup of
:mod:`.turbine`; so the physics is written once and the numpy path (:mod:`.step_numpy`,
:mod:`.steady`) is its readable reference and test oracle. The control step works on blocks
of turbines laid flat, in passes over contiguous rows that LLVM compiles to SIMD, with one
scratch allocation per call (see :func:`_control_farms`); the wake tick loops over farms and
rotor pairs with scalars, the steady solver over turbines. ``cache=True`` keeps the compiled
code on disk; no ``fastmath`` (it would reorder floating-point sums and break the agreement
with numpy), so SIMD changes no bit. Farms are independent, so a farm's result does not
depend on the batch or on the thread that computes it.

Threads: the parallel variants (``prange`` over slabs of farms, :mod:`.slabs`; the wake tick
over chunks of 32) run only when asked, on ``SimParams.num_threads`` threads (default 1: the
serial kernels), and only from the main thread of the process that first started numba's
threads. numba's ``workqueue`` layer is neither thread- nor fork-safe (and with any layer a
forked child inherits no thread pool), so a forked child, or a second thread, runs the serial
kernels instead.
"""

from __future__ import annotations

import os
import threading
from pathlib import Path
from typing import TYPE_CHECKING, NamedTuple

import llvmlite.binding as llvm
import numba
import numpy as np
from numba import njit, prange

from .controller import (
    PitchLaw, TorqueCurve, pitch_step, rate_limited, saturated, steady_pitch_integral, torque_command_nm,
)
from .estimator import EstimatorLaw, available_power_w, estimator_update
from .numba_cache import invalidate_stale_cache
from .records import as_record, unpack
from .slabs import call_threaded, parallel_tasks, slab_bounds, slab_count
from .steady import BISECTION_STEPS, MIN_ROTOR_SPEED_RAD_S, pitch_grid_rad
from .state import CTL, FLAG, TRIP_TOL_S, WAKE, FarmState
from .turbine import TableGrid, cp_at, cp_ct_at, rotor_torque_thrust, table_cell
from .wake import gauss, jensen
from .wake.gauss import GaussConstants
from .wake.jensen import JensenConstants
from .wake.geometry import point_classes
from .wake.turbulence import CrespoConstants, added_turbulence_scaled, wake_turbulence_sigma_m_s

if TYPE_CHECKING:
    from .farm import FarmModel


_HERE = Path(__file__).parent


def vectorizer_options() -> None:
    """Let LLVM's loop vectoriser version the physics loops, which touch about 30 arrays.

    numba cannot tell LLVM that the state rows do not overlap, so the vectoriser guards a
    SIMD loop with a run-time overlap test of every pair of arrays, and gives up past its
    default of 8 such tests. Raising that limit keeps the guard (overlapping arrays take
    the scalar loop), so results do not change; it only lets :func:`_substep` and
    :func:`_estimate` compile to SIMD. Process-wide, set before the first compile.
    """
    llvm.set_option("", "-runtime-memory-check-threshold=512")
    llvm.set_option("", "-vectorize-memory-check-threshold=512")


vectorizer_options()
invalidate_stale_cache(__file__, sorted(_HERE.glob("*.py")) + sorted((_HERE / "wake").glob("*.py")), "apc_kernels")

# block rows, as compile-time constants
_RS, _GSF, _TQ, _PITCH, _PINT = CTL["rotor_speed_rad_s"], CTL["gen_speed_filt_rad_s"], CTL["gen_torque_nm"], CTL["pitch_rad"], CTL["pitch_integral"]
_EW, _EI, _VEST, _DEM, _POW = CTL["est_rotor_speed_rad_s"], CTL["est_integral_m_s"], CTL["wind_speed_est_m_s"], CTL["power_demand_w"], CTL["power_w"]
_THR, _CT, _WIND, _AVAIL = CTL["thrust_n"], CTL["ct"], CTL["wind_speed_m_s"], CTL["available_power_w"]
_SAT, _INS = FLAG["saturated"], FLAG["in_service"]
_FPREV, _FNEXT, _WTICK, _WRATE = WAKE["wind_factor_prev"], WAKE["wind_factor_next"], WAKE["wind_tick"], WAKE["wind_rate"]
_TINOW, _TINEXT, _SIGMA = WAKE["ti_now"], WAKE["ti_next"], WAKE["wake_sigma_m_s"]

_CHUNK_FARMS = 32  # farms per thread task of the parallel wake tick (farms differ in cost: small tasks balance)


class ControlConstants(NamedTuple):
    """Every constant of the control step (SI): the rotor's and the clocks', and the laws' own NamedTuples."""

    rotor_radius_m: float
    generator_efficiency: float
    gearbox_ratio: float
    q_coef: float  # 0.5 rho pi R^2
    filter_alpha: float  # the generator-speed filter's step
    torque_step_nm: float  # the torque rate limit over one physics substep
    dt_over_j: float  # physics substep / drivetrain inertia
    n_substeps: int
    steps_per_wake_tick: int
    control_dt_s: float
    rated_power_w: float
    saturation_margin: float
    curve: TorqueCurve
    pitch: PitchLaw
    estimator: EstimatorLaw
    grid: TableGrid


class WakeConstants(NamedTuple):
    """Every constant of the wake tick (SI): the clocks, advection, and the models' own NamedTuples."""

    steps_per_wake_tick: int
    control_dt_s: float
    wake_dt_s: float
    advection_factor: float
    overlap_threshold_m_s: float
    diameter_m: float
    wake_turbulence_gain: float
    sample_dt_s: float  # the inflow series' sample step
    gauss: GaussConstants
    jensen: JensenConstants
    crespo: CrespoConstants
    model_id: int  # the velocity model's ``kernel_id`` (-1: none, the tick runs on the numpy path)


class WakeArrays(NamedTuple):
    """The state the wake tick reads and writes (:class:`~.state.FarmState`'s arrays)."""

    hist: np.ndarray  # (2, L, B, N) the Ct and TI history
    head: np.ndarray  # (B,) each farm's newest history slot
    ctl: np.ndarray  # the control block
    wake: np.ndarray  # the wake block
    stream_m: np.ndarray  # (B, N) positions along the initial wind
    cross_m: np.ndarray  # (B, N) and across it
    time_s: np.ndarray  # (B,)


class WakeInflow(NamedTuple):
    """Each farm's conditions and random series (:class:`~.farm.FarmConditions`, the state's series)."""

    turbine_xy_m: np.ndarray  # (B, N, 2)
    wind_speed_m_s: np.ndarray  # (B,)
    turbulence_intensity: np.ndarray  # (B,)
    direction_times_s: np.ndarray  # (B, K) (a dummy without a turn)
    direction_deg: np.ndarray  # (B, K)
    turning: np.ndarray  # (B,) the farm's direction changes
    wake_xi: np.ndarray  # (S, B, N) unit wake-turbulence series (empty: off)
    fluct: np.ndarray  # (B, lanes, S) ambient fluctuations (empty: none)
    fluct_lane: np.ndarray  # (B, N) each rotor's lane
    fluct_offset_s: np.ndarray  # (B, N) each rotor's advection lead


class RotorPoints(NamedTuple):
    """The rotor's points and their classes of equal r^2 (:func:`~.wake.geometry.point_classes`)."""

    points: np.ndarray  # (P, 2)
    members: np.ndarray
    starts: np.ndarray


def control_constants(m: "FarmModel") -> ControlConstants:
    """Every constant the control kernels need."""
    t, c, sim = m.sim.turbine, m.sim.controller, m.sim
    return ControlConstants(
        t.rotor_radius_m, t.generator_efficiency, t.gearbox_ratio, m.q_coef, m.filter_alpha, m.torque_step,
        m.dt_over_j, sim.n_substeps, sim.steps_per_wake_tick, sim.control_dt_s, t.rated_power_w,
        c.saturation_margin, m.curve, m.pitch_law, m.estimator_law, m.table.grid,
    )


def wake_constants(m: "FarmModel") -> WakeConstants:
    """Every constant the wake kernel needs."""
    sim, w = m.sim, m.sim.wake
    kernel_id = m.wake_model.kernel_id
    return WakeConstants(
        sim.steps_per_wake_tick, sim.control_dt_s, sim.wake_dt_s, w.advection_factor, w.overlap_threshold_m_s,
        m.diameter_m, w.wake_turbulence_gain, sim.inflow.sample_dt_s, gauss.constants(w), jensen.constants(w),
        m.crespo, -1 if kernel_id is None else kernel_id,
    )


# ---------------------------------------------------------------------- control step
@njit(cache=True, error_model="numpy")
def _positions(k, rotor, wind, wind_offset, pitch, lo, hi, cell, fu, fw):  # pragma: no cover - compiled
    """Table cells of turbines ``lo .. hi - 1`` at tip-speed ratio ``rotor[t] R / wind[t - wind_offset]``
    and ``pitch[t]``, into scratch rows indexed from ``lo``: index arithmetic only, SIMD.
    ``k``: the :class:`ControlConstants` (as in every control kernel)."""
    radius, grid = k.rotor_radius_m, k.grid
    for s in range(np.uint64(hi - lo)):  # unsigned indices: no negative-index wrap, so affine to LLVM
        t = np.uint64(lo) + s
        tsr = rotor[t] * (radius / wind[t - np.uint64(wind_offset)])
        cell[s], fu[s], fw[s] = table_cell(grid, tsr, pitch[t])


@njit(cache=True)
def _gather(coeffs, n, cell, fu, fw, cp, ct):  # pragma: no cover - compiled
    """Cp and Ct of ``n`` table cells: the data-dependent loads, a scalar loop of its own."""
    for s in range(n):
        cp[s], ct[s] = cp_ct_at(coeffs, cell[s], fu[s], fw[s])


@njit(cache=True)
def _gather_cp(coeffs, n, cell, fu, fw, cp):  # pragma: no cover - compiled
    for s in range(n):
        cp[s] = cp_at(coeffs, cell[s], fu[s], fw[s])


@njit(cache=True, error_model="numpy")
def _prepare(k, wind_tick, wind_rate, phase, demand, dem_out, lo, hi, wind, power_over_eta):  # pragma: no cover
    """The rotor wind between wake ticks and the clipped demands of turbines ``lo .. hi - 1``, SIMD."""
    eta, rated_power = k.generator_efficiency, k.rated_power_w
    for s in range(np.uint64(hi - lo)):
        t = np.uint64(lo) + s
        wind[s] = wind_tick[t] + wind_rate[t] * phase[s]
        power_demand = np.minimum(np.maximum(demand[s], 0.0), rated_power)
        dem_out[t] = power_demand
        power_over_eta[s] = power_demand / eta


@njit(cache=True, error_model="numpy")
def _clamp_rotor(rotor, lo, hi):  # pragma: no cover - compiled
    for s in range(np.uint64(hi - lo)):
        t = np.uint64(lo) + s
        rotor[t] = np.maximum(rotor[t], 1e-2)


@njit(cache=True, error_model="numpy")
def _substep(k, src, dst, lo, hi, wind, cp, power_over_eta, out_of_service, greedy, track):  # pragma: no cover
    """One physics substep of turbines ``lo .. hi - 1`` of the flat (F, B N) blocks, ``src`` -> ``dst``;
    the per-turbine inputs (``wind`` ...) are scratch rows indexed from ``lo``.

    The table values ``cp`` come from the caller (a gather the vectoriser cannot version),
    so this loop has no data-dependent loads and compiles to SIMD over turbines.
    """
    filter_alpha, torque_step, dt_over_j, gearbox = k.filter_alpha, k.torque_step_nm, k.dt_over_j, k.gearbox_ratio
    curve, law = k.curve, k.pitch
    q_coef, feathered = k.q_coef, law.max_pitch_rad
    rotor_in, gen_filt_in, torque_in, pitch_in, pitch_int_in = src[_RS], src[_GSF], src[_TQ], src[_PITCH], src[_PINT]
    rotor_out, gen_filt_out, torque_out, pitch_out, pitch_int_out = dst[_RS], dst[_GSF], dst[_TQ], dst[_PITCH], dst[_PINT]
    for s in range(np.uint64(hi - lo)):  # unsigned indices: no negative-index wrap, so affine to LLVM
        t = np.uint64(lo) + s
        v = wind[s]
        rotor_speed = rotor_in[t]
        pitch = pitch_in[t]
        aero = (q_coef * v * v) * v * cp[s] / rotor_speed
        gen_speed_filt = gen_filt_in[t] + filter_alpha * (gearbox * rotor_speed - gen_filt_in[t])
        cmd, greedy[s], track[s] = torque_command_nm(curve, gen_speed_filt, pitch, power_over_eta[s])
        torque = rate_limited(torque_in[t], cmd, torque_step)
        new_pitch, new_int = pitch_step(law, pitch, pitch_int_in[t], gen_speed_filt)
        # breaker open: no torque, feather at the rate limit, integrator held
        feather = rate_limited(pitch, feathered, law.max_step_rad)
        parked = out_of_service[s] != 0.0
        torque = 0.0 if parked else torque
        pitch_int_out[t] = pitch_int_in[t] if parked else new_int
        pitch_out[t] = feather if parked else new_pitch
        gen_filt_out[t] = gen_speed_filt
        torque_out[t] = torque
        rotor_out[t] = rotor_speed + dt_over_j * (aero - gearbox * torque)


@njit(cache=True, error_model="numpy")
def _estimate(k, src, dst, flags, lo, hi, wind, cp_est, ct, out_of_service, greedy, track):  # pragma: no cover
    """The estimator and the step's measurements of turbines ``lo .. hi - 1`` (as :func:`_substep`)."""
    eta, gearbox, q_coef, margin = k.generator_efficiency, k.gearbox_ratio, k.q_coef, k.saturation_margin
    curve, est = k.curve, k.estimator
    rotor, torque, pitch = dst[_RS], dst[_TQ], dst[_PITCH]
    est_speed_in, est_int_in, wind_est_in = src[_EW], src[_EI], src[_VEST]
    est_speed_out, est_int_out, wind_est_out = dst[_EW], dst[_EI], dst[_VEST]
    power_out, thrust_out, ct_out, wind_out, avail_out = dst[_POW], dst[_THR], dst[_CT], dst[_WIND], dst[_AVAIL]
    sat_out, in_service_out = flags[_SAT], flags[_INS]
    for s in range(np.uint64(hi - lo)):  # unsigned indices, as in _substep
        t = np.uint64(lo) + s
        v = wind[s]
        est_w, est_i, v_hat = estimator_update(est, cp_est[s], est_speed_in[t], est_int_in[t], wind_est_in[t],
                                               rotor[t], torque[t])
        est_speed_out[t] = est_w
        est_int_out[t] = est_i
        wind_est_out[t] = v_hat
        power_out[t] = torque[t] * (gearbox * rotor[t]) * eta
        thrust_out[t] = (q_coef * v * v) * ct[s]
        ct_out[t] = ct[s]
        wind_out[t] = v
        parked = out_of_service[s] != 0.0
        avail_out[t] = 0.0 if parked else available_power_w(est, v_hat)
        sat_out[t] = saturated(curve, greedy[s], track[s], pitch[t], margin) & (not parked)
        in_service_out[t] = not parked


_BLOCK_TURBINES = 512  # turbines per pass of the control kernel: its scratch rows stay in L1/L2


@njit(cache=True, error_model="numpy")
def _control_farms(b0, b1, old, new, flags, demand, wake, steps, time_s, trip, params, coeffs):  # pragma: no cover
    """One control step of farms ``b0 .. b1 - 1``, a block of farms at a time.

    Each block makes passes over its turbines: the wind and demands, the table cells, the
    table gather, the physics substep(s), then the estimator's cells, gather, and update
    with the measurements. Only the gathers (data-dependent loads) are scalar loops; every
    other pass reads contiguous rows and compiles to SIMD (see :func:`vectorizer_options`).
    Each turbine still sees the same operations in the same order as the numpy reference,
    so the bits are unchanged. ``params``: the :class:`ControlConstants` as a record
    (:func:`~.records.as_record`), made a NamedTuple here, per slab of farms (numba's parallel loops
    cannot take one from outside).
    """
    k = unpack(params[0])
    n_substeps, per_tick, control_dt = k.n_substeps, k.steps_per_wake_tick, k.control_dt_s
    nt = old.shape[2]
    per_block = max(1, _BLOCK_TURBINES // nt)
    size = min(per_block, b1 - b0) * nt
    scratch = np.empty((12, size))  # one allocation: at one farm each costs as much as a pass
    wind, cp, ct, cell, fu, fw = scratch[0], scratch[1], scratch[2], scratch[3], scratch[4], scratch[5]
    p_over_eta, greedy, track, phase, dem_in, parked = scratch[6], scratch[7], scratch[8], scratch[9], scratch[10], scratch[11]
    src = old.reshape((old.shape[0], old.shape[1] * nt))
    dst = new.reshape((new.shape[0], new.shape[1] * nt))
    flg = flags.reshape((flags.shape[0], flags.shape[1] * nt))
    flat_wake = wake.reshape((wake.shape[0], wake.shape[1] * nt))
    wind_tick, wind_rate = flat_wake[_WTICK], flat_wake[_WRATE]
    rotor, pitch = dst[_RS], dst[_PITCH]
    for f0 in range(b0, b1, per_block):
        f1 = min(f0 + per_block, b1)
        lo, hi = f0 * nt, f1 * nt
        n = hi - lo
        for b in range(f0, f1):  # the per-farm clock, and the demands (any layout) as a row
            farm_phase = float(steps[b] % per_tick)
            limit = time_s[b] + TRIP_TOL_S
            for i in range(nt):
                s = (b - f0) * nt + i
                phase[s] = farm_phase
                parked[s] = 1.0 if trip[b, i] <= limit else 0.0
                dem_in[s] = demand[b, i]
        _prepare(k, wind_tick, wind_rate, phase, dem_in, dst[_DEM], lo, hi, wind, p_over_eta)
        _positions(k, src[_RS], wind, lo, src[_PITCH], lo, hi, cell, fu, fw)
        _gather(coeffs, n, cell, fu, fw, cp, ct)
        _substep(k, src, dst, lo, hi, wind, cp, p_over_eta, parked, greedy, track)
        for _ in range(n_substeps - 1):
            _positions(k, rotor, wind, lo, pitch, lo, hi, cell, fu, fw)
            _gather(coeffs, n, cell, fu, fw, cp, ct)
            _substep(k, dst, dst, lo, hi, wind, cp, p_over_eta, parked, greedy, track)
        _clamp_rotor(rotor, lo, hi)
        _positions(k, rotor, src[_VEST], 0, pitch, lo, hi, cell, fu, fw)
        cp_est = phase  # the phase row is free once the wind is computed: it takes the estimator's Cp
        _gather_cp(coeffs, n, cell, fu, fw, cp_est)
        _estimate(k, src, dst, flg, lo, hi, wind, cp_est, ct, parked, greedy, track)
    for b in range(b0, b1):
        steps[b] += 1
        time_s[b] += control_dt


@njit(cache=True)
def _finite(demand):  # pragma: no cover - compiled
    total = 0.0
    for x in demand.flat:
        total += x
    return np.isfinite(total)


@njit(cache=True)
def _control_serial(old, new, flags, demand, wake, steps, time_s, trip, params, coeffs):  # pragma: no cover
    """Status: -1 (a demand is NaN or inf; nothing stepped), 1 (farm 0's wake tick is due), 0."""
    if not _finite(demand):
        return -1
    _control_farms(0, old.shape[1], old, new, flags, demand, wake, steps, time_s, trip, params, coeffs)
    return 1 if steps[0] % params[0].steps_per_wake_tick == 0 else 0


@njit(cache=True, parallel=True)
def _control_parallel(old, new, flags, demand, wake, steps, time_s, trip, params, coeffs, n_tasks):  # pragma: no cover
    """:func:`_control_serial` in ``n_tasks`` slabs of farms over numba's threads."""
    if not _finite(demand):
        return -1
    bsz = old.shape[1]
    count = slab_count(bsz, n_tasks)
    for n in prange(count):
        b0, b1 = slab_bounds(n, bsz, count)
        _control_farms(b0, b1, old, new, flags, demand, wake, steps, time_s, trip, params, coeffs)
    return 1 if steps[0] % params[0].steps_per_wake_tick == 0 else 0


# ---------------------------------------------------------------------- wake tick
@njit(cache=True)
def _direction_at(times, dirs, t):  # pragma: no cover - compiled; inflow.direction_at_deg for one farm
    d = dirs[0]
    for k in range(times.size - 1):
        span = times[k + 1] - times[k]
        since = t - times[k]
        if span > 0.0:
            w = np.minimum(np.maximum(since, 0.0), span) / np.maximum(span, 1e-12)
        else:
            w = 1.0 if since >= 0.0 else 0.0
        d = d + w * (dirs[k + 1] - dirs[k])
    return d


@njit(cache=True)
def _pair_offsets(b, j, i, xy, dir_t, dir_d, arrival, ux_now, uy_now, u_adv):  # pragma: no cover
    """Streamwise and crosswind offset of rotor i from rotor j along the wake's axis at ``arrival``,
    for a farm whose direction changes (a fixed direction uses the initial frame, inline).
    ``ux_now, uy_now``: the flow direction at ``arrival`` (the same for every pair of the farm).
    A rotor not downstream along it has no travel time, so its wake was emitted at ``arrival``
    and the direction is the one already known (the same bits as looking it up again)."""
    rx = xy[b, i, 0] - xy[b, j, 0]
    ry = xy[b, i, 1] - xy[b, j, 1]
    ux, uy = ux_now, uy_now
    travel_m = np.maximum(rx * ux + ry * uy, 0.0)
    if travel_m != 0.0:
        phi = np.deg2rad(_direction_at(dir_t[b], dir_d[b], arrival - travel_m / u_adv))
        ux, uy = -np.sin(phi), -np.cos(phi)
    return rx * ux + ry * uy, -rx * uy + ry * ux


@njit(cache=True)
def _wake_farms(farms, lo, hi, s, inflow, wc, rotor):  # pragma: no cover - compiled
    """One wake tick of the farms ``farms[lo:hi]``: ``s`` the :class:`WakeArrays`, ``inflow`` the
    :class:`WakeInflow`, ``wc`` the :class:`WakeConstants`, ``rotor`` the :class:`RotorPoints`; the
    arrays and block rows are taken once as locals. ``turning[b]``: farm b's direction changes (its
    pairs along the direction at emission)."""
    k, control_dt, wake_dt, advection = wc.steps_per_wake_tick, wc.control_dt_s, wc.wake_dt_s, wc.advection_factor
    overlap_threshold, diameter, gain, sample_dt = wc.overlap_threshold_m_s, wc.diameter_m, wc.wake_turbulence_gain, wc.sample_dt_s
    gc, jc, cr, model_id = wc.gauss, wc.jensen, wc.crespo, wc.model_id
    hist, head, ctl, wake, stream, cross, time_s = s.hist, s.head, s.ctl, s.wake, s.stream_m, s.cross_m, s.time_s
    xy, speed, ti0, turning = inflow.turbine_xy_m, inflow.wind_speed_m_s, inflow.turbulence_intensity, inflow.turning
    dir_t, dir_d = inflow.direction_times_s, inflow.direction_deg
    xi, fluct, fluct_lane, fluct_offset = inflow.wake_xi, inflow.fluct, inflow.fluct_lane, inflow.fluct_offset_s
    points, members, starts = rotor.points, rotor.members, rotor.starts
    length = hist.shape[1]
    ct_hist, ti_hist, ct_now = hist[0], hist[1], ctl[_CT]
    f_prev, f_next, w_tick, w_rate = wake[_FPREV], wake[_FNEXT], wake[_WTICK], wake[_WRATE]
    ti_now, ti_next, w_sigma = wake[_TINOW], wake[_TINEXT], wake[_SIGMA]
    nt = ctl.shape[2]
    npts = points.shape[0]
    n_classes = starts.size - 1
    # a class's points see the same deficit from every pair, so their sums of squares are the
    # same additions: one sum per class, then the points' cubes added in point order (same bits)
    sumsq = np.zeros(n_classes)
    cube = np.empty(n_classes)
    cls_x, cls_z2, cls_size = np.empty(n_classes), np.empty(n_classes), np.empty(n_classes, np.int64)
    point_class = np.empty(npts, np.int64)
    for cls in range(n_classes):
        rep = members[starts[cls]]
        cls_x[cls], cls_z2[cls] = points[rep, 0], points[rep, 1] * points[rep, 1]
        cls_size[cls] = starts[cls + 1] - starts[cls]
        for m in range(starts[cls], starts[cls + 1]):
            point_class[members[m]] = cls
    for n in range(lo, hi):
        b = farms[n]
        h = (head[b] + 1) % length
        head[b] = h
        for i in range(nt):
            ct_hist[h, b, i] = ct_now[b, i]
            ti_hist[h, b, i] = ti_next[b, i]
            ti_now[b, i] = ti_next[b, i]
        u = speed[b]
        u_adv = advection * u
        ambient_ti = ti0[b]
        threshold = overlap_threshold / u
        x0_min, growth = gauss.cutoff_terms(gc, ambient_ti, diameter)  # per farm, not per pair
        ambient_factor = ambient_ti**cr.ti_initial
        arrival = time_s[b] + k * control_dt
        ux_now = uy_now = 0.0
        dynamic = turning[b]
        if dynamic:
            phi = np.deg2rad(_direction_at(dir_t[b], dir_d[b], arrival))
            ux_now, uy_now = -np.sin(phi), -np.cos(phi)
        for i in range(nt):
            for cls in range(n_classes):
                sumsq[cls] = 0.0
            ti_max = 0.0
            waked = False
            for j in range(nt):
                if j == i:
                    continue
                if dynamic:
                    dx, dy = _pair_offsets(b, j, i, xy, dir_t, dir_d, arrival, ux_now, uy_now, u_adv)
                else:  # inline: a call with this many array arguments costs more than the pair test
                    dx, dy = stream[b, i] - stream[b, j], cross[b, i] - cross[b, j]
                if not dx > 1.0:  # i is not downstream of j
                    continue
                if model_id == 0:
                    cutoff = gauss.cutoff_from_terms(gc, dx, x0_min, growth, diameter)
                else:
                    cutoff = jensen.lateral_cutoff_m(jc, dx, ambient_ti, diameter)
                if not np.abs(dy) < cutoff:
                    continue
                lag = np.maximum(dx / u_adv / wake_dt - 1.0, 0.0)
                whole = int(np.floor(lag))
                frac = lag - whole
                pos = (h - whole) % length
                prev = pos - 1 if pos > 0 else length - 1
                ct_up = (1.0 - frac) * ct_hist[pos, b, j] + frac * ct_hist[prev, b, j]
                ti_up = (1.0 - frac) * ti_hist[pos, b, j] + frac * ti_hist[prev, b, j]
                if model_id == 0:
                    amplitude, profile = gauss.pair_terms(gc, ct_up, ti_up, dx, diameter)
                else:
                    amplitude, profile = jensen.pair_terms(jc, ct_up, ti_up, dx, diameter)
                overlapped = 0
                for cls in range(n_classes):  # one deficit per class of points at equal r^2
                    lateral = dy + cls_x[cls]
                    r2 = lateral * lateral + cls_z2[cls]
                    if model_id == 0:
                        deficit = gauss.point_deficit(amplitude, profile, r2)
                    else:
                        deficit = jensen.point_deficit(amplitude, profile, r2)
                    if deficit > threshold:
                        overlapped += cls_size[cls]
                    sumsq[cls] += deficit * deficit
                ti_add = (overlapped * (1.0 / npts)) * added_turbulence_scaled(cr, ct_up, ambient_factor, dx, diameter)
                ti_max = np.maximum(ti_max, ti_add)
                waked = True
            factor = 1.0
            if waked:
                mean_cube = 0.0
                for cls in range(n_classes):
                    u_rel = np.maximum(1.0 - np.sqrt(sumsq[cls]), 0.0)
                    cube[cls] = u_rel * u_rel * u_rel
                for p in range(npts):
                    mean_cube += cube[point_class[p]]
                factor = np.cbrt(mean_cube / npts)
            f_prev[b, i] = f_next[b, i]
            f_next[b, i] = factor
            ti_next[b, i] = np.sqrt(ambient_ti * ambient_ti + ti_max * ti_max)
            w_sigma[b, i] = wake_turbulence_sigma_m_s(gain, u, ti_now[b, i], ambient_ti)
        # the rotor wind at the next tick, and the ramp towards it (step_numpy.next_tick_wind)
        n_xi = xi.shape[0]
        n_fl = fluct.shape[2]
        for i in range(nt):
            tick = w_tick[b, i] + k * w_rate[b, i]
            w_tick[b, i] = tick
            ambient = u
            if n_fl > 0:
                pos = np.minimum(np.maximum((arrival + fluct_offset[b, i]) / sample_dt, 0.0), n_fl - 1.000001)
                whole = int(pos)
                f = pos - whole
                lane = fluct_lane[b, i] - b * fluct.shape[1]
                ambient = u + (1.0 - f) * fluct[b, lane, whole] + f * fluct[b, lane, whole + 1]
            v = ambient * f_next[b, i]
            if n_xi > 0:
                pos = np.minimum(arrival * (1.0 / sample_dt), n_xi - 1.000001)
                whole = int(pos)
                f = pos - whole
                lo = xi[whole, b, i]
                v = v + w_sigma[b, i] * (lo + f * (xi[whole + 1, b, i] - lo))
            v = np.maximum(v, 1.0)
            w_rate[b, i] = (v - tick) * (1.0 / k)


@njit(cache=True)
def _wake_chunk(farms, lo, hi, state, inflow, params, rotor):  # pragma: no cover - compiled
    """:func:`_wake_farms` of ``farms[lo:hi]`` from plain tuples and the record (made NamedTuples here,
    per chunk: numba's parallel loops cannot take one from outside)."""
    _wake_farms(farms, lo, hi, WakeArrays(*state), WakeInflow(*inflow), unpack(params[0]), RotorPoints(*rotor))


@njit(cache=True)
def _wake_serial(farms, state, inflow, params, rotor):  # pragma: no cover - compiled
    """One wake tick of ``farms``: ``state``, ``inflow`` and ``rotor`` the fields of :class:`WakeArrays`,
    :class:`WakeInflow` and :class:`RotorPoints` as plain tuples (numba types a plain tuple in its C
    dispatcher, a NamedTuple in Python), ``params`` the :class:`WakeConstants` as a record."""
    _wake_chunk(farms, 0, farms.size, state, inflow, params, rotor)


@njit(cache=True, parallel=True)
def _wake_parallel(farms, state, inflow, params, rotor):  # pragma: no cover - compiled
    """:func:`_wake_serial` in chunks of farms over numba's threads."""
    n_chunks = (farms.size + _CHUNK_FARMS - 1) // _CHUNK_FARMS
    for n in prange(n_chunks):
        lo = n * _CHUNK_FARMS
        _wake_chunk(farms, lo, min(lo + _CHUNK_FARMS, farms.size), state, inflow, params, rotor)


# ---------------------------------------------------------------------- steady state (reset)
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


# ---------------------------------------------------------------------- dispatch
_THREAD_OWNER: list[int] = []  # the pid that first launched numba's threads


def threads_allowed() -> bool:
    """May this call run a parallel kernel? Main thread, and the process that owns numba's threads.

    Reads numba's configured pool size (``NUMBA_NUM_THREADS``), not ``get_num_threads()``, which
    would start the pool: a serial run never starts numba's threads.
    """
    if numba.config.NUMBA_NUM_THREADS < 2 or threading.current_thread() is not threading.main_thread():
        return False
    if not _THREAD_OWNER:
        _THREAD_OWNER.append(os.getpid())
    return _THREAD_OWNER[0] == os.getpid()


def check_num_threads(num_threads: int) -> None:
    """ValueError unless numba's pool here has ``num_threads`` threads (``NUMBA_NUM_THREADS``, read
    when numba is imported: all cores unless set)."""
    pool = numba.config.NUMBA_NUM_THREADS
    if num_threads > pool:
        raise ValueError(f"num_threads: {num_threads} asked, but numba has {pool} thread(s) here "
                         f"(NUMBA_NUM_THREADS); ask at most {pool}, or set NUMBA_NUM_THREADS before starting Python")


_EMPTY_XI = np.zeros((0, 1, 1), dtype=np.float32)
_EMPTY_FLUCT = np.zeros((1, 1, 0), dtype=np.float32)
_EMPTY_LANE = np.zeros((1, 1), dtype=np.int64)
_EMPTY_F2 = np.zeros((1, 1))


class KernelSet:
    """The kernels bound to one :class:`~apc_env.core.FarmModel`'s constants."""

    def __init__(self, m: "FarmModel") -> None:
        self.control = as_record(control_constants(m))
        self.wake = as_record(wake_constants(m))
        self.coeffs = np.ascontiguousarray(m.table.coeffs)
        points = np.ascontiguousarray(m.points, dtype=float)
        self.rotor = tuple(RotorPoints(points, *point_classes(points)))  # plain: see _wake_serial
        self.num_threads = m.sim.num_threads
        if self.num_threads > 1:
            check_num_threads(self.num_threads)
        self.pitch_grid_rad = pitch_grid_rad()

    def threads(self, n_farms: int) -> int:
        """The threads kernels over ``n_farms`` farms run on here: ``SimParams.num_threads`` when it
        asks for more than one, the batch has at least as many farms and :func:`threads_allowed`; else 1."""
        n = self.num_threads
        return n if 1 < n <= n_farms and threads_allowed() else 1

    def control_step(self, state: FarmState, demand: np.ndarray) -> int:
        """One control step of every farm; demands are clipped inside. Returns the kernel's status:
        -1 if a demand is NaN or inf (nothing stepped), 1 if farm 0's wake tick is due, else 0."""
        ctl, flags = state.new_blocks()
        args = (state.ctl, ctl, flags, demand, state.wake, state.steps, state.time_s, state.trip_time_s,
                self.control, self.coeffs)
        threads = self.threads(ctl.shape[1])
        if threads > 1:
            status = call_threaded(threads, _control_parallel, *args, parallel_tasks(threads))
        else:
            status = _control_serial(*args)
        if status >= 0:
            state.commit_blocks(ctl, flags)
        return status

    def steady_operating_point(self, wind_speed_m_s: np.ndarray, power_demand_w: np.ndarray) -> dict[str, np.ndarray]:
        """:func:`~.steady.steady_operating_point` compiled: the same dict, the same bits."""
        v = np.asarray(wind_speed_m_s, dtype=float)
        demand = np.broadcast_to(np.asarray(power_demand_w, dtype=float), v.shape)
        out = np.empty((len(STEADY_KEYS), v.size))
        sat = np.empty(v.size, dtype=np.bool_)
        steady_points(self.control, self.coeffs, self.pitch_grid_rad, BISECTION_STEPS, MIN_ROTOR_SPEED_RAD_S,
                      np.ascontiguousarray(v.reshape(-1)), np.ascontiguousarray(demand.reshape(-1)), out, sat)
        op = {key: row.reshape(v.shape) for key, row in zip(STEADY_KEYS, out)}
        op["saturated"] = sat.reshape(v.shape)
        return op

    def wake_tick(self, state: FarmState, mask: np.ndarray | None) -> None:
        """One wake tick of the farms in ``mask`` (all if None)."""
        bsz = state.head.size
        farms = np.arange(bsz) if mask is None else np.flatnonzero(mask)
        cond = state.conditions
        dynamic = cond.direction_times_s is not None
        dir_t = cond.direction_times_s if dynamic else _EMPTY_F2
        dir_d = cond.direction_deg if dynamic else _EMPTY_F2
        xi = _EMPTY_XI if state.wake_xi is None else state.wake_xi
        if state.fluct is None:
            fluct, lane, offset = _EMPTY_FLUCT, _EMPTY_LANE, _EMPTY_F2
        else:
            fluct, lane, offset = state.fluct, state.fluct_lane, state.fluct_offset_s
        arrays = (state.hist, state.head, state.ctl, state.wake, state.stream_m, state.cross_m, state.time_s)
        inflow = (cond.turbine_xy_m, cond.wind_speed_m_s, cond.turbulence_intensity, dir_t, dir_d, cond.turning,
                  xi, fluct, lane, offset)
        args = (farms, arrays, inflow, self.wake, self.rotor)
        threads = self.threads(farms.size)
        if threads > 1:
            call_threaded(threads, _wake_parallel, *args)
        else:
            _wake_serial(*args)
