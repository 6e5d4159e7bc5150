"""Env state saved mid-episode and restored into a fresh env continues bitwise (apc_env.envs.state).

The trees are written as JSON and the arrays as an .npz read back with allow_pickle=False,
exactly as a training checkpoint stores them.
"""

from __future__ import annotations

import io
import json
from dataclasses import dataclass

import numpy as np
import pytest
from gymnasium.vector import AutoresetMode

import apc_env
from apc_env.envs.state import array_keys, core_dataclasses, from_tree, to_tree
from apc_env.envs.vector_env import WakedFarmVectorEnv

SHORT = {"episode_s": 30.0, "signal_start_s": 5.0, "eval_start_s": 5.0}


def _round_trip(env, fresh):
    """``fresh`` given ``env``'s state through JSON and an .npz."""
    arrays: dict[str, np.ndarray] = {}
    text = json.dumps(to_tree(env.state_dict(), arrays))
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    buf.seek(0)
    tree = json.loads(text)
    assert array_keys(tree) == set(arrays)
    with np.load(buf, allow_pickle=False) as npz:
        fresh.load_state_dict(from_tree(tree, npz, fresh.state_dict()))


@pytest.mark.parametrize("scenario", ["train_3x3_short", "train_field"])
@pytest.mark.parametrize("mode", [AutoresetMode.SAME_STEP, AutoresetMode.NEXT_STEP])
def test_vector_env_continues_bitwise_across_resets(mode, scenario):
    # randomised draws, fluctuations; train_field adds SCADA delay and noise (saved mid-way through a noise block)
    kw = dict(scenario=scenario, autoreset_mode=mode, **SHORT)
    env = WakedFarmVectorEnv(3, **kw)
    env.reset(seed=5)
    actions = np.random.default_rng(0).uniform(-1, 1, (700, 3, 9))
    for k in range(250):
        env.step(actions[k])
    fresh = WakedFarmVectorEnv(3, **kw)
    fresh.reset(seed=123)  # another episode: everything of it is replaced
    _round_trip(env, fresh)
    assert [s.to_dict() for s in fresh.scenarios] == [s.to_dict() for s in env.scenarios]
    for k in range(250, 700):  # past the end of the 300-step episodes: the generators continue too
        a, b = env.step(actions[k]), fresh.step(actions[k])
        for x, y in zip(a[:4], b[:4]):
            np.testing.assert_array_equal(x, y)


@pytest.mark.parametrize("mode", ["shares", "shares_ccl"])
def test_shares_modes_continue_bitwise(mode):
    """The vector env in a shares mode (train_field: SCADA delay and noise, which the caps read) saved
    mid-episode and restored into a fresh env: the integrator of shares_ccl travels with the state."""
    kw = dict(scenario="train_field", action_mode=mode, **SHORT)
    env = WakedFarmVectorEnv(2, **kw)
    env.reset(seed=5)
    actions = np.random.default_rng(0).uniform(-1, 1, (400, 2, 9))
    for k in range(150):
        env.step(actions[k])
    if mode == "shares_ccl":
        assert (env._batch.ccl_u_w != 0).all()
    fresh = WakedFarmVectorEnv(2, **kw)
    fresh.reset(seed=123)
    for k in range(40):  # its integrator moves too: the load replaces it
        fresh.step(actions[k])
    _round_trip(env, fresh)
    for k in range(150, 400):  # across the autoreset at 300 steps
        a, b = env.step(actions[k]), fresh.step(actions[k])
        for x, y in zip(a[:4], b[:4]):
            np.testing.assert_array_equal(x, y)


def test_parallel_env_continues_bitwise():
    env = apc_env.parallel_env(scenario="train_3x3_short", **SHORT)
    env.reset(seed=7)
    rng = np.random.default_rng(1)
    acts = [{a: rng.uniform(-1, 1, 1).astype(np.float32) for a in env.possible_agents} for _ in range(200)]
    for k in range(120):
        env.step(acts[k])
    fresh = apc_env.parallel_env(scenario="train_3x3_short", **SHORT)
    fresh.reset(seed=8)
    _round_trip(env, fresh)
    for k in range(120, 200):
        a, b = env.step(acts[k]), fresh.step(acts[k])
        for agent in env.possible_agents:
            np.testing.assert_array_equal(a[0][agent], b[0][agent])
            assert a[1][agent] == b[1][agent]
    np.testing.assert_array_equal(env.state(), fresh.state())


@dataclass
class _Point:
    x: np.ndarray
    label: str


def test_core_dataclasses_are_the_core_state_classes():
    classes = core_dataclasses()
    assert {"FarmState", "FarmConditions"} <= set(classes)
    assert all(c.__module__.startswith("apc_env.core") for c in classes.values())


def test_tree_keeps_types_and_refuses_what_it_does_not_know():
    arrays: dict[str, np.ndarray] = {}
    gen = np.random.default_rng(3)
    value = {"p": _Point(np.arange(3.0), "a"), "t": (1, 2.5, None, True), "s": np.float32(0.25), "g": gen}
    tree = json.loads(json.dumps(to_tree(value, arrays)))
    template = {"p": _Point(np.zeros(3), "b"), "t": (0, 0.0, None, False), "s": np.float32(0), "g": np.random.default_rng()}
    back = from_tree(tree, arrays, template)
    assert isinstance(back["p"], _Point) and back["p"].label == "a" and np.array_equal(back["p"].x, np.arange(3.0))
    assert back["t"] == (1, 2.5, None, True) and back["s"].dtype == np.float32
    assert back["g"] is template["g"] and back["g"].random() == gen.random()  # set in place, same stream
    with pytest.raises(TypeError, match=r"state\.f: cannot save a builtin_function"):
        to_tree({"f": len}, {})
    with pytest.raises(TypeError, match="dtype object"):
        to_tree({"o": np.array([object()])}, {})
    with pytest.raises(ValueError, match="nothing to restore into"):
        from_tree(tree, arrays, {**template, "p": np.zeros(3)})  # a dataclass only restores into its own class
    with pytest.raises(ValueError, match="nothing to restore into"):
        from_tree(tree, arrays, {**template, "p": None})
    built = from_tree(tree, arrays, {**template, "p": None}, classes={"_Point": _Point})  # state built on demand
    assert isinstance(built["p"], _Point) and built["p"].label == "a"
    with pytest.raises(ValueError, match="not a saved state entry"):
        from_tree({"~pickle": "gASV..."}, arrays)
    with pytest.raises(ValueError, match="not a saved numpy Generator"):
        from_tree({"~generator": {"~dict": {"bit_generator": "os.system"}}}, arrays)


# --------------------------------------------------------------------------- snapshot and restore, in memory

FIELD = {"episode_s": 200.0, "signal_start_s": 5.0, "eval_start_s": 5.0}
"""train_field for 200 s: fluctuations, a turn, held set points, SCADA delay and noise (an outage within reach)."""


def _same_step(a, b):
    """Two step (or reset) results equal to the bit: observation, reward, flags and every info entry."""
    for x, y in zip(a[:-1], b[:-1]):
        np.testing.assert_array_equal(x, y)
    assert set(a[-1]) == set(b[-1])
    for key in a[-1]:
        np.testing.assert_array_equal(a[-1][key], b[-1][key], err_msg=key)


@pytest.mark.parametrize("scenario", ["train_3x3_short", "train_field"])
def test_single_env_snapshot_replays_bitwise(scenario):
    import gymnasium as gym

    env = gym.make("apc_env/WakedFarm-v1", scenario=scenario, **FIELD).unwrapped
    env.reset(seed=3)
    rng = np.random.default_rng(2)
    acts = rng.uniform(-1, 1, (900, 9)).astype(np.float32)
    for k in range(700):
        env.step(acts[k])
    snap = env.snapshot()
    first = [env.step(a) for a in acts[700:]]
    for _ in range(2):  # the snapshot is not used up: restore it twice
        env.restore(snap)
        for want, a in zip(first, acts[700:]):
            _same_step(want, env.step(a))
    fresh = gym.make("apc_env/WakedFarm-v1", scenario=scenario, **FIELD).unwrapped
    fresh.reset(seed=99)
    fresh.restore(snap)  # another env of the scenario continues it too
    for want, a in zip(first, acts[700:]):
        _same_step(want, fresh.step(a))
    assert fresh.np_random.random() == env.np_random.random()  # the generator came along


@pytest.mark.parametrize("scenario", ["train_3x3_short", "train_field"])
def test_vector_env_snapshot_replays_bitwise_and_replicates_sub_envs(scenario):
    env = WakedFarmVectorEnv(3, scenario=scenario, **FIELD)
    env.reset(seed=11)
    rng = np.random.default_rng(4)
    acts = rng.uniform(-1, 1, (1000, 3, 9))
    for k in range(600):
        env.step(acts[k])
    snap = env.snapshot()
    first = [env.step(a) for a in acts[600:]]
    env.restore(snap)
    for want, a in zip(first, acts[600:]):
        _same_step(want, env.step(a))
    # sub-envs 2, 0, 0 of it as a batch of their own: each continues as that sub-env did
    env.restore(snap)
    farms = [2, 0, 0]
    part = WakedFarmVectorEnv(3, scenario=scenario, **FIELD)
    part.reset(seed=0)
    part.load_state_dict(env.snapshot(farms))
    for want, a in zip(first, acts[600:]):
        got = part.step(a[farms])
        np.testing.assert_array_equal(got[0], want[0][farms])
        np.testing.assert_array_equal(got[1], want[1][farms])
        for key in ("power_w", "thrust_n", "farm_reference_w", "reward_thrust_spread"):
            np.testing.assert_array_equal(got[4][key], want[4][key][farms])


def test_snapshot_errors_name_the_problem():
    env = WakedFarmVectorEnv(2, scenario="train_3x3_short", **SHORT)
    with pytest.raises(RuntimeError, match="before reset"):
        env.snapshot()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="sub-env indices below 2"):
        env.snapshot([0, 2])
    other = WakedFarmVectorEnv(3, scenario="train_3x3_short", **SHORT)
    other.reset(seed=0)
    with pytest.raises(ValueError, match="for 3 sub-envs"):
        other.restore(env.snapshot())
