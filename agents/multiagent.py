"""Parameter sharing: the turbine agents of batched farms as the slots of one SB3 ``VecEnv``.

The interface users see is the PettingZoo env (``apc_env.parallel_env``: one agent per
turbine, local observations). Training steps the same farms on the batched core instead:
:class:`SharedPolicyVecEnv` runs ``num_farms`` farms in one native vector env
(:class:`apc_env.envs.vector_env.WakedFarmVectorEnv`, one core call for all of them) and
folds the agent axis into the batch: slot ``m * N + i`` of the SB3 ``VecEnv`` is agent
``turbine_i`` of farm m, so one PPO network, trained on all slots' transitions, is every
turbine's policy. Each agent's observation and reward are exactly the PettingZoo env's
(``tests/test_agents.py`` steps both with the same actions and compares): its local
features (own K turbine features, the farm's F, its 2 position features; 18 in v0, 20 in
v1; with ``obs_features: tracking`` more, :mod:`agents.features`) and the shared farm
reward minus ``local_thrust_weight`` times its squared thrust deviation. It returns its
own demand, or its own output of an action mode (a correction to the baseline's demand
for its turbine: the baseline runs on the farm's global observation, the PettingZoo env's
``state()``; or an increment).

:func:`local_observations` builds the same local observations from a batch of single-agent
observations, which is how a parameter-shared policy acts in ``evaluate`` (the single-agent
vector env) and on any number of turbines. :class:`FeaturedParallelEnv` is the PettingZoo env
with the same features and action modes, for trainers that take a ``ParallelEnv`` (RLlib,
:mod:`agents.rllib_ppo_ma`).
"""

from __future__ import annotations

import functools

from collections.abc import Sequence
from typing import Any

import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode
from pettingzoo import ParallelEnv
from stable_baselines3.common.vec_env import VecEnv

from apc_env.envs.observation import ObservationLayout
from apc_env.scoring import local_thrust_penalty

from .features import N_POSITION, augment_local, check_obs_features, featured_space, local_feature_size, relative_features
from .wrappers import Dispatch, check_action_mode, robust_reward


def turbine_positions(scenario: Any) -> np.ndarray:
    """(N, 2) position features of a scenario's turbines, as the ParallelEnv computes them:
    (row / rows, col / cols) on a grid, else (p - min) / (max - min + D)."""
    lay = scenario.layout
    n = scenario.n_turbines
    if lay.is_grid:
        i = np.arange(n)
        return np.stack([(i // lay.cols) / lay.rows, (i % lay.cols) / lay.cols], axis=1)
    xy = lay.xy_m()
    lo = xy.min(axis=0)
    return (xy - lo) / (xy.max(axis=0) - lo + lay.rotor_diameter_m)


def _gather(layout: ObservationLayout) -> np.ndarray:
    """(N, K + F + 2) indices into [global obs, positions.ravel()] of each agent's local observation (read-only,
    built once per layout shape: every step of a shared policy gathers with them)."""
    return _gather_indices(layout.n_turbines, layout.size, len(layout.turbine_features), len(layout.farm_features),
                           layout.farm_offset)


@functools.lru_cache(maxsize=64)
def _gather_indices(n: int, d: int, k: int, f: int, farm_offset: int) -> np.ndarray:
    """:func:`_gather` for N turbines, an observation of size D with K turbine and F farm features from ``farm_offset``."""
    own = np.arange(k)[None, :] * n + np.arange(n)[:, None]
    farm = np.broadcast_to(farm_offset + np.arange(f), (n, f))
    pos = d + np.arange(n)[:, None] * N_POSITION + np.arange(N_POSITION)[None, :]
    out = np.concatenate([own, farm, pos], axis=1)
    out.flags.writeable = False
    return out


def local_observations(obs: np.ndarray, layout: ObservationLayout, positions: np.ndarray | None = None) -> np.ndarray:
    """(B, N, K + F + 2) local observations from single-agent observations (B, D).

    ``positions`` (N, 2) are the position features; None puts zeros there (a policy trained
    with ``use_positions: false`` sees zeros in training too).
    """
    o = np.asarray(obs, dtype=np.float32)
    n = layout.n_turbines
    if o.ndim != 2 or o.shape[1] != layout.size:
        raise ValueError(f"obs: expected (B, {layout.size}) for {n} turbines, got {o.shape}")
    buf = np.zeros((o.shape[0], layout.size + n * N_POSITION), dtype=np.float32)
    buf[:, : layout.size] = o
    if positions is not None:
        buf[:, layout.size :] = np.asarray(positions, dtype=np.float32).ravel()
    return buf[:, _gather(layout)]


def local_features(obs: np.ndarray, layout: ObservationLayout, obs_features: str,
                   positions: np.ndarray | None = None) -> np.ndarray:
    """(B, N, d) network inputs of a shared policy: each turbine's local observation with ``obs_features``
    (:mod:`agents.features`), from single-agent observations (B, D). Training envs, the PettingZoo
    trainers' env and the loaded policy all build them here."""
    local = augment_local(local_observations(obs, layout, positions), layout, obs_features)
    if obs_features != "relative":
        return local
    return np.concatenate([local, relative_features(obs, layout)], axis=-1)


def one_batch_parts(kwargs_list: Sequence[dict[str, Any]], per: int) -> list[tuple[int, dict[str, Any]]]:
    """``per`` farms of each scenario's env keywords, consecutive scenarios of one farm layout and
    control step (with otherwise the same keywords) merged into one vector env's keywords, its farms'
    scenarios as a list in order: ``[(farms, keywords), ...]``."""
    from apc_env.evaluation import batch_key
    from apc_env.scenario import load_scenario

    parts: list[tuple[int, dict[str, Any]]] = []
    last_key = None
    for kw in kwargs_list:
        rest = {k: v for k, v in kw.items() if k != "scenario"}
        overrides = {k: v for k, v in rest.items() if k not in ("version", "privileged", "thrust_weight")}
        key = (batch_key(load_scenario(kw["scenario"], **overrides))[:2], repr(sorted(rest.items())))
        if parts and key == last_key:
            farms, merged = parts[-1]
            names = merged["scenario"] if isinstance(merged["scenario"], list) else [merged["scenario"]] * farms
            parts[-1] = (farms + per, {**merged, "scenario": names + [kw["scenario"]] * per})
        else:
            parts.append((per, dict(kw)))
        last_key = key
    return parts


class SharedPolicyVecEnv(VecEnv):
    """``num_farms`` batched farms as ``num_farms * N`` SB3 env slots (see the module docstring).

    ``scenarios`` (env keywords of each, e.g. ``[{"scenario": "train_3x3_short"}]``) split the
    farms evenly; their slots follow one another. Consecutive scenarios of one farm layout (and
    otherwise the same keywords) step as one batch of one vector env (:func:`one_batch_parts`). All agents of a farm end their episode
    together (truncation); the farm is reset within the step (the vector env's same-step
    autoreset), with each slot's final local observation in ``info["terminal_observation"]``.
    Farm m is seeded ``seed + m`` at the first reset (through ``VecEnv.seed``) and continues its
    own generator afterwards, as a PettingZoo env reset once with that seed would.
    """

    def __init__(
        self,
        num_farms: int,
        env_kwargs: dict[str, Any] | Sequence[dict[str, Any]],
        action_mode: str = "absolute",
        residual_scale: float = 0.1,
        use_positions: bool = True,
        obs_features: str = "raw",
        local_thrust_weight: float = 0.0,
    ) -> None:
        from apc_env.envs.vector_env import WakedFarmVectorEnv

        kwargs_list = [env_kwargs] if isinstance(env_kwargs, dict) else list(env_kwargs)
        if num_farms % len(kwargs_list):
            raise ValueError(f"num_farms: {num_farms} farms cannot be split evenly over {len(kwargs_list)} scenarios")
        parts = one_batch_parts(kwargs_list, num_farms // len(kwargs_list))
        self.venvs = [WakedFarmVectorEnv(farms, autoreset_mode=AutoresetMode.SAME_STEP, **kw) for farms, kw in parts]
        self.layouts = [v.obs_layout for v in self.venvs]
        self.layout = self.layouts[0]
        self.num_farms = num_farms
        self.farms_per_part = [farms for farms, _ in parts]
        self.farm_bounds = np.cumsum([0] + self.farms_per_part)
        self.n_agents_per_part = [lay.n_turbines for lay in self.layouts]
        self.use_positions = use_positions
        self.obs_features = check_obs_features(obs_features)
        self.local_thrust_weight = float(local_thrust_weight)
        check_action_mode(action_mode)
        self.dispatch = [Dispatch(action_mode, lay, residual_scale) for lay in self.layouts]
        sizes = {local_feature_size(lay, obs_features) for lay in self.layouts}
        if len(sizes) != 1 or len({lay.version for lay in self.layouts}) != 1:
            raise ValueError("scenarios of a shared-policy env must have the same env version")
        self.positions = [turbine_positions(v.base_scenario) if use_positions else None for v in self.venvs]
        low = np.full(sizes.pop(), -np.inf, np.float32)
        obs_space = featured_space(spaces.Box(low, -low, dtype=np.float32), low.size)
        slots = sum(f * n for f, n in zip(self.farms_per_part, self.n_agents_per_part))
        self.slot_bounds = np.cumsum([0] + [f * n for f, n in zip(self.farms_per_part, self.n_agents_per_part)])
        super().__init__(slots, obs_space, spaces.Box(-1.0, 1.0, (1,), dtype=np.float32))
        self._global: list[np.ndarray | None] = [None] * len(self.venvs)
        self._state: list[Any] = [None] * len(self.venvs)
        self._start = [np.ones(f, dtype=bool) for f in self.farms_per_part]
        self._actions: np.ndarray | None = None

    @property
    def n_agents(self) -> int:
        """Agents per farm (of the first scenario)."""
        return self.n_agents_per_part[0]

    # ------------------------------------------------------------------ core API
    def _local(self, p: int, obs: np.ndarray) -> np.ndarray:
        """(farms * N, features) local observations of part ``p``'s global observations (farms, D)."""
        local = local_features(obs, self.layouts[p], self.obs_features, self.positions[p])
        return local.reshape(-1, self.observation_space.shape[0])

    def _slots(self, p: int) -> slice:
        return slice(int(self.slot_bounds[p]), int(self.slot_bounds[p + 1]))

    def reset(self) -> np.ndarray:
        out = np.empty((self.num_envs, *self.observation_space.shape), dtype=np.float32)
        for p, venv in enumerate(self.venvs):
            first, last = int(self.farm_bounds[p]), int(self.farm_bounds[p + 1])
            seeds = list(self._seeds[first:last])
            obs, _ = venv.reset(seed=None if all(s is None for s in seeds) else seeds)
            self._global[p] = obs
            out[self._slots(p)] = self._local(p, obs)
            self._state[p] = None
            self._start[p][:] = True
        self.reset_infos = [{} for _ in range(self.num_envs)]
        self._reset_seeds()
        self._reset_options()
        return out

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions, dtype=np.float64).reshape(-1)

    def step_wait(self):
        if self._actions is None:
            raise RuntimeError("step_wait() without step_async()")
        obs_out = np.empty((self.num_envs, *self.observation_space.shape), dtype=np.float32)
        rewards = np.empty(self.num_envs, dtype=np.float32)
        dones = np.zeros(self.num_envs, dtype=bool)
        infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        for p, venv in enumerate(self.venvs):
            n, rows = self.n_agents_per_part[p], self._slots(p)
            out = self._actions[rows].reshape(self.farms_per_part[p], n)
            act, self._state[p] = self.dispatch[p].act(self._global[p], self._state[p], self._start[p], out)
            obs, reward, _, truncated, info = venv.step(act)
            r = np.repeat(reward[:, None], n, axis=1)
            if self.local_thrust_weight:
                thrust = info["thrust_n"]
                if truncated.any():
                    thrust = np.where(truncated[:, None], info["final_info"]["thrust_n"], thrust)
                r = r - local_thrust_penalty(thrust, self.local_thrust_weight)
            rewards[rows] = r.ravel()
            local = self._local(p, obs)
            for m in np.flatnonzero(truncated):
                final = self._local(p, info["final_obs"][m][None])
                for i in range(n):
                    j = int(self.slot_bounds[p]) + m * n + i
                    dones[j] = True
                    infos[j] = {"terminal_observation": final[i], "TimeLimit.truncated": True}
            obs_out[rows] = local
            self._global[p] = obs
            self._start[p] = truncated.copy()
        self._actions = None
        return obs_out, rewards, dones, infos

    def close(self) -> None:
        for venv in self.venvs:
            venv.close()

    def state_dict(self) -> dict[str, Any]:
        """Every vector env's state, the global observations, the dispatch states, pending seeds (for a resume)."""
        return {"venvs": [v.state_dict() for v in self.venvs], "global": list(self._global),
                "dispatch_state": list(self._state), "start": [s.copy() for s in self._start],
                "seeds": list(self._seeds), "options": list(self._options)}

    def load_state_dict(self, saved: dict[str, Any]) -> None:
        if len(saved["venvs"]) != len(self.venvs):
            raise ValueError(f"saved state has {len(saved['venvs'])} scenarios, this env {len(self.venvs)}")
        for venv, state in zip(self.venvs, saved["venvs"]):
            venv.load_state_dict(state)
        self._global = [None if g is None else np.asarray(g, dtype=np.float32) for g in saved["global"]]
        self._state = list(saved["dispatch_state"])
        self._start = [np.asarray(s, bool) for s in saved["start"]]
        self._seeds, self._options = list(saved["seeds"]), list(saved["options"])

    # ------------------------------------------------------------------ attributes
    def generators(self) -> list[np.random.Generator]:
        """Each farm's generator."""
        return [g for v in self.venvs for g in v.np_randoms]

    def _venv_of(self, indices) -> list[Any]:
        return [self.venvs[int(np.searchsorted(self.slot_bounds, j, side="right")) - 1] for j in self._get_indices(indices)]

    def get_attr(self, attr_name: str, indices=None) -> list[Any]:
        return [getattr(v, attr_name) for v in self._venv_of(indices)]

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        for v in self.venvs:
            setattr(v, attr_name, value)

    def env_method(self, method_name: str, *method_args, indices=None, **method_kwargs) -> list[Any]:
        return [getattr(v, method_name)(*method_args, **method_kwargs) for v in self._venv_of(indices)]

    def env_is_wrapped(self, wrapper_class: type, indices=None) -> list[bool]:
        return [False for _ in self._get_indices(indices)]

    def get_images(self) -> Sequence[np.ndarray | None]:
        return [None] * self.num_envs


class FeaturedParallelEnv(ParallelEnv):
    """The PettingZoo env as an agent trains on it: each turbine sees the features a loaded policy computes.

    Wraps ``apc_env.parallel_env`` (one agent per turbine) for trainers that take a PettingZoo
    ``ParallelEnv`` (RLlib's ``ParallelPettingZooEnv``, :mod:`agents.rllib_ppo_ma`). Each agent's
    observation is what :class:`agents.policies.SharedAgentPolicy` feeds the network at
    evaluation, built from the env's global observation (``state()``) by the same functions:
    the local observation (position features zeroed without ``use_positions``), the
    ``obs_features``, the last ``frame_stack`` frames. Each agent's action is its output of the
    action mode (:class:`agents.wrappers.Dispatch`: the farm's baseline runs on the global
    observation). The reward is the PettingZoo env's (shared farm reward, local thrust term),
    optionally through the robust transform. Not normalised: the trainer normalises.
    """

    metadata = {"name": "waked_farm_featured_v0", "is_parallelizable": True}

    def __init__(self, env_kwargs: dict[str, Any], action_mode: str = "absolute", residual_scale: float = 0.1,
                 use_positions: bool = True, obs_features: str = "raw", local_thrust_weight: float = 0.0,
                 frame_stack: int = 1, robust_reward_scale_pct: float | None = None) -> None:
        from apc_env.envs.parallel_env import parallel_env

        from .features import FrameStack, stacked_space

        kwargs = dict(env_kwargs)
        self.env = parallel_env(kwargs.pop("scenario"), local_thrust_weight=local_thrust_weight, **kwargs)
        self.layout = self.env.env.obs_layout
        self.possible_agents = list(self.env.possible_agents)
        self.agents: list[str] = []
        self.positions = turbine_positions(self.env.env.base_scenario) if use_positions else None
        self.obs_features = check_obs_features(obs_features)
        check_action_mode(action_mode)
        self.dispatch = Dispatch(action_mode, self.layout, residual_scale)
        self.stack = FrameStack(frame_stack) if frame_stack > 1 else None
        size = local_feature_size(self.layout, obs_features)
        low = np.full(size, -np.inf, np.float32)
        self._obs_space = stacked_space(spaces.Box(low, -low, dtype=np.float32), frame_stack)
        self._act_space = spaces.Box(-1.0, 1.0, (1,), dtype=np.float32)
        self._robust_scale_pct = robust_reward_scale_pct
        self._state: Any = None
        self._frames: np.ndarray | None = None
        self._start = True

    def observation_space(self, agent: str) -> spaces.Box:
        return self._obs_space

    def action_space(self, agent: str) -> spaces.Box:
        return self._act_space

    def _observe(self) -> dict[str, np.ndarray]:
        """Each agent's featured (and stacked) observation of the env's current global observation."""
        x = local_features(self.env.state()[None], self.layout, self.obs_features, self.positions)
        x = x.reshape(self.layout.n_turbines, -1)
        if self.stack is not None:
            start = np.full(len(x), self._start)
            self._frames, x = self.stack.push(self._frames, x, start)
        return dict(zip(self.possible_agents, x))

    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None):
        _, infos = self.env.reset(seed=seed, options=options)
        self.agents = self.possible_agents[:]
        self._state, self._start = None, True
        return self._observe(), infos

    def step(self, actions: dict[str, Any]):
        if not self.agents:
            raise RuntimeError("step() with no live agents: the episode has ended (or not started); call reset()")
        out = np.array([np.asarray(actions[a], dtype=np.float64).reshape(-1)[0] for a in self.possible_agents])
        act, self._state = self.dispatch.act(self.env.state()[None], self._state, np.array([self._start]), out[None])
        _, rewards, terminations, truncations, infos = self.env.step(dict(zip(self.possible_agents, act[0, :, None])))
        self._start = False
        if self._robust_scale_pct is not None:
            shaped = robust_reward(np.array([rewards[a] for a in self.possible_agents]), self._robust_scale_pct)
            rewards = dict(zip(self.possible_agents, shaped.tolist()))
        self.agents = list(self.env.agents)
        return self._observe(), rewards, terminations, truncations, infos

    def state(self) -> np.ndarray:
        return self.env.state()

    def close(self) -> None:
        self.env.close()
