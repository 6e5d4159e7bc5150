"""Tiny agent configs for smoke runs: the shipped config of an algorithm with small settings.

Runs are tiny (30 s episodes, a few hundred to a few thousand steps, 16-unit networks, one
torch thread) so that a training run takes seconds on 2 cores.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import yaml

from agents.algos import algorithm
from agents.config import ENV_ID, agents_config_dir

SHORT = {"episode_s": 30.0, "signal_start_s": 5.0, "eval_start_s": 5.0}
"""A 300-step version of train_3x3_short for smoke runs."""


def tiny_config(algo: str, tmp_path: Path, name: str | None = None, **changes) -> Path:
    """A tiny config of ``algo`` written to ``tmp_path`` (the shipped file with small settings)."""
    data = yaml.safe_load((agents_config_dir() / algorithm(algo).config).read_text())
    block = data[ENV_ID]
    block.update(
        total_timesteps=1024, num_envs=2, scenario="train_3x3_short", scenario_overrides=dict(SHORT),
        eval_scenarios=["val_easy"], eval_overrides=dict(SHORT),
        eval_seeds=[10000, 10001], eval_every=512, checkpoint_every=512, keep_checkpoints=3, net_arch=[16, 16],
    )
    if algo in ("ppo", "ppo-ma", "rppo"):
        block.update(n_steps=64, batch_size=128, n_epochs=2)
    if algo == "ppo-ma":
        block.update(total_timesteps=2304, num_envs=1, batch_size=192, eval_every=1152, checkpoint_every=1152)
    if algo == "rllib-ppo-ma":  # iterations of 2 farms x 32 steps = 576 agent steps
        block.update(total_timesteps=1152, num_envs=2, n_steps=32, batch_size=64, n_epochs=2, eval_every=1152)
    if algo == "ars":  # iterations of 2 x 2 directions x 2 farms x 300 steps = 2400 farm steps
        block.update(total_timesteps=4800, num_envs=2, n_directions=2, top_directions=1, eval_every=2400,
                     checkpoint_every=2400)
    if algo == "sac":
        block.update(total_timesteps=400, learning_starts=100, buffer_size=2000, batch_size=64,
                     eval_every=200, checkpoint_every=200)
    block.update(changes)
    path = tmp_path / f"{name or algo}.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


PREFIX_STEPS = {"ppo": 4096, "ppo-ma": 9216, "ars": 3_328_000, "ars_shares": 832_000}
"""A shipped configuration's first rollout and update (ppo: 64 farms x 64 steps; ppo-ma: 64 farms x 9 agents x 16;
ars: one iteration, 64 perturbed networks x 4 episodes of each of its three scenarios; ars_shares: one iteration,
32 perturbed networks x 2 episodes of each of its three scenarios)."""
PREFIX_CONFIGS = {"ars_shares": ("ars", "ars_shares.yaml")}
"""A prefix that is not its algorithm's shipped config: name -> (algorithm, config in configs/agents)."""


def prefix_config(name: str) -> tuple[str, str]:
    """(algorithm, config file) of a prefix of :data:`PREFIX_STEPS`."""
    return PREFIX_CONFIGS[name] if name in PREFIX_CONFIGS else (name, algorithm(name).config)


PREFIX_GOLDEN = Path(__file__).resolve().parent / "data" / "shipped_prefix.npz"
"""Every tensor of the network after the prefix (``algo/name``), recorded by ``python tests/_tiny.py prefix``."""
PREFIX_ATOL = 1e-5
"""How far a retrained prefix may be from the recorded one: torch's kernels round differently on
different CPUs (its AVX-512 and scalar kernels on one machine gave networks up to 1.6e-6 apart,
1-ULP action differences), while the prefix's update moves weights by about 1e-3."""


def prefix_tensors(name: str, tmp_path: Path) -> dict[str, np.ndarray]:
    """Train the shipped config of ``name`` (:func:`prefix_config`) from its seed for ``PREFIX_STEPS[name]`` steps
    (one tiny evaluation: evaluations do not touch the training's generators); the network's tensors."""
    from safetensors.numpy import load_file

    from agents.train import train

    algo, config = prefix_config(name)
    data = yaml.safe_load((agents_config_dir() / config).read_text())
    data[ENV_ID].update(total_timesteps=PREFIX_STEPS[name], eval_scenarios=["val_easy"], eval_overrides=dict(SHORT),
                        eval_seeds=[10000], eval_every=10**9, checkpoint_every=10**9)
    path = tmp_path / f"{name}_prefix.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    model = train(algo, path, tmp_path / f"{name}_prefix", progress=False)
    return dict(sorted(load_file(model / "policy.safetensors").items()))


ROLLOUT_PREFIXES = {"ars_residual_tfb": "ars_residual_tfb.yaml"}
"""Shipped ARS configs whose first iteration is too long for CI (ars_residual_tfb: 3,328,000 farm steps on teq_tfb,
62-116 s), checked on a smaller prefix instead (:func:`rollout_prefix`): name -> config in configs/agents."""


def rollout_prefix(name: str) -> dict[str, np.ndarray]:
    """The first rollouts of the shipped config ``name`` (:data:`ROLLOUT_PREFIXES`) from its seed: the network it
    starts from, the episode seeds, and the returns of the first direction's two policies (theta + nu d_1,
    theta - nu d_1) on iteration 1's episodes of each training scenario, with the features those episodes visited
    (their sum and sum of squares, what the observation statistics are updated with). The directions and seeds are
    the full config's draws (:func:`agents.ars.iteration_draws`: 32 directions, then the seeds); the rollouts run in
    a trainer of the same config with one direction (2 of the 64 policies: 2 x 4 x 13,000 = 104,000 farm steps), the
    config's 4 episodes per scenario, so that each policy's network runs on the same rows (4 farms x 9 turbines) as in
    the full iteration: its returns there were equal to these to the bit (the first episode of each scenario,
    captured in the committed config's first iteration)."""
    import dataclasses

    import torch

    from agents.ars import Args, Trainer, iteration_draws
    from agents.common import seed_everything
    from agents.config import load_config

    _, args = load_config(agents_config_dir() / ROLLOUT_PREFIXES[name], Args)
    n_scenarios = len(args.scenarios())
    seed_everything(args.seed, args.torch_threads, args.torch_deterministic)  # as agents.ars.main
    trainer = Trainer(dataclasses.replace(args, n_directions=1, top_directions=1))
    try:
        theta = trainer.network.flat().double()
        directions, seeds = iteration_draws(trainer.rng, args.n_directions, theta.numel(), trainer.per, n_scenarios)
        both = torch.cat([theta + args.noise_std * directions[:1], theta - args.noise_std * directions[:1]]).float()
        out = {"theta": theta.numpy(), "seeds": np.stack(seeds)}
        for part, scenario_seeds in enumerate(seeds):
            out[f"returns/{args.scenarios()[part]}"] = trainer._episodes(part, both, scenario_seeds)
        out["feature_sum"], out["feature_sumsq"] = trainer.stats._sum.copy(), trainer.stats._sumsq.copy()
    finally:
        trainer.close()
    return out


SHIPPED_GOLDEN = Path(__file__).resolve().parent / "data" / "shipped_models_golden.npz"
"""Observations of ccl_tcl on test_ccl_agc (40 s, seed 0, every 20th step) and each shipped agent's action on
them (the whole policy: features, normalisation, network, dispatch; one torch thread)."""


def golden_observations():
    """(layout, observations) of the shipped agents' golden file."""
    import gymnasium as gym

    from apc_env.scenario import load_scenario
    from baselines import make_baseline

    sc = load_scenario("test_ccl_agc", episode_s=40.0, signal_start_s=10.0, eval_start_s=30.0)
    env = gym.make(ENV_ID, scenario=sc)
    layout = env.unwrapped.obs_layout
    policy = make_baseline("ccl_tcl", layout)
    obs, _ = env.reset(seed=0)
    state, rows = None, []
    for k in range(sc.n_steps):
        if k % 20 == 0:
            rows.append(obs)
        action, state = policy.predict(obs, state)
        obs, *_ = env.step(action)
    return layout, np.array(rows, dtype=np.float32)


def shipped_actions() -> dict[str, np.ndarray]:
    from agents.loading import load_policy
    from apc_env.app.leaderboard import shipped_agents

    layout, obs = golden_observations()
    out = {"observations": obs}
    for spec in shipped_agents():
        name, path = spec.split("=", 1)
        action, _ = load_policy(path, layout).predict(obs, episode_start=np.ones(len(obs), bool))
        out[f"{name}/policy_action"] = action
    return out


RLLIB_MODELS = {policies: Path(__file__).resolve().parent / "data" / f"rllib_ppo_ma_{policies}"
                for policies in ("shared", "per_turbine")}
"""Tiny rllib-ppo-ma model folders (a few kB) that the main suite loads and evaluates without Ray."""
RLLIB_NET_ARCH = {"shared": [16, 16], "per_turbine": [8]}


def record_rllib_models() -> None:
    """Train the tiny models of :data:`RLLIB_MODELS` with ``apc-bench train`` (needs the [ray] extra; run with
    ``PYTHONHASHSEED=0 python tests/_tiny.py rllib``, which makes them bitwise reproducible)."""
    import shutil
    import tempfile

    from apc_env.app.cli import main

    for policies, target in RLLIB_MODELS.items():
        with tempfile.TemporaryDirectory() as tmp:
            config = tiny_config("rllib-ppo-ma", Path(tmp), policies=policies, net_arch=RLLIB_NET_ARCH[policies],
                                 eval_seeds=[10000])
            assert main(["train", "--algo", "rllib-ppo-ma", "--config", str(config), "--out", f"{tmp}/run"]) == 0
            shutil.rmtree(target, ignore_errors=True)
            shutil.copytree(Path(tmp) / "run" / "model", target)
        print(target)


def _merged(path: Path, new: dict[str, np.ndarray], keep: set[str]) -> dict[str, np.ndarray]:
    """``new`` plus the recorded entries of ``path`` whose prefix (before "/") is in ``keep``: re-recording one
    algorithm or agent leaves the others as they were recorded (on whichever machine)."""
    if not path.is_file():
        return new
    with np.load(path, allow_pickle=False) as old:
        kept = {k: old[k] for k in old.files if k.split("/", 1)[0] in keep}
    return {**kept, **new}


if __name__ == "__main__":  # python tests/_tiny.py prefix|shipped [NAME ...] | rllib: record a golden file or the tiny models
    import sys
    import tempfile

    import torch

    torch.set_num_threads(1)
    command, names = (sys.argv[1], sys.argv[2:]) if len(sys.argv) > 1 else ("", [])
    if command == "prefix":
        algos = names or [*PREFIX_STEPS, *ROLLOUT_PREFIXES]
        with tempfile.TemporaryDirectory() as tmp:
            golden = {f"{algo}/{k}": v for algo in algos
                      for k, v in (rollout_prefix(algo) if algo in ROLLOUT_PREFIXES
                                   else prefix_tensors(algo, Path(tmp))).items()}
        np.savez(PREFIX_GOLDEN, **_merged(PREFIX_GOLDEN, golden, {*PREFIX_STEPS, *ROLLOUT_PREFIXES} - set(algos)))
        print(PREFIX_GOLDEN)
    elif command == "shipped":
        everything = shipped_actions()
        agents = {k.split("/", 1)[0] for k in everything if "/" in k}
        now = {k: v for k, v in everything.items() if not names or k.split("/", 1)[0] in names or "/" not in k}
        np.savez(SHIPPED_GOLDEN, **_merged(SHIPPED_GOLDEN, now, agents - set(names) if names else set()))
        print(SHIPPED_GOLDEN)
    elif command == "rllib" and not names:  # in the Ray venv, with PYTHONHASHSEED=0 (agents/rllib_ppo_ma.py)
        record_rllib_models()
    else:
        raise SystemExit("usage: python tests/_tiny.py prefix|shipped [NAME ...] | rllib")
