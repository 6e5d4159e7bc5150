"""The baselines through the real env, and their control laws against hand-computed updates.

Laws (Gonzalez Silva et al., ECC 2021): uniform P_dem,i = P_ref / N; proportional P_dem,i =
P_ref P_avail,i / sum_j P_avail,j; CCL u_P(k) = u_P(k-1) + e(k) / N with e = P_ref - P_farm
(K_I = 1 / (T_s N)), anti-windup when every turbine is saturated; TCL e_T = (W / M - I) F_T,
zero for saturated turbines, e_I(k) = e_I(k-1) + e_T T_s, Delta P_T = 0.5 e_I.
"""

from __future__ import annotations

import numpy as np
import pytest

from apc_env.envs import WakedFarmEnv
from apc_env.app import evaluate
from apc_env.scenario import load_scenario
from apc_env.envs.observation import ObservationLayout
from baselines import BASELINES, make_baseline
from baselines.ccl_tcl import THRUST_GAIN_W_PER_N_S

RATED_W = 5e6
N = 9
DT = 0.1


@pytest.fixture(scope="module")
def short_scenario():
    """paper_13 shortened: the AGC signal (and the farm loops) start at 20 s, episode 60 s."""
    return load_scenario("paper_13", episode_s=60, eval_start_s=20, signal_start_s=20)


@pytest.fixture(scope="module")
def env(short_scenario):
    e = WakedFarmEnv(scenario=short_scenario)
    yield e
    e.close()


@pytest.fixture(scope="module")
def layout(env):
    return env.unwrapped.obs_layout


def run_policy(env, name, n_steps=300, seed=0):
    """Step ``name`` through the env; per step the decoded obs it acted on and the info after."""
    policy = make_baseline(name, env.unwrapped.obs_layout)
    obs, _ = env.reset(seed=seed)
    state, start = None, np.array([True])
    seen, infos = [], []
    for _ in range(n_steps):
        action, state = policy.predict(obs, state=state, episode_start=start)
        start[:] = False
        seen.append(env.unwrapped.obs_layout.decode(obs))
        obs, _, _, _, info = env.step(action)
        infos.append(info)
    return seen, infos


def crafted_obs(layout, *, reference_w=30e6, farm_power_w=29.1e6, saturated=None, thrust_n=None,
                available_w=None, signal_started=True, next_w=None):
    """An observation with chosen farm error, saturation flags and thrusts (other values plausible)."""
    n = layout.n_turbines
    saturated = np.zeros(n, bool) if saturated is None else np.asarray(saturated, bool)
    thrust_n = np.linspace(250e3, 450e3, n) if thrust_n is None else np.asarray(thrust_n, float)
    available_w = np.full(n, 4e6) if available_w is None else np.asarray(available_w, float)
    privileged = {}
    if layout.privileged:
        privileged = dict(wind_speed_m_s=np.full(n, 12.0), rotor_speed_exact_rad_s=np.full(n, 1.267),
                          gen_speed_filt_rad_s=np.full(n, 1.267 * 97),
                          gen_torque_nm=np.full(n, 3.0e4))
    return layout.encode(**privileged,
        power_w=np.full(n, farm_power_w / n), power_demand_w=np.full(n, reference_w / n), thrust_n=thrust_n,
        rotor_speed_rad_s=np.full(n, 1.267), pitch_rad=np.full(n, 0.1), wind_speed_est_m_s=np.full(n, 12.0),
        available_power_w=available_w, saturated=saturated, farm_reference_w=reference_w, farm_power_w=farm_power_w,
        reference_lag1_w=reference_w, reference_lag10_w=reference_w, reference_lag50_w=reference_w,
        time_fraction=0.5, signal_started=signal_started, farm_reference_next_w=reference_w if next_w is None else next_w,
    )


def demand_of(action):
    return (np.asarray(action, float) + 1.0) * 0.5 * RATED_W


# --------------------------------------------------------------------------- through the env


def test_uniform_applies_reference_over_n(env):
    seen, infos = run_policy(env, "uniform", n_steps=300)  # crosses the signal start at 20 s
    for meas, info in zip(seen, infos):
        np.testing.assert_allclose(info["power_demand_w"], meas["farm_reference_w"] / N, rtol=0, atol=2.0)
    refs = [m["farm_reference_w"] for m in seen]
    assert np.ptp(refs) > 1e5, "the reference must move, or the test checks nothing"


def test_proportional_follows_available_power_and_sums_to_reference(env):
    seen, infos = run_policy(env, "proportional", n_steps=250)
    spread = 0.0
    for meas, info in zip(seen, infos):
        demand = info["power_demand_w"]
        avail = meas["available_power_w"]
        np.testing.assert_allclose(demand.sum(), meas["farm_reference_w"], rtol=1e-6)
        np.testing.assert_allclose(demand, meas["farm_reference_w"] * avail / avail.sum(), rtol=1e-5, atol=5.0)
        spread = max(spread, np.ptp(avail))
    assert spread > 1e5, "waked rows must have less available power, or proportional equals uniform"


def test_ccl_through_env_matches_its_law(env, short_scenario):
    """Before the signal the CCL is uniform; after it, each step adds e / N to the share."""
    seen, infos = run_policy(env, "ccl", n_steps=260)
    start_step = round(short_scenario.reference.signal_start_s / DT)
    u_p = 0.0
    for k, (meas, info) in enumerate(zip(seen, infos)):
        if meas["signal_started"]:
            u_p += meas["farm_error_w"] / N
        if k < start_step:
            assert u_p == 0.0
        np.testing.assert_allclose(info["power_demand_w"], meas["farm_reference_w"] / N + u_p, rtol=0, atol=3.0)
    assert u_p != 0.0


# --------------------------------------------------------------------------- crafted observations


def test_ccl_integrator_update(layout):
    policy = make_baseline("ccl", layout)
    obs = crafted_obs(layout, reference_w=30e6, farm_power_w=29.1e6)
    meas = layout.decode(obs)
    prev = np.array([[0.2e6]])
    action, state = policy.predict(obs, state=prev, episode_start=np.array([False]))
    expected_u = 0.2e6 + meas["farm_error_w"] / N  # K_I e T_s = e / N
    assert abs(meas["farm_error_w"] - 0.9e6) < 10.0
    np.testing.assert_allclose(state[0, 0], expected_u, rtol=1e-12)
    np.testing.assert_allclose(demand_of(action), meas["farm_reference_w"] / N + expected_u, atol=2.0)


def test_ccl_waits_for_the_signal(layout):
    policy = make_baseline("ccl", layout)
    obs = crafted_obs(layout, signal_started=False)
    _, state = policy.predict(obs, state=np.array([[0.1e6]]), episode_start=np.array([False]))
    assert state[0, 0] == 0.1e6


def test_ccl_anti_windup_when_all_saturated(layout):
    policy = make_baseline("ccl", layout)
    all_sat = np.ones(N, bool)
    prev = np.array([[0.5e6]])
    short = crafted_obs(layout, reference_w=30e6, farm_power_w=28e6, saturated=all_sat)  # e > 0
    _, state = policy.predict(short, state=prev, episode_start=np.array([False]))
    assert state[0, 0] == 0.5e6, "all saturated and under-producing: the integrator must hold"
    over = crafted_obs(layout, reference_w=30e6, farm_power_w=31e6, saturated=all_sat)  # e < 0
    _, state = policy.predict(over, state=prev, episode_start=np.array([False]))
    np.testing.assert_allclose(state[0, 0], 0.5e6 + layout.decode(over)["farm_error_w"] / N)
    assert state[0, 0] < 0.5e6
    one_free = all_sat.copy()
    one_free[0] = False  # with one unsaturated turbine the loop integrates again
    free = crafted_obs(layout, reference_w=30e6, farm_power_w=28e6, saturated=one_free)
    _, state = policy.predict(free, state=prev, episode_start=np.array([False]))
    assert state[0, 0] > 0.5e6


def test_ccl_tcl_thrust_error(layout):
    policy = make_baseline("ccl_tcl", layout)
    sat = np.zeros(N, bool)
    sat[[6, 8]] = True
    thrust = np.array([300, 320, 340, 420, 380, 400, 520, 500, 560], float) * 1e3
    obs = crafted_obs(layout, reference_w=30e6, farm_power_w=30e6, saturated=sat, thrust_n=thrust)
    meas = layout.decode(obs)
    action, state = policy.predict(obs, state=None)
    e_t = state[0, 1:] / DT  # from a zero integrator: e_I = e_T T_s
    assert np.all(e_t[sat] == 0.0), "saturated turbines leave the balancer (eq. 8)"
    free = ~sat
    assert abs(e_t[free].sum()) < 1e-6 * np.abs(e_t[free]).sum()
    f = meas["thrust_n"]
    np.testing.assert_allclose(e_t[free], f[free].mean() - f[free], rtol=1e-9)
    u_p = meas["farm_error_w"] / N
    np.testing.assert_allclose(state[0, 0], u_p, atol=1e-9)
    expected = meas["farm_reference_w"] / N + u_p + THRUST_GAIN_W_PER_N_S * state[0, 1:]
    np.testing.assert_allclose(demand_of(action), expected, atol=2.0)


def test_ccl_tcl_all_saturated_has_no_thrust_action(layout):
    policy = make_baseline("ccl_tcl", layout)
    obs = crafted_obs(layout, saturated=np.ones(N, bool))
    _, state = policy.predict(obs, state=None)
    assert np.all(state[0, 1:] == 0.0)


# --------------------------------------------------------------------------- the predict interface


def layout_for(name, layout):
    """The env's layout, or its privileged variant for a privileged baseline."""
    if not BASELINES[name].privileged:
        return layout
    return ObservationLayout(layout.n_turbines, layout.rated_power_w, layout.control_dt_s, privileged=True)


@pytest.mark.parametrize("name", [n for n in BASELINES if not hasattr(BASELINES[n], "bind")])  # planners: test_search.py
def test_predict_single_and_batched(layout, name):
    layout = layout_for(name, layout)
    policy = make_baseline(name, layout)
    obs = np.stack([
        crafted_obs(layout, farm_power_w=29e6),
        crafted_obs(layout, farm_power_w=31e6, saturated=np.arange(N) >= 6),
        crafted_obs(layout, reference_w=25e6, farm_power_w=25e6, available_w=np.linspace(5e6, 2e6, N)),
    ])
    batch_action, batch_state = policy.predict(obs)
    assert batch_action.shape == (3, N) and batch_action.dtype == np.float32
    for b in range(3):
        action, state = policy.predict(obs[b])
        assert action.shape == (N,)
        np.testing.assert_array_equal(action, batch_action[b])
        np.testing.assert_array_equal(np.asarray(state).reshape(-1), np.asarray(batch_state)[b].reshape(-1))


@pytest.mark.parametrize("name", ["ccl", "ccl_tcl"])
def test_episode_start_resets_state(layout, name):
    policy = make_baseline(name, layout)
    obs = np.stack([crafted_obs(layout), crafted_obs(layout)])
    fresh_action, fresh_state = policy.predict(obs, state=None)
    stale = np.full_like(fresh_state, 1e6)
    action, state = policy.predict(obs, state=stale, episode_start=np.array([True, False]))
    np.testing.assert_array_equal(action[0], fresh_action[0])
    np.testing.assert_array_equal(state[0], fresh_state[0])
    assert not np.array_equal(action[1], fresh_action[1]), "without episode_start the state carries over"


@pytest.mark.parametrize("name", list(BASELINES))
@pytest.mark.parametrize("shape", [(8 * N + 7,), (2, 8 * N + 9), (2, 3, 8 * N + 8), ()])
def test_wrong_observation_shape_raises(layout, name, shape):
    policy = make_baseline(name, layout_for(name, layout))
    with pytest.raises(ValueError, match="observation"):
        policy.predict(np.zeros(shape, np.float32))


def test_oracle_needs_the_privileged_observation(layout):
    with pytest.raises(ValueError, match="privileged observation"):
        make_baseline("oracle", layout)


def test_unknown_baseline(layout):
    with pytest.raises(ValueError, match="unknown baseline"):
        make_baseline("pid", layout)


# --------------------------------------------------------------------------- integration


def test_teq_ccl_ff_splits_the_next_set_point(layout):
    """teq_ccl_ff is teq_ccl on the next set point: the same demands when the set point holds, and
    demands that add up to the next set point's change more when it moves (the integrator, on the
    error now, is the same in both)."""
    teq, ff = make_baseline("teq_ccl", layout), make_baseline("teq_ccl_ff", layout)
    held = crafted_obs(layout, reference_w=30e6, farm_power_w=29.1e6)
    np.testing.assert_array_equal(ff.predict(held)[0], teq.predict(held)[0])
    moving = crafted_obs(layout, reference_w=30e6, farm_power_w=29.1e6, next_w=31.5e6)
    (a_teq, s_teq), (a_ff, s_ff) = teq.predict(moving), ff.predict(moving)
    np.testing.assert_array_equal(s_ff, s_teq)
    np.testing.assert_allclose(demand_of(a_ff).sum() - demand_of(a_teq).sum(), 1.5e6, rtol=1e-6)


def test_ccl_compensates_saturation_that_uniform_cannot():
    """paper_12.25, one seed, 1000 s: uniform saturates row 3 and loses the reference; CCL compensates."""
    uniform = evaluate("uniform", "paper_12.25", [0])[0].metrics
    ccl = evaluate("ccl", "paper_12.25", [0])[0].metrics
    row3 = uniform["saturated_fraction_per_turbine"][6:]
    assert min(row3) > 0.05, f"uniform should saturate row 3, got {row3}"
    assert ccl["tracking_rmse_w"] * 10 < uniform["tracking_rmse_w"], (ccl["tracking_rmse_w"], uniform["tracking_rmse_w"])


def test_equal_thrust_split_kernel_equals_numpy_bitwise():
    """The compiled equal-thrust split equals its numpy reference to the bit: winds in and outside the
    table, caps below zero and above rated, turbines out of service, commands from zero to beyond the caps."""
    from baselines.steady_maps import equal_thrust_split, equal_thrust_split_numpy, thrust_map

    tmap = thrust_map()
    rng = np.random.default_rng(7)
    for n in (1, 3, 8, 9, 25, 80):
        b = 64
        wind = rng.uniform(1.0, 28.0, (b, n))
        cap = rng.uniform(-1e5, 6e6, (b, n))
        on = rng.random((b, n)) > 0.15
        total = rng.uniform(0.0, 1.2, b) * n * 5e6
        total[:4] = (0.0, 1.0, n * 5e6, 2 * n * 5e6)
        fast = equal_thrust_split(total, wind, cap, tmap, on)
        assert np.array_equal(fast, equal_thrust_split_numpy(total, wind, cap, tmap, on)), n
        assert np.array_equal(equal_thrust_split(total, wind, cap, tmap), equal_thrust_split_numpy(total, wind, cap, tmap))
