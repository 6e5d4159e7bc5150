"""What the training scripts share: the run arguments, seeding, the single-agent env and policy.

Every script's ``Args`` dataclass extends :class:`BaseArgs` with its algorithm's
hyperparameters; a config file must give every field (:mod:`agents.config`). The
single-agent scripts (:mod:`agents.ppo`, :mod:`agents.sac`) train on :func:`make_env` and
act through :func:`make_policy`.
"""

from __future__ import annotations

import random
from dataclasses import dataclass
from typing import Any

import numpy as np

from apc_env.safeio import excerpt

from . import limits
from .features import check_frame_stack, check_obs_features
from .wrappers import ACTION_MODES, check_action_mode, check_env_action_mode, check_reward_transform

EVAL_SEED_MIN = 10_000
"""Evaluation seeds start here; training farms are seeded below it (seed + i < 10,000)."""


@dataclass
class BaseArgs:
    """Run settings common to ppo, sac and ppo-ma (all required in a config file)."""

    seed: int
    """seed of the run: Python, numpy and torch, and the training farms (farm i: seed + i)"""
    total_timesteps: int
    """length of training in SB3 timesteps (transitions: farm steps for ppo and sac, agent steps for ppo-ma)"""
    torch_threads: int
    """torch intra-op threads (1 is fastest for these small networks and keeps runs reproducible)"""
    torch_deterministic: bool
    """torch.use_deterministic_algorithms: bitwise reproducible training for a given seed"""
    scenario: str | list[str]
    """training scenario(s): names from configs/scenarios or YAML paths; a list splits the num_envs farms
    evenly over them (farm i runs scenario i // (num_envs / len))"""
    scenario_overrides: dict
    """keyword overrides of the training scenario(s) (apc_env.scenario.OVERRIDE_KEYS), e.g. {episode_s: 30}"""
    num_envs: int
    """training farms stepping together (ppo-ma: farms, each giving N agent slots)"""
    env_action_mode: str
    """demand | shares | shares_ccl: the env's own action mode (gym.make(..., action_mode=...),
    apc_env/envs/allocation.py): normalised power demands, or one logit per turbine that the env turns into
    softmax shares of the next set point (plus the CCL correction in shares_ccl); the shares modes take
    action_mode absolute only. A saved agent's env is built in this mode wherever it is evaluated"""
    action_mode: str
    """the agents' dispatch on top of the env's action: absolute | incremental | residual_<baseline>
    (residual_teq_ccl, residual_teq_ccl_ff, ... any non-privileged baseline by name) |
    zero_sum_residual_<baseline> (the correction's farm total removed; agents/wrappers.py)"""
    residual_scale: float
    """residual modes: the largest correction per turbine; incremental: the largest change per control
    step; as a fraction of P_rated (5 MW)"""
    obs_features: str
    """raw | tracking | relative: the env's observation, with tracking differences appended, or with those
    and each turbine's deviations from the farm mean (agents/features.py)"""
    frame_stack: int
    """the network sees the last frame_stack (featured) observations, oldest first (1: only the current one)"""
    reward_transform: str
    """env | robust | teq_spread: train on the env's reward, on -log(1 + (e / s)^2) (agents/wrappers.py
    RobustReward), or on the env's reward with its thrust-spread term doubled, as the score weighs spread at
    teq_ccl's loads (SpreadReweight)"""
    reward_scale_pct: float
    """robust: the error scale s, in % of farm rated power (errors beyond it count logarithmically)"""
    norm_obs: bool
    """normalise observations with running statistics (VecNormalize)"""
    norm_reward: bool
    """scale rewards by the running std of the discounted return (VecNormalize)"""
    clip_obs: float
    """clip normalised observations to +-clip_obs"""
    net_arch: list[int]
    """hidden layer sizes of the policy and value (or Q) networks ([]: linear)"""
    eval_scenarios: list[str]
    """scenarios of the periodic evaluation during training (the validation scenarios: held out by their seeds)"""
    eval_overrides: dict
    """keyword overrides of the evaluation scenarios"""
    eval_seeds: list[int]
    """seeds of the periodic evaluation episodes (all >= 10,000: training never uses them); each
    evaluation scores the policy on every (scenario, seed) against ccl_tcl (the primary score)"""
    eval_every: int
    """evaluate every this many timesteps (at the next rollout boundary), and at the start and end"""
    checkpoint_every: int
    """write a checkpoint every this many timesteps (at the next rollout boundary)"""
    keep_checkpoints: int
    """how many of the latest checkpoints to keep (older ones are deleted)"""

    def validate(self) -> None:
        """Range checks (the config loader calls this and names the file on error). They read no file: a saved
        model's config is validated by them too, and loading a model reads nothing outside its folder."""
        check_action_mode(self.action_mode)
        check_env_action_mode(self.env_action_mode, self.action_mode)
        check_obs_features(self.obs_features)
        check_frame_stack(self.frame_stack)
        names = self.scenarios()
        if not names or self.num_envs % len(names):
            raise ValueError(f"scenario: {len(names)} scenarios must divide num_envs = {self.num_envs} evenly")
        if not self.eval_scenarios:
            raise ValueError("eval_scenarios: need at least one")
        check_reward_transform(self.reward_transform)
        if self.reward_scale_pct <= 0:
            raise ValueError(f"reward_scale_pct: must be > 0, got {self.reward_scale_pct}")
        positive = ("total_timesteps", "torch_threads", "num_envs", "eval_every", "checkpoint_every", "keep_checkpoints")
        for key in positive:
            if getattr(self, key) < 1:
                raise ValueError(f"{key}: must be >= 1, got {getattr(self, key)}")
        if not 0.0 < self.residual_scale <= 1.0:
            raise ValueError(f"residual_scale: must be in (0, 1], got {self.residual_scale}")
        if self.seed < 0 or self.seed + self.num_envs > EVAL_SEED_MIN:
            raise ValueError(f"seed: training farms are seeded seed .. seed + num_envs - 1, which must lie in [0, {EVAL_SEED_MIN})")
        if not self.eval_seeds or min(self.eval_seeds) < EVAL_SEED_MIN:
            raise ValueError(f"eval_seeds: need at least one, all >= {EVAL_SEED_MIN} (held out from training)")
        check_net_arch(self.net_arch)
        if self.clip_obs <= 0:
            raise ValueError("clip_obs must be > 0")

    def check_scenarios(self) -> None:
        """The checks that need the training or evaluation scenarios' files (ValueError, one line): run before
        training (:func:`agents.train.resolve_args`), never when a saved model is loaded. None here."""

    def scenarios(self) -> list[str]:
        """The training scenarios as a list."""
        return [self.scenario] if isinstance(self.scenario, str) else list(self.scenario)

    def env_kwargs(self, scenario: str | None = None) -> dict[str, Any]:
        """Keywords of a training env (env version, action mode, scenario, overrides): of ``scenario``, or of
        the first."""
        return {**self.interface_kwargs(), "scenario": scenario or self.scenarios()[0], **self.scenario_overrides}

    def interface_kwargs(self) -> dict[str, Any]:
        """The env keywords a policy of this config needs wherever it acts (training, evaluation, the
        leaderboard): the env version and, when not the default, the env's action mode."""
        return interface_kwargs(self.env_action_mode)


class NoOptimizer:
    """The optimizer of an SB3 policy built to act only (a loaded model, :func:`agents.loading.load_network`).

    SB3's policies build their optimizer in ``__init__``, and the first torch optimizer of a process imports
    ``torch._dynamo``: about 1.2 s of a loaded PPO agent's 3 s start here, in every leaderboard worker and every
    ``apc-bench evaluate``, for an optimizer that never steps. Training builds its model with the real one."""

    def __init__(self, params: Any, lr: float = 0.0, **kwargs: Any) -> None:
        self.param_groups: list[dict[str, Any]] = []


def sb3_policy_kwargs(kwargs: dict[str, Any], acting: bool) -> dict[str, Any]:
    """SB3 ``policy_kwargs``, with :class:`NoOptimizer` for a network built to act only."""
    return {**kwargs, "optimizer_class": NoOptimizer} if acting else kwargs


def interface_kwargs(env_action_mode: str) -> dict[str, Any]:
    """``{"version": ..., "action_mode": ...}`` of an agent whose config has ``env_action_mode`` (the action mode
    left out when it is the default ``demand``, so a demand agent's env keywords are what they always were)."""
    out: dict[str, Any] = {"version": env_version()}
    if env_action_mode != "demand":
        out["action_mode"] = env_action_mode
    return out


def check_net_arch(net_arch: list[int], key: str = "net_arch") -> None:
    """ValueError unless ``net_arch`` is at most MAX_LAYERS hidden layers of 1 to MAX_LAYER_WIDTH units."""
    if len(net_arch) > limits.MAX_LAYERS or not all(1 <= w <= limits.MAX_LAYER_WIDTH for w in net_arch):
        raise ValueError(f"{key}: at most {limits.MAX_LAYERS} hidden layers of 1 to {limits.MAX_LAYER_WIDTH:,} units "
                         f"([] is a linear policy), got {excerpt(net_arch, 60)}")


def mlp_parameters(sizes: list[int]) -> int:
    """The weights and biases of a chain of linear layers of these sizes (input, hidden ..., output)."""
    return sum((a + 1) * b for a, b in zip(sizes[:-1], sizes[1:]))


def env_version() -> int:
    """The version of the env the agents train on (the config's env-id block)."""
    from apc_env.registration import env_version as version

    from .config import ENV_ID

    return version(ENV_ID)


__all__ = ["ACTION_MODES", "BaseArgs", "EVAL_SEED_MIN", "check_net_arch", "eval_policy", "make_env", "make_policy",
           "mlp_parameters", "seed_everything"]


def seed_everything(seed: int, torch_threads: int = 1, deterministic: bool = True) -> None:
    """Seed Python, numpy and torch; set torch's threads and determinism."""
    import torch

    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)
    torch.set_num_threads(torch_threads)
    torch.use_deterministic_algorithms(deterministic)


def make_env(args: BaseArgs):
    """The single-agent training VecEnv (bridge -> timer -> dispatch -> features -> frames -> monitor
    -> reward transform) and its timer."""
    from .features import TrackingFeaturesVecEnv
    from .wrappers import DispatchVecEnv, StepTimer

    base = make_farms(args)
    timer = StepTimer(base)
    env = timer
    layout = base.obs_layout
    if args.action_mode != "absolute":
        env = DispatchVecEnv(env, layout, args.action_mode, args.residual_scale)
    if args.obs_features != "raw":
        env = TrackingFeaturesVecEnv(env, layout, args.obs_features)
    return finish_env(env, args), timer


def finish_env(env, args: BaseArgs):
    """The wrappers every training env ends with: frame stacking, the episode monitor, the reward transform."""
    from stable_baselines3.common.vec_env import VecMonitor

    from .features import FrameStackVecEnv
    from .wrappers import RobustReward, SpreadReweight

    if args.frame_stack > 1:
        env = FrameStackVecEnv(env, args.frame_stack)
    env = VecMonitor(env)
    if args.reward_transform == "robust":
        env = RobustReward(env, args.reward_scale_pct)
    if args.reward_transform == "teq_spread":
        env = SpreadReweight(env)
    return env


def make_farms(args: BaseArgs):
    """The training farms as one SB3 VecEnv: the bridge over **one** batched vector env whose farms
    play the training scenarios in equal shares, scenario after scenario (farm j plays the j //
    (num_envs / len(scenarios))-th; each as in a batch of its scenario alone): one env step a
    vector step, whatever the mix (:func:`mix_kwargs`)."""
    from .sb3_bridge import make_sb3_vec_env
    from .wrappers import SPREAD_INFO_KEY

    keys = (SPREAD_INFO_KEY,) if args.reward_transform == "teq_spread" else ()
    base = make_sb3_vec_env(args.num_envs, seed=None, info_keys=keys, **mix_kwargs(args))
    base.obs_layout = base.venv.obs_layout
    return base


def mix_kwargs(args: BaseArgs) -> dict[str, Any]:
    """The vector env's keywords for ``num_envs`` farms split evenly over the training scenarios (in
    order; the farms' scenarios as one list when there are several)."""
    names = args.scenarios()
    kwargs = args.env_kwargs(names[0])
    if len(names) > 1:
        per = args.num_envs // len(names)
        kwargs["scenario"] = [name for name in names for _ in range(per)]
    return kwargs


def make_policy(args: BaseArgs, network: Any, layout: Any, normalizer: Any, positions: Any = None, name: str = "agent"):
    """A single-agent network (over all N turbines) as a benchmark policy (:class:`agents.policies.AgentPolicy`)."""
    from .policies import AgentPolicy

    return AgentPolicy(network, layout, normalizer, args.action_mode, args.residual_scale, args.obs_features,
                       frame_stack=args.frame_stack, name=name)


def eval_policy(args: BaseArgs):
    """``(model, layout, normalizer, scenario) -> policy`` for the periodic evaluation."""

    def build(model, layout, normalizer, scenario):
        return make_policy(args, model, layout, normalizer)

    return build
