"""Steady thrust-power maps of one turbine, from the core's own steady solver.

For a turbine in a uniform wind v asked for a power P, the core's
:meth:`~apc_env.core.FarmModel.steady_operating_point` gives the steady thrust F(v, P)
(the pitch and rotor speed its controllers settle on) and the power it delivers,
min(P, P_greedy(v)). :class:`ThrustMap` tabulates both once on a (v, P) grid, so that a
model-based dispatch can ask: at which power does each turbine reach a common thrust?
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import numpy as np
from numba import njit

from apc_env.core import FarmModel, SimParams
from apc_env.core.numba_cache import invalidate_stale_cache
from apc_env.core import sums
from apc_env.core.sums import row_sum

invalidate_stale_cache(__file__, [Path(__file__), Path(sums.__file__)], "steady_maps")

WIND_GRID_M_S = np.arange(3.0, 25.0 + 1e-9, 0.2)
"""Wind speeds of the table, m/s."""
POWER_POINTS = 81
"""Demanded powers of the table, evenly from 0 to rated."""


THRUST_POINTS = 401
"""Thrusts of the inverse table, evenly from 0 to the largest steady thrust."""


class ThrustMap:
    """F(v, P) on a grid and its inverse P(v, F): the power at which a turbine reaches a thrust.

    Near cut-in, a demand just below greedy overspeeds the rotor at fine pitch and briefly
    raises the thrust above its greedy value; the running maximum over P keeps the map
    monotone, so that equal-thrust shares are unique (a conservative choice: the inverse
    then never asks for more than the power that first reaches the thrust). Above the
    largest steady thrust of a wind (its greedy or rated point) the inverse stays at the
    power delivered there.
    """

    def __init__(self, sim: SimParams | None = None) -> None:
        model = FarmModel(sim or SimParams())
        rated = model.sim.turbine.rated_power_w
        self.rated_power_w = rated
        power = np.linspace(0.0, rated, POWER_POINTS)
        v, p = np.meshgrid(WIND_GRID_M_S, power, indexing="ij")
        op = model.steady_operating_point(v, p)
        thrust = np.maximum.accumulate(op["thrust_n"], axis=1)  # (V, P), non-decreasing in P
        self.thrust_grid_n = np.linspace(0.0, float(thrust.max()), THRUST_POINTS)
        inverse = np.empty((WIND_GRID_M_S.size, THRUST_POINTS))
        for i in range(WIND_GRID_M_S.size):
            top = int(np.argmax(thrust[i]))  # first power at the row's largest thrust
            f, keep = np.unique(thrust[i, : top + 1], return_index=True)
            inverse[i] = np.interp(self.thrust_grid_n, f, power[keep], left=0.0, right=min(power[top], op["power_w"][i, top]))
        self.power_w = inverse  # (V, F)
        # where each row stops rising (beyond the row's largest steady thrust the inverse holds the power
        # delivered there, which can lie below the last point: the row drops there, once)
        falls = np.diff(inverse, axis=1) < 0
        if falls.sum(axis=1).max(initial=0) > 1:  # the split's count assumes it (:func:`_split_kernel`)
            raise RuntimeError("ThrustMap: a row of the inverse table drops more than once")
        self.rise_to = np.where(falls.any(axis=1), np.argmax(falls, axis=1), THRUST_POINTS - 1).astype(np.int64)

    def power_curves(self, wind_m_s: np.ndarray, thrust_points: slice | int = slice(None)) -> np.ndarray:
        """(..., F) steady power over the thrust grid at each wind (linear in v between table rows);
        ``thrust_points`` selects points of the grid (an int: one value per wind, the same bits)."""
        dv = WIND_GRID_M_S[1] - WIND_GRID_M_S[0]
        pv = (np.clip(wind_m_s, WIND_GRID_M_S[0], WIND_GRID_M_S[-1]) - WIND_GRID_M_S[0]) / dv
        iv = np.minimum(pv.astype(np.intp), WIND_GRID_M_S.size - 2)
        a = pv - iv
        if isinstance(thrust_points, slice):
            a = a[..., None]
        return (1.0 - a) * self.power_w[iv, thrust_points] + a * self.power_w[iv + 1, thrust_points]

    def largest_power_w(self, wind_m_s: np.ndarray) -> np.ndarray:
        """(...) the steady power at the largest thrust of each wind (greedy or rated):
        ``power_curves(wind)[..., -1]`` without the other points."""
        return self.power_curves(wind_m_s, -1)


@lru_cache(maxsize=4)
def thrust_map(sim: SimParams | None = None) -> ThrustMap:
    """The map of the default turbine (built once per process, well under a second)."""
    return ThrustMap(sim)


def equal_thrust_split(
    total_w: np.ndarray, wind_m_s: np.ndarray, cap_w: np.ndarray, tmap: ThrustMap, on: np.ndarray | None = None
) -> np.ndarray:
    """(B, N) shares of (B,) farm commands at which the turbines' steady thrusts are equal.

    Each share is capped at ``cap_w`` (the turbine's available power); a capped turbine
    gives what it can and the others share the rest at a common thrust. Every turbine's
    power is linear in thrust between the table's thrust points, so the farm total is too:
    the common thrust is found exactly by locating the command between two thrust points.
    If the command exceeds the sum of the caps, the excess is added evenly to every turbine:
    the available power is an estimate, and the turbines' own controllers then deliver
    what the wind allows (saturating, which is what the compensation loop's anti-windup
    watches). ``on`` (B, N) marks the turbines in service: the others get nothing.

    Computed by a compiled kernel (:func:`_split_kernel`), bitwise equal to the numpy
    reference :func:`equal_thrust_split_numpy` (``tests/test_baselines.py``).
    """
    total = np.asarray(total_w, dtype=np.float64)
    wind, cap = np.asarray(wind_m_s, dtype=np.float64), np.asarray(cap_w, dtype=np.float64)
    on = np.ones(cap.shape, dtype=bool) if on is None else np.asarray(on, dtype=bool)
    out = np.empty(cap.shape)
    _split_kernel(total, wind, cap, on, tmap.power_w, tmap.rise_to, WIND_GRID_M_S[0], WIND_GRID_M_S[-1],
                  WIND_GRID_M_S[1] - WIND_GRID_M_S[0], tmap.rated_power_w, out)
    return out


@njit(cache=True)
def _clip(x: float, lo: float, hi: float) -> float:
    """``np.clip`` of one float, as numpy computes it: max first, then min."""
    x = x if x > lo else lo
    return x if x < hi else hi


@njit(cache=True)
def _farm_power(table_w, rows, weights, caps, n_turbines, f):
    """The farm's total of the turbines' capped powers at thrust point ``f``, summed in turbine order."""
    total = 0.0
    for i in range(n_turbines):
        a, row = weights[i], rows[i]
        p = (1.0 - a) * table_w[row, f] + a * table_w[row + 1, f]
        total += p if p <= caps[i] else caps[i]
    return total


@njit(cache=True)
def _split_kernel(total_w, wind_m_s, cap_w, on, table_w, rise_to, wind_lo, wind_hi, wind_step, rated_w, out):
    """:func:`equal_thrust_split_numpy`, farm by farm with scalars, in numpy's order of operations:
    the curves' sum over turbines in turbine order, the shares' sum pairwise (:func:`row_sum`).

    The command's place among the thrust points is the count of points whose farm total (each
    computed as numpy sums it) is below the command. Each table row rises up to ``rise_to``, drops
    there once at most and never falls again (:class:`ThrustMap` checks it), so between the drops of
    the farm's rows (at most two a turbine) the farm's capped total never falls (exactly: rounding
    keeps the order of sums and products of non-negative terms), and the points below the command
    come first in each of those stretches: two reads tell a stretch that is all below or all above,
    and a bisection counts the one that holds the command. The same count as numpy's."""
    n_turbines, n_thrust = cap_w.shape[1], table_w.shape[1]
    rows = np.empty(n_turbines, np.int64)
    weights = np.empty(n_turbines)
    caps = np.empty(n_turbines)
    share = np.empty(n_turbines)
    drops = np.empty(2 * n_turbines + 1, np.int64)  # the stretches' ends, ascending, n_thrust last
    for b in range(cap_w.shape[0]):
        n_on = 0
        drops[0] = n_thrust
        n_drops = 1
        for i in range(n_turbines):
            caps[i] = _clip(cap_w[b, i], 0.0, rated_w) if on[b, i] else 0.0
            n_on += 1 if on[b, i] else 0
            pos = (_clip(wind_m_s[b, i], wind_lo, wind_hi) - wind_lo) / wind_step
            row = min(np.int64(pos), table_w.shape[0] - 2)
            rows[i] = row
            weights[i] = pos - row
            for r in (row, row + 1):  # the first point after the row's drop ends a stretch (insertion, unique)
                d = rise_to[r] + 1
                j = 0
                while drops[j] < d:
                    j += 1
                if drops[j] != d:
                    for m in range(n_drops, j, -1):
                        drops[m] = drops[m - 1]
                    drops[j] = d
                    n_drops += 1
        total = total_w[b]
        k = 0
        start = 0
        for j in range(n_drops):  # in each stretch, the points below the command come first
            lo, hi = start, drops[j]
            if _farm_power(table_w, rows, weights, caps, n_turbines, lo) >= total:
                hi = lo  # none (most stretches are all above or all below: two reads each)
            elif _farm_power(table_w, rows, weights, caps, n_turbines, hi - 1) < total:
                lo = hi  # all
            else:
                lo += 1  # the first is below and the last is not
                hi -= 1
            while lo < hi:
                mid = (lo + hi) // 2
                if _farm_power(table_w, rows, weights, caps, n_turbines, mid) < total:
                    lo = mid + 1
                else:
                    hi = mid
            k += lo - start
            start = drops[j]
        k = min(max(k, 1), n_thrust - 1)
        g0 = _farm_power(table_w, rows, weights, caps, n_turbines, k - 1)
        g1 = _farm_power(table_w, rows, weights, caps, n_turbines, k)
        frac = _clip((total - g0) / (g1 - g0) if g1 > g0 else 1.0, 0.0, 1.0)
        for i in range(n_turbines):
            a, row, cap = weights[i], rows[i], caps[i]
            p0 = (1.0 - a) * table_w[row, k - 1] + a * table_w[row + 1, k - 1]
            p0 = p0 if p0 <= cap else cap
            p1 = (1.0 - a) * table_w[row, k] + a * table_w[row + 1, k]
            p1 = p1 if p1 <= cap else cap
            share[i] = p0 + frac * (p1 - p0)
        excess = total - row_sum(share)
        excess = excess if excess >= 0.0 else 0.0
        each = excess / max(n_on, 1)
        for i in range(n_turbines):
            out[b, i] = share[i] + (each if on[b, i] else 0.0)


def equal_thrust_split_numpy(
    total_w: np.ndarray, wind_m_s: np.ndarray, cap_w: np.ndarray, tmap: ThrustMap, on: np.ndarray | None = None
) -> np.ndarray:
    """:func:`equal_thrust_split` in numpy: the readable reference the kernel is held to."""
    on = np.ones(cap_w.shape, dtype=bool) if on is None else on
    cap = np.where(on, np.clip(cap_w, 0.0, tmap.rated_power_w), 0.0)
    curves = np.minimum(tmap.power_curves(wind_m_s), cap[..., None])  # (B, N, F)
    farm = curves.sum(axis=1)  # (B, F), non-decreasing in thrust
    k = np.clip((farm < total_w[:, None]).sum(axis=1), 1, farm.shape[1] - 1)  # first point at or above the command
    g0 = np.take_along_axis(farm, (k - 1)[:, None], axis=1)[:, 0]
    g1 = np.take_along_axis(farm, k[:, None], axis=1)[:, 0]
    frac = np.clip(np.where(g1 > g0, (total_w - g0) / np.where(g1 > g0, g1 - g0, 1.0), 1.0), 0.0, 1.0)
    idx = np.broadcast_to((k - 1)[:, None, None], curves.shape[:2] + (1,))
    p0 = np.take_along_axis(curves, idx, axis=2)[..., 0]
    p1 = np.take_along_axis(curves, idx + 1, axis=2)[..., 0]
    share = p0 + frac[:, None] * (p1 - p0)
    excess = np.maximum(total_w - share.sum(axis=1), 0.0)
    return share + np.where(on, (excess / np.maximum(on.sum(axis=1), 1))[:, None], 0.0)
