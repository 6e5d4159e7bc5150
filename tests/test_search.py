"""The privileged search (baselines.search): it rolls the env's own future, acts on it, and goes through the one
evaluation path by the planner hook."""

from __future__ import annotations

import numpy as np
import pytest

from apc_env.envs.vector_env import WakedFarmVectorEnv
from apc_env.evaluation import evaluate
from apc_env.scoring import LOAD_TERMS
from baselines import BASELINES, TeqTFBPolicy
from baselines.search import SearchParams, SearchPolicy, score_weights, search_policy

SHORT = {"episode_s": 40.0, "signal_start_s": 5.0, "eval_start_s": 5.0}


@pytest.mark.parametrize("scenario,base", [("val_easy", "teq_ccl_ff"), ("val_easy", "teq_tfb"), ("val_field", "teq_tfb")])
def test_a_plan_is_the_future_it_predicted(scenario, base):
    """With the plan held for its whole horizon, the rewards the env then gives add up, to the bit, to what the
    rollout of the chosen candidate predicted (the rollouts are the true future: SCADA noise, held set points,
    and the base's own state, teq_tfb's echo of its demands included)."""
    policy_cls = search_policy(base=base, gains_w_per_n=(0.0, -10.0, 20.0, 60.0), horizon_s=2.0, replan_s=2.0,
                               offsets=2, objective="reward")
    env = WakedFarmVectorEnv(2, scenario=scenario, privileged=True, **SHORT)
    policy = policy_cls(env.obs_layout)
    policy.bind([env])
    obs, _ = env.reset(seed=[10000, 10001])
    state, start, got, chosen = None, np.ones(2, bool), np.zeros(2), []
    for k in range(300):
        action, state = policy.predict(obs, state, start)
        if k % 20 == 0:
            if k:
                np.testing.assert_array_equal(got, want)
            want, got = policy.planned.copy(), np.zeros(2)
            chosen.append(state[:, policy.base_state_size].copy())
        start[:] = False
        obs, reward, *_ = env.step(action)
        got += reward
    assert policy.plans == 15
    assert np.any(np.concatenate(chosen) != 0.0), "some plan chose feedback over the base"
    policy.bind([])


@pytest.mark.parametrize("base", ["teq_ccl_ff", "teq_tfb"])
def test_only_the_base_is_the_base_bitwise(base):
    """A search with no candidate but the base acts as the base policy, run for run."""
    only_base = search_policy(base=base, gains_w_per_n=(0.0,), offsets=0)
    kw = {**SHORT, "privileged": True}
    a = evaluate(only_base, "val_field", [10000], env_kwargs=kw)[0]
    b = evaluate(BASELINES[base], "val_field", [10000], env_kwargs=kw)[0]
    assert a.metrics == b.metrics and a.episode_return == b.episode_return


@pytest.mark.parametrize("scenario", ["val_easy", "val_field"])
def test_candidate_zero_rolls_the_base_from_its_true_state(scenario):
    """Mid-episode, from the base's own internal state (teq_tfb's integrator, rate-limit model, lead filter and
    demand echo), the rollout of candidate 0 is the base's own future to the bit: the rewards it predicts
    over the horizon are the ones the env gives the base running on."""
    policy = search_policy(base="teq_tfb", horizon_s=1.5, objective="reward")
    env = WakedFarmVectorEnv(2, scenario=scenario, privileged=True, **SHORT)
    search, base = policy(env.obs_layout), TeqTFBPolicy(env.obs_layout)
    search.bind([env])
    obs, _ = env.reset(seed=[10000, 10001])
    state, start = None, np.ones(2, bool)
    for _ in range(120):  # 12 s: past the signal's start, the echo's window full
        action, state = base.predict(obs, state, start)
        start[:] = False
        obs, *_ = env.step(action)
    k = search.params.n_candidates
    cands = np.zeros((2, k, search.n_params))  # others beside it in the same batch: feedback gains, offsets
    cands[:, 1:, 0] = 40.0
    cands[:, 2:, 1:] = search._zero_sum(np.random.default_rng(0).normal(0.0, 50e3, (2, k - 2, search.n_turbines)))
    predicted = search._roll(obs, state, start, cands)
    got = np.zeros(2)
    for _ in range(search.horizon_steps):
        action, state = base.predict(obs, state, start)
        obs, reward, *_ = env.step(action)
        got += reward
    np.testing.assert_array_equal(predicted[:, 0], got)
    assert np.all(predicted[:, 1:] != got[:, None]), "the other candidates rolled other futures"
    search.bind([])


def test_teq_tfb_told_the_applied_demands_keeps_its_delay_estimate():
    """A wrapper that changes teq_tfb's demands and tells it (record_applied) leaves its SCADA echo intact:
    the delay it identifies stays the env's; untold, it finds no echo and turns its own feedback off."""
    env = WakedFarmVectorEnv(1, scenario="val_field", **SHORT)
    policy = TeqTFBPolicy(env.obs_layout)
    delays = {}
    for told in (True, False):
        obs, _ = env.reset(seed=[10000])
        state, start = None, np.ones(1, bool)
        for k in range(150):
            action, state = policy.predict(obs, state, start)
            demand = (action.astype(float) + 1.0) * 0.5 * policy.rated_power_w
            demand += 20e3 * np.sin(0.7 * k + np.arange(policy.n_turbines))[None]  # a zero-mean residual
            action = ((demand / (0.5 * policy.rated_power_w)) - 1.0).astype(np.float32)
            if told:
                state = policy.record_applied(state, demand, np.ones(1, bool), start)
            start[:] = False
            obs, *_ = env.step(action)
        delays[told] = state[0, policy.slices["delay"]][0]
    assert delays[True] * env.obs_layout.control_dt_s == pytest.approx(1.0)  # val_field's SCADA delay
    assert delays[False] == policy.echo_window


def test_the_search_beats_its_base_through_the_evaluation_path():
    kw = {**SHORT, "privileged": True}
    a = evaluate(SearchPolicy, "val_easy", [10000], env_kwargs=kw)[0]  # the shipped settings
    b = evaluate(TeqTFBPolicy, "val_easy", [10000], env_kwargs=kw)[0]
    assert a.metrics["thrust_spread_kn"] < b.metrics["thrust_spread_kn"]


def test_a_batch_of_scenarios_is_searched_as_each_alone():
    """Bound to one batch of two scenarios (the leaderboard's group job: val_field's SCADA is late and noisy,
    val_easy's exact), a search without random candidates plans and acts on each farm as on its scenario alone:
    the rollouts play each sub-env's own scenario."""
    from apc_env.evaluation import evaluate_together

    grid_only = search_policy(gains_w_per_n=(0.0, 40.0), horizon_s=2.0, replan_s=2.0, offsets=0)
    kw = {**SHORT, "privileged": True}
    together = evaluate_together(grid_only, ["val_easy", "val_field"], [10000, 10001], env_kwargs=kw)
    for name, runs in zip(["val_easy", "val_field"], together):
        alone = evaluate(grid_only, name, [10000, 10001], env_kwargs=kw)
        assert [r.metrics for r in runs] == [r.metrics for r in alone]
        assert [r.episode_return for r in runs] == [r.episode_return for r in alone]


def test_without_bind_it_says_so():
    env = WakedFarmVectorEnv(1, scenario="val_easy", **SHORT)
    policy = SearchPolicy(env.obs_layout)
    obs, _ = env.reset(seed=0)
    with pytest.raises(RuntimeError, match=r"bind\(envs\) first"):
        policy.predict(obs)


def test_settings_are_checked():
    with pytest.raises(ValueError, match="start with 0"):
        SearchParams(gains_w_per_n=(20.0, 40.0))
    with pytest.raises(ValueError, match="replan_s"):
        SearchParams(horizon_s=1.0, replan_s=2.0)
    with pytest.raises(ValueError, match="objective"):
        SearchParams(objective="return")


def test_score_weights_are_the_scores_marginal_rates():
    """At ccl_tcl's typical loads (the reward's own scales) every weight is 1; at half the spread the spread
    weighs (S + 1) / (S / 2 + 1) times more, as d ln(S + 1) / dS does."""
    spread, rate, pitch = LOAD_TERMS
    typical = {spread.metric: spread.step_scale - spread.floor, rate.metric: 40.0, pitch.metric: pitch.step_scale - pitch.floor}
    w = score_weights(typical, thrust_rate_kn_s=rate.step_scale * 40.0 / 41.0)
    np.testing.assert_allclose(w, 1.0)
    half = score_weights({**typical, spread.metric: (spread.step_scale - spread.floor) / 2}, rate.step_scale * 40.0 / 41.0)
    np.testing.assert_allclose(half[2], spread.step_scale / ((spread.step_scale - spread.floor) / 2 + spread.floor))


def test_the_score_objective_takes_the_spread_over_the_turbines_in_service():
    """With every turbine in service the search's spread term is the env's reward term to the bit; with one parked
    it is the std of the others' thrusts, as the score's thrust_spread_kn takes it (the env's reward counts the
    parked rotor's)."""
    from types import SimpleNamespace

    from apc_env.envs.episodes import REWARD_INFO_KEYS
    from baselines.search import spread_term

    env = WakedFarmVectorEnv(3, scenario="val_easy", info_keys=REWARD_INFO_KEYS, **SHORT)
    env.reset(seed=[1, 2, 3])
    for _ in range(5):
        *_, info = env.step(np.zeros((3, env.obs_layout.n_turbines), np.float32))
        np.testing.assert_array_equal(spread_term(env.state), info["reward_thrust_spread"])
    thrust = np.array([[4e5, 5e5, 6e5, 0.0]])
    parked = SimpleNamespace(thrust_n=thrust, in_service=np.array([[True, True, True, False]]))
    spread, = LOAD_TERMS[:1]
    np.testing.assert_allclose(spread_term(parked), -(spread.weight / spread.step_scale) * np.std(thrust[0, :3]) * 1e-3)
