"""The clients users bring, each run for real on the recipes of docs/clients.md.

Every test takes its recipe block from docs/clients.md as it stands (so the documentation
is what is tested) and runs it small: lines ending in ``# budget`` get the test's values
(20 s episodes or shorter, a few hundred to a few thousand steps). The clients are those of
the ``clients`` extra; each is imported inside its test, so collecting the suite stays fast.
"""

from __future__ import annotations

import os
import re
import shlex
import subprocess
import sys
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest

import apc_env  # noqa: F401  (registration)
from apc_env.envs.episodes import REWARD_INFO_KEYS

ROOT = Path(__file__).resolve().parents[1]
CLIENTS_MD = ROOT / "docs" / "clients.md"
SHORT = {"episode_s": 20.0, "eval_start_s": 0.0}  # 200 control steps


def recipe(name: str, **budget: Any) -> tuple[str, str]:
    """The language and code of the block after ``<!-- recipe: name -->`` in docs/clients.md,
    with each ``budget`` line (``key = ...  # budget``) set to the given value."""
    text = CLIENTS_MD.read_text()
    match = re.search(rf"<!-- recipe: {re.escape(name)} -->\s*```(\w+)\n(.*?)```", text, re.S)
    assert match, f"docs/clients.md has no recipe {name!r}"
    language, code = match.groups()
    for key, value in budget.items():
        code, n = re.subn(rf"^{key} = .*# budget$", f"{key} = {value!r}  # budget", code, flags=re.M)
        assert n == 1, f"recipe {name!r} has no budget line for {key!r}"
    return language, code


def run_recipe(name: str, **budget: Any) -> dict[str, Any]:
    """Execute a Python recipe and return its namespace."""
    language, code = recipe(name, **budget)
    assert language == "python"
    namespace: dict[str, Any] = {"__name__": f"recipe_{name}"}
    exec(compile(code, f"{CLIENTS_MD}:{name}", "exec"), namespace)  # noqa: S102 - our own documentation
    return namespace


def run_command(name: str, extra: list[str], cwd: Path) -> str:
    """Run a shell recipe (one command line) with ``extra`` arguments appended; its output."""
    language, code = recipe(name)
    assert language == "bash"
    argv = shlex.split(code.strip())
    assert argv[0] == "python"
    env = {
        **os.environ,
        "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]),
        "OMP_NUM_THREADS": "1",  # one torch thread: the suite runs two workers on two cores
    }
    done = subprocess.run(
        [sys.executable, *argv[1:], *extra], cwd=cwd, env=env, capture_output=True, text=True, timeout=600
    )
    assert done.returncode == 0, f"{name} failed:\n{done.stdout[-3000:]}\n{done.stderr[-3000:]}"
    return done.stdout


@pytest.fixture(autouse=True)
def _one_torch_thread():
    """One torch thread per test: the suite runs two workers on two cores."""
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


# ----------------------------------------------------------------------------- TorchRL


def test_torchrl_gymenv_with_frame_skip():
    """GymEnv passes frameskip; our TypeError makes TorchRL repeat actions itself, so a 200-step
    episode ends after 100 TorchRL steps with frame_skip=2; check_env_specs passes."""
    ns = run_recipe("torchrl_gymenv", overrides=SHORT, steps=300)
    env, rollout = ns["env"], ns["rollout"]
    assert env.wrapper_frame_skip == 2
    assert rollout.batch_size == (300,)
    assert rollout["next", "observation"].shape == (300, 90)
    truncated = rollout["next", "truncated"].squeeze(-1).numpy()
    assert np.flatnonzero(truncated).tolist() == [99, 199, 299]
    assert np.isfinite(rollout["next", "reward"].numpy()).all()


def test_torchrl_pettingzoo_wrapper():
    """check_env_specs passes: reset's info has step's keys (TorchRL sizes the specs from reset)."""
    ns = run_recipe("torchrl_pettingzoo", overrides=SHORT, steps=300)
    env, rollout = ns["env"], ns["rollout"]
    assert env.group_map == {"turbine": [f"turbine_{i}" for i in range(9)]}
    info = rollout["next", "turbine", "info"]
    assert {*REWARD_INFO_KEYS, "power_w", "farm_reference_w", "time_s"} <= set(info.keys())
    assert ns["tracking"].shape == (300, 9)
    assert (ns["tracking"] <= 0).all()
    # the episode ends after 200 steps, the reset restarts the clock
    time_s = info["time_s"][:, 0].numpy()
    assert time_s[199] == pytest.approx(20.0) and time_s[200] == pytest.approx(0.1)


def test_torchrl_vector_env_disabled_autoreset():
    """16 farms in one batched core; TorchRL resets the finished ones through reset_mask."""
    ns = run_recipe("torchrl_vector", overrides={"episode_s": 5.0, "eval_start_s": 0.0}, steps=120)
    env, rollout = ns["env"], ns["rollout"]
    assert env.batch_size == (16,)
    assert rollout.batch_size == (16, 120)
    truncated = rollout["next", "truncated"].squeeze(-1).numpy()
    assert [np.flatnonzero(row).tolist() for row in truncated] == [[49, 99]] * 16
    time_s = rollout["next", "time_s"].numpy()
    np.testing.assert_allclose(time_s[:, [0, 49, 50, 99, 100]], np.tile([0.1, 5.0, 0.1, 5.0, 0.1], (16, 1)))
    assert rollout["next", "power_w"].shape == (16, 120, 9)


# ----------------------------------------------------------------------------- SuperSuit + SB3


def test_supersuit_sb3_ppo_trains_reproducibly():
    """The recipe trains PPO with one policy for all turbines; two runs give the same network;
    SB3's seed= fails on SuperSuit's VecEnv, as the recipe says."""
    import supersuit as ss
    import torch
    from stable_baselines3 import PPO

    budget = {"overrides": {"episode_s": 10.0, "eval_start_s": 0.0}, "total_steps": 2 * 128 * 36}
    runs = [run_recipe("supersuit_sb3", **budget) for _ in range(2)]
    first, second = (torch.nn.utils.parameters_to_vector(r["model"].policy.parameters()).detach() for r in runs)
    model = runs[0]["model"]
    assert model.num_timesteps == 2 * 128 * 36 and model.env.num_envs == 36
    assert torch.equal(first, second)
    episodes = list(model.ep_info_buffer)
    assert len(episodes) == 2 * 36 and {e["l"] for e in episodes} == {100}
    farms = ss.concat_vec_envs_v1(
        ss.pettingzoo_env_to_vec_env_v1(apc_env.parallel_env(**SHORT)), 1, num_cpus=0, base_class="stable_baselines3"
    )
    with pytest.raises(AttributeError, match="seed"):
        PPO("MlpPolicy", farms, seed=0)


# ----------------------------------------------------------------------------- rl-zoo3


def test_rl_zoo3_train_and_enjoy(tmp_path):
    """The recipe's command lines, from the repository root: 4,096 training steps, then 300
    steps of the trained agent on 20 s episodes."""
    logs = tmp_path / "logs"
    run_command("rl_zoo3_train", ["-n", "4096", "--eval-freq", "-1", "-f", str(logs)], cwd=ROOT)
    run_dir = logs / "ppo" / "apc_env-WakedFarm-v1_1"
    assert (run_dir / "apc_env-WakedFarm-v1.zip").is_file()
    assert (run_dir / "apc_env-WakedFarm-v1" / "vecnormalize.pkl").is_file()
    out = run_command(
        "rl_zoo3_enjoy", ["-f", str(logs), "-n", "300", "--env-kwargs", "episode_s:20.0", "eval_start_s:0.0"], cwd=ROOT
    )
    assert "Episode Length 200" in out


# ----------------------------------------------------------------------------- CleanRL


def test_cleanrl_wrapper_stack_on_both_vector_paths():
    """Same seeds and actions: the first episode of every farm has the same return and length on
    SyncVectorEnv (same-step autoreset) and on the native vector env (next-step); observations
    and rewards stay within the stack's clipping."""
    ns = run_recipe("cleanrl", overrides={"episode_s": 5.0, "eval_start_s": 0.0})
    n = ns["num_envs"]

    def episodes(envs: gym.vector.VectorEnv, stats_in_final_info: bool) -> list[tuple[int, float, int]]:
        envs.reset(seed=0)
        rng = np.random.default_rng(0)
        found = []
        for _ in range(120):
            action = rng.uniform(-1.5, 1.5, envs.action_space.shape).astype(np.float32)
            obs, reward, _, _, infos = envs.step(action)
            assert np.abs(obs).max() <= 10.0 and np.abs(reward).max() <= 10.0
            source = infos.get("final_info", {}) if stats_in_final_info else infos
            if "episode" in source:
                for i in np.flatnonzero(source["_episode"]):
                    found.append((int(i), float(source["episode"]["r"][i]), int(source["episode"]["l"][i])))
        envs.close()
        return found

    sync = episodes(ns["envs"], stats_in_final_info=True)
    native = episodes(ns["native"], stats_in_final_info=False)
    assert len(sync) == len(native) == 2 * n
    assert {length for *_, length in sync + native} == {50}
    first_sync, first_native = sorted(sync[:n]), sorted(native[:n])
    assert [i for i, *_ in first_sync] == list(range(n))
    np.testing.assert_allclose([r for _, r, _ in first_sync], [r for _, r, _ in first_native], rtol=1e-12)
    assert all(r < 0 for _, r, _ in sync)


# ----------------------------------------------------------------------------- RecordVideo


def test_record_video_writes_a_clip(tmp_path, monkeypatch):
    """A 3 s episode: 31 frames (reset and 30 steps) at 10 frames/s, 960 x 400."""
    import imageio_ffmpeg

    monkeypatch.chdir(tmp_path)
    run_recipe("record_video", overrides={"episode_s": 3.0, "eval_start_s": 0.0})
    clip = tmp_path / "videos" / "rl-video-episode-0.mp4"
    assert clip.is_file()
    frames, seconds = imageio_ffmpeg.count_frames_and_secs(str(clip))
    assert frames == 31 and seconds == pytest.approx(3.1)
    reader = imageio_ffmpeg.read_frames(str(clip))
    assert next(reader)["size"] == (960, 400)
    reader.close()


# ----------------------------------------------------------------------------- the allocation action modes


def test_torchrl_recipes_in_the_shares_modes():
    """The TorchRL recipes with ``action_mode`` in their keywords: the specs check and the rollouts run."""
    ns = run_recipe("torchrl_pettingzoo", overrides={**SHORT, "action_mode": "shares"}, steps=150)
    assert ns["env"].action_spec["turbine", "action"].shape == (9, 1)
    assert ns["rollout"]["next", "turbine", "info", "power_demand_w"].shape == (150, 9)
    ns = run_recipe("torchrl_vector", overrides={"episode_s": 5.0, "eval_start_s": 0.0, "action_mode": "shares_ccl"},
                    steps=60)
    assert ns["env"].batch_size == (16,)
    assert np.isfinite(ns["rollout"]["next", "farm_power_w"].numpy()).all()


def test_supersuit_sb3_ppo_in_the_shares_mode():
    """One PPO rollout and update of the SuperSuit recipe with each turbine sending its logit."""
    budget = {"overrides": {"episode_s": 5.0, "eval_start_s": 0.0, "action_mode": "shares"}, "total_steps": 128 * 36}
    model = run_recipe("supersuit_sb3", **budget)["model"]
    assert model.num_timesteps == 128 * 36
    assert {e["l"] for e in model.ep_info_buffer} == {50}


@pytest.mark.slow
def test_rl_zoo3_train_and_enjoy_in_the_shares_mode(tmp_path):
    """rl-zoo3's command lines with the mode in ``--env-kwargs`` (which replaces the YAML's, so the
    scenario is repeated): one short rollout and update, then 250 steps of the agent. Slow (two
    subprocesses, tens of seconds); the keyword reaches ``gymnasium.make`` as in the test above."""
    logs = tmp_path / "logs"
    kwargs = ["--env-kwargs", "scenario:'train_3x3_short'", "action_mode:'shares'", "episode_s:20.0", "eval_start_s:0.0"]
    run_command("rl_zoo3_train", ["-n", "256", "--eval-freq", "-1", "--hyperparams", "n_steps:64", "-f", str(logs),
                                  *kwargs], cwd=ROOT)
    out = run_command("rl_zoo3_enjoy", ["-f", str(logs), "-n", "250", *kwargs], cwd=ROOT)
    assert "Episode Length 200" in out


# ----------------------------------------------------------------------------- the recipes themselves


def test_every_recipe_is_tested():
    """Each marked recipe of docs/clients.md has a test above (and RLlib's is unmarked: not run)."""
    names = set(re.findall(r"<!-- recipe: ([a-z0-9_]+) -->", CLIENTS_MD.read_text()))
    tested = set(re.findall(r'(?:run_recipe|run_command)\(\s*"(\w+)"', Path(__file__).read_text()))
    assert names == tested == {
        "rl_zoo3_train", "rl_zoo3_enjoy", "supersuit_sb3", "torchrl_gymenv", "torchrl_pettingzoo", "torchrl_vector",
        "cleanrl", "record_video",
    }
