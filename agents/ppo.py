"""PPO on ``apc_env/WakedFarm-v1``: one agent dispatches all turbines (stable-baselines3).

The farms run in one native batched vector env, handed to SB3 through the bridge
``agents.sb3_bridge`` (no subprocesses: one core call steps every farm; the env and the
policy wrapper are :mod:`agents.common`'s, shared with SAC). The action is absolute or
residual (``action_mode``, :mod:`agents.wrappers`); observations and rewards are
normalised by ``VecNormalize``. Run it through ``apc-bench train --algo ppo --config
configs/agents/ppo.yaml --out DIR`` or ``python -m agents.ppo --config ... --out ...``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

from .common import BaseArgs, eval_policy, make_env, make_policy, mlp_parameters, sb3_policy_kwargs, seed_everything

__all__ = ["Args", "build_network", "eval_policy", "main", "make_env", "make_model", "make_policy", "parameter_count",
           "policy_kwargs"]
"""The script protocol of agents.algos; the env and the policy wrapper are agents.common's."""


@dataclass
class Args(BaseArgs):
    """PPO hyperparameters (configs/agents/ppo.yaml), on top of :class:`BaseArgs`."""

    learning_rate: float
    """Adam learning rate (constant)"""
    n_steps: int
    """steps per farm per rollout (the rollout holds n_steps * num_envs transitions)"""
    batch_size: int
    """minibatch size of the PPO update"""
    n_epochs: int
    """passes over each rollout"""
    gamma: float
    """discount factor (0.99: a horizon of about 100 steps = 10 s)"""
    gae_lambda: float
    """GAE lambda"""
    clip_range: float
    """PPO clipping of the probability ratio"""
    ent_coef: float
    """entropy bonus"""
    vf_coef: float
    """weight of the value loss"""
    max_grad_norm: float
    """gradient clipping norm"""
    log_std_init: float
    """initial log standard deviation of the Gaussian policy (exploration)"""
    target_kl: float | None
    """stop an update early when the KL divergence exceeds this (null: never)"""

    def validate(self) -> None:
        super().validate()
        for key in ("n_steps", "batch_size", "n_epochs"):
            if getattr(self, key) < 1:
                raise ValueError(f"{key}: must be >= 1, got {getattr(self, key)}")
        if not 0 < self.learning_rate <= 1:
            raise ValueError(f"learning_rate: must be in (0, 1], got {self.learning_rate}")
        if not 0 < self.gamma <= 1 or not 0 <= self.gae_lambda <= 1:
            raise ValueError("gamma must be in (0, 1] and gae_lambda in [0, 1]")

    def check_scenarios(self) -> None:
        super().check_scenarios()
        rollout = self.n_steps * self.env_slots()
        if rollout % self.batch_size:
            raise ValueError(f"batch_size: must divide the rollout size n_steps * env slots = {rollout}")

    def env_slots(self) -> int:
        """SB3 envs: one per farm."""
        return self.num_envs


def policy_kwargs(args: Args) -> dict:
    """The network's architecture (SB3 ``policy_kwargs``): the model and a loaded network share it."""
    return {"net_arch": list(args.net_arch), "log_std_init": args.log_std_init}


def ppo_kwargs(args: Args, tensorboard_log: str | None) -> dict:
    """The constructor arguments of PPO (and of sb3-contrib's RecurrentPPO) from the config, but the policy's."""
    return dict(
        learning_rate=args.learning_rate,
        n_steps=args.n_steps,
        batch_size=args.batch_size,
        n_epochs=args.n_epochs,
        gamma=args.gamma,
        gae_lambda=args.gae_lambda,
        clip_range=args.clip_range,
        ent_coef=args.ent_coef,
        vf_coef=args.vf_coef,
        max_grad_norm=args.max_grad_norm,
        target_kl=args.target_kl,
        tensorboard_log=tensorboard_log,
        seed=args.seed,
        device="cpu",
        verbose=0,
    )


def make_model(args: Args, env, tensorboard_log: str):
    from stable_baselines3 import PPO

    return PPO("MlpPolicy", env, policy_kwargs=policy_kwargs(args), **ppo_kwargs(args, tensorboard_log))


def build_network(args: Args, observation_space, action_space, acting: bool = False):
    """PPO's policy network as ``make_model`` builds it, for loading saved tensors
    into; ``acting``: without an optimizer (:class:`agents.common.NoOptimizer`)."""
    from stable_baselines3 import PPO

    policy_class = PPO.policy_aliases["MlpPolicy"]
    return policy_class(observation_space, action_space, lambda _: args.learning_rate,
                        **sb3_policy_kwargs(policy_kwargs(args), acting))


def parameter_count(args: Args, observation_shape: tuple[int, ...], action_shape: tuple[int, ...]) -> int:
    """The parameters of :func:`build_network`'s network, from the config and the spaces alone (SB3's MlpPolicy:
    separate policy and value MLPs of ``net_arch``, the action mean, a log-std per action, the value head)."""
    n_in, n_act = math.prod(observation_shape), math.prod(action_shape)
    last = args.net_arch[-1] if args.net_arch else n_in
    return 2 * mlp_parameters([n_in, *args.net_arch]) + mlp_parameters([last, n_act]) + n_act + mlp_parameters([last, 1])


def main(args: Args, out_dir: str | Path, resume: bool = False, progress: bool = True, callbacks=None) -> Path:
    """Train PPO into ``out_dir`` (or continue its latest checkpoint); the final model folder's path."""
    from . import runner

    run = runner.Run("ppo", args, out_dir)
    checkpoint = run.prepare(resume)  # config.yaml written; the checkpoint to resume from, if any

    # seeding: Python, numpy, torch (the farms are seeded through the model: farm i gets seed + i)
    seed_everything(args.seed, args.torch_threads, args.torch_deterministic)

    env, timer = make_env(args)
    model = make_model(args, runner.normalize(run, env), run.tb_dir)
    if checkpoint is not None:
        runner.resume(run, model, checkpoint)  # every tensor, counter, env state and generator of the checkpoint
    return runner.learn(run, model, timer, eval_policy(args), log_interval=1, progress=progress, callbacks=callbacks)


if __name__ == "__main__":
    from .train import script_main

    script_main("ppo")
