"""The allocation action modes (``action_mode="shares"``, ``"shares_ccl"``) and the CCL law they share.

The split is held to an independent reference (the water level found by bisection), the
env's demands to the split of what the observation shows, zero logits to the uniform split,
and ``shares_ccl`` to closing the farm error where the waked rows saturate.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import apc_env  # noqa: F401  (registration)
from apc_env.envs import WakedFarmEnv
from apc_env.envs.allocation import (
    ACTION_MODES, ccl_gain, ccl_update, share_weights, shares_to_demand, water_fill,
)
from apc_env.registration import ENV_ID
from apc_env.scenario import load_scenario

P_RATED = 5e6
SHORT = {"episode_s": 10.0, "eval_start_s": 0.0}


def level_split(total: float, weights: np.ndarray, caps: np.ndarray) -> np.ndarray:
    """The water-filling split of one farm found another way: the level L with
    sum_i min(w_i L, c_i) = T, by bisection; above the caps' sum, the rest by the weights."""
    on = weights > 0
    w, c = weights[on], caps[on]
    out = np.zeros(weights.shape)
    total = max(total, 0.0)
    if total >= c.sum():
        out[on] = c + w / w.sum() * (total - c.sum())
        return out
    lo, hi = 0.0, float((c / w).max())
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if np.minimum(w * mid, c).sum() < total else (lo, mid)
    out[on] = np.minimum(w * 0.5 * (lo + hi), c)
    return out


def random_farms(rng: np.random.Generator, b: int, n: int) -> tuple[np.ndarray, ...]:
    action = rng.uniform(-1.3, 1.3, (b, n))
    on = rng.random((b, n)) > 0.15
    on[0] = True
    cap = rng.uniform(-0.2, 1.0, (b, n)) * P_RATED
    cap[1] = P_RATED  # nothing binds
    cap[2, :2] = 0.0  # two turbines with nothing available
    total = rng.uniform(0.0, 0.9, b) * n * P_RATED
    total[3] = 1.2 * n * P_RATED  # beyond every cap
    total[4] = -1e5  # a negative command gives nothing
    return action, on, cap, total


def test_water_fill_equals_the_level_split_and_is_row_independent():
    rng = np.random.default_rng(0)
    action, on, cap, total = random_farms(rng, 200, 9)
    weights = share_weights(action, on)
    caps = np.where(on, np.clip(cap, 0.0, P_RATED), 0.0)
    got = water_fill(total, weights, caps)
    for b in range(200):
        np.testing.assert_allclose(got[b], level_split(total[b], weights[b], caps[b]), rtol=1e-9, atol=1e-3)
        # one farm alone gives its bits in the batch (the extra passes of other farms change nothing)
        assert np.array_equal(water_fill(total[b : b + 1], weights[b : b + 1], caps[b : b + 1])[0], got[b])


@pytest.mark.parametrize("ccl", [False, True])
def test_compiled_split_equals_numpy_bitwise(ccl):
    """:func:`apc_env.envs.fused_shares.shares_demand` against :mod:`apc_env.envs.allocation` on random farms with
    every edge case (outages, nothing available, beyond the caps, negative commands, blocked farms)."""
    from apc_env.core.records import as_record
    from apc_env.core.ufuncs import exp  # as the env's adapter takes them (the C library's exp)
    from apc_env.envs import fused, fused_shares
    from apc_env.envs.allocation import SATURATED_DEMAND, cannot_follow

    rng = np.random.default_rng(4)
    b, n = 300, 9
    action, on, cap, total = random_farms(rng, b, n)
    saturated = rng.random((b, n)) > 0.6
    applied = rng.uniform(0.5, 1.0, (b, n)) * P_RATED
    saturated[5:40] = True  # blocked farms: the integrator may only fall
    started = rng.random(b) > 0.2
    steps = np.full(b, 7, dtype=np.int64)
    signal_start = np.where(started, 0, 100).astype(np.int64)
    ref_now, power = rng.uniform(0.3, 0.7, (2, b)) * n * P_RATED
    u_p = rng.normal(0.0, 2e4, b)
    gain, dt = ccl_gain(n, 0.1), 0.1
    # a set-point table whose signal starts after step 8: every farm's next set point is its initial one
    table, start, params = np.zeros((b, 3)), np.full(b, 1e6), np.tile([0.1, 1.0, 3.0, 0.0], (b, 1))
    logits = np.empty((b, n))
    assert fused_shares.clip_logits(action, 1.0, logits)
    u_next, got = np.empty(b), np.empty((b, n))
    meas = np.stack([cap, saturated, applied, on]).astype(float)[None]  # a SCADA ring of one sample, SHARES_SOURCES order
    sources = np.array([[fused.SRC_MEAS, k] for k in range(4)])
    consts = as_record(fused_shares.SharesConstants(gain, dt, P_RATED, P_RATED * SATURATED_DEMAND))
    no_block = np.zeros((1, 1, 1))
    shown = (no_block, no_block.astype(bool), meas, np.zeros(b, np.int64))
    clock = (steps, signal_start, np.full(b, 100, np.int64), np.full(b, 0.01))
    fused_shares.shares_demand(exp(logits), shown, sources, clock, ref_now, power, (table, start, total, params), consts,
                        ccl, u_p, u_next, got)
    if ccl:
        blocked = cannot_follow(saturated, applied, on, P_RATED).all(axis=1)
        expect_u = ccl_update(u_p, ref_now - power, blocked, started, gain, dt)
        assert np.array_equal(u_next, expect_u) and blocked.any() and (expect_u != u_p).any()
        total = total + n * expect_u
    assert np.array_equal(got, shares_to_demand(action, total, cap, on, P_RATED))
    bad = action.copy()
    bad[7, 3] = np.inf
    assert not fused_shares.clip_logits(bad, 1.0, logits)


def test_caps_hold_and_the_shares_sum_to_the_set_point():
    rng = np.random.default_rng(1)
    action, on, cap, total = random_farms(rng, 500, 9)
    demand = shares_to_demand(action, total, cap, on, P_RATED)
    caps = np.where(on, np.clip(cap, 0.0, P_RATED), 0.0)
    fits = np.maximum(total, 0.0) <= caps.sum(axis=1)
    assert fits.sum() > 150 and (~fits).sum() > 50  # both cases, many times
    assert (demand[fits] <= caps[fits] * (1 + 1e-12)).all()  # no demand above its cap
    np.testing.assert_allclose(demand[fits].sum(axis=1), np.maximum(total[fits], 0.0), rtol=1e-12, atol=1e-6)
    assert (demand[~fits] >= caps[~fits]).all() and (demand <= P_RATED).all() and (demand >= 0).all()
    assert (demand[~on] == 0.0).all()  # out of service: nothing
    # beyond the caps the rest follows the weights, up to rated
    w = share_weights(action, on)
    beyond = water_fill(total, w, caps)
    np.testing.assert_allclose(beyond[~fits].sum(axis=1), np.maximum(total[~fits], 0.0), rtol=1e-12)


def test_zero_logits_give_the_uniform_split_and_one_unit_is_a_factor_of_e():
    on = np.array([[True] * 9, [True] * 4 + [False] + [True] * 4])
    total = np.array([31.3e6, 27.1e6])
    demand = shares_to_demand(np.zeros((2, 9)), total, np.full((2, 9), P_RATED), on, P_RATED)
    n_on = on.sum(axis=1)
    assert np.array_equal(demand, np.where(on, (total / n_on)[:, None], 0.0))  # the bits of uniform_share
    w = share_weights(np.array([[1.0, 0.0, -1.0, 2.0]]), np.ones((1, 4), bool))
    np.testing.assert_allclose(w[0] / w[0, 1], [np.e, 1.0, 1 / np.e, np.e], rtol=1e-15)  # clipped at 1


def test_ccl_law_integrates_and_winds_up_only_downwards():
    gain = ccl_gain(9, 0.1)
    assert gain == pytest.approx(1 / 0.9)
    u = np.array([0.0, 10.0, 10.0, 10.0])
    err = np.array([9e3, 9e3, -9e3, 9e3])
    blocked = np.array([False, True, True, False])
    started = np.array([True, True, True, False])
    np.testing.assert_allclose(ccl_update(u, err, blocked, started, gain, 0.1), [1e3, 10.0, 10.0 - 1e3, 10.0])


def test_the_mode_is_checked_and_v1_only():
    with pytest.raises(ValueError, match="action_mode: expected one of 'demand', 'shares', 'shares_ccl', got 'share'"):
        gym.make(ENV_ID, action_mode="share", **SHORT)
    with pytest.raises(ValueError, match="needs WakedFarm-v1"):
        WakedFarmEnv("paper_13", version=0, action_mode="shares", **SHORT)
    for mode in ACTION_MODES:
        env = gym.make(ENV_ID, action_mode=mode, **SHORT)
        assert env.unwrapped.action_mode == mode
        assert env.action_space == gym.spaces.Box(-1, 1, (9,), np.float32)  # the v1 spaces in every mode
    assert gym.make(ENV_ID, **SHORT).unwrapped.action_mode == "demand"


@pytest.mark.parametrize("mode", ["shares", "shares_ccl"])
@pytest.mark.parametrize("scenario", ["train_field", "test_field_outage"])
def test_demands_are_the_split_of_what_the_observation_shows(mode, scenario):
    """Each step's applied demands are the split of the set point in the observation before it, under
    the available powers it shows (SCADA-delayed and noisy in train_field; an outage in the other)."""
    kw = {"episode_s": 40.0, "eval_start_s": 0.0, "signal_start_s": 5.0}
    if scenario == "test_field_outage":
        kw["episode_s"] = 10.0
    env = WakedFarmEnv(scenario, action_mode=mode, **kw)
    obs, _ = env.reset(seed=3)
    lay = env.obs_layout
    rng = np.random.default_rng(2)
    u_p = 0.0
    for k in range(env.scenario.n_steps):
        meas = lay.decode(obs)
        a = rng.uniform(-1, 1, 9) * (k % 2)
        total = float(env._batch.reference.at(np.array([min(k + 1, env.scenario.n_steps)]))[0])
        if mode == "shares_ccl":
            u_p = float(env._batch.ccl_u_w[0])
        obs, _, _, _, info = env.step(a)
        if mode == "shares_ccl":
            u_next = float(env._batch.ccl_u_w[0])
            if not meas["signal_started"]:
                assert u_next == u_p == 0.0
            total += 9 * u_next
        cap = meas["available_power_w"]
        expect = shares_to_demand(a[None], np.array([total]), cap[None], meas["in_service"][None], P_RATED)[0]
        np.testing.assert_allclose(info["power_demand_w"], expect, rtol=1e-6, atol=20.0)  # obs in float32
    if mode == "shares_ccl":
        assert env._batch.ccl_u_w[0] != 0.0  # it integrated


def test_zero_logits_dispatch_uniformly_and_track():
    """Where no cap binds, zero logits ask every turbine for the next set point over N, to the bit,
    and the farm follows the set point (paper_13 during the AGC signal)."""
    env = WakedFarmEnv("paper_13", action_mode="shares", episode_s=40.0, eval_start_s=0.0, signal_start_s=5.0)
    env.reset(seed=0)
    b = env._batch
    errors = []
    for k in range(400):
        next_w = b.reference.at(np.minimum(b.steps + 1, b.n_steps))[0]
        capped = (b.state.available_power_w[0] < next_w / 9).any()
        _, _, _, _, info = env.step(np.zeros(9, np.float32))
        if not capped:
            assert np.array_equal(info["power_demand_w"], np.full(9, next_w / 9))
        errors.append(info["farm_reference_w"] - info["farm_power_w"])
    rms_pct = np.sqrt(np.mean(np.square(errors[100:]))) / (9 * P_RATED) * 100
    assert rms_pct < 0.1, rms_pct


def _saturating_errors(mode: str) -> np.ndarray:
    """Farm errors (% of rated) in paper_12.75 held at 85 % of rated from 5 s: uniform dispatch
    saturates the waked rows; zero logits in the given mode."""
    kw = {"episode_s": 60.0, "eval_start_s": 0.0, "signal_start_s": 5.0, "base_fraction": 0.85,
          "amplitude_fraction": 0.0}
    env = WakedFarmEnv("paper_12.75", action_mode=mode, **kw)
    env.reset(seed=0)
    action = np.full(9, 2 * 0.85 - 1) if mode == "demand" else np.zeros(9)
    errors = []
    for _ in range(600):
        _, _, _, _, info = env.step(action)
        errors.append((info["farm_reference_w"] - info["farm_power_w"]) / (9 * P_RATED) * 100)
    return np.array(errors)


def test_shares_ccl_closes_the_tracking_error_where_the_waked_rows_saturate():
    """85 % of rated at 12.75 m/s: uniform demands leave the back rows saturated (an error of several
    %); the capped shares move the excess to the front row, and the integrator closes what the
    estimates get wrong."""
    rms = {mode: float(np.sqrt(np.mean(_saturating_errors(mode)[400:] ** 2))) for mode in ACTION_MODES}
    assert rms["demand"] > 2.0, rms
    assert rms["shares"] < rms["demand"] / 5, rms
    assert rms["shares_ccl"] < 0.1 and rms["shares_ccl"] < rms["shares"] / 3, rms


def test_state_dict_holds_the_integrator_only_in_shares_ccl():
    demand = WakedFarmEnv("paper_13", **SHORT)
    demand.reset(seed=0)
    assert "ccl_u_w" not in demand.state_dict()["batch"]  # checkpoints of the demand mode are unchanged
    ccl = WakedFarmEnv("paper_13", action_mode="shares_ccl", **SHORT)
    ccl.reset(seed=0)
    assert "ccl_u_w" in ccl.state_dict()["batch"]
    with pytest.raises(ValueError, match="ccl_u_w"):
        ccl.load_state_dict(demand.state_dict())


class _ZeroLogits:
    """A policy that always sends zero logits, in the shares mode its ``env_kwargs`` ask for."""

    env_kwargs = {"action_mode": "shares"}

    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        return np.zeros((len(obs), 9), np.float32), state


def test_the_score_reference_runs_in_the_demand_mode():
    """A shares policy carries its mode in ``env_kwargs``; the score's reference (a demand policy) is run
    on the same episodes in the demand mode (the mode is an interface keyword, not the episode's)."""
    from apc_env.evaluation import evaluate
    from apc_env.scoring import Anchor, score
    from baselines import make_baseline

    kw = {"episode_s": 20.0, "eval_start_s": 5.0, "signal_start_s": 5.0}
    sc = load_scenario("paper_12.75", **kw)
    ccl = lambda layout: make_baseline("ccl", layout)  # noqa: E731
    runs = evaluate(_ZeroLogits(), sc, (0, 1), reference=ccl)
    anchor = Anchor.from_runs([r.metrics for r in evaluate(ccl, sc, (0, 1))])
    for r in runs:
        metrics = {k: v for k, v in r.metrics.items() if k != "score"}
        assert r.metrics["score"] == score(metrics, anchor)
        assert r.metrics["tracking_mae_pct"] < 0.1
