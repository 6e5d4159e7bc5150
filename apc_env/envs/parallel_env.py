"""The PettingZoo ``ParallelEnv``: one agent per turbine, over the single-agent env.

Composition, not a second copy: every step goes through one
:class:`~apc_env.envs.gym_env.WakedFarmEnv`; this class only splits its observation,
reward and info per agent and joins the agents' actions.

- Agents ``turbine_0`` ... ``turbine_{N-1}`` (turbine i in row i // cols, column i % cols).
- Action of each agent: ``Box(-1, 1, (1,), float32)``, mapped as in the single env's
  ``action_mode`` (finite values are clipped): its own normalised demand (``"demand"``,
  demand = (a + 1) / 2 P_rated), or its own logit of the farm's allocation (``"shares"``,
  ``"shares_ccl"``: weight exp(a) of the softmax split of the next set point, water-filled
  under the estimated available powers; the agents' logits are joined and split together).
- Local observation, ``Box(float32, (K + F + 2,))``: the agent's K turbine features (v1:
  power, demand, thrust, rotor speed, pitch, estimated wind, available power, saturated, in
  service; v0 without the last), the F farm features (v1: reference, power, error,
  reference 1, 10 and 50 steps ago, time fraction, signal started, next reference; v0
  without the last), all normalised as in the single env, then its position: (row / rows,
  col / cols) for a grid layout, or (x, y) relative to the farm's extent, (p - min) /
  (max - min + D), for an explicit layout. 20 values in v1, 18 in v0.
- ``state()`` is the single-agent observation (``state_space``).
- Reward: the shared cooperative single-agent reward, plus for each agent
  ``-local_thrust_weight * ((F_i - mean F) / 1e6 N)^2``.
- Truncation of all agents at the end of the episode (then ``agents`` is empty); never
  terminates. Info of each agent: its own entries of the single env's per-turbine info
  (floats; ``saturated`` a bool), the farm floats and the shared reward terms (0.0 after
  reset: reset and step give the same keys).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Mapping
from typing import Any

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from apc_env.core import SimParams
from apc_env.scenario import Scenario
from apc_env.scoring import local_thrust_penalty

from .episodes import FARM_INFO_KEYS, TURBINE_INFO_KEYS
from .gym_env import WakedFarmEnv
from .observation import check_action, check_action_form
from .render import RENDER_MODES

__all__ = ["WakedFarmParallelEnv", "parallel_env"]

N_POSITION = 2


class WakedFarmParallelEnv(ParallelEnv):
    """One agent per turbine of :class:`~apc_env.envs.gym_env.WakedFarmEnv` (see the module docstring)."""

    metadata = {"name": "waked_farm_v0", "render_modes": list(RENDER_MODES), "render_fps": 10, "is_parallelizable": True}

    def __init__(
        self,
        scenario: str | Scenario | Any = "paper_13",
        *,
        local_thrust_weight: float = 0.0,
        thrust_weight: float = 0.0,
        render_mode: str | None = None,
        sim: SimParams | None = None,
        version: int = 1,
        action_mode: str = "demand",
        **overrides: Any,
    ) -> None:
        local_thrust_weight = float(local_thrust_weight)
        if not math.isfinite(local_thrust_weight) or local_thrust_weight < 0:
            raise ValueError(f"local_thrust_weight: must be finite and >= 0, got {local_thrust_weight}")
        self.env = WakedFarmEnv(
            scenario, thrust_weight=thrust_weight, render_mode=render_mode, sim=sim, version=version,
            action_mode=action_mode, **overrides,
        )
        self.render_mode = render_mode
        self.local_thrust_weight = local_thrust_weight
        layout = self.env.obs_layout
        n = layout.n_turbines
        self._n = n
        self.possible_agents = [f"turbine_{i}" for i in range(n)]
        self.agents: list[str] = []
        self.state_space = self.env.observation_space
        # local observation = gathered from [global obs, positions]; index table (N, 18)
        d = layout.size
        n_own, n_farm = len(layout.turbine_features), len(layout.farm_features)
        own = np.arange(n_own)[None, :] * n + np.arange(n)[:, None]
        farm = np.broadcast_to(layout.farm_offset + np.arange(n_farm), (n, n_farm))
        pos = d + np.arange(n)[:, None] * N_POSITION + np.arange(N_POSITION)[None, :]
        self._gather = np.concatenate([own, farm, pos], axis=1)
        self._buffer = np.zeros(d + n * N_POSITION, dtype=np.float32)
        self._buffer[d:] = self._positions().ravel()
        glow, ghigh = layout.low, layout.high
        low = np.concatenate([glow[own[0]], glow[farm[0]], np.zeros(N_POSITION, np.float32)])
        high = np.concatenate([ghigh[own[0]], ghigh[farm[0]], np.ones(N_POSITION, np.float32)])
        self._local_bounds = (low.astype(np.float32), high.astype(np.float32))
        self._global_obs: np.ndarray | None = None

    def _positions(self) -> np.ndarray:
        """(N, 2) position features in [0, 1)."""
        lay = self.env.base_scenario.layout
        if lay.is_grid:
            i = np.arange(self._n)
            return np.stack([(i // lay.cols) / lay.rows, (i % lay.cols) / lay.cols], axis=1)
        xy = self.env.turbine_xy_m
        lo = xy.min(axis=0)
        return (xy - lo) / (xy.max(axis=0) - lo + lay.rotor_diameter_m)

    # ------------------------------------------------------------------ spaces
    @functools.lru_cache(maxsize=None)  # noqa: B019 - one cache per env object, as PettingZoo recommends
    def observation_space(self, agent: str) -> spaces.Box:
        self._index(agent)
        return spaces.Box(self._local_bounds[0].copy(), self._local_bounds[1].copy(), dtype=np.float32)

    @functools.lru_cache(maxsize=None)  # noqa: B019
    def action_space(self, agent: str) -> spaces.Box:
        self._index(agent)
        return spaces.Box(-1.0, 1.0, (1,), dtype=np.float32)

    def _index(self, agent: str) -> int:
        try:
            return self.possible_agents.index(agent)
        except ValueError:
            raise ValueError(f"agent: unknown agent {agent!r} (agents: turbine_0 ... turbine_{self._n - 1})") from None

    # ------------------------------------------------------------------ API
    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        self.agents = self.possible_agents[:]
        return self._split_obs(obs), self._split_info(info)

    def step(self, actions: dict[str, Any]):
        if not self.agents:
            raise RuntimeError("step() with no live agents: the episode has ended (or not started); call reset()")
        if not isinstance(actions, Mapping):
            raise ValueError(f"actions: expected a dict {{agent: action}} over env.agents, got {type(actions).__name__}")
        if actions.keys() != set(self.agents):
            missing = sorted(set(self.agents) - actions.keys())
            extra = sorted(actions.keys() - set(self.agents))
            raise ValueError(f"actions: need exactly one per live agent; missing {missing}, unknown {extra}")
        out = self.env.step_form(self._action_vector(actions))
        if out is None:  # a NaN or inf: nothing stepped; name the agent
            self._checked_each([actions[agent] for agent in self.possible_agents])
        obs, reward, terminated, truncated, info = out
        if self.local_thrust_weight:
            rewards_arr = reward - local_thrust_penalty(info["thrust_n"], self.local_thrust_weight)
            rewards = dict(zip(self.possible_agents, rewards_arr.tolist()))
        else:
            rewards = dict.fromkeys(self.possible_agents, reward)
        observations = self._split_obs(obs)
        infos = self._split_info(info)
        terminations = dict.fromkeys(self.possible_agents, bool(terminated))
        truncations = dict.fromkeys(self.possible_agents, bool(truncated))
        if terminated or truncated:
            self.agents = []
        return observations, rewards, terminations, truncations, infos

    def state(self) -> np.ndarray:
        """The single-agent (global) observation now."""
        if self._global_obs is None:
            raise RuntimeError("state() before reset(): call reset() first")
        return self._global_obs.copy()

    def render(self):
        return self.env.render()

    def close(self) -> None:
        self.env.close()

    @property
    def unwrapped(self) -> WakedFarmParallelEnv:
        return self

    @property
    def scenario(self) -> Scenario:
        return self.env.scenario

    @property
    def action_mode(self) -> str:
        """What an agent's action is: ``"demand"``, ``"shares"`` or ``"shares_ccl"``."""
        return self.env.action_mode

    @property
    def turbine_xy_m(self) -> np.ndarray:
        return self.env.turbine_xy_m

    def state_dict(self) -> dict[str, Any]:
        """The wrapped env's state, the live agents and the last global observation."""
        return {"env": self.env.state_dict(), "agents": list(self.agents), "global_obs": self._global_obs}

    def load_state_dict(self, saved: dict[str, Any]) -> None:
        """Continue from a :meth:`state_dict` of an env of the same scenario."""
        if set(saved) != {"env", "agents", "global_obs"}:
            raise ValueError("parallel env state: expected env, agents and global_obs")
        self.env.load_state_dict(saved["env"])
        self.agents = [a for a in saved["agents"] if a in self.possible_agents]
        self._global_obs = saved["global_obs"]

    # ------------------------------------------------------------------ helpers
    def _action_vector(self, actions: Mapping[str, Any]) -> np.ndarray:
        """The (N,) action of the farm from one action per agent, each a scalar or of shape (1,),
        of the right form (:func:`~.observation.check_action_form`); the env's step tests
        finiteness in its compiled pass.

        Fast path: the actions stacked at once and checked together; anything it does not
        accept is checked agent by agent, so the error names the agent."""
        values = [actions[agent] for agent in self.possible_agents]
        try:
            stacked = np.asarray(values)
            if stacked.shape in ((self._n,), (self._n, 1)):
                return check_action_form(stacked.reshape(self._n), (self._n,))
        except (ValueError, TypeError):  # ragged, or a bad value: the loop below names the agent
            pass
        return self._checked_each(values)

    def _checked_each(self, values: list[Any]) -> np.ndarray:
        """The agents' actions checked one by one (:func:`~.observation.check_action`): the first
        bad one raises, naming its agent."""
        vec = np.empty(self._n)
        for i, (agent, value) in enumerate(zip(self.possible_agents, values)):
            a = np.asarray(value)
            vec[i] = check_action(a.reshape(1) if a.shape == () else a, (1,), f"actions[{agent!r}]")[0]
        return vec

    def _split_obs(self, obs: np.ndarray) -> dict[str, np.ndarray]:
        self._global_obs = obs
        buf = self._buffer
        buf[: obs.size] = obs
        local = buf[self._gather]
        return dict(zip(self.possible_agents, local))

    def _split_info(self, info: dict[str, Any]) -> dict[str, dict[str, Any]]:
        columns = [info[k].tolist() for k in TURBINE_INFO_KEYS]
        farm = {k: info[k] for k in FARM_INFO_KEYS + self.env.reward_info_keys}
        out = {}
        for agent, values in zip(self.possible_agents, zip(*columns)):
            entry = dict(zip(TURBINE_INFO_KEYS, values))
            entry.update(farm)
            out[agent] = entry
        return out


def parallel_env(scenario: str | Scenario | Any = "paper_13", **kwargs: Any) -> WakedFarmParallelEnv:
    """The PettingZoo parallel env (``local_thrust_weight``, ``thrust_weight``, ``render_mode``,
    ``sim``, ``action_mode`` and the scenario overrides as keywords)."""
    return WakedFarmParallelEnv(scenario, **kwargs)
