"""Recurrent PPO on ``apc_env/WakedFarm-v1``: one agent with an LSTM dispatches all turbines (sb3-contrib).

The observation lacks what the farm remembers: each turbine's generator-speed filter and
torque state, and the wakes in flight (about 50 s from one row to the next). A recurrent
policy can carry them in its hidden state; frame stacking (``frame_stack``, every
algorithm) is the feed-forward alternative. The env, action modes and normalisation are
:mod:`agents.common`'s, as for :mod:`agents.ppo`; the network is sb3-contrib's
``MlpLstmPolicy`` (an LSTM of ``lstm_hidden_size`` units before the actor and critic MLPs).
Its hidden state travels in ``predict``'s state when the trained agent acts
(:class:`agents.policies.AgentPolicy`). Run it through ``apc-bench train --algo rppo``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

from . import limits
from .common import make_env, mlp_parameters, sb3_policy_kwargs, seed_everything
from .ppo import Args as PPOArgs
from .ppo import ppo_kwargs

__all__ = ["Args", "build_network", "eval_policy", "main", "make_env", "make_model", "make_policy", "parameter_count",
           "policy_kwargs"]


@dataclass
class Args(PPOArgs):
    """Recurrent PPO hyperparameters (configs/agents/rppo.yaml): PPO's plus the LSTM's."""

    lstm_hidden_size: int
    """units of the LSTM (one layer; the critic has its own LSTM)"""

    def validate(self) -> None:
        super().validate()
        if not 1 <= self.lstm_hidden_size <= limits.MAX_LAYER_WIDTH:
            raise ValueError(f"lstm_hidden_size: must be in 1..{limits.MAX_LAYER_WIDTH:,}, got {self.lstm_hidden_size}")


def policy_kwargs(args: Args) -> dict:
    """The network's architecture (the model and a loaded network share it)."""
    return {"net_arch": list(args.net_arch), "log_std_init": args.log_std_init, "lstm_hidden_size": args.lstm_hidden_size}


def make_model(args: Args, env, tensorboard_log: str):
    from sb3_contrib import RecurrentPPO

    return RecurrentPPO("MlpLstmPolicy", env, policy_kwargs=policy_kwargs(args), **ppo_kwargs(args, tensorboard_log))


def build_network(args: Args, observation_space, action_space, acting: bool = False):
    """The recurrent policy network as ``make_model`` builds it, for loading saved tensors
    into; ``acting``: without an optimizer (:class:`agents.common.NoOptimizer`)."""
    from sb3_contrib import RecurrentPPO

    policy_class = RecurrentPPO.policy_aliases["MlpLstmPolicy"]
    return policy_class(observation_space, action_space, lambda _: args.learning_rate,
                        **sb3_policy_kwargs(policy_kwargs(args), acting))


def parameter_count(args: Args, observation_shape: tuple[int, ...], action_shape: tuple[int, ...]) -> int:
    """The parameters of :func:`build_network`'s network, from the config and the spaces alone (sb3-contrib's
    MlpLstmPolicy: an LSTM of ``lstm_hidden_size`` for the actor and one for the critic, then PPO's heads)."""
    n_in, n_act, h = math.prod(observation_shape), math.prod(action_shape), args.lstm_hidden_size
    lstm = 4 * h * (n_in + h) + 8 * h
    last = args.net_arch[-1] if args.net_arch else h
    heads = 2 * mlp_parameters([h, *args.net_arch]) + mlp_parameters([last, n_act]) + n_act + mlp_parameters([last, 1])
    return 2 * lstm + heads


def make_policy(args: Args, network, layout, normalizer, positions=None, name: str = "agent"):
    """The recurrent network as a benchmark policy (its LSTM state in ``predict``'s state)."""
    from .policies import AgentPolicy

    return AgentPolicy(network, layout, normalizer, args.action_mode, args.residual_scale, args.obs_features,
                       frame_stack=args.frame_stack, recurrent=True, name=name)


def eval_policy(args: Args):
    """``(model, layout, normalizer, scenario) -> policy`` for the periodic evaluation."""

    def build(model, layout, normalizer, scenario):
        return make_policy(args, model.policy, layout, normalizer)

    return build


def main(args: Args, out_dir: str | Path, resume: bool = False, progress: bool = True, callbacks=None) -> Path:
    """Train recurrent PPO into ``out_dir`` (or continue its latest checkpoint); the final model folder's path."""
    from . import runner

    run = runner.Run("rppo", args, out_dir)
    checkpoint = run.prepare(resume)

    # seeding: Python, numpy, torch (the farms are seeded through the model: farm i gets seed + i)
    seed_everything(args.seed, args.torch_threads, args.torch_deterministic)

    env, timer = make_env(args)
    model = make_model(args, runner.normalize(run, env), run.tb_dir)
    if checkpoint is not None:
        runner.resume(run, model, checkpoint)
    return runner.learn(run, model, timer, eval_policy(args), log_interval=1, progress=progress, callbacks=callbacks)


if __name__ == "__main__":
    from .train import script_main

    script_main("rppo")
