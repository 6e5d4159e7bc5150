"""Metrics against values computed by hand on small synthetic trajectories."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from apc_env.metrics import METRIC_KEYS, Trajectory, compute_metrics, damage_equivalent_load

RATED_W = 5e6


def make_traj(n_steps=10, n_turbines=3, dt=1.0, t0=0.0, **arrays):
    """A trajectory with zero tracking error, 500 kN thrust, nothing saturated."""
    time_s = t0 + dt * np.arange(n_steps)
    fields = dict(
        time_s=time_s,
        farm_reference_w=np.full(n_steps, 10e6),
        farm_power_w=np.full(n_steps, 10e6),
        thrust_n=np.full((n_steps, n_turbines), 500e3),
        saturated=np.zeros((n_steps, n_turbines), dtype=bool),
        power_w=np.full((n_steps, n_turbines), 10e6 / n_turbines),
    )
    fields.update(arrays)
    return Trajectory(**fields, control_dt_s=dt)


def test_keys_and_json_serialisable():
    m = compute_metrics(make_traj(), eval_start_s=0.0)
    # no pitch in the trajectory: the pitch travel is left out; a constant reference has no PJM scores
    assert set(m) == set(METRIC_KEYS) - {"pitch_travel_deg_s"}
    for key, value in m.items():
        if key.endswith("_per_turbine"):
            assert isinstance(value, list) and all(type(v) is float for v in value)
        elif key.startswith("pjm_"):
            assert value is None, key
        else:
            assert type(value) is float, key
    json.dumps(m)


def test_perfect_tracking_is_zero():
    m = compute_metrics(make_traj(), eval_start_s=0.0)
    assert m["tracking_rmse_w"] == 0.0
    assert m["tracking_rmse_pct"] == 0.0
    assert m["max_abs_error_w"] == 0.0
    assert m["thrust_spread_kn"] == 0.0
    assert m["saturated_fraction"] == 0.0
    assert m["thrust_del_kn"] == 0.0
    assert m["thrust_del_kn_per_turbine"] == [0.0, 0.0, 0.0]


def test_constant_error_of_1_mw():
    n, n_turb = 20, 9
    traj = make_traj(
        n, n_turb,
        farm_reference_w=np.full(n, 20e6),
        farm_power_w=np.full(n, 19e6),
        thrust_n=np.full((n, n_turb), 400e3),
        saturated=np.zeros((n, n_turb), dtype=bool),
        power_w=np.full((n, n_turb), 19e6 / n_turb),
    )
    m = compute_metrics(traj, eval_start_s=0.0)
    assert m["tracking_rmse_w"] == pytest.approx(1e6)
    assert m["tracking_rmse_pct"] == pytest.approx(100 * 1e6 / (9 * 5e6))  # 2.222... %
    assert m["max_abs_error_w"] == pytest.approx(1e6)


def test_alternating_errors():
    # errors +2e5, -2e5, +2e5, ... => RMS 2e5; a negative error (over-production) counts too.
    n = 10
    err = 2e5 * np.where(np.arange(n) % 2 == 0, 1.0, -1.0)
    ref = np.full(n, 10e6)
    traj = make_traj(n, farm_reference_w=ref, farm_power_w=ref - err)
    m = compute_metrics(traj, eval_start_s=0.0)
    assert m["tracking_rmse_w"] == pytest.approx(2e5)
    assert m["max_abs_error_w"] == pytest.approx(2e5)
    assert m["tracking_rmse_pct"] == pytest.approx(100 * 2e5 / (3 * RATED_W))


def test_unequal_errors_rms():
    # errors 0, 3e5, 4e5, 0 => RMS = sqrt((9 + 16) e10 / 4) = 2.5e5
    ref = np.full(4, 10e6)
    traj = make_traj(4, farm_reference_w=ref, farm_power_w=ref - np.array([0, 3e5, -4e5, 0]))
    m = compute_metrics(traj, eval_start_s=0.0)
    assert m["tracking_rmse_w"] == pytest.approx(2.5e5)
    assert m["max_abs_error_w"] == pytest.approx(4e5)


def test_thrust_spread_constant_columns():
    n = 7
    thrust = np.tile(np.array([1e3, 2e3, 3e3]), (n, 1))  # 1, 2, 3 kN
    m = compute_metrics(make_traj(n, thrust_n=thrust), eval_start_s=0.0)
    # population std of [1, 2, 3] = sqrt(((-1)^2 + 0 + 1^2) / 3) = sqrt(2/3)
    assert m["thrust_spread_kn"] == pytest.approx(math.sqrt(2.0 / 3.0))
    # constant thrust: no cycles, no fatigue
    assert m["thrust_del_kn_per_turbine"] == [0.0, 0.0, 0.0]


def test_thrust_spread_is_time_mean():
    # step 0: [0, 0] kN -> std 0; step 1: [0, 4] kN -> std 2. Mean = 1 kN.
    thrust = np.array([[0.0, 0.0], [0.0, 4e3]])
    m = compute_metrics(make_traj(2, 2, thrust_n=thrust), eval_start_s=0.0)
    assert m["thrust_spread_kn"] == pytest.approx(1.0)


def test_single_turbine_spread_is_zero():
    m = compute_metrics(make_traj(5, 1), eval_start_s=0.0)
    assert m["thrust_spread_kn"] == 0.0
    assert m["tracking_rmse_pct"] == 0.0


def test_window_excludes_samples_before_start():
    # dt = 0.1 s from 0 to 400 s; a huge error before 300 s, constant 1 kW from 300 s on.
    dt = 0.1
    n = 4001
    # time accumulated step by step, as a simulator does (t += dt)
    t = np.concatenate([[0.0], np.cumsum(np.full(n - 1, dt))])
    ref = np.full(n, 10e6)
    power = np.where(t < 300.0 - 1e-6, 0.0, ref - 1e3)
    thrust = np.full((n, 3), 500e3)
    thrust[t < 300.0 - 1e-6, 0] = 100e3  # imbalance before the window only
    traj = make_traj(
        n, dt=dt, time_s=t, farm_reference_w=ref, farm_power_w=power, thrust_n=thrust
    )
    assert traj.time_s[3000] < 300.0  # accumulated 0.1 s steps fall just short of 300 ...
    m = compute_metrics(traj)  # default eval_start_s = 300
    # ... yet the sample at ~300 s is in: 1001 samples, all with a 1 kW error
    assert m["tracking_rmse_w"] == pytest.approx(1e3)
    assert m["max_abs_error_w"] == pytest.approx(1e3)
    assert m["thrust_spread_kn"] == pytest.approx(0.0, abs=1e-9)
    assert m["energy_mwh"] == pytest.approx(1001 * (10e6 - 1e3) * dt / 3.6e9)


def test_window_end_is_inclusive():
    n = 10
    ref = np.full(n, 10e6)
    err = np.zeros(n)
    err[5] = 1e6  # t = 5
    err[6:] = 9e6  # after the window
    traj = make_traj(n, farm_reference_w=ref, farm_power_w=ref - err)
    m = compute_metrics(traj, eval_start_s=2.0, eval_end_s=5.0)  # t = 2, 3, 4, 5
    assert m["max_abs_error_w"] == pytest.approx(1e6)
    assert m["tracking_rmse_w"] == pytest.approx(math.sqrt(1e12 / 4))
    assert m["energy_mwh"] == pytest.approx((3 * 10e6 + 9e6) * 1.0 / 3.6e9)


def test_saturated_fractions_per_turbine():
    n = 10
    sat = np.zeros((n, 3), dtype=bool)
    sat[:, 0] = True  # always
    sat[:5, 1] = True  # half of the time
    # turbine 2 never
    m = compute_metrics(make_traj(n, saturated=sat), eval_start_s=0.0)
    assert m["saturated_fraction_per_turbine"] == pytest.approx([1.0, 0.5, 0.0])
    assert m["saturated_fraction"] == pytest.approx(15 / 30)


def test_saturated_accepts_zero_one_numbers():
    sat = np.zeros((4, 2))
    sat[0, 0] = 1
    m = compute_metrics(make_traj(4, 2, saturated=sat), eval_start_s=0.0)
    assert m["saturated_fraction_per_turbine"] == pytest.approx([0.25, 0.0])


def test_energy_of_constant_power():
    # 15 MW for 3600 samples of 0.5 s = 30 min => 7.5 MWh
    n, dt = 3600, 0.5
    traj = make_traj(
        n, dt=dt, farm_reference_w=np.full(n, 15e6), farm_power_w=np.full(n, 15e6)
    )
    m = compute_metrics(traj, eval_start_s=0.0)
    assert m["energy_mwh"] == pytest.approx(7.5)


def _sine_trajectory(amplitude_kn, k_cycles, n_samples, dt, n_turbines=2, mean_kn=600.0):
    # A cosine sampled so that the window holds exactly k full cycles, from
    # peak to peak: A, -A, A, ..., A at the reversals.
    phase = 2 * np.pi * k_cycles * np.arange(n_samples) / (n_samples - 1)
    column_kn = mean_kn + amplitude_kn * np.cos(phase)
    thrust = np.zeros((n_samples, n_turbines))
    thrust[:, 0] = column_kn * 1e3
    thrust[:, 1] = mean_kn * 1e3  # constant turbine: DEL 0
    return make_traj(n_samples, n_turbines, dt=dt, thrust_n=thrust)


def test_del_of_pure_sine():
    amplitude_kn, k, n, dt = 50.0, 5, 1001, 0.2
    traj = _sine_trajectory(amplitude_kn, k, n, dt)
    m = compute_metrics(traj, eval_start_s=0.0)
    duration_s = n * dt  # window duration = samples * control step = 200.2 s
    # k cycles of range 2A, N_eq = duration * 1 Hz, m = 4:
    # DEL = (k (2A)^4 / T)^(1/4) = 2A (k / T)^(1/4)
    expected = 2 * amplitude_kn * (k / duration_s) ** 0.25
    assert m["thrust_del_kn_per_turbine"][0] == pytest.approx(expected, rel=1e-9)
    assert m["thrust_del_kn_per_turbine"][1] == 0.0
    assert m["thrust_del_kn"] == pytest.approx(expected / 2, rel=1e-9)


def test_del_keyword_parameters():
    amplitude_kn, k, n, dt = 20.0, 4, 401, 0.5
    traj = _sine_trajectory(amplitude_kn, k, n, dt, n_turbines=2)
    duration_s = n * dt
    m = compute_metrics(traj, eval_start_s=0.0, woehler_m=10.0, f_eq_hz=2.0)
    expected = 2 * amplitude_kn * (k / (duration_s * 2.0)) ** (1 / 10)
    assert m["thrust_del_kn_per_turbine"][0] == pytest.approx(expected, rel=1e-9)


def test_del_hand_rainflow_count():
    # 0, 2, 1, 3, 0 kN: a full cycle of range 1 (2 -> 1 -> 2) and two half
    # cycles of range 3 (0 -> 3 -> 0). Damage sum = 1 * 1^4 + 2 * 0.5 * 3^4 = 82.
    series = np.array([0.0, 2.0, 1.0, 3.0, 0.0])
    assert damage_equivalent_load(series, 10.0) == pytest.approx((82 / 10) ** 0.25)
    assert damage_equivalent_load(series, 10.0, woehler_m=1.0) == pytest.approx(4 / 10)
    # two samples: one half cycle
    assert damage_equivalent_load(np.array([0.0, 2.0]), 1.0) == pytest.approx(
        (0.5 * 2.0**4) ** 0.25
    )
    assert damage_equivalent_load(np.array([5.0]), 1.0) == 0.0


def test_compiled_rainflow_cycles_are_the_packages_to_the_bit():
    """apc_env.cycle_count gives rainflow.extract_cycles's (range, count) pairs in its order, bitwise:
    noisy and smooth signals, plateaus (repeated samples), monotone runs, constant and short signals."""
    import rainflow

    from apc_env.cycle_count import cycles

    rng = np.random.default_rng(3)
    t = np.linspace(0.0, 60.0, 2000)
    signals = [rng.standard_normal(n) for n in (3, 4, 5, 17, 1000)]
    signals += [np.round(rng.standard_normal(500), 1), np.repeat(rng.standard_normal(50), 7),
                np.sin(t) + 0.05 * rng.standard_normal(t.size), 800.0 + 50.0 * np.sin(0.3 * t) * np.cos(3.1 * t),
                np.arange(10.0), np.full(20, 4.0), np.array([1.0, 1.0, 2.0]), np.array([0.0, 2.0, 1.0, 3.0, 0.0])]
    for x in signals:
        want = [(r, c) for r, _mean, c, _i, _j in rainflow.extract_cycles(x)]
        ranges, counts = cycles(x)
        assert list(zip(ranges.tolist(), counts.tolist())) == want


def test_compiled_pjm_delay_search_is_numpys_to_the_bit():
    """apc_env.metric_kernels.best_delay finds the correlation and delay score of the numpy loop, bitwise: delayed
    and noisy responses of many lengths (one leaf of numpy's pairwise sum and several), constant responses
    (a zero standard deviation), coarse signals with ties."""
    from apc_env.metrics import best_delay_numpy
    from apc_env.metric_kernels import best_delay

    rng = np.random.default_rng(5)
    for trial in range(400):
        n = int(rng.choice([3, 4, 8, 9, 40, 41, 127, 128, 129, 361]))
        sig = rng.standard_normal(n) * rng.choice([1.0, 3e7])
        resp = np.roll(sig, int(rng.integers(0, 6))) * rng.uniform(0.5, 1.5) + rng.standard_normal(n) * 1e5
        if trial % 7 == 0:
            resp[:] = resp[0]
        if trial % 5 == 0:
            sig = np.round(sig / 1e7) * 1e7
        lag = min(30, n - 3)
        got, want = best_delay(sig, resp, lag, 10.0, 300.0), best_delay_numpy(sig, resp, lag)
        assert [np.float64(v).tobytes() for v in got] == [np.float64(v).tobytes() for v in want], trial


def test_compiled_thrust_spread_is_numpys_to_the_bit():
    """apc_env.metric_kernels.thrust_spread_kn equals thrust_spread_numpy bitwise: farms of 1 to 80 turbines,
    turbines out of service (a whole row of them too), thrusts of every sign and size, windows of 1 to 3000
    steps (several leaves of numpy's pairwise sum over time)."""
    from apc_env.metric_kernels import thrust_spread_kn
    from apc_env.metrics import thrust_spread_numpy

    rng = np.random.default_rng(6)
    for t_len, n in ((1, 1), (3, 9), (129, 9), (3000, 9), (700, 25), (200, 80), (50, 8)):
        thrust = rng.normal(6e5, 2e5, (t_len, n)) * rng.choice([1.0, -1.0, 1e-3], (t_len, n))
        on = rng.random((t_len, n)) > 0.1
        on[0] = False
        got, want = thrust_spread_kn(thrust, on), thrust_spread_numpy(thrust, on)
        assert np.float64(got).tobytes() == np.float64(want).tobytes(), (t_len, n)


def test_trajectory_is_read_only_copy():
    thrust = np.full((3, 2), 1e5)
    traj = make_traj(3, 2, thrust_n=thrust)
    thrust[0, 0] = 0.0
    assert traj.thrust_n[0, 0] == 1e5
    with pytest.raises(ValueError):
        traj.thrust_n[0, 0] = 1.0
    with pytest.raises(AttributeError):
        traj.control_dt_s = 2.0  # frozen
    assert traj.n_steps == 3 and traj.n_turbines == 2
    assert traj.rated_power_w == 5e6


# --- bad input ---------------------------------------------------------------


def test_wrong_thrust_shape_named():
    with pytest.raises(
        ValueError, match=r"thrust_n: expected shape \(T, N\) = \(100, 9\), got \(100, 8\)"
    ):
        make_traj(100, 9, thrust_n=np.zeros((100, 8)))


def test_wrong_length_1d_named():
    with pytest.raises(ValueError, match=r"farm_power_w: expected shape \(T,\) = \(10,\), got \(9,\)"):
        make_traj(10, farm_power_w=np.zeros(9))
    with pytest.raises(ValueError, match=r"saturated: expected shape \(T, N\) = \(10, 3\)"):
        make_traj(10, saturated=np.zeros((9, 3), dtype=bool))
    with pytest.raises(ValueError, match=r"power_w: expected shape"):
        make_traj(10, power_w=np.zeros(10))
    with pytest.raises(ValueError, match=r"time_s: expected shape"):
        make_traj(10, time_s=np.zeros((10, 1)))


def test_nan_and_inf_named():
    bad = np.full(10, 1e6)
    bad[3] = np.nan
    with pytest.raises(ValueError, match="farm_power_w contains NaN"):
        make_traj(10, farm_power_w=bad)
    thrust = np.full((10, 3), 1e5)
    thrust[2, 1] = np.inf
    with pytest.raises(ValueError, match="thrust_n contains inf"):
        make_traj(10, thrust_n=thrust)
    with pytest.raises(ValueError, match="farm_reference_w contains NaN"):
        make_traj(10, farm_reference_w=np.full(10, np.nan))


def test_bad_scalars_and_time():
    with pytest.raises(ValueError, match="control_dt_s"):
        make_traj(10, dt=0.0, time_s=np.arange(10.0))
    with pytest.raises(ValueError, match="rated_power_w"):
        t = make_traj(3)
        Trajectory(
            t.time_s, t.farm_reference_w, t.farm_power_w, t.thrust_n, t.saturated,
            t.power_w, control_dt_s=1.0, rated_power_w=-1.0,
        )
    with pytest.raises(ValueError, match="time_s: must be strictly increasing"):
        make_traj(3, time_s=np.array([0.0, 2.0, 1.0]))
    with pytest.raises(ValueError, match="saturated: expected bool"):
        make_traj(3, 1, saturated=np.full((3, 1), 0.5))


def test_empty_window():
    traj = make_traj(10)  # t = 0 .. 9 s
    with pytest.raises(ValueError, match=r"eval window: no sample"):
        compute_metrics(traj)  # default 300 s start is past the end
    with pytest.raises(ValueError, match=r"eval window: no sample"):
        compute_metrics(traj, eval_start_s=2.5, eval_end_s=2.7)
    with pytest.raises(ValueError, match=r"eval window: eval_end_s"):
        compute_metrics(traj, eval_start_s=5.0, eval_end_s=4.0)
