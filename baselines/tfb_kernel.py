"""``teq_tfb``'s thrust feedback as one compiled kernel over the batch, bitwise equal to its numpy reference.

:meth:`baselines.teq_tfb.TeqTFBPolicy.dispatch_numpy` is the readable reference: the echo
delay (:class:`~baselines.teq_tfb.EchoDelay`), the lead-compensated zero-sum move
(:func:`~baselines.teq_tfb.zero_sum`), dF/dP (:class:`~baselines.teq_tfb.ThrustSlopeMap`) and
the rate band (:func:`~baselines.teq_tfb.within_band`) as some sixty small numpy operations per
step. Each costs a few microseconds whatever the batch, so at a leaderboard's 70 farms the
policy cost about three times a ``uniform`` step. :func:`feedback` does the same farm by farm
with scalars, in numpy's order of operations (row sums pairwise, :func:`apc_env.core.sums.row_sum`;
``np.clip`` as max then min), so its demands and state equal the reference's to the bit
(``tests/test_baselines.py``). The compensation loop and the equal-thrust split stay where they
are (the split is compiled already).
"""

from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

import numpy as np
from numba import njit

from apc_env.core import sums
from apc_env.core.numba_cache import invalidate_stale_cache
from apc_env.envs.allocation import SATURATED_DEMAND
from apc_env.core.sums import row_sum

from . import steady_maps
from .steady_maps import _clip  # np.clip of one float, as numpy computes it

invalidate_stale_cache(__file__, [Path(__file__), Path(sums.__file__), Path(steady_maps.__file__)], "tfb_kernel")

__all__ = ["FeedbackInputs", "FeedbackParams", "feedback"]


class FeedbackParams(NamedTuple):
    """The policy's constants (its tuned attributes, the lead's coefficients, the slope map's grid)."""

    rated_power_w: float
    control_dt_s: float
    loop_gain: float
    lead_b0: float
    lead_b1: float
    lead_a1: float
    cap_fraction: float
    headroom_w: float
    min_slope_n_per_w: float
    delay_margin_s: float
    echo_tolerance_w: float
    wind_grid_m_s: np.ndarray
    power_grid_w: np.ndarray
    slope_n_per_w: np.ndarray


class FeedbackInputs(NamedTuple):
    """One step's inputs, (B, N) unless said: the measurements the feedback reads, the split and the
    compensation loop's outputs, and the previous state (B, S) in ``TeqTFBPolicy.slices``' layout."""

    share_w: np.ndarray
    power_model_w: np.ndarray
    u_p_w: np.ndarray
    """(B,) the compensation loop's integrator."""
    band_w: np.ndarray
    """rate_fraction x the one-step power change the torque rate limit allows."""
    thrust_n: np.ndarray
    available_power_w: np.ndarray
    wind_speed_est_m_s: np.ndarray
    power_demand_w: np.ndarray
    saturated: np.ndarray
    in_service: np.ndarray
    signal_started: np.ndarray
    """(B,)"""
    state: np.ndarray


@njit(cache=True)
def _slope(p, wind_m_s, power_w):
    """:meth:`ThrustSlopeMap.at` of one (wind, power)."""
    grid, pgrid, s = p.wind_grid_m_s, p.power_grid_w, p.slope_n_per_w
    pv = (_clip(wind_m_s, grid[0], grid[-1]) - grid[0]) / (grid[1] - grid[0])
    iv = min(np.int64(pv), grid.size - 2)
    a = pv - iv
    pp = _clip(power_w, 0.0, p.rated_power_w) / (pgrid[1] - pgrid[0])
    ip = min(np.int64(pp), pgrid.size - 2)
    b = pp - ip
    return ((1 - a) * (1 - b) * s[iv, ip] + a * (1 - b) * s[iv + 1, ip]
            + (1 - a) * b * s[iv, ip + 1] + a * b * s[iv + 1, ip + 1])


@njit(cache=True)
def _echo_delay(x, b, n, window, tolerance, step, previous):
    """:meth:`EchoDelay.update` of farm b."""
    st, pdw, on = x.state, x.power_demand_w, x.in_service
    n_on = 0
    for i in range(n):
        n_on += 1 if on[b, i] else 0
    best, top, runner_up = 0, -1, -1
    for lag in range(window):
        count = 0
        if lag <= step - 1:
            base = 4 + 5 * n + lag * n
            for i in range(n):
                count += 1 if (abs(st[b, base + i] - pdw[b, i]) < tolerance and on[b, i]) else 0
        if count > top:  # argmax: the first of the largest counts
            runner_up = max(runner_up, top)
            best, top = lag, count
        else:
            runner_up = max(runner_up, count)
    enough = top >= max(1.0, 0.5 * n_on)
    if enough and runner_up < 0.5 * top:
        return np.int64(best)
    if not enough and step >= window + 1:
        return np.int64(window)
    return previous


@njit(cache=True)
def _zero_sum(m, low, high, n, tmp):
    """:func:`zero_sum` of one farm's moves, in place (``m`` holds the moves, then the result; ``tmp`` work
    space of ``n``)."""
    for i in range(n):
        m[i] = _clip(m[i], low[i], high[i])
    for i in range(n):
        tmp[i] = m[i] if m[i] > 0 else 0.0
    up = row_sum(tmp)
    for i in range(n):
        tmp[i] = m[i] if m[i] < 0 else 0.0
    down = -row_sum(tmp)
    both = min(up, down)
    f_up = both / up if up > 0 else 0.0
    f_down = both / down if down > 0 else 0.0
    for i in range(n):
        m[i] = m[i] * f_up if m[i] > 0 else m[i] * f_down


@njit(cache=True)
def _within_band(d, low, high, movable, n, clipped, up, down, tmp):
    """:func:`within_band` of one farm, in place (``d`` holds the demands, then the result; ``clipped``,
    ``up``, ``down``, ``tmp`` work space of ``n``, allocated once per call of :func:`feedback`, not per farm)."""
    for i in range(n):
        clipped[i] = _clip(d[i], low[i], high[i])
        tmp[i] = d[i] - clipped[i]
        up[i] = high[i] - clipped[i] if movable[i] else 0.0
        down[i] = clipped[i] - low[i] if movable[i] else 0.0
    deficit = row_sum(tmp)
    s_up, s_down = row_sum(up), row_sum(down)
    f_up = min(deficit / (s_up if s_up > 0 else 1.0), 1.0)
    f_down = min(-deficit / (s_down if s_down > 0 else 1.0), 1.0)
    for i in range(n):
        d[i] = clipped[i] + (up[i] * f_up if deficit > 0 else (-(down[i] * f_down) if deficit < 0 else 0.0))


@njit(cache=True)
def feedback(p, x, window, demand_w, next_state):
    """The demands (B, N) and the next state (B, S) of ``TeqTFBPolicy.dispatch_numpy``, written into
    ``demand_w`` and ``next_state``; ``window`` is the echo's history length in steps."""
    st = x.state
    n_farms, n = x.share_w.shape
    free, acting, movable = np.empty(n, np.bool_), np.empty(n, np.bool_), np.empty(n, np.bool_)
    tmp, error, lead, cap, headroom = np.empty(n), np.empty(n), np.empty(n), np.empty(n), np.empty(n)
    move, low, high, target, band = np.empty(n), np.empty(n), np.empty(n), np.empty(n), np.empty(n)
    clipped, up, down = np.empty(n), np.empty(n), np.empty(n)
    o_int, o_app, o_err, o_lead, o_hist = 4 + n, 4 + 2 * n, 4 + 3 * n, 4 + 4 * n, 4 + 5 * n
    for b in range(n_farms):
        fresh = st[b, 1] == 0.0
        step = np.int64(st[b, 2])
        delay = _echo_delay(x, b, n, window, p.echo_tolerance_w, step, np.int64(st[b, 3]))
        n_free = 0
        for i in range(n):
            on = x.in_service[b, i]
            free[i] = not (x.saturated[b, i] or x.power_demand_w[b, i] >= p.rated_power_w * SATURATED_DEMAND or not on)
            n_free += 1 if free[i] else 0
            tmp[i] = x.thrust_n[b, i] * (1.0 if free[i] else 0.0)
        mean = row_sum(tmp) / max(n_free, 1)
        kappa = p.loop_gain * max(1.0 - (delay * p.control_dt_s) / p.delay_margin_s, 0.0)
        enabled = x.signal_started[b] and kappa > 0.0
        for i in range(n):
            share = x.share_w[b, i]
            error[i] = mean - x.thrust_n[b, i]
            prev_error = error[i] if fresh else st[b, o_err + i]
            prev_lead = error[i] if fresh else st[b, o_lead + i]
            lead[i] = p.lead_b0 * error[i] + p.lead_b1 * prev_error - p.lead_a1 * prev_lead
            cap[i] = max(p.cap_fraction * x.available_power_w[b, i], 0.0)
            headroom[i] = max(cap[i] - share, 0.0)
            slope = _slope(p, x.wind_speed_est_m_s[b, i], share)
            floor = max(slope, p.min_slope_n_per_w)
            gain = kappa * slope / (floor * floor)
            if p.headroom_w > 0.0:
                gain = gain * min(headroom[i] / p.headroom_w, 1.0)
            acting[i] = free[i] and enabled
            move[i] = gain * lead[i] if acting[i] else 0.0
            low[i] = -share if acting[i] else 0.0
            high[i] = headroom[i] if acting[i] else 0.0
        _zero_sum(move, low, high, n, tmp)
        for i in range(n):
            on = x.in_service[b, i]
            share = x.share_w[b, i]
            target[i] = share + move[i]
            r = x.band_w[b, i]
            model = target[i] if fresh else x.power_model_w[b, i]
            low[i] = max(model - r, 0.0) if on else 0.0
            high[i] = max(min(model + r, max(cap[i], share)), low[i]) if on else 0.0
            band[i] = target[i] if on else 0.0
            movable[i] = on and free[i]
        _within_band(band, low, high, movable, n, clipped, up, down, tmp)
        next_state[b, 0] = x.u_p_w[b]
        next_state[b, 1] = 1.0
        next_state[b, 2] = step + 1
        next_state[b, 3] = delay
        for j in range((window - 1) * n - 1, -1, -1):  # the history shifted by one step, newest first
            next_state[b, o_hist + n + j] = st[b, o_hist + j]
        for i in range(n):
            d = band[i] if (enabled and x.in_service[b, i]) else target[i]
            applied = _clip(d, 0.0, p.rated_power_w)
            demand_w[b, i] = d
            next_state[b, 4 + i] = applied if fresh else x.power_model_w[b, i]
            next_state[b, o_int + i] = _clip(target[i], 0.0, p.rated_power_w)
            next_state[b, o_app + i] = applied
            next_state[b, o_err + i] = error[i]
            next_state[b, o_lead + i] = lead[i]
            next_state[b, o_hist + i] = applied
