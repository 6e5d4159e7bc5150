"""Seeding flows one way: the same seed gives the same trajectory, bitwise, in every adapter
and in another process; and a long random-action soak of the vector env (slow)."""

from __future__ import annotations

import hashlib
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest

import apc_env
from apc_env.envs import WakedFarmVectorEnv

from apc_env.registration import ENV_ID
KW = {"scenario": "train_3x3_short", "episode_s": 10.0, "eval_start_s": 0.0}  # randomised, with fluctuations

TRAJECTORY_HASH_CODE = """
import hashlib, gymnasium as gym, numpy as np, apc_env
def trajectory_hash(seed, steps=150):
    env = gym.make("apc_env/WakedFarm-v1", scenario="train_3x3_short", episode_s=10.0, eval_start_s=0.0)
    h = hashlib.sha256()
    obs, _ = env.reset(seed=seed)
    h.update(obs.tobytes())
    rng = np.random.default_rng(seed)
    for _ in range(steps):
        obs, r, te, tr, info = env.step(rng.uniform(-1, 1, 9).astype(np.float32))
        h.update(obs.tobytes()); h.update(np.float64(r).tobytes()); h.update(info["thrust_n"].tobytes())
        if tr:
            obs, _ = env.reset()
            h.update(obs.tobytes())
    return h.hexdigest()
"""
namespace: dict = {}
exec(TRAJECTORY_HASH_CODE, namespace)  # noqa: S102 - our own code, shared with the subprocess
trajectory_hash = namespace["trajectory_hash"]


def test_single_env_same_seed_same_trajectory():
    assert trajectory_hash(3) == trajectory_hash(3)
    assert trajectory_hash(3) != trajectory_hash(4)


def test_single_env_same_trajectory_in_another_process():
    code = TRAJECTORY_HASH_CODE + "\nprint(trajectory_hash(3))\n"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=120)
    assert out.stdout.strip() == trajectory_hash(3)


def _numpy_simd_targets() -> list[str]:
    """The SIMD targets numpy dispatches to on this CPU beyond its build's baseline (numpy 2's names)."""
    from numpy._core import _multiarray_umath as umath

    return [t for t in getattr(umath, "__cpu_dispatch__", []) if getattr(umath, "__cpu_features__", {}).get(t)]


def test_same_trajectory_whatever_simd_numpy_runs():
    """numpy brings its own float64 exp, cbrt, pow, log... on AVX-512 CPUs, whose last bits differ from the C
    library's; the laws take the C library's (``apc_env.core.ufuncs``), so a process where numpy runs its
    baseline code only (``NPY_DISABLE_CPU_FEATURES``, as on an older CPU) gives the same trajectory, bitwise:
    a reset's steady wakes, the inflow and the signals included."""
    import os

    targets = _numpy_simd_targets()
    if not targets:
        pytest.skip("numpy dispatches to no SIMD target beyond its baseline on this CPU: nothing to switch off")
    code = TRAJECTORY_HASH_CODE + "\nprint(trajectory_hash(3))\n"
    env = {**os.environ, "NPY_DISABLE_CPU_FEATURES": " ".join(targets)}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=120, env=env)
    assert out.stdout.strip() == trajectory_hash(3)


def test_vector_env_same_seed_same_trajectory():
    def run(seed):
        env = WakedFarmVectorEnv(3, **KW)
        h = hashlib.sha256()
        obs, _ = env.reset(seed=seed)
        h.update(obs.tobytes())
        rng = np.random.default_rng(0)
        for _ in range(120):
            obs, r, _, _, info = env.step(rng.uniform(-1, 1, (3, 9)))
            h.update(obs.tobytes())
            h.update(r.tobytes())
            h.update(info["power_w"].tobytes())
        return h.hexdigest()

    assert run(8) == run(8)
    assert run(8) != run(9)


def test_parallel_env_same_seed_same_trajectory():
    def run(seed):
        env = apc_env.parallel_env(**KW, local_thrust_weight=0.5)
        h = hashlib.sha256()
        obs, _ = env.reset(seed=seed)
        rng = np.random.default_rng(0)
        for _ in range(60):
            actions = {a: rng.uniform(-1, 1, 1).astype(np.float32) for a in env.agents}
            obs, rew, *_ = env.step(actions)
            for a in env.possible_agents:
                h.update(obs[a].tobytes())
                h.update(np.float64(rew[a]).tobytes())
        return h.hexdigest()

    assert run(2) == run(2)
    assert run(2) != run(5)


def test_unseeded_resets_continue_the_generator():
    a = gym.make(ENV_ID, **KW)
    b = gym.make(ENV_ID, **KW)
    a.reset(seed=1)
    b.reset(seed=1)
    a.reset()
    b.reset()
    assert a.unwrapped.scenario == b.unwrapped.scenario
    obs_a, _ = a.reset()
    obs_b, _ = b.reset()
    assert np.array_equal(obs_a, obs_b)


@pytest.mark.slow
def test_soak_one_million_random_steps():
    """1024 farms x ~1000 steps of random actions on randomised scenarios, with autoresets."""
    limits_rpm = 1.5 * 12.1
    for scenario, steps, seed in (("train_3x3_short", 500, 0), ("train_3x3", 500, 10_000)):
        env = WakedFarmVectorEnv(1024, scenario, episode_s=40.0, eval_start_s=0.0)
        obs, info = env.reset(seed=seed)
        rng = np.random.default_rng(seed)
        space = env.single_observation_space
        for _ in range(steps):
            obs, reward, _, _, info = env.step(rng.uniform(-1.2, 1.2, (1024, 9)))
            assert np.isfinite(obs).all() and np.isfinite(reward).all()
            assert np.all((obs >= space.low) & (obs <= space.high))
            for key in ("power_w", "thrust_n", "rotor_speed_rpm", "pitch_deg", "gen_torque_nm", "wind_speed_est_m_s"):
                assert np.isfinite(info[key]).all(), key
            rpm = info["rotor_speed_rpm"]
            assert (rpm > 0).all() and (rpm <= limits_rpm).all(), (rpm.min(), rpm.max())
            assert (info["pitch_deg"] >= 0).all() and (info["pitch_deg"] <= 90).all()
            torque = info["gen_torque_nm"]
            assert (torque >= 0).all() and (torque <= 47_402.91 + 1e-6).all()
        env.close()
