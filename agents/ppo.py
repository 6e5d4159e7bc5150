"""PPO on ``apc_env/WakedFarm-v0``: one agent dispatches all turbines (stable-baselines3).

The farms run in one native batched vector env, handed to SB3 through the bridge
``apc_env.envs.sb3`` (no subprocesses: one core call steps every farm). The action is
absolute or residual (``action_mode``, :mod:`agents.wrappers`); observations and rewards
are normalised by ``VecNormalize``. Run it through ``apc-bench train --algo ppo --config
configs/agents/ppo.yaml --out DIR`` or ``python -m agents.ppo --config ... --out ...``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from .common import BaseArgs, seed_everything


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
        rollout = self.n_steps * self.env_slots()
        if rollout % self.batch_size:
            raise ValueError(f"batch_size: must divide the rollout size n_steps * env slots = {rollout}")
        if not 0 < self.gamma <= 1 or not 0 <= self.gae_lambda <= 1:
            raise ValueError("gamma must be in (0, 1] and gae_lambda in [0, 1]")


    def env_slots(self) -> int:
        """SB3 envs: one per farm."""
        return self.num_envs


def make_env(args: BaseArgs):
    """The training VecEnv (bridge -> timer -> residual dispatch -> features -> monitor -> reward
    transform) and its timer."""
    from stable_baselines3.common.vec_env import VecMonitor

    from apc_env.envs.sb3 import make_sb3_vec_env

    from .features import TrackingFeaturesVecEnv
    from .runner import StepTimer
    from .wrappers import ResidualDispatchVecEnv, RobustReward, check_action_mode

    base = make_sb3_vec_env(args.num_envs, seed=None, info_keys=(), **args.env_kwargs())
    timer = StepTimer(base)
    env = timer
    baseline = check_action_mode(args.action_mode)
    if baseline is not None:
        env = ResidualDispatchVecEnv(env, base.venv.obs_layout, baseline, args.residual_scale)
    if args.obs_features == "tracking":
        env = TrackingFeaturesVecEnv(env, base.venv.obs_layout.n_turbines)
    env = VecMonitor(env)
    if args.reward_transform == "robust":
        env = RobustReward(env, args.reward_scale_pct)
    return env, timer


def make_model(args: Args, env, tensorboard_log: str):
    from stable_baselines3 import PPO

    return PPO(
        "MlpPolicy",
        env,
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
        policy_kwargs={"net_arch": list(args.net_arch), "log_std_init": args.log_std_init},
        tensorboard_log=tensorboard_log,
        seed=args.seed,
        device="cpu",
        verbose=0,
    )


def eval_policy(args: BaseArgs):
    """``(model, layout, normalizer, scenario) -> policy`` for the periodic evaluation."""
    from .policies import AgentPolicy

    def build(model, layout, normalizer, scenario):
        return AgentPolicy(model, layout, normalizer, args.action_mode, args.residual_scale, args.obs_features)

    return build


def main(args: Args, out_dir: str | Path, resume: bool = False, progress: bool = True, callbacks=None) -> Path:
    """Train PPO into ``out_dir`` (or continue its latest checkpoint); the final model's path."""
    from . import runner

    run = runner.Run("ppo", args, out_dir)
    checkpoint = run.prepare(resume)  # config.yaml written; the checkpoint to resume from, if any

    # seeding: Python, numpy, torch (the farms are seeded through the model: farm i gets seed + i)
    seed_everything(args.seed, args.torch_threads, args.torch_deterministic)

    env, timer = make_env(args)
    env = runner.normalize(run, env, checkpoint)
    if checkpoint is None:
        model = make_model(args, env, run.tb_dir)
    else:
        model = runner.load_checkpoint(run, checkpoint, env)
    return runner.learn(run, model, timer, eval_policy(args), progress=progress, callbacks=callbacks)


if __name__ == "__main__":
    from .train import script_main

    script_main("ppo")
