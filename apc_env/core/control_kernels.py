"""The compiled control step (numba): the rotor, the torque and pitch controllers and the estimator.

It calls the compiled twins of the generic laws (:mod:`.controller`, :mod:`.estimator`,
:mod:`.turbine`, see :mod:`.ufuncs`), so the physics is written once and the numpy path
(:mod:`.step_numpy`) is its readable reference and test oracle. It works on blocks of
turbines laid flat, in passes over contiguous rows that LLVM compiles to SIMD, with one
scratch allocation per call (see :func:`_control_farms`). No ``fastmath`` (it would reorder
floating-point sums and break the agreement with numpy), so SIMD changes no bit. Dispatch,
threads and the Python-side API: :mod:`.kernels`.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, NamedTuple

import llvmlite.binding as llvm
import numpy as np
from numba import njit, prange

from .controller import PitchLaw, TorqueCurve, pitch_step, rate_limited, saturated, torque_command_nm
from .estimator import EstimatorLaw, available_power_w, estimator_update
from .numba_cache import core_sources, invalidate_stale_cache
from .records import unpack
from .slabs import slab_bounds, slab_count
from .state import CTL, FLAG, TRIP_TOL_S, WAKE
from .turbine import TableGrid, cp_at, cp_ct_at, table_cell

if TYPE_CHECKING:
    from .farm import FarmModel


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
invalidate_stale_cache(__file__, core_sources(), "apc_control_kernels")

# block rows, as compile-time constants
_RS, _GSF, _TQ, _PITCH, _PINT = CTL["rotor_speed_rad_s"], CTL["gen_speed_filt_rad_s"], CTL["gen_torque_nm"], CTL["pitch_rad"], CTL["pitch_integral"]
_EW, _EI, _VEST, _DEM, _POW = CTL["est_rotor_speed_rad_s"], CTL["est_integral_m_s"], CTL["wind_speed_est_m_s"], CTL["power_demand_w"], CTL["power_w"]
_THR, _CT, _WIND, _AVAIL = CTL["thrust_n"], CTL["ct"], CTL["wind_speed_m_s"], CTL["available_power_w"]
_SAT, _INS = FLAG["saturated"], FLAG["in_service"]
_WTICK, _WRATE = WAKE["wind_tick"], WAKE["wind_rate"]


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



def control_constants(m: "FarmModel") -> ControlConstants:
    """Every constant the control kernels need."""
    t, c, sim = m.sim.turbine, m.sim.controller, m.sim
    return ControlConstants(
        t.rotor_radius_m, t.generator_efficiency, t.gearbox_ratio, m.q_coef, m.filter_alpha, m.torque_step,
        m.dt_over_j, sim.n_substeps, sim.steps_per_wake_tick, sim.control_dt_s, t.rated_power_w,
        c.saturation_margin, m.curve, m.pitch_law, m.estimator_law, m.table.grid,
    )



@njit(cache=True, error_model="numpy", inline="always")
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


@njit(cache=True, error_model="numpy", inline="always")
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


@njit(cache=True, error_model="numpy", inline="always")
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


@njit(cache=True, error_model="numpy", inline="always")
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

