"""Several training scenarios in one SB3 ``VecEnv``: the farms of each in its own batched vector env.

:class:`ScenarioMix` concatenates SB3 bridges (:class:`agents.sb3_bridge.SB3VecEnv`) of the
same observation and action spaces: env j of the mix is env j - offset_p of part p. Seeds
flow as for one bridge: ``seed(s)`` before a reset gives env j the seed s + j, whatever part
it is in. All parts must share the observation layout (same farm size and env version).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from stable_baselines3.common.vec_env import VecEnv


class ScenarioMix(VecEnv):
    """The concatenation of SB3 VecEnvs (see the module docstring)."""

    def __init__(self, parts: Sequence[VecEnv]) -> None:
        self.parts = list(parts)
        first = self.parts[0]
        for p in self.parts[1:]:
            if p.observation_space != first.observation_space or p.action_space != first.action_space:
                raise ValueError("scenario: the scenarios of a mix must have the same farm size (same spaces)")
        self.obs_layout = first.venv.obs_layout
        self.bounds = np.cumsum([0] + [p.num_envs for p in self.parts])
        super().__init__(int(self.bounds[-1]), first.observation_space, first.action_space)
        self._actions: np.ndarray | None = None
        self._part_slices = [slice(int(a), int(b)) for a, b in zip(self.bounds[:-1], self.bounds[1:])]

    def _slices(self):
        return self._part_slices

    def reset(self):
        out = []
        self.reset_infos = []
        for p, s in zip(self.parts, self._slices()):
            if any(v is not None for v in self._seeds[s]):
                p._seeds = list(self._seeds[s])
            out.append(p.reset())
            self.reset_infos.extend(p.reset_infos)
        self._reset_seeds()
        self._reset_options()
        return np.concatenate(out)

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions)

    def step_wait(self):
        if self._actions is None:
            raise RuntimeError("step_wait() without step_async()")
        obs, rewards, dones, infos = [], [], [], []
        for p, s in zip(self.parts, self._slices()):
            p.step_async(self._actions[s])
            o, r, d, i = p.step_wait()
            obs.append(o), rewards.append(r), dones.append(d), infos.extend(i)
        self._actions = None
        return np.concatenate(obs), np.concatenate(rewards), np.concatenate(dones), infos

    def close(self) -> None:
        for p in self.parts:
            p.close()

    def state_dict(self) -> dict[str, Any]:
        """Every part's state and the seeds waiting for the next reset."""
        return {"parts": [p.state_dict() for p in self.parts], "seeds": list(self._seeds), "options": list(self._options)}

    def load_state_dict(self, saved: dict[str, Any]) -> None:
        for p, st in zip(self.parts, saved["parts"]):
            p.load_state_dict(st)
        self._seeds, self._options = list(saved["seeds"]), list(saved["options"])

    # ------------------------------------------------------------------ attributes
    def _locate(self, indices) -> list[tuple[VecEnv, int]]:
        out = []
        for j in self._get_indices(indices):
            p = int(np.searchsorted(self.bounds, j, side="right")) - 1
            out.append((self.parts[p], j - int(self.bounds[p])))
        return out

    def get_attr(self, attr_name: str, indices=None) -> list[Any]:
        return [p.get_attr(attr_name, [i])[0] for p, i in self._locate(indices)]

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        for p in self.parts:
            p.set_attr(attr_name, value)

    def env_method(self, method_name: str, *method_args, indices=None, **method_kwargs) -> list[Any]:
        return [p.env_method(method_name, *method_args, indices=[i], **method_kwargs)[0] for p, i in self._locate(indices)]

    def env_is_wrapped(self, wrapper_class: type, indices=None) -> list[bool]:
        return [False for _ in self._get_indices(indices)]

    def get_images(self):
        return [None] * self.num_envs
