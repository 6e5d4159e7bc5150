"""The native vector env: make_vec, bitwise equality with single envs, autoreset modes, masks."""

from __future__ import annotations

import gc
import sys

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode

import apc_env  # noqa: F401
from apc_env.envs import WakedFarmEnv, WakedFarmVectorEnv

from apc_env.envs.episodes import REWARD_INFO_KEYS
from apc_env.registration import ENV_ID
SHORT = {"episode_s": 10.0, "eval_start_s": 0.0}  # 100 steps


def actions(rng: np.random.Generator, b: int, n: int = 9) -> np.ndarray:
    # a little beyond [-1, 1] so that clipping is exercised too
    return rng.uniform(-1.1, 1.1, (b, n)).astype(np.float32)


def test_make_vec_vector_entry_point():
    env = gym.make_vec(ENV_ID, num_envs=4, vectorization_mode="vector_entry_point", scenario="paper_12.75", **SHORT)
    assert isinstance(env.unwrapped, WakedFarmVectorEnv)
    assert env.num_envs == 4
    assert env.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    assert env.single_action_space == gym.spaces.Box(-1, 1, (9,), np.float32)
    assert env.observation_space.shape == (4, 90) and env.action_space.shape == (4, 9)
    obs, info = env.reset(seed=0)
    assert obs.shape == (4, 90) and obs.dtype == np.float32
    assert env.observation_space.contains(obs)
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    assert reward.shape == terminated.shape == truncated.shape == (4,)
    assert reward.dtype == np.float64 and terminated.dtype == bool and truncated.dtype == bool
    assert [s.name for s in env.unwrapped.scenarios] == ["paper_12.75"] * 4
    assert not env.unwrapped.model.thread_chooser.threaded("control")  # serial unless asked
    env.close()


def test_make_vec_takes_num_threads():
    """``num_threads`` passes through make_vec into the core (threads only on request)."""
    import numba

    threads = min(2, numba.config.NUMBA_NUM_THREADS)
    env = gym.make_vec(ENV_ID, num_envs=4, vectorization_mode="vector_entry_point", num_threads=threads, **SHORT)
    assert env.unwrapped.model.sim.num_threads == threads
    with pytest.raises(ValueError, match="num_threads"):
        gym.make_vec(ENV_ID, num_envs=4, vectorization_mode="vector_entry_point", num_threads=0, **SHORT)
    env.close()


def test_vector_info_convention():
    env = WakedFarmVectorEnv(3, "test_easy_4x2", **SHORT)
    _, info = env.reset(seed=0)
    for _ in range(2):
        _, _, _, _, info = env.step(env.action_space.sample())
    turbine = ("power_w", "power_demand_w", "thrust_n", "rotor_speed_rpm", "pitch_deg", "gen_torque_nm",
               "wind_speed_m_s", "wind_speed_est_m_s", "available_power_w", "saturated", "in_service")
    farm = ("farm_power_w", "farm_reference_w", "time_s", *REWARD_INFO_KEYS)
    assert {k for k in info if not k.startswith("_")} == set(turbine + farm)
    for key in turbine:
        assert info[key].shape == (3, 8), key
        assert info["_" + key].dtype == bool and info["_" + key].all()
    for key in farm:
        assert info[key].shape == (3,), key
        assert info["_" + key].all()
    np.testing.assert_allclose(info["time_s"], 0.2)


@pytest.mark.parametrize("scenario, mode", [
    ("paper_13", "demand"), ("train_3x3_short", "demand"), ("train_3x3_short", "shares"), ("train_field", "shares_ccl"),
])
def test_sub_env_i_equals_single_env_seed_s_plus_i(scenario, mode):
    """Bitwise, across an autoreset (100-step episodes, 250 steps), in each action mode (train_field:
    SCADA delay and noise, which the shares read)."""
    b, seed = 4, 11
    venv = WakedFarmVectorEnv(b, scenario, action_mode=mode, **SHORT)
    singles = [WakedFarmEnv(scenario, action_mode=mode, **SHORT) for _ in range(b)]
    obs, _ = venv.reset(seed=seed)
    for i, env in enumerate(singles):
        o, _ = env.reset(seed=seed + i)
        assert np.array_equal(obs[i], o)
    rng = np.random.default_rng(0)
    done = np.zeros(b, bool)
    n_resets = 0
    for _ in range(250):
        a = actions(rng, b)
        obs, rew, term, trunc, info = venv.step(a)
        for i, env in enumerate(singles):
            if done[i]:  # NEXT_STEP: the vector env resets this sub-env now
                o, inf = env.reset()
                r, t = 0.0, False
                n_resets += 1
            else:
                o, r, _, t, inf = env.step(a[i])
            assert np.array_equal(obs[i], o)
            assert rew[i] == r and trunc[i] == t and not term[i]
            assert np.array_equal(info["power_w"][i], inf["power_w"])
            assert info["farm_reference_w"][i] == inf["farm_reference_w"]
        done = trunc
    assert n_resets == 2 * b
    assert [s.wind for s in venv.scenarios] == [e.unwrapped.scenario.wind for e in singles]


def test_next_step_autoreset():
    env = WakedFarmVectorEnv(2, "paper_13", episode_s=0.3, eval_start_s=0.0)
    env.reset(seed=0)
    for k in range(3):
        _, _, _, trunc, info = env.step(np.zeros((2, 9)))
        assert trunc.all() == (k == 2)
    obs, reward, term, trunc, info = env.step(np.full((2, 9), np.float32(0.7)))  # action ignored
    assert not trunc.any() and not term.any() and (reward == 0).all()
    assert info["_reward_tracking"].all() and (info["reward_tracking"] == 0).all()  # reset's info, terms 0
    np.testing.assert_array_equal(info["time_s"], 0.0)
    np.testing.assert_allclose(env.obs_layout.decode(obs)["power_demand_w"], 2.5e6)


def test_same_step_autoreset_has_final_obs_and_info():
    b = 3
    env = WakedFarmVectorEnv(b, "train_3x3_short", autoreset_mode=AutoresetMode.SAME_STEP, episode_s=0.5, eval_start_s=0.0)
    assert env.metadata["autoreset_mode"] == AutoresetMode.SAME_STEP
    singles = [WakedFarmEnv("train_3x3_short", episode_s=0.5, eval_start_s=0.0) for _ in range(b)]
    env.reset(seed=4)
    for i, s in enumerate(singles):
        s.reset(seed=4 + i)
    rng = np.random.default_rng(1)
    for k in range(5):
        a = actions(rng, b)
        obs, reward, term, trunc, info = env.step(a)
        outs = [s.step(a[i]) for i, s in enumerate(singles)]
    assert trunc.all()
    assert info["_final_obs"].all() and info["_final_info"].all()
    for i, (o, r, _, t, inf) in enumerate(outs):
        assert np.array_equal(info["final_obs"][i], o)
        assert reward[i] == r
        assert info["final_info"]["farm_power_w"][i] == inf["farm_power_w"]
        assert info["final_info"]["reward_tracking"][i] == inf["reward_tracking"]
        o2, inf2 = singles[i].reset()
        assert np.array_equal(obs[i], o2)  # the reset observation, same step
        assert info["time_s"][i] == 0.0 and info["farm_power_w"][i] == inf2["farm_power_w"]
    assert info["_reward_tracking"].all() and (info["reward_tracking"] == 0).all()  # the top level is reset's info
    obs, reward, term, trunc, info = env.step(actions(rng, b))
    assert not trunc.any() and "final_obs" not in info


def test_reset_mask_resets_only_the_masked_envs():
    b = 4
    env = WakedFarmVectorEnv(b, "train_3x3_short", **SHORT)
    singles = [WakedFarmEnv("train_3x3_short", **SHORT) for _ in range(b)]
    env.reset(seed=20)
    for i, s in enumerate(singles):
        s.reset(seed=20 + i)
    rng = np.random.default_rng(2)
    for _ in range(25):
        a = actions(rng, b)
        env.step(a)
        for i, s in enumerate(singles):
            s.step(a[i])
    mask = np.array([False, True, False, True])
    obs, info = env.reset(seed=[None, 100, None, None], options={"reset_mask": mask})
    assert np.array_equal(info["_power_w"], mask)
    expected = [None, singles[1].reset(seed=100)[0], None, singles[3].reset()[0]]
    for i in (1, 3):
        assert np.array_equal(obs[i], expected[i])
    for _ in range(30):
        a = actions(rng, b)
        obs, rew, _, _, _ = env.step(a)
        for i, s in enumerate(singles):
            o, r, *_ = s.step(a[i])
            assert np.array_equal(obs[i], o) and rew[i] == r


def test_partial_autoreset_after_staggered_episodes():
    """After a masked reset the sub-envs end at different steps; NEXT_STEP resets only those."""
    b = 3
    env = WakedFarmVectorEnv(b, "paper_13", episode_s=1.0, eval_start_s=0.0)
    singles = [WakedFarmEnv("paper_13", episode_s=1.0, eval_start_s=0.0) for _ in range(b)]
    env.reset(seed=0)
    for i, s in enumerate(singles):
        s.reset(seed=i)
    rng = np.random.default_rng(3)
    for _ in range(4):
        a = actions(rng, b)
        env.step(a)
        for i, s in enumerate(singles):
            s.step(a[i])
    env.reset(options={"reset_mask": np.array([True, False, False])})
    singles[0].reset()
    done = np.zeros(b, bool)
    for _ in range(25):
        a = actions(rng, b)
        obs, rew, _, trunc, _ = env.step(a)
        for i, s in enumerate(singles):
            o, r = (s.reset()[0], 0.0) if done[i] else s.step(a[i])[:2]
            assert np.array_equal(obs[i], o) and rew[i] == r
        done = trunc


def test_bad_actions_and_options():
    env = WakedFarmVectorEnv(2, "paper_13", **SHORT)
    with pytest.raises(ValueError, match="reset_mask"):
        env.reset(seed=0, options={"reset_mask": np.array([True, False])})  # first reset must be full
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"actions: expected shape \(2, 9\), got \(9,\)"):
        env.step(np.zeros(9))
    bad = np.zeros((2, 9))
    bad[1, 3] = np.nan
    with pytest.raises(ValueError, match="NaN or inf"):
        env.step(bad)
    with pytest.raises(ValueError, match="actions: expected real numbers in .*got dtype bool"):
        env.step(np.zeros((2, 9), dtype=bool))
    with pytest.raises(ValueError, match="reset_mask"):
        env.reset(options={"reset_mask": np.array([1, 0])})
    with pytest.raises(ValueError, match="reset_mask"):
        env.reset(options={"reset_mask": np.zeros(2, bool)})
    with pytest.raises(ValueError, match="seed"):
        env.reset(seed=[1, 2, 3])
    with pytest.raises(ValueError, match=r"autoreset_mode: .*'next_step', 'same_step', 'disabled', got 'nextstp'"):
        WakedFarmVectorEnv(2, "paper_13", autoreset_mode="nextstp")


@pytest.mark.parametrize(
    ("given", "mode"),
    [("next_step", AutoresetMode.NEXT_STEP), ("SAME_STEP", AutoresetMode.SAME_STEP), ("Disabled", AutoresetMode.DISABLED),
     ("NextStep", AutoresetMode.NEXT_STEP), (AutoresetMode.DISABLED, AutoresetMode.DISABLED)],
)
def test_autoreset_mode_as_string(given, mode):
    env = gym.make_vec(ENV_ID, num_envs=2, vectorization_mode="vector_entry_point", autoreset_mode=given, **SHORT)
    assert env.unwrapped.autoreset_mode is mode and env.metadata["autoreset_mode"] is mode


def test_disabled_autoreset_is_reset_by_mask():
    """DISABLED: a finished sub-env waits for reset(options={"reset_mask": ...}); the others go on,
    and the reset one restarts exactly as the same sub-env of a fresh vector env would."""
    env = WakedFarmVectorEnv(3, "train_3x3_short", autoreset_mode="disabled", episode_s=0.3, eval_start_s=0.0)
    env.reset(seed=0)
    env.reset(seed=[None, 5, None], options={"reset_mask": np.array([False, True, False])})
    for _ in range(3):
        obs, reward, term, trunc, info = env.step(np.zeros((3, 9)))
    assert trunc.all() and "final_obs" not in info
    with pytest.raises(RuntimeError, match=r"sub-envs \[0, 1, 2\] have ended .*reset_mask"):
        env.step(np.zeros((3, 9)))
    mask = np.array([True, False, False])
    obs, info = env.reset(seed=[7, None, None], options={"reset_mask": mask})
    assert info["_time_s"].tolist() == [True, False, False] and info["time_s"][0] == 0.0
    assert info["reward_tracking"][0] == 0.0 and info["_reward_tracking"][0]
    fresh, _ = WakedFarmVectorEnv(3, "train_3x3_short", episode_s=0.3, eval_start_s=0.0).reset(seed=7)
    assert np.array_equal(obs[0], fresh[0])
    with pytest.raises(RuntimeError, match=r"sub-envs \[1, 2\] have ended"):
        env.step(np.zeros((3, 9)))
    env.reset(options={"reset_mask": ~mask})
    _, _, _, trunc, _ = env.step(np.zeros((3, 9)))
    assert not trunc.any()


def test_reset_and_step_infos_have_the_same_keys():
    for mode in AutoresetMode:
        env = WakedFarmVectorEnv(2, "paper_13", autoreset_mode=mode, **SHORT)
        _, reset_info = env.reset(seed=0)
        _, _, _, _, step_info = env.step(np.zeros((2, 9)))
        assert set(reset_info) == set(step_info), mode


def test_failed_init_closes_quietly(monkeypatch):
    """gymnasium 1.2.2's VectorEnv.__del__ closes even an env whose __init__ raised."""
    caught = []
    monkeypatch.setattr(sys, "unraisablehook", caught.append)
    with pytest.raises(ValueError, match="wind_sped_m_s") as excinfo:
        WakedFarmVectorEnv(2, "paper_13", wind_sped_m_s=12.0)
    del excinfo  # the traceback holds the half-built env
    gc.collect()
    assert [str(c.exc_value) for c in caught] == []


def test_vector_render_rgb_array():
    env = WakedFarmVectorEnv(2, "paper_13", render_mode="rgb_array", **SHORT)
    env.reset(seed=0)
    for _ in range(5):
        env.step(env.action_space.sample())
    frames = env.render()
    assert len(frames) == 2
    for f in frames:
        assert f.dtype == np.uint8 and f.ndim == 3 and f.shape[2] == 3
    env.close()


def test_sync_vectorisation_of_the_single_env_agrees():
    native = gym.make_vec(ENV_ID, num_envs=2, vectorization_mode="vector_entry_point", **SHORT)
    sync = gym.make_vec(ENV_ID, num_envs=2, vectorization_mode="sync", **SHORT)
    a, _ = native.reset(seed=3)
    b, _ = sync.reset(seed=3)
    assert np.array_equal(a, b)
    rng = np.random.default_rng(0)
    for _ in range(20):
        act = actions(rng, 2)
        a, ra, *_ = native.step(act)
        b, rb, *_ = sync.step(act)
        assert np.array_equal(a, b) and np.array_equal(ra, rb)


def test_big_batch_sub_envs_equal_single_envs():
    """A batch of 20 farms: the picked sub-envs are bitwise the single envs."""
    b, seed = 20, 40
    venv = WakedFarmVectorEnv(b, "train_3x3_short", **SHORT)
    picks = (0, 7, 19)
    singles = {i: WakedFarmEnv("train_3x3_short", **SHORT) for i in picks}
    obs, _ = venv.reset(seed=seed)
    for i, env in singles.items():
        assert np.array_equal(obs[i], env.reset(seed=seed + i)[0])
    rng = np.random.default_rng(5)
    for _ in range(30):
        a = actions(rng, b)
        obs, rew, *_ = venv.step(a)
        for i, env in singles.items():
            o, r, *_ = env.step(a[i])
            assert np.array_equal(obs[i], o) and rew[i] == r


def test_info_keys_select_the_info_and_change_nothing_else():
    full = WakedFarmVectorEnv(2, "paper_13", autoreset_mode="same_step", episode_s=2.0, eval_start_s=0.5, signal_start_s=1.0)
    some = WakedFarmVectorEnv(2, "paper_13", autoreset_mode="same_step", info_keys=("power_w", "reward_tracking"),
                              episode_s=2.0, eval_start_s=0.5, signal_start_s=1.0)
    none = WakedFarmVectorEnv(2, "paper_13", autoreset_mode="same_step", info_keys=(),
                              episode_s=2.0, eval_start_s=0.5, signal_start_s=1.0)
    outs = [env.reset(seed=4) for env in (full, some, none)]
    assert set(outs[1][1]) == {"power_w", "_power_w", "reward_tracking", "_reward_tracking"} and outs[2][1] == {}
    for _ in range(25):
        a = np.full((2, 9), 0.3)
        (of, rf, _, tf, inf_), (os_, rs, _, ts, ins), (on, rn, _, tn, inn) = (env.step(a) for env in (full, some, none))
        assert np.array_equal(of, os_) and np.array_equal(of, on) and np.array_equal(rf, rn) and np.array_equal(tf, tn)
        assert np.array_equal(ins["power_w"], inf_["power_w"])
        assert set(inn) <= {"final_obs", "_final_obs", "final_info", "_final_info"}
    with pytest.raises(ValueError, match="info_keys: unknown"):
        WakedFarmVectorEnv(1, "paper_13", info_keys=("power",))
    with pytest.raises(ValueError, match="the string"):
        WakedFarmVectorEnv(1, "paper_13", info_keys="power_w")


@pytest.mark.parametrize("backend", ["numba", "numpy"])
@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
def test_info_and_obs_are_not_overwritten_by_later_steps(mode, backend):
    """The info holds views of the core's blocks, not copies; later steps, a partial reset and
    autoresets (some sub-envs ending mid-run) must leave every array already handed out unchanged."""
    from apc_env.core import SimParams

    env = WakedFarmVectorEnv(3, "train_3x3_short", autoreset_mode=mode, episode_s=0.8, eval_start_s=0.0,
                             sim=SimParams(backend=backend))
    rng = np.random.default_rng(3)
    env.reset(seed=1)
    kept = []
    for _ in range(2):
        obs, reward, _, _, info = env.step(actions(rng, 3))
        arrays = {k: v for k, v in info.items() if isinstance(v, np.ndarray) and v.dtype != object}
        kept.append((obs, reward, arrays, {k: np.copy(v) for k, v in arrays.items()}, obs.copy(), reward.copy()))
    env.reset(seed=5, options={"reset_mask": np.array([True, False, False])})  # farm 0 two steps behind
    for _ in range(12):
        obs, reward, _, _, info = env.step(actions(rng, 3))
        arrays = {k: v for k, v in info.items() if isinstance(v, np.ndarray) and v.dtype != object}
        kept.append((obs, reward, arrays, {k: np.copy(v) for k, v in arrays.items()}, obs.copy(), reward.copy()))
    for obs, reward, arrays, saved, obs0, reward0 in kept:
        assert np.array_equal(obs, obs0) and np.array_equal(reward, reward0)
        for key, value in arrays.items():
            assert np.array_equal(value, saved[key]), key


def _mixed_bases():
    """Four scenarios of the 3 x 3 layout that differ in episode length, set points (held or
    interpolated), SCADA delay and noise, randomisation, direction turns and outages."""
    from apc_env.scenario import load_scenario

    return [load_scenario("paper_13", episode_s=3.0, eval_start_s=0.0, signal_start_s=1.0),
            load_scenario("test_field_scada", episode_s=4.0, eval_start_s=0.0, signal_start_s=1.5),
            load_scenario("train_field", episode_s=2.5, eval_start_s=0.0),
            load_scenario("test_field_outage", episode_s=3.5, eval_start_s=0.0, signal_start_s=1.0)]


@pytest.mark.parametrize("mode, backend", [("same_step", "numba"), ("next_step", "numba"), ("same_step", "numpy")])
def test_one_batch_of_several_scenarios_equals_each_alone(mode, backend):
    """A vector env whose sub-envs play different scenarios (one list entry each) gives every
    sub-env bitwise what a vector env of its scenario alone gives it, through episode ends of
    different lengths and autoresets: turning and fixed directions, held and interpolated set
    points, SCADA delays and noise side by side; on both backends."""
    from apc_env.core import SimParams

    bases = _mixed_bases()
    order = [0, 1, 2, 3, 1, 0, 2]  # sub-env i plays bases[order[i]]
    seeds = [11, 12, 13, 14, 15, 16, 17]
    sim = SimParams(backend=backend)
    mixed = WakedFarmVectorEnv(len(order), [bases[k] for k in order], autoreset_mode=mode, sim=sim)
    assert list(mixed._batch.n_steps) == [bases[k].n_steps for k in order]
    alone = {k: WakedFarmVectorEnv(order.count(k), bases[k], autoreset_mode=mode, sim=sim) for k in range(len(bases))}
    rows = {k: [i for i, o in enumerate(order) if o == k] for k in alone}
    out_m = mixed.reset(seed=seeds)
    outs = {k: env.reset(seed=[seeds[i] for i in rows[k]]) for k, env in alone.items()}

    def check(m, parts, what):
        for k, (part, idx) in ((k, (parts[k], rows[k])) for k in parts):
            for pos, value in enumerate(part):
                got = m[pos]
                if isinstance(value, dict):
                    for key, v in value.items():
                        if key in ("final_obs", "final_info"):
                            continue
                        assert np.array_equal(np.asarray(got[key])[idx], np.asarray(v), equal_nan=True), (what, k, key)
                else:
                    assert np.array_equal(np.asarray(got)[idx], np.asarray(value)), (what, k, pos)

    check(out_m, outs, "reset")
    rng = np.random.default_rng(0)
    for t in range(50):  # past every episode's end (25 to 40 steps)
        action = rng.uniform(-1.0, 1.0, (len(order), 9)).astype(np.float32)
        out_m = mixed.step(action)
        outs = {k: env.step(action[rows[k]]) for k, env in alone.items()}
        check(out_m, outs, f"step {t}")


def test_a_batch_of_several_layouts_is_refused():
    with pytest.raises(ValueError, match="different farm layouts"):
        WakedFarmVectorEnv(2, ["paper_13", "test_easy_4x2"], **SHORT)
    with pytest.raises(ValueError, match="one scenario or a list of 3"):
        WakedFarmVectorEnv(3, ["paper_13", "paper_14"], **SHORT)
