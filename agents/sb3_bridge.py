"""stable-baselines3 bridge: SB3 trains on the native batched vector env directly.

SB3's ``VecEnv`` is not Gymnasium's ``VectorEnv`` (SB3 issues 1568, 1608, 1745): it has
``step_async``/``step_wait``, returns ``(obs, rewards, dones, infos)`` with a *list* of
per-env info dicts, resets finished envs within the step (the final observation in
``info["terminal_observation"]``, truncation in ``info["TimeLimit.truncated"]``) and takes
seeds through ``seed()`` before the next ``reset()``. :class:`SB3VecEnv` adapts a
:class:`~apc_env.envs.vector_env.WakedFarmVectorEnv` in ``SAME_STEP`` autoreset mode,
which already does the same-step reset on the one batched core.

The sub-envs share one object, so ``get_attr``/``set_attr``/``env_method`` act on the vector
env: ``get_attr(name)`` returns each sub-env's own value for ``scenario`` and
``np_random`` and the shared value otherwise; ``set_attr`` sets the shared attribute
(``indices`` must then be all envs); ``env_method`` calls the vector env's method once and
returns its result for every index. ``env_is_wrapped`` is False: there are no per-env
Gymnasium wrappers.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from gymnasium.vector import AutoresetMode
from stable_baselines3.common.vec_env import VecEnv
from stable_baselines3.common.vec_env.base_vec_env import VecEnvIndices, VecEnvObs, VecEnvStepReturn

from apc_env.envs.vector_env import WakedFarmVectorEnv

__all__ = ["SB3VecEnv", "make_sb3_vec_env"]

_PER_ENV_ATTRS = {"scenario": "scenarios", "np_random": "np_randoms"}


class SB3VecEnv(VecEnv):
    """An SB3 ``VecEnv`` over a ``WakedFarmVectorEnv`` (``autoreset_mode=SAME_STEP``).

    ``info_keys`` selects the entries copied into each env's info dict every step (default:
    all of the vector env's info keys); ``()`` skips them, which is faster for big batches.
    ``terminal_observation`` and ``TimeLimit.truncated`` are always set at episode ends.
    """

    def __init__(self, venv: WakedFarmVectorEnv, info_keys: Sequence[str] | None = None) -> None:
        if not isinstance(venv, WakedFarmVectorEnv):
            raise TypeError(f"venv: expected a WakedFarmVectorEnv, got {type(venv).__name__}")
        if venv.metadata.get("autoreset_mode") != AutoresetMode.SAME_STEP:
            raise ValueError(
                "venv: SB3 needs autoreset_mode=AutoresetMode.SAME_STEP "
                f"(got {venv.metadata.get('autoreset_mode')}); make_sb3_vec_env builds one"
            )
        self.venv = venv
        self.info_keys = None if info_keys is None else tuple(info_keys)
        super().__init__(venv.num_envs, venv.single_observation_space, venv.single_action_space)
        self.metadata = {**self.metadata, "autoreset_mode": AutoresetMode.SAME_STEP}
        self._actions: np.ndarray | None = None

    # ------------------------------------------------------------------ core API
    def reset(self) -> VecEnvObs:
        seeds = None if all(s is None for s in self._seeds) else list(self._seeds)
        obs, info = self.venv.reset(seed=seeds)
        self.reset_infos = self._split(info)
        self._reset_seeds()
        self._reset_options()
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = actions

    def step_wait(self) -> VecEnvStepReturn:
        if self._actions is None:
            raise RuntimeError("step_wait() without step_async()")
        obs, rewards, terminated, truncated, info = self.venv.step(self._actions)
        self._actions = None
        dones = terminated | truncated
        infos = self._split(info)
        if dones.any():
            final_info = info["final_info"]
            final = self._split(final_info)
            for i in np.flatnonzero(dones):
                self.reset_infos[i] = infos[i]
                infos[i] = final[i]
                infos[i]["terminal_observation"] = info["final_obs"][i]
                infos[i]["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
        return obs, rewards.astype(np.float32), dones, infos

    def close(self) -> None:
        self.venv.close()

    def state_dict(self) -> dict[str, Any]:
        """The vector env's state and the seeds and options waiting for the next reset (for a resume)."""
        return {"venv": self.venv.state_dict(), "seeds": list(self._seeds), "options": list(self._options)}

    def load_state_dict(self, saved: dict[str, Any]) -> None:
        self.venv.load_state_dict(saved["venv"])
        self._seeds, self._options = list(saved["seeds"]), list(saved["options"])

    # ------------------------------------------------------------------ attributes
    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        idx = list(self._get_indices(indices))
        if attr_name in _PER_ENV_ATTRS:
            values = getattr(self.venv, _PER_ENV_ATTRS[attr_name])
            return [values[i] for i in idx]
        value = getattr(self.venv, attr_name)
        return [value for _ in idx]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        idx = list(self._get_indices(indices))
        if sorted(idx) != list(range(self.num_envs)):
            raise ValueError(f"set_attr: the sub-envs share attributes; indices must be all envs, got {idx}")
        setattr(self.venv, attr_name, value)

    def env_method(self, method_name: str, *method_args, indices: VecEnvIndices = None, **method_kwargs) -> list[Any]:
        idx = list(self._get_indices(indices))
        result = getattr(self.venv, method_name)(*method_args, **method_kwargs)
        return [result for _ in idx]

    def env_is_wrapped(self, wrapper_class: type, indices: VecEnvIndices = None) -> list[bool]:
        return [False for _ in self._get_indices(indices)]

    def get_images(self) -> Sequence[np.ndarray | None]:
        if self.render_mode != "rgb_array":
            return [None] * self.num_envs
        return [self.venv.render_env(i) for i in range(self.num_envs)]

    # ------------------------------------------------------------------ helpers
    def _split(self, info: dict[str, Any]) -> list[dict[str, Any]]:
        """A vector info (dict of arrays with ``_key`` masks) as one dict per env."""
        if self.info_keys == ():  # training's usual case: nothing to copy
            return [{} for _ in range(self.num_envs)]
        keys = [k for k in info if not k.startswith("_") and k not in ("final_obs", "final_info")]
        if self.info_keys is not None:
            keys = [k for k in keys if k in self.info_keys]
        columns = []
        for k in keys:
            v = info[k]
            columns.append(v.tolist() if v.ndim == 1 else list(v))
        masks = [info["_" + k] for k in keys]
        out: list[dict[str, Any]] = []
        if all(m.all() for m in masks):
            for row in zip(*columns) if columns else ([()] * self.num_envs):
                out.append(dict(zip(keys, row)))
            return out
        for i in range(self.num_envs):
            out.append({k: col[i] for k, col, m in zip(keys, columns, masks) if m[i]})
        return out


def make_sb3_vec_env(num_envs: int, seed: int | None = None, info_keys: Sequence[str] | None = None, **env_kwargs: Any) -> SB3VecEnv:
    """An :class:`SB3VecEnv` of ``num_envs`` farms; ``seed`` seeds sub-env i with ``seed + i``
    at the first reset; ``env_kwargs`` are the env's (``scenario``, overrides, ...)."""
    venv = WakedFarmVectorEnv(num_envs, autoreset_mode=AutoresetMode.SAME_STEP, info_keys=info_keys, **env_kwargs)
    env = SB3VecEnv(venv, info_keys=info_keys)
    if seed is not None:
        env.seed(seed)
    return env
