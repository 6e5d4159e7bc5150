"""The PettingZoo parallel env: API and seed tests, local observations, rewards, infos."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from pettingzoo.test import parallel_api_test, parallel_seed_test

import apc_env
from apc_env.envs import WakedFarmEnv, WakedFarmParallelEnv

SHORT = {"episode_s": 10.0, "eval_start_s": 0.0}  # 100 steps


@pytest.mark.parametrize("mode", ["demand", "shares", "shares_ccl"])
def test_parallel_api_test(mode):
    env = apc_env.parallel_env(scenario="paper_12.75", action_mode=mode, **SHORT)
    assert env.action_mode == mode
    assert isinstance(env, WakedFarmParallelEnv)
    assert env.metadata["name"] == "waked_farm_v0"
    assert env.possible_agents == [f"turbine_{i}" for i in range(9)]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        parallel_api_test(env, num_cycles=120)  # runs past the 100-step truncation


@pytest.mark.parametrize("mode", ["demand", "shares", "shares_ccl"])
def test_parallel_seed_test(mode):
    # installed PettingZoo: parallel_seed_test(parallel_env_fn, num_cycles=500), fn takes no args
    parallel_seed_test(lambda: apc_env.parallel_env(scenario="train_3x3_short", action_mode=mode, **SHORT), num_cycles=50)


@pytest.mark.parametrize("mode", ["shares", "shares_ccl"])
def test_each_agent_sends_its_logit(mode):
    """The agents' logits, joined, are the single env's shares action."""
    par = apc_env.parallel_env(scenario="train_field", action_mode=mode, **SHORT)
    single = WakedFarmEnv("train_field", action_mode=mode, **SHORT)
    par.reset(seed=2)
    single.reset(seed=2)
    rng = np.random.default_rng(3)
    for _ in range(30):
        a = rng.uniform(-1, 1, 9).astype(np.float32)
        _, rew, _, _, infos = par.step({f"turbine_{i}": a[i : i + 1] for i in range(9)})
        o, r, _, _, info = single.step(a)
        assert np.array_equal(par.state(), o) and rew["turbine_0"] == r
        assert [infos[f"turbine_{i}"]["power_demand_w"] for i in range(9)] == info["power_demand_w"].tolist()


def test_spaces_are_cached_and_local_obs_has_20_features():
    env = apc_env.parallel_env(scenario="test_easy_4x2", **SHORT)
    obs, infos = env.reset(seed=0)
    assert set(obs) == set(infos) == set(env.possible_agents) and len(obs) == 8
    for agent in env.agents:
        assert env.observation_space(agent) is env.observation_space(agent)
        assert env.action_space(agent) is env.action_space(agent)
        assert env.observation_space(agent).shape == (20,)
        assert env.action_space(agent).shape == (1,)
        assert env.observation_space(agent).contains(obs[agent])
    with pytest.raises(ValueError, match="unknown agent"):
        env.observation_space("turbine_99")
    assert env.state_space.shape == (9 * 8 + 9,)
    assert env.state_space.contains(env.state())


def test_local_observation_is_a_slice_of_the_state():
    env = apc_env.parallel_env(scenario="paper_13", **SHORT)
    env.reset(seed=1)
    rng = np.random.default_rng(0)
    obs, *_ = env.step({a: rng.uniform(-1, 1, 1).astype(np.float32) for a in env.agents})
    state = env.state()
    n = 9
    for i, agent in enumerate(env.possible_agents):
        own = state[np.arange(9) * n + i]
        np.testing.assert_array_equal(obs[agent][:9], own)
        np.testing.assert_array_equal(obs[agent][9:18], state[9 * n :])
        np.testing.assert_allclose(obs[agent][18:], [(i // 3) / 3, (i % 3) / 3], rtol=1e-6)


def test_positions_of_an_explicit_layout():
    env = apc_env.parallel_env(scenario="paper_13", turbine_xy_m=[[0, 0], [630, 0], [630, 630]], **SHORT)
    obs, _ = env.reset(seed=0)
    assert env.possible_agents == ["turbine_0", "turbine_1", "turbine_2"]
    pos = np.array([obs[a][18:] for a in env.possible_agents])
    np.testing.assert_allclose(pos, np.array([[0, 0], [630, 0], [630, 630]]) / (630 + 126), rtol=1e-6)


def test_rewards_infos_and_truncation_match_the_single_env():
    kw = {"episode_s": 0.5, "eval_start_s": 0.0}
    par = apc_env.parallel_env(scenario="train_3x3_short", local_thrust_weight=0.7, **kw)
    single = WakedFarmEnv("train_3x3_short", **kw)
    par.reset(seed=9)
    single.reset(seed=9)
    rng = np.random.default_rng(4)
    for k in range(5):
        a = rng.uniform(-1, 1, 9).astype(np.float32)
        obs, rew, term, trunc, infos = par.step({f"turbine_{i}": a[i : i + 1] for i in range(9)})
        o, r, _, t, info = single.step(a)
        assert np.array_equal(par.state(), o)
        f = info["thrust_n"]
        for i, agent in enumerate(par.possible_agents):
            assert rew[agent] == pytest.approx(r - 0.7 * ((f[i] - f.mean()) / 1e6) ** 2, rel=1e-12)
            assert infos[agent]["power_w"] == info["power_w"][i]
            assert infos[agent]["saturated"] == bool(info["saturated"][i])
            assert infos[agent]["farm_reference_w"] == info["farm_reference_w"]
            assert infos[agent]["reward_tracking"] == info["reward_tracking"]
            assert set(infos[agent]) == set(info)
        assert not any(term.values())
        assert all(v == (k == 4) for v in trunc.values())
    assert par.agents == []
    with pytest.raises(RuntimeError, match="reset"):
        par.step({})


def test_bad_agent_actions_name_the_agent():
    env = apc_env.parallel_env(scenario="paper_13", **SHORT)
    env.reset(seed=0)
    good = {a: np.zeros(1, np.float32) for a in env.agents}
    with pytest.raises(ValueError, match="turbine_4"):
        env.step({a: v for a, v in good.items() if a != "turbine_4"})
    with pytest.raises(ValueError, match=r"actions\['turbine_2'\]: expected shape \(1,\)"):
        env.step({**good, "turbine_2": np.zeros(2)})
    with pytest.raises(ValueError, match=r"actions\['turbine_7'\] contains NaN or inf"):
        env.step({**good, "turbine_7": np.array([np.nan])})
    with pytest.raises(ValueError, match=r"actions\['turbine_1'\]: expected real numbers .*got dtype bool"):
        env.step({**good, "turbine_1": True})
    with pytest.raises(ValueError, match=r"actions: expected a dict \{agent: action\} over env.agents, got list"):
        env.step(list(good.values()))
    env.step({**good, "turbine_0": 0.0, "turbine_1": [0.0]})  # a scalar or a list of one number is one action
    env.step(good)
    fresh = apc_env.parallel_env(scenario="paper_13", **SHORT)
    fresh.reset(seed=0)
    fresh.step({**good, "turbine_0": 0.0, "turbine_1": [0.0]})
    fresh.step(good)
    obs, _, _, _, infos = env.step(good)  # the bad actions above stepped nothing
    fresh_obs, _, _, _, fresh_infos = fresh.step(good)
    assert all(np.array_equal(obs[a], fresh_obs[a]) for a in obs)
    assert infos["turbine_0"]["time_s"] == fresh_infos["turbine_0"]["time_s"]


def test_parallel_render_rgb_array():
    env = apc_env.parallel_env(scenario="paper_13", render_mode="rgb_array", **SHORT)
    env.reset(seed=0)
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
    env.close()
