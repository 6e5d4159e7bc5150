"""Compiled adapters: after each core step, the reward, the set points and the observation in one pass.

:class:`~apc_env.envs.episodes.EpisodeBatch` keeps its numpy methods as the readable
reference; with the compiled core (``SimParams.backend = "numba"``) it calls these kernels
instead, which loop over farms and turbines with scalars and write into arrays given to
them. They reproduce the numpy path **bitwise**, which ``tests/test_fused.py`` asserts on
every output: the same operations in the same order, numpy's pairwise summation for the
sums over turbines (:mod:`apc_env.core.sums`), divisions where numpy divides, and the
constants computed once in Python, as the numpy path computes them. No ``fastmath``.

The allocation action's kernels are in :mod:`.fused_shares`.

Why: at one farm the numpy adapters cost about 30 numpy calls a step (twice the core's
time); at many farms they make a dozen passes over (B, N) temporaries.
"""

from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

import numpy as np
from numba import njit, prange

from apc_env import scoring
from apc_env.core import records, slabs, sums
from apc_env.core.numba_cache import invalidate_stale_cache
from apc_env.core.records import unpack
from apc_env.core.slabs import slab_bounds, slab_count
from apc_env.core.sums import LEAF_SIZE, farm_sum, pairwise_sum, row_sum  # noqa: F401 (the sums tests/test_fused holds)
from apc_env.scoring import REWARD_TERMS, RewardWeights, farm_step_reward

invalidate_stale_cache(__file__, [Path(p.__file__) for p in (slabs, records, sums, scoring)], "apc_fused")  # inlined here

MAX_FARM_TURBINES = LEAF_SIZE
"""The largest farm the compiled adapters take (:func:`~apc_env.core.sums.farm_sum` inlines one leaf of
numpy's pairwise sum); a bigger farm's batch uses the numpy adapters."""

SRC_CTL, SRC_FLAGS, SRC_MEAS = 0, 1, 2
"""Where a per-turbine observation feature is read: a row of the state's ``ctl`` block, of its
boolean ``flags`` block, or of the SCADA measurements (delayed and noisy)."""
N_REWARD_TERMS = len(REWARD_TERMS)


class RewardPlan(NamedTuple):
    """The ``ctl`` rows the reward reads and its weights (:func:`apc_env.scoring.reward_weights`), handed to
    the kernels as a record (:func:`~apc_env.core.records.as_record`)."""

    power_row: int
    thrust_row: int
    pitch_row: int
    deg_per_rad: float
    weights: RewardWeights



class Reference(NamedTuple):
    """A :class:`~.reference.ReferenceTable`'s arrays, as :func:`set_point_w` reads them."""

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
    p_row, f_row, th_row, weights = plan.power_row, plan.thrust_row, plan.pitch_row, plan.weights
    steps, prev_thrust, prev_pitch, next_thrust, next_pitch = clock.steps, out.prev_thrust, out.prev_pitch, out.next_thrust, out.next_pitch
    farm_power_w, farm_reference_w, reward, terms = out.farm_power_w, out.farm_reference_w, out.reward, out.terms
    n = ctl.shape[2]
    work = np.empty(n)
    # a farm's rows are copied into these, not sliced: a view per farm costs more than its sums
    thrust, pitch = np.empty(n), np.empty(n)
    scratch = (work, np.empty(n), np.empty(n))  # the reward's three sums, one row each
    for b in range(b0, b1):
        steps[b] += 1
        for i in range(n):
            work[i] = ctl[p_row, b, i]
            thrust[i] = ctl[f_row, b, i]
            pitch[i] = ctl[th_row, b, i]
        power = farm_sum(work, n)
        set_point = set_point_w(ref, b, steps[b])
        reward[b] = farm_step_reward(weights, b, set_point - power, thrust, prev_thrust, pitch, prev_pitch,
                                     plan.deg_per_rad, scratch, terms)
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
    """One SCADA sample of every farm into ``out`` (K, B, N) (:meth:`~.scada.Scada.push_compiled`).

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
@njit(cache=True, inline="always")
def _after_step_slab(b0, b1, ctl, clock, ref, plan, out):  # pragma: no cover
    _after_step_farms(b0, b1, ctl, Clock(*clock), Reference(*ref), unpack(plan[0]), StepOut(*out))


@njit(cache=True, inline="always")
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


