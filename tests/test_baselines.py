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
        # commands exactly at a thrust point's farm total (the bisection's ties), and the farm's largest
        farm = np.minimum(tmap.power_curves(wind), np.where(on, np.clip(cap, 0.0, 5e6), 0.0)[..., None]).sum(axis=1)
        total[4:12] = farm[np.arange(4, 12), rng.integers(0, farm.shape[1], 8)]
        total[12] = farm[12, -1]
        fast = equal_thrust_split(total, wind, cap, tmap, on)
        assert np.array_equal(fast, equal_thrust_split_numpy(total, wind, cap, tmap, on)), n
    # rows that drop beyond their largest thrust (the farm total is not monotone there): every command
    # at and between the values of such a row, one turbine at the row's wind and mixed with another
    from baselines.steady_maps import WIND_GRID_M_S

    drops = np.flatnonzero(np.any(np.diff(tmap.power_w, axis=1) < 0, axis=1))
    assert drops.size > 0
    for r in drops:
        values = np.unique(tmap.power_w[r])
        total = np.concatenate([values, 0.5 * (values[1:] + values[:-1])])
        for wind in ([[WIND_GRID_M_S[r]]], [[WIND_GRID_M_S[r], WIND_GRID_M_S[max(r - 7, 0)]]]):
            wind = np.repeat(np.array(wind), total.size, axis=0)
            cap = np.full(wind.shape, 6e6)
            assert np.array_equal(equal_thrust_split(total * wind.shape[1], wind, cap, tmap),
                                  equal_thrust_split_numpy(total * wind.shape[1], wind, cap, tmap)), r
        assert np.array_equal(equal_thrust_split(total, wind, cap, tmap), equal_thrust_split_numpy(total, wind, cap, tmap))


# --------------------------------------------------------------------------- teq_ccl_aw and teq_tfb


def short_field_scenario(delay_s=0.0, hold_s=4.0, signal=None):
    """paper_13 shortened to 40 s (loops from 10 s), set points held ``hold_s``, turbine measurements ``delay_s`` late."""
    from apc_env.scenario import Scenario

    data = load_scenario("paper_13", episode_s=40, eval_start_s=10, signal_start_s=10, signal=signal).to_dict()
    data["measurement"] = {"setpoint_period_s": hold_s, "scada_delay_s": delay_s, "scada_noise": 0.0}
    return Scenario.from_dict(data, source="short_field_scenario")


def test_teq_ccl_aw_integrates_only_what_the_rate_limit_does_not_explain(layout):
    """u_P(k) = u_P(k-1) + [e(k) - (C(k-1) - sum_i p_i(k))] / N, p_i the torque-rate-limited power; off the limit the
    first step is teq_ccl_ff's."""
    from apc_env.core import SimParams

    aw, ff = make_baseline("teq_ccl_aw", layout), make_baseline("teq_ccl_ff", layout)
    obs = crafted_obs(layout, reference_w=30e6, farm_power_w=29.1e6)
    meas = layout.decode(obs)
    np.testing.assert_array_equal(aw.predict(obs)[0], ff.predict(obs)[0])  # fresh: no previous demand, no shortfall
    sim = SimParams()
    r = sim.controller.max_torque_rate_nm_s * DT * sim.turbine.gearbox_ratio * sim.turbine.generator_efficiency \
        * meas["rotor_speed_rad_s"]
    power, demand_prev = np.full(N, 2.5e6), np.full(N, 3.5e6)  # last step asked 1 MW more than the model's power
    state = np.concatenate([[0.2e6, 1.0], power, demand_prev])[None]
    _, new = aw.predict(obs, state=state, episode_start=np.array([False]))
    p_next = power + np.minimum(demand_prev - power, r)
    np.testing.assert_allclose(new[0, 2 : 2 + N], p_next, rtol=1e-12)
    shortfall = demand_prev.sum() - p_next.sum()
    np.testing.assert_allclose(new[0, 0], 0.2e6 + (meas["farm_error_w"] - shortfall) / N, rtol=1e-12)
    assert shortfall > 5e6 and new[0, 0] < 0.2e6, "the rate-limited shortfall is not wound into the integrator"


def test_teq_ccl_aw_does_not_wind_up_in_a_set_point_step():
    """One 7.2 MW set-point step (the issue's): the turbines ramp at the torque rate limit for five steps either way;
    teq_ccl_ff's integrator winds the ramp's shortfall up and overshoots by MW, teq_ccl_aw's does not."""
    sc = short_field_scenario(signal={"kind": "steps", "times_s": [0.0, 10.0], "levels": [0.0, 0.8]})
    out = {}
    for name in ("teq_ccl_ff", "teq_ccl_aw"):
        r = evaluate(name, sc, [0], record=True)[0]
        error = r.record["farm_reference_w"] - r.record["farm_power_w"]
        out[name] = (error[200:].min(), r.metrics["tracking_mae_pct"])  # after the step at 20 s
    assert np.ptp(r.record["farm_reference_w"]) > 7e6
    assert out["teq_ccl_ff"][0] < -3e6 and out["teq_ccl_aw"][0] > -0.5e6, out
    assert out["teq_ccl_aw"][1] < 0.5 * out["teq_ccl_ff"][1], out


def test_zero_sum_and_within_band():
    from baselines.teq_tfb import within_band, zero_sum

    rng = np.random.default_rng(3)
    move = rng.normal(0, 1e5, (50, 9))
    low, high = -rng.uniform(0, 2e5, (50, 9)), rng.uniform(0, 2e5, (50, 9))
    high[:5] = 0.0  # rows that cannot go up: nothing moves
    z = zero_sum(move, low, high)
    np.testing.assert_allclose(z.sum(axis=1), 0.0, atol=1e-6)
    assert np.all(z >= low - 1e-9) and np.all(z <= high + 1e-9) and np.all(z[:5] == 0.0)
    assert np.all(np.sign(z) * np.sign(move) >= 0), "a move is scaled, never reversed"
    demand = rng.uniform(0, 5e6, (50, 9))
    lo, hi = demand - rng.uniform(0, 3e5, (50, 9)), demand + rng.uniform(0, 3e5, (50, 9))
    wanted = demand + rng.normal(0, 2e5, (50, 9)) * (rng.random((50, 9)) < 0.3)
    movable = np.ones((50, 9), bool)
    got = within_band(wanted, lo, hi, movable)
    assert np.all(got >= lo - 1e-6) and np.all(got <= hi + 1e-6)
    room = np.where(wanted.sum(1) > np.clip(wanted, lo, hi).sum(1), hi.sum(1), lo.sum(1))
    feasible = (wanted.sum(1) <= hi.sum(1)) & (wanted.sum(1) >= lo.sum(1))
    np.testing.assert_allclose(got.sum(1)[feasible], wanted.sum(1)[feasible], rtol=1e-9)
    np.testing.assert_allclose(got.sum(1)[~feasible], room[~feasible], rtol=1e-9)


def test_teq_tfb_moves_demands_zero_sum_towards_the_mean_thrust(layout):
    """Fresh state (lead filter at rest): demand = teq_ccl_aw's share + g_i (F_mean - F_i) made zero-sum, the
    low-thrust turbines given more, the saturated ones left alone, and no raised demand above the cap on P_avail."""
    tfb, aw = make_baseline("teq_tfb", layout), make_baseline("teq_ccl_aw", layout)
    sat = np.zeros(N, bool)
    sat[8] = True
    thrust = np.array([300, 320, 340, 420, 380, 400, 520, 500, 560], float) * 1e3
    obs = crafted_obs(layout, reference_w=30e6, farm_power_w=30e6, saturated=sat, thrust_n=thrust,
                      available_w=np.full(N, 4.5e6))
    share, move = demand_of(aw.predict(obs)[0]), demand_of(tfb.predict(obs)[0]) - demand_of(aw.predict(obs)[0])
    np.testing.assert_allclose(move.sum(), 0.0, atol=50.0)  # float32 actions
    assert abs(move[8]) < 5.0, "a saturated turbine is not moved"
    free = ~sat
    error = thrust[free].mean() - thrust[free]
    assert np.corrcoef(move[free], error)[0, 1] > 0.9 and np.abs(move).max() > 1e4
    assert tfb.cap_fraction <= 1.0
    assert np.all(share + move <= np.maximum(tfb.cap_fraction * 4.5e6, share) + 5.0)


def test_teq_tfb_is_teq_ccl_aw_before_the_signal(layout):
    tfb, aw = make_baseline("teq_tfb", layout), make_baseline("teq_ccl_aw", layout)
    obs = crafted_obs(layout, signal_started=False)
    np.testing.assert_array_equal(tfb.predict(obs)[0], aw.predict(obs)[0])


@pytest.mark.parametrize("delay_s, expected_steps", [(0.0, 0), (0.5, 5), (1.0, 10)])
def test_teq_tfb_identifies_the_scada_delay_from_the_echo_of_its_demands(delay_s, expected_steps):
    """The identified delay is the SCADA delay; at 1 s (beyond the delay margin) the feedback is off and teq_tfb's demands
    are teq_ccl_aw's to the bit, below it they are not."""
    from apc_env.envs import WakedFarmVectorEnv

    sc = short_field_scenario(delay_s=delay_s)
    env = WakedFarmVectorEnv(1, scenario=sc)
    tfb, aw = make_baseline("teq_tfb", env.obs_layout), make_baseline("teq_ccl_aw", env.obs_layout)
    obs, _ = env.reset(seed=[0])
    s_tfb = s_aw = None
    same = True
    for k in range(200):  # through the signal start at 10 s
        a, s_tfb = tfb.predict(obs, state=s_tfb)
        b, s_aw = aw.predict(obs, state=s_aw)
        same &= bool(np.array_equal(a, b))
        obs, *_ = env.step(a)
    env.close()
    assert s_tfb[0, tfb.slices["delay"]][0] == expected_steps
    assert same == (delay_s >= tfb.delay_margin_s)


@pytest.mark.parametrize("scenario, delay_s", [("paper_13", 0.3), ("test_field_outage", 0.0)])
def test_teq_tfb_compiled_feedback_is_its_numpy_reference_to_the_bit(scenario, delay_s):
    """dispatch (tfb_kernel.feedback) and dispatch_numpy give the same demands and state, bit for bit, at every step of
    an episode where the feedback acts: a SCADA delay it identifies, set points that move, a turbine out of service."""
    from apc_env.envs import WakedFarmVectorEnv
    from apc_env.envs.observation import demand_to_action
    from apc_env.scenario import Scenario

    data = load_scenario(scenario, episode_s=40, eval_start_s=10, signal_start_s=10).to_dict()
    data["measurement"] = {"setpoint_period_s": 2.0, "scada_delay_s": delay_s, "scada_noise": 0.0}
    if data.get("outage"):  # the trip inside the 40 s
        data["outage"]["time_s"], data["randomize"]["outage_time_s"] = 20.0, [15.0, 30.0]
    env = WakedFarmVectorEnv(3, scenario=Scenario.from_dict(data, source="test"))
    tfb = make_baseline("teq_tfb", env.obs_layout)
    obs, _ = env.reset(seed=[0, 1, 2])
    state = np.zeros((3, tfb.state_size))
    moved, tripped = 0.0, False
    for k in range(400):
        meas = env.obs_layout.decode(np.asarray(obs, dtype=float))
        tripped |= not meas["in_service"].all()
        d_ref, s_ref = tfb.dispatch_numpy(meas, state.copy())
        demand, state_next = tfb.dispatch(meas, state.copy())
        assert np.array_equal(demand.view(np.int64), d_ref.view(np.int64)), k
        assert np.array_equal(state_next.view(np.int64), s_ref.view(np.int64)), k
        moved += float(np.abs(state_next[:, tfb.slices["lead"]]).sum()) if state_next[0, 3] * DT < tfb.delay_margin_s else 0.0
        state = state_next
        obs, *_ = env.step(demand_to_action(demand, tfb.rated_power_w).astype(np.float32))
    env.close()
    assert moved > 0.0  # the feedback acted: a lead term with the identified delay inside the margin
    assert tripped == (scenario == "test_field_outage")


def test_thrust_slope_map_is_the_steady_maps_derivative():
    """dF/dP at a point is the central difference of the steady solver's thrust; 0 past the greedy power."""
    from apc_env.core import FarmModel, SimParams
    from baselines.teq_tfb import thrust_slope_map

    slopes, model = thrust_slope_map(), FarmModel(SimParams())
    v, p = np.array([15.0, 12.0]), np.array([2.5e6, 3.0e6])
    f = model.steady_operating_point(np.stack([v, v]), np.stack([p - 5e4, p + 5e4]))["thrust_n"]
    np.testing.assert_allclose(slopes.at(v, p), (f[1] - f[0]) / 1e5, rtol=0.02)
    assert slopes.at(np.array([8.0]), np.array([4e6]))[0] == 0.0, "above the greedy power the thrust does not follow"
    assert 0.06 < slopes.at(np.array([15.0]), np.array([2.5e6]))[0] < 0.09


def test_teq_tfb_refuses_bad_parameters(layout):
    from baselines.teq_tfb import TeqTFBPolicy

    with pytest.raises(ValueError, match="unknown parameter 'gain'"):
        TeqTFBPolicy(layout, gain=2.0)
    with pytest.raises(ValueError, match="cap_fraction must be at most 1"):
        TeqTFBPolicy(layout, cap_fraction=1.2)
    with pytest.raises(ValueError, match="lead_zero_rad_s must be positive"):
        TeqTFBPolicy(layout, lead_zero_rad_s=0.0)


# --------------------------------------------------------------------------- the tuning script


def test_tuning_grid_refuses_test_scenarios_unknown_keys_and_parameters(tmp_path):
    from apc_env.app.tune_baselines import load_grid

    good = ("version: 1\nbaseline: teq_tfb\nreference: teq_ccl_ff\nseeds: [10000]\nscenarios: [val_easy]\n"
            "base: {loop_gain: 1.5}\nstages:\n  - params: {loop_gain: [1.0, 2.0]}\n")
    path = tmp_path / "grid.yaml"
    path.write_text(good)
    grid = load_grid(path)
    assert grid.scenarios[0].name == "val_easy" and grid.stages[0][0] == {"loop_gain": (1.0, 2.0)}
    for bad, message in [
        (good.replace("[val_easy]", "[test_easy_deep]"), "tune on validation scenarios only"),
        (good.replace("seeds:", "sedes:"), "unknown key 'sedes'"),
        (good.replace("{loop_gain: [1.0, 2.0]}", "{gain: [1.0, 2.0]}"), "unknown key 'gain'"),
        (good.replace("baseline: teq_tfb", "baseline: teq_ccl_ff"), "has no tunable parameters"),
        (good.replace("[val_easy]", "[{scenario: test_field_scada, name: x, measurement: {}}]"), "validation scenarios only"),
    ]:
        path.write_text(bad)
        with pytest.raises(ValueError, match=message):
            load_grid(path)


def test_tuning_runs_candidates_in_one_batch_as_they_run_alone():
    """The tuning script's batch of candidates (rows per candidate, one predict per step) gives each candidate
    the metrics it has when evaluated alone."""
    from apc_env.app.tune_baselines import _evaluate
    from baselines.teq_tfb import TeqTFBPolicy

    sc = load_scenario("paper_13", episode_s=30, eval_start_s=10, signal_start_s=10)
    params = [{"loop_gain": 0.0}, {"loop_gain": 1.5}, {"loop_gain": 3.0, "lead_pole_rad_s": 4.0}]
    together = _evaluate([lambda lay, p=p: TeqTFBPolicy(lay, **p) for p in params], (sc,), (0, 1), batch=3)
    for p, got in zip(params, together):
        alone = _evaluate([lambda lay, p=p: TeqTFBPolicy(lay, **p)], (sc,), (0, 1), batch=1)[0]
        assert got == alone, p
    assert together[0] != together[1]
