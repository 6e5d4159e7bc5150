"""The compiled adapters (:mod:`apc_env.envs.fused`) equal the numpy adapters bitwise.

Two vector envs on the same compiled core, one with the fused adapters (the default) and one
with the numpy reference (``fused = False``), get the same seeds and actions; every output
(observation, reward, every info key) must be equal to the bit, across resets, for the
scenario features the adapters branch on: set points interpolated and held, SCADA delay and
noise, outages and turns, the privileged observation, several layouts.
"""

from __future__ import annotations

import numba
import numpy as np
import pytest

from apc_env.envs.fused import pairwise_sum, row_sum
from apc_env.envs.vector_env import WakedFarmVectorEnv


def _pair(scenario: str, num: int, **kw) -> tuple[WakedFarmVectorEnv, WakedFarmVectorEnv]:
    fused = WakedFarmVectorEnv(num, scenario, **kw)
    reference = WakedFarmVectorEnv(num, scenario, **kw)
    reference._batch.fused = False
    assert fused._batch.fused and not reference._batch.fused
    return fused, reference


def _same(a, b, what: str) -> None:
    if isinstance(a, tuple):
        assert len(a) == len(b), what
        for k, (x, y) in enumerate(zip(a, b)):
            _same(x, y, f"{what}[{k}]")
        return
    if isinstance(a, dict):
        assert a.keys() == b.keys(), what
        for key in a:
            _same(a[key], b[key], f"{what}[{key}]")
        return
    a, b = np.asarray(a), np.asarray(b)
    assert a.dtype == b.dtype and a.shape == b.shape, what
    if a.dtype == object:
        for x, y in zip(a, b):
            _same(x if x is not None else np.nan, y if y is not None else np.nan, what)
        return
    assert np.array_equal(a, b, equal_nan=True), f"{what}: largest difference {np.nanmax(np.abs(a - b))}"


def _run(scenario: str, num: int, steps: int, seed: int = 5, **kw) -> None:
    fused, reference = _pair(scenario, num, **kw)
    rng = np.random.default_rng(seed)
    out_f, out_r = fused.reset(seed=seed), reference.reset(seed=seed)
    _same(out_f, out_r, f"{scenario} reset")
    for t in range(steps):
        action = rng.uniform(-1.0, 1.0, fused.action_space.shape) if t % 3 else np.full(fused.action_space.shape, 0.2)
        _same(fused.step(action), reference.step(action), f"{scenario} step {t}")


@pytest.mark.parametrize("scenario, kw", [
    ("paper_13", {}),  # interpolated set points, before and after the signal starts
    ("test_ccl_agc", {}),  # the AGC record
    ("test_field_scada", {}),  # SCADA delay and noise, set points held
    ("test_field_outage", {}),
    ("test_field_turn", {}),
    ("test_easy_4x2", {}),
    ("paper_13", {"privileged": True}),
    ("paper_13", {"action_mode": "shares"}),  # the shares: numpy on both paths, the rest compiled
    ("test_field_scada", {"action_mode": "shares_ccl"}),
    ("test_field_outage", {"action_mode": "shares_ccl"}),
])
def test_fused_adapters_equal_numpy_bitwise(scenario, kw):
    _run(scenario, 3, 60, episode_s=4.0, eval_start_s=1.0, signal_start_s=2.0, autoreset_mode="same_step", **kw)


def test_fused_adapters_equal_numpy_bitwise_next_step_autoreset_and_masks():
    _run("train_3x3_short", 4, 70, episode_s=3.0, eval_start_s=1.0, signal_start_s=1.0)


@pytest.mark.parametrize("scenario", ["paper_13", "test_field_scada"])
def test_threaded_kernels_equal_numpy_bitwise(scenario):
    """numba's threads over farms (core, adapters, and the one-pass adapters when there is no
    SCADA) give the serial bits: 70 farms are three chunks of the core and two of the adapters."""
    from apc_env.core import SimParams
    from apc_env.core.threads import threads_allowed

    if not threads_allowed() or numba.config.NUMBA_NUM_THREADS < 2:
        pytest.skip("numba's threads are not available in this process")
    fused, _ = _pair(scenario, 70, num_threads=2, episode_s=2.0, eval_start_s=0.5, signal_start_s=1.0)
    assert fused.model.thread_chooser.fixed_threads(70) == 2
    reference = WakedFarmVectorEnv(70, scenario, episode_s=2.0, eval_start_s=0.5, signal_start_s=1.0,
                                   sim=SimParams(num_threads=1))
    reference._batch.fused = False
    rng = np.random.default_rng(2)
    _same(fused.reset(seed=3), reference.reset(seed=3), f"{scenario} reset")
    for t in range(25):
        action = rng.uniform(-1.0, 1.0, fused.action_space.shape)
        _same(fused.step(action), reference.step(action), f"{scenario} step {t}")


def test_v0_keeps_its_numpy_reward():
    _run("paper_13", 2, 30, version=0, episode_s=2.0, eval_start_s=0.5, signal_start_s=1.0)


def test_sums_are_numpys_pairwise_sums_to_the_bit():
    rng = np.random.default_rng(0)
    for n in [*range(1, 140), 200, 255, 256, 257, 300, 513, 1000, 2049, 5000, 20001]:
        rows = rng.standard_normal((20, n)) * rng.choice([1.0, 1e6, 1e-3], size=(20, n))
        ours = np.array([row_sum(r) for r in rows])
        assert np.array_equal(ours, np.add.reduce(rows, axis=1)), n
        assert pairwise_sum(rows[0], 3, n - 3) == np.add.reduce(rows[0, 3:]) if n > 3 else True


def test_observations_are_new_arrays():
    fused, _ = _pair("paper_13", 2)
    obs, _ = fused.reset(seed=0)
    first, *_ = fused.step(np.zeros(fused.action_space.shape))
    kept = first.copy()
    fused.step(np.ones(fused.action_space.shape))
    assert np.array_equal(first, kept) and first is not obs


@pytest.mark.parametrize("dtype", [np.float64, np.float32, np.int64, np.int8])
def test_compiled_actions_to_demand_equal_numpy_bitwise(dtype):
    """The one compiled pass over the actions (finiteness, clipping, demand) gives
    :func:`~apc_env.envs.observation.action_to_demand`'s bits, out-of-range and integer actions too."""
    from apc_env.envs.fused import actions_to_demand
    from apc_env.envs.observation import action_to_demand, check_action

    rng = np.random.default_rng(1)
    rated_w = 5e6
    raw = rng.uniform(-3.0, 3.0, (5, 9)) if np.dtype(dtype).kind == "f" else rng.integers(-3, 4, (5, 9))
    action = raw.astype(dtype)
    expected = action_to_demand(check_action(action, (5, 9)), rated_w)
    out = np.empty((5, 9))
    compiled_input = action if action.dtype.kind == "f" else action.astype(np.float64)
    assert actions_to_demand(compiled_input, 0.5 * rated_w, out)
    assert np.array_equal(out, expected)


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_action_is_named_and_nothing_steps(bad):
    fused, _ = _pair("paper_13", 3)
    fused.reset(seed=0)
    before = fused._batch.steps.copy()
    power = fused._batch.state.power_w.copy()
    action = np.zeros(fused.action_space.shape, np.float32)
    action[2, 4] = bad
    with pytest.raises(ValueError, match="^actions contains NaN or inf$"):
        fused.step(action)
    assert np.array_equal(fused._batch.steps, before)
    assert np.array_equal(fused._batch.state.power_w, power)


def test_returned_truncated_and_reward_are_not_overwritten_by_later_steps():
    """NEXT_STEP autoreset: the truncated flags and rewards handed out at an episode's end keep
    their values while the env resets and steps on."""
    env = WakedFarmVectorEnv(2, "paper_13", episode_s=0.5, eval_start_s=0.1, signal_start_s=0.1)
    env.reset(seed=0)
    zeros = np.zeros(env.action_space.shape)
    while True:
        _, reward, _, truncated, _ = env.step(zeros)
        if truncated.all():
            break
    kept_truncated, kept_reward = truncated.copy(), reward.copy()
    for _ in range(3):
        env.step(zeros)
    assert np.array_equal(truncated, kept_truncated) and np.array_equal(reward, kept_reward)


def test_farms_beyond_the_compiled_sums_use_the_numpy_adapters():
    """A farm of more than MAX_FARM_TURBINES turbines steps through the numpy adapters (the
    compiled ones inline one leaf of numpy's pairwise sum); asking for the compiled ones says so."""
    from apc_env.envs.episodes import EpisodeBatch
    from apc_env.envs.fused import MAX_FARM_TURBINES
    from apc_env.scenario import load_scenario

    spec = load_scenario("paper_13").to_dict()
    spec.update(layout={"rows": 12, "cols": 12, "spacing_d": 5.0}, episode_s=2.0, eval_start_s=0.5)
    spec["reference"]["signal_start_s"] = 1.0
    env = WakedFarmVectorEnv(2, load_scenario(spec))
    assert env._batch.n_turbines > MAX_FARM_TURBINES and not env._batch.fused
    env.reset(seed=0)
    _, reward, _, _, _ = env.step(np.zeros(env.action_space.shape))
    assert np.isfinite(reward).all()
    with pytest.raises(ValueError, match="fused: the compiled adapters take farms of at most 128 turbines, got 144"):
        EpisodeBatch(env._batch.base, env.model.sim, 1, fused=True)
