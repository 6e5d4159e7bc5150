"""The compiled wake tick (numba): each rotor's wind at the next tick from the delayed upstream states.

It calls the compiled twins of the wake models' generic laws (:mod:`.wake`, see :mod:`.ufuncs`),
so the numpy path (:mod:`.step_numpy`) is its readable reference and test oracle. It loops over
farms and rotor pairs with scalars, the pairs of a farm whose direction is fixed read from tables
:func:`find_pairs` fills once per reset (:meth:`~.kernels.KernelSet.wake_tick` keeps them in the
state); farms are independent, so a farm's result does not depend on
the batch or on the thread that computes it. Dispatch and threads: :mod:`.kernels`.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, NamedTuple

import numpy as np
from numba import njit, prange

from .numba_cache import core_sources, invalidate_stale_cache
from .records import unpack
from .state import CTL, WAKE
from .wake import ModelConstants, deficit, farm_cutoff_terms, model_constants, pair_cutoff_m, pair_terms
from .wake.turbulence import CrespoConstants, added_turbulence_factored, downstream_factor, wake_turbulence_sigma_m_s

if TYPE_CHECKING:
    from .farm import FarmModel

invalidate_stale_cache(__file__, core_sources(), "apc_wake_kernels")

# block rows, as compile-time constants
_CT = CTL["ct"]
_FPREV, _FNEXT, _WTICK, _WRATE = WAKE["wind_factor_prev"], WAKE["wind_factor_next"], WAKE["wind_tick"], WAKE["wind_rate"]
_TINOW, _TINEXT, _SIGMA = WAKE["ti_now"], WAKE["ti_next"], WAKE["wake_sigma_m_s"]

_CHUNK_FARMS = 32  # farms per thread task of the parallel wake tick (farms differ in cost: small tasks balance)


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
    models: ModelConstants  # every velocity model's constants (:mod:`.wake`'s dispatch reads its model's)
    crespo: CrespoConstants
    model_id: int  # the velocity model's ``kernel_id``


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



def wake_constants(m: "FarmModel") -> WakeConstants:
    """Every constant the wake kernel needs."""
    sim, w = m.sim, m.sim.wake
    return WakeConstants(
        sim.steps_per_wake_tick, sim.control_dt_s, sim.wake_dt_s, w.advection_factor, w.overlap_threshold_m_s,
        m.diameter_m, w.wake_turbulence_gain, sim.inflow.sample_dt_s, model_constants(w), m.crespo,
        m.wake_model.kernel_id,
    )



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


@njit(cache=True, inline="always")
def _interacts(model_id, mc, dx, dy, ambient_ti, terms, diameter):  # pragma: no cover - compiled
    """Whether rotor i at offsets (dx, dy) from rotor j is in j's wake: more than 1 m downstream and
    within the model's lateral cut-off (:mod:`.wake.geometry`)."""
    return dx > 1.0 and np.abs(dy) < pair_cutoff_m(model_id, mc, dx, ambient_ti, terms, diameter)


@njit(cache=True, inline="always")
def _lag(dx, u_adv, wake_dt):  # pragma: no cover - compiled
    """A pair's advection delay in whole wake ticks and the fraction of one (:func:`~.wake.geometry.lag_ticks`)."""
    lag = np.maximum(dx / u_adv / wake_dt - 1.0, 0.0)
    whole = int(np.floor(lag))
    return whole, lag - whole


@njit(cache=True)
def find_pairs(state, inflow, params, count, ints, floats):  # pragma: no cover - compiled
    """The wake pairs of every farm whose direction is fixed, for :func:`_wake_farms`: rotor i of farm b
    has ``count[b, i]`` upstream rotors (-1 for a turning farm, whose pairs move), ``ints[b, i, q]`` =
    (upstream j, whole ticks of the lag), ``floats[b, i, q]`` = (dx, dy, fraction of a tick, the
    :func:`~.wake.turbulence.downstream_factor`), in upstream order. With ``ints`` of no slot, only the
    counts (the caller sizes the arrays by their largest). The tests are the tick's own, so the pairs
    and their values are the bits the tick would find."""
    s, inflow, wc = WakeArrays(*state), WakeInflow(*inflow), unpack(params[0])
    stream, cross, speed, ti0, turning = s.stream_m, s.cross_m, inflow.wind_speed_m_s, inflow.turbulence_intensity, inflow.turning
    mc, model_id, diameter, cr = wc.models, wc.model_id, wc.diameter_m, wc.crespo
    fill = ints.shape[2] > 0
    nt = stream.shape[1]
    for b in range(stream.shape[0]):
        if turning[b]:
            for i in range(nt):
                count[b, i] = -1
            continue
        u_adv = wc.advection_factor * speed[b]
        ambient_ti = ti0[b]
        terms = farm_cutoff_terms(model_id, mc, ambient_ti, diameter)
        for i in range(nt):
            n = 0
            for j in range(nt):
                dx, dy = stream[b, i] - stream[b, j], cross[b, i] - cross[b, j]
                if j == i or not _interacts(model_id, mc, dx, dy, ambient_ti, terms, diameter):
                    continue
                if fill:
                    whole, frac = _lag(dx, u_adv, wc.wake_dt_s)
                    ints[b, i, n, 0], ints[b, i, n, 1] = j, whole
                    floats[b, i, n, 0], floats[b, i, n, 1], floats[b, i, n, 2] = dx, dy, frac
                    floats[b, i, n, 3] = downstream_factor(cr, dx, diameter)
                n += 1
            count[b, i] = n


@njit(cache=True)
def _wake_farms(farms, lo, hi, s, inflow, wc, rotor, pairs):  # pragma: no cover - compiled
    """One wake tick of the farms ``farms[lo:hi]``: ``s`` the :class:`WakeArrays`, ``inflow`` the
    :class:`WakeInflow`, ``wc`` the :class:`WakeConstants`, ``rotor`` the :class:`RotorPoints`,
    ``pairs`` the tables of :func:`find_pairs`; the arrays and block rows are taken once as locals.
    A farm whose direction is fixed reads its pairs from the tables (testing every ordered pair of
    rotors each tick cost 16 % of the tick at 1024 farms of 9); a turning farm (``count`` -1) tests
    them along the direction at emission."""
    k, control_dt, wake_dt, advection = wc.steps_per_wake_tick, wc.control_dt_s, wc.wake_dt_s, wc.advection_factor
    overlap_threshold, diameter, gain, sample_dt = wc.overlap_threshold_m_s, wc.diameter_m, wc.wake_turbulence_gain, wc.sample_dt_s
    mc, cr, model_id = wc.models, wc.crespo, wc.model_id
    hist, head, ctl, wake, time_s = s.hist, s.head, s.ctl, s.wake, s.time_s
    xy, speed, ti0, turning = inflow.turbine_xy_m, inflow.wind_speed_m_s, inflow.turbulence_intensity, inflow.turning
    dir_t, dir_d = inflow.direction_times_s, inflow.direction_deg
    xi, fluct, fluct_lane, fluct_offset = inflow.wake_xi, inflow.fluct, inflow.fluct_lane, inflow.fluct_offset_s
    points, members, starts = rotor.points, rotor.members, rotor.starts
    pair_count, pair_ints, pair_floats = pairs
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
        terms = farm_cutoff_terms(model_id, mc, ambient_ti, diameter)  # per farm, not per pair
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
            listed = pair_count[b, i]
            for q in range(listed if listed >= 0 else nt):
                if listed >= 0:
                    j, whole = pair_ints[b, i, q, 0], pair_ints[b, i, q, 1]
                    dx, dy, frac, distance_factor = (pair_floats[b, i, q, 0], pair_floats[b, i, q, 1],
                                                     pair_floats[b, i, q, 2], pair_floats[b, i, q, 3])
                else:
                    j = q
                    if j == i:
                        continue
                    dx, dy = _pair_offsets(b, j, i, xy, dir_t, dir_d, arrival, ux_now, uy_now, u_adv)
                    if not _interacts(model_id, mc, dx, dy, ambient_ti, terms, diameter):
                        continue
                    whole, frac = _lag(dx, u_adv, wake_dt)
                    distance_factor = downstream_factor(cr, dx, diameter)
                pos = (h - whole) % length
                prev = pos - 1 if pos > 0 else length - 1
                ct_up = (1.0 - frac) * ct_hist[pos, b, j] + frac * ct_hist[prev, b, j]
                ti_up = (1.0 - frac) * ti_hist[pos, b, j] + frac * ti_hist[prev, b, j]
                amplitude, profile = pair_terms(model_id, mc, ct_up, ti_up, dx, diameter)
                overlapped = 0
                for cls in range(n_classes):  # one deficit per class of points at equal r^2
                    lateral = dy + cls_x[cls]
                    r2 = lateral * lateral + cls_z2[cls]
                    d = deficit(model_id, amplitude, profile, r2)
                    if d > threshold:
                        overlapped += cls_size[cls]
                    sumsq[cls] += d * d
                ti_add = (overlapped * (1.0 / npts)) * added_turbulence_factored(cr, ct_up, ambient_factor, distance_factor)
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
        # the rotor wind at the next tick, and the ramp towards it
        for i in range(nt):
            tick = w_tick[b, i] + k * w_rate[b, i]
            w_tick[b, i] = tick
            v = _rotor_wind_at(fluct, fluct_lane, fluct_offset, xi, b, i, arrival, f_next[b, i], w_sigma[b, i], u,
                               sample_dt)
            w_rate[b, i] = (v - tick) * (1.0 / k)


@njit(cache=True, inline="always")
def _ambient_at(fluct, fluct_lane, fluct_offset, b, i, t, u, sample_dt):  # pragma: no cover - compiled
    """The ambient speed (m/s) at rotor i of farm b at time ``t``: the mean ``u`` plus the advected
    fluctuation (linear between the series' samples, its lane read at the rotor's advection lead). The
    arrays are :class:`WakeInflow`'s, taken out of it once by the caller, not in the rotor loop."""
    n_fl = fluct.shape[2]
    ambient = u
    if n_fl > 0:
        pos = np.minimum(np.maximum((t + fluct_offset[b, i]) / sample_dt, 0.0), n_fl - 1.000001)
        whole = int(pos)
        f = pos - whole
        lane = fluct_lane[b, i] - b * fluct.shape[1]
        ambient = u + (1.0 - f) * fluct[b, lane, whole] + f * fluct[b, lane, whole + 1]
    return ambient


@njit(cache=True, inline="always")
def _rotor_wind_at(fluct, fluct_lane, fluct_offset, xi, b, i, t, factor, sigma, u, sample_dt):  # pragma: no cover
    """Rotor i of farm b's wind at time ``t``: ambient (:func:`_ambient_at`) times the wake ``factor``, plus
    ``sigma`` times its unit wake-turbulence series ``xi`` (linear between samples), at least 1 m/s."""
    v = _ambient_at(fluct, fluct_lane, fluct_offset, b, i, t, u, sample_dt) * factor
    n_xi = xi.shape[0]
    if n_xi > 0:
        pos = np.minimum(t * (1.0 / sample_dt), n_xi - 1.000001)
        whole = int(pos)
        f = pos - whole
        lo = xi[whole, b, i]
        v = v + sigma * (lo + f * (xi[whole + 1, b, i] - lo))
    return np.maximum(v, 1.0)


@njit(cache=True)
def reset_ambient(inflow, time_s, sample_dt, out):  # pragma: no cover - compiled
    """The ambient speed at every rotor at ``time_s`` (B,) into ``out`` (B, N): what a reset settles in."""
    inflow = WakeInflow(*inflow)
    fluct, fluct_lane, fluct_offset, speed = inflow.fluct, inflow.fluct_lane, inflow.fluct_offset_s, inflow.wind_speed_m_s
    for b in range(out.shape[0]):
        for i in range(out.shape[1]):
            out[b, i] = _ambient_at(fluct, fluct_lane, fluct_offset, b, i, time_s[b], speed[b], sample_dt)


@njit(cache=True)
def reset_tick_wind(inflow, wake, time_s, k, control_dt, sample_dt):  # pragma: no cover - compiled
    """A reset's rotor wind now and the ramp towards the next tick's, into the ``wake`` block: the wind
    at ``time_s`` with the factor ``wind_factor_prev``, then as a tick ramps (:func:`_wake_farms`)."""
    inflow = WakeInflow(*inflow)
    xi, fluct, fluct_lane, fluct_offset = inflow.wake_xi, inflow.fluct, inflow.fluct_lane, inflow.fluct_offset_s
    speed = inflow.wind_speed_m_s
    f_prev, f_next, w_tick, w_rate, w_sigma = wake[_FPREV], wake[_FNEXT], wake[_WTICK], wake[_WRATE], wake[_SIGMA]
    for b in range(w_tick.shape[0]):
        arrival = time_s[b] + k * control_dt
        for i in range(w_tick.shape[1]):
            tick = _rotor_wind_at(fluct, fluct_lane, fluct_offset, xi, b, i, time_s[b], f_prev[b, i], w_sigma[b, i],
                                  speed[b], sample_dt)
            w_tick[b, i] = tick
            v = _rotor_wind_at(fluct, fluct_lane, fluct_offset, xi, b, i, arrival, f_next[b, i], w_sigma[b, i],
                               speed[b], sample_dt)
            w_rate[b, i] = (v - tick) * (1.0 / k)


@njit(cache=True, inline="always")
def _wake_chunk(farms, lo, hi, state, inflow, params, rotor, pairs):  # pragma: no cover - compiled
    """:func:`_wake_farms` of ``farms[lo:hi]`` from plain tuples and the record (made NamedTuples here,
    per chunk: numba's parallel loops cannot take one from outside)."""
    _wake_farms(farms, lo, hi, WakeArrays(*state), WakeInflow(*inflow), unpack(params[0]), RotorPoints(*rotor), pairs)


@njit(cache=True)
def _wake_serial(farms, state, inflow, params, rotor, pairs):  # pragma: no cover - compiled
    """One wake tick of ``farms``: ``state``, ``inflow`` and ``rotor`` the fields of :class:`WakeArrays`,
    :class:`WakeInflow` and :class:`RotorPoints` as plain tuples (numba types a plain tuple in its C
    dispatcher, a NamedTuple in Python), ``params`` the :class:`WakeConstants` as a record, ``pairs``
    the (count, ints, floats) of :func:`find_pairs`."""
    _wake_chunk(farms, 0, farms.size, state, inflow, params, rotor, pairs)


@njit(cache=True, parallel=True)
def _wake_parallel(farms, state, inflow, params, rotor, pairs):  # pragma: no cover - compiled
    """:func:`_wake_serial` in chunks of farms over numba's threads."""
    n_chunks = (farms.size + _CHUNK_FARMS - 1) // _CHUNK_FARMS
    for n in prange(n_chunks):
        lo = n * _CHUNK_FARMS
        _wake_chunk(farms, lo, min(lo + _CHUNK_FARMS, farms.size), state, inflow, params, rotor, pairs)

