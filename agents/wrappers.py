"""Action options: absolute or incremental dispatch, or residual dispatch around a reference controller.

``action_mode`` in an agent config selects one (on top of the env's own ``env_action_mode``: the env's
``demand`` action for all of them; the env's allocation modes ``shares`` / ``shares_ccl``, whose action is
one logit per turbine, take ``absolute`` only, :func:`check_env_action_mode`):

- ``absolute``: the agent's action is the env's action (normalised power demands,
  demand = (a + 1) / 2 P_rated); the identity.
- ``incremental``: the agent outputs a bounded change c in [-1, 1]^N of each turbine's
  demand, worth ``residual_scale`` * c * P_rated per control step, added to its previous
  action (the first step of an episode starts from the demands the farm was reset with,
  read from the observation):

      a_env(k) = clip(a_env(k - 1) + 2 residual_scale c(k), -1, 1)

  Absolute demands need about 1 kW of precision on a 5 MW range; an increment of at most
  ``residual_scale`` P_rated per step turns the same exploration noise into a small
  random walk around the current dispatch.
- ``residual_<baseline>`` (``residual_teq_ccl``, ``residual_teq_ccl_ff``, ... any non-privileged
  baseline of :mod:`baselines` by its name): the agent outputs a bounded correction c in [-1, 1]^N, worth ``residual_scale`` * c *
  P_rated of power demand per turbine, added to the action that the baseline (from
  :mod:`baselines`) computes from the same observation:

      a_env = clip(a_baseline(obs, state) + 2 residual_scale c, -1, 1)

  (2 residual_scale: a demand of x P_rated is 2 x in action units).
- ``zero_sum_residual_<baseline>``: the same with c replaced by c minus its mean over the turbines
  that can follow a raised demand (in service, not saturated, not asked for rated:
  :func:`baselines.base.cannot_follow`; 0 for the others, whose raise could not be delivered), so the
  corrections sum to zero (until the env's clip at 0 and P_rated): the agent moves load between
  turbines and the farm total stays the baseline's, whose
  set-point tracking is then not the agent's to learn (a correction of the farm total costs the
  primary score one point per 0.01 % of P_n of mean tracking error, while the reward's quadratic
  tracking term hardly sees it). A turbine's correction is at most 2 ``residual_scale`` P_rated.

  In both residual modes the baseline's
  integrator state lives in the wrapper and is reset at every episode start. Where the
  correction is not zero, the baseline is told the demands the env applies
  (:meth:`baselines.base.BaselinePolicy.record_applied`, as the privileged search tells its base):
  ``teq_ccl_aw``'s rate-limit model and ``teq_tfb``'s SCADA delay identification, which finds the
  delay from the echo of its own demands in the observation, then model the demands actually
  sent (without it ``teq_tfb`` would find no echo, take the delay to be longer than its window and
  switch its thrust feedback off). With a zero correction the baseline's state is its own, to the bit.

:class:`Dispatch` is the composition itself, stateless (the state is passed in and
returned, as in ``predict``); the wrappers below, the shared-policy env and the loaded
policies of :mod:`agents.policies` all call it, so a trained agent acts identically in
training, through a wrapper and through ``apc_env.evaluation.evaluate``.
"""

from __future__ import annotations

import time
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper

from apc_env.envs.observation import ObservationLayout, action_to_demand, demand_to_action

ACTION_MODES: dict[str, str | None] = {
    "absolute": None,
    "incremental": None,
    "residual_uniform": "uniform",
    "residual_ccl_tcl": "ccl_tcl",
    "residual_prop_ccl": "prop_ccl",
    "residual_teq_ccl": "teq_ccl",
    "residual_teq_ccl_ff": "teq_ccl_ff",
}
"""Action mode -> the baseline a residual agent corrects (None: absolute or incremental dispatch). These are
the modes the shipped configs use; ``residual_<name>`` names any other non-privileged baseline of
``baselines.BASELINES`` the same way (:func:`check_action_mode`), so a new baseline is a residual base by
its name alone."""
RESIDUAL_PREFIX = "residual_"
ZERO_SUM_PREFIX = "zero_sum_residual_"
"""``zero_sum_residual_<baseline>``: the residual with its mean over the turbines in service removed (see the
module docstring), so that it moves load between turbines and leaves the farm total to the baseline."""


def check_action_mode(mode: str) -> str | None:
    """The baseline name of an action mode (None for ``absolute`` and ``incremental``); ValueError for an
    unknown mode or a residual on an unknown or privileged baseline."""
    if mode in ACTION_MODES:
        return ACTION_MODES[mode]
    if isinstance(mode, str) and (mode.startswith(RESIDUAL_PREFIX) or mode.startswith(ZERO_SUM_PREFIX)):
        from baselines import BASELINES

        name = mode[len(ZERO_SUM_PREFIX if mode.startswith(ZERO_SUM_PREFIX) else RESIDUAL_PREFIX):]
        if name in BASELINES and not getattr(BASELINES[name], "privileged", False):
            return name
        known = ", ".join(n for n, c in BASELINES.items() if not getattr(c, "privileged", False))
        raise ValueError(f"action_mode: {mode!r} is a residual on {name!r}, which is not a non-privileged "
                         f"baseline (known: {known})")
    raise ValueError(f"action_mode: expected absolute, incremental, residual_<baseline> or "
                     f"zero_sum_residual_<baseline> ({', '.join(ACTION_MODES)}, ...), got {mode!r}")


ENV_ACTION_MODES: tuple[str, ...] = ("demand", "shares", "shares_ccl")
"""The env's own action modes (``apc_env.envs.allocation.ACTION_MODES``), which a config's ``env_action_mode``
picks: what the env makes of the action the agent's ``action_mode`` composes. The agents' modes compose power
demands, so only ``absolute`` runs on top of the shares modes (the network's output is then the logits)."""


def check_env_action_mode(env_mode: str, agent_mode: str) -> str:
    """``env_mode`` if the env has it and the agent's ``action_mode`` composes with it; ValueError otherwise."""
    from apc_env.envs.allocation import ACTION_MODES as ENV_MODES

    if env_mode not in ENV_MODES:
        raise ValueError(f"env_action_mode: expected one of {', '.join(ENV_MODES)}, got {env_mode!r}")
    if env_mode != "demand" and agent_mode != "absolute":
        raise ValueError(f"env_action_mode {env_mode!r} takes logits, not power demands: action_mode must be "
                         f"'absolute' (the network's output is the logits), got {agent_mode!r}")
    return env_mode


class Dispatch:
    """The env action of a batch from the agent's output ``(B, N)`` in [-1, 1] (see the module docstring).

    ``act(obs, state, episode_start, output) -> (action (B, N) float32, next state)``: ``obs``
    are the env's (unfeatured) observations ``(B, D)``; ``state`` is None at the start, then
    what ``act`` returned (the baseline's integrators, or the previous action).
    """

    def __init__(self, mode: str, layout: ObservationLayout, scale: float) -> None:
        self.mode = mode
        self.baseline_name = check_action_mode(mode)
        if not 0.0 < scale <= 1.0:
            raise ValueError(f"residual_scale: must be in (0, 1] (a fraction of P_rated), got {scale}")
        self.layout = layout
        self.scale = float(scale)
        self.gain = 2.0 * self.scale
        self.zero_sum = mode.startswith(ZERO_SUM_PREFIX)
        self.baseline = None
        if self.baseline_name is not None:
            from baselines import make_baseline

            self.baseline = make_baseline(self.baseline_name, layout)

    def act(self, obs: np.ndarray, state: Any, episode_start: np.ndarray, output: np.ndarray) -> tuple[np.ndarray, Any]:
        c = np.clip(np.asarray(output, dtype=np.float64), -1.0, 1.0)
        if self.mode == "absolute":
            return c.astype(np.float32), None
        if self.mode == "incremental":
            start = np.asarray(episode_start, bool).reshape(-1)
            applied = demand_to_action(np.asarray(obs, np.float64)[:, self.layout.slices["power_demand_w"]], 1.0)
            prev = applied if state is None else np.where(start[:, None], applied, state)
            action = np.clip(prev + self.gain * c, -1.0, 1.0)
            return action.astype(np.float32), action
        first = (np.full(len(c), state is None) if episode_start is None
                 else np.asarray(episode_start, bool).reshape(-1) | (state is None))
        if self.zero_sum:
            c = self._zero_sum(obs, c)
        base, state = self.baseline.predict(obs, state=state, episode_start=episode_start, deterministic=True)
        action = np.clip(base + self.gain * c, -1.0, 1.0).astype(np.float32)
        corrected = np.any(c != 0.0, axis=1)
        if corrected.any():  # the baseline is told the demands the env applies where the residual changed them
            state = self.baseline.record_applied(state, action_to_demand(action, self.layout.rated_power_w),
                                                 corrected, first)
        return action, state


    def _zero_sum(self, obs: np.ndarray, c: np.ndarray) -> np.ndarray:
        """``c`` minus its mean over the turbines that can follow a raised demand (0 for the others): rows that
        sum to zero (the rule of :func:`baselines.base.cannot_follow`, which ``teq_tfb``'s own feedback uses)."""
        from baselines.base import cannot_follow

        free = ~cannot_follow(self.layout.decode(np.asarray(obs, np.float64)), self.layout.rated_power_w)
        mean = np.where(free, c, 0.0).sum(axis=1, keepdims=True) / np.maximum(free.sum(axis=1, keepdims=True), 1)
        return np.where(free, c - mean, 0.0)


class AbsoluteDispatch(gym.Wrapper):
    """The identity: the agent sets the normalised power demands itself."""


class DispatchWrapper(gym.Wrapper):
    """A single ``WakedFarmEnv`` whose action is the agent's output of an action mode (:class:`Dispatch`)."""

    def __init__(self, env: gym.Env, mode: str, scale: float) -> None:
        super().__init__(env)
        self.dispatch = Dispatch(mode, env.unwrapped.obs_layout, scale)
        self.action_space = spaces.Box(-1.0, 1.0, env.action_space.shape, dtype=np.float32)
        self._obs: np.ndarray | None = None
        self._state: Any = None
        self._start = True

    def reset(self, **kwargs: Any):
        obs, info = self.env.reset(**kwargs)
        self._obs, self._state, self._start = obs, None, True
        return obs, info

    def step(self, action: Any):
        if self._obs is None:
            raise RuntimeError("step() before reset(): call reset() first")
        a, self._state = self.dispatch.act(self._obs[None], self._state, np.array([self._start]),
                                           np.asarray(action, dtype=np.float64).reshape(1, -1))
        self._start = False
        obs, reward, terminated, truncated, info = self.env.step(a[0])
        self._obs = obs
        return obs, reward, terminated, truncated, info


def ResidualDispatch(env: gym.Env, baseline: str, scale: float) -> DispatchWrapper:  # noqa: N802 - a former class
    """A single env whose action is a correction to ``baseline``'s (``residual_<baseline>`` mode)."""
    return DispatchWrapper(env, f"residual_{baseline}", scale)


def make_dispatch_wrapper(env: gym.Env, action_mode: str, residual_scale: float) -> gym.Env:
    """Wrap a single env for ``action_mode`` (see the module docstring)."""
    check_action_mode(action_mode)
    if action_mode == "absolute":
        return AbsoluteDispatch(env)
    return DispatchWrapper(env, action_mode, residual_scale)


class DispatchVecEnv(VecEnvWrapper):
    """The same composition for an SB3 ``VecEnv`` of farms (the SB3 bridge's, same-step reset).

    The dispatch state of an env is reset whenever that env's episode ends (SB3 returns the
    first observation of the next episode in the same step).
    """

    def __init__(self, venv: VecEnv, layout: ObservationLayout, mode: str, scale: float) -> None:
        super().__init__(venv, action_space=spaces.Box(-1.0, 1.0, venv.action_space.shape, dtype=np.float32))
        self.dispatch = Dispatch(mode, layout, scale)
        self._obs: np.ndarray | None = None
        self._state: Any = None
        self._start = np.ones(self.num_envs, dtype=bool)

    def reset(self):
        obs = self.venv.reset()
        self._obs, self._state = obs, None
        self._start[:] = True
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        if self._obs is None:
            raise RuntimeError("step_async() before reset(): call reset() first")
        a, self._state = self.dispatch.act(self._obs, self._state, self._start, actions)
        self._start[:] = False
        self.venv.step_async(a)

    def step_wait(self):
        obs, rewards, dones, infos = self.venv.step_wait()
        self._obs = obs
        self._start = np.asarray(dones, dtype=bool).copy()
        return obs, rewards, dones, infos

    def state_dict(self) -> dict[str, Any]:
        """The last observation, the dispatch state and the episode starts (for a resume)."""
        return {"obs": self._obs, "dispatch_state": self._state, "start": self._start.copy()}

    def load_state_dict(self, saved: dict[str, Any]) -> None:
        self._obs, self._state, self._start = saved["obs"], saved["dispatch_state"], np.asarray(saved["start"], bool)


REWARD_TRANSFORMS = ("env", "robust", "teq_spread")
"""``env``: train on the env's reward; ``robust``: on -log(1 + r_env / -s^2) (see RobustReward);
``teq_spread``: the env's reward with its thrust-spread term weighted as the score weighs it at
``teq_ccl``'s loads (see SpreadReweight)."""
TEQ_SPREAD_FACTOR = 2.0
"""The thrust-spread term's weight in ``teq_spread``, relative to the env's reward. The score's spread
term is 100 w ln(L + 1 kN) (w = 1/2): 50 / (L + 1 kN) points per kN; the reward's is linear, w / 20 kN
per kN, worth 2.5 points per kN at the score's exchange rate of tracking (1 point per 0.01 % of P_n of
MAE). They agree near ccl_tcl's spread (about 19 kN); at teq_ccl's validation spread (8.9 kN, models/
val runs) the score values a kN 50 / 9.9 = 5.05 points, 2.0 times the reward."""
SPREAD_INFO_KEY = "reward_thrust_spread"


def check_reward_transform(mode: str) -> str:
    if mode not in REWARD_TRANSFORMS:
        raise ValueError(f"reward_transform: expected one of {', '.join(REWARD_TRANSFORMS)}, got {mode!r}")
    return mode


def robust_reward(rewards: Any, scale_pct: float) -> np.ndarray:
    """-log(1 + (-r) / s^2) of rewards r, s = ``scale_pct`` / 100: :class:`RobustReward`'s transform, also
    applied by the RLlib trainer's env (:class:`agents.multiagent.FeaturedParallelEnv`)."""
    inv_s2 = 1.0 / (scale_pct / 100.0) ** 2
    return (-np.log1p(np.maximum(-np.asarray(rewards, dtype=np.float64), 0.0) * inv_s2)).astype(np.float32)


class RobustReward(VecEnvWrapper):
    """Train on r' = -log(1 + (-r) / s^2): a Cauchy-type loss of the tracking error.

    With ``s`` = ``scale_pct`` / 100, r' = -log(1 + (e / (s N P_rated))^2) when the reward is
    the tracking term alone. The env's reward is quadratic in the error, so a few episodes
    in which the wind cannot meet the reference (turbines saturated; errors of percents)
    outweigh thousands of ordinary ones (errors of hundredths of a percent) by 10^4 and, after
    reward normalisation, leave the ordinary episodes without a learning signal. r' grows
    only logarithmically for errors beyond ``s``, so both kinds of episode shape the policy.
    Applied after the monitor: logged episode returns stay the env's. The evaluation
    metrics are untouched (always the env's tracking RMSE).
    """

    def __init__(self, venv: VecEnv, scale_pct: float) -> None:
        super().__init__(venv)
        if not scale_pct > 0:
            raise ValueError(f"reward_scale_pct: must be > 0, got {scale_pct}")
        self.scale_pct = scale_pct

    def reset(self):
        return self.venv.reset()

    def step_wait(self):
        obs, rewards, dones, infos = self.venv.step_wait()
        return obs, robust_reward(rewards, self.scale_pct), dones, infos

    def state_dict(self) -> dict[str, Any]:
        """Stateless: a function of each step's reward."""
        return {}

    def load_state_dict(self, saved: dict[str, Any]) -> None:
        pass


def spread_reweighted(rewards: np.ndarray, spread: np.ndarray, factor: float = TEQ_SPREAD_FACTOR) -> np.ndarray:
    """r + (factor - 1) r_spread: the env's reward with its thrust-spread term (``spread``, the info's
    ``reward_thrust_spread``) scaled by ``factor``; float64."""
    return np.asarray(rewards, dtype=np.float64) + (float(factor) - 1.0) * np.asarray(spread, dtype=np.float64)


class SpreadReweight(VecEnvWrapper):
    """Train on r + (factor - 1) r_spread: the env's reward with its thrust-spread term scaled by
    ``factor`` (:data:`TEQ_SPREAD_FACTOR`), read from each env's info (``reward_thrust_spread``, the
    finished episode's last step where an env was reset). Applied after the monitor: logged episode
    returns stay the env's; the evaluation metrics and the score are untouched."""

    def __init__(self, venv: VecEnv, factor: float = TEQ_SPREAD_FACTOR) -> None:
        super().__init__(venv)
        self.extra = float(factor) - 1.0

    def reset(self):
        return self.venv.reset()

    def step_wait(self):
        obs, rewards, dones, infos = self.venv.step_wait()
        try:
            spread = np.array([info[SPREAD_INFO_KEY] for info in infos], dtype=np.float64)
        except KeyError:
            raise RuntimeError(f"reward_transform teq_spread: the env's infos lack {SPREAD_INFO_KEY!r} "
                               "(only the single-agent envs of agents.common.make_env give it)") from None
        return obs, spread_reweighted(rewards, spread, self.extra + 1.0).astype(np.float32), dones, infos

    def state_dict(self) -> dict[str, Any]:
        """Stateless: a function of each step's reward terms."""
        return {}

    def load_state_dict(self, saved: dict[str, Any]) -> None:
        pass


class StepTimer(VecEnvWrapper):
    """Wall time spent inside the wrapped VecEnv's ``reset`` and ``step`` (the simulator and its
    adapters), to report the simulator's share of training time."""

    def __init__(self, venv: VecEnv) -> None:
        super().__init__(venv)
        self.seconds = 0.0
        self._t0 = 0.0

    def reset(self):
        t0 = time.perf_counter()
        obs = self.venv.reset()
        self.seconds += time.perf_counter() - t0
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        self._t0 = time.perf_counter()
        self.venv.step_async(actions)

    def step_wait(self):
        out = self.venv.step_wait()
        self.seconds += time.perf_counter() - self._t0
        return out

    def state_dict(self) -> dict[str, Any]:
        """Nothing that training depends on: the timer measures each session anew."""
        return {}

    def load_state_dict(self, saved: dict[str, Any]) -> None:
        pass
