"""RLlib multi-agent PPO over the PettingZoo env: one shared policy, or one policy per turbine.

The third trainer (``apc-bench train --algo rllib-ppo-ma``; Ray's RLlib, the ``[ray]``
extra). Each turbine is an agent of ``apc_env.parallel_env``, seen through
:class:`agents.multiagent.FeaturedParallelEnv` (the observation features, the action mode on
a baseline, the reward transform of the other trainers) and RLlib's own PettingZoo wrapper
``ParallelPettingZooEnv``. RLlib's new API stack trains a ``MultiRLModule``: ``policies:
shared`` maps every turbine to one module (parameter sharing, as ppo-ma), ``per_turbine``
gives turbine i the module ``turbine_i``. Observations are normalised by a connector that
keeps one running mean and variance over all agents (:func:`_pooled_normalizer`: SB3's
formula, so the exported statistics act exactly as in training).

Exported model: the project's model folder (:mod:`agents.modelfile`), never an RLlib
checkpoint. Each module's actor (RLlib's ``encoder.actor_encoder`` MLP, the ``pi`` head and
its free log-std) is mapped by name (:func:`actor_tensors`) onto :class:`TurbineActors`, a
plain torch module rebuilt from the config by :func:`build_network`; its tensors are
prefixed by the module id (``actors.shared.*`` or ``actors.turbine_i.*``). The critic is not
exported: acting needs only the actor. Loading needs neither Ray nor RLlib, and the
loaded policy acts through :class:`agents.policies.SharedAgentPolicy` as ppo-ma does: a
shared model on any layout, a per-turbine model only on its own number of turbines.

Timesteps count agent transitions as in ppo-ma (one farm step of a 3 x 3 farm is 9); one
training iteration samples ``n_steps`` steps of each of the ``num_envs`` farms. RLlib samples
in the driver (no remote env runners, one local learner): on a small machine this is the
fastest, and the normaliser's statistics stay in one process. Runs cannot be resumed
(``checkpoint_every`` and ``keep_checkpoints`` are not used): an RLlib checkpoint is pickled.
A run is seeded from its config's seed alone (RLlib's, the farms' seed + i) and is bitwise
reproducible for a fixed ``PYTHONHASHSEED``: RLlib keeps an episode's agents in sets, whose
order of string ids (and with it which agent draws which exploration noise) changes with the
hash seed of the process.
"""

from __future__ import annotations

import json
import math
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from gymnasium import spaces
from torch import nn

from .common import BaseArgs, mlp_parameters
from .normalization import NORM_EPSILON, ObsNormalizer, merge_moments, observation_stats

__all__ = ["Args", "Exported", "TurbineActors", "actor_tensors", "build_algo", "build_network", "check_train",
           "eval_policy", "export", "main", "make_policy", "observation_space", "parameter_count", "trained_turbines"]
"""The script protocol of agents.algos (with the optional check_train and trained_turbines)."""

POLICIES = ("shared", "per_turbine")
SHARED_MODULE = "shared"
"""The module id of the shared policy (a per-turbine policy's ids are the agents', ``turbine_i``)."""


@dataclass
class Args(BaseArgs):
    """rllib-ppo-ma hyperparameters (configs/agents/rllib_ppo_ma.yaml), on top of :class:`BaseArgs`."""

    policies: str
    """shared: one policy for every turbine (acts on any layout); per_turbine: one per turbine (its layout only)"""
    learning_rate: float
    """Adam learning rate (RLlib ``lr``, constant)"""
    n_steps: int
    """steps per farm per iteration (RLlib ``rollout_fragment_length``; an iteration samples n_steps * num_envs
    farm steps)"""
    batch_size: int
    """minibatch size of the PPO update, in rows of each module (RLlib ``minibatch_size``): the shared module gets
    N rows per farm step, a per-turbine module one; at most the farm steps of an iteration (RLlib's rule)"""
    n_epochs: int
    """passes over each iteration's samples (RLlib ``num_epochs``)"""
    gamma: float
    """discount factor"""
    gae_lambda: float
    """GAE lambda (RLlib ``lambda``)"""
    clip_range: float
    """PPO clipping of the probability ratio (RLlib ``clip_param``)"""
    vf_clip: float
    """clipping of the value-function loss (RLlib ``vf_clip_param``, in reward units)"""
    ent_coef: float
    """entropy bonus (RLlib ``entropy_coeff``)"""
    vf_coef: float
    """weight of the value loss (RLlib ``vf_loss_coeff``)"""
    max_grad_norm: float
    """gradient clipping by global norm (RLlib ``grad_clip``)"""
    log_std_init: float
    """initial log standard deviation of the Gaussian policy (RLlib's free log-std, set after building)"""
    local_thrust_weight: float
    """each agent's extra penalty on its thrust's deviation from the farm mean (ParallelEnv keyword)"""
    use_positions: bool
    """give agents their (row, column) position features; false zeroes them (as ppo-ma)"""

    def validate(self) -> None:
        super().validate()
        if self.policies not in POLICIES:
            raise ValueError(f"policies: expected one of {', '.join(POLICIES)}, got {self.policies!r}")
        if self.norm_reward:
            raise ValueError("norm_reward: rllib-ppo-ma does not scale rewards (RLlib has no VecNormalize): set false, "
                             "or use reward_transform: robust")
        if self.local_thrust_weight < 0:
            raise ValueError(f"local_thrust_weight: must be >= 0, got {self.local_thrust_weight}")
        for key in ("n_steps", "batch_size", "n_epochs"):
            if getattr(self, key) < 1:
                raise ValueError(f"{key}: must be >= 1, got {getattr(self, key)}")
        if not 0 < self.gamma <= 1 or not 0 <= self.gae_lambda <= 1:
            raise ValueError("gamma must be in (0, 1] and gae_lambda in [0, 1]")
        if self.batch_size > self.farm_steps_per_iteration():
            raise ValueError(f"batch_size: RLlib takes at most the farm steps of an iteration, n_steps * num_envs = "
                             f"{self.farm_steps_per_iteration()}, got {self.batch_size}")
        if not 0 < self.learning_rate <= 1:
            raise ValueError(f"learning_rate: must be in (0, 1], got {self.learning_rate}")

    def check_scenarios(self) -> None:
        super().check_scenarios()
        if self.policies == "per_turbine":
            self.n_turbines()

    def n_turbines(self) -> int:
        """Turbines of the training farms; with per-turbine policies, every training and evaluation
        scenario must have this many (ValueError otherwise)."""
        from apc_env.scenario import load_scenario

        train = {load_scenario(s, **self.scenario_overrides).n_turbines for s in self.scenarios()}
        if len(train) != 1:
            raise ValueError(f"scenario: the training scenarios have {sorted(train)} turbines; rllib-ppo-ma trains "
                             "farms of one size")
        n = train.pop()
        if self.policies == "per_turbine":
            for name in self.eval_scenarios:
                m = load_scenario(name, **self.eval_overrides).n_turbines
                if m != n:
                    raise ValueError(f"eval_scenarios: {name} has {m} turbines, but per-turbine policies act only "
                                     f"on the {n} turbines they are trained on")
        return n

    def farm_steps_per_iteration(self) -> int:
        """Farm (env) steps one training iteration samples."""
        return self.n_steps * self.num_envs


def check_train(args: Args, resume: bool) -> None:
    """What ``apc-bench train`` refuses before any work: training farms of several sizes, a missing ``[ray]``
    extra, ``--resume``."""
    import importlib.util

    args.n_turbines()
    if importlib.util.find_spec("ray") is None or importlib.util.find_spec("ray.rllib") is None:
        raise ValueError("--algo rllib-ppo-ma needs Ray's RLlib, the [ray] extra: pip install -e '.[ray]' "
                         "(in a venv of its own: it pins gymnasium 1.2.2)")
    if resume:
        raise ValueError("--resume: rllib-ppo-ma runs cannot be resumed (an RLlib checkpoint is pickled, which the "
                         "project never loads): start the run again in a new --out")


# ---------------------------------------------------------------------------- the exported network

class _Actor(nn.Module):
    """RLlib's default PPO actor for a 1-D Box action: a tanh MLP, a linear mean head, a free log-std."""

    def __init__(self, obs_size: int, net_arch: list[int]) -> None:
        super().__init__()
        layers, width = [], obs_size
        for size in net_arch:
            layers += [nn.Linear(width, size), nn.Tanh()]
            width = size
        self.hidden = nn.Sequential(*layers)
        self.mean = nn.Linear(width, 1)
        self.log_std = nn.Parameter(torch.zeros(1))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.mean(self.hidden(x))


class TurbineActors(nn.Module):
    """The exported policy: the actor of each RLlib module, its tensors named ``actors.<module id>.*``.

    ``predict(x)`` takes the rows :class:`agents.policies.SharedAgentPolicy` builds, farm by
    farm and turbine by turbine ((B * N, d)); the shared actor acts on every row, a per-turbine
    model's actor i on the rows of turbine i. It returns the deterministic action (the
    Gaussian's mean) clipped to [-1, 1], as RLlib's module-to-env connector does.
    """

    def __init__(self, observation_space: Any, net_arch: list[int], n_turbines: int | None) -> None:
        super().__init__()
        self.observation_space = observation_space
        self.action_space = spaces.Box(-1.0, 1.0, (1,), dtype=np.float32)
        self.n_turbines = n_turbines
        ids = [SHARED_MODULE] if n_turbines is None else [f"turbine_{i}" for i in range(n_turbines)]
        size = int(np.prod(observation_space.shape))
        self.actors = nn.ModuleDict({mid: _Actor(size, list(net_arch)) for mid in ids})

    def set_training_mode(self, mode: bool) -> None:
        self.train(mode)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.n_turbines is None:
            return self.actors[SHARED_MODULE](x)
        rows = x.reshape(-1, self.n_turbines, x.shape[-1])
        out = [self.actors[f"turbine_{i}"](rows[:, i]) for i in range(self.n_turbines)]
        return torch.stack(out, dim=1).reshape(-1, 1)

    def predict(self, observation: Any, state: Any = None, episode_start: Any = None,
                deterministic: bool = True) -> tuple[np.ndarray, None]:
        x = torch.as_tensor(np.asarray(observation, dtype=np.float32))
        if self.n_turbines is not None and len(x) % self.n_turbines:
            raise ValueError(f"observation: {len(x)} rows are not whole farms of {self.n_turbines} turbines")
        with torch.no_grad():
            out = self.forward(x).numpy()
        return np.clip(out, -1.0, 1.0), None


def build_network(args: Args, observation_space, action_space, acting: bool = False):
    """The exported policy as the config describes it: one actor, or one per turbine (``action_space``
    (N,): a per-turbine model's N turbines, as its model.json records them); no optimizer, ``acting`` or not."""
    n = int(action_space.shape[0]) if args.policies == "per_turbine" else None
    return TurbineActors(observation_space, args.net_arch, n)


def parameter_count(args: Args, observation_shape: tuple[int, ...], action_shape: tuple[int, ...]) -> int:
    """The parameters of :func:`build_network`'s actors, from the config and the spaces alone (each: the tanh
    MLP, the mean head, the free log-std)."""
    n_in = int(np.prod(observation_shape))
    last = args.net_arch[-1] if args.net_arch else n_in
    actors = int(action_shape[0]) if args.policies == "per_turbine" else 1
    return actors * (mlp_parameters([n_in, *args.net_arch]) + mlp_parameters([last, 1]) + 1)


def actor_tensors(rllib_state: dict[str, Any], net_arch: list[int], prefix: str) -> dict[str, Any]:
    """One RLlib PPO module's actor tensors under :class:`TurbineActors`' names (``prefix`` = ``actors.<id>.``).

    RLlib's default PPO module (``vf_share_layers: false``, ``free_log_std: true``) names its
    actor ``encoder.actor_encoder.net.mlp.{0, 2, ...}`` (linear layers between tanh), ``pi.net.mlp.0``
    (the mean) and ``pi.log_std``. Every one of them must be there; the critic's are left out.
    """
    names = {}
    for k in range(len(net_arch)):
        for part in ("weight", "bias"):
            names[f"encoder.actor_encoder.net.mlp.{2 * k}.{part}"] = f"hidden.{2 * k}.{part}"
    names.update({"pi.net.mlp.0.weight": "mean.weight", "pi.net.mlp.0.bias": "mean.bias", "pi.log_std": "log_std"})
    missing = sorted(set(names) - set(rllib_state))
    if missing:
        raise ValueError(f"RLlib module state lacks {missing[0]!r}: not the default PPO module this exporter maps")
    return {prefix + ours: torch.as_tensor(np.asarray(rllib_state[theirs])).detach().clone().float().contiguous()
            for theirs, ours in names.items()}


def trained_turbines(folder: Any) -> int | None:
    """The turbines a saved model acts on: None (any layout) for a shared policy, else its N."""
    return None if folder.args.policies == "shared" else int(folder.action_shape[0])


def make_policy(args: Args, network, layout, normalizer, positions=None, name: str = "agent"):
    """The exported actors acting for each turbine (ppo-ma's :func:`agents.ppo_ma.make_policy`); a per-turbine
    model only on the number of turbines it was trained on (ValueError otherwise)."""
    from .ppo_ma import make_policy as shared_agent_policy

    n = getattr(network, "n_turbines", None)
    if n is not None and layout.n_turbines != n:
        raise ValueError(f"this per-turbine rllib-ppo-ma model has one policy for each of {n} turbines and cannot "
                         f"act on a farm of {layout.n_turbines} turbines (observation v{layout.version})")
    return shared_agent_policy(args, network, layout, normalizer, positions=positions, name=name)


def eval_policy(args: Args):
    """``(network, layout, normalizer, scenario) -> policy`` for the periodic evaluation."""
    from .multiagent import turbine_positions

    def build(network, layout, normalizer, scenario):
        positions = turbine_positions(scenario) if args.use_positions else None
        return make_policy(args, network, layout, normalizer, positions=positions)

    return build


# ---------------------------------------------------------------------------- RLlib

def _featured_env(args: Args, scenario: str):
    """The training env of one farm of ``scenario``: :class:`agents.multiagent.FeaturedParallelEnv`."""
    from .multiagent import FeaturedParallelEnv

    robust = args.reward_scale_pct if args.reward_transform == "robust" else None
    return FeaturedParallelEnv(args.env_kwargs(scenario), action_mode=args.action_mode,
                               residual_scale=args.residual_scale, use_positions=args.use_positions,
                               obs_features=args.obs_features, local_thrust_weight=args.local_thrust_weight,
                               frame_stack=args.frame_stack, robust_reward_scale_pct=robust)


class _FarmCreator:
    """RLlib's env creator: the i-th farm it creates runs scenario ``(i mod num_envs) // (num_envs / len)``
    (RLlib creates the ``num_envs`` farms of its vector env in order and seeds farm i with seed + i), wrapped
    in RLlib's ``ParallelPettingZooEnv``."""

    def __init__(self, args: Args) -> None:
        self.args = args
        self.created = 0

    def __call__(self, _config: Any = None):
        from ray.rllib.env.wrappers.pettingzoo_env import ParallelPettingZooEnv

        names = self.args.scenarios()
        farm = self.created % self.args.num_envs
        self.created += 1
        return ParallelPettingZooEnv(_featured_env(self.args, names[farm // (self.args.num_envs // len(names))]))


def _pooled_normalizer(clip_obs: float):
    """An env-to-module connector normalising every agent's observation with one running mean and variance.

    RLlib's ``MeanStdFilter`` keeps statistics per agent and divides by ``std + 1e-8``; a
    shared policy that acts on any layout needs statistics of no agent in particular, and the
    exported ``vecnormalize.npz`` holds one mean and variance. This keeps them pooled over the
    agents, updated with each step's observations of all agents before normalising (as SB3's
    VecNormalize with a batch), with SB3's formula (:class:`agents.normalization.ObsNormalizer`).
    Sampling runs in the driver only, so its statistics are never merged across env runners.
    """
    from ray.rllib.connectors.connector_v2 import ConnectorV2

    class PooledNormalizer(ConnectorV2):
        def __init__(self, input_observation_space=None, input_action_space=None, **kwargs) -> None:
            super().__init__(input_observation_space, input_action_space, **kwargs)
            self.mean = self.var = None
            self.count = 1e-4  # SB3's RunningMeanStd starts at epsilon

        def update(self, x: np.ndarray) -> None:
            """Chan's parallel update of the mean and variance with a batch ``x`` (B, d)."""
            if self.mean is None:
                self.mean, self.var = np.zeros(x.shape[1]), np.ones(x.shape[1])
            self.mean, self.var, self.count = merge_moments(self.mean, self.var, self.count, x.mean(axis=0),
                                                            x.var(axis=0), len(x))

        def normalize(self, x: np.ndarray) -> np.ndarray:
            return ObsNormalizer(self.mean, self.var, clip_obs, NORM_EPSILON)(x)

        def __call__(self, *, rl_module, batch, episodes, explore=None, shared_data=None, **kwargs):
            # farm by farm, turbine by turbine: RLlib's agent order follows a set's (PYTHONHASHSEED), and the
            # statistics' sums must not depend on it
            agents = [a for farm in episodes for a in sorted(self.single_agent_episode_iterator([farm]),
                                                             key=lambda e: _turbine_index(e.agent_id))]
            if not agents:
                return batch
            x = np.stack([np.asarray(e.get_observations(indices=-1), dtype=np.float64) for e in agents])
            self.update(x)
            for e, z in zip(agents, self.normalize(x)):
                e.set_observations(at_indices=-1, new_data=z)
            return batch

        def get_state(self, components=None, *, not_components=None, **kwargs):
            return {"mean": self.mean, "var": self.var, "count": self.count}

        def set_state(self, state) -> None:
            self.mean, self.var, self.count = state["mean"], state["var"], state["count"]

    return PooledNormalizer


def _turbine_index(agent_id: str) -> int:
    """i of an agent ``turbine_i``."""
    return int(agent_id.rsplit("_", 1)[1])


def _module_ids(args: Args) -> list[str]:
    if args.policies == "shared":
        return [SHARED_MODULE]
    return [f"turbine_{i}" for i in range(args.n_turbines())]


def ppo_config(args: Args, env_name: str):
    """The RLlib ``PPOConfig`` of a run (new API stack: env runner and learner in the driver)."""
    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.rllib.core.rl_module.multi_rl_module import MultiRLModuleSpec
    from ray.rllib.core.rl_module.rl_module import RLModuleSpec

    model = {"fcnet_hiddens": list(args.net_arch), "fcnet_activation": "tanh", "vf_share_layers": False,
             "free_log_std": True}
    specs = {mid: RLModuleSpec(model_config=dict(model)) for mid in _module_ids(args)}
    shared = args.policies == "shared"

    def policy_of(agent_id, episode=None, **kwargs):
        return SHARED_MODULE if shared else agent_id

    config = (
        PPOConfig()
        .environment(env_name)
        .framework("torch")
        .env_runners(num_env_runners=0, num_envs_per_env_runner=args.num_envs, rollout_fragment_length=args.n_steps,
                     gym_env_vectorize_mode="sync")
        .learners(num_learners=0)
        .training(train_batch_size_per_learner=args.farm_steps_per_iteration(), minibatch_size=args.batch_size,
                  num_epochs=args.n_epochs, lr=args.learning_rate, gamma=args.gamma, lambda_=args.gae_lambda,
                  clip_param=args.clip_range, vf_clip_param=args.vf_clip, entropy_coeff=args.ent_coef,
                  vf_loss_coeff=args.vf_coef, grad_clip=args.max_grad_norm, grad_clip_by="global_norm",
                  use_kl_loss=False)
        .multi_agent(policies=set(specs), policy_mapping_fn=policy_of)
        .rl_module(rl_module_spec=MultiRLModuleSpec(rl_module_specs=specs))
        .debugging(seed=args.seed)
        .reporting(metrics_num_episodes_for_smoothing=1)
    )
    if args.norm_obs:
        normalizer = _pooled_normalizer(args.clip_obs)
        config = config.env_runners(env_to_module_connector=lambda env, spaces=None, device=None: normalizer())
    return config


def _set_log_std(algo: Any, value: float) -> None:
    """Start every module's free log-std at ``value`` (RLlib starts it at 0), in the learner and the env runner."""
    weights = algo.learner_group.get_weights()
    for state in weights.values():
        state["pi.log_std"] = np.full_like(np.asarray(state["pi.log_std"]), value)
    algo.learner_group.set_weights(weights)
    algo.env_runner_group.sync_weights(from_worker_or_learner_group=algo.learner_group, inference_only=True)


def _normalizer_state(algo: Any) -> dict[str, Any] | None:
    """The pooled normaliser's statistics in the driver's env runner (None without one)."""
    from ray.rllib.core import COMPONENT_ENV_TO_MODULE_CONNECTOR as PIPELINE

    return algo.env_runner.get_state(components=PIPELINE).get(PIPELINE, {}).get("PooledNormalizer")


def module_states(algo: Any) -> dict[str, dict[str, Any]]:
    """Each RLlib module's tensors (the learner's, which the env runner acts with after each sync)."""
    return {mid: algo.get_module(mid).state_dict() for mid in algo.config.policies}


@dataclass(frozen=True)
class Exported:
    """The trained policy out of RLlib: the network, its normaliser, the statistics to save."""

    network: Any
    """:class:`TurbineActors` holding every module's actor"""
    normalizer: Any
    """an :class:`agents.normalization.ObsNormalizer`, or None without ``norm_obs``"""
    stats: dict[str, np.ndarray] | None
    """the arrays of ``vecnormalize.npz`` (None without ``norm_obs``)"""


def export(algo: Any, args: Args, observation_space: Any) -> Exported:
    """The actors of ``algo``'s modules loaded into :func:`build_network`'s network, by name
    (:func:`actor_tensors`), and the pooled statistics (mean 0 and variance 1 before any sample)."""
    from .modelfile import load_tensors_into

    ids = _module_ids(args)
    network = build_network(args, observation_space, spaces.Box(-1.0, 1.0, (len(ids),), dtype=np.float32))
    states = module_states(algo)
    tensors = {}
    for mid in ids:
        tensors.update(actor_tensors(states[mid], args.net_arch, f"actors.{mid}."))
    load_tensors_into(network, tensors, Path(f"RLlib modules {', '.join(ids)}"))
    network.set_training_mode(False)
    state = _normalizer_state(algo)
    if state is None:
        return Exported(network, None, None)
    size = observation_space.shape[0]
    if state["mean"] is None:
        state = {"mean": np.zeros(size), "var": np.ones(size), "count": state["count"]}
    stats = _vecnormalize_arrays(state, args)
    return Exported(network, ObsNormalizer(stats["obs_mean"], stats["obs_var"], args.clip_obs, NORM_EPSILON), stats)


def _vecnormalize_arrays(state: dict[str, Any], args: Args) -> dict[str, np.ndarray]:
    """The pooled statistics as the arrays of a ``vecnormalize.npz`` (no reward statistics: never scaled)."""
    return observation_stats(state["mean"], state["var"], state["count"], args.clip_obs, args.gamma)


def _agent_steps(result: dict[str, Any]) -> int:
    """Agent transitions sampled so far (the sum over agents of RLlib's lifetime counts)."""
    counts = result["env_runners"]["num_agent_steps_sampled_lifetime"]
    return int(sum(counts.values()))


def _start_ray() -> bool:
    """Ray for the trainer: the connected one, else a local one of 1 CPU (sampling and learning run in
    the driver); whether it was started here."""
    import ray

    if ray.is_initialized():
        return False
    ray.init(num_cpus=1, include_dashboard=False, log_to_driver=False, configure_logging=False)
    return True


ENV_NAME = "apc_bench_rllib_ppo_ma"
"""The name the run's env creator is registered under in Ray's registry."""


def observation_space(args: Args) -> Any:
    """Each agent's observation space (of the first training scenario's farm: all have the same)."""
    probe = _featured_env(args, args.scenarios()[0])
    space = probe.observation_space(probe.possible_agents[0])
    probe.close()
    return space


def build_algo(args: Args) -> Any:
    """RLlib's PPO of a run (:func:`ppo_config`), its env registered, every free log-std at ``log_std_init``.
    Ray must be running (:func:`_start_ray`)."""
    from ray.tune.registry import register_env

    register_env(ENV_NAME, _FarmCreator(args))
    algo = ppo_config(args, ENV_NAME).build_algo()
    torch.set_num_threads(args.torch_threads)
    _set_log_std(algo, args.log_std_init)
    return algo


def main(args: Args, out_dir: str | Path, resume: bool = False, progress: bool = True, callbacks=None) -> Path:
    """Train RLlib multi-agent PPO into ``out_dir``; the exported model folder's path."""
    check_train(args, resume)
    if callbacks:
        raise ValueError("callbacks: rllib-ppo-ma takes no SB3 callbacks")
    import ray

    from . import runner
    from .common import seed_everything
    from .modelfile import MODEL_DIR, save_model

    if not os.environ.get("PYTHONHASHSEED"):
        print("rllib-ppo-ma: PYTHONHASHSEED is not set, so this run is not bitwise reproducible (RLlib keeps an "
              "episode's agents in sets of strings); PYTHONHASHSEED=0 makes it so")
    n = args.n_turbines()
    run = runner.Run("rllib-ppo-ma", args, out_dir, n_agents_per_farm=n)
    run.prepare(False)
    seed_everything(args.seed, args.torch_threads, args.torch_deterministic)
    obs_space = observation_space(args)
    started = _start_ray()
    algo = None
    try:
        algo = build_algo(args)
        steps = _train(run, algo, args, obs_space, n, progress)
        out = export(algo, args, obs_space)
        final = save_model(run.dir / MODEL_DIR, "rllib-ppo-ma", args, out.network, obs_space.shape,
                           (1,) if args.policies == "shared" else (n,), vecnormalize=out.stats, num_timesteps=steps)
    finally:
        if algo is not None:
            algo.stop()
        if started:
            ray.shutdown()
    return final


def _train(run: Any, algo: Any, args: Args, obs_space: Any, n: int, progress: bool) -> int:
    """The training loop: iterations until ``total_timesteps`` agent transitions, evaluations every
    ``eval_every`` (and at the start and end), ``iterations.json`` and ``timing.json``; the steps trained."""
    build = eval_policy(args)
    iterations = math.ceil(args.total_timesteps / (args.farm_steps_per_iteration() * n))
    history: list[dict[str, Any]] = []
    steps, train_s = 0, 0.0

    def evaluate(step: int) -> None:
        out = export(algo, args, obs_space)
        run.evaluate_at(step, lambda layout, sc: build(out.network, layout, out.normalizer, sc))

    evaluate(0)
    last_eval = 0
    for i in range(iterations):
        t0 = time.perf_counter()
        result = algo.train()
        train_s += time.perf_counter() - t0
        steps = _agent_steps(result)
        history.append({"iteration": i + 1, "timesteps": steps, "env_steps": steps // n,
                        "wall_s": round(run.wall_s(), 3), "train_s": round(train_s, 3),
                        "episode_return_mean": _float(result["env_runners"].get("episode_return_mean"))})
        if progress:
            print(f"rllib-ppo-ma: iteration {i + 1}/{iterations}, {steps} agent steps, {train_s:.1f} s training")
        if steps - last_eval >= args.eval_every or i == iterations - 1:
            evaluate(steps)
            last_eval = steps
    (run.dir / "iterations.json").write_text(json.dumps(history, indent=1) + "\n")
    timing = {"session_wall_s": run.wall_s(), "iterations": len(history), "timesteps": steps, "env_steps": steps // n,
              "train_s": train_s, "iterations_per_s": len(history) / max(train_s, 1e-9),
              "timesteps_per_s": steps / max(train_s, 1e-9), "env_steps_per_s": steps / n / max(train_s, 1e-9),
              "eval_seconds": run.eval_seconds,
              "note": "rates are over algo.train() calls only (sampling and learning), without Ray's start, "
                      "the algorithm's build and the evaluations"}
    (run.dir / "timing.json").write_text(json.dumps(timing, indent=1) + "\n")
    return steps


def _float(value: Any) -> float | None:
    try:
        out = float(value)
    except (TypeError, ValueError):
        return None
    return out if math.isfinite(out) else None


if __name__ == "__main__":
    from .train import script_main

    script_main("rllib-ppo-ma")
