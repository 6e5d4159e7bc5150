"""Compiled adapters: after each core step, the reward, the set points and the observation in one pass.

:class:`~apc_env.envs.episodes.EpisodeBatch` keeps its numpy methods as the readable
reference; with the compiled core (``SimParams.backend = "numba"``) it calls these kernels
instead, which loop over farms and turbines with scalars and write into arrays given to
them. They reproduce the numpy path **bitwise**, which ``tests/test_fused.py`` asserts on
every output: the same operations in the same order, numpy's pairwise summation for the
sums over turbines (:func:`pairwise_sum`), divisions where numpy divides, and the
constants computed once in Python, as the numpy path computes them. No ``fastmath``.

Why: at one farm the numpy adapters cost about 30 numpy calls a step (twice the core's
time); at many farms they make a dozen passes over (B, N) temporaries.
"""

from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

import numpy as np
from numba import njit, prange

from apc_env.core import records, slabs
from apc_env.core.numba_cache import invalidate_stale_cache
from apc_env.core.records import unpack
from apc_env.core.slabs import slab_bounds, slab_count

invalidate_stale_cache(__file__, [Path(slabs.__file__), Path(records.__file__)], "apc_fused")  # inlined there

SRC_CTL, SRC_FLAGS, SRC_MEAS = 0, 1, 2
"""Where a per-turbine observation feature is read: a row of the state's ``ctl`` block, of its
boolean ``flags`` block, or of the SCADA measurements (delayed and noisy)."""
N_REWARD_TERMS = 5


class RewardPlan(NamedTuple):
    """The ``ctl`` rows the reward reads and its constants, computed once as the numpy path computes them
    (handed to the kernels as a record, :func:`~apc_env.core.records.as_record`)."""

    power_row: int
    thrust_row: int
    pitch_row: int
    err_pct_per_w: float
    gate_coef: float
    gate_limit_pct: float
    spread_coef: float
    rate_coef: float
    pitch_coef: float
    kn_per_n_per_s: float
    per_s: float
    deg_per_rad: float


class SharesConstants(NamedTuple):
    """:func:`shares_demand`'s constants: the CCL gain and step, rated power, and the demand from which a
    turbine cannot follow (:func:`~.allocation.cannot_follow`)."""

    gain: float
    dt_s: float
    rated_w: float
    blocked_w: float


class Reference(NamedTuple):
    """A :class:`~.episodes.ReferenceTable`'s arrays, as :func:`set_point_w` reads them."""

    table_w: np.ndarray  # (B, S) each farm's set points
    start_s: np.ndarray  # (B,) the signal's start
    initial_w: np.ndarray  # (B,) the set point before it
    params: np.ndarray  # (B, 4) each farm's (dt, 1 / table dt, size, hold)


class Clock(NamedTuple):
    """Each farm's place in its episode."""

    steps: np.ndarray  # (B,) control steps since the reset (the step kernels advance it)
    signal_start_step: np.ndarray  # (B,)
    n_steps: np.ndarray  # (B,) the episode's length
    per_step: np.ndarray  # (B,) 1 / n_steps


class Shown(NamedTuple):
    """Where the measurements a policy sees are read: the state's blocks, or the SCADA's ring."""

    ctl: np.ndarray
    flags: np.ndarray
    meas: np.ndarray  # (R, K, B, N) the SCADA ring (a dummy without SCADA)
    slots: np.ndarray  # (B,) farm b's sample in ``meas[slots[b]]``


class ObservationPlan(NamedTuple):
    """Where each observation feature comes from and how it is scaled."""

    sources: np.ndarray  # (K, 2) each per-turbine feature's block (``SRC_*``) and row
    inv_scale: np.ndarray  # (D,) obs = value * inv_scale
    lags: np.ndarray  # the reference lags (0, 1, 10, 50, -1: now, three lags, next)
    n_farm: int  # farm features: 8 (v0) or 9 (v1)


class StepOut(NamedTuple):
    """What :func:`after_step` writes: this step's thrust and pitch (the next step's previous ones),
    the farm power, set point, reward and its terms (5, B)."""

    prev_thrust: np.ndarray
    prev_pitch: np.ndarray
    next_thrust: np.ndarray
    next_pitch: np.ndarray
    farm_power_w: np.ndarray
    farm_reference_w: np.ndarray
    reward: np.ndarray
    terms: np.ndarray


MAX_FARM_TURBINES = 128
"""The largest farm the compiled adapters take (numpy sums a row of at most 128 values in one
leaf of its pairwise tree, which :func:`farm_sum` inlines); a bigger farm's batch uses the
numpy adapters."""


@njit(cache=True, inline="always")
def _leaf_sum(a: np.ndarray, lo: int, n: int) -> float:
    """numpy's pairwise sum of ``a[lo:lo + n]`` for n <= 128: a plain loop below 8 items, else
    eight accumulators combined as a tree, then the remainder."""
    if n < 8:
        res = -0.0
        for i in range(n):
            res += a[lo + i]
        return res
    r0, r1, r2, r3 = a[lo], a[lo + 1], a[lo + 2], a[lo + 3]
    r4, r5, r6, r7 = a[lo + 4], a[lo + 5], a[lo + 6], a[lo + 7]
    i = 8
    whole = n - n % 8
    while i < whole:
        r0 += a[lo + i]
        r1 += a[lo + i + 1]
        r2 += a[lo + i + 2]
        r3 += a[lo + i + 3]
        r4 += a[lo + i + 4]
        r5 += a[lo + i + 5]
        r6 += a[lo + i + 6]
        r7 += a[lo + i + 7]
        i += 8
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < n:
        res += a[lo + i]
        i += 1
    return res


@njit(cache=True)
def _left_size(n: int) -> int:
    """The size of the left half numpy splits n > 128 items into: half, rounded down to a multiple of 8."""
    half = n // 2
    return half - half % 8


@njit(cache=True)
def pairwise_sum(a: np.ndarray, lo: int, n: int) -> float:
    """``a[lo:lo + n]`` summed as numpy's ``add.reduce`` sums a contiguous row, to the bit.

    numpy splits a row of more than 128 items into two halves recursively and adds the two
    sums; this walks the same tree with an explicit stack (numba cannot cache a recursive
    function), so farms of any size sum as numpy sums them.
    """
    if n <= 128:
        return _leaf_sum(a, lo, n)
    frame_lo = np.empty(64, np.int64)
    frame_n = np.empty(64, np.int64)
    left_sum = np.empty(64)
    in_right = np.zeros(64, np.bool_)
    top = 0
    frame_lo[0], frame_n[0] = lo, n
    while True:
        # descend along left halves until a leaf: its sum is the left sum of the frame on top
        cur_lo, cur_n = frame_lo[top], frame_n[top]
        while _left_size(cur_n) > 128:
            cur_n = _left_size(cur_n)
            top += 1
            frame_lo[top], frame_n[top], in_right[top] = cur_lo, cur_n, False
        value = _leaf_sum(a, cur_lo, _left_size(cur_n))
        # ascend: a left sum starts its right half; a right sum completes its frame
        while True:
            if in_right[top]:
                value = left_sum[top] + value
            else:
                left_sum[top], in_right[top] = value, True
                half = _left_size(frame_n[top])
                right_lo, right_n = frame_lo[top] + half, frame_n[top] - half
                if right_n > 128:
                    top += 1
                    frame_lo[top], frame_n[top], in_right[top] = right_lo, right_n, False
                    break
                value = left_sum[top] + _leaf_sum(a, right_lo, right_n)
            if top == 0:
                return value
            top -= 1


@njit(cache=True, inline="always")
def farm_sum(a: np.ndarray, n: int) -> float:
    """``np.add.reduce`` of a farm's row ``a[:n]``, n <= :data:`MAX_FARM_TURBINES`: the identity 0.0
    plus the one leaf, all inlined into the caller. No call and no branch to the general
    :func:`pairwise_sum` in the caller's body: with one there (as in :func:`row_sum`), the
    reward kernel's five sums per farm cost 2.6 x as much (92 against 35 us over 1024 farms,
    alternated in one process)."""
    return 0.0 + _leaf_sum(a, 0, n)


@njit(cache=True, inline="always")
def row_sum(a: np.ndarray) -> float:
    """``np.add.reduce`` of a 1-D row: the identity 0.0 plus the pairwise sum.

    Inlined into its callers, with the leaf of a farm's row (n <= 128) called directly: a
    call per sum costs more than the nine additions of a 3 x 3 farm.
    """
    n = a.size
    if n <= 128:
        return 0.0 + _leaf_sum(a, 0, n)
    return 0.0 + pairwise_sum(a, 0, n)


@njit(cache=True)
def set_point_w(ref, b, step) -> float:
    """Farm b's set point at control step ``step`` (:meth:`ReferenceTable.at`, one value) of the
    :class:`Reference` ``ref``."""
    table_w, start_s, initial_w, ref_params = ref.table_w, ref.start_s, ref.initial_w, ref.params
    dt_s, inv_table_dt, size, hold = ref_params[b, 0], ref_params[b, 1], np.int64(ref_params[b, 2]), ref_params[b, 3] != 0.0
    rel = step * dt_s - start_s[b]
    pos = (rel if rel >= 0.0 else 0.0) * inv_table_dt
    if hold:
        i = np.int64(np.floor(pos + 1e-9))
        if i > size - 1:
            i = size - 1
        value = table_w[b, i]
    else:
        i = np.int64(pos)
        if i > size - 2:
            i = size - 2
        f = pos - i
        lo = table_w[b, i]
        value = lo + f * (table_w[b, i + 1] - lo)
    return initial_w[b] if rel < -1e-9 else value


@njit(cache=True)
def _after_step_farms(b0, b1, ctl, clock, ref, plan, out):
    """:func:`after_step` for farms ``b0 .. b1 - 1``."""
    p_row, f_row, th_row = plan.power_row, plan.thrust_row, plan.pitch_row
    err_pct_per_w, gate_coef, gate_limit = plan.err_pct_per_w, plan.gate_coef, plan.gate_limit_pct
    spread_coef, rate_coef, pitch_coef = plan.spread_coef, plan.rate_coef, plan.pitch_coef
    kn_per_n_per_s, per_s, deg_per_rad = plan.kn_per_n_per_s, plan.per_s, plan.deg_per_rad
    steps, prev_thrust, prev_pitch, next_thrust, next_pitch = clock.steps, out.prev_thrust, out.prev_pitch, out.next_thrust, out.next_pitch
    farm_power_w, farm_reference_w, reward, terms = out.farm_power_w, out.farm_reference_w, out.reward, out.terms
    n = ctl.shape[2]
    work = np.empty(n)
    # a farm's rows are copied into these, not sliced: a view per farm costs more than its sums
    thrust, pitch = np.empty(n), np.empty(n)
    for b in range(b0, b1):
        steps[b] += 1
        for i in range(n):
            work[i] = ctl[p_row, b, i]
            thrust[i] = ctl[f_row, b, i]
            pitch[i] = ctl[th_row, b, i]
        power = farm_sum(work, n)
        set_point = set_point_w(ref, b, steps[b])
        err_pct = abs(set_point - power) * err_pct_per_w
        mean = farm_sum(thrust, n) / n
        for i in range(n):
            d = thrust[i] - mean
            work[i] = d * d
        spread_kn = np.sqrt(farm_sum(work, n) / n) * 1e-3
        for i in range(n):
            work[i] = abs(thrust[i] - prev_thrust[b, i])
        rate_kn_s = farm_sum(work, n) / n * kn_per_n_per_s
        for i in range(n):
            work[i] = abs(pitch[i] * deg_per_rad - prev_pitch[b, i] * deg_per_rad)
        pitch_rate = farm_sum(work, n) / n * per_s
        over = err_pct - gate_limit
        t_track = -err_pct
        t_gate = gate_coef * (over if over >= 0.0 else 0.0)
        t_spread = spread_coef * spread_kn
        t_rate = rate_coef * rate_kn_s
        t_pitch = pitch_coef * pitch_rate
        terms[0, b], terms[1, b], terms[2, b], terms[3, b], terms[4, b] = t_track, t_gate, t_spread, t_rate, t_pitch
        reward[b] = ((((0.0 + t_track) + t_gate) + t_spread) + t_rate) + t_pitch
        for i in range(n):
            next_thrust[b, i] = thrust[i]
            next_pitch[b, i] = pitch[i]
        farm_power_w[b] = power
        farm_reference_w[b] = set_point


@njit(cache=True)
def _observation_farms(b0, b1, shown, clock, ref, plan, farm_power_w, out):
    """:func:`observation` for farms ``b0 .. b1 - 1``."""
    ctl, flags, meas, slots = shown.ctl, shown.flags, shown.meas, shown.slots
    sources, inv_scale, lags, n_farm = plan.sources, plan.inv_scale, plan.lags, plan.n_farm
    steps, signal_start_step, n_steps, per_step = clock.steps, clock.signal_start_step, clock.n_steps, clock.per_step
    n = ctl.shape[2]
    n_feat = sources.shape[0]
    refs = np.empty(lags.size)
    farm = np.empty(9)
    for k in range(n_feat):  # feature by feature: each inner loop reads one contiguous row per farm
        src, row = sources[k, 0], sources[k, 1]
        base = k * n
        if src == SRC_CTL:
            block = ctl[row]
            for b in range(b0, b1):
                for i in range(n):
                    out[b, base + i] = np.float32(block[b, i] * inv_scale[base + i])
        elif src == SRC_FLAGS:
            bits = flags[row]
            for b in range(b0, b1):
                for i in range(n):
                    out[b, base + i] = np.float32((1.0 if bits[b, i] else 0.0) * inv_scale[base + i])
        else:
            for b in range(b0, b1):
                slot = slots[b]
                for i in range(n):
                    out[b, base + i] = np.float32(meas[slot, row, b, i] * inv_scale[base + i])
    for b in range(b0, b1):
        last = n_steps[b]
        for j in range(lags.size):
            s = steps[b] - lags[j]
            s = 0 if s < 0 else (last if s > last else s)
            refs[j] = set_point_w(ref, b, s)
        farm[0] = refs[0]
        farm[1] = farm_power_w[b]
        farm[2] = refs[0] - farm_power_w[b]
        farm[3], farm[4], farm[5] = refs[1], refs[2], refs[3]
        farm[6] = steps[b] * per_step[b]
        farm[7] = 1.0 if steps[b] >= signal_start_step[b] else 0.0
        farm[8] = refs[4]
        off = n_feat * n
        for j in range(n_farm):
            out[b, off + j] = np.float32(farm[j] * inv_scale[off + j])


@njit(cache=True)
def actions_to_demand(action, half_rated_w, out):  # pragma: no cover
    """The power demands (W) of actions (B, N) into ``out``, as :func:`~.observation.action_to_demand`
    computes them: (min(max(a, -1), 1) + 1) * (P_rated / 2). False, at the first NaN or inf."""
    for b in range(action.shape[0]):
        for i in range(action.shape[1]):
            x = np.float64(action[b, i])
            if not np.isfinite(x):
                return False
            out[b, i] = (min(max(x, -1.0), 1.0) + 1.0) * half_rated_w
    return True


@njit(cache=True)
def scada_sample(ctl, flags, sources, noise_rows, noise, eps, used, out):  # pragma: no cover
    """One SCADA sample of every farm into ``out`` (K, B, N) (:meth:`~.episodes.Scada.push_compiled`).

    ``sources`` (K, 2): each measurement's block (``SRC_CTL`` or ``SRC_FLAGS``) and row;
    ``noise_rows`` (K,): its row of the noise buffer ``eps`` (B, block, R, N), or -1 for an
    exact one; ``noise`` (B,): each farm's relative std (0: exact). A noisy value of a noisy
    farm is x (1 + noise eps) with eps the farm's next sample (``used[b]``, which advances),
    as the numpy path multiplies.
    """
    n_turbines = ctl.shape[2]
    for b in range(ctl.shape[1]):
        u = used[b]
        nb = noise[b]
        for k in range(sources.shape[0]):
            block, row, r = sources[k, 0], sources[k, 1], noise_rows[k]
            for i in range(n_turbines):
                if block == SRC_FLAGS:
                    x = 1.0 if flags[row, b, i] else 0.0
                else:
                    x = ctl[row, b, i]
                if r >= 0 and nb > 0.0:
                    x = x * (1.0 + nb * eps[b, u, r, i])
                out[k, b, i] = x
        if nb > 0.0:
            used[b] = u + 1


# ---------------------------------------------------------------------- entry points
# Called from Python with plain tuples of arrays (the fields of the NamedTuples above, in order) and the
# constants as records: numba types both in its C dispatcher, a NamedTuple in Python at ~0.3 us an array.
# The NamedTuples are made per slab of farms (numba's parallel loops cannot take one from outside).
@njit(cache=True)
def _after_step_slab(b0, b1, ctl, clock, ref, plan, out):  # pragma: no cover
    _after_step_farms(b0, b1, ctl, Clock(*clock), Reference(*ref), unpack(plan[0]), StepOut(*out))


@njit(cache=True)
def _observation_slab(b0, b1, shown, clock, ref, plan, farm_power_w, out):  # pragma: no cover
    _observation_farms(b0, b1, Shown(*shown), Clock(*clock), Reference(*ref), ObservationPlan(*plan), farm_power_w, out)


@njit(cache=True)
def after_step(ctl, clock, ref, plan, out):  # pragma: no cover
    """Everything :meth:`EpisodeBatch.step` computes after the core (v1), in place.

    ``clock``, ``ref``, ``out``: the fields of :class:`Clock`, :class:`Reference` and :class:`StepOut`;
    ``plan`` the :class:`RewardPlan` record. Advances the steps, writes the farm power and set point,
    the reward terms and their sum, and this step's thrust and pitch (the next step's previous ones).
    """
    _after_step_slab(0, ctl.shape[1], ctl, clock, ref, plan, out)


@njit(cache=True, parallel=True)
def after_step_parallel(ctl, clock, ref, plan, out, n_tasks):  # pragma: no cover
    """:func:`after_step` over farms in numba's threads, in ``n_tasks`` slabs (farms are independent:
    the same bits)."""
    count = slab_count(ctl.shape[1], n_tasks)
    for n in prange(count):
        b0, b1 = slab_bounds(n, ctl.shape[1], count)
        _after_step_slab(b0, b1, ctl, clock, ref, plan, out)


@njit(cache=True)
def observation(shown, clock, ref, plan, farm_power_w, out):  # pragma: no cover
    """The (B, D) float32 observation into ``out`` (:meth:`EpisodeBatch.observation`); ``shown``,
    ``clock``, ``ref``, ``plan``: the fields of :class:`Shown`, :class:`Clock`, :class:`Reference`,
    :class:`ObservationPlan`."""
    _observation_slab(0, out.shape[0], shown, clock, ref, plan, farm_power_w, out)


@njit(cache=True, parallel=True)
def observation_parallel(shown, clock, ref, plan, farm_power_w, out, n_tasks):  # pragma: no cover
    """:func:`observation` over farms in numba's threads, in ``n_tasks`` slabs."""
    count = slab_count(out.shape[0], n_tasks)
    for n in prange(count):
        b0, b1 = slab_bounds(n, out.shape[0], count)
        _observation_slab(b0, b1, shown, clock, ref, plan, farm_power_w, out)


@njit(cache=True)
def after_step_observe(shown, clock, ref, plan, step_out, obs_plan, out):  # pragma: no cover
    """:func:`after_step` then :func:`observation` in one call (one dispatch, not two); only when the
    observation reads the state itself (no SCADA between the two)."""
    _after_step_slab(0, out.shape[0], shown[0], clock, ref, plan, step_out)
    _observation_slab(0, out.shape[0], shown, clock, ref, obs_plan, step_out[4], out)


@njit(cache=True, parallel=True)
def after_step_observe_parallel(shown, clock, ref, plan, step_out, obs_plan, out, n_tasks):  # pragma: no cover
    """:func:`after_step` then :func:`observation`, farm by farm in one threaded pass of ``n_tasks``
    slabs (one barrier, not two); only when the observation reads the state itself (no SCADA
    between the two)."""
    count = slab_count(out.shape[0], n_tasks)
    for n in prange(count):
        b0, b1 = slab_bounds(n, out.shape[0], count)
        _after_step_slab(b0, b1, shown[0], clock, ref, plan, step_out)
        _observation_slab(b0, b1, shown, clock, ref, obs_plan, step_out[4], out)


# ---------------------------------------------------------------------- the allocation action
@njit(cache=True)
def clip_logits(action, bound, out):  # pragma: no cover
    """The ``shares`` logits (B, N) clipped to [-bound, bound] into ``out`` (float64), as
    :func:`~.allocation.share_weights` clips them (numpy's maximum, then minimum). False, at the
    first NaN or inf. The caller takes their exponentials with ``np.exp``: numpy's own exp,
    whose bits may differ from the compiled one on CPUs where numpy brings its own."""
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
    gain, dt_s, rated_w, blocked_w = k.gain, k.dt_s, k.rated_w, k.blocked_w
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
            all_blocked = True
            for i in range(n):
                if not (seen[1, i] > 0.5 or seen[2, i] >= blocked_w or not on[i]):
                    all_blocked = False
            step = gain * (reference_now[b] - farm_power_w[b]) * dt_s
            if all_blocked and step > 0:
                step = 0.0
            u = u_p[b] + step if steps[b] >= signal_start_step[b] else u_p[b]
            u_next[b] = u
            total = total + n * u
        for i in range(n):
            w[i] = exp_logits[b, i] if on[i] else 0.0
            avail = seen[0, i]
            avail = avail if avail >= 0.0 else 0.0
            avail = avail if avail <= rated_w else rated_w
            cap[i] = avail if on[i] else 0.0
            free[i] = w[i] > 0.0
            demand[i] = 0.0
        remaining = total if total >= 0.0 else 0.0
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
        for i in range(n):
            out[b, i] = demand[i] if demand[i] <= rated_w else rated_w
