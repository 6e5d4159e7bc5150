"""SAC on ``apc_env/WakedFarm-v1``: one agent dispatches all turbines (stable-baselines3).

Off-policy, so a few farms suffice (``num_envs``); each env step adds ``num_envs``
transitions to the replay buffer and ``gradient_steps`` updates follow every
``train_freq`` env steps. The same env, action modes and normalisation as :mod:`agents.ppo`.
Checkpoints also hold the replay buffer (plain arrays, :mod:`agents.checkpoint`), so a
resumed run continues with the experience it had.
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
    """SAC hyperparameters (configs/agents/sac.yaml), on top of :class:`BaseArgs`."""

    learning_rate: float
    """Adam learning rate of actor, critics and temperature (constant)"""
    buffer_size: int
    """replay buffer capacity in transitions"""
    learning_starts: int
    """transitions of uniformly random actions before learning starts"""
    batch_size: int
    """minibatch size of each gradient step"""
    tau: float
    """Polyak averaging coefficient of the target critics"""
    gamma: float
    """discount factor"""
    train_freq: int
    """env steps (of all farms together) between training phases"""
    gradient_steps: int
    """gradient steps per training phase"""
    ent_coef: str | float
    """entropy temperature: a number, "auto" (learned) or "auto_<initial value>\""""

    def validate(self) -> None:
        super().validate()
        if self.buffer_size < self.batch_size or self.train_freq < 1 or self.gradient_steps < 1:
            raise ValueError("need buffer_size >= batch_size, train_freq >= 1 and gradient_steps >= 1")
        if not 0 < self.tau <= 1 or not 0 < self.gamma <= 1:
            raise ValueError("tau and gamma must be in (0, 1]")
        if not 0 < self.learning_rate <= 1:
            raise ValueError(f"learning_rate: must be in (0, 1], got {self.learning_rate}")


def policy_kwargs(args: Args) -> dict:
    """The networks' architecture (SB3 ``policy_kwargs``): the model and a loaded network share it."""
    return {"net_arch": list(args.net_arch)}


def make_model(args: Args, env, tensorboard_log: str):
    from stable_baselines3 import SAC

    return SAC(
        "MlpPolicy",
        env,
        learning_rate=args.learning_rate,
        buffer_size=args.buffer_size,
        learning_starts=args.learning_starts,
        batch_size=args.batch_size,
        tau=args.tau,
        gamma=args.gamma,
        train_freq=args.train_freq,
        gradient_steps=args.gradient_steps,
        ent_coef=args.ent_coef,
        policy_kwargs=policy_kwargs(args),
        tensorboard_log=tensorboard_log,
        seed=args.seed,
        device="cpu",
        verbose=0,
    )


def build_network(args: Args, observation_space, action_space, acting: bool = False):
    """SAC's policy (actor, critics, target critics) as ``make_model`` builds it, for loading saved tensors
    into; ``acting``: without an optimizer (:class:`agents.common.NoOptimizer`)."""
    from stable_baselines3 import SAC

    policy_class = SAC.policy_aliases["MlpPolicy"]
    return policy_class(observation_space, action_space, lambda _: args.learning_rate,
                        **sb3_policy_kwargs(policy_kwargs(args), acting))


def parameter_count(args: Args, observation_shape: tuple[int, ...], action_shape: tuple[int, ...]) -> int:
    """The parameters of :func:`build_network`'s policy, from the config and the spaces alone (SB3's SAC
    MlpPolicy: the actor's MLP with its mean and log-std heads; two Q networks on observation and action,
    and their two targets)."""
    n_in, n_act = math.prod(observation_shape), math.prod(action_shape)
    last = args.net_arch[-1] if args.net_arch else n_in
    actor = mlp_parameters([n_in, *args.net_arch]) + 2 * mlp_parameters([last, n_act])
    return actor + 4 * mlp_parameters([n_in + n_act, *args.net_arch, 1])


def main(args: Args, out_dir: str | Path, resume: bool = False, progress: bool = True, callbacks=None) -> Path:
    """Train SAC into ``out_dir`` (or continue its latest checkpoint); the final model folder's path."""
    from . import runner

    run = runner.Run("sac", args, out_dir)
    checkpoint = run.prepare(resume)

    # seeding: Python, numpy, torch (the farms are seeded through the model: farm i gets seed + i)
    seed_everything(args.seed, args.torch_threads, args.torch_deterministic)

    env, timer = make_env(args)
    model = make_model(args, runner.normalize(run, env), run.tb_dir)
    if checkpoint is not None:
        runner.resume(run, model, checkpoint)  # the replay buffer too
    return runner.learn(run, model, timer, eval_policy(args), log_interval=10, progress=progress, callbacks=callbacks)


if __name__ == "__main__":
    from .train import script_main

    script_main("sac")
