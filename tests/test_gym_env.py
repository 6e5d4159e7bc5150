"""The single-agent Gymnasium env: registration, spaces, checker, actions, reward, info, render."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import apc_env  # noqa: F401  (registration on import)
from apc_env.core import SimParams
from apc_env.envs import WakedFarmEnv, action_to_demand, demand_to_action
from apc_env.scenario import load_scenario, scenarios_dir

from apc_env.envs.episodes import REWARD_INFO_KEYS, REWARD_INFO_KEYS_V0
from apc_env.registration import ENV_ID, ENV_ID_V0
from apc_env.scoring import step_reward

SHORT = {"episode_s": 20.0, "eval_start_s": 0.0}  # 200 steps
P_RATED = 5e6

# The info contract of docs/results.md, typed out here so that the test checks the contract, not the code.
DESIGN_TURBINE_KEYS = {
    "power_w", "power_demand_w", "thrust_n", "rotor_speed_rpm", "pitch_deg", "gen_torque_nm",
    "wind_speed_m_s", "wind_speed_est_m_s", "available_power_w", "saturated", "in_service",
}
DESIGN_FARM_KEYS = {"farm_power_w", "farm_reference_w", "time_s"}
REWARD_KEYS = set(REWARD_INFO_KEYS)


def make(**kw) -> gym.Env:
    return gym.make(ENV_ID, **{**SHORT, **kw})


# ----------------------------------------------------------------------------- registration


def test_registered_spec():
    spec = gym.spec(ENV_ID)
    assert spec.entry_point == "apc_env.envs.gym_env:WakedFarmEnv"
    assert spec.vector_entry_point == "apc_env.envs.vector_env:WakedFarmVectorEnv"
    assert spec.max_episode_steps is None


def test_make_default_and_named_scenarios():
    env = gym.make(ENV_ID)
    assert env.unwrapped.base_scenario.name == "paper_13"
    env = gym.make(ENV_ID, scenario="paper_12.75")
    obs, info = env.reset(seed=0)
    assert env.unwrapped.scenario.name == "paper_12.75"
    assert env.observation_space.shape == (90,) and env.observation_space.dtype == np.float32
    assert env.action_space == gym.spaces.Box(-1, 1, (9,), np.float32)
    assert obs.shape == (90,) and obs.dtype == np.float32
    assert env.observation_space.contains(obs)


def test_scenario_as_path_and_object():
    path = scenarios_dir() / "paper_14.yaml"
    assert make(scenario=str(path)).unwrapped.base_scenario.wind.wind_speed_m_s == 14.0
    sc = load_scenario("paper_14", wind_speed_m_s=11.0)
    assert make(scenario=sc).unwrapped.base_scenario.wind.wind_speed_m_s == 11.0


def test_overrides_reach_the_scenario():
    env = make(wind_speed_m_s=12.0, wind_direction_deg=260.0, turbulence_intensity=0.07, rows=2, cols=4, spacing_d=6.0)
    env.reset(seed=0)
    sc = env.unwrapped.scenario
    assert (sc.wind.wind_speed_m_s, sc.wind.wind_direction_deg, sc.wind.turbulence_intensity) == (12.0, 260.0, 0.07)
    assert env.action_space.shape == (8,) and env.observation_space.shape == (9 * 8 + 9,)
    xy = env.unwrapped.turbine_xy_m
    assert xy.shape == (8, 2)
    np.testing.assert_allclose(xy[5], [1 * 6 * 126.0, 1 * 6 * 126.0])  # row 5 // 4 = 1, column 5 % 4 = 1
    assert sc.n_steps == 200


def test_bad_override_key_names_it():
    with pytest.raises(ValueError, match="wind_sped_m_s"):
        make(wind_sped_m_s=12.0)
    with pytest.raises(ValueError, match="wind_speed_m_s"):
        make(wind_speed_m_s=40.0)


def test_sim_with_other_control_step_is_refused():
    with pytest.raises(ValueError, match="control_dt_s"):
        WakedFarmEnv("paper_13", sim=SimParams(control_dt_s=0.2), **SHORT)


# ----------------------------------------------------------------------------- checkers


def headless(monkeypatch: pytest.MonkeyPatch) -> None:
    """No display, whatever machine the suite runs on."""
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.setattr("sys.platform", "linux")


def test_gymnasium_env_checker(monkeypatch):
    """The full checker, no skip flags, on an env made through gymnasium.make: it rebuilds the
    env from its spec for every declared render mode and renders each, ``human`` too on this
    headless machine. The only warning allowed is ours, once, that human mode has no display."""
    headless(monkeypatch)
    env = make(render_mode="rgb_array")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped)
    messages = [str(w.message) for w in caught]
    assert len(messages) == 1 and "needs a display" in messages[0], messages


@pytest.mark.parametrize("mode", ["shares", "shares_ccl"])
def test_gymnasium_env_checker_in_the_shares_modes(mode, monkeypatch):
    """The full checker in the allocation action modes, as above: only the display warning."""
    headless(monkeypatch)
    env = make(render_mode="rgb_array", action_mode=mode)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped)
    messages = [str(w.message) for w in caught]
    assert len(messages) == 1 and "needs a display" in messages[0], messages


def test_make_passive_checker_is_quiet():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        env = make(scenario="train_3x3_short", episode_s=5.0, eval_start_s=0.0)
        env.reset(seed=1)
        for _ in range(5):
            env.step(env.action_space.sample())


# ----------------------------------------------------------------------------- actions


def test_action_mapping_helpers():
    a = np.array([-1.0, 0.0, 1.0, 3.0, -7.0])
    np.testing.assert_allclose(action_to_demand(a), [0.0, 2.5e6, 5e6, 5e6, 0.0])
    np.testing.assert_allclose(demand_to_action([0.0, 2.5e6, 5e6]), [-1.0, 0.0, 1.0])
    np.testing.assert_allclose(action_to_demand(demand_to_action([1.2e6, 3.3e6])), [1.2e6, 3.3e6])


@pytest.mark.parametrize(
    ("action", "message"),
    [
        (np.zeros(8), r"action: expected shape \(9,\), got \(8,\)"),
        (np.zeros((1, 9)), r"action: expected shape \(9,\), got \(1, 9\)"),
        (np.r_[np.zeros(8), np.nan], "action contains NaN or inf"),
        (np.r_[np.zeros(8), np.inf], "action contains NaN or inf"),
        (np.r_[np.zeros(8), -np.inf], "action contains NaN or inf"),
        (np.zeros(9, dtype=bool), "action: expected real numbers in \\[-1, 1\\], got dtype bool"),
        (np.zeros(9, dtype=complex), "got dtype complex128"),
        (["0"] * 9, "got dtype <U1"),
    ],
)
def test_bad_actions_raise(action, message):
    env = make()
    env.reset(seed=0)
    with pytest.raises(ValueError, match=message):
        env.step(action)


def test_a_rejected_action_steps_nothing():
    """A NaN anywhere in the action raises before the farm moves: the next good step equals the
    first step of an env that never saw the bad action (the compiled conversion stops first)."""
    a, b = make(), make()
    a.reset(seed=5)
    b.reset(seed=5)
    good = np.linspace(-0.5, 0.5, 9)
    with pytest.raises(ValueError, match="action contains NaN or inf"):
        a.step(np.r_[good[:8], np.nan])
    oa, ra, *_, ia = a.step(good)
    ob, rb, *_, ib = b.step(good)
    assert np.array_equal(oa, ob) and ra == rb and ia["time_s"] == ib["time_s"]


def test_out_of_range_actions_are_clipped():
    a, b = make(), make()
    a.reset(seed=3)
    b.reset(seed=3)
    big = np.array([5.0, -3.0, 1.0, -1.0, 2.0, 0.5, -0.5, 1.5, -9.0])
    for _ in range(20):
        oa, ra, *_, ia = a.step(big)
        ob, rb, *_, ib = b.step(np.clip(big, -1, 1))
        assert np.array_equal(oa, ob) and ra == rb
    np.testing.assert_allclose(ia["power_demand_w"], action_to_demand(np.clip(big, -1, 1)))


def test_step_before_reset_and_after_end():
    env = WakedFarmEnv("paper_13", episode_s=0.5, eval_start_s=0.0)
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(9))
    env.reset(seed=0)
    for k in range(5):
        _, _, terminated, truncated, info = env.step(np.zeros(9))
        assert terminated is False
        assert truncated is (k == 4)
    assert info["time_s"] == pytest.approx(0.5)
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(9))
    env.reset()
    env.step(np.zeros(9))


# ----------------------------------------------------------------------------- info, reward, obs


def test_info_keys_exactly_as_design():
    """DESIGN's keys plus the reward terms, the same at reset (terms 0.0) and at every step:
    TorchRL sizes its specs from reset's info."""
    env = make(scenario="test_easy_4x2")
    n = 8
    _, info = env.reset(seed=0)
    assert set(info) == DESIGN_TURBINE_KEYS | DESIGN_FARM_KEYS | REWARD_KEYS
    for key in REWARD_KEYS:
        assert type(info[key]) is float and info[key] == 0.0, key
    for _ in range(3):
        _, _, _, _, info = env.step(env.action_space.sample())
        assert set(info) == DESIGN_TURBINE_KEYS | DESIGN_FARM_KEYS | REWARD_KEYS
        for key in DESIGN_TURBINE_KEYS:
            assert isinstance(info[key], np.ndarray) and info[key].shape == (n,), key
        assert info["saturated"].dtype == bool
        for key in DESIGN_FARM_KEYS | REWARD_KEYS:
            assert type(info[key]) is float, key
    assert info["time_s"] == pytest.approx(0.3)
    assert info["farm_power_w"] == pytest.approx(info["power_w"].sum())


def test_info_is_not_overwritten_by_later_steps():
    env = make()
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.full(9, 0.3))
    saved = {k: np.copy(v) for k, v in info.items()}
    for _ in range(15):
        env.step(np.full(9, -0.9))
    for k, v in saved.items():
        assert np.array_equal(info[k], v), k


def test_starting_state_is_uniform_dispatch_of_the_reference():
    env = make(scenario="paper_12.75")
    _, info = env.reset(seed=0)
    ref0 = env.unwrapped.scenario.farm_reference_w(0.0)
    assert info["farm_reference_w"] == pytest.approx(ref0) == pytest.approx(0.5 * 9 * P_RATED)
    np.testing.assert_allclose(info["power_demand_w"], ref0 / 9)
    assert info["time_s"] == 0.0


def test_reward_terms():
    """v1: the score's per-step form, each term in info, from the info before and after the step."""
    env = make(scenario="train_3x3_short", episode_s=5.0, eval_start_s=0.0)
    _, prev = env.reset(seed=2)
    for _ in range(10):
        _, reward, _, _, info = env.step(env.action_space.sample())
        want = step_reward(
            np.array([info["farm_reference_w"] - info["farm_power_w"]]), 9 * P_RATED, info["thrust_n"][None],
            prev["thrust_n"][None], info["pitch_deg"][None], prev["pitch_deg"][None], 0.1,
        )
        for key in REWARD_INFO_KEYS:
            assert info[key] == pytest.approx(want[key][0], rel=1e-9, abs=1e-12), key
            assert info[key] <= 0.0
        assert reward == pytest.approx(want["reward"][0], rel=1e-9)
        prev = info
    with pytest.raises(ValueError, match="thrust_weight: only v0"):
        make(thrust_weight=0.5)


def test_v0_keeps_its_observation_and_reward():
    with pytest.warns(DeprecationWarning, match="out of date"):
        env = gym.make(ENV_ID_V0, scenario="train_3x3_short", thrust_weight=0.5, episode_s=5.0, eval_start_s=0.0)
    obs, _ = env.reset(seed=2)
    assert obs.shape == (80,) and env.unwrapped.version == 0
    for _ in range(10):
        _, reward, _, _, info = env.step(env.action_space.sample())
        e = info["farm_reference_w"] - info["farm_power_w"]
        tracking = -((e / (9 * P_RATED)) ** 2)
        thrust = -0.5 * np.std(info["thrust_n"]) / 1e6
        assert set(REWARD_INFO_KEYS_V0) <= set(info)
        assert info["reward_tracking"] == pytest.approx(tracking, rel=1e-12, abs=1e-15)
        assert info["reward_thrust"] == pytest.approx(thrust, rel=1e-12)
        assert reward == pytest.approx(tracking + thrust, rel=1e-12)


def test_observation_decodes_to_the_info_values():
    env = make(scenario="train_3x3_short", episode_s=20.0, eval_start_s=0.0, signal_start_s=3.0)
    obs, info = env.reset(seed=5)
    layout = env.unwrapped.obs_layout
    assert (layout.n_turbines, layout.rated_power_w, layout.control_dt_s) == (9, P_RATED, 0.1)
    sc = env.unwrapped.scenario
    for k in range(1, 61):
        obs, _, _, _, info = env.step(env.action_space.sample())
        d = layout.decode(obs)
        for key in ("power_w", "power_demand_w", "thrust_n", "wind_speed_est_m_s", "available_power_w"):
            np.testing.assert_allclose(d[key], info[key], rtol=1e-6, atol=1e-6 * P_RATED, err_msg=key)
        np.testing.assert_allclose(d["rotor_speed_rad_s"], info["rotor_speed_rpm"] * np.pi / 30, rtol=1e-6)
        np.testing.assert_allclose(np.rad2deg(d["pitch_rad"]), info["pitch_deg"], rtol=1e-5, atol=1e-5)
        assert np.array_equal(d["saturated"], info["saturated"])
        farm_scale = 9 * P_RATED
        assert d["farm_reference_w"] == pytest.approx(info["farm_reference_w"], abs=1e-6 * farm_scale)
        assert d["farm_power_w"] == pytest.approx(info["farm_power_w"], abs=1e-6 * farm_scale)
        assert d["farm_error_w"] == pytest.approx(info["farm_reference_w"] - info["farm_power_w"], abs=1e-6 * farm_scale)
        for lag in (1, 10, 50):
            expected = sc.farm_reference_w(max(k - lag, 0) * 0.1)
            assert d[f"reference_lag{lag}_w"] == pytest.approx(expected, abs=1e-6 * farm_scale)
        assert d["time_fraction"] == pytest.approx(k / 200)
        assert bool(d["signal_started"]) == (k >= 30)


def test_decode_batches_and_encode_inverts_it():
    env = make()
    obs, _ = env.reset(seed=0)
    layout = env.unwrapped.obs_layout
    batch = np.stack([obs, env.step(np.full(9, 0.9))[0], env.step(np.full(9, -0.9))[0]])
    d = layout.decode(batch)
    assert d["power_w"].shape == (3, 9) and d["saturated"].dtype == bool
    assert d["farm_reference_w"].shape == (3,) and d["signal_started"].shape == (3,)
    np.testing.assert_allclose(layout.encode(**d), batch, rtol=1e-6, atol=1e-7)
    one = layout.decode(obs)
    assert one["power_w"].shape == (9,) and np.shape(one["farm_power_w"]) == ()
    with pytest.raises(ValueError, match="obs"):
        layout.decode(obs[:-1])
    assert len(layout.names) == layout.size == 90
    assert layout.index("pitch_rad", 4) == 4 * 9 + 4
    assert layout.index("farm_error_w") == 9 * 9 + 2


def test_random_scenario_is_drawn_at_reset():
    env = make(scenario="train_3x3_short", episode_s=5.0, eval_start_s=0.0)
    assert env.unwrapped.base_scenario.is_random
    env.reset(seed=0)
    first = env.unwrapped.scenario
    assert not first.is_random
    env.reset()
    second = env.unwrapped.scenario
    assert first.wind.wind_speed_m_s != second.wind.wind_speed_m_s
    env.reset(seed=0)
    assert env.unwrapped.scenario == first


# ----------------------------------------------------------------------------- render


def test_rgb_array_render():
    env = make(render_mode="rgb_array")
    env.reset(seed=0)
    for _ in range(30):
        env.step(env.action_space.sample())
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
    assert frame.shape[0] > 100 and frame.shape[1] > 100
    assert frame.std() > 0  # something was drawn
    env.close()


def test_render_without_mode_warns_and_returns_none():
    env = WakedFarmEnv("paper_13", **SHORT)
    env.reset(seed=0)
    with pytest.warns(UserWarning, match="render_mode"):
        assert env.render() is None


def test_human_render_without_a_display_warns_once(monkeypatch):
    """Built headless; render() warns once, then draws nothing and returns None."""
    headless(monkeypatch)
    env = make(render_mode="human")
    env.reset(seed=0)
    with pytest.warns(UserWarning, match="needs a display"):
        assert env.render() is None
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        env.step(env.action_space.sample())
        assert env.render() is None
    env.close()
    with pytest.raises(ValueError, match="render_mode"):
        WakedFarmEnv("paper_13", render_mode="ansi", **SHORT)


def test_render_follows_the_state_and_the_episode():
    """The cached layers never go stale: every frame equals the frame drawn again with the
    caches dropped (background, field layer, field), across steps within a wake tick, a wake
    tick and a reset to another wind."""
    env = make(scenario="train_3x3_short", render_mode="rgb_array", episode_s=20.0, eval_start_s=0.0)
    inner = env.unwrapped
    env.reset(seed=1)
    rng = np.random.default_rng(0)

    def redrawn() -> np.ndarray:
        renderer = inner._renderer
        renderer._background_key = None
        renderer._fields.clear()
        return renderer.frame(inner._batch, 0, inner._history)

    frames = []
    for k in range(25):
        env.step(rng.uniform(-1, 1, 9))
        if k in (3, 4, 12):
            frames.append(env.render())
            assert np.array_equal(frames[-1], redrawn()), k
    assert not np.array_equal(frames[0], frames[1])  # the turbines and the clock move every step
    wind = inner.scenario.wind
    env.reset(seed=2)
    assert inner.scenario.wind != wind
    frame = env.render()
    assert np.array_equal(frame, redrawn())


def test_rgb_array_frame_is_cheaper_than_a_full_draw():
    """The issue's target is 30 frames/s at the default size, a frame per step (``apc-bench
    bench`` measures it). On a shared machine the suite asserts a ratio instead of a rate:
    a frame, step included, costs under half a full redraw of the same figure (the renderer
    before the cached layers and sprites redrew everything, and more, at every frame)."""
    import time

    env = make(render_mode="rgb_array")
    env.reset(seed=0)
    env.render()
    canvas = env.unwrapped._renderer.canvas
    frame_s, draw_s = [], []
    for _ in range(5):  # interleaved, the best of each, so that the machine's load cancels
        # (a frame restores the whole canvas, so the full draws in between change no frame)
        t0 = time.perf_counter()
        for _ in range(4):
            env.step(np.zeros(9))
            env.render()
        t1 = time.perf_counter()
        canvas.draw()
        t2 = time.perf_counter()
        frame_s.append((t1 - t0) / 4)
        draw_s.append(t2 - t1)
    assert min(frame_s) < 0.5 * min(draw_s), (min(frame_s), min(draw_s))


# ----------------------------------------------------------------------------- plumbing


def test_farm_model_is_shared():
    a, b = make(), make(scenario="paper_14")
    assert a.unwrapped.model is b.unwrapped.model
    c = WakedFarmEnv("paper_13", sim=SimParams(n_substeps=2), **SHORT)
    assert c.model is not a.unwrapped.model


def test_bench_quick_smoke(capsys):
    from apc_env.app.bench import run_bench

    rows = run_bench(quick=True)
    names = {r["what"] for r in rows}
    assert {"core, 1 farm", "single env via gymnasium.make", "vector env, 64 farms, default (auto)",
            "PettingZoo parallel env", "env reset, paper_13"} <= names
    assert any(n.startswith("vector env, 64 farms, busy") for n in names)  # the busy-machine rows ran
    shares = [r for r in rows if "ran threaded" in r["what"]]
    assert len(shares) == 2 and all(r["value"] == 0.0 for r in shares)  # 64 farms: "auto" is serial
    assert all(r["value"] > 0 for r in rows if r not in shares)
    assert "| single env via gymnasium.make |" in capsys.readouterr().out
