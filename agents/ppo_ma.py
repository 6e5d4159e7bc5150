"""Parameter-shared PPO over the turbine agents of the PettingZoo env: one network is every turbine's policy.

The ``num_envs`` farms, stepped together on the batched core, give ``num_envs * N`` agent
slots of one SB3 ``VecEnv`` (:class:`agents.multiagent.SharedPolicyVecEnv`: the agent axis
folded into the batch; each slot sees and earns what the PettingZoo env's agent does); PPO
trains one policy on all their transitions. Each agent sees its local observation (own turbine, farm, position)
and outputs its own demand or, in a residual mode, its own correction to the baseline's.
The reward is the farm's shared one (plus an optional local thrust term). Because the
network only sees one turbine at a time, the trained policy acts on any number of turbines
(:class:`agents.policies.SharedAgentPolicy`), e.g. the held-out 4 x 2 farm.

Timesteps count agent transitions: one farm step of a 3 x 3 farm is 9 timesteps.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from .common import finish_env, seed_everything
from .ppo import Args as PPOArgs
from .ppo import build_network, make_model, parameter_count

__all__ = ["Args", "build_network", "eval_policy", "main", "make_env", "make_model", "make_policy", "parameter_count"]
"""The script protocol of agents.algos; the model and network are PPO's."""


@dataclass
class Args(PPOArgs):
    """ppo-ma hyperparameters (configs/agents/ppo_ma.yaml): PPO's plus the multi-agent ones."""

    local_thrust_weight: float
    """each agent's extra penalty on its thrust's deviation from the farm mean (ParallelEnv keyword)"""
    use_positions: bool
    """give agents their (row, column) position features; false zeroes them, so the policy needs
    only the observation to act on any layout (positions cannot be recovered from it)"""

    def env_slots(self) -> int:
        """SB3 envs: one per agent of every farm (reads the training scenarios: for training only)."""
        from apc_env.scenario import load_scenario

        per = self.num_envs // len(self.scenarios())
        return sum(per * load_scenario(name, **self.scenario_overrides).n_turbines for name in self.scenarios())

    def validate(self) -> None:
        super().validate()
        if self.local_thrust_weight < 0:
            raise ValueError(f"local_thrust_weight: must be >= 0, got {self.local_thrust_weight}")


def make_env(args: Args):
    """The shared-policy VecEnv of ``num_envs`` batched farms (timer -> frames -> monitor) and its timer."""
    from .multiagent import SharedPolicyVecEnv
    from .wrappers import StepTimer

    base = SharedPolicyVecEnv(
        args.num_envs,
        [args.env_kwargs(name) for name in args.scenarios()],
        action_mode=args.action_mode,
        residual_scale=args.residual_scale,
        use_positions=args.use_positions,
        obs_features=args.obs_features,
        local_thrust_weight=args.local_thrust_weight,
    )
    timer = StepTimer(base)
    return finish_env(timer, args), timer


def make_policy(args: Args, network, layout, normalizer, positions=None, name: str = "agent"):
    """The shared network acting for each turbine (:class:`agents.policies.SharedAgentPolicy`).

    A network trained with ``use_positions: true`` needs the turbines' position features
    (``positions``, :func:`agents.multiagent.turbine_positions`); ValueError without them.
    """
    from .policies import SharedAgentPolicy

    if args.use_positions and positions is None:
        raise ValueError("this ppo-ma agent was trained with use_positions: true and needs the turbines' position "
                         "features (load_policy(path, layout, positions=turbine_positions(scenario)))")
    return SharedAgentPolicy(network, layout, normalizer, args.action_mode, args.residual_scale, args.obs_features,
                             positions=positions if args.use_positions else None, frame_stack=args.frame_stack,
                             name=name)


def eval_policy(args: Args):
    """``(model, layout, normalizer, scenario) -> policy`` for the periodic evaluation."""
    from .multiagent import turbine_positions

    def build(model, layout, normalizer, scenario):
        positions = turbine_positions(scenario) if args.use_positions else None
        return make_policy(args, model, layout, normalizer, positions=positions)

    return build


def main(args: Args, out_dir: str | Path, resume: bool = False, progress: bool = True, callbacks=None) -> Path:
    """Train parameter-shared PPO into ``out_dir`` (or continue its latest checkpoint); the final model folder."""
    from . import runner

    n_agents = args.env_slots() // args.num_envs
    run = runner.Run("ppo-ma", args, out_dir, n_agents_per_farm=n_agents)
    checkpoint = run.prepare(resume)

    # seeding: Python, numpy, torch (farm m is seeded seed + m through the model)
    seed_everything(args.seed, args.torch_threads, args.torch_deterministic)

    env, timer = make_env(args)
    model = make_model(args, runner.normalize(run, env), run.tb_dir)
    if checkpoint is not None:
        runner.resume(run, model, checkpoint)
    return runner.learn(run, model, timer, eval_policy(args), log_interval=1, progress=progress, callbacks=callbacks)


if __name__ == "__main__":
    from .train import script_main

    script_main("ppo-ma")
