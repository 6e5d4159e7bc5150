"""The field conditions through the env: set points every T s, SCADA delay and noise, outages, turns."""

from __future__ import annotations

import math

import numpy as np
import pytest

from apc_env.envs import WakedFarmEnv, WakedFarmVectorEnv
from apc_env.scenario import Measurement, Outage, load_scenario

SHORT = {"episode_s": 40.0, "eval_start_s": 0.0, "signal_start_s": 5.0}


def _with(scenario: str, **fields):
    from dataclasses import replace

    return replace(load_scenario(scenario, **SHORT), **fields)


def test_set_points_arrive_every_period_and_are_held():
    """With set points every 4 s, the farm receives the operator's reference of the last 4 s boundary:
    up to 4 s late, and the observation holds the one the next step is scored against."""
    sc = _with("test_field_scada", measurement=Measurement(setpoint_period_s=4.0))
    env = WakedFarmEnv(sc)
    obs, info = env.reset(seed=3)
    drawn = env.unwrapped.scenario
    layout = env.obs_layout
    refs, nexts, times = [info["farm_reference_w"]], [layout.decode(obs)["farm_reference_next_w"]], [0.0]
    for _ in range(300):
        obs, _, _, _, info = env.step(np.zeros(9, np.float32))
        refs.append(info["farm_reference_w"])
        nexts.append(layout.decode(obs)["farm_reference_next_w"])
        times.append(info["time_s"])
    t = np.array(times)
    start = drawn.reference.signal_start_s
    held = np.where(t < start, t, start + 4.0 * np.floor((t - start) / 4.0 + 1e-9))
    np.testing.assert_allclose(refs, drawn.farm_reference_w(held, 9, 5e6), rtol=1e-12)
    assert len(set(np.round(refs[91:130], 3))) == 1  # 9.1 to 12.9 s: one set point (issued at 9 s), held
    assert refs[130] != refs[129]  # the next one arrives at 13 s
    np.testing.assert_allclose(nexts[:-1], refs[1:], rtol=1e-6)  # float32 observation


def test_scada_delays_the_turbine_measurements_not_the_farm_power():
    sc = _with("paper_13", measurement=Measurement(scada_delay_s=1.0))
    env = WakedFarmEnv(sc)
    obs, info = env.reset(seed=0)
    layout = env.obs_layout
    thrusts, powers, seen = [info["thrust_n"]], [info["farm_power_w"]], []
    rng = np.random.default_rng(0)
    for _ in range(60):
        obs, _, _, _, info = env.step(rng.uniform(-0.2, 0.2, 9).astype(np.float32))
        thrusts.append(info["thrust_n"])
        powers.append(info["farm_power_w"])
        seen.append(layout.decode(obs))
    for k in range(20, 60):
        np.testing.assert_allclose(seen[k]["thrust_n"], thrusts[k + 1 - 10], rtol=1e-6)  # 10 steps old
        assert seen[k]["farm_power_w"] == pytest.approx(powers[k + 1], rel=1e-6)  # the meter is not delayed


def test_scada_noise_is_seeded_relative_and_leaves_the_physics_alone():
    quiet = WakedFarmVectorEnv(2, _with("paper_13"))
    noisy = WakedFarmVectorEnv(2, _with("paper_13", measurement=Measurement(scada_noise=0.02)))
    oq, iq = quiet.reset(seed=[5, 6])
    on, inn = noisy.reset(seed=[5, 6])
    layout = noisy.obs_layout
    ratios = []
    for _ in range(200):
        a = np.zeros((2, 9), np.float32)
        oq, _, _, _, iq = quiet.step(a)
        on, _, _, _, inn = noisy.step(a)
        np.testing.assert_array_equal(iq["thrust_n"], inn["thrust_n"])  # the physics is exact
        ratios.append(layout.decode(on)["thrust_n"] / iq["thrust_n"])
        assert np.array_equal(layout.decode(on)["rotor_speed_rad_s"], layout.decode(oq)["rotor_speed_rad_s"])
    r = np.array(ratios)
    assert 0.017 < np.std(r) < 0.023 and abs(np.mean(r) - 1.0) < 0.002
    single = WakedFarmEnv(_with("paper_13", measurement=Measurement(scada_noise=0.02)))
    o, _ = single.reset(seed=6)  # farm 1 of the batch, alone: the same noise
    o2, _ = WakedFarmVectorEnv(2, _with("paper_13", measurement=Measurement(scada_noise=0.02))).reset(seed=[5, 6])
    np.testing.assert_array_equal(o, o2[1])


def test_scada_noise_drawn_in_blocks_is_the_per_sample_stream_of_each_farms_generator(monkeypatch):
    """Each farm draws ``NOISE_BLOCK`` samples per generator call: the samples, across block
    boundaries and a partial reset, are those of one draw per sample from that farm's
    generator ``default_rng([noise seed, 1])``, so a farm sees the same noise in any batch."""
    from apc_env.envs.observation import TURBINE_INFO_FOR_OBS
    from apc_env.envs.scada import NOISY_MEASUREMENTS, Scada

    seeds: dict[int, int] = {}
    reset = Scada.reset

    def spy(self, farms, noise_seeds, exact):
        seeds.update({int(b): s for b, s in zip(farms, noise_seeds)})
        return reset(self, farms, noise_seeds, exact)

    monkeypatch.setattr(Scada, "reset", spy)
    noise, rows = 0.02, [TURBINE_INFO_FOR_OBS.index(k) for k in NOISY_MEASUREMENTS]
    env = WakedFarmVectorEnv(3, _with("paper_13", measurement=Measurement(scada_noise=noise)))
    env.reset(seed=[5, 6, 7])
    batch = env.unwrapped._batch

    def fresh(b):  # farm b's stream after its reset's sample
        rng = np.random.default_rng([seeds[b], 1])
        rng.standard_normal((len(rows), 9))
        return rng

    streams = {b: fresh(b) for b in range(3)}
    for k in range(2 * Scada.NOISE_BLOCK + 5):
        if k == Scada.NOISE_BLOCK // 2:  # farm 2 restarts mid-block
            env.reset(options={"reset_mask": np.array([False, False, True])})
            streams[2] = fresh(2)
        env.step(np.zeros((3, 9), np.float32))
        exact = np.stack([np.asarray(e, dtype=float) for e in batch._turbine_measurements()])
        noisy = batch.scada._ring[batch.scada._head]
        for b, rng in streams.items():
            expected = exact[rows, b] * (1.0 + noise * rng.standard_normal((len(rows), 9)))
            np.testing.assert_array_equal(noisy[rows, b], expected)


def test_scada_buffers_are_what_the_memory_check_counts():
    """The vector env's memory check counts each farm's SCADA ring and noise buffer exactly."""
    from apc_env.envs.scada import Scada

    for measurement in (Measurement(scada_delay_s=1.0, scada_noise=0.02), Measurement(scada_delay_s=1.0),
                        Measurement()):
        env = WakedFarmVectorEnv(3, _with("paper_13", measurement=measurement))
        env.reset(seed=0)
        scada = env.unwrapped._batch.scada
        held = sum(a.nbytes for a in (scada._ring, scada._eps) if a is not None)
        assert held == 3 * Scada.nbytes_per_farm(measurement, 9, env.unwrapped._batch.control_dt_s)


def test_an_outage_is_told_to_the_controller_and_the_baselines_stop_dispatching_it():
    from baselines import make_baseline

    sc = _with("paper_13", outage=Outage(turbine=4, time_s=10.0))
    env = WakedFarmEnv(sc)
    obs, info = env.reset(seed=0)
    policy = make_baseline("ccl_tcl", env.obs_layout)
    state = None
    for k in range(300):
        action, state = policy.predict(obs, state)
        obs, _, _, _, info = env.step(action)
        meas = env.obs_layout.decode(obs)
        out = info["time_s"] > 10.0 + 1e-9  # the breaker opens in the step that starts at 10 s
        assert bool(meas["in_service"][4]) == (not out) and bool(info["in_service"][4]) == (not out)
    assert info["power_w"][4] == 0.0 and info["power_demand_w"][4] == 0.0
    assert abs(info["farm_reference_w"] - info["farm_power_w"]) < 0.01 * info["farm_reference_w"]  # others took it


def test_a_turn_reaches_the_core_as_a_direction_profile():
    sc = load_scenario("test_field_turn")
    env = WakedFarmVectorEnv(2, sc)
    env.reset(seed=[0, 1])
    cond = env.state.conditions
    for b, drawn in enumerate(env.scenarios):
        times, dirs = drawn.wind.direction_profile()
        np.testing.assert_allclose(cond.direction_times_s[b], times)
        np.testing.assert_allclose(cond.direction_deg[b], dirs)
        assert dirs[-1] - dirs[0] == pytest.approx(drawn.wind.direction_change_deg)
    assert not math.isclose(env.scenarios[0].wind.direction_change_deg, env.scenarios[1].wind.direction_change_deg)
