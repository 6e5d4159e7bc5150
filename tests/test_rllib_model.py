"""rllib-ppo-ma models without Ray: the tiny exported folders of tests/data load and act through ``evaluate``.

The folders were written by the RLlib trainer (``python tests/_tiny.py rllib`` in the Ray venv);
here they are read by the project's own loader: the network rebuilt in torch from the
config, its tensors loaded, nothing unpickled. A subprocess that cannot import Ray shows that
Ray is not needed even where it is installed. Also the training env of the trainer, whose
observations must be what the loaded policy computes.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("torch")

from _tiny import RLLIB_MODELS, SHORT  # noqa: E402
from agents.loading import load_policy, policy_info  # noqa: E402
from agents.multiagent import FeaturedParallelEnv  # noqa: E402
from apc_env.app.cli import main  # noqa: E402
from apc_env.scenario import load_scenario  # noqa: E402

REPO = Path(__file__).resolve().parent.parent
SET_SHORT = [item for key, value in SHORT.items() for item in ("--set", f"{key}={value}")]


def _layout(name: str, **overrides):
    import gymnasium as gym

    from agents.config import ENV_ID

    return gym.make(ENV_ID, scenario=load_scenario(name, **overrides)).unwrapped.obs_layout


@pytest.mark.parametrize("policies", list(RLLIB_MODELS))
def test_an_rllib_model_evaluates_without_ray(policies, tmp_path):
    """``apc-bench evaluate --policy <model folder>`` in a process where importing Ray fails."""
    out = tmp_path / "result.json"
    argv = ["evaluate", "--policy", str(RLLIB_MODELS[policies]), "--scenario", "val_easy", *SET_SHORT, "--seeds", "0",
            "--out", str(out)]
    code = (
        "import sys\n"
        "class Block:\n"
        "    def find_spec(self, name, path=None, target=None):\n"
        "        if name.split('.')[0] == 'ray':\n"
        "            raise ImportError('blocked: ' + name)\n"
        "sys.meta_path.insert(0, Block())\n"
        "from apc_env.app.cli import main\n"
        f"code = main({argv!r})\n"
        "assert not any(m.split('.')[0] == 'ray' for m in sys.modules)\n"
        "print('exit', code)\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, timeout=300)
    assert done.returncode == 0 and done.stdout.strip().endswith("exit 0"), done.stderr[-2000:]
    result = json.loads(out.read_text())
    assert result["policy"] == RLLIB_MODELS[policies].name
    assert np.isfinite(result["score"])


def test_model_files_are_what_the_trainer_exports():
    info = policy_info(RLLIB_MODELS["shared"])
    assert info["algo"] == "rllib-ppo-ma" and info["n_turbines"] is None  # a shared policy acts on any layout
    assert policy_info(RLLIB_MODELS["per_turbine"])["n_turbines"] == 9
    from safetensors.numpy import load_file

    names = load_file(RLLIB_MODELS["per_turbine"] / "policy.safetensors")
    assert {name.split(".")[1] for name in names} == {f"turbine_{i}" for i in range(9)}
    assert sorted(p.name for p in RLLIB_MODELS["shared"].iterdir()) == [
        "config.yaml", "model.json", "policy.safetensors", "vecnormalize.npz"]


def test_a_shared_model_acts_on_any_layout():
    layout = _layout("test_ccl_4x2", **SHORT)
    policy = load_policy(RLLIB_MODELS["shared"], layout)
    action, _ = policy.predict(np.zeros((2, layout.size), np.float32), episode_start=np.ones(2, bool))
    assert action.shape == (2, 8) and np.all(np.abs(action) <= 1)


def test_a_per_turbine_model_dispatches_each_turbine_to_its_own_network():
    import torch

    policy = load_policy(RLLIB_MODELS["per_turbine"], _layout("val_easy", **SHORT))
    network = policy.model
    x = torch.randn(3 * 9, network.observation_space.shape[0], generator=torch.Generator().manual_seed(0))
    action, _ = network.predict(x.numpy())
    rows = x.reshape(3, 9, -1)
    with torch.no_grad():
        each = torch.stack([network.actors[f"turbine_{i}"](rows[:, i]) for i in range(9)], dim=1)
    np.testing.assert_array_equal(action.reshape(3, 9), np.clip(each.numpy()[..., 0], -1, 1))
    assert not np.allclose(action.reshape(3, 9)[:, 0], action.reshape(3, 9)[:, 1])  # different networks


def test_a_per_turbine_model_refuses_another_layout(capsys):
    with pytest.raises(ValueError, match="cannot act on a farm of 8 turbines") as err:
        load_policy(RLLIB_MODELS["per_turbine"], _layout("test_ccl_4x2"))
    assert "\n" not in str(err.value)
    code = main(["evaluate", "--policy", str(RLLIB_MODELS["per_turbine"]), "--scenario", "test_ccl_4x2"])
    assert code == 2
    assert "a per-turbine policy for 9 turbines cannot act on test_ccl_4x2 (8 turbines)" in capsys.readouterr().err


def test_training_without_ray_is_one_line(tmp_path, capsys, monkeypatch):
    import importlib.util

    from _tiny import tiny_config

    real = importlib.util.find_spec
    def without_ray(name, *rest):
        return None if name.split(".")[0] == "ray" else real(name, *rest)

    monkeypatch.setattr(importlib.util, "find_spec", without_ray)
    config = tiny_config("rllib-ppo-ma", tmp_path)
    assert main(["train", "--algo", "rllib-ppo-ma", "--config", str(config), "--out", str(tmp_path / "run")]) == 2
    err = capsys.readouterr().err
    assert "needs Ray's RLlib, the [ray] extra" in err and not (tmp_path / "run").exists()


@pytest.mark.parametrize("obs_features, frame_stack, use_positions", [("tracking", 1, False), ("raw", 2, True)])
def test_the_trainers_env_observes_what_the_loaded_policy_computes(obs_features, frame_stack, use_positions):
    """FeaturedParallelEnv (RLlib's training env) against SharedAgentPolicy's features of the same global
    observations, and its dispatch against the single-agent env's."""
    import gymnasium as gym

    from agents.config import ENV_ID
    from agents.features import FrameStack
    from agents.multiagent import turbine_positions
    from agents.policies import SharedAgentPolicy
    from agents.wrappers import DispatchWrapper

    kwargs = {"version": 1, "scenario": "train_3x3_short", **SHORT}
    env = FeaturedParallelEnv(kwargs, action_mode="residual_teq_ccl", residual_scale=0.02,
                              use_positions=use_positions, obs_features=obs_features, frame_stack=frame_stack)
    positions = turbine_positions(env.env.env.base_scenario) if use_positions else None
    features = SharedAgentPolicy(_Stub(env), env.layout, None, "residual_teq_ccl", 0.02, obs_features,
                                 positions=positions)
    single = DispatchWrapper(gym.make(ENV_ID, scenario=load_scenario("train_3x3_short", **SHORT)),
                             "residual_teq_ccl", 0.02)
    stack, frames = FrameStack(frame_stack), None
    obs, _ = env.reset(seed=5)
    global_obs, _ = single.reset(seed=5)
    rng = np.random.default_rng(1)
    for k in range(12):
        np.testing.assert_array_equal(env.state(), global_obs)
        x = features._features(env.state()[None])
        frames, expected = stack.push(frames, x, np.full(len(x), k == 0))
        np.testing.assert_array_equal(np.stack([obs[a] for a in env.possible_agents]), expected)
        c = rng.uniform(-1, 1, 9).astype(np.float32)
        obs, rewards, _, _, _ = env.step({a: c[i : i + 1] for i, a in enumerate(env.possible_agents)})
        global_obs, reward, *_ = single.step(c)
        assert set(rewards.values()) == {reward}  # the shared farm reward


class _Stub:
    """A network stand-in: only its observation space is read when features are computed."""

    def __init__(self, env: FeaturedParallelEnv) -> None:
        from gymnasium import spaces

        from agents.features import local_feature_size

        size = local_feature_size(env.layout, env.obs_features)
        self.observation_space = spaces.Box(-np.inf, np.inf, (size,), np.float32)


def test_the_trainers_env_passes_pettingzoos_parallel_api_test():
    from pettingzoo.test import parallel_api_test

    kwargs = {"version": 1, "scenario": "train_3x3_short", "episode_s": 10.0, "signal_start_s": 2.0,
              "eval_start_s": 2.0}
    env = FeaturedParallelEnv(kwargs, action_mode="residual_teq_ccl", residual_scale=0.02, obs_features="tracking")
    parallel_api_test(env, num_cycles=120)  # runs past the 100-step truncation
