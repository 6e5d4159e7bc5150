"""The allocation action compiled: the ``shares`` logits clipped, and their water-filled split, bitwise as
:mod:`.allocation` computes them (``tests/test_allocation.py``, ``tests/test_fused.py``)."""

from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

import numpy as np
from numba import njit

from apc_env.core import records, sums
from apc_env.core.numba_cache import invalidate_stale_cache
from apc_env.core.records import unpack
from apc_env.core.sums import farm_sum

from . import fused
from .fused import SRC_CTL, SRC_FLAGS, Clock, Reference, Shown, set_point_w

invalidate_stale_cache(__file__, [Path(records.__file__), Path(sums.__file__), Path(fused.__file__)], "apc_fused_shares")


class SharesConstants(NamedTuple):
    """:func:`shares_demand`'s constants: the CCL gain and step, rated power, and the demand from which a
    turbine cannot follow (:func:`~.allocation.cannot_follow`)."""

    gain: float
    dt_s: float
    rated_w: float
    blocked_w: float



@njit(cache=True)
def clip_logits(action, bound, out):  # pragma: no cover
    """The ``shares`` logits (B, N) clipped to [-bound, bound] into ``out`` (float64), as
    :func:`~.allocation.share_weights` clips them (numpy's maximum, then minimum). False, at the
    first NaN or inf. The caller takes their exponentials with :func:`apc_env.core.ufuncs.exp`, as the
    numpy path does (the C library's exp on every CPU)."""
    lo, hi = -bound, bound
    for b in range(action.shape[0]):
        for i in range(action.shape[1]):
            x = np.float64(action[b, i])
            if not np.isfinite(x):
                return False
            x = x if x >= lo else lo
            out[b, i] = x if x <= hi else hi
    return True


@njit(cache=True, inline="always")
def _read_shown(shown, sources, b, out) -> None:
    """Farm b's measurements of ``sources`` (K, 2) into ``out`` (K, N), as the observation reads them from
    the :class:`Shown` ``shown``: a ``ctl`` row, a flag (0 or 1) or the SCADA's sample."""
    ctl, flags, meas, slots = shown.ctl, shown.flags, shown.meas, shown.slots
    n = out.shape[1]
    for k in range(sources.shape[0]):
        src, row = sources[k, 0], sources[k, 1]
        if src == SRC_CTL:
            for i in range(n):
                out[k, i] = ctl[row, b, i]
        elif src == SRC_FLAGS:
            for i in range(n):
                out[k, i] = 1.0 if flags[row, b, i] else 0.0
        else:
            slot = slots[b]
            for i in range(n):
                out[k, i] = meas[slot, row, b, i]


SHARES_SOURCES = ("available_power_w", "saturated", "power_demand_w", "in_service")
"""The measurements :func:`shares_demand` reads, in the order of its ``sources``."""


@njit(cache=True)
def shares_demand(exp_logits, shown, sources, clock, reference_now, farm_power_w, ref, params, ccl, u_p, u_next,
                  out):  # pragma: no cover
    """The ``shares`` demands (W) of every farm into ``out`` (B, N), bitwise as
    :meth:`~.episodes.EpisodeBatch.shares_demand` computes them with :mod:`.allocation`.

    ``exp_logits`` (B, N): exp of the clipped logits; ``shown``, ``clock``, ``ref``: the fields of
    :class:`Shown`, :class:`Clock` and :class:`Reference`; ``params`` the :class:`SharesConstants`
    record; ``sources`` (:data:`SHARES_SOURCES`): where
    the observation's estimated available power, saturation flag, applied demand and in-service
    flag are read (the state's blocks or the SCADA's ring). The farm total is the next
    set point (:func:`set_point_w`), plus, with ``ccl``, N u_P, u_P = ``u_p`` advanced by the CCL
    law into ``u_next`` (B,); the split is :func:`~.allocation.water_fill`'s, farm by farm (numpy's
    passes over the batch change nothing in a farm that has converged), its sums in numpy's
    pairwise order (:func:`farm_sum`).
    """
    k = unpack(params[0])
    sh, r, c = Shown(*shown), Reference(*ref), Clock(*clock)
    steps, signal_start_step, n_steps = c.steps, c.signal_start_step, c.n_steps
    n = exp_logits.shape[1]
    w, cap, share, demand, work = np.empty(n), np.empty(n), np.empty(n), np.empty(n), np.empty(n)
    on, free, over = np.empty(n, np.bool_), np.empty(n, np.bool_), np.empty(n, np.bool_)
    seen = np.empty((sources.shape[0], n))
    for b in range(exp_logits.shape[0]):
        _read_shown(sh, sources, b, seen)
        for i in range(n):
            on[i] = seen[3, i] > 0.5
        s = steps[b] + 1
        total = set_point_w(r, b, s if s < n_steps[b] else n_steps[b])
        if ccl:
            u = _ccl_step(k, seen, on, reference_now[b] - farm_power_w[b], u_p[b], steps[b] >= signal_start_step[b])
            u_next[b] = u
            total = total + n * u
        for i in range(n):
            w[i] = exp_logits[b, i] if on[i] else 0.0
            avail = seen[0, i]
            avail = avail if avail >= 0.0 else 0.0
            avail = avail if avail <= k.rated_w else k.rated_w
            cap[i] = avail if on[i] else 0.0
            free[i] = w[i] > 0.0
            demand[i] = 0.0
        _water_fill(w, cap, free, total if total >= 0.0 else 0.0, (share, demand, work, over))
        for i in range(n):
            out[b, i] = demand[i] if demand[i] <= k.rated_w else k.rated_w


@njit(cache=True, inline="always")
def _ccl_step(k, seen, on, error_w, u_p, started):  # pragma: no cover
    """The CCL integrator u_P of one farm after this step (:func:`~.allocation.ccl_update`): no raise while
    every turbine is blocked (:func:`~.allocation.cannot_follow`), held before the signal starts."""
    all_blocked = True
    for i in range(on.size):
        if not (seen[1, i] > 0.5 or seen[2, i] >= k.blocked_w or not on[i]):
            all_blocked = False
    step = k.gain * error_w * k.dt_s
    if all_blocked and step > 0:
        step = 0.0
    return u_p + step if started else u_p


@njit(cache=True, inline="always")
def _water_fill(w, cap, free, remaining, scratch):  # pragma: no cover
    """:func:`~.allocation.water_fill` of one farm: ``remaining`` (W) split by the weights ``w`` under the caps
    ``cap``, into ``demand`` (``scratch``: share, demand, work, over; ``free`` is overwritten)."""
    share, demand, work, over = scratch
    n = w.size
    for _ in range(n + 1):
        for i in range(n):
            work[i] = w[i] if free[i] else 0.0
        weight_sum = farm_sum(work, n)
        level = remaining / (weight_sum if weight_sum > 0.0 else 1.0)
        any_over = False
        for i in range(n):
            share[i] = w[i] * level
            over[i] = free[i] and share[i] > cap[i]
            any_over = any_over or over[i]
        if not any_over:
            break
        for i in range(n):
            work[i] = cap[i] if over[i] else 0.0
        remaining = remaining - farm_sum(work, n)
        for i in range(n):
            if over[i]:
                demand[i] = cap[i]
                free[i] = False
    any_free = False
    for i in range(n):
        if free[i]:
            demand[i] = share[i]
            any_free = True
    if not any_free and remaining > 0.0:  # every turbine capped: the rest by the weights
        for i in range(n):
            work[i] = w[i]
        weight_sum = farm_sum(work, n)
        per_weight = remaining / (weight_sum if weight_sum > 0.0 else 1.0)
        for i in range(n):
            demand[i] = demand[i] + w[i] * per_weight
